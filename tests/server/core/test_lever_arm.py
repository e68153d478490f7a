"""The lever arm: the simulator's sensor offset against a numerical oracle, the corner-turn fit
against the simulator's truth, the compensation (streaming = batch) and the tracked point."""

from __future__ import annotations

import numpy as np
import pytest

from phonepose.bench_lever_arm import truth_end
from phonepose.core import lever_arm as la
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.calibration import calibrate
from phonepose.core.samples import Samples
from phonepose.core.simulate_lever_arm import simulate_corner_turns, simulate_family
from phonepose.replay import replay

ARM = (0.012, 0.061, 0.002)  # m, sensor − reference point, device frame
FIT_SEEDS = range(20, 26)


def test_zero_arm_is_the_simulator_as_before() -> None:
    before = sim.simulate("semicircle", seed=3)
    after = sim.simulate("semicircle", seed=3, lever_arm=None)
    zero = sim.simulate("semicircle", seed=3, lever_arm=(0.0, 0.0, 0.0))
    for recording in (after, zero):
        assert np.array_equal(recording.samples.accelerometer, before.samples.accelerometer)
        assert np.array_equal(recording.samples.gyroscope, before.samples.gyroscope)


def test_the_sensor_reads_the_specific_force_at_its_own_point() -> None:
    """Oracle: the sensor's world path p + R r differentiated twice, plus gravity, rotated into
    the device frame, is what the accelerometer reads; the truth stays the reference point's."""
    rate_hz = 400.0
    plain = sim.simulate("figure8_tilt", ideal=True, rate_hz=rate_hz)
    shifted = sim.simulate("figure8_tilt", ideal=True, rate_hz=rate_hz, lever_arm=ARM)
    assert plain.truth.position is not None and shifted.truth.position is not None
    assert np.array_equal(plain.truth.position, shifted.truth.position)
    assert np.array_equal(plain.samples.gyroscope, shifted.samples.gyroscope)
    truth = shifted.truth
    assert truth.orientation is not None
    t = shifted.samples.t
    sensor_world = truth.position + quat.rotate(truth.orientation, np.tile(ARM, (len(t), 1)))
    acceleration = np.gradient(np.gradient(sensor_world, t, axis=0), t, axis=0)
    acceleration[:, 2] += sim.STANDARD_GRAVITY
    expected = quat.rotate(quat.conjugate(truth.orientation), acceleration)
    inner = slice(5, -5)  # np.gradient's one-sided ends
    error = shifted.samples.accelerometer[inner] - expected[inner]
    assert float(np.max(np.abs(error))) < 2e-3  # m/s², the oracle's finite differences
    lever = shifted.samples.accelerometer - plain.samples.accelerometer
    assert float(np.max(np.linalg.norm(lever, axis=1))) > 0.05  # the arm is felt


def test_drawn_arms_lie_in_the_body() -> None:
    arms = np.array([sim.draw_lever_arm(seed) for seed in range(200)])
    centre = arms - np.array([0.0, 0.5 * sim.PHONE_SIZE[1], 0.0])
    assert np.all(np.abs(centre) <= np.array(sim.LEVER_ARM_CENTRE_LIMITS))
    assert np.ptp(centre[:, 0]) > 0.06 and np.ptp(centre[:, 2]) > 0.004


def _fit(seed: int) -> tuple[la.LeverArmFit, np.ndarray]:
    phone = sim.draw_phone(seed)
    recorded = sim.simulate_calibration("six-face", seed=seed, phone=phone).samples
    calibration = calibrate(recorded.t, recorded.accelerometer, recorded.gyroscope)
    turns = simulate_corner_turns(seed=seed, phone=phone)
    samples = turns.recording.samples
    fit = la.fit_lever_arm(
        samples.t,
        calibration.apply(samples.accelerometer),
        samples.gyroscope,
        stated_width=turns.width,
    )
    return fit, turns.lever_arm


def test_the_corner_turns_recover_the_arm_within_3_mm() -> None:
    errors, normalised = [], []
    for seed in FIT_SEEDS:
        fit, truth = _fit(seed)
        error = fit.offset - truth
        errors.append(float(np.linalg.norm(error)))
        normalised.extend(np.abs(error[:2]) / fit.sigma[:2])
        assert not fit.z_observed and fit.offset[2] == 0.0
        assert fit.width == pytest.approx(sim.PHONE_SIZE[0], abs=0.004)
    assert float(np.median(errors)) < 0.003  # m, the target
    assert max(errors) < 0.006
    assert 0.2 < float(np.mean(np.array(normalised) < 1.0)) <= 1.0  # the 1σ means something


STALL_SECONDS = 0.25  # s a reading is held while the phone turns (a browser's sample and hold)
STALLS = 6  # per recording
HELD_SEEDS = range(1000, 1010)


