"""Tests of the motion simulator: its truth is self-consistent and its errors are as stated."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from phonepose.core import frames
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording

CONSISTENCY_RATE_HZ = 200.0  # Hz, ideal output integrated by the oracle below
POSITION_TOLERANCE = 1e-3  # m, end-of-trajectory position error of the oracle
ORIENTATION_TOLERANCE = 0.1 * sim.DEG  # rad
GRAVITY = np.array([0.0, 0.0, sim.STANDARD_GRAVITY])  # m/s², the specific force at rest


def _integrate(recording: Recording) -> tuple[Array, Array]:
    """Oracle: gyro → orientation (two-sample coning), R·f − g → position (trapezoid).

    Starts from the true first orientation, at rest. Returns (orientation, position), world.
    """
    samples = recording.samples
    assert recording.truth.orientation is not None
    t, f, w = samples.t, samples.accelerometer, samples.gyroscope
    dt = np.diff(t)
    # Δθ_k = (ω_k + ω_{k+1}) dt / 2 + (ω_k × ω_{k+1}) dt² / 12 (Bortz two-sample algorithm)
    increments = (
        0.5 * (w[:-1] + w[1:]) * dt[:, None] + np.cross(w[:-1], w[1:]) * (dt**2 / 12.0)[:, None]
    )
    steps = quat.from_rotation_vector(increments)
    orientation = np.empty((t.shape[0], 4))
    q = recording.truth.orientation[0]
    orientation[0] = q
    for k in range(steps.shape[0]):
        q = quat.multiply(q, steps[k])
        orientation[k + 1] = q
    acceleration = quat.rotate(orientation, f) - GRAVITY  # m/s², world
    velocity = np.zeros_like(acceleration)
    velocity[1:] = np.cumsum(0.5 * (acceleration[:-1] + acceleration[1:]) * dt[:, None], axis=0)
    # Exact for acceleration linear within a step.
    position_steps = (
        velocity[:-1] * dt[:, None]
        + (2.0 * acceleration[:-1] + acceleration[1:]) * (dt**2 / 6.0)[:, None]
    )
    position = np.zeros_like(acceleration)
    position[1:] = np.cumsum(position_steps, axis=0)
    return quat.normalize(orientation), position


@pytest.mark.parametrize("trajectory", sim.TRAJECTORIES)
def test_ideal_output_integrates_back_to_the_truth(trajectory: str) -> None:
    recording = sim.simulate(trajectory, ideal=True, rate_hz=CONSISTENCY_RATE_HZ)
    orientation, position = _integrate(recording)
    assert recording.truth.position is not None and recording.truth.orientation is not None
    position_error = np.linalg.norm(position - recording.truth.position, axis=1)
    orientation_error = quat.angle_between(orientation, recording.truth.orientation)
    assert position_error[-1] < POSITION_TOLERANCE
    assert position_error.max() < POSITION_TOLERANCE
    assert orientation_error.max() < ORIENTATION_TOLERANCE


@pytest.mark.parametrize("method", sim.CALIBRATION_METHODS)
def test_ideal_calibration_integrates_back_to_the_truth(method: str) -> None:
    recording = sim.simulate_calibration(method, ideal=True, rate_hz=CONSISTENCY_RATE_HZ)
    orientation, position = _integrate(recording)
    assert recording.truth.position is not None and recording.truth.orientation is not None
    assert np.linalg.norm(position[-1] - recording.truth.position[-1]) < POSITION_TOLERANCE
    assert quat.angle_between(orientation, recording.truth.orientation).max() < (
        ORIENTATION_TOLERANCE
    )


def test_the_consistency_oracle_detects_a_small_gyroscope_error() -> None:
    """The < 1 mm check has teeth: a 0.01 °/s gyro bias breaks it."""
    recording = sim.simulate("line_1m", ideal=True, rate_hz=CONSISTENCY_RATE_HZ)
    biased = dataclasses.replace(
        recording.samples, gyroscope=recording.samples.gyroscope + 0.01 * sim.DEG
    )
    _, position = _integrate(dataclasses.replace(recording, samples=biased))
    assert recording.truth.position is not None
    assert np.linalg.norm(position[-1] - recording.truth.position[-1]) > POSITION_TOLERANCE


@pytest.mark.parametrize("trajectory", sim.TRAJECTORIES)
def test_ideal_rests_are_still_and_moves_move(trajectory: str) -> None:
    recording = sim.simulate(trajectory, ideal=True)
    samples, truth = recording.samples, recording.truth
    assert truth.position is not None and truth.orientation is not None
    rests = recording.metadata["rests"]
    assert isinstance(rests, list) and len(rests) >= 2
    for start, end in rests:
        inside = (samples.t >= start) & (samples.t <= end)
        assert inside.sum() > 60  # ≥ 1 s of rest at 60 Hz
        assert np.abs(samples.gyroscope[inside]).max() < 1e-12
        specific_force = quat.rotate(truth.orientation[inside], samples.accelerometer[inside])
        assert np.allclose(specific_force, GRAVITY, atol=1e-9)
        assert np.ptp(truth.position[inside], axis=0).max() < 1e-12
    moves = recording.metadata["moves"]
    assert isinstance(moves, list)
    for move in moves:
        inside = (samples.t > move["start_s"] + 0.2) & (samples.t < move["end_s"] - 0.2)
        moving = np.linalg.norm(np.diff(truth.position[inside], axis=0), axis=1) > 1e-6
        turning = np.linalg.norm(samples.gyroscope[inside], axis=1) > 1e-3
        assert np.all(moving | turning[1:])


def test_minimum_jerk_profile_and_durations() -> None:
    s, ds, dds = sim.minimum_jerk(np.array([-1.0, 0.0, 1.0, 2.0, 3.0]), 0.0, 2.0)
    assert np.allclose(s, [0.0, 0.0, 0.5, 1.0, 1.0])
    assert np.allclose(ds[[0, 1, 3, 4]], 0.0) and np.isclose(ds[2], 1.875 / 2.0)
    assert np.allclose(dds[[0, 1, 2, 3, 4]], 0.0)
    for trajectory in sim.TRAJECTORIES:
        metadata = sim.simulate(trajectory, ideal=True).metadata
        moves = metadata["moves"]
        rests = metadata["rests"]
        assert isinstance(moves, list) and isinstance(rests, list)
        for move in moves:
            assert 1.5 <= move["end_s"] - move["start_s"] <= 6.0
        assert 2.0 <= rests[0][1] - rests[0][0] <= 3.0
        assert 2.0 <= rests[-1][1] - rests[-1][0] <= 3.0


def test_semicircle_has_a_1_m_chord_and_yaws_180_degrees() -> None:
    recording = sim.simulate("semicircle", ideal=True)
    truth = recording.truth
    assert truth.position is not None and truth.orientation is not None
    assert np.allclose(truth.position[0], 0.0)
    assert np.allclose(truth.position[-1], [1.0, 0.0, 0.0], atol=1e-12)
    assert np.isclose(truth.position[:, 1].max(), sim.SEMICIRCLE_RADIUS, atol=1e-4)
    yaw = np.unwrap(quat.yaw(truth.orientation))
    assert np.isclose(abs(yaw[-1] - yaw[0]), np.pi, atol=1e-3)
    # Device x is tangent to the path wherever the phone moves.
    velocity = np.gradient(truth.position, recording.samples.t, axis=0)
    speed = np.linalg.norm(velocity, axis=1)
    fast = speed > 0.1
    x_world = quat.rotate(truth.orientation[fast], np.array([1.0, 0.0, 0.0]))
    cosine = np.sum(x_world * velocity[fast], axis=1) / speed[fast]
    assert cosine.min() > 0.99
    # Roughly flat face up.
    up = quat.rotate(quat.conjugate(truth.orientation), np.array([0.0, 0.0, 1.0]))
    assert up[:, 2].min() > np.cos(5.0 * sim.DEG)
    moves = recording.metadata["moves"]
    assert isinstance(moves, list)
    assert np.isclose(moves[0]["path_length_m"], np.pi * sim.SEMICIRCLE_RADIUS, rtol=1e-4)
    assert np.isclose(moves[0]["rotation_deg"], 180.0, atol=0.5)


def test_lines_move_exactly_their_length() -> None:
    for trajectory, length in (("line_1m", 1.0), ("line_30cm", 0.3)):
        recording = sim.simulate(trajectory, ideal=True)
        assert recording.truth.position is not None
        assert np.allclose(recording.truth.position[-1], [length, 0.0, 0.0], atol=1e-12)
        moves = recording.metadata["moves"]
        assert isinstance(moves, list)
        assert np.allclose(moves[0]["displacement_m"], [length, 0.0, 0.0], atol=1e-12)
        assert np.isclose(moves[0]["path_length_m"], length, rtol=1e-6)
    # With a hand, the true displacement differs from the script only by the sway (mm).
    held = sim.simulate("line_1m", seed=4).metadata["moves"]
    assert isinstance(held, list)
    assert abs(np.linalg.norm(held[0]["displacement_m"]) - 1.0) < 0.01


def test_l_shape_figure8_and_rotation_in_place() -> None:
    l_shape = sim.simulate("l_shape", ideal=True).metadata["moves"]
    assert isinstance(l_shape, list) and len(l_shape) == 2
    first, second = (np.array(move["displacement_m"]) for move in l_shape)
    assert abs(float(np.dot(first, second))) < 1e-12  # perpendicular legs
    figure8 = sim.simulate("figure8_tilt", ideal=True)
    assert figure8.truth.orientation is not None and figure8.truth.position is not None
    tilt = quat.tilt_angle_between(figure8.truth.orientation, figure8.truth.orientation[0])
    assert tilt.max() > 10.0 * sim.DEG  # the orientation tilts during the move
    assert np.allclose(figure8.truth.position[-1], 0.0, atol=1e-12)
    rotation = sim.simulate("rotation_in_place", ideal=True)
    assert rotation.truth.position is not None and rotation.truth.orientation is not None
    assert np.abs(rotation.truth.position).max() < 1e-12
    yaw = np.unwrap(quat.yaw(rotation.truth.orientation))
    assert np.isclose(yaw[-1] - yaw[0], sim.ROTATION_IN_PLACE_DEG * sim.DEG, atol=1e-3)


def test_error_draws_stay_in_the_stated_ranges() -> None:
    phones = [sim.draw_phone(seed) for seed in range(200)]
    for phone in phones:
        assert (
            sim.ACCELEROMETER_NOISE_DENSITY_RANGE[0]
            <= phone.accelerometer_noise_density
            <= sim.ACCELEROMETER_NOISE_DENSITY_RANGE[1]
        )
        assert np.abs(phone.accelerometer_bias).max() <= sim.ACCELEROMETER_BIAS_LIMIT
        matrix = np.array(phone.accelerometer_matrix)
        assert np.abs(np.diag(matrix) - 1.0).max() <= sim.ACCELEROMETER_GAIN_LIMIT
        assert np.abs(matrix - np.diag(np.diag(matrix))).max() <= sim.ACCELEROMETER_CROSS_AXIS_LIMIT
        assert (
            sim.GYROSCOPE_NOISE_DENSITY_RANGE[0]
            <= phone.gyroscope_noise_density
            <= sim.GYROSCOPE_NOISE_DENSITY_RANGE[1]
        )
        assert np.abs(phone.gyroscope_bias).max() <= sim.GYROSCOPE_BIAS_LIMIT
        gyro_matrix = np.array(phone.gyroscope_matrix)
        assert np.abs(np.diag(gyro_matrix) - 1.0).max() <= sim.GYROSCOPE_GAIN_LIMIT
        assert np.abs(gyro_matrix - np.diag(np.diag(gyro_matrix))).max() <= (
            sim.GYROSCOPE_CROSS_AXIS_LIMIT
        )
        assert sim.DELIVERY_JITTER_RANGE[0] <= phone.delivery_jitter <= sim.DELIVERY_JITTER_RANGE[1]
        assert sim.OS_LAG_RANGE[0] <= phone.os_lag <= sim.OS_LAG_RANGE[1]
        assert abs(phone.os_yaw_drift_rate) <= sim.OS_YAW_DRIFT_LIMIT
    # The draws use their ranges, not a corner of them.
    biases = np.array([phone.accelerometer_bias for phone in phones])
    assert np.abs(biases).max() > 0.9 * sim.ACCELEROMETER_BIAS_LIMIT
    assert np.abs(biases).min() < 0.1 * sim.ACCELEROMETER_BIAS_LIMIT
    # And their description is JSON, in the recording's metadata.
    recording = sim.simulate("line_30cm", seed=5)
    assert recording.metadata["errors"] == sim.draw_phone(5).to_dict()
    json.dumps(recording.metadata)


def test_ideal_phone_has_no_errors() -> None:
    ideal = sim.PhoneErrors.ideal()
    assert ideal.accelerometer_noise_density == 0.0 and ideal.gyroscope_noise_density == 0.0
    assert np.array_equal(np.array(ideal.accelerometer_matrix), np.eye(3))
    with pytest.raises(ValueError, match="ideal"):
        sim.simulate("line_1m", ideal=True, phone=sim.draw_phone(0))


def _arrays(recording: Recording) -> list[Array]:
    samples, truth = recording.samples, recording.truth
    assert truth.position is not None and truth.orientation is not None
    return [
        samples.t,
        samples.accelerometer,
        samples.gyroscope,
        samples.os_orientation,
        samples.linear_acceleration,
        truth.position,
        truth.orientation,
    ]


def test_same_seed_same_output_and_different_seeds_differ() -> None:
    first = sim.simulate("figure8_tilt", seed=11)
    again = sim.simulate("figure8_tilt", seed=11)
    other = sim.simulate("figure8_tilt", seed=12)
    for a, b in zip(_arrays(first), _arrays(again), strict=True):
        assert np.array_equal(a, b)
    assert first.metadata == again.metadata
    assert not np.array_equal(first.samples.accelerometer[:100], other.samples.accelerometer[:100])
    assert first.metadata["errors"] != other.metadata["errors"]
    calibration = sim.simulate_calibration("six-face", seed=3)
    calibration_again = sim.simulate_calibration("six-face", seed=3)
    for a, b in zip(_arrays(calibration), _arrays(calibration_again), strict=True):
        assert np.array_equal(a, b)


def test_values_are_rounded_like_chromium() -> None:
    samples = sim.simulate("semicircle", seed=2).samples
    steps = samples.accelerometer / sim.ACCELEROMETER_ROUNDING
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    steps = samples.linear_acceleration / sim.ACCELEROMETER_ROUNDING
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    steps = samples.gyroscope / sim.DEG / sim.GYROSCOPE_ROUNDING_DEG
    assert np.allclose(steps, np.round(steps), atol=1e-9)
    angles = frames.w3c_angles_from_orientation(samples.os_orientation)
    steps = angles / sim.ORIENTATION_ROUNDING_DEG
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    # The ideal output is not rounded.
    ideal = sim.simulate("semicircle", ideal=True).samples.accelerometer
    steps = ideal / sim.ACCELEROMETER_ROUNDING
    assert not np.allclose(steps, np.round(steps), atol=1e-6)


def test_browser_orientation_rounding_round_trips_any_orientation() -> None:
    """Rounding via the W3C angles moves an orientation by at most ~0.1°, upright ones too."""
    rng = np.random.default_rng(0)
    random = quat.normalize(rng.normal(size=(5000, 4)))
    # Phones standing upright: beta = ±90°, the Z-X'-Y'' gimbal lock.
    upright = frames.orientation_from_w3c_angles(
        rng.uniform(0.0, 360.0, 500),
        rng.choice([90.0, -90.0], 500) + rng.normal(0.0, 1e-9, 500),
        rng.uniform(-90.0, 90.0, 500),
    )
    for orientation in (random, upright):
        rounded = sim.round_orientation_like_browser(orientation)
        # Three angles each off by ≤ 0.05°: the rotation is off by ≤ 0.15°.
        assert quat.angle_between(rounded, orientation).max() < 0.15 * sim.DEG
        angles = frames.w3c_angles_from_orientation(orientation)
        assert np.all((angles[:, 0] >= 0.0) & (angles[:, 0] < 360.0))
        assert np.all((angles[:, 1] >= -180.0) & (angles[:, 1] < 180.0))
        assert np.all((angles[:, 2] >= -90.0) & (angles[:, 2] < 90.0))


def test_delivery_is_about_60_hz_with_jitter_and_drops() -> None:
    gaps_seen = 0
    for seed in range(6):
        recording = sim.simulate("l_shape", seed=seed)
        t = recording.samples.t
        dt = np.diff(t)
        assert t[0] == 0.0
        assert np.all(dt > 0.0)
        assert np.isclose(np.median(dt), 1.0 / 60.0, rtol=0.05)
        regular = dt[dt < 0.04]
        assert 1e-3 < regular.std() < 10e-3  # s: jitter of a few ms
        gaps = recording.metadata["dropped_gaps"]
        assert isinstance(gaps, list)
        gaps_seen += len(gaps)
        if gaps:
            assert dt.max() > sim.DROP_GAP_RANGE[0]
        assert dt.max() < sim.DROP_GAP_RANGE[1] + 2.0 / 60.0 + 0.1  # overlapping gaps, rarely
    assert gaps_seen > 0
    ideal = sim.simulate("l_shape", ideal=True, rate_hz=100.0).samples.t
    assert np.allclose(np.diff(ideal), 0.01, atol=1e-12)


def test_noise_sigma_per_sample_is_density_times_root_rate() -> None:
    """With a large density, rounding is negligible and σ = density · √rate shows."""
    base = sim.draw_phone(0)
    for rate_hz in (60.0, 240.0):
        sigma = 1.0  # m/s² and rad/s, per sample
        phone = dataclasses.replace(
            base,
            accelerometer_noise_density=sigma / np.sqrt(rate_hz),
            gyroscope_noise_density=sigma / np.sqrt(rate_hz),
        )
        recording = sim.simulate("line_30cm", seed=1, hand=False, rate_hz=rate_hz, phone=phone)
        rest = recording.samples.t < sim.REST_BEFORE
        assert np.allclose(recording.samples.accelerometer[rest].std(axis=0), sigma, rtol=0.2)
        assert np.allclose(recording.samples.gyroscope[rest].std(axis=0), sigma, rtol=0.2)
        noise = recording.metadata["noise_per_sample"]
        assert isinstance(noise, dict)
        assert np.isclose(noise["accelerometer_m_s2"], sigma)


def test_bias_and_scale_errors_reach_the_readings() -> None:
    phone = dataclasses.replace(
        sim.draw_phone(8), accelerometer_noise_density=0.0, gyroscope_noise_density=0.0
    )
    recording = sim.simulate("line_1m", seed=8, hand=False, phone=phone)
    samples, truth = recording.samples, recording.truth
    assert truth.orientation is not None
    rest = samples.t < sim.REST_BEFORE
    specific_force = quat.rotate(quat.conjugate(truth.orientation[rest]), GRAVITY)
    expected = specific_force @ np.array(phone.accelerometer_matrix).T + phone.accelerometer_bias
    # Equal up to Chromium's rounding (half a step).
    assert np.abs(samples.accelerometer[rest] - expected).max() <= 0.05 + 1e-9
    expected_rate = np.array(phone.gyroscope_bias)
    assert np.abs(samples.gyroscope[rest] - expected_rate).max() <= 0.05 * sim.DEG + 1e-12


def test_a_hand_held_rest_is_not_still_but_a_table_is() -> None:
    held = sim.simulate("line_30cm", seed=6)
    table = sim.simulate("line_30cm", seed=6, hand=False)
    for recording, moving in ((held, True), (table, False)):
        assert recording.truth.position is not None and recording.truth.orientation is not None
        rest = recording.samples.t < sim.REST_BEFORE
        span = np.ptp(recording.truth.position[rest], axis=0).max()  # m
        turn = quat.angle_between(
            recording.truth.orientation[rest], recording.truth.orientation[0]
        ).max()
        if moving:
            assert 0.5e-3 < span < 2e-2  # mm-scale sway
            assert 0.02 * sim.DEG < turn < 1.5 * sim.DEG  # a fraction of a degree
            speed = np.linalg.norm(np.diff(recording.truth.position[rest], axis=0), axis=1)
            assert np.median(speed / np.diff(recording.samples.t[rest])) > 1e-3  # > 1 mm/s
        else:
            assert span < 1e-12 and turn < 1e-9
    assert held.metadata["hand"] is not None and table.metadata["hand"] is None


def test_os_orientation_carries_bias_tilt_lag_and_yaw_offset() -> None:
    phone = sim.draw_phone(21)
    recording = sim.simulate("semicircle", seed=21, hand=False, phone=phone)
    samples, truth = recording.samples, recording.truth
    assert truth.orientation is not None
    assert samples.has_os_orientation
    rest = samples.t < sim.REST_BEFORE
    # At rest the OS levels on the biased accelerometer: its tilt error is the bias's.
    measured_up = samples.accelerometer[rest].mean(axis=0)
    true_up = quat.rotate(quat.conjugate(truth.orientation[rest][0]), GRAVITY)
    bias_tilt = np.arccos(np.dot(measured_up, true_up) / np.linalg.norm(measured_up) / 9.80665)
    tilt = quat.tilt_angle_between(samples.os_orientation[rest], truth.orientation[rest])
    assert abs(np.median(tilt) - bias_tilt) < 0.3 * sim.DEG
    # Its heading differs from the truth by the drawn offset (plus the slow drift).
    yaw_error = quat.yaw(samples.os_orientation[rest]) - quat.yaw(truth.orientation[rest])
    yaw_error = np.angle(np.exp(1j * (yaw_error - phone.os_yaw_offset)))
    assert np.abs(yaw_error).max() < 1.0 * sim.DEG
    # During the move it lags behind the yaw and leans with the linear acceleration.
    moves = recording.metadata["moves"]
    assert isinstance(moves, list)
    moving = (samples.t > moves[0]["start_s"]) & (samples.t < moves[0]["end_s"])
    lean = quat.tilt_angle_between(samples.os_orientation[moving], truth.orientation[moving])
    assert np.abs(lean - np.median(tilt)).max() > 0.5 * sim.DEG
    turn = quat.angle_between(samples.os_orientation[moving], samples.os_orientation[moving][0])
    assert turn.max() > 150.0 * sim.DEG
    # Linear acceleration ≈ small at rest (only the accelerometer's z bias and noise remain).
    assert np.abs(samples.linear_acceleration[rest].mean(axis=0)).max() < 0.6
    # The ideal OS orientation is the truth.
    ideal = sim.simulate("semicircle", ideal=True)
    assert ideal.truth.orientation is not None
    assert quat.angle_between(ideal.samples.os_orientation, ideal.truth.orientation).max() < 1e-7


@pytest.mark.parametrize("method", sim.CALIBRATION_METHODS)
def test_calibration_poses(method: str) -> None:
    phone = sim.draw_phone(9)
    recording = sim.simulate_calibration(method, seed=4, phone=phone, placement_error_deg=3.0)
    assert recording.metadata["errors"] == phone.to_dict()
    json.dumps(recording.metadata)
    poses = recording.metadata["poses"]
    assert isinstance(poses, list)
    if method == "four-pose":
        expected_axes = [(2, 1.0), (1, 1.0), (0, 1.0), (2, 1.0)]
    else:
        expected_axes = [(2, 1.0), (2, -1.0), (0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0)]
    assert len(poses) == len(expected_axes)
    samples = recording.samples
    matrix = np.array(phone.accelerometer_matrix)
    for pose, (axis, sign) in zip(poses, expected_axes, strict=True):
        up = np.array(pose["up_device"])
        assert np.isclose(np.linalg.norm(up), 1.0)
        assert sign * up[axis] > np.cos(15.0 * sim.DEG)  # a few degrees of placement error
        assert pose["end_s"] - pose["start_s"] >= 2.0
        inside = (samples.t > pose["start_s"]) & (samples.t < pose["end_s"])
        expected = matrix @ np.array(pose["specific_force_device_m_s2"]) + phone.accelerometer_bias
        # Mean of ≥ 2 s of rounded, noisy readings on a still table.
        assert np.abs(samples.accelerometer[inside].mean(axis=0) - expected).max() < 0.03
        gyro = samples.gyroscope[inside].mean(axis=0)
        assert np.abs(gyro - phone.gyroscope_bias).max() < 0.05 * sim.DEG
    # Placement errors are really there: no pose is exactly on an axis.
    tilts = [np.arccos(min(1.0, abs(max(p["up_device"], key=abs)))) for p in poses]
    assert max(tilts) > 0.5 * sim.DEG
    # Between poses the phone really moves (a hand turns it over).
    moves = recording.metadata["moves"]
    assert isinstance(moves, list) and len(moves) == len(poses) - 1
    for move in moves:
        assert move["rotation_deg"] > 45.0


def test_calibration_rejects_unknown_methods_and_trajectories() -> None:
    with pytest.raises(ValueError, match="four-pose"):
        sim.simulate_calibration("seven-pose")
    with pytest.raises(ValueError, match="semicircle"):
        sim.simulate("circle")


def test_calibration_takes_poses_holds_and_a_hand() -> None:
    poses = ["face up", "top edge (-y up)", "face down"]
    recording = sim.simulate_calibration("six-face", seed=2, poses=poses, hold_s=[1.5, 2.0, 3.0])
    held = recording.metadata["poses"]
    assert isinstance(held, list)
    assert [pose["name"] for pose in held] == poses
    assert [pose["end_s"] - pose["start_s"] for pose in held] == pytest.approx([1.5, 2.0, 3.0])
    assert recording.metadata["hand"] is None
    steadied = sim.simulate_calibration("six-face", seed=2, poses=poses, hand=True)
    assert isinstance(steadied.metadata["hand"], dict)
    # The same script (the same length), with the hand's sway on top.
    plain = sim.simulate_calibration("six-face", seed=2, poses=poses)
    assert steadied.samples.t[-1] == pytest.approx(plain.samples.t[-1], abs=0.05)
    with pytest.raises(ValueError, match="unknown calibration poses"):
        sim.simulate_calibration("six-face", poses=["upside down"])
    with pytest.raises(ValueError, match="hold_s needs 3 positive holds"):
        sim.simulate_calibration("six-face", poses=poses, hold_s=[1.0, 2.0])
