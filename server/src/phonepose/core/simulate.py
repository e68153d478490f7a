"""A motion simulator with exact ground truth and a phone-grade sensor and browser error model.

Frames and units (SI throughout):
- world frame: z up (gravity is ``[0, 0, -g]``), x, y horizontal; each trajectory fixes the
  world yaw so that its start is natural (see :data:`TRAJECTORIES`); truth positions are
  relative to the first sample (first sample at the origin);
- device frame as in the browser: x to the right of the screen, y to its top, z out of it;
- orientations are quaternions ``[w, x, y, z]`` rotating device vectors into the world
  (``core.quaternion``);
- the accelerometer measures the specific force ``f = Rᵀ (a_world + [0, 0, g])`` in m/s² (face
  up reads ``+g`` on z), the gyroscope the body rate ``ω`` in rad/s (device frame);
- lever arm (``lever_arm``, default none): the accelerometer sits at ``r`` (m, device frame) from
  the tracked reference point (the middle of the bottom edge, ``core.lever_arm``) and reads the
  specific force there, ``f + ω × (ω × r) + α × r`` (α = dω/dt, device frame); the truth stays
  that of the reference point and the gyroscope is the same everywhere in the rigid body.

How the truth is made: every trajectory is a sum of analytic position terms (minimum-jerk
moves, ``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵``, arcs, hand sway) and a product of rotations about fixed
axes with analytic angles, ``q(t) = Π_i exp(axis_i · θ_i(t))``. Positions, velocities,
accelerations, orientations and body rates ``ω = Σ_i (R_{i+1}⋯R_n)ᵀ axis_i θ̇_i`` are therefore
exact at any time, and are evaluated directly at the delivery times (no resampling error).

Error model (one draw per phone, :func:`draw_phone`; per run: noise, hand, delivery):
- accelerometer ``measured = M_a · f + b_a + n_a``, ``M_a = diag(1 + gain) + cross-axis``;
  gyroscope likewise. White noise of density ``D`` (unit/√Hz) has per-sample σ = ``D·√fs``
  with ``fs`` the nominal delivery rate (the convention of a noise bandwidth equal to fs);
- hand (``hand=True``): position sway (0.2–1 Hz, a few mm) and tremor (8–12 Hz, µm-scale),
  orientation sway (tenths of a degree) and tremor, all the time, so a hand-held "rest" is not
  at zero velocity;
- delivery like Chromium: ~60 Hz events with timestamp jitter (ms), occasional dropped bursts
  (50–250 ms gaps), values rounded to 0.1 m/s² and 0.1 deg/s (``BROWSER.md``);
- OS orientation: a complementary filter run at 200 Hz on the raw, biased accelerometer and the
  bias-corrected gyroscope, so it leans toward linear acceleration during moves and carries the
  accelerometer-bias tilt; its output lags by ~50 ms, its yaw has an arbitrary fixed offset and
  drifts slowly; the reported angles are rounded to 0.1° through the W3C angles. The OS linear
  acceleration is ``measured accelerometer − R_osᵀ [0, 0, g]``, rounded to 0.1 m/s².

Simplifications: a reading is the sensor's exact value at the event time (no sample-and-hold
latency or anti-alias filter); the OS fusion sees its own 200 Hz noise draw, not the delivered
samples' noise; biases are constant over a recording (turn-on bias, no random walk).

Pure numpy: no file, network or asyncio access.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass

import numpy as np

from phonepose.core import frames
from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording, Samples, Truth

STANDARD_GRAVITY = 9.80665  # m/s², world gravity is [0, 0, -STANDARD_GRAVITY]
DEG = np.pi / 180.0  # rad per degree
MILLI_G = 1e-3 * STANDARD_GRAVITY  # m/s²
MICRO_G = 1e-6 * STANDARD_GRAVITY  # m/s²
UP = np.array([0.0, 0.0, 1.0])  # world z

TRAJECTORIES: tuple[str, ...] = (
    "semicircle",
    "line_1m",
    "line_30cm",
    "l_shape",
    "figure8_tilt",
    "rotation_in_place",
)
# Motions beyond the thesis's kind, for the families of ``core.families``: a fast push and
# turn, a slow 20 s push, and free waving with no rest between the first and the last rest.
MORE_TRAJECTORIES: tuple[str, ...] = ("fast_move", "slow_long", "free_wave")
ALL_TRAJECTORIES: tuple[str, ...] = (*TRAJECTORIES, *MORE_TRAJECTORIES)
CALIBRATION_METHODS: tuple[str, ...] = ("four-pose", "six-face")

# --- error ranges of draw_phone (uniform draws unless said otherwise) ---
ACCELEROMETER_NOISE_DENSITY_RANGE = (150.0 * MICRO_G, 300.0 * MICRO_G)  # m/s²/√Hz
ACCELEROMETER_BIAS_LIMIT = 40.0 * MILLI_G  # m/s², per axis, ±
ACCELEROMETER_GAIN_LIMIT = 0.02  # –, ±2 % scale error per axis
ACCELEROMETER_CROSS_AXIS_LIMIT = 0.01  # –, ±1 % per off-diagonal term
GYROSCOPE_NOISE_DENSITY_RANGE = (0.005 * DEG, 0.010 * DEG)  # rad/s/√Hz (~0.007 °/s/√Hz)
GYROSCOPE_BIAS_LIMIT = 1.0 * DEG  # rad/s, per axis, ±
GYROSCOPE_GAIN_LIMIT = 0.01  # –
GYROSCOPE_CROSS_AXIS_LIMIT = 0.01  # –
DELIVERY_JITTER_RANGE = (0.002, 0.005)  # s, standard deviation of an event's timestamp jitter
DROP_PROBABILITY_RANGE = (0.001, 0.004)  # –, per event: chance that a dropped burst starts
OS_LAG_RANGE = (0.03, 0.07)  # s, delay of the OS orientation
OS_YAW_DRIFT_LIMIT = 0.05 * DEG  # rad/s, ± (3°/min at most)
OS_TILT_TIME_CONSTANT_RANGE = (0.5, 2.0)  # s, how fast the OS re-levels on the accelerometer

# --- delivery (browser) ---
ACCELEROMETER_ROUNDING = 0.1  # m/s², Chromium's rounding step
GYROSCOPE_ROUNDING_DEG = 0.1  # deg/s
ORIENTATION_ROUNDING_DEG = 0.1  # deg, applied to the W3C alpha, beta, gamma
JITTER_CLIP_FRACTION = 0.45  # –, |jitter| < this · period keeps timestamps increasing
DROP_GAP_RANGE = (0.05, 0.25)  # s, length of a dropped burst
OS_FILTER_RATE_HZ = 200.0  # Hz, internal rate of the simulated OS fusion
OS_WARMUP = 2.0  # s, the OS filter runs this long before the recording starts

# --- hand (per run draws) ---
HAND_SWAY_FREQUENCY_RANGE = (0.2, 1.0)  # Hz
HAND_SWAY_AMPLITUDE_RANGE = (0.5e-3, 1.5e-3)  # m, per sinusoid; 3 per axis: a few mm in all
HAND_TREMOR_FREQUENCY_RANGE = (8.0, 12.0)  # Hz
HAND_TREMOR_AMPLITUDE_RANGE = (3e-6, 10e-6)  # m, per sinusoid; 2 per axis: ≤ 0.06 m/s² each
HAND_SWAY_ANGLE_RANGE = (0.05 * DEG, 0.25 * DEG)  # rad, per sinusoid; 2 per axis
HAND_TREMOR_ANGLE_RANGE = (0.003 * DEG, 0.010 * DEG)  # rad, 1 per axis: ≤ ~0.8 °/s
HAND_SWAY_SINUSOIDS = 3  # per position axis
HAND_TREMOR_SINUSOIDS = 2  # per position axis
HAND_SWAY_ANGLE_SINUSOIDS = 2  # per device axis
HAND_TREMOR_ANGLE_SINUSOIDS = 1  # per device axis

# --- scripts ---
REST_BEFORE = 2.5  # s, hand-held rest before the first move
REST_AFTER = 2.5  # s, after the last move
REST_BETWEEN = 2.0  # s, between the legs of a multi-move trajectory
HELD_TILT_DEG = (2.0, -1.5)  # deg about device x, then y: a phone held "flat" is not quite flat
SEMICIRCLE_RADIUS = 0.5  # m
SEMICIRCLE_DURATION = 4.0  # s
LINE_1M_DURATION = 3.0  # s
LINE_30CM_DURATION = 1.5  # s
L_SHAPE_LEGS = ((0.6, 0.0, 0.0), (0.0, 0.4, 0.0))  # m, world
L_SHAPE_DURATIONS = (2.5, 2.0)  # s
FIGURE8_SIZE = (0.3, 0.3)  # m, Gerono lemniscate x = A sin φ, y = B sin φ cos φ
FIGURE8_DURATION = 6.0  # s
FIGURE8_TILT_DEG = (15.0, 10.0)  # deg, roll about device y (∝ sin φ), pitch about x (∝ sin 2φ)
ROTATION_IN_PLACE_DEG = 180.0  # deg of yaw
ROTATION_IN_PLACE_DURATION = 4.0  # s
PATH_LENGTH_RATE_HZ = 1000.0  # Hz, grid on which path lengths are integrated

FAST_MOVE_LENGTH = 0.5  # m, along world x
FAST_MOVE_PEAK_ACCELERATION = 5.0  # m/s², of the minimum-jerk push (5.77 L / T²)
FAST_MOVE_PEAK_RATE = 6.0  # rad/s, of the yaw turn made during it (1.875 θ / T)
SLOW_LONG_LENGTH = 1.0  # m
SLOW_LONG_DURATION = 20.0  # s
WAVE_DURATION = 20.0  # s, of free waving (a family draws 10–60)
WAVE_RAMP = 1.0  # s, the wave fades in and out over this (minimum jerk)
WAVE_SINUSOIDS = 4  # per position axis and per rotation axis
WAVE_FREQUENCY_RANGE = (0.2, 1.2)  # Hz
WAVE_AMPLITUDE_RANGE = (0.01, 0.06)  # m, per sinusoid (≤ ~3.5 m/s² each)
WAVE_ANGLE_RANGE = (0.05, 0.4)  # rad, per sinusoid (≤ ~3 rad/s each)
TAP_PEAK_RANGE = (0.5, 2.0)  # m/s², a finger's tap during a rest
TAP_DURATION_RANGE = (0.02, 0.05)  # s, one full period of its sinusoidal push and pull
TREMOR_NOISE_BAND = (6.0, 14.0)  # Hz, band-limited tremor (many sinusoids of random phase)
TREMOR_NOISE_SINUSOIDS = 24  # per position axis
_FAMILY_STREAM = 3  # SeedSequence key of a variation's own draws (waves, taps)

# --- calibration ---
POSE_HOLD = 4.0  # s, each static pose
POSE_MOVE_DURATION = 1.5  # s, the hand move between two poses
POSE_LIFT = 0.05  # m, the move lifts the phone this much half-way
POSE_SHIFT_LIMIT = 0.03  # m, ± horizontal shift of where the phone is put down
POSE_YAW_LIMIT = 15.0 * DEG  # rad, ± heading change of each placement
PHONE_SIZE = (0.072, 0.150, 0.008)  # m, along device x, y, z: sets the centre's height

# Nominal device → world rotations (before yaw and placement error) that put a device axis up.
_ROT_X_90 = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)  # device +y up
_ROT_X_MINUS_90 = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), -np.pi / 2)  # device -y up
_ROT_Y_MINUS_90 = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), -np.pi / 2)  # device +x up
_ROT_Y_90 = quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.pi / 2)  # device -x up
_ROT_X_180 = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi)  # device -z up (face down)
_POSES: dict[str, tuple[Array, int]] = {  # name: (rotation, index of the device axis up)
    "face up": (quat.IDENTITY, 2),
    "face down": (_ROT_X_180, 2),
    "bottom edge (+y up)": (_ROT_X_90, 1),
    "top edge (-y up)": (_ROT_X_MINUS_90, 1),
    "left edge (+x up)": (_ROT_Y_MINUS_90, 0),
    "right edge (-x up)": (_ROT_Y_90, 0),
}
CALIBRATION_POSES: tuple[str, ...] = tuple(_POSES)
_CALIBRATION_SEQUENCES: dict[str, tuple[str, ...]] = {
    # The thesis's four poses, in order.
    "four-pose": ("face up", "bottom edge (+y up)", "left edge (+x up)", "face up"),
    "six-face": (
        "face up",
        "face down",
        "left edge (+x up)",
        "right edge (-x up)",
        "bottom edge (+y up)",
        "top edge (-y up)",
    ),
}

_PHONE_STREAM = 0  # SeedSequence keys keep the phone, run and calibration draws independent
_RUN_STREAM = 1
_CALIBRATION_STREAM = 2
_LEVER_ARM_STREAM = 3

# --- lever arm (draw_lever_arm) ---
LEVER_ARM_CENTRE_LIMITS = (0.04, 0.04, 0.003)  # m, ± the sensor's offset from the body's centre
ANGULAR_ACCELERATION_STEP = 1e-4  # s, central difference of the exact body rate for α


@dataclass(frozen=True)
class Variation:
    """How a run departs from the scripted defaults (every default is today's script).

    Families of motion (``core.families``) draw these from wide ranges: rest lengths, the
    hand's tremor and sway, move speed, taps during rests, the browser's rounding and drops.
    """

    rest_before: float = REST_BEFORE  # s
    rest_after: float = REST_AFTER  # s
    rest_between: float = REST_BETWEEN  # s
    speed: float = 1.0  # –, scripted move durations are divided by this
    tremor_scale: float = 1.0  # –, × the tremor sinusoids' amplitudes
    tremor_noise: float = 0.0  # m/s², RMS per axis of band-limited (6–14 Hz) tremor
    sway_scale: float = 1.0  # –, × the sway sinusoids' amplitudes (position and angle)
    taps: int = 0  # taps during rests
    wave_duration: float = WAVE_DURATION  # s, free_wave only
    accelerometer_rounding: float = ACCELEROMETER_ROUNDING  # m/s², 0: none
    gyroscope_rounding_deg: float = GYROSCOPE_ROUNDING_DEG  # deg/s, 0: none
    drop_scale: float = 1.0  # –, × the phone's chance of a dropped burst


DEFAULT_VARIATION = Variation()

Vector3 = tuple[float, float, float]
Matrix3 = tuple[Vector3, Vector3, Vector3]
# t (s) → (value, first derivative, second derivative); shapes (N, 3) for positions (m),
# (N,) for angles (rad).
TimeFunction = Callable[[Array], tuple[Array, Array, Array]]


# ------------------------------------------------------------------------------------------
# The phone's error draw
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class PhoneErrors:
    """The error parameters of one simulated phone (and its browser), fixed for its lifetime."""

    accelerometer_noise_density: float  # m/s²/√Hz, white; σ per sample = density · √rate
    accelerometer_bias: Vector3  # m/s², device frame
    accelerometer_matrix: Matrix3  # –, measured = M · f + bias + noise (gain, cross-axis)
    gyroscope_noise_density: float  # rad/s/√Hz
    gyroscope_bias: Vector3  # rad/s, device frame
    gyroscope_matrix: Matrix3  # –
    delivery_jitter: float  # s, standard deviation of event timestamps around the ideal grid
    drop_probability: float  # –, per event: chance that a dropped burst starts there
    os_yaw_offset: float  # rad, yaw of the OS earth frame relative to the true world frame
    os_yaw_drift_rate: float  # rad/s, drift of the OS heading (about world z)
    os_lag: float  # s, the OS orientation is reported this late
    os_tilt_time_constant: float  # s, time constant of the OS's accelerometer levelling

    @staticmethod
    def ideal() -> PhoneErrors:
        """A perfect phone and browser: no noise, bias, scale errors, jitter, drops or lag."""
        identity: Matrix3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        return PhoneErrors(
            accelerometer_noise_density=0.0,
            accelerometer_bias=(0.0, 0.0, 0.0),
            accelerometer_matrix=identity,
            gyroscope_noise_density=0.0,
            gyroscope_bias=(0.0, 0.0, 0.0),
            gyroscope_matrix=identity,
            delivery_jitter=0.0,
            drop_probability=0.0,
            os_yaw_offset=0.0,
            os_yaw_drift_rate=0.0,
            os_lag=0.0,
            os_tilt_time_constant=1.0,
        )

    def to_dict(self) -> dict[str, object]:
        """JSON-serialisable copy (lists instead of tuples); units as in the field comments."""
        out: dict[str, object] = {}
        for key, value in asdict(self).items():
            out[key] = _to_lists(value)
        return out


def _to_lists(value: object) -> object:
    if isinstance(value, tuple | list):
        return [_to_lists(v) for v in value]
    return value


def _vector3(values: Array) -> Vector3:
    return (float(values[0]), float(values[1]), float(values[2]))


def _matrix3(values: Array) -> Matrix3:
    return (_vector3(values[0]), _vector3(values[1]), _vector3(values[2]))


def _draw_matrix(rng: np.random.Generator, gain_limit: float, cross_limit: float) -> Matrix3:
    matrix = rng.uniform(-cross_limit, cross_limit, size=(3, 3))
    matrix[np.diag_indices(3)] = 1.0 + rng.uniform(-gain_limit, gain_limit, size=3)
    return _matrix3(matrix)


def draw_phone(seed: int) -> PhoneErrors:
    """Draw one phone's errors (uniform in the ranges of this module's constants)."""
    rng = np.random.default_rng([seed, _PHONE_STREAM])
    return PhoneErrors(
        accelerometer_noise_density=float(rng.uniform(*ACCELEROMETER_NOISE_DENSITY_RANGE)),
        accelerometer_bias=_vector3(
            rng.uniform(-ACCELEROMETER_BIAS_LIMIT, ACCELEROMETER_BIAS_LIMIT, 3)
        ),
        accelerometer_matrix=_draw_matrix(
            rng, ACCELEROMETER_GAIN_LIMIT, ACCELEROMETER_CROSS_AXIS_LIMIT
        ),
        gyroscope_noise_density=float(rng.uniform(*GYROSCOPE_NOISE_DENSITY_RANGE)),
        gyroscope_bias=_vector3(rng.uniform(-GYROSCOPE_BIAS_LIMIT, GYROSCOPE_BIAS_LIMIT, 3)),
        gyroscope_matrix=_draw_matrix(rng, GYROSCOPE_GAIN_LIMIT, GYROSCOPE_CROSS_AXIS_LIMIT),
        delivery_jitter=float(rng.uniform(*DELIVERY_JITTER_RANGE)),
        drop_probability=float(rng.uniform(*DROP_PROBABILITY_RANGE)),
        os_yaw_offset=float(rng.uniform(-np.pi, np.pi)),
        os_yaw_drift_rate=float(rng.uniform(-OS_YAW_DRIFT_LIMIT, OS_YAW_DRIFT_LIMIT)),
        os_lag=float(rng.uniform(*OS_LAG_RANGE)),
        os_tilt_time_constant=float(rng.uniform(*OS_TILT_TIME_CONSTANT_RANGE)),
    )


def draw_lever_arm(seed: int) -> Vector3:
    """Where one phone's accelerometer sits: m, device frame, from the reference point.

    Drawn uniform within :data:`LEVER_ARM_CENTRE_LIMITS` of the centre of a
    :data:`PHONE_SIZE` body; the reference point, the middle of the bottom edge, lies half the
    body's height below the centre (−y), so the arm's y is that much longer.
    """
    rng = np.random.default_rng([seed, _LEVER_ARM_STREAM])
    from_centre = rng.uniform(-1.0, 1.0, 3) * np.asarray(LEVER_ARM_CENTRE_LIMITS)
    return _vector3(from_centre + np.array([0.0, 0.5 * PHONE_SIZE[1], 0.0]))


# ------------------------------------------------------------------------------------------
# Analytic motion: position terms and fixed-axis rotation factors
# ------------------------------------------------------------------------------------------


def minimum_jerk(t: Array, start: float, duration: float) -> tuple[Array, Array, Array]:
    """s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ with τ = (t − start)/duration clamped to [0, 1].

    Returns (s, ds/dt in 1/s, d²s/dt² in 1/s²); s is 0 before the move and 1 after it.
    """
    tau = np.clip((np.asarray(t, dtype=np.float64) - start) / duration, 0.0, 1.0)
    tau2 = tau * tau
    s = tau2 * tau * (10.0 - 15.0 * tau + 6.0 * tau2)
    ds = 30.0 * tau2 * (1.0 - tau) ** 2 / duration
    dds = 60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau) / duration**2
    return s, ds, dds


@dataclass(frozen=True)
class _Rotation:
    """A rotation about a fixed axis (of the frame of the factors to its left)."""

    axis: Array  # (3,) unit
    angle: TimeFunction  # rad, rad/s, rad/s²


@dataclass(frozen=True)
class _Motion:
    """A scripted motion: q(t) = Π rotations (left to right), p(t) = Σ translations."""

    translations: tuple[TimeFunction, ...]  # m, m/s, m/s², world frame
    rotations: tuple[_Rotation, ...]
    moves: tuple[tuple[float, float], ...]  # s, script intervals of the moves
    duration: float  # s


@dataclass(frozen=True)
class _Kinematics:
    position: Array  # (N, 3) m, world
    velocity: Array  # (N, 3) m/s, world
    acceleration: Array  # (N, 3) m/s², world, without gravity
    orientation: Array  # (N, 4) device → world
    angular_rate: Array  # (N, 3) rad/s, device frame

    @property
    def specific_force(self) -> Array:
        """(N, 3) m/s², device frame: f = Rᵀ (a + [0, 0, g])."""
        world = self.acceleration + STANDARD_GRAVITY * UP
        return quat.rotate(quat.conjugate(self.orientation), world)


def _evaluate(motion: _Motion, t: Array) -> _Kinematics:
    t = np.asarray(t, dtype=np.float64)
    n = t.shape[0]
    position = np.zeros((n, 3))
    velocity = np.zeros((n, 3))
    acceleration = np.zeros((n, 3))
    for term in motion.translations:
        p, v, a = term(t)
        position += p
        velocity += v
        acceleration += a
    # ω_device = Σ_i (R_{i+1} ⋯ R_n)ᵀ axis_i θ̇_i: walk from the right-most factor, carrying
    # the product of the factors to the right of i.
    suffix = np.tile(quat.IDENTITY, (n, 1))
    angular_rate = np.zeros((n, 3))
    for rotation in reversed(motion.rotations):
        angle, rate, _ = rotation.angle(t)
        angular_rate += quat.rotate(quat.conjugate(suffix), rotation.axis * rate[:, None])
        suffix = quat.multiply(quat.from_axis_angle(rotation.axis, angle), suffix)
    return _Kinematics(position, velocity, acceleration, quat.normalize(suffix), angular_rate)


def _constant_angle(angle: float) -> TimeFunction:
    def function(t: Array) -> tuple[Array, Array, Array]:
        zeros = np.zeros_like(t)
        return zeros + angle, zeros, zeros

    return function


def _constant_position(position: Array) -> TimeFunction:
    p = np.asarray(position, dtype=np.float64)

    def function(t: Array) -> tuple[Array, Array, Array]:
        zeros = np.zeros((t.shape[0], 3))
        return zeros + p, zeros, zeros

    return function


def _angle_step(start: float, duration: float, angle: float, offset: float = 0.0) -> TimeFunction:
    """offset + angle · s(τ): a minimum-jerk turn."""

    def function(t: Array) -> tuple[Array, Array, Array]:
        s, ds, dds = minimum_jerk(t, start, duration)
        return offset + angle * s, angle * ds, angle * dds

    return function


def _line(start: float, duration: float, displacement: Sequence[float]) -> TimeFunction:
    d = np.asarray(displacement, dtype=np.float64)

    def function(t: Array) -> tuple[Array, Array, Array]:
        s, ds, dds = minimum_jerk(t, start, duration)
        return s[:, None] * d, ds[:, None] * d, dds[:, None] * d

    return function


def _lifted_line(start: float, duration: float, displacement: Array, lift: float) -> TimeFunction:
    """A straight move plus a vertical bump 16·lift·s²(1 − s)² (peak `lift` at s = ½)."""
    d = np.asarray(displacement, dtype=np.float64)

    def function(t: Array) -> tuple[Array, Array, Array]:
        s, ds, dds = minimum_jerk(t, start, duration)
        bump = 16.0 * lift * s**2 * (1.0 - s) ** 2
        bump_s = 32.0 * lift * s * (1.0 - s) * (1.0 - 2.0 * s)  # d bump / ds
        bump_ss = 32.0 * lift * (1.0 - 6.0 * s + 6.0 * s**2)  # d² bump / ds²
        position = s[:, None] * d + bump[:, None] * UP
        velocity = ds[:, None] * d + (bump_s * ds)[:, None] * UP
        acceleration = dds[:, None] * d + (bump_ss * ds**2 + bump_s * dds)[:, None] * UP
        return position, velocity, acceleration

    return function


def _semicircle_phase(start: float, duration: float) -> TimeFunction:
    """φ = π s(τ), the angle travelled along the semicircle."""
    return _angle_step(start, duration, np.pi)


def _semicircle(start: float, duration: float, radius: float) -> TimeFunction:
    """From (0, 0, 0) to (2r, 0, 0) over the arc through (r, r, 0): p = r(1 − cos φ, sin φ, 0)."""
    phase = _semicircle_phase(start, duration)

    def function(t: Array) -> tuple[Array, Array, Array]:
        phi, dphi, ddphi = phase(t)
        c, s = np.cos(phi), np.sin(phi)
        zeros = np.zeros_like(phi)
        position = radius * np.stack([1.0 - c, s, zeros], axis=-1)
        tangent = np.stack([s, c, zeros], axis=-1)  # dp/dφ / r
        normal = np.stack([c, -s, zeros], axis=-1)  # d²p/dφ² / r
        velocity = radius * dphi[:, None] * tangent
        acceleration = radius * (ddphi[:, None] * tangent + (dphi**2)[:, None] * normal)
        return position, velocity, acceleration

    return function


def _figure8(start: float, duration: float, size: tuple[float, float]) -> TimeFunction:
    """Gerono lemniscate x = A sin φ, y = B sin φ cos φ, φ = 2π s(τ); starts and ends at 0."""
    phase = _angle_step(start, duration, 2.0 * np.pi)
    a, b = size

    def function(t: Array) -> tuple[Array, Array, Array]:
        phi, dphi, ddphi = phase(t)
        zeros = np.zeros_like(phi)
        p = np.stack([a * np.sin(phi), 0.5 * b * np.sin(2 * phi), zeros], axis=-1)
        p1 = np.stack([a * np.cos(phi), b * np.cos(2 * phi), zeros], axis=-1)  # dp/dφ
        p2 = np.stack([-a * np.sin(phi), -2 * b * np.sin(2 * phi), zeros], axis=-1)  # d²p/dφ²
        velocity = p1 * dphi[:, None]
        acceleration = p2 * (dphi**2)[:, None] + p1 * ddphi[:, None]
        return p, velocity, acceleration

    return function


def _phase_sinusoid(phase: TimeFunction, amplitude: float, harmonic: float) -> TimeFunction:
    """amplitude · sin(harmonic · φ(t)), an angle that follows a path's phase."""

    def function(t: Array) -> tuple[Array, Array, Array]:
        phi, dphi, ddphi = phase(t)
        arg = harmonic * phi
        value = amplitude * np.sin(arg)
        rate = amplitude * harmonic * np.cos(arg) * dphi
        accel = amplitude * harmonic * (np.cos(arg) * ddphi - harmonic * np.sin(arg) * dphi**2)
        return value, rate, accel

    return function


