"""Accelerometer calibration from still poses: the thesis's four-pose method and a |a| = g fit.

Model (Carlson 2018, section 5.3.1, eq. 5.3.1 rewritten with b = K·i)::

    c = K (u − i)        here: calibrated = gain · (raw − bias)

with ``u`` the raw reading and ``c`` the calibrated specific force, both m/s², device frame
(x right of the screen, y to its top, z out of it). ``bias`` (the thesis's ``i``) is the reading
at zero specific force; ``gain`` (the thesis's ``K``) is diagonal, or a full symmetric 3×3 matrix
when enough well-spread poses allow it.

Sign convention. The thesis (Unity) reads −1 g on an axis pointing up; phonepose (W3C/Android)
reads +g: lying face up a_z ≈ +9.81 m/s², standing on the bottom edge a_y ≈ +g, standing on
the left edge (right edge up) a_x ≈ +g. Every equation below is the thesis's with −1 g → +g.

Two methods, both fed the mean reading of each still pose:

- :func:`four_pose`, the thesis's sequence (section 5.3.3): face up, bottom edge, left edge,
  face up again. It assumes each pose is exact, so a placement tilt θ shows up as a bias error
  of about g·sin θ (2° → 34 mg) on the axes assumed horizontal. Kept as the thesis wrote it.
- :func:`six_face`, a Levenberg-Marquardt fit of |gain·(u − bias)| = g over ≥ 6 distinct poses
  (ideally both signs of every axis). Placement does not matter, only that the poses are still
  and spread out; :data:`MAX_CONDITION` bounds how badly spread they may be.

- :func:`partial_fit`, the same fit over the parameters fewer or worse-spread poses determine
  (:func:`determined_parameters`): an axis seen up and down gets its gain and bias, an axis
  seen on one side only its bias (its gain stays 1), an axis never seen up or down neither.
  What keeps the identity's values is named in ``kept_defaults`` and ``note``.

:func:`calibrate` finds the still poses in a recording itself (:func:`find_static_intervals`:
held 1.5 s or more between hand moves, a hand's tremor, the browser's rounding and an
uncalibrated gyroscope's bias allowed), picks the method and refuses with a
:class:`CalibrationError` that says what is missing. Every pose reports its |a| − g residual
(mg) before and after the calibration.

Pure numpy: no file, web or asyncio imports.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from phonepose.core.quaternion import Array

Mask = NDArray[np.bool_]

GRAVITY = 9.80665  # m/s², standard gravity; pass the local g where it is known
MILLI_G = 1e-3  # mg per g

# --- Static-interval detection defaults (see find_static_intervals) ---
STATIC_WINDOW_S = 0.5  # s, moving window for the standard deviations and the rate RMS
# m/s², per-axis and |a| moving std at rest. A phone on a table gives 0.01-0.04; a browser's
# rounding to 0.1 m/s² at 60 Hz gives 0.03-0.06; a hand steadying the phone on its edge
# (tremor) 0.05-0.12; a hand holding it in the air 0.15-0.5, moving it 1 and more.
ACCELEROMETER_STD_LIMIT = 0.15
# rad/s (≈ 2.9 °/s), RMS over the window of |ω − ω_rest|, where ω_rest is the median rate
# while the accelerometer is quiet, so an uncalibrated gyroscope's bias (often 0.01-0.1
# rad/s) does not hide rest. Rest noise is ~0.005; a hand's tremor and sway 0.01-0.04; a hand
# holding the phone in the air 0.05-0.2, moving it 0.3 and more.
GYROSCOPE_LIMIT = 0.05
# s left out of the pose mean at an end that borders motion: the hand letting go or taking hold,
# and the few samples of a gentle move's start that a quiet window can still hold.
EDGE_TRIM_S = 0.3
MIN_STATIC_DURATION_S = 1.5  # s, shortest still pose kept (its whole still run, before trimming)

# --- Pose logic (shared with the phone app's guide) ---
FACE_NAMES = {
    "+x": "left edge",  # standing on its left edge, right edge up
    "-x": "right edge",
    "+y": "bottom edge",  # standing on its bottom edge, top up
    "-y": "top edge",
    "+z": "face up",
    "-z": "face down",
}
FOUR_POSE_SEQUENCE = ("+z", "+y", "+x", "+z")  # thesis section 5.3.3, in our signs
FOUR_POSE_MAX_TILT_DEG = 20.0  # °, how far a pose may sit from its ideal face to count
DISTINCT_POSE_ANGLE_DEG = 15.0  # °, poses closer than this count as one for six-face
COVERED_AXIS_ANGLE_DEG = 60.0  # °, a signed axis is "covered" by a pose within this angle
AXES = "xyz"

# --- Fit ---
# Condition number of the fit's scaled Jacobian (see _condition): 1.0 for the six faces, 1.8
# for six faces each tilted 20°, 2.9 tilted 30°, ≈ 14 for five faces and one 45° pose, ≈ 24
# for poses all in one hemisphere, infinite when a parameter is not determined (e.g. the
# four-pose sequence). Above this the fit is refused: it would amplify the pose means' noise
# and any model error more than fifteenfold in its worst direction.
MAX_CONDITION = 15.0
FULL_MODEL_MIN_POSES = 9  # a symmetric 3×3 gain and a bias have 9 parameters
MAX_ITERATIONS = 100
STEP_TOLERANCE = 1e-12  # relative parameter change that ends the iteration

Method = Literal["auto", "four-pose", "six-face"]
GainModel = Literal["auto", "diagonal", "full"]


class CalibrationError(ValueError):
    """The recording does not hold the poses the method needs; the message says what is missing."""


@dataclass(frozen=True)
class CalibrationPose:
    """One still pose used by a calibration."""

    start_s: float | None  # s, recording time of the first sample; None if not from a recording
    end_s: float | None  # s, recording time of the last sample
    mean_m_s2: Array  # (3,) m/s², mean raw reading, device frame
    residual_mg: float  # mg, |calibrated mean| − g
    label: str  # e.g. "+z (face up), tilt 2.1°"
    residual_uncalibrated_mg: float | None = None  # mg, |raw mean| − g


@dataclass(frozen=True, eq=False)
class AccelerometerCalibration:
    """calibrated = gain · (raw − bias); raw and calibrated in m/s², device frame."""

    gain: Array  # (3, 3), dimensionless; diagonal unless a full model was fitted
    bias: Array  # (3,) m/s², the raw reading at zero specific force (thesis's i)
    method: str = "identity"  # "identity", "four-pose" or "six-face"
    gravity: float = GRAVITY  # m/s², the g the poses were fitted to
    residual_mg: float | None = None  # mg, RMS over the poses of |calibrated mean| − g
    residual_uncalibrated_mg: float | None = None  # mg, the same for the raw means
    condition: float | None = None  # six-face only: condition number of the scaled Jacobian
    poses: tuple[CalibrationPose, ...] = field(default_factory=tuple)
    gyroscope_bias: Array | None = None  # (3,) rad/s, mean gyroscope over the still poses
    # Parameters the poses did not determine, left at the identity's value (gain 1, bias 0),
    # e.g. ("gain_x", "bias_x"); empty when every parameter was fitted.
    kept_defaults: tuple[str, ...] = ()
    note: str | None = None  # a sentence on what the fit could not do, for a person

    @property
    def is_partial(self) -> bool:
        return bool(self.kept_defaults)

    @staticmethod
    def identity() -> AccelerometerCalibration:
        return AccelerometerCalibration(gain=np.eye(3), bias=np.zeros(3))

    @property
    def is_diagonal(self) -> bool:
        return bool(np.all(self.gain[~np.eye(3, dtype=bool)] == 0.0))

    def apply(self, raw: Array) -> Array:
        """Calibrated readings, shape (N, 3) or (3,), of raw readings (m/s²)."""
        raw = np.asarray(raw, dtype=np.float64)
        return np.asarray((raw - self.bias) @ self.gain.T)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "method": self.method,
            "gravity_m_s2": self.gravity,
            "bias_m_s2": [float(v) for v in self.bias],
            "gain": (
                [float(v) for v in np.diag(self.gain)]
                if self.is_diagonal
                else [[float(v) for v in row] for row in self.gain]
            ),
            "residual_mg": self.residual_mg,
            "residual_uncalibrated_mg": self.residual_uncalibrated_mg,
            "poses": [
                {
                    "start_s": pose.start_s,
                    "end_s": pose.end_s,
                    "mean_m_s2": [float(v) for v in pose.mean_m_s2],
                    "residual_mg": pose.residual_mg,
                    "residual_uncalibrated_mg": pose.residual_uncalibrated_mg,
                    "label": pose.label,
                }
                for pose in self.poses
            ],
            "kept_defaults": list(self.kept_defaults),
            "note": self.note,
        }
        if self.condition is not None:
            out["condition"] = self.condition
        if self.gyroscope_bias is not None:
            out["gyroscope_bias_rad_s"] = [float(v) for v in self.gyroscope_bias]
        return out

    @staticmethod
    def from_json(data: dict[str, Any]) -> AccelerometerCalibration:
        """The inverse of :meth:`to_json`; raises KeyError/ValueError on a malformed dict."""
        gain = np.asarray(data["gain"], dtype=np.float64)
        if gain.shape == (3,):
            gain = np.diag(gain)
        if gain.shape != (3, 3):
            raise ValueError(f"gain must have 3 or 3×3 entries, got shape {gain.shape}")
        bias = np.asarray(data["bias_m_s2"], dtype=np.float64).reshape(3)
        gyroscope_bias = data.get("gyroscope_bias_rad_s")
        return AccelerometerCalibration(
            gain=gain,
            bias=bias,
            method=str(data["method"]),
            gravity=float(data.get("gravity_m_s2", GRAVITY)),
            residual_mg=_optional_float(data.get("residual_mg")),
            residual_uncalibrated_mg=_optional_float(data.get("residual_uncalibrated_mg")),
            condition=_optional_float(data.get("condition")),
            poses=tuple(
                CalibrationPose(
                    start_s=_optional_float(pose["start_s"]),
                    end_s=_optional_float(pose["end_s"]),
                    mean_m_s2=np.asarray(pose["mean_m_s2"], dtype=np.float64).reshape(3),
                    residual_mg=float(pose["residual_mg"]),
                    label=str(pose["label"]),
                    residual_uncalibrated_mg=_optional_float(pose.get("residual_uncalibrated_mg")),
                )
                for pose in data.get("poses", [])
            ),
            kept_defaults=tuple(str(name) for name in data.get("kept_defaults", [])),
            note=None if data.get("note") is None else str(data["note"]),
            gyroscope_bias=(
                None
                if gyroscope_bias is None
                else np.asarray(gyroscope_bias, dtype=np.float64).reshape(3)
            ),
        )


def _optional_float(value: Any) -> float | None:
    return None if value is None else float(value)


# --------------------------------------------------------------------------------------------
# Pose logic
# --------------------------------------------------------------------------------------------


def nearest_face(mean_vector: Array) -> tuple[str, float]:
    """The face ("+x" … "-z") whose axis points up in this reading, and the tilt (°) from it.

    The face is the axis with the largest |component|, signed; the tilt is the angle between the
    reading and that axis, arccos(|a_k| / |a|).
    """
    a = np.asarray(mean_vector, dtype=np.float64).reshape(3)
    k = int(np.argmax(np.abs(a)))
    face = ("+" if a[k] >= 0.0 else "-") + "xyz"[k]
    norm = float(np.linalg.norm(a))
    tilt = math.degrees(math.acos(min(1.0, abs(float(a[k])) / norm))) if norm > 0.0 else 90.0
    return face, tilt


def pose_label(mean_vector: Array) -> str:
    """A person's name for a still reading, e.g. "+y (bottom edge), tilt 3.2°"."""
    face, tilt = nearest_face(mean_vector)
    return f"{face} ({FACE_NAMES[face]}), tilt {tilt:.1f}°"


