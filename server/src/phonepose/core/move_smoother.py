"""One move between two rests, smoothed with an error-state model of the IMU and the hand.

This is the fixed-interval (Rauch–Tung–Striebel) smoother of an error-state Kalman filter whose
states are constant over the move (attitude error at the start, initial velocity, accelerometer
bias and gain, gyroscope bias and 3 × 3 gyroscope matrix error) plus a velocity random walk and
the hand's sway in each rest. With constant parameters the smoother has a closed form: every
error is a linear function of the parameters and of the two Gaussian processes, so the
posterior mean of the whole error trajectory given the rests' observations is one small
Gaussian conditioning, evaluated for all samples at once (vectorised; no per-sample loop).

The span given covers a start window (the last seconds of the rest before the move), the move,
and an end window (the first seconds of the rest after it). Over the whole span the attitude is
propagated from the raw gyroscope, less a rest estimate of its bias, at the real sample times,
and the calibrated accelerometer is turned into the world frame with it, then integrated twice
(from zero velocity and position at the span's first sample). In the world frame (z up), with ε
the attitude error (estimated R̂ = (I − [ε×]) R):

    ε(t)   = ε₀ − ∫ R̂ (δb_g + E ω) dt            gyro bias residual δb_g, matrix error E
    δa(t)  = f̂(t) × ε(t) + R̂ (δb_a + diag(f_b) δk)  gravity and acceleration leaking through
                                                     the attitude error; accelerometer residuals
    p̂(t)   = p_true(t) − p_true(0) − v₀ t + ∫∫ δa + X(t)

where X = ∫ W and W is a velocity random walk (white acceleration error of density q: sensor
noise, and the browser's rounding, step/√12 per sample).

Observations: in a rest the phone is held, not still. Its true position is the rest's position
P plus the hand's sway S(t), a zero-mean stationary process (a few mm) whose spectrum is flat
over ``sway_band`` and empty outside it: over the seconds of a window the position stays put,
whatever the accelerometer's integral says. So at pins every ``pin_spacing`` s of each window,

    p̂(t_k) − mean_j p̂(t_j) = [S + p-error](t_k) − mean_j [S + p-error](t_j)

(the unknown P drops out). A velocity error drifts the integral away from the rest, a bias or a
tilt bends it, and the hand's sway cannot do either over seconds: this pins the velocity over
the whole rest, not only at its edges, and separates the slow random-walk error (integrated
rounding, above all) from the sway. The move's displacement is the posterior difference of the
two rest positions, P_end − P_start (the sway at the edge samples is averaged out), reached
along the smoothed path; its covariance is that of the displacement between the move's two
edge samples (the sway there included).

Units: s, m, m/s, m/s², rad, rad/s, Hz. Every prior is a setting with its unit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array

GRAVITY = 9.80665  # m/s²
UP = np.array([0.0, 0.0, 1.0])
ROUNDING_STEP = 0.1  # m/s², the browser's accelerometer rounding (BROWSER.md)
NEGLIGIBLE = 1e-3  # –, a sway level this much less probable than the best is not solved


@dataclass(frozen=True)
class SmootherSettings:
    tilt_sigma: float = 0.01  # rad, attitude error (x, y) at the start window, after levelling
    heading_sigma: float = 0.001  # rad, heading error at the start (the heading is the reference)
    initial_velocity_sigma: float = 0.01  # m/s, velocity at the start window's first sample
    accelerometer_bias_sigma: float = 0.02  # m/s², residual bias after calibration
    accelerometer_gain_sigma: float = 0.003  # –, residual gain error after calibration
    gyroscope_bias_sigma: float = 0.003  # rad/s, residual after the rests' estimate (hand sway)
    gyroscope_matrix_sigma: float = 0.006  # –, gyro scale and cross-axis error per entry
    noise_density: float = 0.0045  # m/s²/√Hz, white acceleration error besides the rounding
    # (sensor noise 0.0015–0.003, and what else the model leaves out)
    sway_sigma: float = 0.0013  # m, per axis, the hand's sway about a rest's position
    sway_band: tuple[float, float] = (0.1, 1.0)  # Hz, where the sway's (flat) spectrum lies
    pin_spacing: float = 0.1  # s, between the positions pinned in a rest window
    relinearise: bool = False  # smooth again about the first pass's estimate when it is large
    relinearise_bias: float = 0.1  # m/s², an accelerometer bias beyond this
    relinearise_tilt: float = 0.02  # rad, a start tilt beyond this
    # s, a longer move is not smoothed again: a hand's moves last seconds, and one of tens of
    # seconds is beyond the bounds' reach whatever a second pass finds (its cost, twice the
    # smoothing, went to moves nobody measures: BROAD's half-minute waves).
    relinearise_longest: float = 10.0
    gap_jerk: float = 0.0  # m/s^2.5, white jerk density of a hand's move, across a gap
    gap_factor: float = 2.0  # –, an interval this many times the median one is a gap
    # –, × the velocity error a linear bridge leaves across a gap where the hand's acceleration
    # bends: a'' g³/12, a'' the curvature of the world acceleration fitted within gap_reach s
    # on both sides (0: the jerk's term alone)
    gap_curvature: float = 0.0
    gap_reach: float = 0.2  # s
    sway_scales: tuple[float, ...] = (1.0,)  # × sway_sigma: the levels the rests choose from
    sway_log_prior: tuple[float, ...] = (0.0,)  # log prior weight of each level
    rounding_step: float = ROUNDING_STEP  # m/s², 0 for a recording that is not rounded


@dataclass(frozen=True)
class SmoothedMove:
    orientation: Array  # (n, 4) device → world, corrected, every sample of the span
    velocity: Array  # (n, 3) m/s, corrected, world
    position: Array  # (n, 3) m, corrected, relative to sample ``first``, world
    displacement: Array  # (3,) m, position[last] − position[first]: rest to rest
    displacement_covariance: Array  # (3, 3) m²
    sway_scale: float  # × sway_sigma, the level the rests chose
    sway_level: float  # × sway_sigma, the levels' RMS weighed by how probable each is


# One sway level's conditioning: sway and latent covariances at the pins, M⁻¹, M⁻¹h, the
# Woodbury core, and the rests' log-likelihood.
_Level = tuple[Array, Array, Array, Array, Array, float]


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
    steps = values[1:] + values[:-1]  # in place from here on: the bases are large
    steps *= 0.5
    steps *= dt
    out = np.empty(values.shape)
    out[0] = 0.0
    np.cumsum(steps, axis=0, out=out[1:])
    return out


def integrated_walk_covariance(a: Array, b: Array) -> Array:
    """Cov(X(a_i), X(b_j)), (len(a), len(b)), for X = ∫₀ W of a unit-density random walk W
    (E[W(s)W(t)] = min(s, t)), both from 0 (times ≥ 0)."""
    aa, bb = a[:, None], b[None, :]
    low, high = np.minimum(aa, bb), np.maximum(aa, bb)
    return np.asarray(0.5 * low * low * high - low**3 / 6.0)


def sway_covariance(lag: Array, sigma: float, band: tuple[float, float]) -> Array:
    """Covariance of a stationary process of std ``sigma`` whose spectrum is flat over ``band``
    (Hz) and zero elsewhere, at time differences ``lag`` (s)."""
    low, high = band
    x = np.abs(lag)
    safe = np.where(x > 0.0, x, 1.0)
    ratio = (np.sin(2.0 * np.pi * high * safe) - np.sin(2.0 * np.pi * low * safe)) / (
        2.0 * np.pi * (high - low) * safe
    )
    return np.asarray(sigma**2 * np.where(x > 0.0, ratio, 1.0))


def gap_variance(
    tau: Array,
    first: int,
    last: int,
    settings: SmootherSettings,
    acceleration: Array | None = None,
) -> Array:
    """Variance per axis (m², (3,)) the gaps in the move (dropped bursts) add to its
    displacement.

    Across a gap the integration takes the acceleration as linear and the hand's is not: a
    velocity step of variance gap_jerk² · g³ / 12 (white jerk, bridged over g s), and, where
    the acceleration (world, (n, 3)) bends with curvature a'' near the gap, one of
    (gap_curvature · a'' g³ / 12)² more: a second-long push at 5 m/s² that loses a quarter of
    a second is 0.2 m/s off after it, a slow move losing the same a few mm/s. With the
    velocity pinned at both rests, a step at t within a move of T s shifts the displacement
    by up to step · t (T − t) / T: that is what is added, without moving the estimate."""
    steps = np.diff(tau[first : last + 1])
    out = np.zeros(3)
    if steps.size == 0 or (settings.gap_jerk <= 0.0 and settings.gap_curvature <= 0.0):
        return out
    wide = np.flatnonzero(steps > settings.gap_factor * float(np.median(steps)))
    duration = float(tau[last] - tau[first])
    for k in wide:
        start, stop = float(tau[first + k]), float(tau[first + k + 1])
        g = stop - start
        middle = 0.5 * (start + stop) - float(tau[first])
        lever = middle * (duration - middle) / duration
        step = np.full(3, settings.gap_jerk**2 * g**3 / 12.0)
        if settings.gap_curvature > 0.0 and acceleration is not None:
            reach = settings.gap_reach
            near = np.flatnonzero((tau >= start - reach) & (tau <= stop + reach))
            if near.size >= 4:
                centre = 0.5 * (start + stop)
                bend = 2.0 * np.polyfit(tau[near] - centre, acceleration[near], 2)[0]
                step = step + (settings.gap_curvature * bend * g**3 / 12.0) ** 2
        out += step * lever**2
    return out


def _pins(tau: Array, start: int, stop: int, spacing: float) -> Array:
    """Indices of samples about ``spacing`` s apart over [start, stop), both ends included."""
    count = max(2, round(float(tau[stop - 1] - tau[start]) / spacing) + 1)
    return np.unique(np.round(np.linspace(start, stop - 1, count)).astype(np.int64))


def _contrasts(size: int) -> Array:
    """Each pin less the mean of its window's pins, the last dropped: (size − 1, size)."""
    return (np.eye(size) - 1.0 / size)[: size - 1]