def _sinusoids(frequency: Array, amplitude: Array, phase: Array) -> TimeFunction:
    """Σ_k amplitude_k sin(2π f_k t + phase_k), scalar (N,) output."""

    def function(t: Array) -> tuple[Array, Array, Array]:
        omega = 2.0 * np.pi * frequency
        arg = t[:, None] * omega + phase
        value = np.sin(arg) @ amplitude
        rate = np.cos(arg) @ (amplitude * omega)
        accel = -(np.sin(arg) @ (amplitude * omega**2))
        return value, rate, accel

    return function


def _vector_sinusoids(per_axis: Sequence[TimeFunction]) -> TimeFunction:
    def function(t: Array) -> tuple[Array, Array, Array]:
        parts = [axis_function(t) for axis_function in per_axis]
        return (
            np.stack([p[0] for p in parts], axis=-1),
            np.stack([p[1] for p in parts], axis=-1),
            np.stack([p[2] for p in parts], axis=-1),
        )

    return function


# ------------------------------------------------------------------------------------------
# The hand
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _HandDraw:
    position: TimeFunction  # m, world
    rotations: tuple[_Rotation, ...]  # about device x, y, z
    description: dict[str, object]  # JSON-serialisable


def _draw_sinusoids(
    rng: np.random.Generator,
    count: int,
    frequency_range: tuple[float, float],
    amplitude_range: tuple[float, float],
) -> tuple[Array, Array, Array]:
    frequency = rng.uniform(*frequency_range, size=count)
    amplitude = rng.uniform(*amplitude_range, size=count)
    phase = rng.uniform(0.0, 2.0 * np.pi, size=count)
    return frequency, amplitude, phase


