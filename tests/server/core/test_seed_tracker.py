"""The thesis's tracker on cases small enough to compute by hand."""

from __future__ import annotations

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.samples import Samples
from phonepose.core.trackers import base, create
from phonepose.core.trackers.seed import GRAVITY, SeedSettings, SeedTracker


def _flat(n: int, dt: float, acceleration_x: list[float]) -> Samples:
    t = np.arange(n, dtype=np.float64) * dt
    accelerometer = np.zeros((n, 3))
    accelerometer[:, 2] = GRAVITY
    accelerometer[:, 0] = acceleration_x
    os_orientation = np.tile(quat.IDENTITY, (n, 1))
    return Samples.create(t, accelerometer, np.zeros((n, 3)), os_orientation)


def test_hand_computed_push() -> None:
    # dt = 0.1 s; a = 0, 1, 1, 0 m/s² along x. dv = a·dt = 0, 0.1, 0.1, 0 m/s (0.1 m/s is
    # 0.0102 g·s, above the 0.001 g·s dead-band). The 64-sample window sums them all:
    # v = 0, 0.1, 0.2, 0.2 m/s and p += v·dt: 0, 0.01, 0.03, 0.05 m.
    trajectory = base.run(SeedTracker(), _flat(4, 0.1, [0.0, 1.0, 1.0, 0.0]))
    np.testing.assert_allclose(trajectory.poses.velocity[:, 0], [0.0, 0.1, 0.2, 0.2], atol=1e-12)
    np.testing.assert_allclose(trajectory.poses.position[:, 0], [0.0, 0.01, 0.03, 0.05], atol=1e-12)
    np.testing.assert_allclose(trajectory.poses.position[:, 1:], 0.0, atol=1e-12)


def test_dead_band_is_in_g_seconds() -> None:
    # 0.5 m/s² for 0.01 s is 0.005 m/s = 0.00051 g·s: under the 0.001 g·s threshold, zeroed.
    trajectory = base.run(SeedTracker(), _flat(50, 0.01, [0.5] * 50))
    np.testing.assert_allclose(trajectory.poses.position, 0.0, atol=1e-15)
    # 1.5 m/s² for 0.01 s is 0.00153 g·s: kept.
    trajectory = base.run(SeedTracker(), _flat(50, 0.01, [1.5] * 50))
    assert trajectory.poses.position[-1, 0] > 0.01


def test_window_forgets_after_64_samples() -> None:
    # One push of 1 m/s² for samples 0–9, then nothing. The first sample has no dt (nothing
    # before it), so samples 1–9 each add 0.01 m/s. The velocity is the sum of the last 64 dv:
    # it holds 0.09 m/s until sample 64 and is back to zero once sample 9 has left (index 73).
    a = [1.0] * 10 + [0.0] * 100
    trajectory = base.run(SeedTracker(), _flat(110, 0.01, a))
    v = trajectory.poses.velocity[:, 0]
    np.testing.assert_allclose(v[9:65], 0.09, atol=1e-12)
    assert 0.0 < v[66] < 0.09
    np.testing.assert_allclose(v[73:], 0.0, atol=1e-12)
    # The position then stops: it moved 0.1 m/s for ~55 samples of 0.01 s.
    assert abs(trajectory.poses.position[-1, 0] - trajectory.poses.position[80, 0]) < 1e-12


def test_calibration_is_applied_as_gain_times_reading_minus_bias() -> None:
    # A reading of (0.2, 0, 2·g) with K = diag(1, 1, 0.5), i = (0.2, 0, 0) calibrates to (0, 0, g):
    # nothing moves.
    samples = _flat(20, 0.01, [0.2] * 20)
    accelerometer = samples.accelerometer.copy()
    accelerometer[:, 2] = 2 * GRAVITY
    samples = Samples.create(samples.t, accelerometer, samples.gyroscope, samples.os_orientation)
    settings = SeedSettings(gain=np.diag([1.0, 1.0, 0.5]), bias=np.array([0.2, 0.0, 0.0]))
    trajectory = base.run(SeedTracker(settings), samples)
    np.testing.assert_allclose(trajectory.poses.position, 0.0, atol=1e-12)


def test_orientation_rotates_the_push_into_the_world() -> None:
    # The phone is yawed 90° (device x points to world y): a push along device x moves world y.
    samples = _flat(4, 0.1, [0.0, 1.0, 1.0, 0.0])
    yawed = np.tile(quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.pi / 2), (4, 1))
    samples = Samples.create(samples.t, samples.accelerometer, samples.gyroscope, yawed)
    trajectory = base.run(create("seed"), samples)
    np.testing.assert_allclose(trajectory.poses.position[-1], [0.0, 0.05, 0.0], atol=1e-12)


def test_streaming_equals_batch() -> None:
    rng = np.random.default_rng(3)
    n = 500
    samples = _flat(n, 1 / 60, rng.normal(0.0, 1.0, n).tolist())
    whole = base.run(SeedTracker(), samples)
    chunked = base.run(SeedTracker(), samples, chunk=3)
    np.testing.assert_allclose(chunked.poses.position, whole.poses.position, atol=1e-12)
    np.testing.assert_allclose(chunked.poses.orientation, whole.poses.orientation, atol=1e-12)


def test_without_os_orientation_it_fuses_and_says_so() -> None:
    n = 120
    samples = _flat(n, 1 / 60, [0.0] * n)
    samples = Samples.create(samples.t, samples.accelerometer, samples.gyroscope)
    tracker = SeedTracker()
    trajectory = base.run(tracker, samples)
    assert tracker.orientation_source == "fusion"
    assert np.degrees(quat.tilt_angle_between(trajectory.poses.orientation[-1], quat.IDENTITY)) < 1
