"""The rest-based trackers on simulated trials: metric thresholds, streaming = batch."""

from __future__ import annotations

import numpy as np
import pytest

from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.calibration import calibrate
from phonepose.core.orientation import FusedOrientation
from phonepose.core.rest import RestDetector
from phonepose.core.samples import Recording
from phonepose.core.trackers import create, default_name
from phonepose.core.trackers.base import StartFrame, Trajectory, TrajectoryBuilder, run

DEFAULT = default_name()


def _calibrated(name: str, seed: int) -> tuple[Recording, object]:
    phone = sim.draw_phone(seed)
    recording = sim.simulate(name, seed=seed, phone=phone)
    poses = sim.simulate_calibration("six-face", seed=seed, phone=phone)
    calibration = calibrate(
        poses.samples.t, poses.samples.accelerometer, poses.samples.gyroscope, method="six-face"
    )
    return recording, calibration


def _endpoint_error(recording: Recording, trajectory: Trajectory) -> float:
    tracked = StartFrame().poses(trajectory.poses).position[-1]
    truth = StartFrame()
    assert recording.truth.orientation is not None and recording.truth.position is not None
    truth.fix(recording.truth.orientation[0], recording.truth.position[0])
    return float(np.linalg.norm(tracked - truth.position(recording.truth.position)[-1]))


def _errors(name: str, trajectory: str, seeds: range) -> list[float]:
    errors = []
    for seed in seeds:
        recording, calibration = _calibrated(trajectory, seed)
        tracker = create(name, gain=calibration.gain, bias=calibration.bias)  # type: ignore[attr-defined]
        result = run(tracker, recording.samples)
        assert len(result.segments) == len(recording.metadata["moves"])  # type: ignore[arg-type]
        errors.append(_endpoint_error(recording, result))
    return errors


def test_default_tracker_measures_a_1m_move_to_centimetres() -> None:
    errors = _errors(DEFAULT, "line_1m", range(6))
    # Browser-grade simulation (60 Hz, rounding, hand-held): the benchmark measures ~2.7 cm.
    assert float(np.median(errors)) < 0.045
    assert max(errors) < 0.10


def test_default_tracker_follows_the_semicircle_turn() -> None:
    # The 180° turn makes the gyro's scale and cross-axis errors tilt the phone during the
    # move; the smoother's matrix-error states remove it (the MAP smoother's median: ~12 cm).
    errors = _errors(DEFAULT, "semicircle", range(6))
    assert float(np.median(errors)) < 0.08


def test_xio_style_tracker_sees_hand_moves() -> None:
    # x-io's 3 m/s² foot threshold never saw a hand move; the hand threshold does.
    errors = _errors("xio", "line_30cm", range(4))
    assert float(np.median(errors)) < 0.08


def test_tape_measure_sigma_is_honest_on_a_small_monte_carlo() -> None:
    within_1, within_2, moves = 0, 0, 0
    for seed in range(200, 209):
        for name in ("line_30cm", "l_shape"):
            recording, calibration = _calibrated(name, seed)
            tracker = create(DEFAULT, gain=calibration.gain, bias=calibration.bias)  # type: ignore[attr-defined]
            result = run(tracker, recording.samples)
            truth = StartFrame()
            assert recording.truth.orientation is not None
            assert recording.truth.position is not None
            truth.fix(recording.truth.orientation[0], recording.truth.position[0])
            true_position = truth.position(recording.truth.position)
            frame = StartFrame()
            frame.fix(result.poses.orientation[0], result.poses.position[0])
            for segment in result.segments:
                true_distance = np.linalg.norm(
                    true_position[segment.stop - 1] - true_position[segment.start]
                )
                displacement = frame.vector(segment.displacement)
                covariance = frame.covariance(segment.displacement_sigma)
                unit = displacement / np.linalg.norm(displacement)
                sigma = float(np.sqrt(unit @ covariance @ unit))
                error = abs(float(np.linalg.norm(displacement)) - true_distance)
                within_1 += int(error <= sigma)
                within_2 += int(error <= 2 * sigma)
                moves += 1
    assert moves == 27
    # Issue target 60–75 % / ≥ 90 % (the benchmark's 700 moves); a loose band for 27 moves.
    assert 0.45 <= within_1 / moves <= 0.97
    assert within_2 / moves >= 0.8


def test_the_thesis_method_stays_the_baseline() -> None:
    errors = []
    for seed in range(4):
        recording, calibration = _calibrated("semicircle", seed)
        best = run(
            create(DEFAULT, gain=calibration.gain, bias=calibration.bias),  # type: ignore[attr-defined]
            recording.samples,
        )
        seed_trajectory = run(
            create("seed", gain=calibration.gain, bias=calibration.bias),  # type: ignore[attr-defined]
            recording.samples,
        )
        errors.append(
            (_endpoint_error(recording, best), _endpoint_error(recording, seed_trajectory))
        )
    best_errors, seed_errors = np.array(errors).T
    # The thesis's method is off by tens of cm on a 1 m chord; ours by far less.
    assert np.median(seed_errors) > 0.3
    assert np.median(best_errors) < np.median(seed_errors) / 3


@pytest.mark.parametrize("name", ["eskf", "smoother", "xio", "seed"])
def test_streaming_equals_batch(name: str) -> None:
    recording, calibration = _calibrated("l_shape", 2)
    gain, bias = calibration.gain, calibration.bias  # type: ignore[attr-defined]
    whole = run(create(name, gain=gain, bias=bias), recording.samples)
    live = run(create(name, gain=gain, bias=bias), recording.samples, chunk=3)
    np.testing.assert_allclose(live.poses.position, whole.poses.position, atol=1e-9)
    np.testing.assert_allclose(live.poses.orientation, whole.poses.orientation, atol=1e-9)
    assert len(live.segments) == len(whole.segments)