def _draw_hand(rng: np.random.Generator, variation: Variation = DEFAULT_VARIATION) -> _HandDraw:
    """Sway and tremor of a hand holding the phone "still"."""
    position_axes: list[TimeFunction] = []
    description: dict[str, object] = {}
    for axis_name in "xyz":
        f1, a1, p1 = _draw_sinusoids(
            rng, HAND_SWAY_SINUSOIDS, HAND_SWAY_FREQUENCY_RANGE, HAND_SWAY_AMPLITUDE_RANGE
        )
        f2, a2, p2 = _draw_sinusoids(
            rng, HAND_TREMOR_SINUSOIDS, HAND_TREMOR_FREQUENCY_RANGE, HAND_TREMOR_AMPLITUDE_RANGE
        )
        a1, a2 = a1 * variation.sway_scale, a2 * variation.tremor_scale
        position_axes.append(
            _sinusoids(np.concatenate([f1, f2]), np.concatenate([a1, a2]), np.concatenate([p1, p2]))
        )
        description[f"position_{axis_name}"] = {
            "frequency_hz": [*f1.tolist(), *f2.tolist()],
            "amplitude_m": [*a1.tolist(), *a2.tolist()],
        }
    rotations: list[_Rotation] = []
    for index, axis_name in enumerate("xyz"):
        f1, a1, p1 = _draw_sinusoids(
            rng, HAND_SWAY_ANGLE_SINUSOIDS, HAND_SWAY_FREQUENCY_RANGE, HAND_SWAY_ANGLE_RANGE
        )
        f2, a2, p2 = _draw_sinusoids(
            rng, HAND_TREMOR_ANGLE_SINUSOIDS, HAND_TREMOR_FREQUENCY_RANGE, HAND_TREMOR_ANGLE_RANGE
        )
        a1, a2 = a1 * variation.sway_scale, a2 * variation.tremor_scale
        rotations.append(
            _Rotation(
                np.eye(3)[index],
                _sinusoids(
                    np.concatenate([f1, f2]), np.concatenate([a1, a2]), np.concatenate([p1, p2])
                ),
            )
        )
        description[f"angle_about_device_{axis_name}"] = {
            "frequency_hz": [*f1.tolist(), *f2.tolist()],
            "amplitude_deg": [*(a1 / DEG).tolist(), *(a2 / DEG).tolist()],
        }
    return _HandDraw(_vector_sinusoids(position_axes), tuple(rotations), description)


