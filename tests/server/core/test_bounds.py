"""The default tracker on motion it cannot follow: bounded, honest, and it says so.

Each test is a small case of a family of ``core.families`` (the benchmark runs them at scale):
free waving with no rest, short hand-held rests, a move too long to measure, a fast turn.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import vqf

from phonepose import bench
from phonepose.bench_lever_arm import truth_end
from phonepose.core import bounds, families
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.bounds import BoundSettings
from phonepose.core.simulate_lever_arm import simulate_family
from phonepose.core.trackers import create, default_name
from phonepose.core.trackers.base import run
from phonepose.replay import replay

DEFAULT = default_name()
SETTINGS = BoundSettings()


def _truth(recording: sim.Recording) -> np.ndarray:
    return bench.truth_in_start_frame(recording.truth)


def test_a_30_s_free_wave_stays_bounded_and_says_it_is_held() -> None:
    variation = sim.Variation(rest_before=1.0, rest_after=1.0, wave_duration=30.0)
    recording = sim.simulate("free_wave", seed=3, variation=variation)
    tracker = create(DEFAULT)
    notes = []
    for start in range(0, len(recording.samples), 6):  # as the live server feeds it
        update = tracker.track(recording.samples.slice(start, start + 6))
        if tracker.revision_due:
            tracker.revise()
        notes.append(update.note)
    assert "position held: no rest for" in " ".join(n for n in notes if n)
    result = replay(recording, DEFAULT)
    positions = result.trajectory.position
    # A hand's reach, not kilometres; and never worse than a tracker that stayed put.
    assert float(np.max(np.linalg.norm(positions, axis=1))) <= SETTINGS.reach
    truth = _truth(recording)
    error = np.sqrt(np.mean(np.sum((positions - truth) ** 2, axis=1)))
    still = np.sqrt(np.mean(np.sum(truth**2, axis=1)))
    assert error <= still + 0.005
    # The move the wave made has no reading, and says why.
    assert result.segments and all("unresolved" in s for s in result.segments)
    assert (
        "without a rest" in result.segments[0]["unresolved"]
        or "uncertain" in (result.segments[0]["unresolved"])
    )


def test_without_any_rest_the_position_is_held_at_the_start() -> None:
    variation = sim.Variation(rest_before=0.0, rest_after=0.0, wave_duration=15.0)
    recording = sim.simulate("free_wave", seed=5, variation=variation)
    tracker = create(DEFAULT)
    update = tracker.update(recording.samples.slice(0, 120))
    assert update.note is not None and update.note.startswith("position held: no rest yet")
    assert np.all(update.poses.position == 0.0)


@pytest.mark.parametrize("where", ["start", "between", "end"])
def test_a_half_second_rest_is_found(where: str) -> None:
    rests = {"rest_before": 2.0, "rest_between": 2.0, "rest_after": 2.0}
    rests[{"start": "rest_before", "between": "rest_between", "end": "rest_after"}[where]] = 0.5
    misses = 0
    for seed in range(4):
        recording = sim.simulate("l_shape", seed=seed, variation=sim.Variation(**rests))
        result = replay(recording, DEFAULT)
        # Both legs are measured, so every rest, the short one included, was found.
        measured = [s for s in result.segments if "unresolved" not in s]
        misses += len(measured) != 2
    assert misses == 0


def test_a_measurement_between_rests_it_cannot_tell_is_refused_with_a_sentence() -> None:
    # 35 s of waving between two rests: longer than a move the sensors can measure.
    variation = sim.Variation(rest_before=2.0, rest_after=2.0, wave_duration=35.0)
    recording = sim.simulate("free_wave", seed=1, variation=variation)
    result = replay(recording, DEFAULT)
    assert len(result.segments) == 1
    segment = result.segments[0]
    assert segment["unresolved"].startswith("the move lasted 35 s without a rest")
    assert segment["distance_m"] == 0.0
    sigma = segment["displacement_sigma_m"]
    assert all(math.isfinite(v) and v == pytest.approx(SETTINGS.reach) for v in sigma)


def test_every_sigma_is_finite_and_positive_across_the_families() -> None:
    for family in families.FAMILIES:
        member = families.draw(family, seed=2)
        result = replay(families.simulate(member), DEFAULT)
        for segment in result.segments:
            assert all(math.isfinite(v) and v > 0 for v in segment["displacement_sigma_m"])
            assert math.isfinite(segment["distance_sigma_m"]) and segment["distance_sigma_m"] > 0


def _tilt_rms(estimate: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(quat.tilt_angle_between(quat.normalize(estimate), truth) ** 2)))


def test_tilt_on_a_fast_turn_is_within_1_1_of_vqf() -> None:
    live_ratio, stored_ratio = [], []
    for seed in range(3):
        recording = families.simulate(families.draw("fast", seed))
        samples, truth = recording.samples, recording.truth.orientation
        assert truth is not None
        period = float(np.median(np.diff(samples.t)))
        gyroscope = np.ascontiguousarray(samples.gyroscope)
        accelerometer = np.ascontiguousarray(samples.accelerometer)
        online = vqf.VQF(period).updateBatch(gyroscope, accelerometer)["quat6D"]
        offline = vqf.offlineVQF(gyroscope, accelerometer, None, period)["quat6D"]
        tracker = create(DEFAULT)
        live = [tracker.track(samples.slice(k, k + 6)).poses for k in range(0, len(samples), 6)]
        live_orientation = np.concatenate([p.orientation for p in live])
        stored = run(create(DEFAULT), samples).poses.orientation
        live_ratio.append(_tilt_rms(live_orientation, truth) / _tilt_rms(online, truth))
        stored_ratio.append(_tilt_rms(stored, truth) / _tilt_rms(offline, truth))
    assert float(np.mean(live_ratio)) <= 1.1
    assert float(np.mean(stored_ratio)) <= 1.1


def test_the_prior_keeps_what_the_sensors_know_and_holds_what_they_do_not() -> None:
    sure = bounds.bound_move(
        duration=3.0,
        covariance=np.eye(3) * 0.02**2,
        peak_speed=0.5,
        farthest=1.0,
        settings=SETTINGS,
    )
    assert sure.unresolved is None and np.all(sure.weight > 0.99)
    unsure = bounds.bound_move(
        duration=3.0,
        covariance=np.diag([1.0, 0.0, 0.1]),  # a degenerate axis counts as the larger one
        peak_speed=0.5,
        farthest=1.0,
        settings=SETTINGS,
    )
    assert unsure.unresolved is not None and "too uncertain" in unsure.unresolved
    assert np.all(unsure.weight == 0.0)
    assert np.allclose(np.sqrt(np.diag(unsure.covariance)), SETTINGS.reach)
    fast = bounds.bound_move(
        duration=1.0, covariance=np.eye(3) * 1e-4, peak_speed=9.0, farthest=1.0, settings=SETTINGS
    )
    assert fast.unresolved is not None and "beyond a hand" in fast.unresolved


def test_a_distance_that_went_nowhere_counts_the_error_across_it() -> None:
    covariance = np.diag([0.01**2, 0.01**2, 0.0])
    assert bounds.distance_sigma(np.zeros(3), covariance) == pytest.approx(0.01 * math.sqrt(2))
    # Far against σ: only the error along the move.
    assert bounds.distance_sigma(np.array([1.0, 0.0, 0.0]), covariance) == pytest.approx(
        0.01, rel=1e-3
    )


def test_a_turn_in_place_is_told_from_a_move_by_its_acceleration_and_its_distance() -> None:
    covariance = np.eye(3) * 0.03**2
    turn = {"turned": math.pi, "covariance": covariance, "settings": SETTINGS}
    assert bounds.turned_in_place(
        peak_acceleration=0.08, displacement=np.array([0.03, -0.02, 0.0]), **turn
    )
    # A move the sensors can tell from none (3.5 σ), or one that accelerated like a hand's move.
    assert not bounds.turned_in_place(
        peak_acceleration=0.08, displacement=np.array([0.105, 0.0, 0.0]), **turn
    )
    assert not bounds.turned_in_place(
        peak_acceleration=0.5, displacement=np.array([0.01, 0.0, 0.0]), **turn
    )
    # A move that hardly turned is a move, however small.
    assert not bounds.turned_in_place(
        turned=0.2,
        peak_acceleration=0.05,
        displacement=np.zeros(3),
        covariance=covariance,
        settings=SETTINGS,
    )
    assert not bounds.turned_in_place(
        peak_acceleration=0.05, displacement=np.zeros(3), **{**turn, "covariance": np.zeros((3, 3))}
    )


def test_a_phone_turned_in_place_stays_where_it_was_and_a_turning_move_is_measured() -> None:
    turned, moved = [], []
    for seed in range(1000, 1005):
        arm = np.asarray(sim.draw_lever_arm(seed))
        recording = simulate_family("rotation_in_place", seed=seed, lever_arm=arm)
        result = replay(recording, DEFAULT, lever_arm=arm)
        assert recording.truth.position is not None
        turned.append(
            float(np.linalg.norm(result.trajectory.position[-1] - truth_end(recording.truth)))
        )
        assert len(result.segments) == 1 and "unresolved" not in result.segments[0]
        # The 50 cm move that turns 90° on its way is measured, not held.
        recording = simulate_family("tape_turn", seed=seed, lever_arm=arm)
        result = replay(recording, DEFAULT, lever_arm=arm)
        moved.append(
            float(np.linalg.norm(result.trajectory.position[-1] - truth_end(recording.truth)))
        )
        assert result.segments[0]["distance_m"] > 0.4
    # Before the turn-in-place rule: 2.3 cm median (bench lever-arm); the hand's sway is left.
    assert float(np.median(turned)) < 0.01
    assert float(np.median(moved)) < 0.06