@pytest.mark.parametrize(("name", "every"), [("eskf", 1), ("eskf", 7), ("xio", 3), ("seed", 1)])
def test_tracking_then_revising_builds_what_updating_does(name: str, every: int) -> None:
    # Live, a batch's poses go out first (track) and a move's solve comes later (revise),
    # when the server has time: here after `every` batches.
    recording, calibration = _calibrated("l_shape", 4)
    gain, bias = calibration.gain, calibration.bias  # type: ignore[attr-defined]
    updating, tracking = create(name, gain=gain, bias=bias), create(name, gain=gain, bias=bias)
    by_update, by_track = TrajectoryBuilder(), TrajectoryBuilder()
    samples, segments, provisional, waited = recording.samples, 0, 0, 0
    for start in range(0, len(samples), 6):
        block = samples.slice(start, start + 6)
        wanted = updating.update(block)
        by_update.add(wanted)
        tracked = tracking.track(block)
        by_track.add(tracked)
        assert not tracked.corrections and not tracked.segments
        if not tracking.revision_due:
            # Nothing left to solve: the same poses as update gives.
            assert np.array_equal(tracked.poses.position, wanted.poses.position)
            assert not wanted.corrections
            continue
        provisional += not np.array_equal(tracked.poses.position, wanted.poses.position)
        waited += 1
        if waited < every:
            continue
        with pytest.raises(RuntimeError, match="revise"):
            tracking.finish()
        revision = tracking.revise()
        waited = 0
        assert not tracking.revision_due and not len(revision.poses) and revision.corrections
        by_track.add(revision)
        segments += len(revision.segments)
    last = tracking.revise()  # what waited at the end
    by_track.add(last)
    segments += len(last.segments)
    by_update.add(updating.finish())
    by_track.add(tracking.finish())
    one, other = by_update.build(), by_track.build()
    for field in ("position", "velocity", "orientation"):
        assert np.array_equal(getattr(one.poses, field), getattr(other.poses, field))
    assert [s.displacement.tolist() for s in one.segments] == [
        s.displacement.tolist() for s in other.segments
    ]
    if name == "seed":  # no costly revisions: track is update
        assert segments == 0
    else:  # every move was solved after its end's poses went out, which were provisional
        assert segments == len(recording.metadata["moves"])  # type: ignore[arg-type]
        assert provisional >= segments


def test_hand_held_rests_are_found_and_moves_are_not() -> None:
    recording, calibration = _calibrated("line_1m", 5)
    tracker = create(DEFAULT, gain=calibration.gain, bias=calibration.bias)  # type: ignore[attr-defined]
    rest = tracker.update(recording.samples).poses.rest
    t = recording.samples.t
    # The hand sways by millimetres while "holding still": the rests still count.
    assert rest[(t > 0.5) & (t < 2.3)].mean() > 0.9
    assert rest[(t > 5.9) & (t < 7.9)].mean() > 0.9
    # No part of the move, cruise included, is taken for a rest.
    assert not rest[(t > 2.7) & (t < 5.3)].any()


def test_candidate_rests_include_the_cruise_but_not_the_pushes() -> None:
    recording = sim.simulate("line_1m", seed=5)
    samples = recording.samples
    orientation = FusedOrientation().update(samples.t, samples.gyroscope, samples.accelerometer)
    force = quat.rotate(orientation.orientation, samples.accelerometer)
    flags = RestDetector().update(samples.t, samples.accelerometer, samples.gyroscope, force)
    t = samples.t
    assert flags[(t > 0.5) & (t < 2.3)].mean() > 0.8
    # Where the acceleration changes fastest (start and end of the move), nothing is still.
    assert not flags[(t > 2.7) & (t < 2.9)].any()
    assert not flags[(t > 5.2) & (t < 5.45)].any()


def test_segments_carry_an_uncertainty() -> None:
    recording, calibration = _calibrated("line_30cm", 1)
    trajectory = run(
        create(DEFAULT, gain=calibration.gain, bias=calibration.bias),  # type: ignore[attr-defined]
        recording.samples,
    )
    (segment,) = trajectory.segments
    sigma = np.sqrt(np.diag(segment.displacement_sigma))
    assert np.all(sigma > 0.001) and np.all(sigma < 0.05)


def test_a_rest_the_hand_turns_widens_the_gyro_bias_sigma() -> None:
    """The rests' mean rate is taken for the gyro's bias; a hand that turns the phone by a
    few tenths of a degree in a rest makes that mean wrong by its net angle over the rests'
    seconds, so the smoother's σ for it grows with the turning, not for a still phone."""
    from phonepose.core.trackers.strapdown import rest_turning_sigma

    t = np.arange(0.0, 4.0, 1 / 60)
    rests = (slice(0, 60), slice(180, 240))  # two rests of a second
    bias = np.array([0.01, -0.02, 0.005])
    still = np.tile(bias, (t.shape[0], 1))
    assert rest_turning_sigma(t, still, bias, rests, 0.003, 4.0) == pytest.approx(0.003)
    # 0.3° at 0.7 Hz about x: ~2 mrad RMS of each second's angle once its line is taken out
    amplitude, frequency = np.radians(0.3), 0.7
    turning = still.copy()
    turning[:, 0] += amplitude * 2 * np.pi * frequency * np.cos(2 * np.pi * frequency * t)
    sigma = rest_turning_sigma(t, turning, bias, rests, 0.003, 4.0)
    assert 0.004 < sigma < 0.03
    doubled = rest_turning_sigma(t, turning, bias, rests, 0.003, 8.0)
    assert doubled**2 - 0.003**2 == pytest.approx(4 * (sigma**2 - 0.003**2))
