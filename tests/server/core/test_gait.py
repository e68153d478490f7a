"""A foot's gait: its stance phases found as rests, a hand's motion left alone, a walk's loop
closed stride by stride (simulated walks only; no file outside the repository)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from phonepose.core import families
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.gait import GaitDetector, GaitSettings
from phonepose.core.orientation import sample_time_for
from phonepose.core.samples import Recording
from phonepose.core.trackers import create, default_name
from phonepose.core.trackers.base import Trajectory, TrajectoryBuilder, run
from phonepose.core.trackers.strapdown import StrapdownTracker

DEFAULT = default_name()
BROWSER = sim.Variation(drop_scale=0.0)  # 0.1 m/s² and 0.1 °/s rounding
UNROUNDED = sim.Variation(drop_scale=0.0, accelerometer_rounding=0.0, gyroscope_rounding_deg=0.0)


def _walk(seed: int, rate_hz: float = 60.0, variation: sim.Variation = BROWSER) -> Recording:
    return sim.simulate_walk(seed=seed, rate_hz=rate_hz, variation=variation)


def _track(recording: Recording, name: str = DEFAULT, *, gait: bool = True) -> Trajectory:
    tracker = create(name, sample_time=sample_time_for(recording.samples.t))
    if not gait:
        assert isinstance(tracker, StrapdownTracker)
        tracker = StrapdownTracker(
            replace(tracker.settings, gait=None), name=tracker.name, version=tracker.version
        )
    return run(tracker, recording.samples)


def _yaw_to_truth(recording: Recording, trajectory: Trajectory) -> np.ndarray:
    """The rotation about z from the tracker's world to the simulator's (both level)."""
    assert recording.truth.orientation is not None
    turn = quat.multiply(
        recording.truth.orientation[0], quat.conjugate(trajectory.poses.orientation[0])
    )
    yaw = 2.0 * np.arctan2(turn[3], turn[0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _closure_percent(recording: Recording, trajectory: Trajectory) -> float:
    end = trajectory.poses.position[-1] - trajectory.poses.position[0]
    length = float(recording.metadata["path_length_m"])  # type: ignore[arg-type]
    return float(np.linalg.norm(end)) / length * 100.0


def _stances(flags: np.ndarray) -> int:
    return int(np.count_nonzero(np.diff(flags.astype(np.int8)) == 1))


def test_simulated_walk_closes_its_loop_and_stands_still_at_each_stance() -> None:
    recording = _walk(3)
    truth = recording.truth.position
    assert truth is not None
    assert float(np.linalg.norm(truth[-1])) < 1e-9
    t = recording.samples.t
    stances = recording.metadata["stances"]
    assert len(stances) == int(recording.metadata["strides"]) - 1  # type: ignore[arg-type]
    for start, stop in stances:  # type: ignore[union-attr]
        inside = (t > start) & (t < stop)
        assert np.ptp(truth[inside], axis=0).max() < 1e-9
    # A foot's swing: several rad/s, a heel strike far beyond a hand's shake.
    rate = np.linalg.norm(recording.samples.gyroscope, axis=1)
    assert rate.max() > 4.0


@pytest.mark.parametrize(("rate_hz", "variation"), [(60.0, BROWSER), (100.0, UNROUNDED)])
def test_every_stance_of_a_walk_is_found(rate_hz: float, variation: sim.Variation) -> None:
    for seed in (1000, 1001):
        recording = _walk(seed, rate_hz, variation)
        s = recording.samples
        flags = GaitDetector().update(s.t, s.accelerometer, s.gyroscope)
        assert _stances(flags) == len(recording.metadata["stances"])  # type: ignore[arg-type]
        t = s.t
        for start, stop in recording.metadata["stances"]:  # type: ignore[union-attr]
            middle = int(np.searchsorted(t, 0.5 * (start + stop)))
            assert flags[middle]


def test_the_default_closes_a_walk_stride_by_stride() -> None:
    closures, without = [], []
    for seed in range(1000, 1004):
        recording = _walk(seed)
        trajectory = _track(recording)
        strides = int(recording.metadata["strides"])  # type: ignore[arg-type]
        assert len(trajectory.segments) == strides
        assert all(segment.unresolved is None for segment in trajectory.segments)
        closures.append(_closure_percent(recording, trajectory))
        # A hand's rests only: the walk is one move of tens of seconds, held.
        held = _track(recording, gait=False)
        without.append(len(held.segments))
    # Seeds 0–99 at 60 Hz with the browser's rounding: mean 2.2 %, max 6 %.
    assert float(np.median(closures)) < 3.5
    assert max(closures) < 8.0
    assert max(without) <= 1


def test_stride_sigmas_are_honest_on_a_few_walks() -> None:
    within_1 = within_2 = count = 0
    for seed in range(1000, 1004):
        for rate_hz, variation in ((60.0, BROWSER), (100.0, UNROUNDED)):
            recording = _walk(seed, rate_hz, variation)
            trajectory = _track(recording)
            truth = recording.truth.position
            assert truth is not None
            turn = _yaw_to_truth(recording, trajectory)
            for segment in trajectory.segments:
                error = turn @ segment.displacement - (
                    truth[segment.stop - 1] - truth[segment.start]
                )
                sigma = np.sqrt(np.diag(segment.displacement_sigma))
                assert np.all(np.isfinite(sigma)) and np.all(sigma > 0)
                within_1 += int(np.count_nonzero(np.abs(error) <= sigma))
                within_2 += int(np.count_nonzero(np.abs(error) <= 2 * sigma))
                count += 3
    # Seeds 0–99: 1σ 60–79 %, 2σ ≥ 91 % per axis; a looser band for ~130 strides.
    assert 0.5 <= within_1 / count <= 0.9
    assert within_2 / count >= 0.85


def test_two_strides_are_not_a_walk() -> None:
    # A stance is one of three linked by swings: cut a walk after its third swing began,
    # and the two stances before it stay moves (a hand's jolt between two pauses is not a gait).
    recording = _walk(1000, 100.0, UNROUNDED)
    s = recording.samples
    stances = recording.metadata["stances"]
    cut = int(np.searchsorted(s.t, stances[1][1] + 0.2))  # type: ignore[index]
    flags = GaitDetector().update(s.t[:cut], s.accelerometer[:cut], s.gyroscope[:cut])
    assert not flags.any()
    # With the third stance, all three are.
    cut = int(np.searchsorted(s.t, stances[2][1] + 0.2))  # type: ignore[index]
    flags = GaitDetector().update(s.t[:cut], s.accelerometer[:cut], s.gyroscope[:cut])
    assert _stances(flags) == 3


@pytest.mark.parametrize("family", families.FAMILIES)
def test_the_gait_detector_does_not_fire_on_a_hand(family: str) -> None:
    for seed in (1000, 1001, 1002):
        recording = families.simulate(families.draw(family, seed))
        s = recording.samples
        flags = GaitDetector().update(s.t, s.accelerometer, s.gyroscope)
        assert not flags.any()


@pytest.mark.parametrize("family", ["fast", "free_wave", "taps"])
def test_the_default_tracks_a_hand_as_without_the_gait(family: str) -> None:
    recording = families.simulate(families.draw(family, 1003))
    with_gait = _track(recording)
    without = _track(recording, gait=False)
    np.testing.assert_array_equal(with_gait.poses.position, without.poses.position)
    assert len(with_gait.segments) == len(without.segments)


def test_gait_flags_do_not_depend_on_how_samples_are_cut() -> None:
    recording = _walk(1002)
    s = recording.samples
    whole = GaitDetector().update(s.t, s.accelerometer, s.gyroscope).copy()
    assert whole.any()
    for chunk in (1, 5, 64):
        detector = GaitDetector()
        for start in range(0, len(s.t), chunk):
            part = slice(start, start + chunk)
            flags = detector.update(s.t[part], s.accelerometer[part], s.gyroscope[part])
        np.testing.assert_array_equal(flags, whole)


def test_a_walk_live_equals_its_replay() -> None:
    recording = _walk(1001)
    tracker_args = {"sample_time": sample_time_for(recording.samples.t)}
    whole = run(create(DEFAULT, **tracker_args), recording.samples)  # type: ignore[arg-type]
    live = run(create(DEFAULT, **tracker_args), recording.samples, chunk=3)  # type: ignore[arg-type]
    np.testing.assert_array_equal(live.poses.position, whole.poses.position)
    np.testing.assert_array_equal(live.poses.orientation, whole.poses.orientation)
    assert len(live.segments) == len(whole.segments)
    # Tracked first, revised later (as the live path does), batch by batch.
    tracking = create(DEFAULT, **tracker_args)  # type: ignore[arg-type]
    builder = TrajectoryBuilder()
    samples = recording.samples
    for start in range(0, len(samples), 4):
        builder.add(tracking.track(samples.slice(start, start + 4)))
        if tracking.revision_due and start % 12 == 0:
            builder.add(tracking.revise())
    if tracking.revision_due:
        builder.add(tracking.revise())
    builder.add(tracking.finish())
    revised = builder.build()
    np.testing.assert_array_equal(revised.poses.position, whole.poses.position)


def test_gait_settings_lookahead_covers_a_chain() -> None:
    settings = GaitSettings()
    # Three stances and two swings, each as long as allowed, decide the first one.
    span = 3 * settings.longest_stance + 2 * settings.longest_swing
    assert settings.lookahead >= span
    assert settings.history > settings.lookahead
