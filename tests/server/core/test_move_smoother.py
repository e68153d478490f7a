"""The error-state move smoother's pieces: exact on ideal data, its closed forms, and what
its hand model buys on a hand-held move."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from phonepose import bench
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core import trackers
from phonepose.core.move_smoother import (
    SmootherSettings,
    chain,
    gap_variance,
    integrated_walk_covariance,
    smooth_move,
    sway_covariance,
)
from phonepose.core.quaternion import Array
from phonepose.core.rest import _rolling_max
from phonepose.core.trackers.strapdown import StrapdownTracker


def test_chain_is_the_running_product() -> None:
    rng = np.random.default_rng(3)
    steps = quat.normalize(rng.normal(size=(37, 4)))
    q0 = quat.normalize(rng.normal(size=4))
    expected = [q0]
    for step in steps:
        expected.append(quat.multiply(expected[-1], step))
    np.testing.assert_allclose(chain(q0, steps), np.array(expected), atol=1e-12)


def test_closed_forms_match_brute_force() -> None:
    rng = np.random.default_rng(4)
    a = np.sort(rng.uniform(0, 3, 7))
    b = np.sort(rng.uniform(0, 3, 5))

    # E[W(s)W(u)] = min(s, u): X(a) = ∫₀ᵃ W, so the covariances are integrals of min.
    def min_integral(a_value: float, upper: float) -> float:  # ∫₀^upper min(a, u) du
        u = np.linspace(0.0, upper, 2001)
        return float(np.trapezoid(np.minimum(a_value, u), u))

    xx = integrated_walk_covariance(a, b)
    for i, ai in enumerate(a):
        for j, bj in enumerate(b):
            u = np.linspace(0.0, ai, 401)
            inner = np.array([min_integral(v, bj) for v in u])
            assert abs(xx[i, j] - float(np.trapezoid(inner, u))) < 1e-4
    # The sway's covariance: the mean of cos(2πfτ) over a flat band of f.
    lags = np.array([0.0, 0.1, 0.37, 1.2, -0.8])
    f = np.linspace(0.2, 1.0, 20001)
    brute = np.array([np.trapezoid(np.cos(2 * np.pi * f * x), f) / 0.8 for x in lags])
    np.testing.assert_allclose(sway_covariance(lags, 2.0, (0.2, 1.0)), 4.0 * brute, atol=1e-6)
    values = rng.normal(size=300)
    t = np.cumsum(rng.uniform(0.01, 0.03, 300))
    starts = np.searchsorted(t, t - 0.4, side="right")
    expected = np.array([values[s : k + 1].max() for k, s in enumerate(starts)])
    np.testing.assert_array_equal(_rolling_max(values, starts), expected)


def test_ideal_move_is_reproduced_and_its_sigma_is_small() -> None:
    recording = sim.simulate("semicircle", ideal=True)
    samples, truth = recording.samples, recording.truth
    assert truth.orientation is not None and truth.position is not None
    t = samples.t
    start_window = int(np.searchsorted(t, 2.5))
    end_start = int(np.searchsorted(t, 6.5))
    move = smooth_move(
        t,
        samples.gyroscope,
        samples.accelerometer,
        truth.orientation[0],
        start_window,
        end_start,
        SmootherSettings(rounding_step=0.0),
    )
    true_displacement = truth.position[end_start] - truth.position[start_window - 1]
    np.testing.assert_allclose(move.displacement, true_displacement, atol=2e-3)
    sigma = np.sqrt(np.diag(move.displacement_covariance))
    assert np.all(sigma < 0.1)
    tilt = quat.tilt_angle_between(move.orientation, truth.orientation)
    assert float(np.max(tilt)) < np.radians(0.2)


def test_a_velocity_error_gained_in_a_rest_is_pinned_out() -> None:
    """A phone held still whose readings drift in the last second before the move (what the
    integrated rounding does): the rest's pinned positions tell that error from a bias."""
    t = np.arange(0.0, 6.0, 1 / 60)
    start_window = int(np.searchsorted(t, 2.5))
    end_start = int(np.searchsorted(t, 4.0))
    accelerometer = np.zeros((t.shape[0], 3))
    accelerometer[:, 0] = 0.3 * sim.minimum_jerk(t, 2.5, 1.5)[2]
    accelerometer[:, 2] = sim.STANDARD_GRAVITY
    accelerometer[(t > 1.5) & (t < 2.5), 1] += 0.005  # 5 mm/s gained, never lost
    move = smooth_move(
        t,
        np.zeros((t.shape[0], 3)),
        accelerometer,
        quat.IDENTITY,
        start_window,
        end_start,
        SmootherSettings(rounding_step=0.0),
    )
    # Integrated, the drift moves the phone ~12 mm sideways by the end window; the rests'
    # mean velocity and acceleration alone leave 2.2 mm of it.
    np.testing.assert_allclose(move.displacement, [0.3, 0.0, 0.0], atol=1.5e-3)


