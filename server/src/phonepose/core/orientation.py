"""Orientation fused on the server from the raw gyroscope and accelerometer.

Uses VQF (Laidig & Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation
and magnetic disturbance rejection", Information Fusion 91, 2023), 6D mode (no magnetometer),
so the heading starts at zero and drifts only with the residual gyro bias; with the OS
orientation (below), its 9D mode.

VQF assumes a fixed sample time. Browser events jitter and sometimes drop bursts, so each gyro
sample is scaled by dt / Ts before it is given to VQF: VQF integrates ``gyroscope · Ts`` per
step, which then equals the true ``gyroscope · dt``, so the integrated angle is exact whatever
the jitter. The accelerometer filter time constants are only approximately respected under
jitter; they are seconds long, so that is harmless.

The phone's own OS orientation (``Samples.os_orientation``, what ``deviceorientation`` or
``deviceorientationabsolute`` report), when the samples carry it, anchors the estimate:

- heading: the OS frame's north (its y axis) expressed in the device frame is given to VQF as a
  magnetometer reading, so VQF's 9D heading correction (time constant ``tau_heading``) pulls the
  gyro-integrated heading onto the OS's: the estimate's world frame is then the OS earth frame
  (x east, y north for an absolute orientation; an arbitrary but gyro-stable yaw origin for a
  relative one). The pseudo-field has a constant norm and no dip, so VQF never rejects it.
- tilt: the estimate is turned about a horizontal world axis toward the OS's tilt through a
  first-order low-pass of their difference whose time constant grows with the rotation rate,
  ``tilt_tau · (1 + |ω| / tilt_rate)``: at walking rates it follows the OS (whose tilt is
  2.2–2.4° RMS on the real walks where VQF online keeps 5.4–6.2°), on fast turns it keeps the
  gyro-integrated tilt, where the OS lags (tuned on the simulated families, seeds 0–19, and the
  three real walks).

Samples without an OS orientation give VQF's 6D estimate, as before. The anchor is a function of
the samples alone (VQF's state and the low-pass's), so it does not depend on how blocks are cut.

Frames: input device frame (m/s², rad/s); output quaternion [w, x, y, z] device → world, world
z up with VQF's arbitrary initial heading (or the OS's, anchored).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
import vqf

from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array

NOMINAL_SAMPLE_TIME = 1.0 / 60.0  # s, the browser's usual rate
MAX_STEP = 1.0  # s; a gap longer than this (a hidden page) is integrated as this long
RATE_TOLERANCE = 0.25  # –, a recording within this of 60 Hz keeps the nominal sample time


def sample_time_for(t: Array) -> float:
    """The Ts to build VQF with for a whole recording: the browser's 1/60 s unless the
    recording's median rate is more than 25 % away (an import at 100–400 Hz), then its own.

    VQF's time constants count steps of Ts: at 286 Hz with Ts = 1/60 its 3 s accelerometer
    time constant acts as 0.6 s and the tilt leans toward every acceleration (4.7° RMS on a
    real recording where VQF at its own rate keeps 0.4°). Live trials come from browsers at
    ~60 Hz and keep 1/60, so a replay of one builds the same filter."""
    if t.shape[0] < 2:
        return NOMINAL_SAMPLE_TIME
    median = float(np.median(np.diff(t)))
    if median <= 0.0 or abs(NOMINAL_SAMPLE_TIME / median - 1.0) <= RATE_TOLERANCE:
        return NOMINAL_SAMPLE_TIME
    return median


# Rows; up to this many (a live batch), the OS anchor runs on Python floats, else on numpy
# columns: the same +, −, ×, ÷ and √ in the same order, so both round alike.
SMALL_BLOCK = 16
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class _OsRows:
    """The OS orientation of a block, as the anchor uses it."""

    valid: Array  # (n,) bool: a finite, non-zero quaternion
    unit: Array  # (n, 4) normalised; the identity where not valid
    north: Array  # (n, 3) the OS earth frame's y (north) in the device frame; 0 where not valid


def _os_rows(os_orientation: Array | None) -> _OsRows | None:
    """The block's OS orientation rows, or None when it has none. The north is R_osᵀ·ŷ, the
    second row of R_os. Up to ``SMALL_BLOCK`` rows on Python floats, else numpy columns, the
    same operations in the same order (see ``FusedOrientation._toward_os_tilt``)."""
    if os_orientation is None:
        return None
    q = np.asarray(os_orientation, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4 or q.shape[0] == 0:
        return None
    n = q.shape[0]
    if n <= SMALL_BLOCK:
        valid_list: list[bool] = []
        unit_list: list[float] = []
        north_list: list[float] = []
        for w, x, y, z in q.tolist():
            norm2 = w * w + x * x + y * y + z * z
            if math.isfinite(norm2) and norm2 > 1e-12:
                r = math.sqrt(norm2)
                w, x, y, z = w / r, x / r, y / r, z / r
                valid_list.append(True)
                unit_list += [w, x, y, z]
                north_list += [
                    2.0 * (x * y + w * z),
                    1.0 - 2.0 * (x * x + z * z),
                    2.0 * (y * z - w * x),
                ]
            else:
                valid_list.append(False)
                unit_list += [1.0, 0.0, 0.0, 0.0]
                north_list += [0.0, 0.0, 0.0]
        if not any(valid_list):
            return None
        return _OsRows(
            valid=np.array(valid_list, dtype=bool),
            unit=np.array(unit_list, dtype=np.float64).reshape(n, 4),
            north=np.array(north_list, dtype=np.float64).reshape(n, 3),
        )
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    norm2 = w * w + x * x + y * y + z * z  # NaN where a component is
    valid: Array = np.asarray(np.isfinite(norm2) & (norm2 > 1e-12))
    if not valid.any():
        return None
    if not valid.all():
        q = np.where(valid[:, None], q, quat.IDENTITY)
        norm2 = np.where(valid, norm2, 1.0)
    unit = q / np.sqrt(norm2)[:, None]
    w, x, y, z = unit[:, 0], unit[:, 1], unit[:, 2], unit[:, 3]
    north = np.empty((n, 3))
    north[:, 0] = 2.0 * (x * y + w * z)
    north[:, 1] = 1.0 - 2.0 * (x * x + z * z)
    north[:, 2] = 2.0 * (y * z - w * x)
    north[np.logical_not(valid)] = 0.0
    return _OsRows(valid=valid, unit=unit, north=north)


Q_REFERENCES = ("absolute", "relative")  # what a trial's OS orientation is (protocol q_reference)


def q_reference_of(metadata: Mapping[str, object]) -> str | None:
    """A recording's or trial's ``q_reference`` ("absolute", "relative"), or None."""
    value = metadata.get("q_reference")
    return value if isinstance(value, str) and value in Q_REFERENCES else None


def heading_text(source: str, reference: str | None) -> str:
    """Where a trial's heading came from, in words (the result, the trial page, the viewer).

    ``source``: a tracker's ``heading_source`` (``os`` or ``gyroscope``); ``reference``: what
    the samples' OS orientation is (``q_reference``)."""
    if source != "os":
        return (
            "heading: gyroscope only (no OS orientation): it drifts with the gyro's residual "
            "bias, and its zero is the start's"
        )
    if reference == "absolute":
        return "heading: OS absolute (north)"
    if reference == "relative":
        return "heading: OS relative (gyro-stable, its zero arbitrary)"
    return "heading: OS orientation (absolute or relative: not stated)"