# ------------------------------------------------------------------------------------------
# Scripts
# ------------------------------------------------------------------------------------------

_Z_AXIS = np.array([0.0, 0.0, 1.0])
_X_AXIS = np.array([1.0, 0.0, 0.0])
_Y_AXIS = np.array([0.0, 1.0, 0.0])


def _held_tilt() -> tuple[_Rotation, ...]:
    return (
        _Rotation(_X_AXIS, _constant_angle(HELD_TILT_DEG[0] * DEG)),
        _Rotation(_Y_AXIS, _constant_angle(HELD_TILT_DEG[1] * DEG)),
    )


def _script(
    trajectory: str,
    variation: Variation = DEFAULT_VARIATION,
    rng: np.random.Generator | None = None,
) -> _Motion:
    """The scripted (hand-free) motion of a trajectory, script time 0 = first sample.

    ``rng`` draws the free wave (only that trajectory uses it)."""
    if trajectory in MORE_TRAJECTORIES:
        return _more_script(trajectory, variation, rng or np.random.default_rng(0))
    start = variation.rest_before
    rest_after = variation.rest_after
    speed = variation.speed
    if trajectory == "semicircle":
        # World x along the chord; the device x axis is tangent to the arc: yaw = π/2 − φ.
        end = start + (SEMICIRCLE_DURATION / speed)
        phase = _semicircle_phase(start, (SEMICIRCLE_DURATION / speed))

        def yaw(t: Array) -> tuple[Array, Array, Array]:
            phi, dphi, ddphi = phase(t)
            return np.pi / 2 - phi, -dphi, -ddphi

        return _Motion(
            (_semicircle(start, (SEMICIRCLE_DURATION / speed), SEMICIRCLE_RADIUS),),
            (_Rotation(_Z_AXIS, yaw), *_held_tilt()),
            ((start, end),),
            end + rest_after,
        )
    if trajectory in ("line_1m", "line_30cm"):
        # Device x (to the right of the screen) along world x, the direction of the move.
        length, duration = (
            (1.0, LINE_1M_DURATION / speed)
            if trajectory == "line_1m"
            else (0.3, LINE_30CM_DURATION / speed)
        )
        end = start + duration
        return _Motion(
            (_line(start, duration, (length, 0.0, 0.0)),),
            _held_tilt(),
            ((start, end),),
            end + rest_after,
        )
    if trajectory == "l_shape":
        first_end = start + (L_SHAPE_DURATIONS[0] / speed)
        second_start = first_end + variation.rest_between
        second_end = second_start + (L_SHAPE_DURATIONS[1] / speed)
        return _Motion(
            (
                _line(start, (L_SHAPE_DURATIONS[0] / speed), L_SHAPE_LEGS[0]),
                _line(second_start, (L_SHAPE_DURATIONS[1] / speed), L_SHAPE_LEGS[1]),
            ),
            _held_tilt(),
            ((start, first_end), (second_start, second_end)),
            second_end + rest_after,
        )
    if trajectory == "figure8_tilt":
        end = start + (FIGURE8_DURATION / speed)
        phase = _angle_step(start, (FIGURE8_DURATION / speed), 2.0 * np.pi)
        roll = _phase_sinusoid(phase, FIGURE8_TILT_DEG[0] * DEG, 1.0)
        pitch = _phase_sinusoid(phase, FIGURE8_TILT_DEG[1] * DEG, 2.0)
        return _Motion(
            (_figure8(start, (FIGURE8_DURATION / speed), FIGURE8_SIZE),),
            (*_held_tilt(), _Rotation(_Y_AXIS, roll), _Rotation(_X_AXIS, pitch)),
            ((start, end),),
            end + rest_after,
        )
    if trajectory == "rotation_in_place":
        end = start + (ROTATION_IN_PLACE_DURATION / speed)
        return _Motion(
            (),
            (
                _Rotation(
                    _Z_AXIS,
                    _angle_step(
                        start, (ROTATION_IN_PLACE_DURATION / speed), ROTATION_IN_PLACE_DEG * DEG
                    ),
                ),
                *_held_tilt(),
            ),
            ((start, end),),
            end + rest_after,
        )
    raise ValueError(f"unknown trajectory {trajectory!r}; expected one of {TRAJECTORIES}")


