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
  ``tilt_tau · (1 + |ω| / tilt_rate)``, by ``tilt_weight`` (0.9) of that difference: at
  walking rates it mostly follows the OS, whose fast wobble the low-pass smooths, and keeps a
  tenth of VQF's own tilt, whose slow errors differ from the OS's; on fast turns it keeps the
  gyro-integrated tilt, where the OS lags. On the three real walks (Tyrex) the live tilt is
  0.94–0.98× the OS's at both grades.
- gyro bias: a gyro whose bias is beyond VQF's own estimate's reach (an uncalibrated one: the
  Tyrex phone's is 4°/s off, VQF clips its estimate at 2°/s) is corrected by the bias the OS
  orientation shows, the gyro's mean disagreement with the OS's turns (``_os_bias_rows``);
  VQF's tilt there goes from 5.4–6.2° to 1.9–2.3°, which is what lets the tilt lean on it.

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
    # The tilt's blend toward the OS (see the module's docstring). Fitted on the three Tyrex
    # walks at both grades (the live tilt against the OS's, whole walk and after 10 s) and on
    # the simulated families (seeds 0–19, the live tilt): 0.1–0.3 s and 0.85–0.95 all give
    # 0.91–0.99× the OS's tilt on the six walks and the families within ±0.7 % of 0.03 s and 1
    # but for free waving (0.70–0.88×); 0.5–1 s loses the phoning walk (1.01–1.05×). With VQF's
    # tilt far off the OS's (5–6° against 2.2–2.4°, an uncalibrated gyro before the bias below),
    # 0.03 s and 1 (eskf-9) were needed; with the bias VQF's tilt is 0.94–1.21× the OS's.
    tilt_tau: float = 0.1  # s, the OS tilt's low-pass time constant when still
    tilt_rate: float = 0.5  # rad/s, the rotation rate at which that time constant doubles
    # –, the share of the low-passed turn toward the OS's tilt applied: VQF keeps the rest, so
    # the estimate averages two tilts whose slow errors (walking accelerations) differ.
    tilt_weight: float = 0.9
    # The gyro's bias from its disagreement with the OS orientation (``_os_bias_rows``), for a
    # gyro whose bias VQF cannot reach: the Tyrex Nexus 5's uncalibrated gyro is 4°/s off,
    # beyond VQF's 2°/s clip, where VQF online keeps 5.4–6.2° of tilt (1.9–2.3° with this bias).
    os_bias: bool = True
    # s, the estimate's averaging time (a running mean until then). On the Tyrex walks 10–30 s
    # make the heading 2–5 % worse (its noise), 100 s and longer alike: the bias of a phone's
    # gyro drifts over minutes (temperature), so 100.
    os_bias_tau: float = 100.0
    # rad/s: a window's disagreement above this is no bias (the OS's start, a reset of its
    # estimate): on the Tyrex walks the OS's first 0.25 s disagrees by 1.2–1.9 rad/s, the other
    # windows by at most 0.3 (99 % below 0.23, the bias itself 0.07).
    os_bias_gate: float = 0.35
    os_bias_window: float = 0.25  # s, the disagreement is summed over windows this long
    os_bias_skip: float = 1.0  # s, no reading until this long after the first OS value
    # The estimate replaces VQF's own bias (zeroed, its estimation while moving stopped) once
    # at least ``os_bias_handover`` has been compared and the estimate's norm is at least
    # ``os_bias_least`` + ``os_bias_slack`` / (time compared): beyond VQF's reach (its clip,
    # VQF's default biasClip of 2°/s) by more than the OS's own error can fake (the readings
    # telescope: the mean's error is the OS's error difference over the time compared, a few
    # degrees: 0.05 rad). A calibrated gyro, a browser's (the simulated phones' ≤ 1.7°/s),
    # keeps VQF's estimate; the families' live tilt with 0.05 is that of no OS bias within
    # 0.4 %, with 0 (hand over whenever beyond 2°/s) up to 2.3 % worse. And only where the OS
    # agrees with the gyro: at least ``os_bias_agree`` of the time compared kept by the gate
    # (the Tyrex walks ~99 %; a simulated shoe's, whose OS lags its 10 rad/s swings, ~35–50 %:
    # its readings are what the gate leaves, biased, and handed over 16 of 32 simulated walks
    # a wrong bias without this, 1 of 32 with it).
    os_bias_handover: float = 1.0  # s
    os_bias_least: float = 2.0 * math.pi / 180.0  # rad/s
    os_bias_slack: float = 0.05  # rad
    os_bias_agree: float = 0.9  # –, the least share of the time compared that the gate kept
    os_bias_exclusive: bool = True  # VQF's estimation while moving stops at the handover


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
        self._os_bias = _OsBiasState()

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
        accelerometer = np.ascontiguousarray(accelerometer, np.float64)
        rows = _os_rows(os_orientation) if self.settings.os_anchor else None
        if rows is None and not self._anchored:
            scaled = np.ascontiguousarray(gyro * (dt / self.settings.sample_time)[:, None])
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
        handover: int | None = None
        if self.settings.os_bias:
            os_bias, handover = _os_bias_rows(
                self._os_bias, t, gyro, dt, q_os, valid, self.settings
            )
            gyro = gyro - os_bias
        scaled = np.ascontiguousarray(gyro * (dt / self.settings.sample_time)[:, None])
        # A zero vector is no magnetometer reading for VQF: rows without the OS's are skipped.
        out = self._update_filter(scaled, accelerometer, north, handover)
        bias = np.asarray(out["bias"])
        if self.settings.os_bias:
            bias = bias + os_bias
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
            gyroscope_bias=bias,
            rest=np.asarray(out["restDetected"], dtype=bool),
            anchored=np.asarray(anchored, dtype=bool),
        )

    def _update_filter(
        self, scaled: Array, accelerometer: Array, north: Array, handover: int | None
    ) -> dict[str, Array]:
        """VQF's 9D update of a block. At the OS bias's handover row VQF's own bias estimate
        is zeroed and its estimation while moving stops (the OS's bias is subtracted from
        then on; at rests VQF still estimates what is left): one ``updateBatch`` before that
        row, one from it (VQF steps row by row, so the split changes nothing else)."""
        if handover is None:
            return dict(self._filter.updateBatch(scaled, accelerometer, north))
        parts = []
        if handover > 0:
            parts.append(
                self._filter.updateBatch(
                    scaled[:handover], accelerometer[:handover], north[:handover]
                )
            )
        self._filter.setBiasEstimate(np.zeros(3))
        if self.settings.os_bias_exclusive:
            self._filter.setMotionBiasEstEnabled(False)
        parts.append(
            self._filter.updateBatch(scaled[handover:], accelerometer[handover:], north[handover:])
        )
        if len(parts) == 1:
            return dict(parts[0])
        return {
            key: np.concatenate([np.asarray(part[key]) for part in parts])
            for key in ("quat9D", "bias", "restDetected")
        }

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
                s.tilt_weight,
            )
            result = np.array(out, dtype=np.float64).reshape(-1, 4)
        else:
            result, a, b = _tilt_columns(
                orientation,
                q_os,
                valid,
                dt,
                gyro,
                a,
                b,
                s.tilt_tau,
                s.tilt_rate,
                s.tilt_weight,
            )
        # Flushed to zero before they become subnormal (an OS that agrees exactly, decaying
        # geometrically), whose arithmetic is a hundred times slower.
        self._tilt = (a if abs(a) > 1e-150 else 0.0, b if abs(b) > 1e-150 else 0.0)
        return result