# --------------------------------------------------------------------------------------------
# Static intervals
# --------------------------------------------------------------------------------------------


def _moving_sums(values: Array, half_width: int) -> tuple[Array, Array]:
    """Centred moving mean and mean of squares of (N,) or (N, k) values, clipped at the ends."""
    n = values.shape[0]
    padded = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(values, axis=0)])
    padded_sq = np.concatenate(
        [np.zeros((1, *values.shape[1:])), np.cumsum(values * values, axis=0)]
    )
    index = np.arange(n)
    low = np.clip(index - half_width, 0, n)
    high = np.clip(index + half_width + 1, 0, n)
    count = (high - low).astype(np.float64).reshape(-1, *([1] * (values.ndim - 1)))
    return (padded[high] - padded[low]) / count, (padded_sq[high] - padded_sq[low]) / count


def _moving_std(values: Array, half_width: int) -> Array:
    centred = values - np.median(values, axis=0)  # keeps the cumulative sums well conditioned
    mean, mean_sq = _moving_sums(centred, half_width)
    return np.asarray(np.sqrt(np.maximum(mean_sq - mean * mean, 0.0)))


def _dilate(mask: Mask, half_width: int) -> Mask:
    """True wherever a True of ``mask`` lies within ``half_width`` samples."""
    mean, _ = _moving_sums(mask.astype(np.float64), half_width)
    return np.asarray(mean > 0.0)


