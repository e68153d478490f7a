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
from phonepose.core.trackers import create
from phonepose.core.trackers.base import StartFrame, Trajectory, run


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


def test_default_tracker_measures_a_1m_move_to_centimetres() -> None:
    errors = []
    for seed in range(4):
        recording, calibration = _calibrated("line_1m", seed)
        tracker = create("smoother", gain=calibration.gain, bias=calibration.bias)  # type: ignore[attr-defined]
        trajectory = run(tracker, recording.samples)
        assert len(trajectory.segments) == 1
        errors.append(_endpoint_error(recording, trajectory))
    # Browser-grade simulation (60 Hz, rounding, hand-held): the benchmark measures ~6 cm.
    assert float(np.median(errors)) < 0.10


def test_the_thesis_method_stays_the_baseline() -> None:
    errors = []
    for seed in range(4):
        recording, calibration = _calibrated("semicircle", seed)
        best = run(
            create("smoother", gain=calibration.gain, bias=calibration.bias),  # type: ignore[attr-defined]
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


@pytest.mark.parametrize("name", ["smoother", "xio", "seed"])
def test_streaming_equals_batch(name: str) -> None:
    recording, calibration = _calibrated("l_shape", 2)
    gain, bias = calibration.gain, calibration.bias  # type: ignore[attr-defined]
    whole = run(create(name, gain=gain, bias=bias), recording.samples)
    live = run(create(name, gain=gain, bias=bias), recording.samples, chunk=3)
    np.testing.assert_allclose(live.poses.position, whole.poses.position, atol=1e-9)
    np.testing.assert_allclose(live.poses.orientation, whole.poses.orientation, atol=1e-9)
    assert len(live.segments) == len(whole.segments)


def test_hand_held_rests_are_found_and_moves_are_not() -> None:
    recording, calibration = _calibrated("line_1m", 5)
    tracker = create("smoother", gain=calibration.gain, bias=calibration.bias)  # type: ignore[attr-defined]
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
        create("smoother", gain=calibration.gain, bias=calibration.bias),  # type: ignore[attr-defined]
        recording.samples,
    )
    (segment,) = trajectory.segments
    sigma = np.sqrt(np.diag(segment.displacement_sigma))
    assert np.all(sigma > 0.001) and np.all(sigma < 0.05)
