"""Simulated motions for the lever arm: the wizard's corner turns and a tape-measure move with a
turn, rendered through the same phone, hand and browser model as ``core.simulate``.

Frames and units as in ``core.simulate`` (world z up, device frame as in the browser, SI);
positions are of the reference point (``core.lever_arm``), the accelerometer sits at the lever
arm from it.

Corner turns (:func:`simulate_corner_turns`): the phone lies flat, screen up, on a table tilted
by a fraction of a degree; it rests, is swung back and forth about its bottom-left corner
(``θ(t) = A (1 − cos 2πf(t − t₀)) / 2``, a few swings of tens of degrees at under 1 Hz), rests,
and is swung about its bottom-right corner. The fingertip holding a corner sits within
:data:`PIVOT_PLACEMENT_LIMIT` of it and wanders by a fraction of a millimetre. With ``c`` the
pivot (device frame, from the reference point) and ``T`` the table's tilt, the reference point
moves as ``p(t) = p₀ + T (I − R_z(θ)) c`` and the orientation is ``T R_z(θ)``.

Pure numpy: no file, network or asyncio access.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording

# The simulator's building blocks, used as they are so these motions get the same error model.
from phonepose.core.simulate import (
    TimeFunction,
    _angle_step,
    _constant_angle,
    _draw_hand,
    _draw_sinusoids,
    _held_tilt,
    _line,
    _Motion,
    _render,
    _rests,
    _Rotation,
    _sinusoids,
    _vector_sinusoids,
    _with_hand,
)

FAMILIES: tuple[str, ...] = ("semicircle", "rotation_in_place", "figure8_tilt", "tape_turn")

# --- corner turns ---
CORNER_REST_BEFORE = 2.0  # s, still before the first corner (the gyroscope's bias)
CORNER_REST_BETWEEN = 2.0  # s, still while the fingertip moves to the other corner
CORNER_REST_AFTER = 1.0  # s
SWING_AMPLITUDE_RANGE = (40.0 * sim.DEG, 70.0 * sim.DEG)  # rad, A of each corner's swings
SWING_FREQUENCY_RANGE = (0.5, 0.9)  # Hz
SWINGS = 5  # back-and-forth swings per corner
TABLE_TILT_LIMIT = 0.7 * sim.DEG  # rad, ± about world x and y
PIVOT_PLACEMENT_LIMIT = 0.0015  # m, ± per axis: where the fingertip holds the corner
PIVOT_WANDER_RANGE = (0.1e-3, 0.4e-3)  # m, per sinusoid, 2 per axis
PIVOT_WANDER_FREQUENCY_RANGE = (0.3, 2.0)  # Hz
PIVOT_WANDER_SINUSOIDS = 2
_CORNER_STREAM = 4  # SeedSequence key, apart from simulate's phone, run and calibration draws

# --- tape-measure move with a turn ---
TAPE_TURN_LENGTH = 0.5  # m, along world x
TAPE_TURN_DURATION = 3.0  # s
TAPE_TURN_DEG = 90.0  # deg of yaw during the move
_TAPE_TURN_STREAM = 5

_X_AXIS = np.array([1.0, 0.0, 0.0])
_Y_AXIS = np.array([0.0, 1.0, 0.0])
_Z_AXIS = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class CornerTurns:
    """The recording and what the fit should find."""

    recording: Recording
    lever_arm: Array  # (3,) m, the truth: sensor − reference point, device frame
    width: float  # m, the body's width (the corners' distance)


def _swing(start: float, frequency: float, amplitude: float, swings: int) -> TimeFunction:
    """A (1 − cos 2πf(t − start)) / 2 for `swings` periods, 0 outside."""
    stop = start + swings / frequency
    omega = 2.0 * np.pi * frequency

    def function(t: Array) -> tuple[Array, Array, Array]:
        inside = (t >= start) & (t <= stop)
        phase = omega * (t - start)
        value = np.where(inside, 0.5 * amplitude * (1.0 - np.cos(phase)), 0.0)
        rate = np.where(inside, 0.5 * amplitude * omega * np.sin(phase), 0.0)
        accel = np.where(inside, 0.5 * amplitude * omega**2 * np.cos(phase), 0.0)
        return value, rate, accel

    return function


def _about_pivot(angle: TimeFunction, pivot: Array, tilt: Array) -> TimeFunction:
    """p = T (I − R_z(θ)) c: the reference point while the body turns by θ about the pivot c."""
    c = np.asarray(pivot, dtype=np.float64)
    tilt_matrix = quat.to_matrix(tilt)

    def function(t: Array) -> tuple[Array, Array, Array]:
        theta, rate, accel = angle(t)
        cos, sin = np.cos(theta), np.sin(theta)
        turned = np.stack([cos * c[0] - sin * c[1], sin * c[0] + cos * c[1], c[2] + 0 * theta], -1)
        across = np.cross(_Z_AXIS, turned)  # ẑ × R_z c
        inward = np.cross(_Z_AXIS, across)  # ẑ × (ẑ × R_z c)
        position = c - turned
        velocity = -rate[:, None] * across
        acceleration = -(accel[:, None] * across + (rate**2)[:, None] * inward)
        return (
            position @ tilt_matrix.T,
            velocity @ tilt_matrix.T,
            acceleration @ tilt_matrix.T,
        )

    return function


def simulate_corner_turns(
    *,
    seed: int = 0,
    phone: sim.PhoneErrors | None = None,
    lever_arm: sim.Vector3 | None = None,
    rate_hz: float = 60.0,
    width: float = sim.PHONE_SIZE[0],
) -> CornerTurns:
    """The wizard's motion: turns about the bottom-left, then the bottom-right corner.

    ``phone`` and ``lever_arm`` default to the seed's draws (``sim.draw_phone``,
    ``sim.draw_lever_arm``).
    """
    phone = sim.draw_phone(seed) if phone is None else phone
    arm = sim.draw_lever_arm(seed) if lever_arm is None else lever_arm
    rng = np.random.default_rng([seed, _CORNER_STREAM])
    tilt_x, tilt_y = rng.uniform(-TABLE_TILT_LIMIT, TABLE_TILT_LIMIT, 2)
    tilt = quat.multiply(
        quat.from_axis_angle(_X_AXIS, float(tilt_x)), quat.from_axis_angle(_Y_AXIS, float(tilt_y))
    )
    heading = float(rng.uniform(-np.pi, np.pi))
    translations: list[TimeFunction] = []
    rotations: list[_Rotation] = [
        _Rotation(_X_AXIS, _constant_angle(float(tilt_x))),
        _Rotation(_Y_AXIS, _constant_angle(float(tilt_y))),
        _Rotation(_Z_AXIS, _constant_angle(heading)),
    ]
    moves: list[tuple[float, float]] = []
    time = CORNER_REST_BEFORE
    # The heading turns the phone on the table; the pivot turns are about the device's z, which
    # is the table's normal: p = T R_z(heading) (I − R_z(θ)) c.
    placed = quat.multiply(tilt, quat.from_axis_angle(_Z_AXIS, heading))
    for sign in (-1.0, 1.0):  # bottom-left, then bottom-right
        pivot = np.array([sign * 0.5 * width, 0.0, 0.0])
        pivot[:2] += rng.uniform(-PIVOT_PLACEMENT_LIMIT, PIVOT_PLACEMENT_LIMIT, 2)
        frequency = float(rng.uniform(*SWING_FREQUENCY_RANGE))
        direction = 1.0 if rng.random() < 0.5 else -1.0
        amplitude = direction * float(rng.uniform(*SWING_AMPLITUDE_RANGE))
        angle = _swing(time, frequency, amplitude, SWINGS)
        translations.append(_about_pivot(angle, pivot, placed))
        rotations.append(_Rotation(_Z_AXIS, angle))
        end = time + SWINGS / frequency
        moves.append((time, end))
        time = end + CORNER_REST_BETWEEN
    duration = time - CORNER_REST_BETWEEN + CORNER_REST_AFTER
    wander: list[TimeFunction] = []
    for _ in range(3):
        f, a, p = _draw_sinusoids(
            rng, PIVOT_WANDER_SINUSOIDS, PIVOT_WANDER_FREQUENCY_RANGE, PIVOT_WANDER_RANGE
        )
        wander.append(_sinusoids(f, a, p))
    translations.append(_vector_sinusoids(wander))
    motion = _Motion(tuple(translations), tuple(rotations), tuple(moves), duration)
    samples, truth, metadata = _render(
        motion, phone=phone, rate_hz=rate_hz, ideal=False, rng=rng, lever_arm=arm
    )
    metadata = {
        "trajectory": "corner_turns",
        "seed": seed,
        **metadata,
        "width_m": width,
        "moves": [{"start_s": a, "end_s": b} for a, b in moves],
        "rests": _rests(moves, duration),
    }
    recording = Recording(samples=samples, truth=truth, metadata=metadata)
    return CornerTurns(recording=recording, lever_arm=np.asarray(arm), width=width)


def _tape_turn() -> _Motion:
    """A 50 cm move along world x while the phone turns 90° (a tape-measure move that turns)."""
    start = sim.REST_BEFORE
    end = start + TAPE_TURN_DURATION
    return _Motion(
        (_line(start, TAPE_TURN_DURATION, (TAPE_TURN_LENGTH, 0.0, 0.0)),),
        (
            _Rotation(_Z_AXIS, _angle_step(start, TAPE_TURN_DURATION, TAPE_TURN_DEG * sim.DEG)),
            *_held_tilt(),
        ),
        ((start, end),),
        end + sim.REST_AFTER,
    )


def simulate_family(
    family: str,
    *,
    seed: int,
    phone: sim.PhoneErrors | None = None,
    lever_arm: sim.Vector3 | None = None,
) -> Recording:
    """A lever-arm bench recording: the simulator's trajectories, or ``tape_turn``."""
    if family != "tape_turn":
        return sim.simulate(family, seed=seed, phone=phone, lever_arm=lever_arm)
    phone = sim.draw_phone(seed) if phone is None else phone
    rng = np.random.default_rng([seed, _TAPE_TURN_STREAM])
    hand = _draw_hand(rng)
    motion = _with_hand(_tape_turn(), hand)
    samples, truth, metadata = _render(
        motion, phone=phone, rate_hz=60.0, ideal=False, rng=rng, lever_arm=lever_arm
    )
    metadata = {
        "trajectory": family,
        "seed": seed,
        **metadata,
        "hand": hand.description,
        "moves": [{"start_s": a, "end_s": b} for a, b in motion.moves],
        "rests": _rests(motion.moves, motion.duration),
    }
    return Recording(samples=samples, truth=truth, metadata=metadata)