def _more_script(trajectory: str, variation: Variation, rng: np.random.Generator) -> _Motion:
    """The motions of :data:`MORE_TRAJECTORIES` (device x along world x at the start)."""
    start = variation.rest_before
    if trajectory == "fast_move":
        # A push of L at the peak acceleration, and a yaw turn at the peak rate meanwhile.
        duration = math.sqrt(5.77 * FAST_MOVE_LENGTH / FAST_MOVE_PEAK_ACCELERATION)
        duration /= variation.speed
        turn = FAST_MOVE_PEAK_RATE * duration / 1.875
        end = start + duration
        return _Motion(
            (_line(start, duration, (FAST_MOVE_LENGTH, 0.0, 0.0)),),
            (_Rotation(_Z_AXIS, _angle_step(start, duration, turn)), *_held_tilt()),
            ((start, end),),
            end + variation.rest_after,
        )
    if trajectory == "slow_long":
        duration = SLOW_LONG_DURATION / variation.speed
        end = start + duration
        return _Motion(
            (_line(start, duration, (SLOW_LONG_LENGTH, 0.0, 0.0)),),
            _held_tilt(),
            ((start, end),),
            end + variation.rest_after,
        )
    if trajectory == "free_wave":
        duration = variation.wave_duration
        end = start + duration
        axes: list[TimeFunction] = []
        for _ in range(3):
            f, a, p = _draw_sinusoids(
                rng, WAVE_SINUSOIDS, WAVE_FREQUENCY_RANGE, WAVE_AMPLITUDE_RANGE
            )
            axes.append(_faded(_sinusoids(f, a, p), start, end))
        rotations = []
        for axis in (_Z_AXIS, _X_AXIS, _Y_AXIS):
            f, a, p = _draw_sinusoids(rng, WAVE_SINUSOIDS, WAVE_FREQUENCY_RANGE, WAVE_ANGLE_RANGE)
            rotations.append(_Rotation(axis, _faded(_sinusoids(f, a, p), start, end)))
        return _Motion(
            (_vector_sinusoids(axes),),
            (*rotations, *_held_tilt()),
            ((start, end),),
            end + variation.rest_after,
        )
    raise ValueError(f"unknown trajectory {trajectory!r}; expected one of {ALL_TRAJECTORIES}")


def _faded(function: TimeFunction, start: float, end: float) -> TimeFunction:
    """``function`` × an envelope that rises from 0 to 1 over :data:`WAVE_RAMP` s after
    ``start`` and falls back to 0 before ``end`` (minimum jerk): still outside, smooth inside."""

    def faded(t: Array) -> tuple[Array, Array, Array]:
        value, rate, accel = function(t)
        rise, rise_1, rise_2 = minimum_jerk(t, start, WAVE_RAMP)
        fall, fall_1, fall_2 = minimum_jerk(t, end - WAVE_RAMP, WAVE_RAMP)
        envelope, envelope_1, envelope_2 = rise - fall, rise_1 - fall_1, rise_2 - fall_2
        return (
            envelope * value,
            envelope_1 * value + envelope * rate,
            envelope_2 * value + 2.0 * envelope_1 * rate + envelope * accel,
        )

    return faded


def _tremor_noise(rng: np.random.Generator, rms: float) -> TimeFunction:
    """Band-limited random tremor: per axis many sinusoids over :data:`TREMOR_NOISE_BAND` of
    equal amplitude and random phase, scaled to an acceleration RMS of ``rms`` m/s²."""
    axes: list[TimeFunction] = []
    for _ in range(3):
        frequency = rng.uniform(*TREMOR_NOISE_BAND, size=TREMOR_NOISE_SINUSOIDS)
        phase = rng.uniform(0.0, 2.0 * np.pi, size=TREMOR_NOISE_SINUSOIDS)
        omega_squared = (2.0 * np.pi * frequency) ** 2
        # RMS of Σ A ω² sin(·) is A √(Σ ω⁴ / 2).
        amplitude = rms / math.sqrt(float(np.sum(omega_squared**2)) / 2.0)
        axes.append(_sinusoids(frequency, np.full(frequency.shape, amplitude), phase))
    return _vector_sinusoids(axes)


def _tap(start: float, duration: float, peak: float, direction: Array) -> TimeFunction:
    """A finger's tap: a(τ) = peak sin(2π τ / d) along ``direction`` for one period d, so
    the velocity returns to zero and the phone ends ``peak d² / 2π`` further."""
    omega = 2.0 * np.pi / duration
    unit = direction / np.linalg.norm(direction)

    def function(t: Array) -> tuple[Array, Array, Array]:
        tau = np.clip(t - start, 0.0, duration)
        inside = (t > start) & (t < start + duration)
        a = np.where(inside, peak * np.sin(omega * tau), 0.0)
        v = np.where(inside, peak / omega * (1.0 - np.cos(omega * tau)), 0.0)
        p = peak / omega * (tau - np.sin(omega * tau) / omega)
        return p[:, None] * unit, v[:, None] * unit, a[:, None] * unit

    return function


def _with_variation(
    motion: _Motion, variation: Variation, rng: np.random.Generator
) -> tuple[_Motion, list[dict[str, float]]]:
    """Band-limited tremor and taps added to a motion (drawn from the variation's stream)."""
    translations = list(motion.translations)
    if variation.tremor_noise > 0.0:
        translations.append(_tremor_noise(rng, variation.tremor_noise))
    taps: list[dict[str, float]] = []
    rests = _rests(motion.moves, motion.duration)
    for _ in range(variation.taps):
        rest_start, rest_end = rests[int(rng.integers(len(rests)))]
        duration = float(rng.uniform(*TAP_DURATION_RANGE))
        if rest_end - rest_start < duration + 0.2:
            continue
        start = float(rng.uniform(rest_start + 0.1, rest_end - duration - 0.1))
        peak = float(rng.uniform(*TAP_PEAK_RANGE))
        direction = np.array([*rng.normal(0.0, 0.3, 2), 1.0])  # mostly into the screen
        translations.append(_tap(start, duration, peak, direction))
        taps.append({"start_s": start, "duration_s": duration, "peak_m_s2": peak})
    changed = _Motion(tuple(translations), motion.rotations, motion.moves, motion.duration)
    return changed, taps


def _with_hand(motion: _Motion, hand: _HandDraw) -> _Motion:
    return _Motion(
        (*motion.translations, hand.position),
        (*motion.rotations, *hand.rotations),
        motion.moves,
        motion.duration,
    )


def _rests(moves: Sequence[tuple[float, float]], duration: float) -> list[list[float]]:
    edges = [0.0, *[x for move in moves for x in move], duration]
    return [[edges[i], edges[i + 1]] for i in range(0, len(edges), 2)]


def _describe_moves(motion: _Motion) -> list[dict[str, object]]:
    out: list[dict[str, object]] = []
    for start, end in motion.moves:
        count = max(2, round((end - start) * PATH_LENGTH_RATE_HZ) + 1)
        grid = np.linspace(start, end, count)
        kinematics = _evaluate(motion, grid)
        speed = np.linalg.norm(kinematics.velocity, axis=1)
        path_length = float(np.sum(0.5 * (speed[1:] + speed[:-1]) * np.diff(grid)))
        displacement = kinematics.position[-1] - kinematics.position[0]
        rotation = quat.angle_between(kinematics.orientation[0], kinematics.orientation[-1])
        out.append(
            {
                "start_s": start,
                "end_s": end,
                "displacement_m": displacement.tolist(),
                "path_length_m": path_length,
                "rotation_deg": float(rotation) / DEG,
            }
        )
    return out


# ------------------------------------------------------------------------------------------
# Sensors, delivery and the OS orientation
# ------------------------------------------------------------------------------------------