def find_static_intervals(
    t: Array,
    accelerometer: Array,
    gyroscope: Array | None = None,
    *,
    min_duration_s: float = MIN_STATIC_DURATION_S,
    window_s: float = STATIC_WINDOW_S,
    accelerometer_std_limit: float = ACCELEROMETER_STD_LIMIT,
    gyroscope_limit: float = GYROSCOPE_LIMIT,
    edge_trim_s: float = EDGE_TRIM_S,
) -> list[tuple[int, int]]:
    """The still poses of a recording, as ``(start_index, stop_index)`` (stop exclusive).

    A window of ``window_s`` is quiet when the standard deviation of each accelerometer axis
    and of |a| stays below ``accelerometer_std_limit`` (m/s²) and, if a gyroscope is given, the
    RMS of |ω − ω_rest| stays below ``gyroscope_limit`` (rad/s), ω_rest being the median rate
    of the accelerometer-quiet samples (the gyroscope's bias). Standard deviation and RMS
    average a hand's tremor and the browser's rounding instead of reacting to one sample.
    A still run is the union of overlapping quiet windows, so it spans the pose as held; it
    is a pose if it lasts ``min_duration_s``, and loses ``edge_trim_s`` at an end that borders
    motion (the hand letting go, or taking hold).

    Window lengths use the median sample interval, so 60 Hz browser data and 200-400 Hz logs
    are treated alike. NaN accelerometer rows count as moving; NaN gyroscope rows add nothing.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    accelerometer = np.asarray(accelerometer, dtype=np.float64).reshape(-1, 3)
    n = t.shape[0]
    if n < 3:
        return []
    dt = float(np.median(np.diff(t)))  # s
    half_width = max(1, round(0.5 * window_s / dt))

    valid: Mask = np.all(np.isfinite(accelerometer), axis=1)
    filled = np.where(valid[:, None], accelerometer, np.nanmedian(accelerometer, axis=0))
    norm = np.linalg.norm(filled, axis=1)
    axis_std = _moving_std(filled, half_width)
    norm_std = _moving_std(norm, half_width)
    quiet = np.all(axis_std < accelerometer_std_limit, axis=1) & (
        norm_std < accelerometer_std_limit
    )
    quiet &= ~_dilate(~valid, half_width)  # windows (centred here) without a missing sample

    if gyroscope is not None:
        gyroscope = np.asarray(gyroscope, dtype=np.float64).reshape(-1, 3)
        gyro_valid: Mask = np.all(np.isfinite(gyroscope), axis=1)
        reference = gyro_valid & quiet
        if np.any(reference):
            rest_rate = np.median(gyroscope[reference], axis=0)  # rad/s, the bias
            deviation = np.where(gyro_valid[:, None], gyroscope, rest_rate) - rest_rate
            mean_square, _ = _moving_sums(np.sum(deviation * deviation, axis=1), half_width)
            quiet &= np.sqrt(mean_square) < gyroscope_limit

    still = _dilate(quiet, half_width) & valid  # every sample of a quiet window
    trim = round(edge_trim_s / dt)
    intervals: list[tuple[int, int]] = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], still.astype(np.int8), [0]])))
    for start, stop in zip(edges[0::2], edges[1::2], strict=True):
        if t[stop - 1] - t[start] < min_duration_s:
            continue
        start = int(start) + (trim if start > 0 else 0)
        stop = int(stop) - (trim if stop < n else 0)
        if stop - start >= 2:
            intervals.append((start, stop))
    return intervals


# --------------------------------------------------------------------------------------------
# Four-pose method (thesis section 5.3)
# --------------------------------------------------------------------------------------------


def four_pose(means: Array, *, gravity: float = GRAVITY) -> AccelerometerCalibration:
    """The thesis's four-pose calibration, in phonepose's signs (an up axis reads +g).

    ``means`` (4, 3) m/s²: the mean raw reading lying face up, standing on the bottom edge,
    standing on the left edge, and face up again. Each pose is taken as exact: an axis assumed
    horizontal gives its bias (eq. 5.3.2, i = u), an axis assumed vertical its gain
    (eq. 5.3.3, K = g / (u − i), +g instead of the thesis's −1 g).
    """
    u = np.asarray(means, dtype=np.float64).reshape(4, 3)
    face_up, bottom_edge, left_edge, face_up_again = u
    i_x = face_up[0]  # eq. 5.3.2, pose 1: x horizontal
    i_y = face_up[1]  # eq. 5.3.2, pose 1: y horizontal
    i_z = bottom_edge[2]  # eq. 5.3.2, pose 2: z horizontal
    denominators = np.array(
        [
            left_edge[0] - i_x,  # pose 3: x up
            bottom_edge[1] - i_y,  # pose 2: y up
            face_up_again[2] - i_z,  # pose 4: z up
        ]
    )
    if np.any(denominators < 0.5 * gravity):
        raise CalibrationError(
            "four-pose: an axis that should point up reads less than g/2 above its bias "
            f"(u − i = {np.round(denominators, 2).tolist()} m/s²); check the pose order"
        )
    gain = np.diag(gravity / denominators)  # eq. 5.3.3: K_x, K_y, K_z
    bias = np.array([i_x, i_y, i_z])
    return _finish("four-pose", gain, bias, u, gravity, condition=None)


# --------------------------------------------------------------------------------------------
# |a| = g fit
# --------------------------------------------------------------------------------------------

# The gain as a linear combination of basis matrices, one per parameter.
_DIAGONAL_BASIS = [np.diag(row) for row in np.eye(3)]
_SYMMETRIC_BASIS = [
    *_DIAGONAL_BASIS,
    *[
        np.outer(np.eye(3)[i], np.eye(3)[j]) + np.outer(np.eye(3)[j], np.eye(3)[i])
        for i, j in ((0, 1), (0, 2), (1, 2))
    ],
]


def _gain_of(parameters: Array, basis: list[Array]) -> Array:
    return np.asarray(sum(p * b for p, b in zip(parameters, basis, strict=True)))


def _norm_residuals(
    parameters: Array, basis: list[Array], means: Array, gravity: float
) -> tuple[Array, Array]:
    """Residuals |gain·(u − bias)| − g (m/s²) and their Jacobian w.r.t. [gain params, bias]."""
    m = len(basis)
    gain = _gain_of(parameters[:m], basis)
    bias = parameters[m:]
    centred = means - bias  # (P, 3)
    calibrated = centred @ gain.T
    norms = np.linalg.norm(calibrated, axis=1)
    direction = calibrated / norms[:, None]
    jacobian = np.empty((means.shape[0], m + 3))
    for k, matrix in enumerate(basis):
        jacobian[:, k] = np.sum(direction * (centred @ matrix.T), axis=1)
    jacobian[:, m:] = -direction @ gain
    return norms - gravity, jacobian


def _condition(jacobian: Array, gain_parameters: int, gravity: float) -> float:
    """2-norm condition number of the Jacobian with its first ``gain_parameters`` columns / g.

    Dividing by g makes every column dimensionless (a gain column is ≈ g·n_k², a bias column
    ≈ −n_k for a pose of unit direction n), so the six faces give exactly 1.
    """
    scaled = jacobian.copy()
    scaled[:, :gain_parameters] /= gravity
    return _scaled_condition(scaled)


def _scaled_condition(scaled: Array) -> float:
    if scaled.shape[1] == 0:
        return math.inf
    singular = np.linalg.svd(scaled, compute_uv=False)
    if singular.shape[0] < scaled.shape[1] or singular[-1] <= 1e-12 * singular[0]:
        return math.inf
    return float(singular[0] / singular[-1])


def _levenberg_marquardt(residuals: Callable[[Array], tuple[Array, Array]], start: Array) -> Array:
    parameters = start.copy()
    r, jacobian = residuals(parameters)
    cost = float(r @ r)
    damping = 1e-3
    for _ in range(MAX_ITERATIONS):
        normal = jacobian.T @ jacobian
        gradient = jacobian.T @ r
        step = np.linalg.solve(normal + damping * np.diag(np.diag(normal)), -gradient)
        trial = parameters + step
        r_trial, jacobian_trial = residuals(trial)
        cost_trial = float(r_trial @ r_trial)
        if cost_trial <= cost:
            parameters, r, jacobian, cost = trial, r_trial, jacobian_trial, cost_trial
            damping = max(damping / 10.0, 1e-12)
            if np.linalg.norm(step) <= STEP_TOLERANCE * (1.0 + np.linalg.norm(parameters)):
                break
        else:
            damping *= 10.0
            if damping > 1e12:
                break
    return parameters


def six_face(
    means: Array,
    *,
    gravity: float = GRAVITY,
    model: GainModel = "auto",
    max_condition: float = MAX_CONDITION,
) -> AccelerometerCalibration:
    """Fit |gain·(u − bias)| = g to the mean raw readings (P, 3) of P still poses.

    Levenberg-Marquardt from bias 0 and an isotropic gain g / mean|u|. ``model``: "diagonal"
    (6 parameters, P ≥ 6), "full" (symmetric gain, 9 parameters, P ≥ 9; symmetric is the
    choice closest to the raw axes, since |c| cannot see a rotation of c), or "auto": full when
    P ≥ 9 and its fit is as well conditioned as ``max_condition`` demands, else diagonal.
    The result's ``condition`` is that of the scaled Jacobian (see :func:`_condition`);
    a fit above ``max_condition`` raises :class:`CalibrationError`.
    With exactly as many poses as parameters the fit is exact and ``residual_mg`` ≈ 0 says
    nothing; each extra pose makes it a check.
    """
    u = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    poses = u.shape[0]
    if poses < 6 or (model == "full" and poses < FULL_MODEL_MIN_POSES):
        needed = FULL_MODEL_MIN_POSES if model == "full" else 6
        raise CalibrationError(f"six-face: needs {needed} still poses, got {poses}")

    def fit(basis: list[Array], start: Array) -> tuple[Array, float]:
        parameters = _levenberg_marquardt(lambda p: _norm_residuals(p, basis, u, gravity), start)
        _, jacobian = _norm_residuals(parameters, basis, u, gravity)
        return parameters, _condition(jacobian, len(basis), gravity)

    isotropic = gravity / float(np.mean(np.linalg.norm(u, axis=1)))
    diagonal, condition = fit(_DIAGONAL_BASIS, np.r_[np.full(3, isotropic), np.zeros(3)])
    gain = _gain_of(diagonal[:3], _DIAGONAL_BASIS)
    bias = diagonal[3:]
    if model != "diagonal" and poses >= FULL_MODEL_MIN_POSES:
        start = np.r_[np.diag(gain), np.zeros(3), bias]
        _, jacobian = _norm_residuals(start, _SYMMETRIC_BASIS, u, gravity)
        if model == "full" or _condition(jacobian, 6, gravity) <= max_condition:
            full, condition = fit(_SYMMETRIC_BASIS, start)
            gain = _gain_of(full[:6], _SYMMETRIC_BASIS)
            bias = full[6:]
    if not condition <= max_condition:
        raise CalibrationError(
            f"six-face: poses too alike (condition {condition:.3g} > {max_condition:g}); "
            f"add poses with {', '.join(_uncovered_faces(u)) or 'more varied tilts'}"
        )
    return _finish("six-face", gain, bias, u, gravity, condition=condition)


PARAMETER_NAMES = ("gain_x", "gain_y", "gain_z", "bias_x", "bias_y", "bias_z")  # diagonal model


def determined_parameters(means: Array) -> tuple[str, ...]:
    """The diagonal model's parameters that still poses with these mean readings determine.

    An axis seen pointing up in one pose and down in another (each within
    :data:`COVERED_AXIS_ANGLE_DEG`) determines its gain and its bias: the two readings differ by
    2 g/gain and are centred on the bias. An axis seen on one side only gives one equation,
    gain·(u − bias) ≈ g, so only its bias is fitted and its gain stays 1. An axis never seen
    up or down (always near horizontal) barely moves |a|: gain and bias stay the identity's.
    """
    directions = _unit(np.asarray(means, dtype=np.float64).reshape(-1, 3))
    cos_limit = math.cos(math.radians(COVERED_AXIS_ANGLE_DEG))
    gains: list[str] = []
    biases: list[str] = []
    for axis, name in enumerate(AXES):
        up = bool(np.any(directions[:, axis] >= cos_limit))
        down = bool(np.any(directions[:, axis] <= -cos_limit))
        if up and down:
            gains.append(f"gain_{name}")
        if up or down:
            biases.append(f"bias_{name}")
    return (*gains, *biases)


def _kept_defaults_note(kept: tuple[str, ...], means: Array) -> str | None:
    """A sentence on which axes keep default values, e.g. "x keeps gain 1 and bias 0 (…)"."""
    if not kept:
        return None
    directions = _unit(means)
    parts = []
    for axis, name in enumerate(AXES):
        if f"bias_{name}" in kept:
            parts.append(f"{name} keeps gain 1 and bias 0 (no pose had {name} up or down)")
        elif f"gain_{name}" in kept:
            side = (
                "+"
                if float(np.max(directions[:, axis])) > -float(np.min(directions[:, axis]))
                else "-"
            )
            parts.append(
                f"{name} keeps gain 1, its bias fitted from {side}{name} alone "
                f"(no pose had {name} {'down' if side == '+' else 'up'})"
            )
    return "partial fit: " + "; ".join(parts)


def partial_fit(
    means: Array,
    *,
    gravity: float = GRAVITY,
    free: tuple[str, ...] | None = None,
    max_condition: float = MAX_CONDITION,
) -> AccelerometerCalibration:
    """Fit |gain·(u − bias)| = g over the parameters the poses determine; the rest keep defaults.

    ``free`` names the diagonal model's parameters to fit (:data:`PARAMETER_NAMES`); by
    default :func:`determined_parameters`. The others stay at the identity's values (gain 1,
    bias 0) and are listed in the result's ``kept_defaults`` with a ``note`` saying so. Needs
    at least one gain (an axis seen both up and down): without one, no bias can be told from
    a gain error. Refused, like :func:`six_face`, when the fit's condition exceeds
    ``max_condition``. With as many poses as free parameters the fit is exact and its
    residual says nothing about its quality.
    """
    u = np.asarray(means, dtype=np.float64).reshape(-1, 3)
    chosen = determined_parameters(u) if free is None else free
    unknown = sorted(set(chosen) - set(PARAMETER_NAMES))
    if unknown:
        raise ValueError(f"unknown parameters {unknown}; expected {PARAMETER_NAMES}")
    mask = np.array([name in chosen for name in PARAMETER_NAMES])
    if not np.any(mask[:3]):
        raise CalibrationError(
            "nothing to fit: no axis was seen both up and down, so no bias can be told from "
            "a gain error"
            + (f" (add poses with {', '.join(_uncovered_faces(u))})" if u.size else "")
        )
    defaults = np.r_[np.ones(3), np.zeros(3)]  # the identity: gain 1, bias 0 (m/s²)
    scale = np.r_[np.full(3, 1.0 / gravity), np.ones(3)]  # columns made dimensionless

    def residuals(free_values: Array) -> tuple[Array, Array]:
        parameters = defaults.copy()
        parameters[mask] = free_values
        r, jacobian = _norm_residuals(parameters, _DIAGONAL_BASIS, u, gravity)
        return r, jacobian[:, mask]

    free_values = _levenberg_marquardt(residuals, defaults[mask])
    _, jacobian = residuals(free_values)
    condition = _scaled_condition(jacobian * scale[mask])
    if not condition <= max_condition:
        raise CalibrationError(
            f"partial fit of {', '.join(n for n in PARAMETER_NAMES if n in chosen)}: poses too "
            f"alike (condition {condition:.3g} > {max_condition:g}); "
            f"add poses with {', '.join(_uncovered_faces(u)) or 'more varied tilts'}"
        )
    parameters = defaults.copy()
    parameters[mask] = free_values
    kept = tuple(name for name in PARAMETER_NAMES if name not in chosen)
    result = _finish(
        "six-face", np.diag(parameters[:3]), parameters[3:], u, gravity, condition=condition
    )
    return replace(result, kept_defaults=kept, note=_kept_defaults_note(kept, u))


# --------------------------------------------------------------------------------------------
# Whole recordings
# --------------------------------------------------------------------------------------------


def _finish(
    method: str, gain: Array, bias: Array, means: Array, gravity: float, condition: float | None
) -> AccelerometerCalibration:
    calibrated = np.linalg.norm((means - bias) @ gain.T, axis=1)
    residual = (calibrated - gravity) / (gravity * MILLI_G)  # mg
    raw = (np.linalg.norm(means, axis=1) - gravity) / (gravity * MILLI_G)  # mg
    return AccelerometerCalibration(
        gain=gain,
        bias=bias,
        method=method,
        gravity=gravity,
        residual_mg=float(np.sqrt(np.mean(residual**2))),
        residual_uncalibrated_mg=float(np.sqrt(np.mean(raw**2))),
        condition=condition,
        poses=tuple(
            CalibrationPose(None, None, mean, float(r), pose_label(mean), float(r_raw))
            for mean, r, r_raw in zip(means, residual, raw, strict=True)
        ),
    )


def _unit(vectors: Array) -> Array:
    return np.asarray(vectors / np.linalg.norm(vectors, axis=-1, keepdims=True))


def _distinct_poses(means: Array) -> list[int]:
    """Indices of the first pose of each group of poses within DISTINCT_POSE_ANGLE_DEG."""
    cos_limit = math.cos(math.radians(DISTINCT_POSE_ANGLE_DEG))
    directions = _unit(means)
    kept: list[int] = []
    for index, direction in enumerate(directions):
        if all(float(direction @ directions[k]) < cos_limit for k in kept):
            kept.append(index)
    return kept


def _uncovered_faces(means: Array) -> list[str]:
    """Signed axes no pose comes within COVERED_AXIS_ANGLE_DEG of."""
    cos_limit = math.cos(math.radians(COVERED_AXIS_ANGLE_DEG))
    directions = _unit(means) if means.size else np.zeros((0, 3))
    missing = []
    for face in FACE_NAMES:
        axis = "xyz".index(face[1])
        sign = 1.0 if face[0] == "+" else -1.0
        if not np.any(sign * directions[:, axis] >= cos_limit):
            missing.append(face)
    return missing


def _four_pose_sequence(means: Array) -> tuple[list[int] | None, int]:
    """The poses (in time order) that best match FOUR_POSE_SEQUENCE, and the longest prefix.

    Of all in-order matches the one whose worst tilt is smallest wins, earliest on ties (the
    thesis's method turns tilt straight into bias error). The prefix length (0-4) says how far
    an in-order match within FOUR_POSE_MAX_TILT_DEG got, for the error message.
    """
    faces = [nearest_face(mean) for mean in means]

    def earliest(max_tilt: float) -> list[int]:
        """Greedy in-order match; the earliest, and as long as any."""
        matched: list[int] = []
        for index, (face, tilt) in enumerate(faces):
            wanted = FOUR_POSE_SEQUENCE[len(matched)] if len(matched) < 4 else None
            if face == wanted and tilt <= max_tilt:
                matched.append(index)
        return matched

    tilts = sorted({tilt for face, tilt in faces if tilt <= FOUR_POSE_MAX_TILT_DEG})
    for max_tilt in tilts:
        matched = earliest(max_tilt)
        if len(matched) == 4:
            return matched, 4
    return None, len(earliest(FOUR_POSE_MAX_TILT_DEG))


def calibrate(
    t: Array,
    accelerometer: Array,
    gyroscope: Array | None = None,
    *,
    method: Method = "auto",
    gravity: float = GRAVITY,
    min_duration_s: float = MIN_STATIC_DURATION_S,
) -> AccelerometerCalibration:
    """Calibrate from a recording of the phone resting in poses, moved by hand between them.

    Finds the still poses itself (:func:`find_static_intervals`), then:

    - "six-face": :func:`six_face` on every still pose when there are 6 distinct poses (15°
      apart) whose fit is conditioned within :data:`MAX_CONDITION`; with fewer (or worse
      spread), :func:`partial_fit` of the parameters they determine, the others kept at the
      identity's values and named in ``kept_defaults`` and ``note``;
    - "four-pose": :func:`four_pose` on the poses that match face up, bottom edge, left edge,
      face up in time order, each within :data:`FOUR_POSE_MAX_TILT_DEG`;
    - "auto": the full six-face fit when it can (it does not depend on exact placement, the
      four-pose method does), else four-pose (every parameter, from the placement it assumes),
      else the partial fit, else a :class:`CalibrationError` naming what is missing.

    ``gyroscope_bias`` is the mean rate over all still samples when a gyroscope is given.
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    accelerometer = np.asarray(accelerometer, dtype=np.float64).reshape(-1, 3)
    if gyroscope is not None:
        gyroscope = np.asarray(gyroscope, dtype=np.float64).reshape(-1, 3)
        if not np.any(np.isfinite(gyroscope)):
            gyroscope = None
    intervals = find_static_intervals(t, accelerometer, gyroscope, min_duration_s=min_duration_s)
    means = np.array([np.nanmean(accelerometer[a:b], axis=0) for a, b in intervals]).reshape(-1, 3)
    faces = [nearest_face(mean)[0] for mean in means]
    distinct = _distinct_poses(means) if len(intervals) else []

    six_face_problem: str | None = None
    result: AccelerometerCalibration | None = None
    used: list[int] = []
    if method in ("auto", "six-face"):
        if len(distinct) < 6:
            missing = _uncovered_faces(means)
            six_face_problem = f"six-face needs 6 distinct poses, found {len(distinct)}" + (
                f", none near {', '.join(missing)}" if missing else ""
            )
        else:
            try:
                result = six_face(means, gravity=gravity)
                used = list(range(len(intervals)))
            except CalibrationError as error:
                six_face_problem = str(error)
    four_pose_problem: str | None = None
    if result is None and method in ("auto", "four-pose"):
        sequence, prefix = _four_pose_sequence(means)
        if sequence is None:
            wanted = ", ".join(FACE_NAMES[f] for f in FOUR_POSE_SEQUENCE)
            matched = ", ".join(FACE_NAMES[f] for f in FOUR_POSE_SEQUENCE[:prefix])
            four_pose_problem = (
                f"four-pose needs {wanted} in that order (each within "
                f"{FOUR_POSE_MAX_TILT_DEG:g}°), matched {matched + ' only' if matched else 'none'}"
            )
        else:
            result = four_pose(means[sequence], gravity=gravity)
            used = sequence
    partial_problem: str | None = None
    if result is None and method in ("auto", "six-face"):
        if not intervals:
            partial_problem = (
                f"no pose was held still for {min_duration_s:g} s or more between moves"
            )
        else:
            try:
                result = partial_fit(means, gravity=gravity)
                used = list(range(len(intervals)))
            except CalibrationError as error:
                partial_problem = str(error)
    if result is None:
        problems = "; ".join(p for p in (four_pose_problem, six_face_problem, partial_problem) if p)
        raise CalibrationError(
            f"found {len(intervals)} still poses ({', '.join(faces) or 'none'}); {problems}"
        )

    poses = tuple(
        replace(pose, start_s=float(t[intervals[i][0]]), end_s=float(t[intervals[i][1] - 1]))
        for pose, i in zip(result.poses, used, strict=True)
    )
    gyroscope_bias = None
    if gyroscope is not None and intervals:
        still = np.concatenate([gyroscope[a:b] for a, b in intervals])
        gyroscope_bias = np.nanmean(still, axis=0)
    return replace(result, poses=poses, gyroscope_bias=gyroscope_bias)