def _held(samples: Samples, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Readings as a browser gives them when the sensors' updates stall mid-turn: the events go
    on at their own times, each repeating the last readings, until fresh ones arrive."""
    accelerometer, gyroscope = samples.accelerometer.copy(), samples.gyroscope.copy()
    turning = np.flatnonzero(np.linalg.norm(gyroscope, axis=1) > 2 * la.TURNING_RATE)
    for start in rng.choice(turning, STALLS, replace=False):
        stop = int(np.searchsorted(samples.t, samples.t[start] + STALL_SECONDS))
        accelerometer[start:stop] = accelerometer[start]
        gyroscope[start:stop] = gyroscope[start]
    return accelerometer, gyroscope


def test_held_readings_do_not_pull_the_fit() -> None:
    """Held readings say the phone kept its rate and tangential acceleration with no angular
    acceleration; taken as samples they pulled the offset by 8 mm (median, 16 mm at worst)."""
    errors = []
    for seed in HELD_SEEDS:
        samples = simulate_corner_turns(seed=seed).recording.samples
        accelerometer, gyroscope = _held(samples, np.random.default_rng(seed))
        assert not np.all(la.fresh_readings(accelerometer, gyroscope))
        fit = la.fit_lever_arm(samples.t, accelerometer, gyroscope)
        errors.append(float(np.linalg.norm(fit.offset - sim.draw_lever_arm(seed))))
    assert float(np.median(errors)) < 0.003  # m, the target
    assert max(errors) < 0.006


def test_repeated_readings_at_rest_are_kept() -> None:
    """Still, the rounding step is larger than the noise: repeats are real readings."""
    n = 50
    accelerometer = np.tile([0.0, 0.1, 9.8], (n, 1))
    gyroscope = np.zeros((n, 3))
    assert np.all(la.fresh_readings(accelerometer, gyroscope))


def test_fit_round_trips_through_json() -> None:
    fit, _ = _fit(FIT_SEEDS[0])
    again = la.LeverArmFit.from_json(fit.to_json())
    assert np.allclose(again.offset, fit.offset) and np.allclose(again.sigma, fit.sigma)
    assert again.width == fit.width and again.warnings == fit.warnings
    assert la.offset_of({"lever_arm": fit.to_json()}) == pytest.approx(fit.offset)
    assert la.offset_of({"method": "six-face"}) is None
    assert "mm from the middle of the phone's bottom edge" in la.describe(fit)


def test_motion_that_cannot_give_an_arm_is_refused_with_a_reason() -> None:
    turns = simulate_corner_turns(seed=1).recording
    samples = turns.samples
    one_corner = samples.t < float(turns.metadata["moves"][1]["start_s"])  # type: ignore[index]
    with pytest.raises(la.LeverArmError, match="one point"):
        la.fit_lever_arm(
            samples.t[one_corner], samples.accelerometer[one_corner], samples.gyroscope[one_corner]
        )
    still = sim.simulate("line_30cm", seed=1).samples
    upright = still.accelerometer[:, [0, 2, 1]]  # gravity along y: standing on an edge
    with pytest.raises(la.LeverArmError, match="tilted"):
        la.fit_lever_arm(still.t, upright, still.gyroscope)
    with pytest.raises(la.LeverArmError, match="no turning"):
        la.fit_lever_arm(still.t, still.accelerometer, still.gyroscope)


def test_compensated_samples_are_those_of_the_reference_point() -> None:
    plain = sim.simulate("rotation_in_place", ideal=True, rate_hz=200.0)
    shifted = sim.simulate("rotation_in_place", ideal=True, rate_hz=200.0, lever_arm=ARM)
    compensated = la.LeverArmCompensation(np.array(ARM)).apply(shifted.samples)
    before = np.abs(shifted.samples.accelerometer - plain.samples.accelerometer).max()
    after = np.abs(compensated.accelerometer - plain.samples.accelerometer).max()
    assert before > 0.05 and after < 0.1 * before
    assert np.array_equal(compensated.gyroscope, shifted.samples.gyroscope)


def test_compensation_streaming_equals_batch() -> None:
    samples = sim.simulate("semicircle", seed=2, lever_arm=ARM).samples
    whole = la.LeverArmCompensation(np.array(ARM)).apply(samples)
    streaming = la.LeverArmCompensation(np.array(ARM))
    blocks = [streaming.apply(samples.slice(k, k + 7)) for k in range(0, len(samples), 7)]
    joined = Samples.concatenate(blocks)
    assert np.array_equal(joined.accelerometer, whole.accelerometer)
    assert np.array_equal(joined.linear_acceleration, whole.linear_acceleration, equal_nan=True)


def test_a_missing_gyroscope_leaves_the_samples_as_they_are() -> None:
    samples = sim.simulate("line_30cm", seed=2).samples
    no_gyroscope = Samples.create(samples.t, samples.accelerometer)
    out = la.LeverArmCompensation(np.array(ARM)).apply(no_gyroscope)
    assert np.array_equal(out.accelerometer, samples.accelerometer)


@pytest.mark.parametrize("family", ["rotation_in_place", "tape_turn"])
def test_the_tracked_point_is_the_reference_point(family: str) -> None:
    """With the arm the end point is the reference point's; without it, the sensor's (off by
    about the arm turned), and the replay says which point it tracked."""
    misses: dict[str, list[float]] = {"true": [], "none": []}
    for seed in (1000, 1001, 1002):
        arm = sim.draw_lever_arm(seed)
        recording = simulate_family(family, seed=seed, lever_arm=arm)
        truth = recording.truth
        assert truth.position is not None and truth.orientation is not None
        for label, offset in (("true", np.asarray(arm)), ("none", None)):
            result = replay(recording, "eskf", lever_arm=offset)
            summary = result.summary()
            assert summary["point"] == ("accelerometer" if offset is None else "bottom_edge_middle")
            end = truth_end(truth)
            misses[label].append(float(np.linalg.norm(result.trajectory.position[-1] - end)))
    assert float(np.median(misses["true"])) < 0.5 * float(np.median(misses["none"]))
