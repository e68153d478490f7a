"""Where the accelerometer sits in the phone, and the pose of the phone rather than of its sensor.

The tracked point. Every position phonepose reports is that of the **reference point**: the
middle of the phone's bottom edge (the edge below the screen, −y end of the device frame, at
half the body's thickness). A user can put that edge against the start of a tape measure.
The accelerometer sits at the **lever arm** ``r`` from it (m, device frame: x to the right of
the screen, y to its top, z out of it); for a 15 cm phone ``r_y`` is about 3–12 cm.

Rigid body (device frame, ω the body rate, α = dω/dt)::

    f_sensor = f_reference + ω × (ω × r) + α × r                                  (1)

Finding r (:func:`fit_lever_arm`). The phone lies flat and is turned by hand about one bottom
corner, then about the other, each corner held still against the table. About a fixed pivot
the pivot's own acceleration is zero, so with ``r_p`` the sensor's offset from the pivot::

    a_measured(t) = R(t)ᵀ g₀ + [ω]ײ r_p + [α]× r_p + noise                       (2)

with ``R(t)`` the rotation since the first sample (integrated gyroscope, bias from the rests)
and ``g₀`` the specific force of gravity in the device frame at the first sample. (2) is linear
in ``g₀``, a constant offset ``b`` and ``r_p``: one least-squares fit over every turning bout
(one r_p per corner) and the rests (g₀ and b only). Each row is (2) integrated over a
:data:`WINDOW` of samples, so α is never differentiated: ∫α dt is the change of ω over the
window (differentiated rates carry the timestamps' jitter into the regressor and bias r toward
0). The gyroscope's bias is the mean over the rests. Turned about z only, r_p's z is not
observable: it is taken as 0 (the sensor at half the thickness, a few mm at most from it) and
its 1σ is that prior's.

The two corners lie on the bottom edge at ∓w/2 from the reference point, so
``r = (r_left + r_right) / 2`` needs no phone size, and ``r_left,x − r_right,x`` measures the
width w between the two pivots (a check against the phone's stated width); their y must agree.

1σ from the residuals: ``Cov = s² τ (AᵀA)⁻¹`` with ``s²`` the residual variance and ``τ`` the
residuals' integrated autocorrelation time in samples (the smoothing and the hand make
neighbouring residuals alike), plus the pivot's placement (:data:`PIVOT_TOLERANCE`) in
quadrature.

Using r (:class:`LeverArmCompensation`, :class:`LeverArmTracker`): (1) is subtracted from the
accelerometer (and the OS's linear acceleration) before any tracker sees the samples, so the
tracker integrates the reference point's motion. α is the backward difference of the gyroscope
(causal, so live and replay agree sample for sample; its integral telescopes to the change of
ω, exactly what the position needs).

Pure numpy: no file, network or asyncio access.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array
from phonepose.core.samples import Samples
from phonepose.core.trackers.base import Tracker, Update

REFERENCE_POINT = "the middle of the phone's bottom edge"
REFERENCE_POINT_KEY = "bottom_edge_middle"  # on the wire: the point the poses are of
SENSOR_POINT_KEY = "accelerometer"  # a trial without a lever-arm fit: the sensor's own path

# --- fit settings ---
SMOOTHING_HALF_WIDTH = 0.08  # s, half-window of the local quadratic fit for ω, α and a
STILL_RATE = 0.06  # rad/s, |ω| under this (smoothed, bias removed) counts as still
TURNING_RATE = 0.35  # rad/s, |ω| over this is turning
BOUT_GAP = 0.8  # s, stillness shorter than this does not end a turning bout
MIN_BOUT_DURATION = 1.0  # s, shorter bouts are ignored
MIN_REST_DURATION = 0.5  # s, stillness this long outside the bouts is a rest (g₀ and b only)
MIN_CORNER_SEPARATION = 0.03  # m, two pivots at least this far apart are two corners
MIN_TURN_PER_CORNER = 5.0 * np.pi / 3.0  # rad, |Δθ| summed over a corner's bouts (300°)
MAX_TILT_DEG = 12.0  # deg, the phone must lie about flat: gravity within this of device z
UNOBSERVED_INFORMATION = 1e-2  # –, an axis with less than this of x's information is fixed
PIVOT_TOLERANCE = 0.0015  # m, ± per axis: how exactly a fingertip holds a corner
MAX_WINDOW_GAP = 0.05  # s, a window with a longer step between readings is not fitted
Z_PRIOR_LIMIT = 0.003  # m, ± the sensor's height over half the thickness when not observed
MAX_EDGE_MISMATCH = 0.005  # m, |r_left,y − r_right,y| above this: the pivots were not corners
MAX_WIDTH_MISMATCH = 0.006  # m, measured width against the stated one


class LeverArmError(ValueError):
    """The recording cannot give a lever arm; the message says what the user should do."""


@dataclass(frozen=True)
class LeverArmFit:
    """The accelerometer's offset from the reference point, with its 1σ."""

    offset: Array  # (3,) m, device frame, sensor − reference point
    sigma: Array  # (3,) m, 1σ per axis (z: the prior's when not observed)
    z_observed: bool  # False: z was fixed at 0 (turns about z only)
    width: float  # m, distance between the two pivots (the phone's width if at the corners)
    width_sigma: float  # m
    edge_mismatch: float  # m, r_left,y − r_right,y: 0 when both pivots lie on the bottom edge
    residual_rms: float  # m/s², of (2) over the fitted samples
    correlation_samples: float  # –, τ: how many samples one independent residual spans
    samples: int  # fitted
    turned_deg: tuple[float, float]  # deg, |Δθ| summed about the left and the right corner
    stated_width: float | None = None  # m, the width the user chose, if any
    warnings: tuple[str, ...] = field(default_factory=tuple)

    @property
    def verdict(self) -> str:
        return "good" if not self.warnings else "check"

    def to_json(self) -> dict[str, Any]:
        return {
            "reference_point": REFERENCE_POINT_KEY,
            "offset_m": [float(v) for v in self.offset],
            "sigma_m": [float(v) for v in self.sigma],
            "z_observed": self.z_observed,
            "width_m": self.width,
            "width_sigma_m": self.width_sigma,
            "stated_width_m": self.stated_width,
            "edge_mismatch_m": self.edge_mismatch,
            "residual_rms_m_s2": self.residual_rms,
            "correlation_samples": self.correlation_samples,
            "samples": self.samples,
            "turned_deg": list(self.turned_deg),
            "warnings": list(self.warnings),
            "verdict": self.verdict,
        }

    @staticmethod
    def from_json(data: dict[str, Any]) -> LeverArmFit:
        """The inverse of :meth:`to_json`; raises KeyError/ValueError/TypeError if malformed."""
        offset = np.asarray(data["offset_m"], dtype=np.float64).reshape(3)
        sigma = np.asarray(data["sigma_m"], dtype=np.float64).reshape(3)
        if not (np.all(np.isfinite(offset)) and np.all(np.isfinite(sigma))):
            raise ValueError("a lever arm must be finite")
        turned = [float(v) for v in data.get("turned_deg", [0.0, 0.0])]
        stated = data.get("stated_width_m")
        return LeverArmFit(
            offset=offset,
            sigma=sigma,
            z_observed=bool(data.get("z_observed", False)),
            width=float(data.get("width_m", float("nan"))),
            width_sigma=float(data.get("width_sigma_m", float("nan"))),
            edge_mismatch=float(data.get("edge_mismatch_m", 0.0)),
            residual_rms=float(data.get("residual_rms_m_s2", float("nan"))),
            correlation_samples=float(data.get("correlation_samples", 1.0)),
            samples=int(data.get("samples", 0)),
            turned_deg=(turned[0], turned[1]) if len(turned) == 2 else (0.0, 0.0),
            stated_width=None if stated is None else float(stated),
            warnings=tuple(str(w) for w in data.get("warnings", [])),
        )