def _delivery_times(
    duration: float,
    rate_hz: float,
    phone: PhoneErrors,
    rng: np.random.Generator,
    ideal: bool,
    drop_scale: float = 1.0,
) -> tuple[Array, list[list[float]]]:
    """Event times (s, strictly increasing, first at 0) and the dropped gaps [[t0, t1], …]."""
    period = 1.0 / rate_hz
    count = int(np.floor(duration * rate_hz + 1e-9)) + 1
    t = np.arange(count, dtype=np.float64) * period
    if ideal:
        return t, []
    limit = JITTER_CLIP_FRACTION * period
    jitter = np.clip(rng.normal(0.0, phone.delivery_jitter, count), -limit, limit)
    jitter[0] = 0.0
    t = t + jitter
    keep = np.ones(count, dtype=bool)
    gaps: list[list[float]] = []
    starts = np.flatnonzero(rng.random(count) < phone.drop_probability * drop_scale)
    lengths = rng.uniform(*DROP_GAP_RANGE, size=starts.shape[0])
    for start, length in zip(starts, lengths, strict=True):
        if start == 0 or not keep[start]:
            continue
        dropped = (t > t[start]) & (t < t[start] + length)
        dropped[-1] = False  # keep the last event so the recording spans its script
        keep &= ~dropped
        gaps.append([float(t[start]), float(t[start] + length)])
    return t[keep], gaps


def _lever_arm_force(motion: _Motion, t: Array, rate: Array, lever_arm: Vector3 | None) -> Array:
    """(N, 3) m/s², device frame: ω × (ω × r) + α × r, what the sensor at r feels besides f.

    α by a central difference of the exact body rate (error O(step²), far below the noise)."""
    if lever_arm is None or not any(lever_arm):
        return np.zeros_like(rate)
    r = np.asarray(lever_arm, dtype=np.float64)
    step = ANGULAR_ACCELERATION_STEP
    angular_acceleration = (
        _evaluate(motion, t + step).angular_rate - _evaluate(motion, t - step).angular_rate
    ) / (2.0 * step)
    return np.cross(rate, np.cross(rate, r)) + np.cross(angular_acceleration, r)


def _measure(
    kinematics: _Kinematics,
    phone: PhoneErrors,
    noise_rate_hz: float,
    rng: np.random.Generator,
    lever_force: Array | None = None,
) -> tuple[Array, Array]:
    """Unrounded accelerometer (m/s²) and gyroscope (rad/s) readings, device frame.

    ``lever_force``: what the sensor's offset from the reference point adds (m/s²)."""
    n = kinematics.position.shape[0]
    accelerometer_sigma = phone.accelerometer_noise_density * np.sqrt(noise_rate_hz)
    gyroscope_sigma = phone.gyroscope_noise_density * np.sqrt(noise_rate_hz)
    force = kinematics.specific_force
    if lever_force is not None:
        force = force + lever_force
    accelerometer = (
        force @ np.asarray(phone.accelerometer_matrix).T
        + np.asarray(phone.accelerometer_bias)
        + rng.normal(0.0, 1.0, (n, 3)) * accelerometer_sigma
    )
    gyroscope = (
        kinematics.angular_rate @ np.asarray(phone.gyroscope_matrix).T
        + np.asarray(phone.gyroscope_bias)
        + rng.normal(0.0, 1.0, (n, 3)) * gyroscope_sigma
    )
    return accelerometer, gyroscope


def round_to_step(values: Array, step: float) -> Array:
    """Round to the nearest multiple of step (Chromium's privacy rounding); 0: unrounded."""
    values = np.asarray(values, dtype=np.float64)
    return np.round(values / step) * step if step > 0.0 else values


def round_orientation_like_browser(orientation: Array) -> Array:
    """Round through the W3C angles to 0.1°, as ``deviceorientation`` reports them."""
    angles = round_to_step(
        frames.w3c_angles_from_orientation(orientation), ORIENTATION_ROUNDING_DEG
    )
    return frames.orientation_from_w3c_angles(angles[..., 0], angles[..., 1], angles[..., 2])


def _complementary_filter(
    t: Array, accelerometer: Array, gyroscope: Array, q0: Array, phone: PhoneErrors
) -> Array:
    """The OS fusion: gyro propagation, accelerometer levelling, yaw drift. (N, 4) output.

    Per step: q ← exp(drift·dt ẑ_world) ⊗ q ⊗ exp(ω dt) ⊗ exp(δ), δ = (dt/τ) (m × u), with m the
    measured up direction and u = Rᵀ ẑ the predicted one (device frame): δ turns u toward m.
    """
    out = np.empty((t.shape[0], 4))
    w, x, y, z = (float(v) for v in quat.normalize(q0))
    out[0] = (w, x, y, z)
    gain_per_second = 1.0 / phone.os_tilt_time_constant  # 1/s
    drift = phone.os_yaw_drift_rate
    dts = np.diff(t)
    acc = accelerometer.tolist()
    gyro = gyroscope.tolist()
    for k in range(1, t.shape[0]):
        dt = float(dts[k - 1])
        # Body rotation: gyro (previous sample held) plus levelling, composed as one small
        # rotation vector; both are small per 5 ms step.
        u_x = 2.0 * (x * z - w * y)
        u_y = 2.0 * (y * z + w * x)
        u_z = 1.0 - 2.0 * (x * x + y * y)
        a_x, a_y, a_z = acc[k]
        norm = (a_x * a_x + a_y * a_y + a_z * a_z) ** 0.5
        m_x, m_y, m_z = a_x / norm, a_y / norm, a_z / norm
        g = gain_per_second * dt
        r_x = gyro[k - 1][0] * dt + g * (m_y * u_z - m_z * u_y)
        r_y = gyro[k - 1][1] * dt + g * (m_z * u_x - m_x * u_z)
        r_z = gyro[k - 1][2] * dt + g * (m_x * u_y - m_y * u_x)
        angle = (r_x * r_x + r_y * r_y + r_z * r_z) ** 0.5
        c = math.cos(0.5 * angle)
        s = 0.5 if angle < 1e-12 else math.sin(0.5 * angle) / angle
        b_w, b_x, b_y, b_z = c, s * r_x, s * r_y, s * r_z
        w, x, y, z = (
            w * b_w - x * b_x - y * b_y - z * b_z,
            w * b_x + x * b_w + y * b_z - z * b_y,
            w * b_y - x * b_z + y * b_w + z * b_x,
            w * b_z + x * b_y - y * b_x + z * b_w,
        )
        # Yaw drift: a rotation about world z, applied on the left.
        half = 0.5 * drift * dt
        d_w, d_z = math.cos(half), math.sin(half)
        w, x, y, z = d_w * w - d_z * z, d_w * x - d_z * y, d_w * y + d_z * x, d_w * z + d_z * w
        norm = (w * w + x * x + y * y + z * z) ** 0.5
        w, x, y, z = w / norm, x / norm, y / norm, z / norm
        out[k] = (w, x, y, z)
    return out


def _interpolate_orientation(t_grid: Array, orientation: Array, t: Array) -> Array:
    index = np.clip(np.searchsorted(t_grid, t, side="right") - 1, 0, t_grid.shape[0] - 2)
    fraction = np.clip((t - t_grid[index]) / (t_grid[index + 1] - t_grid[index]), 0.0, 1.0)
    return quat.slerp(orientation[index], orientation[index + 1], fraction)


def _os_orientation(
    motion: _Motion,
    phone: PhoneErrors,
    rng: np.random.Generator,
    t: Array,
    lever_arm: Vector3 | None = None,
) -> Array:
    """The OS's unrounded orientation estimate at the delivery times t (lag included)."""
    period = 1.0 / OS_FILTER_RATE_HZ
    t_grid = np.arange(-OS_WARMUP - phone.os_lag, motion.duration + period, period)
    kinematics = _evaluate(motion, t_grid)
    lever_force = _lever_arm_force(motion, t_grid, kinematics.angular_rate, lever_arm)
    accelerometer, gyroscope = _measure(kinematics, phone, OS_FILTER_RATE_HZ, rng, lever_force)
    # The OS has calibrated its gyroscope bias away; the slow yaw drift stands for what is left.
    gyroscope = gyroscope - np.asarray(phone.gyroscope_bias)
    # Start levelled on the first accelerometer reading, heading = truth + the OS yaw offset.
    q_true = kinematics.orientation[0]
    up_true = quat.rotate(quat.conjugate(q_true), UP)
    levelled = quat.multiply(q_true, quat.from_two_vectors(accelerometer[0], up_true))
    yaw_offset = quat.from_axis_angle(_Z_AXIS, phone.os_yaw_offset)
    q0 = quat.multiply(yaw_offset, levelled)
    estimate = _complementary_filter(t_grid, accelerometer, gyroscope, q0, phone)
    return quat.canonical(_interpolate_orientation(t_grid, estimate, t - phone.os_lag))