def test_hand_held_30cm_moves_land_within_the_target() -> None:
    """The hand's sway in the rests is modelled, not averaged: the default tracker's median
    30 cm endpoint error on browser-grade hand-held trials (seeds 0–29) stays under 1.15 cm
    (without the rest model, ~1.3 cm; the requirement is 1.2 cm)."""
    combination = [(trackers.default_name(), "six-face")]
    errors = [
        case.endpoint_error_m
        for seed in range(30)
        for case in bench.run_seed(seed, ["line_30cm"], combination)
    ]
    assert float(np.median(errors)) < 0.0115


def _pushed(t: Array, sway: float) -> Array:
    """Accelerometer (m/s², device = world) of a 0.3 m push over 2.5–4.0 s by a hand whose
    position sways by ``sway`` m per axis (sinusoids of 0.3–0.8 Hz) all along."""
    accelerometer = np.zeros((t.shape[0], 3))
    accelerometer[:, 0] = 0.3 * sim.minimum_jerk(t, 2.5, 1.5)[2]
    accelerometer[:, 2] = sim.STANDARD_GRAVITY
    for axis, (frequency, phase) in enumerate([(0.37, 0.3), (0.61, 1.9), (0.79, 4.0)]):
        omega = 2.0 * np.pi * frequency
        accelerometer[:, axis] -= sway * np.sqrt(2.0) * omega**2 * np.sin(omega * t + phase)
    return accelerometer


SWAY_LEVELS = SmootherSettings(
    rounding_step=0.0,
    sway_scales=(0.7, 1.0, 1.4, 2.0, 2.8),
    sway_log_prior=(0.0,) * 5,
)


def test_the_rests_choose_the_hands_sway() -> None:
    """A hand that sways 0.5 mm and one that sways 4 mm: the rests tell them apart, and the
    swaying hand's displacement is given the wider σ."""
    t = np.arange(0.0, 6.0, 1 / 60)
    start_window, end_start = int(np.searchsorted(t, 2.5)), int(np.searchsorted(t, 4.0))
    moves = {
        sway: smooth_move(
            t,
            np.zeros((t.shape[0], 3)),
            _pushed(t, sway),
            quat.IDENTITY,
            start_window,
            end_start,
            SWAY_LEVELS,
        )
        for sway in (0.0005, 0.004)
    }
    steady, swaying = moves[0.0005], moves[0.004]
    assert steady.sway_scale == 0.7
    assert swaying.sway_scale >= 2.0
    assert np.trace(swaying.displacement_covariance) > 2.0 * np.trace(
        steady.displacement_covariance
    )
    np.testing.assert_allclose(steady.displacement, [0.3, 0.0, 0.0], atol=2e-3)
    # One level only: that level, whatever the rests say.
    fixed = smooth_move(
        t,
        np.zeros((t.shape[0], 3)),
        _pushed(t, 0.004),
        quat.IDENTITY,
        start_window,
        end_start,
        SmootherSettings(rounding_step=0.0),
    )
    assert fixed.sway_scale == 1.0
    assert np.trace(fixed.displacement_covariance) < np.trace(swaying.displacement_covariance)


def test_a_gap_in_the_move_widens_its_sigma_and_leaves_its_estimate() -> None:
    t = np.arange(0.0, 6.0, 1 / 60)
    keep = (t < 3.0) | (t > 3.2)  # a dropped burst of 0.2 s in the move
    t = t[keep]
    start_window, end_start = int(np.searchsorted(t, 2.5)), int(np.searchsorted(t, 4.0))
    first, last = start_window - 1, end_start
    tau = t - t[0]
    settings = SmootherSettings(rounding_step=0.0, gap_jerk=1.0)
    # One gap of g s whose middle lies m s into a move of T s: j² g³ / 12 · (m (T − m) / T)².
    after = int(np.searchsorted(t, 3.2))
    g = float(t[after] - t[after - 1])
    middle = 0.5 * float(t[after] + t[after - 1]) - float(t[first])
    duration = float(t[last] - t[first])
    expected = g**3 / 12.0 * (middle * (duration - middle) / duration) ** 2
    np.testing.assert_allclose(gap_variance(tau, first, last, settings), expected, atol=1e-12)
    assert not np.any(gap_variance(tau, first, last, SmootherSettings(rounding_step=0.0)))
    uniform = np.arange(0.0, 6.0, 1 / 60)
    assert not np.any(gap_variance(uniform, first, last, settings))
    # Where the hand's acceleration bends across the gap (a = c τ² on x, a'' = 2c), the linear
    # bridge is a'' g³ / 12 off in velocity: its square is added on that axis alone.
    bending = np.zeros((t.shape[0], 3))
    bending[:, 0] = 3.0 * (tau - tau[after]) ** 2
    curved = replace(settings, gap_curvature=1.0, gap_reach=0.2)
    lever = (middle * (duration - middle) / duration) ** 2
    np.testing.assert_allclose(
        gap_variance(tau, first, last, curved, bending),
        expected + np.array([(6.0 * g**3 / 12.0) ** 2 * lever, 0.0, 0.0]),
        rtol=1e-9,
    )
    moves = [
        smooth_move(
            t,
            np.zeros((t.shape[0], 3)),
            _pushed(t, 0.001),
            quat.IDENTITY,
            start_window,
            end_start,
            replace(settings, gap_jerk=jerk),
        )
        for jerk in (0.0, 1.0)
    ]
    np.testing.assert_allclose(moves[1].displacement, moves[0].displacement, atol=1e-12)
    np.testing.assert_allclose(
        moves[1].displacement_covariance - moves[0].displacement_covariance,
        expected * np.eye(3),
        atol=1e-15,
    )