@dataclass(frozen=True)
class OrientationSettings:
    sample_time: float = NOMINAL_SAMPLE_TIME  # s, the Ts VQF is built with
    tau_accelerometer: float = 3.0  # s, VQF's accelerometer correction time constant
    rest_bias_estimation: bool = True  # VQF's gyro-bias estimation at rest
    motion_bias_estimation: bool = True  # VQF's gyro-bias estimation while moving
    os_anchor: bool = True  # the OS orientation, when the samples carry it, anchors the estimate
    tau_heading: float = 3.0  # s, VQF's magnetometer time constant for the OS's north
    os_tilt: bool = True  # the anchor's tilt part (False: the heading only)
    tilt_tau: float = 0.03  # s, the OS tilt's low-pass time constant when still
    tilt_rate: float = 0.5  # rad/s, the rotation rate at which that time constant doubles


@dataclass(frozen=True)
class OrientationBlock:
    orientation: Array  # (N, 4) device → world
    gyroscope_bias: Array  # (N, 3) rad/s, VQF's estimate after each sample
    rest: Array  # (N,) bool, VQF's own rest flag
    anchored: Array  # (N,) bool, the OS orientation anchored this sample (or one before it)


class FusedOrientation:
    """Streaming VQF: feed blocks in order; results do not depend on how they are cut."""

    def __init__(self, settings: OrientationSettings | None = None) -> None:
        self.settings = settings or OrientationSettings()
        s = self.settings
        self._filter = vqf.VQF(
            s.sample_time,
            tauAcc=s.tau_accelerometer,
            restBiasEstEnabled=s.rest_bias_estimation,
            motionBiasEstEnabled=s.motion_bias_estimation,
            tauMag=s.tau_heading,
        )
        self._last_t: float | None = None
        self._anchored = False  # an OS orientation was seen: VQF's 9D output from then on
        self._tilt = (0.0, 0.0)  # rad, world frame: the low-passed turn toward the OS's tilt

    @property
    def anchored(self) -> bool:
        """Has the OS orientation anchored the estimate (any sample so far)?"""
        return self._anchored

    def update(
        self,
        t: Array,
        gyroscope: Array,
        accelerometer: Array,
        os_orientation: Array | None = None,
    ) -> OrientationBlock:
        t = np.asarray(t, dtype=np.float64)
        previous = t[0] if self._last_t is None else self._last_t
        # np.diff(t, prepend=previous) clipped to [0, MAX_STEP], in fewer array operations
        # (a live batch is a few samples, where each operation's fixed cost dominates).
        dt = np.empty(t.shape[0])
        dt[0] = t[0] - previous
        np.subtract(t[1:], t[:-1], out=dt[1:])
        dt = np.minimum(np.maximum(dt, 0.0), MAX_STEP)
        self._last_t = float(t[-1])
        gyro = np.asarray(gyroscope, dtype=np.float64)
        if not np.isfinite(gyro).all():
            gyro = np.nan_to_num(gyro)
        scaled = np.ascontiguousarray(gyro * (dt / self.settings.sample_time)[:, None])
        accelerometer = np.ascontiguousarray(accelerometer, np.float64)
        rows = _os_rows(os_orientation) if self.settings.os_anchor else None
        if rows is None and not self._anchored:
            out = self._filter.updateBatch(scaled, accelerometer)
            n = t.shape[0]
            # The bias VQF estimates is of the scaled rate; at a steady rate that is the true one.
            return OrientationBlock(
                orientation=np.asarray(out["quat6D"]),
                gyroscope_bias=np.asarray(out["bias"]),
                rest=np.asarray(out["restDetected"], dtype=bool),
                anchored=np.zeros(n, dtype=bool),
            )
        n = t.shape[0]
        if rows is None:  # anchored before: VQF keeps its heading offset, nothing to add
            rows = _OsRows(
                valid=np.zeros(n, dtype=bool),
                unit=np.tile(quat.IDENTITY, (n, 1)),
                north=np.zeros((n, 3)),
            )
        valid, q_os, north = rows.valid, rows.unit, rows.north
        # A zero vector is no magnetometer reading for VQF: rows without the OS's are skipped.
        out = self._filter.updateBatch(scaled, accelerometer, north)
        # Before the first OS row VQF's heading offset is zero: quat9D equals quat6D there.
        orientation = np.asarray(out["quat9D"])
        anchored: Array = np.asarray(self._anchored | (np.cumsum(valid) > 0))
        self._anchored = bool(anchored[-1])
        # Rows before the first OS row stay VQF's 6D output, bit for bit, however cut.
        first = int(np.argmax(anchored))
        if anchored[first] and self.settings.os_tilt:
            orientation = orientation.copy()
            orientation[first:] = self._toward_os_tilt(
                orientation[first:], q_os[first:], valid[first:], dt[first:], gyro[first:]
            )
        return OrientationBlock(
            orientation=orientation,
            gyroscope_bias=np.asarray(out["bias"]),
            rest=np.asarray(out["restDetected"], dtype=bool),
            anchored=np.asarray(anchored, dtype=bool),
        )

    def _toward_os_tilt(
        self, orientation: Array, q_os: Array, valid: Array, dt: Array, gyro: Array
    ) -> Array:
        """``orientation`` turned about horizontal world axes by the low-passed difference
        between its tilt and the OS's (held over rows without the OS's).

        Written out component by component, in the same order on numpy columns (a replay) and
        on Python floats (a live batch of a few samples, where each array operation's fixed cost
        dominates): only +, −, ×, ÷ and √, which both round the same, so the result does not
        depend on how the samples were cut."""
        s = self.settings
        a, b = self._tilt
        if orientation.shape[0] <= SMALL_BLOCK:
            out, a, b = _tilt_rows(
                orientation.tolist(),
                q_os.tolist(),
                valid.tolist(),
                dt.tolist(),
                gyro.tolist(),
                a,
                b,
                s.tilt_tau,
                s.tilt_rate,
            )
            result = np.array(out, dtype=np.float64).reshape(-1, 4)
        else:
            result, a, b = _tilt_columns(
                orientation, q_os, valid, dt, gyro, a, b, s.tilt_tau, s.tilt_rate
            )
        # Flushed to zero before they become subnormal (an OS that agrees exactly, decaying
        # geometrically), whose arithmetic is a hundred times slower.
        self._tilt = (a if abs(a) > 1e-150 else 0.0, b if abs(b) > 1e-150 else 0.0)
        return result