@dataclass
class _OsBiasState:
    """The OS-derived gyro bias estimate between blocks."""

    bias: tuple[float, float, float] = (0.0, 0.0, 0.0)  # rad/s, device frame
    elapsed: float = 0.0  # s, the time compared so far (the running mean's length)
    compared: float = 0.0  # s, that and the time of the windows the gate left out
    previous: tuple[float, float, float, float] | None = None  # the last row's OS value
    window: float = math.nan  # the current window's index, floor(t / os_bias_window)
    start: float = math.nan  # s, the first OS value's time
    applied: bool = False  # the handover has happened: the estimate is the gyro's bias
    pending: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # its Σ(ω·dt − turn), Σdt


def _os_bias_rows(
    state: _OsBiasState,
    t: Array,
    gyro: Array,
    dt: Array,
    q_os: Array,
    valid: Array,
    settings: OrientationSettings,
) -> tuple[Array, int | None]:
    """The gyro bias to subtract at each row (zero until the handover), from the gyro's
    disagreement with the OS orientation, and the handover's row when it falls in this block.

    Each row whose OS value and the previous row's are both valid gives the disagreement
    ω·dt − turn, where the OS's turn is the rotation vector of q_prev⁻¹ ⊗ q to first order
    (2·its vector part, the sign of its scalar part: the turn of one sample is a few degrees).
    Summed over windows of ``os_bias_window`` seconds of sample time (t's own, so the windows
    do not depend on how blocks are cut) and divided by the summed dt, it is one reading of the
    bias (device frame; a page that holds the last OS value adds a zero turn and the next row
    the turn of two: the sum is the same). The OS integrates a calibrated gyro and corrects its
    own drift, so its turns are the true ones on average and its lag and noise telescope away.
    The readings are averaged by a first-order low-pass of time constant ``os_bias_tau`` (a
    running mean until that much time has been compared); a reading above ``os_bias_gate``
    (a reset of the OS's estimate) is left out, and so is every reading before ``os_bias_skip``
    after the first OS value (the OS's own start). The estimate changes at a window's end.
    It is applied from the handover on (see ``OrientationSettings``); before, VQF's own serves.

    The differences are numpy columns (the same operation on each element whatever the cut),
    the sums sequential in row order, so the result does not depend on how blocks are cut."""
    tau, gate, length = settings.os_bias_tau, settings.os_bias_gate, settings.os_bias_window
    n = t.shape[0]
    if math.isnan(state.start):
        state.start = float(t[int(np.argmax(valid))])  # the block has an OS value
    least, slack, agree = settings.os_bias_least, settings.os_bias_slack, settings.os_bias_agree
    settled = state.start + settings.os_bias_skip
    handover = settings.os_bias_handover
    applied, handover_row = state.applied, None
    previous_q = np.empty((n, 4))
    previous_ok = np.empty(n, dtype=bool)
    previous_q[1:], previous_ok[1:] = q_os[:-1], valid[:-1]
    if state.previous is None:
        previous_q[0], previous_ok[0] = quat.IDENTITY, False
    else:
        previous_q[0], previous_ok[0] = state.previous, True
    last_w, last_x, last_y, last_z = q_os[-1].tolist()
    state.previous = (last_w, last_x, last_y, last_z) if valid[-1] else None
    pw, px, py, pz = previous_q[:, 0], previous_q[:, 1], previous_q[:, 2], previous_q[:, 3]
    w, x, y, z = q_os[:, 0], q_os[:, 1], q_os[:, 2], q_os[:, 3]
    rw = pw * w + px * x + py * y + pz * z
    two = np.where(rw >= 0.0, 2.0, -2.0)
    disagreement = gyro * dt[:, None]
    disagreement[:, 0] -= two * (pw * x - px * w - py * z + pz * y)
    disagreement[:, 1] -= two * (pw * y - py * w - pz * x + px * z)
    disagreement[:, 2] -= two * (pw * z - pz * w - px * y + py * x)
    usable = previous_ok & valid & (t >= settled)
    windows = np.floor(t / length)
    bx, by, bz = state.bias
    elapsed, current, compared = state.elapsed, state.window, state.compared
    sx, sy, sz, st = state.pending
    # The bias applied from each row on where it changes (the handover, a window's end).
    changes: list[tuple[int, float, float, float]] = [
        (0, bx, by, bz) if applied else (0, 0.0, 0.0, 0.0)
    ]
    # Runs of rows in one window; each run's usable rows are summed onto the window's sums
    # in row order (a sequential accumulate, whatever the cut), and a window's reading is
    # taken at the first row of the next.
    edges = np.flatnonzero(np.diff(windows)) + 1
    run_starts = [0, *edges.tolist()]
    run_stops = [*edges.tolist(), n]
    for k, stop in zip(run_starts, run_stops, strict=True):
        window = float(windows[k])
        if window != current:
            compared += st
            if st > 0.0 and sx * sx + sy * sy + sz * sz <= (gate * st) * (gate * st):
                elapsed += st
                gain = st / min(tau, elapsed)
                bx += gain * (sx / st - bx)
                by += gain * (sy / st - by)
                bz += gain * (sz / st - bz)
                if (
                    not applied
                    and elapsed >= handover
                    and elapsed >= agree * compared
                    and math.sqrt(bx * bx + by * by + bz * bz) >= least + slack / elapsed
                ):
                    applied, handover_row = True, k
                if applied:
                    changes.append((k, bx, by, bz))
            current, sx, sy, sz, st = window, 0.0, 0.0, 0.0, 0.0
        rows = np.flatnonzero(usable[k:stop]) + k
        if rows.size:
            sums = np.add.accumulate(
                np.vstack([[sx, sy, sz, st], np.column_stack([disagreement[rows], dt[rows]])]),
                axis=0,
            )[-1]
            sx, sy, sz, st = (float(v) for v in sums)
    state.bias, state.elapsed, state.window = (bx, by, bz), elapsed, current
    state.compared = compared
    state.pending, state.applied = (sx, sy, sz, st), applied
    starts = [change[0] for change in changes] + [n]
    values = np.array([change[1:] for change in changes], dtype=np.float64)
    out = np.repeat(values, np.diff(starts), axis=0)
    return out, handover_row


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
    weight: float,
) -> tuple[list[float], float, float]:
    """:func:`_tilt_columns` on Python floats, row by row, the same operations in order."""
    out: list[float] = []
    for k, (ew, ex, ey, ez) in enumerate(orientation):
        gx, gy, gz = gyro[k]
        if valid[k]:
            w, x, y, z = q_os[k]
            # d = q ⊗ q_os⁻¹; the OS's up in the estimate's world is R(d)·ẑ.
            dw = ew * w + ex * x + ey * y + ez * z
            dx = ex * w - ew * x - ey * z + ez * y
            dy = ey * w - ew * y + ex * z - ez * x
            dz = ez * w - ew * z - ex * y + ey * x
            target_x = 2.0 * (dy * dz - dw * dx)
            target_y = -2.0 * (dx * dz + dw * dy)
            speed = math.sqrt(gx * gx + gy * gy + gz * gz)
            gain = min(1.0, dt[k] / (tau * (1.0 + speed / rate)))
            a += gain * (target_x - a)
            b += gain * (target_y - b)
        ta, tb = weight * a, weight * b
        norm = math.sqrt(1.0 + (0.25 * ta * ta + 0.25 * tb * tb))
        hw, hx, hy = 1.0 / norm, (0.5 * ta) / norm, (0.5 * tb) / norm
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
    weight: float,
) -> tuple[Array, float, float]:
    """The estimate turned toward the OS's tilt: (v × ẑ) of the OS's up v = R(q ⊗ q_os⁻¹)·ẑ in
    the estimate's world, low-passed with gain min(1, dt / (tau·(1 + |ω| / rate))), applied
    as the rotation (1, turn/2) normalised (the exponential's to third order; the turn is a
    few degrees) before the estimate."""
    ew, ex, ey, ez = orientation[:, 0], orientation[:, 1], orientation[:, 2], orientation[:, 3]
    w, x, y, z = q_os[:, 0], q_os[:, 1], q_os[:, 2], q_os[:, 3]
    gx, gy, gz = gyro[:, 0], gyro[:, 1], gyro[:, 2]
    dw = ew * w + ex * x + ey * y + ez * z
    dx = ex * w - ew * x - ey * z + ez * y
    dy = ey * w - ew * y + ex * z - ez * x
    dz = ez * w - ew * z - ex * y + ey * x
    target_x = 2.0 * (dy * dz - dw * dx)
    target_y = -2.0 * (dx * dz + dw * dy)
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
    turn_x, turn_y = weight * turn_x, weight * turn_y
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