def smooth_move(
    t: Array,
    gyroscope: Array,
    accelerometer: Array,
    start_orientation: Array,
    start_window: int,
    end_start: int,
    settings: SmootherSettings,
) -> SmoothedMove:
    """Smooth one move (arguments as :func:`_smooth_once`).

    The model is linear in its errors. When the first pass finds an accelerometer bias or a
    tilt beyond ``relinearise_bias`` / ``relinearise_tilt`` (an uncalibrated phone's: the
    levelling took a bias of tenths of m/s² for a tilt of degrees, and a turn sets the two
    against each other, second order, downward), the samples are corrected by what it found
    and smoothed again about that estimate, its prior still centred on no error (moves of up to
    ``relinearise_longest`` s)."""
    move, theta = _smooth_once(
        t, gyroscope, accelerometer, start_orientation, start_window, end_start, settings, None
    )
    s = settings
    duration = float(t[end_start] - t[start_window - 1])
    if not (
        s.relinearise
        and duration <= s.relinearise_longest
        and (
            float(np.max(np.abs(theta[15:18]))) > s.relinearise_bias
            or float(np.max(np.abs(theta[:2]))) > s.relinearise_tilt
        )
    ):
        return move
    matrix = theta[6:15].reshape(3, 3)
    gyroscope = gyroscope - theta[3:6] - gyroscope @ matrix.T
    accelerometer = accelerometer - theta[15:18] - accelerometer * theta[18:21]
    start_orientation = quat.normalize(
        quat.multiply(quat.from_rotation_vector(theta[:3]), start_orientation)
    )
    mean = -theta
    mean[21:] = 0.0  # the velocity at the start is integrated from zero again: not a residual
    again, _ = _smooth_once(
        t, gyroscope, accelerometer, start_orientation, start_window, end_start, settings, mean
    )
    return again


