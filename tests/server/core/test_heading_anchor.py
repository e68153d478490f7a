"""The phone OS's orientation as the heading anchor (``core.orientation``, the default tracker)."""

from __future__ import annotations

import numpy as np
import pytest

from phonepose import bench
from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.orientation import FusedOrientation, OrientationSettings, heading_text
from phonepose.core.samples import Recording, Samples, Truth
from phonepose.core.trackers import create, default_name
from phonepose.core.trackers.base import run
from phonepose.replay import replay

DEFAULT = default_name()
GRAVITY = 9.80665
UP = np.array([0.0, 0.0, 1.0])


def _waving(
    duration: float = 120.0,
    rate: float = 60.0,
    bias_deg_s: float = 0.6,
    seed: int = 0,
    lag: float = 0.05,
    bounce: float = 0.0,
) -> Recording:
    """A hand turning a phone for ``duration`` s with no rest: yaw swings of tens of degrees,
    tilt of ±20°, a constant gyro bias (mostly about the screen's axis), the accelerometer
    reading gravity and a walk's bounce (``bounce`` m/s² at 1.8 Hz); the OS orientation is
    the truth, absolute, ``lag`` s late and rounded the browser's way (0.1°)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, duration, 1.0 / rate) + rng.normal(0.0, 0.002, int(duration * rate))
    t = np.sort(t)

    def orientation(times: np.ndarray) -> np.ndarray:
        yaw = 0.8 * np.sin(2 * np.pi * 0.05 * times) + 0.5 * np.sin(2 * np.pi * 0.31 * times)
        pitch = 0.35 * np.sin(2 * np.pi * 0.23 * times + 1.0)
        roll = 0.3 * np.sin(2 * np.pi * 0.17 * times + 2.0)
        q = quat.multiply(
            quat.from_axis_angle(UP, yaw),
            quat.multiply(
                quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), pitch),
                quat.from_axis_angle(np.array([0.0, 1.0, 0.0]), roll),
            ),
        )
        return np.asarray(quat.canonical(q))

    q_true = orientation(t)
    # Body rates from the truth's derivative (central differences at ±1 ms).
    h = 1e-3
    step = quat.multiply(quat.conjugate(orientation(t - h)), orientation(t + h))
    rates = quat.to_rotation_vector(step) / (2 * h)
    bias = np.radians([0.1, -0.1, bias_deg_s])
    gyroscope = rates + bias + rng.normal(0.0, 0.003, rates.shape)
    step_phase = 2 * np.pi * 1.8 * t
    linear = bounce * np.column_stack(
        [np.sin(step_phase), 0.6 * np.cos(step_phase + 0.5), 1.3 * np.sin(step_phase)]
    )
    accelerometer = quat.rotate(quat.conjugate(q_true), GRAVITY * UP + linear)
    accelerometer = accelerometer + rng.normal(0.0, 0.02, accelerometer.shape)
    lagged = orientation(t - lag)
    # The browser reports angles to 0.1°: a rounding-sized error on each component.
    os_q = quat.normalize(lagged + rng.uniform(-4e-4, 4e-4, lagged.shape))
    samples = Samples.create(t, accelerometer, gyroscope, os_q)
    return Recording(
        samples=samples,
        truth=Truth(orientation=q_true),
        metadata={"q_reference": "absolute"},
    )


def _without_os(recording: Recording) -> Recording:
    s = recording.samples
    return Recording(
        samples=Samples.create(s.t, s.accelerometer, s.gyroscope),
        truth=recording.truth,
        metadata={},
    )


def _heading_error_deg(estimate: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """|yaw| of truth ⊗ estimate⁻¹ per sample (its twist about the vertical), degrees."""
    difference = quat.multiply(truth, quat.conjugate(estimate))
    yaw = 2.0 * np.arctan2(difference[:, 3], difference[:, 0])
    return np.asarray(np.abs(np.degrees(np.angle(np.exp(1j * yaw)))))


def test_an_absolute_os_orientation_holds_the_heading_where_the_gyro_drifts() -> None:
    recording = _waving()
    truth = recording.truth.orientation
    assert truth is not None
    anchored = create(DEFAULT).update(recording.samples).poses.orientation
    drifting = create(DEFAULT).update(_without_os(recording).samples).poses.orientation
    # Absolute: the tracker's world is the OS's (north = y), no offset to remove. The first
    # seconds converge from VQF's start (its magnetometer initialisation).
    late = recording.samples.t > 5.0
    assert float(np.max(_heading_error_deg(anchored, truth)[late])) < 3.0
    # Without it the 0.6 °/s bias about the screen axis turns the heading by tens of degrees.
    _, total_drifting, _ = bench.orientation_errors(drifting, truth)
    _, total_anchored, _ = bench.orientation_errors(anchored, truth)
    assert total_drifting > 10.0
    assert total_anchored < 3.0
    # The stored run (VQF offline, anchored the same way) keeps it too.
    stored = replay(recording, DEFAULT)
    assert stored.heading_source == "os"
    assert stored.heading == "heading: OS absolute (north)"
    _, total_stored, _ = bench.orientation_errors(stored.trajectory.orientation, truth)
    assert total_stored < 3.0
    assert replay(_without_os(recording), DEFAULT).heading.startswith("heading: gyroscope only")


def _tilts(recording: Recording) -> tuple[float, float]:
    """Tilt RMS (°) of the running estimate without and with the OS orientation."""
    truth = recording.truth.orientation
    assert truth is not None
    s = recording.samples
    plain = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer)
    anchored = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    assert anchored.anchored.all() and not plain.anchored.any()
    return (
        bench.orientation_errors(plain.orientation, truth)[0],
        bench.orientation_errors(anchored.orientation, truth)[0],
    )


def test_the_live_tilt_leans_on_the_os_where_the_accelerometer_misleads() -> None:
    # An uncalibrated gyro's bias of 4 °/s (a Nexus 5's, beyond what VQF estimates) and a
    # walk's bounce tilt VQF; a timely OS (its own bias calibrated away) does not lean.
    plain, anchored = _tilts(_waving(duration=60.0, lag=0.0, bias_deg_s=4.0, bounce=2.0))
    assert plain > 1.0
    assert anchored < 0.5 * plain


def test_a_late_os_costs_the_live_tilt_little_on_turns() -> None:
    # 50 ms late on turns of ~1 rad/s: the OS is degrees off; the low-pass that widens with
    # the rotation rate keeps the estimate within a degree of the gyro's and accelerometer's.
    plain, anchored = _tilts(_waving(duration=60.0, lag=0.05))
    assert anchored < plain + 1.0


def test_samples_without_os_orientation_are_tracked_as_before() -> None:
    recording = _without_os(_waving(duration=30.0))
    s = recording.samples
    settings = OrientationSettings(os_anchor=False)
    off = FusedOrientation(settings).update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    on = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    assert np.array_equal(off.orientation, on.orientation)
    assert np.array_equal(off.gyroscope_bias, on.gyroscope_bias)
    assert create(DEFAULT).heading_source == "gyroscope"


def test_an_os_orientation_that_starts_late_streams_as_it_replays() -> None:
    recording = _waving(duration=40.0, seed=3)
    s = recording.samples
    os_q = s.os_orientation.copy()
    os_q[: len(os_q) // 3] = np.nan  # the page had no orientation event for the first seconds
    samples = Samples.create(s.t, s.accelerometer, s.gyroscope, os_q)
    whole = run(create(DEFAULT), samples)
    live = run(create(DEFAULT), samples, chunk=7)
    assert np.array_equal(whole.poses.orientation, live.poses.orientation)
    assert np.array_equal(whole.poses.position, live.poses.position)
    # Before the first OS row, the running estimate is VQF 6D's, bit for bit.
    plain = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer)
    first = len(os_q) // 3
    block = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, os_q)
    assert np.array_equal(block.orientation[:first], plain.orientation[:first])
    assert not block.anchored[:first].any() and block.anchored[first:].all()


def test_live_batches_and_a_replay_anchor_alike_bit_for_bit() -> None:
    # A live batch (a few rows) runs the anchor on Python floats, a replay on numpy columns.
    s = _waving(duration=20.0, seed=5).samples
    whole = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    live = FusedOrientation()
    parts = [
        live.update(b.t, b.gyroscope, b.accelerometer, b.os_orientation)
        for b in (s.slice(k, k + 5) for k in range(0, len(s), 5))
    ]
    assert np.array_equal(whole.orientation, np.concatenate([p.orientation for p in parts]))
    assert np.array_equal(whole.gyroscope_bias, np.concatenate([p.gyroscope_bias for p in parts]))


@pytest.mark.parametrize(
    ("source", "reference", "expected"),
    [
        ("os", "absolute", "heading: OS absolute (north)"),
        ("os", "relative", "heading: OS relative (gyro-stable, its zero arbitrary)"),
        ("os", None, "heading: OS orientation (absolute or relative: not stated)"),
    ],
)
def test_the_heading_is_said_in_words(source: str, reference: str | None, expected: str) -> None:
    assert heading_text(source, reference) == expected
    assert "drifts" in heading_text("gyroscope", reference)


def _held(recording: Recording) -> Recording:
    """The same samples with each OS value held over two rows (a page that attaches the last
    orientation event to a motion sample that came before the next)."""
    s = recording.samples
    held = s.os_orientation.copy()
    held[1::2] = held[0:-1:2]
    return Recording(
        samples=Samples.create(s.t, s.accelerometer, s.gyroscope, held),
        truth=recording.truth,
        metadata=recording.metadata,
    )


@pytest.mark.parametrize("hold", [False, True])
def test_an_uncalibrated_gyro_s_bias_comes_from_the_os(hold: bool) -> None:
    # 4 °/s about the screen's axis, beyond VQF's own reach (it clips at 2 °/s); the OS 50 ms
    # late: the bias it shows is the gyro's within 0.2 °/s after half a minute (the mean's
    # error is the OS's lag error, a few degrees, over the time compared).
    recording = _waving(duration=60.0, bias_deg_s=4.0, seed=7)
    if hold:
        recording = _held(recording)
    s = recording.samples
    block = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    late = s.t > 30.0
    error = np.degrees(block.gyroscope_bias[late] - np.radians([0.1, -0.1, 4.0]))
    assert float(np.max(np.abs(error))) < 0.2
    # VQF alone keeps a bias it cannot reach: its tilt is worse than with the OS's.
    truth = recording.truth.orientation
    assert truth is not None
    alone = FusedOrientation(OrientationSettings(os_bias=False)).update(
        s.t, s.gyroscope, s.accelerometer, s.os_orientation
    )
    tilt_alone = bench.orientation_errors(alone.orientation, truth)[0]
    tilt_with = bench.orientation_errors(block.orientation, truth)[0]
    assert tilt_with < tilt_alone


def test_a_calibrated_gyro_keeps_vqf_s_own_bias_bit_for_bit() -> None:
    # 0.6 °/s is within VQF's reach: the OS's estimate gathers readings but never takes over.
    s = _waving(duration=40.0, seed=2).samples
    on = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    off = FusedOrientation(OrientationSettings(os_bias=False)).update(
        s.t, s.gyroscope, s.accelerometer, s.os_orientation
    )
    assert np.array_equal(on.orientation, off.orientation)
    assert np.array_equal(on.gyroscope_bias, off.gyroscope_bias)


def test_an_os_that_starts_wrong_does_not_set_the_bias() -> None:
    # The OS starts 15° off in tilt and converges within 0.8 s (Android's rotation vector
    # settles so; 0.33 rad/s, under the gate): those corrections are no gyro bias, and the
    # first second is skipped.
    recording = _waving(duration=60.0, bias_deg_s=4.0, seed=9)
    s = recording.samples
    fading = np.radians(15.0) * np.clip(1.0 - s.t / 0.8, 0.0, 1.0)
    start_error = quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), fading)
    os_q = quat.multiply(start_error, s.os_orientation)
    late = s.t > 30.0
    truth_bias = np.radians([0.1, -0.1, 4.0])

    def worst_error(settings: OrientationSettings) -> float:
        block = FusedOrientation(settings).update(s.t, s.gyroscope, s.accelerometer, os_q)
        return float(np.max(np.abs(np.degrees(block.gyroscope_bias[late] - truth_bias))))

    assert worst_error(OrientationSettings()) < 0.2
    # Without the skip the start's 15° count as a bias, about 0.5 °/s after half a minute.
    assert worst_error(OrientationSettings(os_bias_skip=0.0)) > 0.3


@pytest.mark.parametrize("chunk", [1, 5, 7, 64])
def test_the_os_bias_s_handover_streams_as_it_replays(chunk: int) -> None:
    # The handover splits VQF's batch at its row, and the estimate is a loop in row order: a
    # live stream of any batch size gives the replay's orientation and bias bit for bit.
    s = _waving(duration=12.0, bias_deg_s=4.0, seed=11).samples
    whole = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
    assert np.any(np.abs(whole.gyroscope_bias[-1]) > np.radians(3.0))  # it was handed over
    live = FusedOrientation()
    parts = [
        live.update(b.t, b.gyroscope, b.accelerometer, b.os_orientation)
        for b in (s.slice(k, k + chunk) for k in range(0, len(s), chunk))
    ]
    assert np.array_equal(whole.orientation, np.concatenate([p.orientation for p in parts]))
    assert np.array_equal(whole.gyroscope_bias, np.concatenate([p.gyroscope_bias for p in parts]))
    tracked = run(create(DEFAULT), s)
    streamed = run(create(DEFAULT), s, chunk=chunk)
    assert np.array_equal(tracked.poses.orientation, streamed.poses.orientation)
    assert np.array_equal(tracked.poses.position, streamed.poses.position)


def test_an_os_that_disagrees_with_the_gyro_gives_no_bias() -> None:
    # A shoe's OS lags its 10 rad/s swings: most windows disagree beyond the gate, and what
    # the gate keeps is no bias to trust. VQF keeps its own, bit for bit.
    for seed in (1000, 1001, 1003):
        s = sim.simulate_walk(seed=seed, rate_hz=60.0, variation=sim.Variation()).samples
        on = FusedOrientation().update(s.t, s.gyroscope, s.accelerometer, s.os_orientation)
        off = FusedOrientation(OrientationSettings(os_bias=False)).update(
            s.t, s.gyroscope, s.accelerometer, s.os_orientation
        )
        assert np.array_equal(on.gyroscope_bias, off.gyroscope_bias)
        # Without the agreement, the gate's leavings are handed over as a bias.
        loose = FusedOrientation(OrientationSettings(os_bias_agree=0.0)).update(
            s.t, s.gyroscope, s.accelerometer, s.os_orientation
        )
        if not np.array_equal(loose.gyroscope_bias, off.gyroscope_bias):
            break
    else:
        raise AssertionError("no simulated walk handed a bias over without the agreement")
