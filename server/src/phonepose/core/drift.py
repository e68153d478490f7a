"""Removing velocity drift from one move between two rests, with an honest uncertainty.

A move starts at the last sample of a rest (velocity ≈ 0) and ends at the first sample of the
next rest (velocity ≈ 0 again). Integrating the world acceleration over it leaves an end velocity
that is not zero: the accumulated error. Two corrections are offered:

``linear``: the velocity error is taken to grow linearly in time and is removed as a ramp
(x-io Technologies' Gait-Tracking: "linear velocity drift" between stationary periods).

``map``: a Gaussian model of where the error comes from, conditioned on what the rests tell,
gives the posterior mean of the velocity and position errors at every sample (a fixed-interval
smoother for a linear model with constant parameters), and the covariance of the displacement.
The world acceleration error during the move is

    a_err(t) = e_c                                  constant, world (offset left by the rest)
             + (R(t) − R(0)) e_d                    device-frame accelerometer bias, rotating
             + g · φ(t) · (c_y, −c_x, 0)            tilt that grows with the rotation φ(t) (rad)
             + g · (t − t0) · (r_y, −r_x, 0)        tilt that grows with time (gyro bias)
             + white noise of spectral density q    a velocity random walk

plus an unknown initial velocity v0 (a hand-held rest is not zero velocity). The observations:
the velocity at the end of the move is zero (up to the hand's sway), and the change of the
world-frame acceleration offset between the two rests equals a_err at the end of the move.
Every prior sigma is a setting with its unit. Frames: world, z up; SI units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phonepose.core.quaternion import Array

GRAVITY = 9.80665  # m/s²


@dataclass(frozen=True)
class DriftSettings:
    initial_velocity_sigma: float = 0.005  # m/s, hand sway at the start of a move
    end_velocity_sigma: float = 0.005  # m/s, hand sway at the end of a move
    constant_error_sigma: float = 0.01  # m/s², world offset left after the rest's estimate
    device_bias_sigma: float = 0.05  # m/s², accelerometer bias not removed by calibration
    rotation_tilt_sigma: float = 0.005  # rad of tilt per rad of rotation (gyro cross-axis)
    time_tilt_sigma: float = 0.002  # rad/s of tilt drift (residual gyro bias)
    noise_density: float = 0.02  # m/s²/√Hz: noise, browser rounding and attitude error,
    # set so the 1σ covers the simulated errors (see the benchmark's coverage figures)
    offset_change_sigma: float = 0.01  # m/s², noise of the change of offsets between rests
    use_offset_change: bool = True  # condition on the change of the world offset


@dataclass(frozen=True)
class MoveSolution:
    velocity: Array  # (n, 3) m/s, corrected, world
    position: Array  # (n, 3) m, corrected, relative to the move's first sample, world
    displacement_covariance: Array  # (3, 3) m², of position[-1]


def _cumulative_trapezoid(t: Array, values: Array) -> Array:
    """∫ values dt from t[0], same shape as values (first entry zero), along axis 0."""
    dt = np.diff(t)
    shape = (-1,) + (1,) * (values.ndim - 1)
    steps = 0.5 * (values[1:] + values[:-1]) * dt.reshape(shape)
    return np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(steps, axis=0)])


def integrate(t: Array, acceleration_world: Array) -> tuple[Array, Array]:
    """Velocity and position from rest at t[0]: trapezoids over the real timestamps."""
    velocity = _cumulative_trapezoid(t, acceleration_world)
    position = _cumulative_trapezoid(t, velocity)
    return velocity, position


def linear_dedrift(t: Array, acceleration_world: Array) -> MoveSolution:
    """x-io-style: integrate, then subtract the velocity error as a ramp to zero at the end."""
    velocity, _ = integrate(t, acceleration_world)
    span = t[-1] - t[0]
    fraction = (t - t[0]) / span if span > 0 else np.zeros_like(t)
    velocity = velocity - fraction[:, None] * velocity[-1]
    position = _cumulative_trapezoid(t, velocity)
    return MoveSolution(velocity, position, np.full((3, 3), np.nan))


def _error_bases(
    t: Array, rotation_world: Array, angular_speed: Array, s: DriftSettings
) -> tuple[Array, Array, Array]:
    """Acceleration error bases A (n, 3, p), with their integrals B and the prior sigmas (p,)."""
    n = t.shape[0]
    tau = t - t[0]
    columns: list[Array] = []
    sigmas: list[float] = []
    unit = np.eye(3)
    for axis in range(3):  # e_c
        columns.append(np.tile(unit[axis], (n, 1)))
        sigmas.append(s.constant_error_sigma)
    delta_r = rotation_world - rotation_world[0]
    for axis in range(3):  # e_d
        columns.append(delta_r[:, :, axis])
        sigmas.append(s.device_bias_sigma)
    rotated = _cumulative_trapezoid(t, angular_speed)  # φ(t), rad
    for shape, sigma in ((rotated, s.rotation_tilt_sigma), (tau, s.time_tilt_sigma)):
        # A tilt δθ about world x or y leaks gravity g · (δθ × z) = g · (δθ_y, −δθ_x, 0).
        columns.append(GRAVITY * shape[:, None] * np.array([0.0, -1.0, 0.0]))
        columns.append(GRAVITY * shape[:, None] * np.array([1.0, 0.0, 0.0]))
        sigmas += [sigma, sigma]
    a = np.stack(columns, axis=-1)
    return a, _cumulative_trapezoid(t, a), np.array(sigmas)


def map_dedrift(
    t: Array,
    acceleration_world: Array,
    rotation_world: Array,
    angular_speed: Array,
    offset_change: Array | None,
    settings: DriftSettings,
) -> MoveSolution:
    """The posterior-mean correction of one move, and the covariance of its displacement.

    ``rotation_world``: (n, 3, 3) device → world matrices; ``angular_speed``: (n,) rad/s;
    ``offset_change``: (3,) m/s², world offset at the end rest minus at the start rest, or None.
    """
    s = settings
    velocity, position = integrate(t, acceleration_world)
    tau = t - t[0]
    duration = float(tau[-1])
    a, b, sigmas = _error_bases(t, rotation_world, angular_speed, s)
    # The initial velocity: no acceleration, a constant velocity error.
    n = a.shape[0]
    a = np.concatenate([a, np.zeros((n, 3, 3))], axis=-1)
    b = np.concatenate([b, np.broadcast_to(np.eye(3), (n, 3, 3))], axis=-1)
    sigmas = np.concatenate([sigmas, np.full(3, s.initial_velocity_sigma)])
    c = _cumulative_trapezoid(t, b)
    prior = np.diag(sigmas**2)
    q = s.noise_density**2  # m²/s³, velocity random-walk diffusion

    # Observations y = H θ + (random walk) + noise.
    b_end, a_end, c_end = b[-1], a[-1], c[-1]
    use_offset = s.use_offset_change and offset_change is not None
    h = np.vstack([b_end, a_end]) if use_offset else b_end
    walk = np.zeros((h.shape[0], h.shape[0]))
    walk[:3, :3] = q * duration * np.eye(3)
    noise = np.zeros_like(walk)
    noise[:3, :3] = s.end_velocity_sigma**2 * np.eye(3)
    if use_offset:
        noise[3:, 3:] = s.offset_change_sigma**2 * np.eye(3)
    innovation_covariance = h @ prior @ h.T + walk + noise
    y = velocity[-1]
    if use_offset:
        assert offset_change is not None
        y = np.concatenate([y, offset_change])
    weights = np.linalg.solve(innovation_covariance, y)  # S⁻¹ y

    # Cross-covariances of the velocity and position errors at every t with y.
    cross_v = np.einsum("nip,pq,jq->nij", b, prior, h)
    cross_p = np.einsum("nip,pq,jq->nij", c, prior, h)
    cross_v[:, :, :3] += q * tau[:, None, None] * np.eye(3)
    cross_p[:, :, :3] += q * 0.5 * tau[:, None, None] ** 2 * np.eye(3)
    velocity = velocity - cross_v @ weights
    position = position - cross_p @ weights

    end_cross = cross_p[-1]
    variance = c_end @ prior @ c_end.T + q * duration**3 / 3.0 * np.eye(3)
    covariance = variance - end_cross @ np.linalg.solve(innovation_covariance, end_cross.T)
    covariance = 0.5 * (covariance + covariance.T)
    return MoveSolution(velocity, position, covariance)