def _render(
    motion: _Motion,
    *,
    phone: PhoneErrors,
    rate_hz: float,
    ideal: bool,
    rng: np.random.Generator,
    variation: Variation = DEFAULT_VARIATION,
    lever_arm: Vector3 | None = None,
) -> tuple[Samples, Truth, dict[str, object]]:
    """Sample the motion at delivery times through the phone's sensors and the browser."""
    if not rate_hz > 0.0:
        raise ValueError(f"rate_hz must be positive, got {rate_hz}")
    t, gaps = _delivery_times(motion.duration, rate_hz, phone, rng, ideal, variation.drop_scale)
    acc_step, gyro_step = variation.accelerometer_rounding, variation.gyroscope_rounding_deg
    kinematics = _evaluate(motion, t)
    truth = Truth(
        position=kinematics.position - kinematics.position[0],
        orientation=quat.canonical(kinematics.orientation),
    )
    lever_force = _lever_arm_force(motion, t, kinematics.angular_rate, lever_arm)
    accelerometer, gyroscope = _measure(kinematics, phone, rate_hz, rng, lever_force)
    if ideal:
        os_orientation = truth.orientation
        linear_acceleration = (
            quat.rotate(quat.conjugate(kinematics.orientation), kinematics.acceleration)
            + lever_force
        )
    else:
        os_unrounded = _os_orientation(motion, phone, rng, t, lever_arm)
        gravity_device = STANDARD_GRAVITY * quat.rotate(quat.conjugate(os_unrounded), UP)
        linear_acceleration = round_to_step(accelerometer - gravity_device, acc_step)
        os_orientation = quat.canonical(round_orientation_like_browser(os_unrounded))
        accelerometer = round_to_step(accelerometer, acc_step)
        gyroscope = round_to_step(gyroscope / DEG, gyro_step) * DEG
    samples = Samples.create(t, accelerometer, gyroscope, os_orientation, linear_acceleration)
    metadata: dict[str, object] = {
        "rate_hz": rate_hz,
        "ideal": ideal,
        "gravity_m_s2": STANDARD_GRAVITY,
        "errors": phone.to_dict(),
        "noise_per_sample": {
            "accelerometer_m_s2": phone.accelerometer_noise_density * float(np.sqrt(rate_hz)),
            "gyroscope_rad_s": phone.gyroscope_noise_density * float(np.sqrt(rate_hz)),
        },
        "rounding": None
        if ideal
        else {
            "accelerometer_m_s2": acc_step,
            "gyroscope_deg_s": gyro_step,
            "orientation_deg": ORIENTATION_ROUNDING_DEG,
        },
        "dropped_gaps": gaps,
    }
    if lever_arm is not None:
        metadata["lever_arm_m"] = list(lever_arm)
    return samples, truth, metadata


def _choose_phone(seed: int, ideal: bool, phone: PhoneErrors | None) -> PhoneErrors:
    if ideal:
        if phone is not None:
            raise ValueError("ideal=True turns every error off; do not pass a phone with it")
        return PhoneErrors.ideal()
    return draw_phone(seed) if phone is None else phone


# ------------------------------------------------------------------------------------------
# Public entry points
# ------------------------------------------------------------------------------------------


def simulate(
    trajectory: str,
    *,
    seed: int = 0,
    rate_hz: float = 60.0,
    ideal: bool = False,
    hand: bool = True,
    phone: PhoneErrors | None = None,
    variation: Variation | None = None,
    lever_arm: Vector3 | None = None,
) -> Recording:
    """A recording of one scripted trajectory (see :data:`ALL_TRAJECTORIES`) with its truth.

    ``lever_arm`` (m, device frame): the accelerometer's offset from the reference point whose
    truth is given (see :func:`draw_lever_arm`); None puts it at that point (metadata
    ``lever_arm_m`` when given).

    ``phone`` defaults to ``draw_phone(seed)``; ``ideal=True`` turns off every error (sensor,
    hand, jitter, drops, rounding, OS) and samples at exactly ``rate_hz``; ``hand=False`` is a
    phone moved by a robot arm / resting on a table between moves (no sway or tremor).

    World frame: z up; ``semicircle`` goes from the origin to (1, 0, 0) through (0.5, 0.5, 0)
    with the device x axis tangent to the arc (yaw 90° → −90°); the lines and the L's first
    leg go along world x with the device x along world x; the L's second leg along world y;
    the figure-8 lies in the xy plane; ``rotation_in_place`` yaws 180° about world z.
    Metadata: ``trajectory``, ``seed``, ``errors`` (the phone's draw), ``hand`` (its draw or
    None), ``moves`` (start_s, end_s, displacement_m, path_length_m, rotation_deg), ``rests``.
    """
    if trajectory not in ALL_TRAJECTORIES:
        raise ValueError(f"unknown trajectory {trajectory!r}; expected one of {ALL_TRAJECTORIES}")
    variation = variation or DEFAULT_VARIATION
    phone = _choose_phone(seed, ideal, phone)
    index = ALL_TRAJECTORIES.index(trajectory)
    rng = np.random.default_rng([seed, _RUN_STREAM, index])
    own = np.random.default_rng([seed, _FAMILY_STREAM, index])  # waves, taps, tremor noise
    motion = _script(trajectory, variation, own)
    hand_description: dict[str, object] | None = None
    taps: list[dict[str, float]] = []
    if hand and not ideal:
        hand_draw = _draw_hand(rng, variation)
        motion = _with_hand(motion, hand_draw)
        hand_description = hand_draw.description
        motion, taps = _with_variation(motion, variation, own)
    samples, truth, metadata = _render(
        motion,
        phone=phone,
        rate_hz=rate_hz,
        ideal=ideal,
        rng=rng,
        variation=variation,
        lever_arm=lever_arm,
    )
    metadata = {
        "trajectory": trajectory,
        "seed": seed,
        **metadata,
        "variation": asdict(variation),
        "taps": taps,
        "hand": hand_description,
        "moves": _describe_moves(motion),
        "rests": _rests(motion.moves, motion.duration),
    }
    return Recording(samples=samples, truth=truth, metadata=metadata)


# A sensor on a shoe walking a closed loop (``simulate_walk``): strides along the sides of a
# regular polygon, each a swing between two stance phases in which the foot is still.
WALK_STRIDES_RANGE = (12, 20)  # strides, the loop's sides (it closes after one turn)
WALK_STRIDE_LENGTH_RANGE = (1.2, 1.6)  # m
WALK_SWING_RANGE = (0.6, 0.9)  # s, the foot in the air
WALK_STANCE_RANGE = (0.15, 0.5)  # s, the foot flat on the ground
WALK_LIFT_RANGE = (0.05, 0.12)  # m, the swing's peak height
WALK_PITCH_RANGE = (0.6, 0.9)  # rad, the swing's toe-off/heel-strike pitch amplitude
WALK_IMPACT_RANGE = (15.0, 30.0)  # m/s², the heel strike's peak (down, then back up)
WALK_IMPACT_DURATION_RANGE = (0.04, 0.06)  # s, each half of the heel strike
WALK_REST = (2.0, 3.0)  # s, standing still before and after the walk


def _swing_pitch(start: float, duration: float, amplitude: float) -> TimeFunction:
    """θ = A sin(2πτ) sin²(πτ) about the foot's lateral axis over one swing (τ in [0, 1]):
    toe down at toe-off, toe up before heel strike, still at both ends."""

    def function(t: Array) -> tuple[Array, Array, Array]:
        tau = np.clip((t - start) / duration, 0.0, 1.0)
        inside = ((t - start) > 0.0) & ((t - start) < duration)
        w = 2.0 * np.pi
        # sin(2πτ) sin²(πτ) = (sin wτ − ½ sin 2wτ) / 2
        angle = 0.5 * amplitude * (np.sin(w * tau) - 0.5 * np.sin(2 * w * tau))
        rate = 0.5 * amplitude * w * (np.cos(w * tau) - np.cos(2 * w * tau)) / duration
        accel = 0.5 * amplitude * w * w * (2 * np.sin(2 * w * tau) - np.sin(w * tau)) / duration**2
        return angle, np.where(inside, rate, 0.0), np.where(inside, accel, 0.0)

    return function


