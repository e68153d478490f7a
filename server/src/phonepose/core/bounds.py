"""What a hand can do between two rests: the bound on a position the sensors cannot tell.

Dead reckoning from a phone's accelerometer is good for seconds after a rest and useless after
tens of seconds: an error of 0.01 m/s² left in the acceleration is 0.5 m after 10 s, 2 m
after 20 s. A rest pins the velocity; without one the integral runs away by kilometres. So the
default tracker treats every position between rests as an estimate with a prior: a hand moves
the phone within ``reach`` of where it last rested (a zero-mean Gaussian of σ ``reach`` per
axis), and the integrated displacement Δ with its covariance Σ is combined with that prior,

    Δ̂ = R² (R² + σ²)⁻¹ Δ,   σ̂² = R² σ² / (R² + σ²)   (per axis; the posterior of a
                                                      Gaussian prior and a Gaussian estimate)

so a move the sensors know well (σ of a few cm) would keep its displacement to within a few
tenths of a per cent, and one they cannot tell (σ of metres) is held at its rest, with σ̂
close to ``reach``: bounded, and honest about it. The prior decides which: a move it would
pull by more than ``1 − resolved_weight`` is unresolved, one it would pull less is kept as
the smoother solved it (the prior's pull would only bias a long, well-measured move).

- A solved move (between two confirmed rests) uses the smoother's own covariance. Horizontal
  errors are taken as isotropic (the heading's error turns them): both horizontal axes get the
  larger eigenvalue of the horizontal block. A move that lasted longer than ``longest_move``,
  went faster than ``fastest_hand`` or farther than ``farthest_move``, or whose posterior
  keeps less than ``resolved_weight`` of the estimate, is *unresolved*: it ends at the rest
  before it, keeps only the weighed dead reckoning below near that rest, has σ̂ = ``reach``,
  and gives no measurement (a sentence says why).
- A move still going on (live, or the open end of a recording) has no covariance yet: the
  dead-reckoning error grows as σ(τ) = ``drift_growth`` · τ², τ the time since the rest, plus
  what the heading's drift since the start and the tilt turned since the rest add, and after
  ``hold_after`` s without a rest the position is held.
- Before the first confirmed rest the velocity is unknown: the position is held at the start.

Every σ reported is at least ``sigma_floor``: finite and positive.
Units: m, s, m/s, m/s².
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from phonepose.core.quaternion import Array

HORIZONTAL = slice(0, 2)


@dataclass(frozen=True)
class BoundSettings:
    reach: float = 0.5  # m, prior σ per axis of a hand's displacement from its last rest
    drift_growth: float = 0.03  # m/s², σ(τ) = this · τ² for dead reckoning τ s after a rest
    hold_after: float = 8.0  # s without a rest after which a move's position is held
    longest_move: float = 30.0  # s, a longer move is unresolved
    fastest_hand: float = 4.0  # m/s, a solved speed beyond this is not a hand's
    farthest_move: float = 3.0  # m, a solved excursion beyond this from the rest: unresolved
    resolved_weight: float = 0.8  # –, a resolved move keeps at least this share (σ ≤ reach / 2)
    sigma_floor: float = 0.001  # m, the smallest σ reported on any axis
    heading_drift: float = 0.0087  # rad/s (0.5 °/s), a 6D filter's heading drift with no rest
    reckoning_turn_error: float = 0.1  # m / (rad · s²), dead reckoning per rad of tilt turned
    # The smoother's covariance is scaled by smoother_scale², and what its model leaves out,
    # which grows with how much the phone turned, is added: (tilt_turn_error · θ_tilt · T²)²
    # + (yaw_turn_error · θ_yaw · T)² per axis, θ the angle turned about horizontal and
    # vertical world axes (rad) over a move of T s. Fitted on seeds 0–99 of six families
    # (short rests, tremor, taps, rates, drops, fast) for 1σ 60–75 % and 2σ ≥ 90 % of every
    # family and trajectory; without it the figure-8's moves were 3σ off. The scale 0.84 (0.9
    # before the smoother weighed the sway and the gaps and took an uncalibrated phone's bias):
    # 1σ 64–76 %, 2σ 90–97 % per family on seeds 0–99. The yaw term 0.002 (was 0.0025): the
    # fast family's turns of 6 rad/s were covered 76 % within 1σ on seeds 0–399, 72 % now
    # (with the gaps' curvature term); the other families move by less than a point.
    smoother_scale: float = 0.84  # –
    tilt_turn_error: float = 0.003  # m / (rad · s²)
    yaw_turn_error: float = 0.002  # m / (rad · s)
    # With a fitted accelerometer calibration turning leaks this share of it: most of what
    # turning adds is the accelerometer's gain and cross-axis error, seen as gravity moves
    # across its axes (six-face fits on seeds 0–39: 80 % within 1σ with the full share, 74 %
    # with half).
    calibrated_turn_share: float = 0.5  # –
    # With a fitted calibration the smoother's own σ is that much nearer the errors (six-face
    # fits on seeds 0–99 of the accuracy moves, the sway and the gaps weighed as the smoother
    # does: 1σ 71.1 %, 2σ 94.0 %).
    calibrated_smoother_scale: float = 0.76  # –
    # A turn in place: a move that turned the phone by at least turn_minimum, whose velocity,
    # solved, never changed faster than turn_acceleration over turn_window s, and whose
    # displacement is within turn_farthest and a χ² of turn_chi_square (3 axes, 95 %) of none,
    # is the hand turning the phone where it was. Its displacement as solved (a few cm: what
    # the hand's sway in the two rests leaves of the velocity, times the move's seconds) is
    # the sensors' doubt, not a motion: the position is held, with σ = turn_sigma per axis,
    # what the hand's sway moved the phone between the two rests' edges (per-axis RMS
    # 1.7–2.0 mm over the 77 rotations in place of seeds 0–99 of five families).
    # On seeds 0–39 of the accuracy moves and the families every rotation in place stayed
    # under 0.10 m/s², 9 cm and 7.8; every other move that turned 45° or more reached
    # 0.5 m/s² and 50. A move of a few centimetres made while turning the phone in place is
    # taken for a turn.
    turn_minimum: float = 0.8  # rad (≈ 45°), turned about any axis during the move
    turn_acceleration: float = 0.15  # m/s², the largest solved velocity change rate
    turn_window: float = 0.5  # s, over which that rate is taken (a tremor cycle and more)
    turn_farthest: float = 0.1  # m, the largest solved displacement of a turn
    turn_sigma: float = 0.002  # m, per axis
    turn_chi_square: float = 7.81  # –, d Σ⁻¹ d of the solved displacement

    def calibrated(self) -> BoundSettings:
        """These settings for a tracker whose accelerometer is calibrated."""
        share = self.calibrated_turn_share
        return replace(
            self,
            smoother_scale=self.calibrated_smoother_scale,
            tilt_turn_error=self.tilt_turn_error * share,
            yaw_turn_error=self.yaw_turn_error * share,
        )


@dataclass(frozen=True)
class MoveBound:
    """How a solved move is bounded: the weight per world axis and the σ after it."""

    weight: Array  # (3,) –, 1: the smoother's displacement is kept; 0: unresolved, not kept
    covariance: Array  # (3, 3) m², of the bounded displacement
    unresolved: str | None  # why the move has no measurement, or None


def axis_sigmas(covariance: Array, floor: float) -> Array:
    """σ per world axis (m): horizontal isotropic (largest eigenvalue), vertical as it is.

    A covariance that is not finite counts as unknown (infinite σ)."""
    if not np.all(np.isfinite(covariance)):
        return np.full(3, np.inf)
    symmetric = 0.5 * (covariance + covariance.T)
    horizontal = float(np.max(np.linalg.eigvalsh(symmetric[HORIZONTAL, HORIZONTAL])))
    vertical = float(symmetric[2, 2])
    variances = np.array([horizontal, horizontal, vertical])
    return np.asarray(np.sqrt(np.maximum(variances, floor * floor)))


def prior_weight(sigma: Array | float, reach: float) -> Array:
    """R² / (R² + σ²): the share of an estimate of σ that a prior of σ ``reach`` keeps."""
    sigma = np.asarray(sigma, dtype=np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        weight = reach * reach / (reach * reach + sigma * sigma)
    return np.where(np.isfinite(sigma), weight, 0.0)


def dead_reckoning_weight(
    elapsed: Array,
    settings: BoundSettings,
    *,
    since_start: Array | None = None,
    distance: Array | None = None,
    tilt_turned: Array | None = None,
) -> Array:
    """The prior's weight on a position integrated ``elapsed`` s from a rest (0 after
    ``hold_after``). With ``since_start`` (s since the trial's first sample) and ``distance``
    (m, the integrated displacement's length), the heading's drift since the start frame was
    fixed turns that displacement by up to ``heading_drift`` · since_start rad, which counts
    too: a walk's dead reckoning a minute into a trial points anywhere."""
    variance = np.square(settings.drift_growth * np.square(elapsed))
    if since_start is not None and distance is not None:
        variance = variance + np.square(settings.heading_drift * since_start * distance)
    if tilt_turned is not None:
        # Turning leans the running filter's tilt and leaks gravity into the integral.
        variance = variance + np.square(
            settings.reckoning_turn_error * tilt_turned * np.square(elapsed)
        )
    weight = prior_weight(np.sqrt(variance), settings.reach)
    return np.where(elapsed <= settings.hold_after, weight, 0.0)


def turn_variance(
    duration: float, tilt_turned: float, yaw_turned: float, settings: BoundSettings
) -> float:
    """Variance per axis (m²) the smoother's model leaves out of a move that turned."""
    tilt = settings.tilt_turn_error * tilt_turned * duration * duration
    yaw = settings.yaw_turn_error * yaw_turned * duration
    return tilt * tilt + yaw * yaw


def bound_move(
    *,
    duration: float,
    covariance: Array,
    peak_speed: float,
    farthest: float,
    settings: BoundSettings,
) -> MoveBound:
    """The bound of one solved move (see the module's text)."""
    sigma = axis_sigmas(covariance, settings.sigma_floor)
    weight = prior_weight(sigma, settings.reach)
    reason = None
    if duration > settings.longest_move:
        reason = (
            f"the move lasted {duration:.0f} s without a rest: longer than "
            f"{settings.longest_move:.0f} s, the sensors cannot tell where it went"
        )
    elif not np.isfinite(peak_speed) or peak_speed > settings.fastest_hand:
        reason = f"the move's speed ({peak_speed:.1f} m/s) is beyond a hand's: not measured"
    elif not np.isfinite(farthest) or farthest > settings.farthest_move:
        reason = (
            f"the move went {farthest:.1f} m from its rest, farther than "
            f"{settings.farthest_move:.0f} m: not measured"
        )
    elif float(np.min(weight)) < settings.resolved_weight:
        reason = (
            f"the move is too uncertain to measure (±{float(np.max(sigma)):.2f} m after "
            f"{duration:.0f} s): hold the phone still more often"
        )
    if reason is not None:
        held = np.full(3, settings.reach)
        return MoveBound(np.zeros(3), np.diag(held * held), reason)
    # Resolved: the estimate as the smoother gave it (the prior only decides; pulling a 1 m
    # move of σ 5 cm toward the rest would bias it by 1 cm), every σ at least the floor.
    floored = 0.5 * (covariance + covariance.T)
    diagonal = np.diag_indices(3)
    floored[diagonal] = np.maximum(floored[diagonal], settings.sigma_floor**2)
    return MoveBound(np.ones(3), floored, None)


def turned_in_place(
    *,
    turned: float,
    peak_acceleration: float,
    displacement: Array,
    covariance: Array,
    settings: BoundSettings,
) -> bool:
    """Whether a solved move is a turn in place (see ``BoundSettings``): ``turned`` rad,
    ``peak_acceleration`` m/s² (the solved velocity's fastest change), the displacement (m) and
    its covariance (m²)."""
    if turned < settings.turn_minimum or not peak_acceleration <= settings.turn_acceleration:
        return False
    if not float(np.linalg.norm(displacement)) <= settings.turn_farthest:
        return False
    try:
        distance = float(displacement @ np.linalg.solve(covariance, displacement))
    except np.linalg.LinAlgError:
        return False
    return bool(np.isfinite(distance) and distance <= settings.turn_chi_square)


def held_note(elapsed: float, settings: BoundSettings, *, rested: bool) -> str | None:
    """The sentence for the position of a move in progress, or None while it is trusted."""
    if not rested:
        return "position held: no rest yet (hold the phone still for a moment)"
    if elapsed > settings.hold_after:
        return f"position held: no rest for {elapsed:.0f} s"
    if float(dead_reckoning_weight(np.array([elapsed]), settings)[0]) < settings.resolved_weight:
        return f"position uncertain: no rest for {elapsed:.0f} s"
    return None


def distance_sigma(displacement: Array, covariance: Array) -> float:
    """1σ (m) of the distance ‖Δ̂‖ of a displacement estimate of covariance Σ.

    Along the direction moved, σ² = uᵀΣu. An error across it lengthens the distance too, by
    about e²/2d when it is small against the distance d and by |e| when the distance is
    small against it, so its variance tr Σ − uᵀΣu counts with the weight σ⊥² / (σ⊥² + d²):
    a move that went nowhere gets √(tr Σ), the radius that holds the 2D error 63 % of the
    time (a distance can only err upward there: 1σ along one axis would hold it 39 %)."""
    distance = float(np.linalg.norm(displacement))
    direction = displacement / distance if distance > 0 else np.array([1.0, 0.0, 0.0])
    along = max(float(direction @ covariance @ direction), 0.0)
    across = max(float(np.trace(covariance)) - along, 0.0)
    weight = across / (across + distance * distance) if across > 0 else 0.0
    return float(np.sqrt(along + weight * across))
