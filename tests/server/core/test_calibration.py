"""Tests of phonepose.core.calibration on synthetic recordings with a known sensor error.

The synthetic phone reads u = M·a + b (a the true specific force, device frame), so a perfect
calibration has gain = M⁻¹ and bias = b. Recordings rest in poses, with hand moves (a rotation,
a lift and jitter) between them, at 60 Hz with browser rounding unless a test says otherwise.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from phonepose.core import calibration as cal
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.quaternion import Array
from phonepose.core.samples import Recording

G = cal.GRAVITY
MG = G * 1e-3  # m/s² per mg

FACES = {
    "+x": np.array([1.0, 0.0, 0.0]),
    "-x": np.array([-1.0, 0.0, 0.0]),
    "+y": np.array([0.0, 1.0, 0.0]),
    "-y": np.array([0.0, -1.0, 0.0]),
    "+z": np.array([0.0, 0.0, 1.0]),
    "-z": np.array([0.0, 0.0, -1.0]),
}
SIX_FACES = ["+z", "-z", "+y", "-y", "+x", "-x"]
THESIS_SEQUENCE = ["+z", "+y", "+x", "+z"]
CORNERS = [np.array([x, y, z]) / math.sqrt(3.0) for x in (1, -1) for y in (1, -1) for z in (1, -1)]

TRUE_BIAS = np.array([40.0, -35.0, 25.0]) * MG  # m/s²
TRUE_SCALE = np.diag([1.02, 0.985, 1.012])  # M, the sensor's gain error (±2 %)
TRUE_GYROSCOPE_BIAS = np.array([0.012, -0.004, 0.07])  # rad/s
HAND_LIFT_S = 0.2  # s, how much of a pose next to a move a still interval must leave out


def _tilted(direction: Array, degrees: float, rng: np.random.Generator) -> Array:
    """``direction`` turned by ``degrees`` about a random axis perpendicular to it."""
    axis = np.cross(direction, rng.normal(size=3))
    axis /= np.linalg.norm(axis)
    return quat.rotate(quat.from_axis_angle(axis, math.radians(degrees)), direction)


def _raw(specific_force: Array, scale: Array = TRUE_SCALE, bias: Array = TRUE_BIAS) -> Array:
    return np.asarray(specific_force @ scale.T + bias)


def _recording(
    up_directions: list[Array],
    *,
    rate_hz: float = 60.0,
    hold_s: float = 3.0,
    move_s: float = 1.5,
    scale: Array = TRUE_SCALE,
    bias: Array = TRUE_BIAS,
    noise: float = 0.04,  # m/s², white accelerometer noise at rest
    round_to: float | None = 0.1,  # m/s², the browser's rounding
    hand_pause_s: float = 0.0,  # s, a hand-held pause in the middle of each move
    seed: int = 0,
) -> tuple[Array, Array, Array, list[tuple[float, float]]]:
    """(t, accelerometer, gyroscope, true hold intervals [s]) of a phone rested in poses.

    ``up_directions`` are the device-frame directions of "up" (unit) in each pose.
    """
    rng = np.random.default_rng(seed)
    up = np.array([0.0, 0.0, 1.0])
    orientations = [quat.from_two_vectors(d, up) for d in up_directions]  # device → world
    dt = 1.0 / rate_hz
    blocks_q: list[Array] = []
    blocks_lift: list[Array] = []
    holds: list[tuple[float, float]] = []
    clock = 0.0
    for k, q in enumerate(orientations):
        n_hold = round(hold_s * rate_hz)
        holds.append((clock, clock + (n_hold - 1) * dt))
        blocks_q.append(np.tile(q, (n_hold, 1)))
        blocks_lift.append(np.zeros((n_hold, 3)))
        clock += n_hold * dt
        if k + 1 < len(orientations):
            n_move = round(move_s * rate_hz)
            s = np.arange(n_move) / n_move
            smooth = s * s * (3.0 - 2.0 * s)
            path = quat.slerp(q, orientations[k + 1], smooth)
            lift = np.zeros((n_move, 3))
            lift[:, 2] = 2.5 * np.sin(2.0 * np.pi * s)  # m/s², up then down again
            lift += rng.normal(0.0, 0.4, size=(n_move, 3))  # hand jitter
            if hand_pause_s > 0.0:
                n_pause = round(hand_pause_s * rate_hz)
                middle = n_move // 2
                pause_q = np.tile(path[middle], (n_pause, 1))
                tremor = rng.normal(0.0, 0.03, size=(n_pause, 3))  # rad, slow hand tremor
                pause_q = quat.multiply(
                    pause_q, quat.from_rotation_vector(np.cumsum(tremor, axis=0) * 0.1)
                )
                path = np.concatenate([path[:middle], pause_q, path[middle:]])
                lift = np.concatenate(
                    [lift[:middle], rng.normal(0.0, 0.15, (n_pause, 3)), lift[middle:]]
                )
            blocks_q.append(path)
            blocks_lift.append(lift)
            clock += path.shape[0] * dt
    q_all = np.concatenate(blocks_q)
    world = np.concatenate(blocks_lift) + np.array([0.0, 0.0, G])
    n = q_all.shape[0]
    t = np.asarray((np.arange(n) + rng.uniform(-0.1, 0.1, n)) * dt, dtype=np.float64)  # jitter
    specific_force = quat.rotate(quat.conjugate(q_all), world)
    accelerometer: Array = _raw(specific_force, scale, bias) + rng.normal(0.0, noise, (n, 3))
    step = quat.multiply(quat.conjugate(q_all[:-1]), q_all[1:])
    rate = np.vstack([quat.to_rotation_vector(step) / dt, np.zeros((1, 3))])
    gyroscope: Array = rate + TRUE_GYROSCOPE_BIAS + rng.normal(0.0, 0.004, (n, 3))
    if round_to is not None:
        accelerometer = np.round(accelerometer / round_to) * round_to
        gyroscope = np.round(gyroscope / math.radians(0.1)) * math.radians(0.1)
    return t, accelerometer, gyroscope, holds


def _faces(names: list[str], tilt_deg: float = 0.0, seed: int = 1) -> list[Array]:
    rng = np.random.default_rng(seed)
    return [_tilted(FACES[name], tilt_deg, rng) if tilt_deg else FACES[name] for name in names]


def _expected_gain() -> Array:
    return np.asarray(np.linalg.inv(TRUE_SCALE))


# --- pose labels -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "label"),
    [
        ("+z", "+z (face up)"),
        ("-z", "-z (face down)"),
        ("+y", "+y (bottom edge)"),
        ("-y", "-y (top edge)"),
        ("+x", "+x (left edge)"),
        ("-x", "-x (right edge)"),
    ],
)
def test_pose_label_names_each_face(name: str, label: str) -> None:
    assert cal.pose_label(G * FACES[name]) == f"{label}, tilt 0.0°"


def test_pose_label_reports_tilt() -> None:
    reading = G * np.array([math.sin(math.radians(12.0)), 0.0, math.cos(math.radians(12.0))])
    face, tilt = cal.nearest_face(reading)
    assert face == "+z"
    assert tilt == pytest.approx(12.0, abs=1e-9)
    assert cal.pose_label(reading) == "+z (face up), tilt 12.0°"


# --- four-pose (the thesis's method) -------------------------------------------------------


def test_four_pose_is_exact_with_perfect_placement() -> None:
    means = _raw(G * np.array([FACES[f] for f in THESIS_SEQUENCE]))
    calibration = cal.four_pose(means)
    np.testing.assert_allclose(calibration.bias, TRUE_BIAS, atol=1e-12)
    np.testing.assert_allclose(calibration.gain, _expected_gain(), atol=1e-12)
    assert calibration.is_diagonal
    assert calibration.residual_mg == pytest.approx(0.0, abs=1e-9)


def test_four_pose_bias_error_follows_placement_tilt() -> None:
    # Face up tilted 2° about y: x is no longer horizontal and reads M_x·g·sin 2° (eq. 5.3.2
    # takes it as bias). The thesis's method has this sensitivity by design; it is not fixed.
    tilt = math.radians(2.0)
    directions = np.array([FACES[f] for f in THESIS_SEQUENCE])
    directions[0] = [math.sin(tilt), 0.0, math.cos(tilt)]
    calibration = cal.four_pose(_raw(G * directions))
    error_x_mg = (calibration.bias[0] - TRUE_BIAS[0]) / MG
    expected_mg = TRUE_SCALE[0, 0] * math.sin(tilt) * 1e3
    assert error_x_mg == pytest.approx(expected_mg, rel=1e-9)  # ≈ 35.6 mg
    assert abs(calibration.bias[1] - TRUE_BIAS[1]) < 1e-12  # y stayed horizontal
    # K_x = g/(u_x − i_x) in the left-edge pose inherits the x bias error (eq. 5.3.3).
    gain_x = G / (TRUE_SCALE[0, 0] * G + TRUE_BIAS[0] - calibration.bias[0])
    assert calibration.gain[0, 0] == pytest.approx(gain_x, rel=1e-12)


@pytest.mark.parametrize(
    ("pose", "axis", "changed"),
    [
        (1, [0.0, 1.0, 0.0], {"bias_x", "gain_x"}),  # x no longer horizontal face up
        (1, [1.0, 0.0, 0.0], {"bias_y", "gain_y"}),  # y no longer horizontal face up
        (
            2,
            [1.0, 0.0, 0.0],
            {"bias_z", "gain_y", "gain_z"},
        ),  # z off horizontal on its edge
        (3, [0.0, 1.0, 0.0], {"gain_x"}),  # only K_x comes from the left edge
        (4, [1.0, 0.0, 0.0], {"gain_z"}),  # only K_z comes from face up again
    ],
)
def test_four_pose_takes_each_parameter_from_the_thesis_pose(
    pose: int, axis: list[float], changed: set[str]
) -> None:
    directions = np.array([FACES[f] for f in THESIS_SEQUENCE])
    rotation = quat.from_axis_angle(np.array(axis), math.radians(2.0))
    directions[pose - 1] = quat.rotate(rotation, directions[pose - 1])
    calibration = cal.four_pose(_raw(G * directions))
    values = {
        **{f"bias_{a}": calibration.bias[k] - TRUE_BIAS[k] for k, a in enumerate("xyz")},
        **{
            f"gain_{a}": calibration.gain[k, k] - _expected_gain()[k, k]
            for k, a in enumerate("xyz")
        },
    }
    assert {name for name, error in values.items() if abs(error) > 1e-9} == changed


def test_four_pose_refuses_poses_in_the_wrong_order() -> None:
    means = _raw(G * np.array([FACES[f] for f in ["+z", "+x", "+y", "+z"]]))
    with pytest.raises(cal.CalibrationError, match="pose order"):
        cal.four_pose(means)


# --- six-face fit --------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_six_face_recovers_bias_and_gain_despite_placement_error(seed: int) -> None:
    t, accelerometer, gyroscope, _ = _recording(_faces(SIX_FACES, 3.0, seed), seed=seed)
    calibration = cal.calibrate(t, accelerometer, gyroscope, method="six-face")
    assert calibration.method == "six-face"
    assert len(calibration.poses) == 6
    bias_error_mg = np.abs(calibration.bias - TRUE_BIAS) / MG
    gain_error = np.abs(np.diag(calibration.gain) / np.diag(_expected_gain()) - 1.0)
    assert np.max(bias_error_mg) < 3.0
    assert np.max(gain_error) < 0.003
    assert calibration.condition is not None
    assert calibration.condition < 1.5  # nearly the six faces
    assert calibration.residual_uncalibrated_mg is not None
    assert calibration.residual_uncalibrated_mg > 10.0


def test_four_pose_on_the_same_kind_of_recording_is_far_worse() -> None:
    # The contrast that makes auto prefer the fit: 3° of placement error costs four-pose tens
    # of mg, the fit a few.
    t, accelerometer, gyroscope, _ = _recording(_faces(THESIS_SEQUENCE, 3.0, 5), seed=5)
    calibration = cal.calibrate(t, accelerometer, gyroscope, method="four-pose")
    bias_error_mg = np.abs(calibration.bias - TRUE_BIAS) / MG
    assert np.max(bias_error_mg) > 10.0


def test_six_face_fits_a_full_gain_with_enough_spread_poses() -> None:
    # A symmetric sensor matrix with 1 % cross-axis terms; 6 faces and 8 corners.
    scale = TRUE_SCALE + np.array([[0.0, 0.01, -0.008], [0.01, 0.0, 0.006], [-0.008, 0.006, 0.0]])
    directions = np.array([FACES[f] for f in SIX_FACES] + CORNERS)
    means = _raw(G * directions, scale)
    calibration = cal.six_face(means)
    assert not calibration.is_diagonal
    np.testing.assert_allclose(calibration.gain, np.linalg.inv(scale), atol=1e-9)
    np.testing.assert_allclose(calibration.bias, TRUE_BIAS, atol=1e-9)
    gain_json = calibration.to_json()["gain"]
    assert np.shape(gain_json) == (3, 3)
    # A diagonal model cannot explain the cross-axis terms.
    assert cal.six_face(means, model="diagonal").residual_mg > 1.0  # type: ignore[operator]


def test_six_face_stays_diagonal_with_only_six_poses() -> None:
    means = _raw(G * np.array([FACES[f] for f in SIX_FACES]))
    calibration = cal.six_face(means)
    assert calibration.is_diagonal
    assert calibration.condition == pytest.approx(1.0, abs=0.05)
    assert np.shape(calibration.to_json()["gain"]) == (3,)


def test_six_face_refuses_poses_in_one_hemisphere() -> None:
    directions = np.array([[1, 0, 1], [-1, 0, 1], [0, 1, 1], [0, -1, 1], [0, 0, 1], [1, 1, 0.2]])
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    with pytest.raises(cal.CalibrationError, match=r"too alike.*-z"):
        cal.six_face(_raw(G * directions))


# --- static intervals ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("rate_hz", "round_to", "noise"),
    [(60.0, 0.1, 0.04), (60.0, 0.1, 0.01), (200.0, None, 0.03)],
)
def test_static_intervals_find_the_poses_and_ignore_the_moves(
    rate_hz: float, round_to: float | None, noise: float
) -> None:
    t, accelerometer, gyroscope, holds = _recording(
        _faces([*SIX_FACES, "+z"], 3.0), rate_hz=rate_hz, round_to=round_to, noise=noise
    )
    for gyro in (gyroscope, None):
        intervals = cal.find_static_intervals(t, accelerometer, gyro)
        assert len(intervals) == len(holds)
        for k, ((start, stop), (hold_start, hold_end)) in enumerate(
            zip(intervals, holds, strict=True)
        ):
            # Ends that border a move are trimmed (the hand lifting off); recording ends not.
            margin_start = 0.0 if k == 0 else HAND_LIFT_S
            margin_end = 0.0 if k == len(holds) - 1 else HAND_LIFT_S
            assert hold_start + margin_start - 0.05 <= t[start]
            assert t[stop - 1] <= hold_end - margin_end + 0.05
            assert t[stop - 1] - t[start] >= 2.0


def test_static_intervals_ignore_a_hand_held_pause() -> None:
    t, accelerometer, gyroscope, holds = _recording(
        _faces(["+z", "+y", "+x"]), hand_pause_s=3.0, hold_s=3.0
    )
    intervals = cal.find_static_intervals(t, accelerometer, gyroscope)
    assert len(intervals) == len(holds)


def test_static_intervals_respect_min_duration() -> None:
    # The duration is that of the pose as held: 1.2 s poses are too short for the default
    # 1.5 s, 1.6 s poses are long enough; each loses the edge trim only from its mean.
    t, accelerometer, gyroscope, _ = _recording(_faces(["+z", "+y", "+x"]), hold_s=1.2)
    assert cal.find_static_intervals(t, accelerometer, gyroscope) == []
    assert len(cal.find_static_intervals(t, accelerometer, gyroscope, min_duration_s=1.0)) == 3
    t, accelerometer, gyroscope, _ = _recording(_faces(["+z", "+y", "+x"]), hold_s=1.6)
    intervals = cal.find_static_intervals(t, accelerometer, gyroscope)
    assert len(intervals) == 3
    start, stop = intervals[1]  # both ends border a move
    assert t[stop - 1] - t[start] == pytest.approx(1.6 - 2 * cal.EDGE_TRIM_S, abs=0.15)


# --- calibrate: choice and refusal ---------------------------------------------------------


def test_auto_prefers_the_fit_when_six_faces_are_present() -> None:
    t, accelerometer, gyroscope, _ = _recording(_faces([*THESIS_SEQUENCE, "-z", "-y", "-x"], 2.0))
    calibration = cal.calibrate(t, accelerometer, gyroscope)
    assert calibration.method == "six-face"
    assert len(calibration.poses) == 7


def test_auto_falls_back_to_four_pose_on_the_thesis_sequence() -> None:
    t, accelerometer, gyroscope, holds = _recording(_faces(THESIS_SEQUENCE))
    calibration = cal.calibrate(t, accelerometer, gyroscope)
    assert calibration.method == "four-pose"
    assert calibration.condition is None
    assert [p.label.split(" ")[0] for p in calibration.poses] == THESIS_SEQUENCE
    for pose, (hold_start, hold_end) in zip(calibration.poses, holds, strict=True):
        assert pose.start_s is not None and pose.end_s is not None
        assert hold_start - 0.05 <= pose.start_s < pose.end_s <= hold_end + 0.05
    # Perfect placement: only noise and rounding stand between it and the truth.
    assert np.max(np.abs(calibration.bias - TRUE_BIAS)) / MG < 3.0


def test_four_pose_picks_the_least_tilted_sequence_out_of_extra_poses() -> None:
    names = ["-z", "+z", "+y", "+y", "-y", "+x", "+z", "+y"]
    directions = _faces(names)
    directions[2] = _tilted(FACES["+y"], 12.0, np.random.default_rng(3))  # a first, tilted +y
    t, accelerometer, gyroscope, holds = _recording(directions)
    calibration = cal.calibrate(t, accelerometer, gyroscope, method="four-pose")
    chosen = [pose.start_s for pose in calibration.poses]
    # +z (1), the upright +y (3), +x (5), +z (6).
    assert chosen == pytest.approx([holds[i][0] + HAND_LIFT_S for i in (1, 3, 5, 6)], abs=0.3)


def test_gyroscope_bias_is_the_mean_rate_at_rest() -> None:
    t, accelerometer, gyroscope, _ = _recording(_faces(THESIS_SEQUENCE))
    calibration = cal.calibrate(t, accelerometer, gyroscope)
    assert calibration.gyroscope_bias is not None
    np.testing.assert_allclose(calibration.gyroscope_bias, TRUE_GYROSCOPE_BIAS, atol=0.002)
    assert cal.calibrate(t, accelerometer).gyroscope_bias is None


def test_refusal_says_what_is_missing() -> None:
    t, accelerometer, gyroscope, _ = _recording(_faces(["+z", "+y", "+z"]))
    with pytest.raises(cal.CalibrationError) as error:
        cal.calibrate(t, accelerometer, gyroscope)
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("found 3 still poses (+z, +y, +z);")
    assert "face up, bottom edge, left edge, face up" in message
    assert "matched face up, bottom edge only" in message
    assert "six-face needs 6 distinct poses, found 2" in message
    for face in ("+x", "-x", "-y", "-z"):
        assert face in message.split("none near")[1]


def test_refusal_of_a_single_method() -> None:
    t, accelerometer, gyroscope, _ = _recording(_faces(THESIS_SEQUENCE))
    with pytest.raises(cal.CalibrationError, match="six-face needs 6 distinct poses, found 3"):
        cal.calibrate(t, accelerometer, gyroscope, method="six-face")
    t, accelerometer, gyroscope, _ = _recording(_faces(SIX_FACES))
    with pytest.raises(cal.CalibrationError, match="four-pose needs") as error:
        cal.calibrate(t, accelerometer, gyroscope, method="four-pose")
    assert "six-face" not in str(error.value)


def test_refusal_of_a_recording_without_still_poses() -> None:
    t = np.arange(600) / 60.0
    rng = np.random.default_rng(0)
    accelerometer = np.array([0.0, 0.0, G]) + rng.normal(0.0, 1.0, (600, 3))
    with pytest.raises(cal.CalibrationError, match=r"^found 0 still poses \(none\)"):
        cal.calibrate(t, accelerometer)


# --- the calibration object ----------------------------------------------------------------


def test_identity_changes_nothing() -> None:
    raw = np.random.default_rng(0).normal(size=(5, 3))
    np.testing.assert_array_equal(cal.AccelerometerCalibration.identity().apply(raw), raw)


def test_apply_is_gain_times_reading_minus_bias() -> None:
    means = _raw(G * np.array([FACES[f] for f in SIX_FACES]))
    calibration = cal.six_face(means)
    truth = G * np.array([FACES[f] for f in SIX_FACES])
    np.testing.assert_allclose(calibration.apply(means), truth, atol=1e-9)
    np.testing.assert_allclose(calibration.apply(means[0]), G * FACES["+z"], atol=1e-9)


@pytest.mark.parametrize("kind", ["four-pose", "six-face", "full", "identity"])
def test_json_round_trip(kind: str) -> None:
    if kind == "identity":
        calibration = cal.AccelerometerCalibration.identity()
    elif kind == "full":
        scale = TRUE_SCALE + 0.01 * (np.ones((3, 3)) - np.eye(3))
        directions = np.array([FACES[f] for f in SIX_FACES] + CORNERS)
        calibration = cal.six_face(_raw(G * directions, scale))
    else:
        names = THESIS_SEQUENCE if kind == "four-pose" else SIX_FACES
        t, accelerometer, gyroscope, _ = _recording(_faces(names, 1.0))
        calibration = cal.calibrate(t, accelerometer, gyroscope, method=kind)  # type: ignore[arg-type]
    data = calibration.to_json()
    text = json.dumps(data, allow_nan=False)  # plain JSON: no numpy types, no NaN
    again = cal.AccelerometerCalibration.from_json(json.loads(text))
    assert again.to_json() == data
    np.testing.assert_array_equal(again.gain, calibration.gain)
    np.testing.assert_array_equal(again.bias, calibration.bias)
    assert set(data) >= {"method", "bias_m_s2", "gain", "residual_mg", "poses"}
    assert ("condition" in data) == (kind in ("six-face", "full"))
    assert ("gyroscope_bias_rad_s" in data) == (kind in ("four-pose", "six-face"))
    if data["poses"]:
        assert set(data["poses"][0]) == {
            "start_s",
            "end_s",
            "mean_m_s2",
            "residual_mg",
            "residual_uncalibrated_mg",
            "label",
        }


def test_from_json_rejects_a_malformed_gain() -> None:
    data = cal.AccelerometerCalibration.identity().to_json()
    data["gain"] = [1.0, 1.0]
    with pytest.raises(ValueError, match="gain"):
        cal.AccelerometerCalibration.from_json(data)


# --- calibrate on simulated calibration recordings (phonepose.core.simulate) ----------------
#
# These go through the project's simulator: hand moves that lift and turn the phone between
# poses, browser grade by default (60 Hz with jitter, 0.1 m/s² and 0.1 °/s rounding), a
# random heading and 3° of placement error per pose. The phone's accelerometer matrix is made
# diagonal so the diagonal model's truth is exact: gain = 1 / M_kk, bias = the phone's bias.

SIMULATED_POSES = {
    "+z": "face up",
    "-z": "face down",
    "+x": "left edge (+x up)",
    "-x": "right edge (-x up)",
    "+y": "bottom edge (+y up)",
    "-y": "top edge (-y up)",
}
SIMULATED_MATRIX = ((1.015, 0.0, 0.0), (0.0, 0.988, 0.0), (0.0, 0.0, 1.009))
BIAS_TOLERANCE_MG = 4.0  # mg, per axis, the fit against the phone's bias
GAIN_TOLERANCE = 0.003  # –, relative, per axis


def _simulated(
    faces: list[str], *, seed: int = 0, rate_hz: float = 60.0, **options: object
) -> tuple[Recording, sim.PhoneErrors]:
    phone = dataclasses.replace(sim.draw_phone(seed), accelerometer_matrix=SIMULATED_MATRIX)
    recording = sim.simulate_calibration(
        "six-face",
        seed=seed,
        phone=phone,
        rate_hz=rate_hz,
        poses=[SIMULATED_POSES[face] for face in faces],
        **options,  # type: ignore[arg-type]
    )
    return recording, phone


def _calibrate(recording: Recording, **options: object) -> cal.AccelerometerCalibration:
    samples = recording.samples
    return cal.calibrate(samples.t, samples.accelerometer, samples.gyroscope, **options)  # type: ignore[arg-type]


def _bias_error_mg(calibration: cal.AccelerometerCalibration, phone: sim.PhoneErrors) -> Array:
    return np.asarray(np.abs(calibration.bias - np.array(phone.accelerometer_bias)) / MG)


def _gain_error(calibration: cal.AccelerometerCalibration) -> Array:
    true_gain = 1.0 / np.diag(np.array(SIMULATED_MATRIX))
    return np.asarray(np.abs(np.diag(calibration.gain) / true_gain - 1.0))


@pytest.mark.parametrize(("seed", "rate_hz"), [(0, 60.0), (1, 60.0), (2, 200.0)])
def test_simulated_six_faces_fit_at_browser_and_native_grade(seed: int, rate_hz: float) -> None:
    recording, phone = _simulated(SIX_FACES, seed=seed, rate_hz=rate_hz)
    calibration = _calibrate(recording)
    assert calibration.method == "six-face"
    assert not calibration.is_partial and calibration.note is None
    assert len(calibration.poses) == 6
    assert np.max(_bias_error_mg(calibration, phone)) < BIAS_TOLERANCE_MG
    assert np.max(_gain_error(calibration)) < GAIN_TOLERANCE
    # Each pose says its |g| residual before and after; the fit brings it down.
    before = np.array([pose.residual_uncalibrated_mg for pose in calibration.poses], dtype=float)
    after = np.array([pose.residual_mg for pose in calibration.poses])
    assert calibration.residual_uncalibrated_mg == pytest.approx(np.sqrt(np.mean(before**2)))
    assert np.sqrt(np.mean(after**2)) < 0.2 * np.sqrt(np.mean(before**2))
    # The pose times lie inside the simulator's holds.
    for pose, held in zip(calibration.poses, recording.metadata["poses"], strict=True):  # type: ignore[call-overload]
        assert pose.start_s is not None and pose.end_s is not None
        assert held["start_s"] - 0.05 <= pose.start_s < pose.end_s <= held["end_s"] + 0.05


def test_simulated_gyroscope_bias_is_found_at_rest() -> None:
    recording, phone = _simulated(SIX_FACES, seed=4)
    calibration = _calibrate(recording)
    assert calibration.gyroscope_bias is not None
    np.testing.assert_allclose(calibration.gyroscope_bias, phone.gyroscope_bias, atol=0.002)


def test_simulated_short_and_long_poses_are_all_found() -> None:
    holds = [1.6, 4.0, 1.7, 3.0, 1.6, 2.5]  # s, as held
    recording, phone = _simulated(SIX_FACES, seed=5, hold_s=holds)
    calibration = _calibrate(recording)
    assert calibration.method == "six-face" and not calibration.is_partial
    assert len(calibration.poses) == 6
    assert np.max(_bias_error_mg(calibration, phone)) < BIAS_TOLERANCE_MG


def test_simulated_pose_too_short_is_left_out() -> None:
    holds = [3.0, 3.0, 3.0, 3.0, 3.0, 1.0]  # s: the last face (-x) is held 1 s only
    recording, _ = _simulated(SIX_FACES, seed=6, hold_s=holds)
    calibration = _calibrate(recording)
    assert [pose.label.split(" ")[0] for pose in calibration.poses] == SIX_FACES[:5]
    assert calibration.kept_defaults == ("gain_x",)


def test_simulated_hand_steadied_poses_are_still() -> None:
    # A hand holds the phone in every pose: its sway and tremor (the simulator's hand model)
    # and the browser's rounding must not hide the poses.
    recording, phone = _simulated(SIX_FACES, seed=7, hand=True)
    calibration = _calibrate(recording)
    assert calibration.method == "six-face" and len(calibration.poses) == 6
    assert np.max(_bias_error_mg(calibration, phone)) < 2.0 * BIAS_TOLERANCE_MG


def test_simulated_four_distinct_poses_fit_what_they_determine() -> None:
    # z up and down: its gain and bias; x and y up only: their bias, gains kept at 1.
    recording, phone = _simulated(["+z", "-z", "+y", "+x"], seed=8)
    calibration = _calibrate(recording)
    assert calibration.method == "six-face"
    assert calibration.kept_defaults == ("gain_x", "gain_y")
    assert calibration.note is not None
    assert "x keeps gain 1, its bias fitted from +x alone" in calibration.note
    assert "y keeps gain 1, its bias fitted from +y alone" in calibration.note
    assert calibration.gain[0, 0] == 1.0 and calibration.gain[1, 1] == 1.0
    assert _bias_error_mg(calibration, phone)[2] < BIAS_TOLERANCE_MG
    assert _gain_error(calibration)[2] < GAIN_TOLERANCE
    # A one-sided axis's bias takes up its gain error: g·(M_kk − 1) on top of the bias.
    for axis in (0, 1):
        expected = phone.accelerometer_bias[axis] + G * (SIMULATED_MATRIX[axis][axis] - 1.0)
        assert abs(calibration.bias[axis] - expected) / MG < BIAS_TOLERANCE_MG
    data = calibration.to_json()
    assert data["kept_defaults"] == ["gain_x", "gain_y"] and data["note"] == calibration.note


def test_simulated_five_distinct_poses_keep_one_gain() -> None:
    recording, phone = _simulated(["+z", "-z", "+y", "-y", "-x"], seed=9)
    calibration = _calibrate(recording, method="six-face")
    assert calibration.kept_defaults == ("gain_x",)
    assert calibration.note is not None and "fitted from -x alone" in calibration.note
    assert np.max(_bias_error_mg(calibration, phone)[1:]) < BIAS_TOLERANCE_MG
    assert np.max(_gain_error(calibration)[1:]) < GAIN_TOLERANCE


def test_simulated_axis_never_up_or_down_keeps_gain_and_bias() -> None:
    recording, phone = _simulated(["+z", "-z", "+y", "-y"], seed=10)
    calibration = _calibrate(recording)
    assert calibration.kept_defaults == ("gain_x", "bias_x")
    assert calibration.gain[0, 0] == 1.0 and calibration.bias[0] == 0.0
    assert calibration.note is not None
    assert "x keeps gain 1 and bias 0 (no pose had x up or down)" in calibration.note
    assert np.max(_bias_error_mg(calibration, phone)[1:]) < BIAS_TOLERANCE_MG


def test_simulated_wizard_sequences_keep_their_methods() -> None:
    # The phone page's four poses (face up, bottom edge, left edge, face up) stay four-pose;
    # with the six-face extension's three more, the full fit.
    recording, _ = _simulated(THESIS_SEQUENCE, seed=11)
    assert _calibrate(recording).method == "four-pose"
    recording, _ = _simulated([*THESIS_SEQUENCE, "-z", "-y", "-x"], seed=11)
    calibration = _calibrate(recording)
    assert calibration.method == "six-face" and not calibration.is_partial
    assert len(calibration.poses) == 7


def test_simulated_refusal_when_no_axis_is_seen_both_ways() -> None:
    recording, _ = _simulated(["+z", "+y", "+x"], seed=12)
    with pytest.raises(cal.CalibrationError) as error:
        _calibrate(recording, method="six-face")
    message = str(error.value)
    assert "\n" not in message
    assert message.startswith("found 3 still poses (+z, +y, +x);")
    assert "nothing to fit: no axis was seen both up and down" in message
    assert "add poses with -x, -y, -z" in message


def test_simulated_refusal_when_poses_are_too_short() -> None:
    recording, _ = _simulated(SIX_FACES, seed=13, hold_s=1.0)
    with pytest.raises(cal.CalibrationError) as error:
        _calibrate(recording)
    assert str(error.value).startswith("found 0 still poses (none);")
    assert "no pose was held still for 1.5 s or more between moves" in str(error.value)


def test_partial_fit_of_perfect_faces() -> None:
    # Five parameters from five poses: the fit is exact. y and z come out right to second
    # order only: the x bias fitted from +x alone (it takes up x's gain error) leaves
    # |c_x| ≈ g·(M_xx − 1) in the other poses, which moves their |c| by c_x²/(2g).
    means = _raw(G * np.array([FACES[f] for f in ["+z", "-z", "+y", "-y", "+x"]]))
    calibration = cal.partial_fit(means)
    assert calibration.kept_defaults == ("gain_x",)
    np.testing.assert_allclose(
        np.diag(calibration.gain)[1:], np.diag(_expected_gain())[1:], rtol=5e-4
    )
    np.testing.assert_allclose(calibration.bias[1:], TRUE_BIAS[1:], atol=0.5 * MG)
    assert calibration.bias[0] == pytest.approx(TRUE_BIAS[0] + G * (TRUE_SCALE[0, 0] - 1.0))
    assert calibration.residual_mg == pytest.approx(0.0, abs=1e-6)


def test_partial_fit_refuses_an_unknown_parameter() -> None:
    with pytest.raises(ValueError, match="gain_w"):
        cal.partial_fit(_raw(G * np.array([FACES["+z"], FACES["-z"]])), free=("gain_w",))