def simulate_walk(
    *,
    seed: int = 0,
    rate_hz: float = 60.0,
    ideal: bool = False,
    phone: PhoneErrors | None = None,
    variation: Variation | None = None,
) -> Recording:
    """A foot-mounted sensor walking a closed loop: it ends where it started.

    The loop is a regular polygon of 12–20 sides of 1.2–1.6 m (world x along the first), one
    stride per side: the foot rests 2–3 s, then swings (0.6–0.9 s: a minimum-jerk stride
    lifted 5–12 cm, pitched ±0.6–0.9 rad, turned to the next side's heading, ending in a
    heel strike of 15–30 m/s²) between stance phases of 0.15–0.5 s, and rests again at the
    start. Device x points forward, z up.
    Without a hand (a shoe does not sway); the phone's sensor errors and the browser's
    delivery as in :func:`simulate` (drops off unless ``variation`` asks for them).
    Metadata: as :func:`simulate`'s, with ``strides`` and ``stances`` (start_s, end_s).
    """
    variation = variation or Variation(drop_scale=0.0)
    phone = _choose_phone(seed, ideal, phone)
    draw = np.random.default_rng([seed, _FAMILY_STREAM, 101])
    rng = np.random.default_rng([seed, _RUN_STREAM, 101])
    sides = int(draw.integers(WALK_STRIDES_RANGE[0], WALK_STRIDES_RANGE[1] + 1))
    length = float(draw.uniform(*WALK_STRIDE_LENGTH_RANGE))
    lift = float(draw.uniform(*WALK_LIFT_RANGE))
    pitch = float(draw.uniform(*WALK_PITCH_RANGE))
    turn = 2.0 * np.pi / sides
    clock = float(draw.uniform(*WALK_REST))
    translations: list[TimeFunction] = []
    yaw_steps: list[TimeFunction] = []
    pitches: list[TimeFunction] = []
    moves: list[tuple[float, float]] = []
    stances: list[list[float]] = []
    for side in range(sides):
        swing = float(draw.uniform(*WALK_SWING_RANGE))
        heading = side * turn
        step = length * np.array([np.cos(heading), np.sin(heading), 0.0])
        translations.append(_lifted_line(clock, swing, step, lift))
        # The heel strike at the swing's end: a jolt down and back, no net displacement.
        impact = float(draw.uniform(*WALK_IMPACT_RANGE))
        half = float(draw.uniform(*WALK_IMPACT_DURATION_RANGE))
        strike = clock + swing - 2.0 * half
        translations.append(_tap(strike, half, impact, -UP))
        translations.append(_tap(strike + half, half, impact, UP))
        if side < sides - 1:
            # Turned toward the next side during the swing (the last one ends facing forward
            # again after a full turn: it turns back to the first heading, 2π later).
            yaw_steps.append(_angle_step(clock, swing, turn))
        else:
            yaw_steps.append(_angle_step(clock, swing, turn - 2.0 * np.pi))
        pitches.append(_swing_pitch(clock, swing, pitch))
        moves.append((clock, clock + swing))
        clock += swing
        if side < sides - 1:
            stance = float(draw.uniform(*WALK_STANCE_RANGE))
            stances.append([clock, clock + stance])
            clock += stance
    duration = clock + float(draw.uniform(*WALK_REST))

    def summed(functions: Sequence[TimeFunction]) -> TimeFunction:
        def function(t: Array) -> tuple[Array, Array, Array]:
            parts = [f(t) for f in functions]
            return (
                sum(p[0] for p in parts),
                sum(p[1] for p in parts),
                sum(p[2] for p in parts),
            )  # type: ignore[return-value]

        return function

    motion = _Motion(
        tuple(translations),
        (_Rotation(_Z_AXIS, summed(yaw_steps)), _Rotation(_Y_AXIS, summed(pitches))),
        tuple(moves),
        duration,
    )
    samples, truth, metadata = _render(
        motion, phone=phone, rate_hz=rate_hz, ideal=ideal, rng=rng, variation=variation
    )
    metadata = {
        "trajectory": "foot_walk",
        "seed": seed,
        **metadata,
        "variation": asdict(variation),
        "strides": sides,
        "stride_length_m": length,
        "path_length_m": sides * length,
        "loop_closed": True,
        "stances": stances,
        "moves": _describe_moves(motion),
        "rests": _rests(motion.moves, motion.duration),
    }
    return Recording(samples=samples, truth=truth, metadata=metadata)


def _placement_rotation(rng: np.random.Generator, placement_error_deg: float) -> Array:
    """A small random rotation: each device-axis component of its vector ~ N(0, error)."""
    return quat.from_rotation_vector(rng.normal(0.0, placement_error_deg * DEG, 3))


def simulate_calibration(
    method: str,
    *,
    seed: int = 0,
    phone: PhoneErrors | None = None,
    rate_hz: float = 60.0,
    placement_error_deg: float = 3.0,
    ideal: bool = False,
    poses: Sequence[str] | None = None,
    hold_s: float | Sequence[float] = POSE_HOLD,
    hand: bool = False,
) -> Recording:
    """Static calibration poses on a table, moved by hand between them.

    ``four-pose`` is the thesis's sequence: face up, on its bottom edge (+y up), on its left
    edge (+x up), face up again; ``six-face`` puts each device axis up and down once. Each pose
    is held :data:`POSE_HOLD` s (no hand sway: the phone rests on the table, only sensor noise),
    with a random heading and a placement error (rotation-vector components about the device
    axes ~ N(0, placement_error_deg)); the moves take :data:`POSE_MOVE_DURATION` s and lift the
    phone a little. Metadata ``poses``: per pose its ``name``, static interval ``start_s``,
    ``end_s``, ``up_device`` (the unit vector on which an ideal accelerometer reads +g; gravity
    points the opposite way) and ``specific_force_device_m_s2`` (= g · up_device).

    Variations (the defaults give the recordings above): ``poses``, names of
    :data:`CALIBRATION_POSES` in the order held, instead of the method's sequence; ``hold_s``,
    one hold (s) for every pose or one per pose; ``hand``, a hand steadies the phone all along
    (the sway and tremor of :func:`simulate`'s hand, in the poses too).
    """
    if method not in _CALIBRATION_SEQUENCES:
        raise ValueError(f"unknown calibration method {method!r}; expected {CALIBRATION_METHODS}")
    phone = _choose_phone(seed, ideal, phone)
    rng = np.random.default_rng([seed, _CALIBRATION_STREAM, CALIBRATION_METHODS.index(method)])
    names = tuple(poses) if poses is not None else _CALIBRATION_SEQUENCES[method]
    unknown = [name for name in names if name not in _POSES]
    if unknown or not names:
        raise ValueError(f"unknown calibration poses {unknown}; expected {CALIBRATION_POSES}")
    holds = [float(hold_s)] * len(names) if isinstance(hold_s, int | float) else list(hold_s)
    if len(holds) != len(names) or not all(hold > 0.0 for hold in holds):
        raise ValueError(f"hold_s needs {len(names)} positive holds, got {hold_s}")
    heading = rng.uniform(-np.pi, np.pi)
    orientations: list[Array] = []
    positions: list[Array] = []
    for name in names:
        nominal, up_axis = _POSES[name]
        heading_k = heading + rng.uniform(-POSE_YAW_LIMIT, POSE_YAW_LIMIT)
        q = quat.multiply(
            quat.multiply(quat.from_axis_angle(_Z_AXIS, heading_k), nominal),
            _placement_rotation(rng, placement_error_deg),
        )
        orientations.append(quat.normalize(q))
        shift = rng.uniform(-POSE_SHIFT_LIMIT, POSE_SHIFT_LIMIT, 2)
        positions.append(np.array([shift[0], shift[1], 0.5 * PHONE_SIZE[up_axis]]))
    # q(t) = Q_0 ⊗ Δ_1(t) ⊗ … ⊗ Δ_n(t), Δ_k turning pose k-1 into pose k about a fixed axis.
    rotations: list[_Rotation] = []
    rotvec0 = quat.to_rotation_vector(orientations[0])
    angle0 = float(np.linalg.norm(rotvec0))
    if angle0 > 0.0:
        rotations.append(_Rotation(rotvec0 / angle0, _constant_angle(angle0)))
    translations: list[TimeFunction] = [
        _constant_position(positions[0]),
    ]
    moves: list[tuple[float, float]] = []
    intervals: list[tuple[float, float]] = []
    time = 0.0
    for k in range(1, len(names)):
        intervals.append((time, time + holds[k - 1]))
        start = time + holds[k - 1]
        delta = quat.multiply(quat.conjugate(orientations[k - 1]), orientations[k])
        rotvec = quat.to_rotation_vector(delta)
        angle = float(np.linalg.norm(rotvec))
        if angle > 0.0:
            rotations.append(
                _Rotation(rotvec / angle, _angle_step(start, POSE_MOVE_DURATION, angle))
            )
        translations.append(
            _lifted_line(start, POSE_MOVE_DURATION, positions[k] - positions[k - 1], POSE_LIFT)
        )
        moves.append((start, start + POSE_MOVE_DURATION))
        time = start + POSE_MOVE_DURATION
    intervals.append((time, time + holds[-1]))
    motion = _Motion(tuple(translations), tuple(rotations), tuple(moves), time + holds[-1])
    hand_description: dict[str, object] | None = None
    if hand and not ideal:
        hand_draw = _draw_hand(rng)
        motion = _with_hand(motion, hand_draw)
        hand_description = hand_draw.description
    samples, truth, metadata = _render(motion, phone=phone, rate_hz=rate_hz, ideal=ideal, rng=rng)
    held: list[dict[str, object]] = []
    for name, (start, end) in zip(names, intervals, strict=True):
        middle = _evaluate(motion, np.array([0.5 * (start + end)]))
        up_device = quat.rotate(quat.conjugate(middle.orientation[0]), UP)
        held.append(
            {
                "name": name,
                "start_s": start,
                "end_s": end,
                "up_device": up_device.tolist(),
                "specific_force_device_m_s2": (STANDARD_GRAVITY * up_device).tolist(),
            }
        )
    metadata = {
        "calibration": method,
        "seed": seed,
        "placement_error_deg": placement_error_deg,
        **metadata,
        "hand": hand_description,
        "poses": held,
        "moves": _describe_moves(motion),
        "rests": [[start, end] for start, end in intervals],
    }
    return Recording(samples=samples, truth=truth, metadata=metadata)