def _tilt_rows(
    orientation: list[list[float]],
    q_os: list[list[float]],
    valid: list[bool],
    dt: list[float],
    gyro: list[list[float]],
    a: float,
    b: float,
    tau: float,
    rate: float,
) -> tuple[list[float], float, float]:
    """:func:`_tilt_columns` on Python floats, row by row, the same operations in order."""
    out: list[float] = []
    for k, (ew, ex, ey, ez) in enumerate(orientation):
        if valid[k]:
            w, x, y, z = q_os[k]
            # d = q ⊗ q_os⁻¹; the OS's up in the estimate's world is R(d)·ẑ.
            dw = ew * w + ex * x + ey * y + ez * z
            dx = ex * w - ew * x - ey * z + ez * y
            dy = ey * w - ew * y + ex * z - ez * x
            dz = ez * w - ew * z - ex * y + ey * x
            target_x = 2.0 * (dy * dz - dw * dx)
            target_y = -2.0 * (dx * dz + dw * dy)
            gx, gy, gz = gyro[k]
            speed = math.sqrt(gx * gx + gy * gy + gz * gz)
            gain = min(1.0, dt[k] / (tau * (1.0 + speed / rate)))
            a += gain * (target_x - a)
            b += gain * (target_y - b)
        norm = math.sqrt(1.0 + (0.25 * a * a + 0.25 * b * b))
        hw, hx, hy = 1.0 / norm, (0.5 * a) / norm, (0.5 * b) / norm
        ow = hw * ew - hx * ex - hy * ey
        ox = hw * ex + hx * ew + hy * ez
        oy = hw * ey - hx * ez + hy * ew
        oz = hw * ez + hx * ey - hy * ex
        r = math.sqrt(ow * ow + ox * ox + oy * oy + oz * oz)
        out += [ow / r, ox / r, oy / r, oz / r]
    return out, a, b