def _smooth_once(
    t: Array,
    gyroscope: Array,
    accelerometer: Array,
    start_orientation: Array,
    start_window: int,
    end_start: int,
    settings: SmootherSettings,
    prior_mean: Array | None,
) -> tuple[SmoothedMove, Array]:
    """Smooth one move once, about ``prior_mean`` of the parameters (None: zero); the move
    and the most probable sway level's posterior mean of the parameters.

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
    # White acceleration error: the setting's, and the rounding's step/√12 per sample.
    dt_mean = float(tau[-1]) / max(n - 1, 1)
    q_walk = s.noise_density**2 + s.rounding_step**2 / 12.0 * dt_mean  # m²/s³

    # Pins of both windows; y = their contrasts within each window, per axis.
    start_pins = _pins(tau, 0, start_window, s.pin_spacing)
    end_pins = _pins(tau, end_start, n, s.pin_spacing)
    pins = np.concatenate([start_pins, end_pins])
    k_s, k_e = start_pins.shape[0], end_pins.shape[0]
    contrasts = np.zeros((k_s + k_e - 2, k_s + k_e))
    contrasts[: k_s - 1, :k_s] = _contrasts(k_s)
    contrasts[k_s - 1 :, k_s:] = _contrasts(k_e)
    tp = tau[pins]
    xx = integrated_walk_covariance(tp, tp)
    walk = q_walk * xx
    window = np.concatenate([np.zeros(k_s, dtype=bool), np.ones(k_e, dtype=bool)])
    same = window[:, None] == window[None, :]
    m = contrasts.shape[0]
    h = np.einsum("fk,kip->fip", contrasts, p_basis[pins]).reshape(3 * m, -1)
    y = (contrasts @ position[pins]).reshape(-1)
    centre = np.zeros(h.shape[1]) if prior_mean is None else prior_mean
    y = y - h @ centre  # the observations less what the prior's mean explains
    lag = tp[:, None] - tp[None, :]
    unit_sway = np.where(same, sway_covariance(lag, 1.0, s.sway_band), 0.0)

    def condition(sway_sigma: float) -> _Level:
        """What conditioning on the rests needs for a sway of ``sway_sigma``, and the rests'
        log-likelihood under it (less a constant)."""
        sway = sway_sigma**2 * unit_sway
        latent = walk + sway  # (K, K) covariance of X + S at the pins, per axis
        # The innovation covariance h P hᵀ + M ⊗ I₃ (M: the contrasts' walk and sway, the
        # same for each axis) is solved through M⁻¹ and a p × p system (Woodbury).
        noise = contrasts @ latent @ contrasts.T
        m_inverse = np.linalg.inv(noise) if m else np.zeros((0, 0))
        scaled = np.einsum("fg,gir->fir", m_inverse, h.reshape(m, 3, -1)).reshape(h.shape)
        core = np.diag(1.0 / prior) + h.T @ scaled
        if not m:
            return sway, latent, m_inverse, scaled, core, 0.0
        scaled_y = np.einsum("fg,gi->fi", m_inverse, y.reshape(m, 3)).reshape(-1)
        quadratic = y @ scaled_y - (scaled.T @ y) @ np.linalg.solve(core, scaled.T @ y)
        log_det = (
            3.0 * np.linalg.slogdet(noise)[1]
            + np.linalg.slogdet(core)[1]
            + float(np.sum(np.log(prior)))
        )
        return sway, latent, m_inverse, scaled, core, -0.5 * float(quadratic + log_det)

    mean_weights = np.concatenate([np.full(k_s, -1.0 / k_s), np.full(k_e, 1.0 / k_e)])
    edge = np.zeros(k_s + k_e)
    edge[k_s - 1], edge[k_s] = 1.0, -1.0  # pins[k_s − 1] = first, pins[k_s] = last
    delta_c = np.einsum("k,kip->ip", mean_weights, p_basis[pins])  # (3, p)
    cross_theta = (delta_c * prior) @ h.T  # (3, 3m)

    def posterior(level: _Level) -> tuple[Array, Array, Array, Array]:
        """Given the rests, under one sway level: the parameters' mean, the weights carried
        back onto the pins, the displacement and its covariance."""
        sway, latent, m_inverse, scaled, core, _ = level

        def noise_solve(b: Array) -> Array:
            shaped = b.reshape(m, 3, -1)
            return np.asarray(np.einsum("fg,gir->fir", m_inverse, shaped).reshape(b.shape))

        def solve(b: Array) -> Array:
            """(h P hᵀ + M ⊗ I₃)⁻¹ b for b of 3m rows."""
            return noise_solve(b) - scaled @ np.linalg.solve(core, scaled.T @ b)

        weights = solve(y[:, None])[:, 0]
        theta = centre + prior * (h.T @ weights)  # posterior mean of the parameters
        toward = (weights.reshape(m, 3).T @ contrasts).T  # (K, 3)
        # The rests' positions: the pins corrected, less the sway estimated there (X̂ + Ŝ at
        # the pins is Cov(X + S) · toward).
        rests = position[pins] - p_basis[pins] @ theta - latent @ toward
        displacement = rests[k_s:].mean(axis=0) - rests[:k_s].mean(axis=0)
        # Covariance of (displacement − the true one between the two edge samples). The
        # estimate is Lᵀy with L the weights of g = mean_end(X + S + p-error) − mean_start(…);
        # the edge displacement's error is g less the sway's deviation at the two edges.
        cross_g = cross_theta + np.kron(mean_weights @ latent @ contrasts.T, np.eye(3))
        truth_weights = mean_weights @ latent + edge @ sway  # latent cross with g + edge sway
        cross_truth = cross_theta + np.kron(truth_weights @ contrasts.T, np.eye(3))
        variance_truth = float(
            mean_weights @ latent @ mean_weights
            + 2.0 * edge @ sway @ mean_weights
            + edge @ sway @ edge
        )
        gain_g = solve(cross_g.T)  # (3m, 3)
        covariance = (
            (delta_c * prior) @ delta_c.T
            + variance_truth * np.eye(3)
            - cross_truth @ gain_g
            - gain_g.T @ cross_truth.T
            + cross_g @ gain_g
        )
        covariance = 0.5 * (covariance + covariance.T)
        return theta, toward, displacement, covariance

    # The hand's sway is the rests' own: each level allowed is weighed by its prior and by how
    # well it explains the two windows. The displacement and its covariance are the levels'
    # mixture; the path is the most probable level's.
    levels = [condition(s.sway_sigma * scale) for scale in s.sway_scales]
    scores = np.array([level[5] for level in levels]) + np.asarray(s.sway_log_prior)
    chances = np.exp(scores - scores.max())
    chosen = int(np.argmax(chances))
    # Levels a thousand times less probable than the best are left out (not solved).
    kept = [k for k in range(len(levels)) if chances[k] >= NEGLIGIBLE]
    weights_kept = chances[kept] / chances[kept].sum()
    solved = {k: posterior(levels[k]) for k in kept}
    theta, toward = solved[chosen][0], solved[chosen][1]
    displacement = np.sum([c * solved[k][2] for c, k in zip(weights_kept, kept, strict=True)], 0)
    covariance = np.sum(
        [
            c * (solved[k][3] + np.outer(solved[k][2] - displacement, solved[k][2] - displacement))
            for c, k in zip(weights_kept, kept, strict=True)
        ],
        axis=0,
    )
    covariance = covariance + np.diag(gap_variance(tau, first, last, s, acceleration))
    level_rms = float(np.sqrt(weights_kept @ np.asarray(s.sway_scales)[kept] ** 2))

    # Posterior means of W and X at every sample. With c_k the weights carried back onto the
    # pins, Ŵ(τ) = q Σ_k c_k Cov(W(τ), X(t_k)), whose rate q Σ_k c_k (t_k − τ)₊ is linear
    # between samples: integrated like the velocity, in O(n).
    suffix = np.zeros((pins.shape[0] + 1, 3))
    suffix_t = np.zeros((pins.shape[0] + 1, 3))
    suffix[:-1] = np.cumsum(toward[::-1], axis=0)[::-1]
    suffix_t[:-1] = np.cumsum((toward * tp[:, None])[::-1], axis=0)[::-1]
    later = np.searchsorted(tp, tau, side="right")  # the pins with t_k > τ
    rate = q_walk * (suffix_t[later] - tau[:, None] * suffix[later])
    walk_velocity = _cumulative(t, rate)
    velocity = velocity - (v_basis @ theta + walk_velocity)
    corrected = position - (p_basis @ theta + _cumulative(t, walk_velocity))

    # Reach the end rest's position along the smoothed path: the difference from its edge
    # sample (the sway estimated there) spread linearly over the move.
    duration = float(tau[last] - tau[first])
    ramp = np.clip((tau - tau[first]) / duration, 0.0, 1.0)[:, None]
    gap = (corrected[last] - corrected[first]) - displacement
    position = corrected - corrected[first] - ramp * gap
    inside = (tau > tau[first]) & (tau < tau[last])
    velocity[inside] -= gap / duration
    epsilon = attitude @ theta[:15]
    orientation = quat.normalize(quat.multiply(quat.from_rotation_vector(epsilon), q))

    move = SmoothedMove(
        orientation=orientation,
        velocity=velocity,
        position=position,
        displacement=position[last] - position[first],
        displacement_covariance=covariance,
        sway_scale=s.sway_scales[chosen],
        sway_level=level_rms,
    )
    return move, theta
