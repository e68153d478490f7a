"""The error-state move smoother's pieces: exact on ideal data, and its closed forms."""

from __future__ import annotations

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core import simulate as sim
from phonepose.core.move_smoother import (
    SmootherSettings,
    _mean_integral_min,
    _mean_min,
    chain,
    rounding_bias_sigma,
    smooth_move,
)
from phonepose.core.rest import _rolling_max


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
    a = rng.uniform(0, 5, 40)
    b = np.sort(rng.uniform(0, 5, 25))
    np.testing.assert_allclose(_mean_min(a, b), np.minimum(a[:, None], b).mean(axis=1))
    aa, bb = a[:, None], b[None, :]
    brute = np.where(bb <= aa, bb * aa - 0.5 * bb * bb, 0.5 * aa * aa).mean(axis=1)
    np.testing.assert_allclose(_mean_integral_min(a, b), brute)
    values = rng.normal(size=300)
    t = np.cumsum(rng.uniform(0.01, 0.03, 300))
    starts = np.searchsorted(t, t - 0.4, side="right")
    expected = np.array([values[s : k + 1].max() for k, s in enumerate(starts)])
    np.testing.assert_array_equal(_rolling_max(values, starts), expected)


def test_rounding_bias_vanishes_with_dither() -> None:
    small, large = rounding_bias_sigma(np.array([0.0, 0.05]), 0.1)
    assert 0.02 < small < 0.03  # undithered: the first harmonic of a sawtooth, /√2
    assert large < 0.002
    assert rounding_bias_sigma(np.array([0.0]), 0.0)[0] == 0.0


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