def _tilt_columns(
    orientation: Array,
    q_os: Array,
    valid: Array,
    dt: Array,
    gyro: Array,
    a: float,
    b: float,
    tau: float,
    rate: float,
) -> tuple[Array, float, float]:
    """The estimate turned toward the OS's tilt: (v × ẑ) of the OS's up v = R(q ⊗ q_os⁻¹)·ẑ in
    the estimate's world, low-passed with gain min(1, dt / (tau·(1 + |ω| / rate))), applied
    as the rotation (1, turn/2) normalised (the exponential's to third order; the turn is a
    few degrees) before the estimate."""
    ew, ex, ey, ez = orientation[:, 0], orientation[:, 1], orientation[:, 2], orientation[:, 3]
    w, x, y, z = q_os[:, 0], q_os[:, 1], q_os[:, 2], q_os[:, 3]
    dw = ew * w + ex * x + ey * y + ez * z
    dx = ex * w - ew * x - ey * z + ez * y
    dy = ey * w - ew * y + ex * z - ez * x
    dz = ez * w - ew * z - ex * y + ey * x
    target_x = 2.0 * (dy * dz - dw * dx)
    target_y = -2.0 * (dx * dz + dw * dy)
    gx, gy, gz = gyro[:, 0], gyro[:, 1], gyro[:, 2]
    speed = np.sqrt(gx * gx + gy * gy + gz * gz)
    gain = np.minimum(1.0, dt / (tau * (1.0 + speed / rate)))
    m = gain.shape[0]
    turn_x, turn_y = np.empty(m), np.empty(m)
    tx, ty, g, ok = target_x.tolist(), target_y.tolist(), gain.tolist(), valid.tolist()
    for k in range(m):
        if ok[k]:
            a += g[k] * (tx[k] - a)
            b += g[k] * (ty[k] - b)
        turn_x[k], turn_y[k] = a, b
    norm = np.sqrt(1.0 + (0.25 * turn_x * turn_x + 0.25 * turn_y * turn_y))
    hw, hx, hy = 1.0 / norm, (0.5 * turn_x) / norm, (0.5 * turn_y) / norm
    out = np.empty(orientation.shape)
    out[:, 0] = hw * ew - hx * ex - hy * ey
    out[:, 1] = hw * ex + hx * ew + hy * ez
    out[:, 2] = hw * ey - hx * ez + hy * ew
    out[:, 3] = hw * ez + hx * ey - hy * ex
    o0, o1, o2, o3 = out[:, 0], out[:, 1], out[:, 2], out[:, 3]
    r = np.sqrt(o0 * o0 + o1 * o1 + o2 * o2 + o3 * o3)
    return out / r[:, None], a, b