def test_an_uncalibrated_bias_under_a_turn_is_smoothed_again() -> None:
    """A phone whose accelerometer reads 0.5 m/s² off sideways (no calibration), turned 180°
    in place: the levelling takes the bias for a 3° tilt, the turn sets the two against each
    other, and the linear model alone leaves a downward drift of ~10 cm. Smoothed again about
    its first estimate, the move is the turn in place it was."""
    from phonepose.core import families
    from phonepose.replay import replay

    member = families.draw("tremor", 179)
    assert member.trajectory == "rotation_in_place"
    phone = replace(sim.PhoneErrors.ideal(), accelerometer_bias=(0.5, 0.0, 0.0))
    recording = families.simulate(member, phone=phone)
    (segment,) = replay(recording, trackers.default_name()).segments
    assert "unresolved" not in segment and segment["distance_m"] < 0.01
    # The same samples through the first pass alone: the drift is there.
    t = recording.samples.t
    start_window = int(np.searchsorted(t, segment["start_s"] + t[0]))
    end_start = int(np.searchsorted(t, segment["end_s"] + t[0]))
    settings = replace(trackers.ESKF_UNCALIBRATED, rounding_step=0.0)

    def smoothed(relinearise: bool) -> Array:
        return smooth_move(
            t,
            recording.samples.gyroscope,
            recording.samples.accelerometer,
            _level_from(recording.samples.accelerometer[:start_window]),
            start_window,
            end_start,
            replace(settings, relinearise=relinearise),
        ).displacement

    once, again = smoothed(False), smoothed(True)
    assert once[2] < -0.05  # 11 cm down
    assert abs(again[2]) < 0.01 and np.linalg.norm(again) < 0.03


def _level_from(accelerometer: Array) -> Array:
    """Device → world with the mean specific force up (heading as it comes)."""
    from phonepose.core.attitude import level

    return level(quat.IDENTITY, accelerometer.mean(axis=0))


def test_the_default_takes_the_phones_own_bias_only_without_a_calibration() -> None:
    bare = trackers.create(trackers.default_name())
    fitted = trackers.create(trackers.default_name(), bias=np.array([0.01, 0.0, 0.0]))
    assert isinstance(bare, StrapdownTracker) and isinstance(fitted, StrapdownTracker)
    assert bare.settings.smoother == trackers.ESKF_UNCALIBRATED
    assert fitted.settings.smoother == trackers.ESKF_SMOOTHER
    assert bare.settings.smoother.accelerometer_bias_sigma > 10 * (
        fitted.settings.smoother.accelerometer_bias_sigma
    )


def test_a_four_pose_fit_takes_priors_as_wide_as_what_it_leaves() -> None:
    """The four-pose fit trusts each pose to be exact and leaves tenths of m/s² and percents of
    gain: the default takes it with wide priors and an uncalibrated phone's bounds, live and
    in a replay alike; a six-face fit keeps the calibrated ones."""
    from phonepose.core.bounds import BoundSettings
    from phonepose.tracking import TrialSpec, TrialTracking

    gain, bias = np.diag([1.02, 0.97, 1.0]), np.array([0.2, -0.1, 0.05])
    default = trackers.default_name()
    four = trackers.create(default, gain=gain, bias=bias, calibration_method="four-pose")
    six = trackers.create(default, gain=gain, bias=bias, calibration_method="six-face")
    assert isinstance(four, StrapdownTracker) and isinstance(six, StrapdownTracker)
    assert four.settings.smoother == trackers.ESKF_FOUR_POSE
    assert four.settings.bounds == BoundSettings()
    assert six.settings.smoother == trackers.ESKF_SMOOTHER
    assert six.settings.bounds == BoundSettings().calibrated()
    np.testing.assert_array_equal(four.settings.gain, gain)  # the fit is still applied
    spec = TrialSpec(
        trial_id="t",
        phone_id="p",
        tracker_name=default,
        gain=gain.tolist(),
        bias=bias.tolist(),
        calibration_method="four-pose",
    )
    live = TrialTracking(spec).tracker
    assert isinstance(live, StrapdownTracker)
    assert live.settings.smoother == four.settings.smoother
    assert live.settings.bounds == four.settings.bounds
