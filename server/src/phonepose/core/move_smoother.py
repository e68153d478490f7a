"""One move between two rests, smoothed with an error-state model of the IMU and the hand.

This is the fixed-interval (Rauch–Tung–Striebel) smoother of an error-state Kalman filter whose
states are constant over the move (attitude error at the start, initial velocity, accelerometer
bias and gain, gyroscope bias and 3 × 3 gyroscope matrix error) plus a velocity random walk.
With constant parameters the smoother has a closed form: every error is a linear function of
the parameters, so the posterior mean of the whole error trajectory given the rests'
observations is one small Gaussian conditioning, evaluated for all samples at once (vectorised;
no per-sample matrix loop).

The span given covers a start window (the last seconds of the rest before the move), the move,
and an end window (the first seconds of the rest after it). Over the whole span the attitude is
propagated from the raw gyroscope, less a rest estimate of its bias, at the real sample times,
and the calibrated accelerometer is turned into the world frame with it. Then, in the world
frame (z up), with ε the attitude error (estimated R̂ = (I − [ε×]) R):

    ε(t)   = ε₀ − ∫ R̂ (δb_g + E ω) dt            gyro bias residual δb_g, matrix error E
    δa(t)  = f̂(t) × ε(t) + R̂ (δb_a + diag(f_b) δk)  gravity and acceleration leaking through
                                                     the attitude error; accelerometer residuals
    v̂(t)   = v_true(t) − v₀ + ∫ (δa + n) dt          n white: noise, rounding (density q)

Gyro errors over a turn make a tilt that changes during the move, following the rotation
(the semicircle's 180° turn), which a constant-tilt model cannot remove; here it is the
∫ R̂ E ω term, and the end rest's gravity direction observes it.

Observations (window means, so that hand sway averages out):
- the mean world acceleration over each window is zero (a rest), up to the hand's sway and the
  browser's rounding bias, whose size follows from the samples' spread (a quantiser dithered by
  noise of σ leaves a bias of about (Δ/π)·exp(−2π²σ²/Δ²));
- the mean velocity over each window is zero, up to the hand's sway.

Units: s, m, m/s, m/s², rad, rad/s. Every prior is a setting with its unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array

GRAVITY = 9.80665  # m/s²
UP = np.array([0.0, 0.0, 1.0])
ROUNDING_STEP = 0.1  # m/s², the browser's accelerometer rounding (BROWSER.md)


@dataclass(frozen=True)
class SmootherSettings:
    tilt_sigma: float = 0.01  # rad, attitude error (x, y) at the start window, after levelling
    heading_sigma: float = 0.001  # rad, heading error at the start (the heading is the reference)
    initial_velocity_sigma: float = 0.01  # m/s, velocity at the start window's first sample
    accelerometer_bias_sigma: float = 0.02  # m/s², residual bias after calibration
    accelerometer_gain_sigma: float = 0.003  # –, residual gain error after calibration
    gyroscope_bias_sigma: float = 0.003  # rad/s, residual after the rests' estimate (hand sway)
    gyroscope_matrix_sigma: float = 0.006  # –, gyro scale and cross-axis error per entry
    noise_density: float = 0.0045  # m/s²/√Hz, white acceleration error: noise (0.0015–0.003)
    # and undithered rounding (0.1/√12 m/s² per sample at 60 Hz: 0.0037)
    rest_acceleration_sigma: float = 0.01  # m/s², hand sway in a window's mean acceleration
    rest_velocity_sigma: float = 0.003  # m/s, hand sway in a window's mean velocity
    pieces: int = 1  # parts of each rest window whose mean acceleration is observed
    rounding_step: float = ROUNDING_STEP  # m/s², 0 for a recording that is not rounded


@dataclass(frozen=True)
class SmoothedMove:
    orientation: Array  # (n, 4) device → world, corrected, every sample of the span
    velocity: Array  # (n, 3) m/s, corrected, world
    position: Array  # (n, 3) m, corrected, relative to sample ``first``, world
    displacement: Array  # (3,) m, position[last] − position[first]
    displacement_covariance: Array  # (3, 3) m²


def chain(q0: Array, steps: Array) -> Array:
    """q0 ⊗ steps[0] ⊗ … ⊗ steps[k−1] for k = 0 … len(steps): a prefix product by doubling."""
    prefix = np.concatenate([q0[None, :], steps])
    shift = 1
    n = prefix.shape[0]
    while shift < n:
        prefix[shift:] = quat.multiply(prefix[:-shift], prefix[shift:])
        shift *= 2
    return quat.normalize(prefix)


def _cumulative(t: Array, values: Array) -> Array:
    """∫ values dt from t[0] along axis 0 (trapezoids), first entry zero."""
    dt = np.diff(t).reshape((-1,) + (1,) * (values.ndim - 1))
    steps = 0.5 * (values[1:] + values[:-1]) * dt
    return np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(steps, axis=0)])


def rounding_bias_sigma(spread: Array, step: float) -> Array:
    """RMS bias of a rounding quantiser of ``step`` dithered by noise of std ``spread``."""
    if step <= 0.0:
        return np.zeros_like(spread)
    amplitude = step / np.pi * np.exp(-2.0 * np.pi**2 * (spread / step) ** 2)
    return np.asarray(amplitude / np.sqrt(2.0))


def _mean_min(a: Array, b: Array) -> Array:
    """mean over b of min(a_i, b_j), for every a_i (b sorted ascending)."""
    below = np.searchsorted(b, a, side="right")  # how many b_j ≤ a_i
    sums = np.concatenate([[0.0], np.cumsum(b)])
    return np.asarray((sums[below] + a * (b.shape[0] - below)) / b.shape[0])


def _mean_integral_min(a: Array, b: Array) -> Array:
    """mean over b of ∫₀^{a_i} min(u, b_j) du, for every a_i (b sorted ascending):
    b_j·a_i − b_j²/2 where b_j ≤ a_i, else a_i²/2."""
    below = np.searchsorted(b, a, side="right")
    sums = np.concatenate([[0.0], np.cumsum(b)])
    squares = np.concatenate([[0.0], np.cumsum(b * b)])
    above = b.shape[0] - below
    return np.asarray((a * sums[below] - 0.5 * squares[below] + 0.5 * above * a * a) / b.shape[0])


def smooth_move(
    t: Array,
    gyroscope: Array,
    accelerometer: Array,
    start_orientation: Array,
    start_window: int,
    end_start: int,
    settings: SmootherSettings,
) -> SmoothedMove:
    """Smooth one move.

    ``t`` (n,) s; ``gyroscope`` (n, 3) rad/s, device frame, less the rest estimate of its bias;
    ``accelerometer`` (n, 3) m/s², calibrated, device frame; ``start_orientation`` device →
    world at t[0], levelled. Samples [0, start_window) are the start rest's window, the move
    runs from sample ``start_window − 1`` to sample ``end_start``, and samples
    [end_start, n) are the end rest's window.
    """
    s = settings
    n = t.shape[0]
    first, last = start_window - 1, end_start
    tau = t - t[0]
    rates = 0.5 * (gyroscope[1:] + gyroscope[:-1])
    q = chain(start_orientation, quat.from_rotation_vector(rates * np.diff(t)[:, None]))
    rotation = quat.to_matrix(q)
    force = np.einsum("nij,nj->ni", rotation, accelerometer)
    acceleration = force - GRAVITY * UP
    velocity = _cumulative(t, acceleration)
    position = _cumulative(t, velocity)

    # Attitude error bases (n, 3, 15): ε₀, δb_g, E (row i, column j).
    eye = np.broadcast_to(np.eye(3), (n, 3, 3))
    bias_basis = -_cumulative(t, rotation)
    matrix_basis = -_cumulative(t, rotation[:, :, :, None] * gyroscope[:, None, None, :])
    attitude = np.concatenate([eye, bias_basis, matrix_basis.reshape(n, 3, 9)], axis=2)
    leak = np.cross(force[:, :, None], attitude, axis=1)
    gain = rotation * accelerometer[:, None, :]
    zeros = np.zeros((n, 3, 3))
    a_basis = np.concatenate([leak, rotation, gain, zeros], axis=2)  # + v₀ (no acceleration)
    v_basis = _cumulative(t, a_basis)
    v_basis[:, :, -3:] = -eye
    p_basis = _cumulative(t, v_basis)
    sigmas = np.concatenate(
        [
            [s.tilt_sigma, s.tilt_sigma, s.heading_sigma],
            np.full(3, s.gyroscope_bias_sigma),
            np.full(9, s.gyroscope_matrix_sigma),
            np.full(3, s.accelerometer_bias_sigma),
            np.full(3, s.accelerometer_gain_sigma),
            np.full(3, s.initial_velocity_sigma),
        ]
    )
    prior = sigmas**2  # diagonal

    start, end = slice(0, start_window), slice(end_start, n)
    # Acceleration observations: the mean over each of ``pieces`` parts of each window (the
    # tilt at several times of a rest: the gyro bias in between); velocity: each window's mean.
    pieces = [
        piece
        for window in (start, end)
        for piece in np.array_split(np.arange(window.start, window.stop), s.pieces)
        if piece.size
    ]
    m_a = 3 * len(pieces)
    h = np.concatenate(
        [a_basis[piece].mean(axis=0) for piece in pieces]
        + [v_basis[start].mean(axis=0), v_basis[end].mean(axis=0)]
    )  # (m_a + 6, p)
    y = np.concatenate(
        [acceleration[piece].mean(axis=0) for piece in pieces]
        + [velocity[start].mean(axis=0), velocity[end].mean(axis=0)]
    )
    q_walk = s.noise_density**2  # m²/s³
    tau_s, tau_e = tau[start], tau[end]
    m = m_a + 6
    noise = np.zeros((m, m))
    for index, piece in enumerate(pieces):
        spread = accelerometer[piece].std(axis=0)
        device = rounding_bias_sigma(spread, s.rounding_step) ** 2 + spread**2 / piece.size
        mean_rotation = rotation[piece].mean(axis=0)
        block = slice(3 * index, 3 * index + 3)
        noise[block, block] = mean_rotation @ np.diag(
            device
        ) @ mean_rotation.T + s.rest_acceleration_sigma**2 * np.eye(3)
    walk = np.array(
        [
            [_mean_min(tau_s, tau_s).mean(), _mean_min(tau_s, tau_e).mean()],
            [_mean_min(tau_e, tau_s).mean(), _mean_min(tau_e, tau_e).mean()],
        ]
    )
    noise[m_a:, m_a:] += np.kron(q_walk * walk + s.rest_velocity_sigma**2 * np.eye(2), np.eye(3))
    innovation = (h * prior) @ h.T + noise
    weights = np.linalg.solve(innovation, y)
    theta = prior * (h.T @ weights)  # posterior mean of the parameters

    # Random-walk cross-covariances with the two velocity observations (per axis, scalar).
    walk_v = q_walk * np.stack([_mean_min(tau, tau_s), _mean_min(tau, tau_e)], axis=1)
    walk_p = q_walk * np.stack([_mean_integral_min(tau, tau_s), _mean_integral_min(tau, tau_e)], 1)
    w_v = weights[m_a:].reshape(2, 3)
    velocity_error = v_basis @ theta + walk_v @ w_v
    position_error = p_basis @ theta + walk_p @ w_v
    velocity = velocity - velocity_error
    position = position - position_error
    position = position - position[first]
    epsilon = attitude @ theta[:15]
    orientation = quat.normalize(quat.multiply(quat.from_rotation_vector(epsilon), q))

    # Covariance of the displacement error e_p(last) − e_p(first).
    delta_c = p_basis[last] - p_basis[first]  # (3, p)
    length = tau[last] - tau[first]
    prior_cov = (delta_c * prior) @ delta_c.T + q_walk * (
        tau[first] * length**2 + length**3 / 3.0
    ) * np.eye(3)
    cross = (delta_c * prior) @ h.T  # (3, m)
    walk_cross = walk_p[last] - walk_p[first]  # (2,)
    cross[:, m_a:] += np.kron(walk_cross, np.eye(3))
    covariance = prior_cov - cross @ np.linalg.solve(innovation, cross.T)
    covariance = 0.5 * (covariance + covariance.T)
    return SmoothedMove(
        orientation=orientation,
        velocity=velocity,
        position=position,
        displacement=position[last] - position[first],
        displacement_covariance=covariance,
    )