def offline(
    t: Array,
    gyroscope: Array,
    accelerometer: Array,
    settings: OrientationSettings,
    os_orientation: Array | None = None,
) -> Array:
    """VQF's offline estimate (forward and backward over the whole recording) of every
    sample: (N, 4) device → world. The gyro is scaled by dt / Ts as in
    :class:`FusedOrientation`. With an OS orientation (and ``os_anchor``), its north is the
    magnetometer reading of VQF's 9D estimate, as online: the heading is the OS's, smoothed
    both ways (the tilt is the 6D one: VQF's heading correction does not touch it)."""
    dt = np.minimum(np.maximum(np.diff(t, prepend=t[0]), 0.0), MAX_STEP)
    gyro = np.nan_to_num(np.asarray(gyroscope, dtype=np.float64))
    scaled = np.ascontiguousarray(gyro * (dt / settings.sample_time)[:, None])
    accelerometer = np.ascontiguousarray(accelerometer, np.float64)
    rows = _os_rows(os_orientation) if settings.os_anchor else None
    if rows is None:
        out = vqf.offlineVQF(scaled, accelerometer, None, settings.sample_time)
        return np.asarray(out["quat6D"])
    north = rows.north
    params = {"tauAcc": settings.tau_accelerometer, "tauMag": settings.tau_heading}
    out9 = vqf.offlineVQF(
        scaled, accelerometer, np.ascontiguousarray(north), settings.sample_time, params
    )
    return np.asarray(out9["quat9D"])
