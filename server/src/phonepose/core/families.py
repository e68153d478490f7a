"""Families of simulated motion: what real hands do, drawn from wide ranges.

The simulator's scripts rest 2.5 s with one hand model; real users hold still for half a
second, tremble more, wave the phone about with no rest, tap the screen, and their browsers
deliver 50–200 Hz with different rounding. A family draws every such quantity per seed, so a
tracker tuned on seeds 0–99 is judged on fresh seeds of the same family, never on one case.

Each draw is a function of (family, seed) alone. Units: s, Hz, m/s², –.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phonepose.core import simulate as sim
from phonepose.core.samples import Recording

SHORT_REST_RANGE = (0.5, 2.0)  # s, hand-held rests of the accuracy table and most families
LONG_REST_RANGE = (0.5, 3.0)  # s
TAP_REST_RANGE = (1.5, 3.0)  # s, rests long enough to be tapped in
TREMOR_SCALE_RANGE = (0.5, 3.0)  # × today's tremor sinusoids
TREMOR_NOISE_RANGE = (0.02, 0.1)  # m/s² RMS of band-limited tremor (half the draws)
SWAY_SCALE_RANGE = (1.0, 2.0)  # × today's sway (a few mm → up to ~3 mm)
FAST_SPEED_RANGE = (0.8, 1.0)  # × the fast move's speed (peak 5 m/s², 6 rad/s at 1)
SLOW_SPEED_RANGE = (0.9, 1.1)  # × the slow move's speed (20 s at 1)
WAVE_DURATION_RANGE = (10.0, 60.0)  # s of free waving
TAP_COUNT_RANGE = (1, 4)  # taps per trial, inclusive
RATE_RANGE = (50.0, 200.0)  # Hz
ROUNDINGS = ((0.0, 0.0), (0.01, 0.01), (0.1, 0.1))  # (m/s², deg/s): none, fine, Chromium's
DROP_SCALE_RANGE = (2.0, 5.0)  # × the phone's chance of a dropped burst
BROWSER_RATE_HZ = 60.0  # Hz

FAMILIES: tuple[str, ...] = (
    "short_rests",
    "tremor",
    "fast",
    "slow_long",
    "free_wave",
    "taps",
    "rates",
    "dropped",
)
DESCRIPTIONS: dict[str, str] = {
    "short_rests": "the six scripted moves, every rest drawn 0.5–2 s",
    "tremor": "tremor 0.5–3× (sinusoids, or band-limited noise 0.02–0.1 m/s²), sway ≤ 3 mm, "
    "rests 0.5–3 s",
    "fast": "a 0.5 m push at up to 5 m/s² with a turn at up to 6 rad/s, rests 0.5–3 s",
    "slow_long": "a 1 m push over ~20 s, rests 0.5–3 s",
    "free_wave": "free waving for 10–60 s with no rest, between two rests of 0.5–3 s",
    "taps": "the six scripted moves with 1–4 taps (0.5–2 m/s², 20–50 ms) during rests",
    "rates": "the six scripted moves at 50–200 Hz, rounding none, 0.01 or 0.1",
    "dropped": "the six scripted moves with 2–5× as many dropped bursts",
}
_FAMILY_KEY = 7  # SeedSequence key: family draws independent of the phone's and the run's


@dataclass(frozen=True)
class Draw:
    """One family member: what to simulate."""

    family: str
    seed: int
    trajectory: str
    variation: sim.Variation
    rate_hz: float


def short_rests(rng: np.random.Generator, limits: tuple[float, float]) -> dict[str, float]:
    """Rest lengths before, between and after the moves, each drawn from ``limits``."""
    before, between, after = rng.uniform(*limits, size=3)
    return {
        "rest_before": float(before),
        "rest_between": float(between),
        "rest_after": float(after),
    }


def hand_rests(seed: int, trajectory: str) -> sim.Variation:
    """The accuracy table's rests: before, between and after the moves, each drawn from
    :data:`SHORT_REST_RANGE` per (seed, trajectory), the rest as scripted."""
    index = sim.ALL_TRAJECTORIES.index(trajectory)
    rng = np.random.default_rng([seed, _FAMILY_KEY, len(FAMILIES), index])
    before, between, after = rng.uniform(*SHORT_REST_RANGE, size=3)
    return sim.Variation(
        rest_before=float(before), rest_between=float(between), rest_after=float(after)
    )


def draw(family: str, seed: int) -> Draw:
    """The member ``seed`` of a family (see :data:`FAMILIES`)."""
    if family not in FAMILIES:
        raise ValueError(f"unknown family {family!r}; expected one of {FAMILIES}")
    rng = np.random.default_rng([seed, _FAMILY_KEY, FAMILIES.index(family)])
    scripted = sim.TRAJECTORIES[seed % len(sim.TRAJECTORIES)]
    rate = BROWSER_RATE_HZ
    if family == "short_rests":
        trajectory, options = scripted, short_rests(rng, SHORT_REST_RANGE)
    elif family == "tremor":
        trajectory = scripted
        options = {
            **short_rests(rng, LONG_REST_RANGE),
            "tremor_scale": float(rng.uniform(*TREMOR_SCALE_RANGE)),
            "sway_scale": float(rng.uniform(*SWAY_SCALE_RANGE)),
        }
        if rng.random() < 0.5:
            options["tremor_noise"] = float(rng.uniform(*TREMOR_NOISE_RANGE))
    elif family == "fast":
        trajectory = "fast_move"
        options = {
            **short_rests(rng, LONG_REST_RANGE),
            "speed": float(rng.uniform(*FAST_SPEED_RANGE)),
        }
    elif family == "slow_long":
        trajectory = "slow_long"
        options = {
            **short_rests(rng, LONG_REST_RANGE),
            "speed": float(rng.uniform(*SLOW_SPEED_RANGE)),
        }
    elif family == "free_wave":
        trajectory = "free_wave"
        options = {
            **short_rests(rng, LONG_REST_RANGE),
            "wave_duration": float(rng.uniform(*WAVE_DURATION_RANGE)),
        }
    elif family == "taps":
        trajectory = scripted
        low, high = TAP_COUNT_RANGE
        options = {**short_rests(rng, TAP_REST_RANGE), "taps": int(rng.integers(low, high + 1))}
    elif family == "rates":
        trajectory = scripted
        rate = float(rng.uniform(*RATE_RANGE))
        accelerometer, gyroscope = ROUNDINGS[int(rng.integers(len(ROUNDINGS)))]
        options = {
            **short_rests(rng, SHORT_REST_RANGE),
            "accelerometer_rounding": accelerometer,
            "gyroscope_rounding_deg": gyroscope,
        }
    else:  # dropped
        trajectory = scripted
        options = {
            **short_rests(rng, SHORT_REST_RANGE),
            "drop_scale": float(rng.uniform(*DROP_SCALE_RANGE)),
        }
    variation = sim.Variation(**options)  # type: ignore[arg-type]
    return Draw(family, seed, trajectory, variation, rate)


def simulate(member: Draw, phone: sim.PhoneErrors | None = None) -> Recording:
    """The recording of one family member (the phone drawn from its seed unless given)."""
    return sim.simulate(
        member.trajectory,
        seed=member.seed,
        rate_hz=member.rate_hz,
        phone=phone,
        variation=member.variation,
    )