# ------------------------------------------------------------------------------------------
# Shared maths
# ------------------------------------------------------------------------------------------


def skew(vectors: Array) -> Array:
    """(N, 3) → (N, 3, 3): [v]× with [v]× u = v × u."""
    v = np.asarray(vectors, dtype=np.float64)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def lever_matrix(rate: Array, angular_acceleration: Array) -> Array:
    """(N, 3, 3) K with K r = ω × (ω × r) + α × r, eq. (1) (device frame)."""
    omega = skew(rate)
    return np.asarray(omega @ omega + skew(angular_acceleration))


def lever_acceleration(rate: Array, angular_acceleration: Array, offset: Array) -> Array:
    """(N, 3) m/s²: ω × (ω × r) + α × r for the lever arm r (m)."""
    r = np.asarray(offset, dtype=np.float64)
    return np.asarray(np.cross(rate, np.cross(rate, r)) + np.cross(angular_acceleration, r))


def local_quadratic(t: Array, values: Array, half_width: float) -> tuple[Array, Array]:
    """Value and first derivative of a least-squares quadratic fitted around every sample.

    (N,) times (s, any spacing), (N, C) values; each fit uses the samples within
    ``half_width`` s of the sample. Returns (N, C) smoothed values and (N, C) slopes (per s).
    """
    t = np.asarray(t, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    n = t.shape[0]
    spacing = float(np.median(np.diff(t))) if n > 1 else 1.0
    reach = max(2, int(np.ceil(half_width / max(spacing, 1e-6))) + 2)
    offsets = np.arange(-reach, reach + 1)
    index = np.arange(n)[:, None] + offsets[None, :]
    inside = (index >= 0) & (index < n)
    index = np.clip(index, 0, n - 1)
    dt = t[index] - t[:, None]
    weight = (inside & (np.abs(dt) <= half_width)).astype(np.float64)
    scaled = dt / half_width  # conditioning: the powers stay within [−1, 1]
    design = np.stack([np.ones_like(scaled), scaled, scaled * scaled], axis=-1)  # (N, W, 3)
    weighted = design * weight[..., None]
    normal = np.einsum("nwi,nwj->nij", weighted, design)
    normal += np.eye(3) * 1e-9  # a gap leaves fewer than 3 samples: the ridge keeps it solvable
    right = np.einsum("nwi,nwc->nic", weighted, values[index])
    coefficients = np.linalg.solve(normal, right)  # (N, 3, C)
    return coefficients[:, 0, :], coefficients[:, 1, :] / half_width


def _runs(mask: Array) -> list[tuple[int, int]]:
    """[start, stop) index runs where mask is True."""
    padded = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def _correlation_time(residuals: Array, max_lag: int = 60) -> float:
    """Integrated autocorrelation time (samples) of (N, C) residuals, ≥ 1."""
    centred = residuals - residuals.mean(axis=0)
    variance = float(np.sum(centred * centred))
    if variance <= 0.0:
        return 1.0
    tau = 1.0
    for lag in range(1, min(max_lag, centred.shape[0] - 1)):
        rho = float(np.sum(centred[lag:] * centred[:-lag])) / variance
        if rho <= 0.0:
            break
        tau += 2.0 * rho
    return tau


# ------------------------------------------------------------------------------------------
# The fit
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Prepared:
    rate: Array  # (N, 3) rad/s, smoothed, bias removed
    angular_acceleration: Array  # (N, 3) rad/s²
    accelerometer: Array  # (N, 3) m/s², smoothed
    gravity_matrix: Array  # (N, 3, 3) R(t)ᵀ: g₀ → the device frame at t
    bouts: list[tuple[int, int]]
    still: Array  # (N,) bool
    t: Array  # (N,) s
    raw_rate: Array  # (N, 3) rad/s, bias removed, not smoothed
    raw_accelerometer: Array  # (N, 3) m/s²


def fresh_readings(accelerometer: Array, gyroscope: Array) -> NDArray[np.bool_]:
    """(N,) False where a sample repeats the previous one exactly while the phone turns.

    A browser fires motion events on its own clock and fills each with the sensors' latest
    readings, so when readings come late it repeats the last ones (sample and hold). A turning
    phone's rounded readings never repeat all six values; held, they would say the phone kept
    its rate and its tangential acceleration for the whole hold, with no angular acceleration.
    Still, repeats are real readings (the rounding step is larger than the noise) and are kept.
    """
    repeated = np.zeros(accelerometer.shape[0], dtype=bool)
    repeated[1:] = np.all(accelerometer[1:] == accelerometer[:-1], axis=1) & np.all(
        gyroscope[1:] == gyroscope[:-1], axis=1
    )
    still = np.linalg.norm(gyroscope - np.median(gyroscope, axis=0), axis=1) < STILL_RATE
    return np.asarray(~(repeated & ~still))


def _prepare(t: Array, accelerometer: Array, gyroscope: Array) -> _Prepared:
    raw_rate, _ = local_quadratic(t, gyroscope, SMOOTHING_HALF_WIDTH)
    still = np.linalg.norm(raw_rate - np.median(raw_rate, axis=0), axis=1) < STILL_RATE
    bias = gyroscope[still].mean(axis=0) if np.count_nonzero(still) >= 10 else np.zeros(3)
    rate, angular_acceleration = local_quadratic(t, gyroscope - bias, SMOOTHING_HALF_WIDTH)
    smoothed_accelerometer, _ = local_quadratic(t, accelerometer, SMOOTHING_HALF_WIDTH)
    dt = np.diff(t, prepend=t[0])
    # Entry k: the device at t_k relative to t_0, the rate over each step the mean of its two
    # ends (the trapezoid: a step across a gap left by held readings stays second order).
    unbiased = gyroscope - bias
    step_rate = np.vstack([np.zeros((1, 3)), 0.5 * (unbiased[1:] + unbiased[:-1])])
    relative = quat.integrate_gyroscope(quat.IDENTITY, step_rate, dt)
    gravity_matrix = np.transpose(quat.to_matrix(relative), (0, 2, 1))
    turning = np.linalg.norm(rate, axis=1) > TURNING_RATE
    bouts: list[tuple[int, int]] = []
    for start, stop in _runs(turning):
        if bouts and t[start] - t[bouts[-1][1] - 1] < BOUT_GAP:
            bouts[-1] = (bouts[-1][0], stop)
        else:
            bouts.append((start, stop))
    bouts = [(a, b) for a, b in bouts if t[b - 1] - t[a] >= MIN_BOUT_DURATION]
    # Rests: long runs of stillness outside the bouts (a swing's reversal is still for an
    # instant, with the largest α of all).
    slow = np.linalg.norm(rate, axis=1) < STILL_RATE
    for start, stop in bouts:
        slow[start:stop] = False
    still = np.zeros_like(slow)
    for start, stop in _runs(slow):
        if t[stop - 1] - t[start] >= MIN_REST_DURATION:
            still[start:stop] = True
    return _Prepared(
        rate,
        angular_acceleration,
        smoothed_accelerometer,
        gravity_matrix,
        bouts,
        still,
        t,
        gyroscope - bias,
        accelerometer,
    )


def _solve(
    prepared: _Prepared, groups: list[list[tuple[int, int]]], fit_z: bool
) -> tuple[Array, Array, Array, NDArray[np.intp]]:
    """Least squares of (2) with a constant accelerometer offset b (what a calibration left):
    parameters [g₀ (3), b (3), r_p per group (2 or 3)], their (AᵀA)⁻¹, the residuals (M, 3)
    and the fitted sample indices. g₀'s and b's z are one column when the turns are about z only:
    the pseudo-inverse takes the least-norm split, which leaves r_p as it is."""
    axes = 3 if fit_z else 2
    per_group = axes
    rows: list[Array] = []
    targets: list[Array] = []
    indices: list[NDArray[np.intp]] = []
    columns = _CONSTANTS + per_group * len(groups)
    last = prepared.t.shape[0] - 1

    def window_rows(first: int, stop: int, column: int | None) -> None:
        for i in range(first, stop, _window_samples(prepared.t)):
            j = min(i + _window_samples(prepared.t), stop, last)
            if j - i < 2:
                continue
            dt = prepared.t[i + 1 : j + 1] - prepared.t[i:j]
            if float(np.max(dt)) > MAX_WINDOW_GAP:
                continue  # readings were missing (or held, see fresh_readings): not this window
            span = float(np.sum(dt))
            block = np.zeros((3, columns))
            block[:, 0:3] = np.einsum("k,kij->ij", dt, prepared.gravity_matrix[i:j]) / span
            block[:, 3:6] = np.eye(3)
            if column is not None:
                omega = skew(prepared.raw_rate[i:j])
                centripetal = np.einsum("k,kij->ij", dt, omega @ omega)
                tangential = skew(prepared.raw_rate[j] - prepared.raw_rate[i])
                block[:, column : column + axes] = ((centripetal + tangential) / span)[:, :axes]
            rows.append(block)
            targets.append(dt @ prepared.raw_accelerometer[i:j] / span)
            indices.append(np.array([i], dtype=np.intp))

    for group_index, group in enumerate(groups):
        for start, stop in group:
            window_rows(start, stop, _CONSTANTS + per_group * group_index)
    for start, stop in _runs(prepared.still):
        window_rows(start, stop, None)
    design = np.vstack(rows)
    target = np.concatenate(targets)
    normal = design.T @ design
    inverse = np.asarray(np.linalg.pinv(normal), dtype=np.float64)
    parameters = inverse @ (design.T @ target)
    residuals = (target - design @ parameters).reshape(-1, 3)
    return parameters, inverse, residuals, np.concatenate(indices)


_CONSTANTS = 6  # g₀ and b
WINDOW = 0.2  # s, (2) is fitted to its integral over windows this long (see _solve)


def _window_samples(t: Array) -> int:
    spacing = float(np.median(np.diff(t))) if t.shape[0] > 1 else WINDOW
    return max(3, round(WINDOW / max(spacing, 1e-6)))


def _turned(prepared: _Prepared, t: Array, group: list[tuple[int, int]]) -> float:
    total = 0.0
    for start, stop in group:
        total += float(np.sum(np.abs(prepared.rate[start:stop, 2]) * np.diff(t[start : stop + 1])))
    return total if np.isfinite(total) else 0.0


def fit_lever_arm(
    t: Array,
    accelerometer: Array,
    gyroscope: Array,
    *,
    stated_width: float | None = None,
) -> LeverArmFit:
    """The lever arm from turns about the two bottom corners (see the module's text).

    ``accelerometer`` (m/s², calibrated if a calibration exists) and ``gyroscope`` (rad/s),
    device frame; ``stated_width`` (m): the phone's width as the user gave it, checked against
    the measured one. Raises :class:`LeverArmError` when the motion is not what is asked.
    """
    t = np.asarray(t, dtype=np.float64)
    accelerometer = np.asarray(accelerometer, dtype=np.float64)
    gyroscope = np.asarray(gyroscope, dtype=np.float64)
    if t.shape[0] < 60 or not np.all(np.isfinite(gyroscope)):
        raise LeverArmError("the recording needs a gyroscope and several seconds of turning")
    mean_up = np.median(accelerometer, axis=0)
    tilt = np.degrees(np.arccos(np.clip(mean_up[2] / np.linalg.norm(mean_up), -1.0, 1.0)))
    if tilt > MAX_TILT_DEG:
        raise LeverArmError(f"the phone was tilted {tilt:.0f}°; lay it flat, screen up, on a table")
    # The end of the last sample's interval for _turned's diff.
    fresh = fresh_readings(accelerometer, gyroscope)
    t, accelerometer, gyroscope = t[fresh], accelerometer[fresh], gyroscope[fresh]
    t_ext = np.concatenate([t, [t[-1] + (t[-1] - t[-2])]])
    prepared = _prepare(t, accelerometer, gyroscope)
    if not prepared.bouts:
        raise LeverArmError("no turning was found; turn the phone about a bottom corner")
    # Pass 1: one pivot per bout, to tell the corners apart.
    parameters, _, _, _ = _solve(prepared, [[bout] for bout in prepared.bouts], fit_z=False)
    pivots_x = parameters[_CONSTANTS::2]
    order = np.argsort(pivots_x)
    gaps = np.diff(pivots_x[order])
    if gaps.size == 0 or float(gaps.max()) < MIN_CORNER_SEPARATION:
        raise LeverArmError(
            "the turns were all about one point; turn about the bottom-left corner, "
            "then about the bottom-right corner"
        )
    split = int(np.argmax(gaps)) + 1
    right = [prepared.bouts[i] for i in sorted(order[:split])]  # r_p,x smaller: right corner
    left = [prepared.bouts[i] for i in sorted(order[split:])]
    turned = (_turned(prepared, t_ext, left), _turned(prepared, t_ext, right))
    for name, angle in zip(("left", "right"), turned, strict=True):
        if angle < MIN_TURN_PER_CORNER:
            raise LeverArmError(
                f"too little turning about the bottom-{name} corner "
                f"({np.degrees(angle):.0f}° of {np.degrees(MIN_TURN_PER_CORNER):.0f}°)"
            )
    # Pass 2: one pivot per corner; z only if the turns observe it.
    parameters, inverse, residuals, _ = _solve(prepared, [left, right], fit_z=True)
    information = np.diag(np.linalg.pinv(inverse))
    first = _CONSTANTS
    fit_z = bool(
        information[first + 2] > UNOBSERVED_INFORMATION * information[first]
        and information[first + 5] > UNOBSERVED_INFORMATION * information[first + 3]
    )
    if not fit_z:
        parameters, inverse, residuals, _ = _solve(prepared, [left, right], fit_z=False)
    axes = 3 if fit_z else 2
    count = residuals.shape[0]
    tau = _correlation_time(residuals)
    variance = float(np.sum(residuals * residuals)) / max(residuals.size - parameters.size, 1)
    covariance = variance * tau * inverse
    # r = (r_left + r_right) / 2 and w = r_left,x − r_right,x as linear maps of the parameters.
    mean_map = np.zeros((axes, parameters.size))
    width_map = np.zeros(parameters.size)
    edge_map = np.zeros(parameters.size)
    for axis in range(axes):
        mean_map[axis, first + axis] = 0.5
        mean_map[axis, first + axes + axis] = 0.5
    width_map[first], width_map[first + axes] = 1.0, -1.0
    edge_map[first + 1], edge_map[first + 1 + axes] = 1.0, -1.0
    offset = np.zeros(3)
    offset[:axes] = mean_map @ parameters
    pivot_variance = PIVOT_TOLERANCE**2 / 3.0  # uniform ± tolerance, per corner and axis
    sigma = np.full(3, Z_PRIOR_LIMIT / np.sqrt(3.0))
    sigma[:axes] = np.sqrt(
        np.clip(np.diag(mean_map @ covariance @ mean_map.T), 0.0, None) + pivot_variance / 2.0
    )
    width = float(width_map @ parameters)
    width_sigma = float(np.sqrt(max(float(width_map @ covariance @ width_map), 0.0)))
    edge_mismatch = float(edge_map @ parameters)
    warnings: list[str] = []
    if abs(edge_mismatch) > MAX_EDGE_MISMATCH:
        warnings.append(
            f"the two pivots are {abs(edge_mismatch) * 1000:.0f} mm apart along the phone's "
            "length: hold each bottom corner itself, not a point along the side"
        )
    if stated_width is not None and abs(width - stated_width) > MAX_WIDTH_MISMATCH:
        warnings.append(
            f"the pivots are {width * 1000:.0f} mm apart but the phone is "
            f"{stated_width * 1000:.0f} mm wide: hold the corners themselves"
        )
    return LeverArmFit(
        offset=offset,
        sigma=sigma,
        z_observed=fit_z,
        width=width,
        width_sigma=width_sigma,
        edge_mismatch=edge_mismatch,
        residual_rms=float(np.sqrt(np.mean(residuals * residuals))),
        correlation_samples=tau,
        samples=count,
        turned_deg=(float(np.degrees(turned[0])), float(np.degrees(turned[1]))),
        stated_width=stated_width,
        warnings=tuple(warnings),
    )


# ------------------------------------------------------------------------------------------
# The compensation
# ------------------------------------------------------------------------------------------


@dataclass
class CompensationState:
    """The previous sample, for the backward difference that gives α."""

    t: float | None = None  # s
    rate: Array = field(default_factory=lambda: np.zeros(3))  # rad/s, device frame


def compensate(
    samples: Samples, offset: Array, state: CompensationState
) -> tuple[Samples, CompensationState]:
    """Samples as an accelerometer at the reference point would give them, eq. (1) removed.

    The gyroscope and orientation are unchanged; where a gyroscope reading is missing the
    sample is left as it is. Blocks fed in order give the same result however they are cut.
    """
    n = len(samples)
    if n == 0:
        return samples, state
    rate = samples.gyroscope
    valid = np.all(np.isfinite(rate), axis=1)
    filled = np.where(valid[:, None], rate, 0.0)
    previous_rate = np.vstack([state.rate[None, :], filled[:-1]])
    previous_t = np.concatenate([[samples.t[0] if state.t is None else state.t], samples.t[:-1]])
    dt = samples.t - previous_t
    previous_valid = np.concatenate([[state.t is not None], valid[:-1]])
    usable = valid & previous_valid & (dt > 0.0)
    angular_acceleration = np.where(
        usable[:, None], (filled - previous_rate) / np.where(dt > 0.0, dt, 1.0)[:, None], 0.0
    )
    extra = np.where(valid[:, None], lever_acceleration(filled, angular_acceleration, offset), 0.0)
    out = Samples(
        t=samples.t,
        accelerometer=samples.accelerometer - extra,
        gyroscope=samples.gyroscope,
        os_orientation=samples.os_orientation,
        linear_acceleration=samples.linear_acceleration - extra,
    )
    last = CompensationState(t=float(samples.t[-1]), rate=filled[-1].copy())
    if not valid[-1]:
        last = CompensationState(t=None, rate=np.zeros(3))
    return out, last


class LeverArmCompensation:
    """Holds the state of :func:`compensate` for a stream of sample blocks."""

    def __init__(self, offset: Array) -> None:
        self.offset = np.asarray(offset, dtype=np.float64).reshape(3)
        self.state = CompensationState()

    def apply(self, samples: Samples) -> Samples:
        out, self.state = compensate(samples, self.offset, self.state)
        return out


class LeverArmTracker(Tracker):
    """Any tracker fed compensated samples: its poses are of the reference point."""

    def __init__(self, inner: Tracker, offset: Array) -> None:
        self.inner = inner
        self.compensation = LeverArmCompensation(offset)
        self.name = inner.name
        self.description = inner.description
        self.version = inner.version

    @property
    def orientation_source(self) -> str:
        return self.inner.orientation_source

    @property
    def heading_source(self) -> str:
        return self.inner.heading_source

    def update(self, samples: Samples) -> Update:
        return self.inner.update(self.compensation.apply(samples))

    def track(self, samples: Samples) -> Update:
        return self.inner.track(self.compensation.apply(samples))

    @property
    def revision_due(self) -> bool:
        return self.inner.revision_due

    def revise(self) -> Update:
        return self.inner.revise()

    def finish(self) -> Update:
        return self.inner.finish()

    @property
    def notes(self) -> list[str]:
        return self.inner.notes


def offset_of(summary: dict[str, Any] | None) -> Array | None:
    """The lever arm a calibration summary carries (``summary["lever_arm"]``), or None."""
    if not summary or not isinstance(summary.get("lever_arm"), dict):
        return None
    try:
        return LeverArmFit.from_json(summary["lever_arm"]).offset
    except (KeyError, ValueError, TypeError):
        return None


def describe(fit: LeverArmFit) -> str:
    """One line for the phone and the trial pages: the offset, its 1σ, the width check."""
    x, y, _ = (1000.0 * v for v in fit.offset)
    sx, sy, _ = (1000.0 * v for v in fit.sigma)
    text = (
        f"sensor at x {x:+.1f} ± {sx:.1f} mm, y {y:+.1f} ± {sy:.1f} mm from {REFERENCE_POINT}"
        f"{'' if fit.z_observed else ' (z taken as half the thickness)'}; the corners were "
        f"{1000.0 * fit.width:.0f} mm apart"
    )
    return text + "".join(f"; {warning}" for warning in fit.warnings)


def with_lever_arm(tracker: Tracker, offset: Array | None) -> Tracker:
    """The tracker itself without a lever arm (it tracks the sensor, as before), else wrapped."""
    return tracker if offset is None else LeverArmTracker(tracker, offset)
