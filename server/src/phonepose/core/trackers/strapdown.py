"""Strapdown trackers that use rests: orientation, gravity out, integrate, correct each move.

Shared by the default ``smoother`` (VQF orientation, hand-robust rests, MAP drift removal with
uncertainty), ``smoother-os`` (the same with the OS orientation, to compare) and ``xio``
(x-io Fusion AHRS, x-io's acceleration-threshold stationary detection, linear velocity
de-drift, after github.com/xioTechnologies/Gait-Tracking).

The result is a function of the samples alone, not of how they were cut into blocks:
- rests are flagged by a detector whose flags depend only on the samples (``core.rest``);
- the world-frame acceleration offset of a rest is the mean of ``f_world − g z`` over its last
  ``offset_window`` seconds (start of the next move) or over its first still window (end of the
  previous move), samples that are fixed when the rest is found;
- a move runs from the last sample of a rest to the first sample of the next; when the next
  rest is found, the move is solved (``core.drift``) and a :class:`Correction` replaces every
  pose since the previous rest began. Live, positions in between are provisional: integrated
  with the last rest's offset, velocity from zero.

Frames: device frame in; world z up (the orientation's frame) out. SI units.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

from phonepose.core import orientation as orientation_filter
from phonepose.core import quaternion as quat
from phonepose.core.attitude import level, two_sided
from phonepose.core.bounds import (
    BoundSettings,
    bound_move,
    dead_reckoning_weight,
    held_note,
    turn_variance,
    turned_in_place,
)
from phonepose.core.drift import GRAVITY, DriftSettings, integrate, linear_dedrift, map_dedrift
from phonepose.core.gait import GaitDetector, GaitSettings
from phonepose.core.move_smoother import SmootherSettings, smooth_move
from phonepose.core.orientation import FusedOrientation, OrientationSettings
from phonepose.core.quaternion import Array
from phonepose.core.rest import RestDetector, RestIntervals, RestSettings
from phonepose.core.samples import Samples
from phonepose.core.trackers.base import Correction, Poses, Segment, Tracker, Update

UP = np.array([0.0, 0.0, 1.0])

# Flat indices of a 3 × 3 matrix: the diagonal, then (0,1) (1,2) (2,0), then (1,0) (2,1) (0,2).
_DIAGONAL = np.array([0, 4, 8])
_BELOW = np.array([1, 5, 6])
_ABOVE = np.array([3, 7, 2])
_SQUARES_A, _SQUARES_B = np.array([1, 0, 0]), np.array([2, 2, 1])  # yy+zz, xx+zz, xx+yy
_PAIR_A, _PAIR_B = np.array([0, 1, 0]), np.array([1, 2, 2])  # xy, yz, xz (u indices)
_PAIR_W = np.array([2, 0, 1])  # wz, wx, wy


def _matrices(q: Array) -> Array:
    """``quat.to_matrix`` of an (n, 4) stack: the same arithmetic in fewer array operations
    (a live batch is a handful of samples, where each operation's fixed cost dominates)."""
    q = q / np.sqrt(np.add.reduce(q * q, axis=-1))[:, None]
    w, u = q[:, :1], q[:, 1:]
    squares = u * u
    pairs = u[:, _PAIR_A] * u[:, _PAIR_B]
    wu = (w * u)[:, _PAIR_W]
    out = np.empty((q.shape[0], 9))
    out[:, _DIAGONAL] = 1 - 2 * (squares[:, _SQUARES_A] + squares[:, _SQUARES_B])
    out[:, _BELOW] = 2 * (pairs - wu)
    out[:, _ABOVE] = 2 * (pairs + wu)
    return out.reshape(-1, 3, 3)


def _turned(turn: Array, q: Array) -> Array:
    """``quat.multiply(turn, q)`` of one quaternion and an (n, 4) stack, the same arithmetic."""
    pw, px, py, pz = (float(v) for v in turn)
    qw, qx, qy, qz = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    out = np.empty(q.shape)
    out[:, 0] = pw * qw - px * qx - py * qy - pz * qz
    out[:, 1] = pw * qx + px * qw + py * qz - pz * qy
    out[:, 2] = pw * qy - px * qz + py * qw + pz * qx
    out[:, 3] = pw * qz + px * qy - py * qx + pz * qw
    return out


@dataclass
class _Tail:
    """What the provisional poses after the last accepted rest were computed from, and how far:
    the next batch continues them (the same sums in the same order) instead of starting over."""

    key: tuple[object, ...]
    done: int  # rows [.., done) are computed
    base: Array  # m, the held position they start from
    offset: Array  # m/s², the world offset taken out of the acceleration
    turn: Array | None  # running filter → held orientation; None while the rest lasts
    velocity: Array  # m/s, at row done − 1 (as integrated, before any bound)
    position: Array  # m, relative to base, at row done − 1 (as integrated)
    since: float = 0.0  # s, time of the rest's last sample: the bound's clock starts there
    turned: float = 0.0  # rad, turned about horizontal axes since then, at row done − 1


@dataclass(frozen=True)
class StrapdownSettings:
    gain: Array = field(default_factory=lambda: np.eye(3))  # accelerometer gain, (3, 3)
    bias: Array = field(default_factory=lambda: np.zeros(3))  # m/s², device frame
    orientation: Literal["vqf", "os", "imufusion"] = "vqf"
    correction: Literal["map", "linear", "error_state"] = "map"
    rest_detector: Literal["hand", "xio"] = "hand"
    rest: RestSettings = field(default_factory=RestSettings)
    drift: DriftSettings = field(default_factory=DriftSettings)
    smoother: SmootherSettings = field(default_factory=SmootherSettings)
    start_window: float = 2.3  # s of the rest before a move (error-state smoother)
    end_window: float = 1.5  # s of the rest after a move, awaited before it is solved
    # A slow push (minimum jerk) starts with an acceleration that grows smoothly, and the
    # rest detector's spread test calls its first tenths of a second still. The smoothed world
    # acceleration leaving the rest's own mean marks where the move really began (and ended).
    boundary_smoothing: float = 0.2  # s, centred moving average
    boundary_threshold: float = 0.1  # m/s², |smoothed acceleration − the rest's mean|
    boundary_search: float = 1.0  # s, how far into a rest its boundary may move
    boundary_onset: float = 2.0  # –, the rest after a move is moved only from this × threshold
    vqf: OrientationSettings = field(default_factory=OrientationSettings)
    offset_window: float = 1.0  # s of a rest's end used for the next move's offset
    edge_margin: float = 0.15  # s trimmed from each end of a rest (the hand leaving/arriving)
    velocity_gate: float = 0.06  # m/s; a candidate rest reached faster than this is a cruise
    acceleration_gate: float = 0.15  # m/s², same for its acceleration against the last rest
    long_rest: float = 1.5  # s; a candidate this long is a rest whatever the gates say
    end_rest: float | None = None  # s; so is one this long that the recording ends in
    minimum_move: float = 0.5  # s; a shorter stir between two rests moves nothing
    two_sided_attitude: bool = True  # re-integrate each move's attitude from both rests
    # x-io's detector: moving while |f_world − g z|, smoothed, > threshold, widened by a margin.
    # x-io's foot threshold is 3 m/s²; a hand's moves reach a few tenths of m/s² (0.2 broke a
    # rest after a move into pieces; tuned on seeds 0–29).
    xio_threshold: float = 0.3  # m/s²
    xio_margin: float = 0.2  # s
    xio_smoothing: float = 0.1  # s, trailing moving average (a tremor cycle)
    xio_minimum_rest: float = 0.5  # s, a shorter stationary period is ignored
    # Fusion's levelling gain: lower, it leaves the calibration's tilt in the rests (missed).
    xio_fusion_gain: float = 0.5  # –, x-io Gait-Tracking's setting
    # Fusion's acceleration rejection (°, 0: off) and its timeout (s); x-io's foot: 10° and 5 s.
    xio_acceleration_rejection: float = 0.0
    xio_rejection_timeout: float = 0.0
    gates: bool = True  # check candidate rests against the velocity since the last rest
    # m/s; a refused candidate the move smoothed between its two rests crosses slower than
    # this is a rest after all (error-state smoother only; None: never).
    split_speed: float | None = None
    # –, the gyro bias taken from the rests' mean rate is off by what the hand turned them:
    # its prior σ in the smoother grows to this × the rests' detrended angle RMS / their
    # seconds (0: the smoother's own fixed σ)
    gyro_sway_factor: float = 0.0
    # The stored run's tilt from VQF's offline estimate at finish (the heading kept).
    offline_tilt: bool = False
    # What a hand can do between rests (``core.bounds``); None: integrate without a bound.
    bounds: BoundSettings | None = None
    # A foot's stance phases as rests too (``core.gait``); None: a hand's rests only. A
    # stance is a rest whatever the gates say (the gait confirms it), is trimmed by
    # ``gait_edge_margin`` only, keeps its boundaries, and the stride after it is solved like
    # any move with the running filter's gyro bias (a stance is too short to measure one) and
    # a foot's speed bound (``gait_fastest``) instead of a hand's.
    gait: GaitSettings | None = None
    gait_edge_margin: float = 0.02  # s
    gait_fastest: float = 8.0  # m/s, a foot's swing reaches 2–3 × the walking speed
    gait_smoother: SmootherSettings | None = None  # for strides; None: ``smoother``
    # What a stride's smoother leaves out (the heel strike's jolt a browser samples at a few
    # points, its timing jitter): σ per axis (k · dt + c) · the stride's length, dt the median
    # sample interval, (k, c) horizontal then vertical. Fitted on simulated walks (seeds 0–99,
    # 60–200 Hz): 1σ 60–79 % and 2σ 91–96 % per axis and rate.
    gait_sampling_error: tuple[float, float] = (1.3, 2.4)  # 1/s
    gait_stride_error: tuple[float, float] = (0.0, 0.002)  # –


def rest_turning_sigma(
    t: Array,
    gyroscope: Array,
    bias: Array,
    rests: Sequence[slice],
    floor: float,
    factor: float,
) -> float:
    """The σ (rad/s) of a gyro bias taken as the rests' mean rate ``bias``.

    A hand turns the phone a little in a rest (tenths of a degree at 0.2–1 Hz), and the net
    angle it turned over the rests' seconds T is what their mean rate takes for a bias. Each
    rest's angle (the rate less ``bias``, integrated) less its straight line leaves the
    turning, of RMS θ (the largest axis): σ² = floor² + (factor · θ / T)²."""
    wander, seconds = [], 0.0
    for rest in rests:
        times = t[rest]
        if times.shape[0] < 3:
            continue
        rate = gyroscope[rest] - bias
        steps = 0.5 * (rate[1:] + rate[:-1]) * np.diff(times)[:, None]
        angle = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        since = times - times[0]
        slope, offset = np.polyfit(since, angle, 1)
        wander.append(angle - np.outer(since, slope) - offset)
        seconds += float(since[-1])
    if not wander or seconds <= 0.0:
        return floor
    turning = float(np.max(np.sqrt(np.mean(np.concatenate(wander) ** 2, axis=0))))
    return float(np.hypot(floor, factor * turning / seconds))


def _peak_rate(t: Array, velocity: Array, window: float) -> float:
    """The largest |v(t + window) − v(t)| / window over the samples (m/s², 0 when shorter)."""
    later = np.searchsorted(t, t + window, side="left")
    inside = later < t.shape[0]
    if not np.any(inside):
        return 0.0
    k = np.flatnonzero(inside)
    change = velocity[later[k]] - velocity[k]
    elapsed = (t[later[k]] - t[k])[:, None]
    return float(np.max(np.linalg.norm(change / elapsed, axis=1)))


class _Imufusion:
    """x-io Fusion AHRS, sample by sample with the real dt (it takes deg/s and g)."""

    def __init__(self, gain: float, rejection: float = 0.0, timeout: float = 0.0) -> None:
        import imufusion

        self._ahrs = imufusion.Ahrs()
        settings = imufusion.AhrsSettings(sample_rate=60.0, convention=imufusion.CONVENTION_NWU)
        settings.gain = gain
        # Accelerometer readings more than ``rejection`` ° from the filter's gravity are
        # ignored (0: never), for at most ``timeout`` s at a time.
        settings.acceleration_rejection = rejection
        settings.rejection_timeout = timeout
        self._ahrs.set_settings(settings)
        self._last_t: float | None = None

    def update(self, t: Array, gyroscope: Array, accelerometer: Array) -> Array:
        out = np.empty((t.shape[0], 4))
        gyroscope_deg = np.degrees(np.nan_to_num(gyroscope))
        accelerometer_g = accelerometer / GRAVITY
        for k in range(t.shape[0]):
            dt = 0.0 if self._last_t is None else float(t[k] - self._last_t)
            self._last_t = float(t[k])
            self._ahrs.set_sample_period(max(dt, 1e-4))
            self._ahrs.update_no_magnetometer(gyroscope_deg[k], accelerometer_g[k])
            out[k] = self._ahrs.get_quaternion()
        return out


class _XioRest:
    """x-io Gait-Tracking's stationary rule, for a hand: moving while the linear acceleration,
    averaged over ``smoothing`` s, exceeds ``threshold``, widened by ``margin`` s on both sides.

    A sample's flag is final once ``margin`` s of later samples exist (until then it reads
    moving), so flags only ever turn to rest, and they do not depend on how blocks are cut.
    """

    def __init__(self, threshold: float, margin: float, smoothing: float) -> None:
        self.threshold = threshold
        self.margin = margin
        self.smoothing = smoothing
        self.rest = np.zeros(0, dtype=bool)
        self._final = np.zeros(0, dtype=bool)
        self._t = np.zeros(0)
        self._linear = np.zeros((0, 3))
        self.final_before = 0  # flags of samples before this index never change again

    def update(self, t: Array, linear: Array) -> Array:
        self._t = np.concatenate([self._t, t])
        self._linear = np.concatenate([self._linear, linear])
        n = self._t.shape[0]
        if n == 0:
            return self.rest
        # Flags before ``open`` are final; recompute the rest from the samples they depend on.
        open_ = int(self.rest.shape[0])
        while open_ > 0 and not self._final[open_ - 1]:
            open_ -= 1
        context = self.margin + self.smoothing
        since = self._t[open_] - context if open_ < n else self._t[-1]
        lo = int(np.searchsorted(self._t, since, side="left"))
        times, linear_part = self._t[lo:], self._linear[lo:]
        m = times.shape[0]
        c = np.concatenate([np.zeros((1, 3)), np.cumsum(linear_part, axis=0)])
        # At least the sample itself (a smoothing of 0 s: the acceleration as it is).
        starts = np.minimum(
            np.searchsorted(times, times - self.smoothing, side="right"), np.arange(m)
        )
        count = (np.arange(m) - starts + 1)[:, None]
        smoothed = (c[np.arange(m) + 1] - c[starts]) / count
        above = np.linalg.norm(smoothed, axis=1) > self.threshold
        marks = np.concatenate([[0], np.cumsum(above)])
        before = np.searchsorted(times, times - self.margin, side="left")
        after = np.searchsorted(times, times + self.margin, side="right")
        moving = marks[after] - marks[before] > 0
        final = times + self.margin <= times[-1]
        rest = np.concatenate([self.rest[:open_], np.zeros(n - open_, dtype=bool)])
        finals = np.concatenate([self._final[:open_], np.zeros(n - open_, dtype=bool)])
        # Samples in [lo, open_) are final already; their context is only read, not rewritten.
        rest[open_:] = (~moving & final)[open_ - lo :]
        finals[open_:] = final[open_ - lo :]
        self.rest, self._final = rest, finals
        self.final_before = open_ + int(np.count_nonzero(final[open_ - lo :]))
        return self.rest


class StrapdownTracker(Tracker):
    name = "strapdown"
    description = "strapdown integration corrected at every rest"

    def __init__(
        self,
        settings: StrapdownSettings | None = None,
        *,
        name: str = "strapdown",
        version: str = "1",
    ) -> None:
        self.name = name
        self.version = version
        self.settings = settings or StrapdownSettings()
        s = self.settings
        # With Fusion, VQF runs beside it only for its gyro-bias estimate: Fusion levels with a
        # gain of 0.5/s, so an uncorrected 1 °/s bias would hold its tilt ~2° off.
        self._vqf = FusedOrientation(s.vqf) if s.orientation in ("vqf", "imufusion") else None
        self._imufusion = (
            _Imufusion(s.xio_fusion_gain, s.xio_acceleration_rejection, s.xio_rejection_timeout)
            if s.orientation == "imufusion"
            else None
        )
        self._detector = RestDetector(s.rest)
        self._gait = None if s.gait is None else GaitDetector(s.gait)
        self._xio_rest = _XioRest(s.xio_threshold, s.xio_margin, s.xio_smoothing)
        # Every sample so far (a trial is minutes: tens of thousands of rows).
        self._t = np.zeros(0)
        self._force_world = np.zeros((0, 3))  # m/s², specific force in the world frame
        self._rotation = np.zeros((0, 3, 3))  # device → world
        self._speed = np.zeros(0)  # rad/s, |gyroscope|
        self._gyroscope = np.zeros((0, 3))  # rad/s, device frame, NaN → 0
        self._gyroscope_bias = np.zeros((0, 3))  # rad/s, the running filter's estimate
        self._calibrated = np.zeros((0, 3))  # m/s², calibrated accelerometer, device frame
        self._accelerometer_raw = np.zeros((0, 3))  # m/s², as received
        self._orientation_world = np.zeros((0, 4))  # the running filter's, device → world
        self._orientation_final = np.zeros((0, 4))  # held at rests, two-sided in moves
        self._anchored = np.zeros(0, dtype=bool)  # the OS orientation anchors the heading
        self._block_anchored = np.zeros(0, dtype=bool)
        self._os_orientation = np.zeros((0, 4))  # as received (NaN rows: none)
        self._position = np.zeros((0, 3))  # m, world: final where settled, else provisional
        self._velocity = np.zeros((0, 3))
        self._flags = np.zeros(0, dtype=bool)  # rest flags of every sample so far
        self._accepted: list[int] = []  # start indices of the rests confirmed so far
        # Accepted rest start → the sample where the solved move before it really ended (a
        # refined boundary, error-state smoother only), and the last solve's refinement.
        self._begin: dict[int, int] = {}
        self._refined_start: int | None = None
        # The per-sample arrays above are views of buffers whose capacity doubles as they fill.
        self._n = 0
        self._buffers: dict[str, Array] = {}
        # Caches, so that a live batch costs the same however long the trial has run: the
        # candidate rests (recomputed from the last final one), the provisional tail and the
        # velocity gate's integral (both continued while what they depend on is unchanged).
        self._intervals = RestIntervals(s.rest.minimum_move)
        self._candidate_list: list[tuple[int, int]] | None = None
        self._by_start: dict[int, int] = {}
        self._tail_state: _Tail | None = None
        # Candidate (with the rest before it) → speed and acceleration the gates test.
        self._gate_figures: dict[tuple[object, ...], tuple[float, float]] = {}
        # Live (track, then revise): the batches tracked since one had a rest to accept, each
        # as (its end, its candidate rests, by start), and the first sample they gave poses of.
        self._pending: list[tuple[int, list[tuple[int, int]], dict[int, int]]] = []
        self._tracked_from = 0
        # The settled state's note after each batch, and the last of each stretch it ended.
        self._settled_note: str | None = None
        self._stretches: list[str] = []
        # The last solved move's first sample and velocity (m/s, world), before any bound.
        self._solved_velocity: tuple[int, Array] = (0, np.zeros((0, 3)))

    @property
    def orientation_source(self) -> str:
        return "os" if self.settings.orientation == "os" else "fusion"

    @property
    def heading_source(self) -> str:
        """``os`` when the OS orientation anchored the heading (or is the orientation), else
        ``gyroscope``."""
        if self.settings.orientation == "os":
            return "os"
        anchored = self._vqf is not None and self._imufusion is None and self._vqf.anchored
        return "os" if anchored else "gyroscope"

    def _anchor_heading(self, first: int, last: int) -> None:
        """A solved move's final orientations [first, last] turned about the vertical by the
        heading they disagree with the running filter's at the rest after (``last``), linearly
        in time from none at ``first``; the rest after by all of it. Only where the OS
        orientation anchors the running filter's heading (``core.orientation``): the move's
        gyro integration then drifts back onto the OS's heading at every rest, as the live
        poses do. Positions are kept (a move of seconds turns them by a fraction of a degree)."""
        if not self._anchored[last]:
            return
        difference = quat.multiply(
            self._orientation_world[last], quat.conjugate(self._orientation_final[last])
        )
        heading = 2.0 * float(np.arctan2(difference[3], difference[0]))
        span = float(self._t[last] - self._t[first])
        rows = slice(first, last + 1)
        weight = (self._t[rows] - self._t[first]) / span if span > 0 else np.ones(last - first + 1)
        turn = quat.from_axis_angle(UP, weight * heading)
        self._orientation_final[rows] = quat.multiply(turn, self._orientation_final[rows])
        after = self._orientation_final[last + 1 : self._n]
        self._orientation_final[last + 1 : self._n] = _turned(
            quat.from_axis_angle(UP, heading), after
        )

    def _orientation(self, samples: Samples, calibrated: Array) -> tuple[Array, Array]:
        """Device → world and a gyro bias estimate (rad/s); fusions level on the *calibrated*
        accelerometer. Sources without a bias estimate report zero."""
        s = self.settings
        if s.orientation == "os":
            q = samples.os_orientation
            if not np.all(np.isfinite(q)):
                raise ValueError("this tracker needs the OS orientation (os_q* columns)")
            return quat.normalize(q), np.zeros((len(samples), 3))
        assert self._vqf is not None
        if self._imufusion is not None:
            bias = self._vqf.update(samples.t, samples.gyroscope, calibrated).gyroscope_bias
            corrected = samples.gyroscope - bias
            return self._imufusion.update(samples.t, corrected, calibrated), bias
        block = self._vqf.update(samples.t, samples.gyroscope, calibrated, samples.os_orientation)
        self._block_anchored = block.anchored
        return block.orientation, block.gyroscope_bias

    def _rest_flags(self, samples: Samples, force_world: Array) -> Array:
        """Rest flags of every sample so far, this block's included."""
        if self.settings.rest_detector == "xio":
            return self._xio_rest.update(samples.t, force_world - GRAVITY * UP)
        hand = self._detector.update(
            samples.t, samples.accelerometer, samples.gyroscope, force_world
        )
        if self._gait is None:
            return hand
        stance = self._gait.update(samples.t, samples.accelerometer, samples.gyroscope)
        return np.logical_or(hand, stance)

    def _is_stance(self, start: int, stop: int) -> bool:
        """Is rest [start, stop) a foot's stance (the gait's, with no hand's rest in it)?"""
        if self._gait is None:
            return False
        return not bool(np.any(self._detector.rest[start:stop]))

    def _offset(self, start: int, stop: int) -> Array:
        """World acceleration offset over samples [start, stop) of a rest."""
        return np.asarray(np.mean(self._force_world[start:stop], axis=0) - GRAVITY * UP)

    def _window_before(self, rest_start: int, rest_stop: int) -> slice:
        """The last ``offset_window`` s of a rest (fixed once the move starts)."""
        since = self._t[rest_stop - 1] - self.settings.offset_window
        return slice(max(rest_start, int(np.searchsorted(self._t, since, side="left"))), rest_stop)

    def _offset_before_move(self, rest_start: int, rest_stop: int) -> Array:
        """The offset over the last ``offset_window`` s of a rest."""
        window = self._window_before(rest_start, rest_stop)
        return self._offset(window.start, window.stop)

    def _offset_after_move(self, rest_start: int) -> Array:
        """The offset over a rest's first 0.75 window (after the edge trim): samples that exist
        as soon as the rest can be confirmed, so live and replay use the same ones."""
        stop = self._first_window_stop(rest_start)
        return self._offset(rest_start, stop)

    def _first_window_stop(self, rest_start: int) -> int:
        until = self._t[rest_start] + 0.75 * self.settings.rest.window
        return max(rest_start + 1, int(np.searchsorted(self._t, until, side="right")))

    def _trim_stance(self, start: int, stop: int) -> tuple[int, int]:
        """A stance without ``gait_edge_margin`` s at each end (the foot landing, rolling
        off), keeping at least its middle three samples (the smoother pins two or more)."""
        margin = self.settings.gait_edge_margin
        first = int(np.searchsorted(self._t, self._t[start] + margin))
        last = int(np.searchsorted(self._t, self._t[stop - 1] - margin, side="right"))
        if last - first >= 3:
            return first, last
        if stop - start <= 3:
            return start, stop
        middle = (start + stop) // 2
        return middle - 1, middle + 2

    def _trim(self, start: int, stop: int) -> tuple[int, int]:
        """A rest without its edges (the hand leaving or arriving), at least one sample."""
        s = self.settings
        if self._is_stance(start, stop):
            return self._trim_stance(start, stop)
        margin = s.edge_margin
        if start > 0:
            start = min(stop - 1, int(np.searchsorted(self._t, self._t[start] + margin)))
        stop = max(
            start + 1, int(np.searchsorted(self._t, self._t[stop - 1] - margin, side="right"))
        )
        return start, stop

    def _append(self, columns: dict[str, Array | float]) -> None:
        """Append one block's rows to every per-sample array."""
        m = int(np.shape(columns["_t"])[0])
        n = self._n + m
        if not self._buffers or n > self._buffers["_t"].shape[0]:
            capacity = max(n, 2 * self._n, 256)
            for name in columns:
                old = getattr(self, name)
                grown = np.zeros((capacity, *old.shape[1:]), dtype=old.dtype)
                grown[: self._n] = old
                self._buffers[name] = grown
        for name, values in columns.items():
            buffer = self._buffers[name]
            buffer[self._n : n] = values
            setattr(self, name, buffer[:n])
        self._n = n

    def update(self, samples: Samples) -> Update:
        if self._pending:
            raise RuntimeError("revise() what track() left before updating")
        n_before = self._n
        self._add(samples)
        settled = self._settle()
        assert settled is not None
        corrections, segments = settled
        self._tail()
        note = self._record_note()
        return Update(
            poses=self._poses(samples, n_before),
            corrections=tuple(corrections),
            segments=tuple(segments),
            note=note,
        )

    def track(self, samples: Samples) -> Update:
        """The poses of these samples before any move they end is solved: what the live path
        sends at once. :meth:`revise` solves it later (see :attr:`revision_due`); batches
        tracked meanwhile get provisional poses, and revise settles each as of its own end,
        as update would have, so the result does not depend on when revise is called."""
        n_before = self._n
        self._add(samples)
        if self._pending:
            self._candidates()  # this batch's candidate rests, for its settle in revise()
            self._pending.append((self._n, self._candidate_list or [], self._by_start))
        elif self._settle(dry=True) is None:  # None: a rest to accept (nothing changed yet)
            self._pending.append((self._n, self._candidate_list or [], self._by_start))
            self._tracked_from = n_before
        self._tail()
        # Nothing waits to be settled: the state is the one update() would leave.
        note = self._note() if self._pending else self._record_note()
        return Update(poses=self._poses(samples, n_before), note=note)

    @property
    def revision_due(self) -> bool:
        return bool(self._pending)

    def revise(self) -> Update:
        """Solve what :meth:`track` left: the corrections and segments that :meth:`update`
        would have given with those batches' poses. Those poses (provisional) are replaced as
        well, so the trajectory built from track and revise is the one update gives."""
        if not self._pending:
            return Update(poses=Poses.empty())
        pending, self._pending = self._pending, []
        corrections: list[Correction] = []
        segments: list[Segment] = []
        everything = self._n
        try:
            for end, candidates, by_start in pending:
                # As update would have at the end of that batch: the samples up to it, the
                # candidate rests its flags gave.
                self._view(end)
                self._candidate_list, self._by_start = candidates, by_start
                settled = self._settle()
                assert settled is not None
                corrections += settled[0]
                segments += settled[1]
                self._tail()
                self._record_note()
        finally:
            self._view(everything)
            self._candidate_list = None
        self._tail()
        fresh = self._tracked_from
        if corrections and corrections[-1].start <= fresh:
            # The last one covers the tracked poses: taken again, with the tail as it is now.
            corrections[-1] = self._correction_from(corrections[-1].start)
        else:
            corrections.append(self._correction_from(fresh))
        return Update(poses=Poses.empty(), corrections=tuple(corrections), segments=tuple(segments))

    def _tilt_steps(self, start: int, stop: int) -> Array:
        """rad, the angle turned about horizontal world axes in each interval k−1 → k of
        samples [start, stop) (the running filter's orientation, the gyro less its bias)."""
        rows = slice(start, stop)
        rate = np.einsum(
            "nij,nj->ni", self._rotation[rows], self._gyroscope[rows] - self._gyroscope_bias[rows]
        )
        steps = np.diff(self._t[max(start - 1, 0) : stop])
        if start == 0:
            steps = np.concatenate([[0.0], steps])
        return np.asarray(np.linalg.norm(rate[:, :2], axis=1) * steps)

    @property
    def notes(self) -> list[str]:
        current = [] if self._settled_note is None else [self._settled_note]
        return [*self._stretches, *current]

    def _record_note(self) -> str | None:
        """The settled state's note, kept: a stretch ends where the note goes back to None."""
        note = self._note()
        if self._settled_note is not None and note is None:
            self._stretches.append(self._settled_note)
        self._settled_note = note
        return note

    def _note(self) -> str | None:
        """What the newest position is worth (``core.bounds.held_note``), with bounds."""
        bounds = self.settings.bounds
        if bounds is None or self._n == 0:
            return None
        if not self._accepted:
            # The first rest is confirmed one window after the phone is put still: say
            # nothing before the rest could have been found.
            waited = float(self._t[self._n - 1] - self._t[0])
            if waited <= self.settings.long_rest:
                return None
            return held_note(waited, bounds, rested=False)
        state = self._tail_state
        if state is None or state.turn is None:  # the last rest goes on
            return None
        return held_note(float(self._t[self._n - 1]) - state.since, bounds, rested=True)

    def _view(self, n: int) -> None:
        """Every per-sample array as its first ``n`` rows (n ≤ the samples stored)."""
        for name, buffer in self._buffers.items():
            setattr(self, name, buffer[:n])
        self._n = n

    def _poses(self, samples: Samples, n_before: int) -> Poses:
        n = self._n
        return Poses(
            t=samples.t.copy(),
            orientation=self._orientation_world[n_before:n].copy(),
            position=self._position[n_before:n].copy(),
            velocity=self._velocity[n_before:n].copy(),
            rest=self._rest_between(n_before, n),
        )

    def _add(self, samples: Samples) -> None:
        """Append a block: its orientation, world-frame force and rest flags."""
        s = self.settings
        calibrated = (samples.accelerometer - s.bias) @ s.gain.T
        self._block_anchored = np.zeros(len(samples), dtype=bool)
        orientation, gyroscope_bias = self._orientation(samples, calibrated)
        rotation = _matrices(orientation)
        force_world = np.einsum("nij,nj->ni", rotation, calibrated)
        flags = self._rest_flags(samples, force_world)
        gyroscope = samples.gyroscope
        if not np.isfinite(gyroscope).all():
            gyroscope = np.nan_to_num(gyroscope)
        self._append(
            {
                "_t": samples.t,
                "_force_world": force_world,
                "_rotation": rotation,
                "_speed": np.sqrt(np.add.reduce(gyroscope * gyroscope, axis=1)),
                "_gyroscope": gyroscope,
                "_gyroscope_bias": gyroscope_bias,
                "_calibrated": calibrated,
                "_accelerometer_raw": samples.accelerometer,
                "_orientation_world": orientation,
                "_orientation_final": orientation,
                "_anchored": self._block_anchored,
                "_os_orientation": samples.os_orientation,
                "_position": 0.0,
                "_velocity": 0.0,
            }
        )
        self._flags = flags
        self._candidate_list = None

    def _rest_between(self, lo: int, hi: int) -> Array:
        """Flags of samples [lo, hi): inside an accepted rest (current extent, trimmed; a rest
        still going on is not trimmed at its end: the phone is still now)."""
        rest = np.zeros(hi - lo, dtype=bool)
        by_start = self._candidate_map()
        n = self._n
        for start in reversed(self._accepted):
            stop = by_start.get(start)
            if stop is not None and stop <= lo:
                break  # this rest, and every one before it, ends before these samples
            stop = start + 1 if stop is None else stop
            first, last = self._trim(start, stop)
            if stop == n:
                last = n
            first, last = max(first, lo), min(last, hi)
            if first < last:
                rest[first - lo : last - lo] = True
        return rest

    def finish(self) -> Update:
        """Final poses of the open end: the last rest held, or the last move integrated."""
        if self._t.shape[0] == 0:
            return Update(poses=Poses.empty())
        if self._pending:
            raise RuntimeError("revise() what track() left before finishing")
        settled = self._settle(final=True)
        assert settled is not None
        corrections, segments = settled
        start = self._tail()
        if self.settings.offline_tilt and self._n > 1:
            self._offline_tilt()
            start = 0
        return Update(
            poses=Poses.empty(),
            corrections=(*corrections, self._correction_from(start)),
            segments=tuple(segments),
        )

    def _offline_tilt(self) -> None:
        """The stored run's tilt from VQF's offline estimate, its heading kept (or, where the
        OS orientation anchors the heading, VQF's offline estimate anchored the same way).

        With the whole recording at hand, VQF run forward and backward levels better than
        any causal filter and than the smoother's own propagation on fast turns and on walks
        with no rest (real recordings: 2.1° where the running filter kept 6°). Each final
        orientation is turned about the world's vertical only (the twist about z of the
        difference), so the heading, and so every position, stays the tracker's."""
        t = self._t
        if self._anchored.any():
            # The OS orientation anchored the heading: VQF offline with the OS's north (its
            # 9D estimate) gives the heading as well, smoothed both ways (real walks: 2.6–3.7°
            # total where the running filter's heading with the offline tilt kept 3.6–4.6°).
            offline = orientation_filter.offline(
                t, self._gyroscope, self._calibrated, self.settings.vqf, self._os_orientation
            )
            self._orientation_final[1:] = offline[1:]
            return
        offline = orientation_filter.offline(
            t, self._gyroscope, self._calibrated, self.settings.vqf
        )
        difference = quat.multiply(self._orientation_final, quat.conjugate(offline))
        twist = np.zeros_like(difference)
        twist[:, 0], twist[:, 3] = difference[:, 0], difference[:, 3]
        norms = np.linalg.norm(twist, axis=1)
        twist[norms == 0.0] = quat.IDENTITY
        twist = twist / np.maximum(norms, 1e-12)[:, None]
        # The first pose fixes the start frame (live, from the pose sent at once): it stays.
        self._orientation_final[1:] = quat.normalize(quat.multiply(twist, offline))[1:]

    def _candidates(self) -> list[tuple[int, int]]:
        """The candidate rests (computed once per block of samples)."""
        if self._candidate_list is not None:
            return self._candidate_list
        xio = self.settings.rest_detector == "xio"
        final = self._xio_rest.final_before if xio else self._detector.final_before
        if self._gait is not None:
            final = min(final, self._gait.final_before)
        intervals = self._intervals.update(self._flags, self._t, final)
        if xio:
            # x-io style: every stationary period counts, but a blip is not one (a hand's
            # smooth move passes under the threshold for a moment at its peak speed).
            shortest = self.settings.xio_minimum_rest
            intervals = [(a, b) for a, b in intervals if self._t[b - 1] - self._t[a] >= shortest]
        self._candidate_list = intervals
        self._by_start = dict(intervals)
        return intervals

    def _candidate_map(self) -> dict[int, int]:
        """Candidate rest start → stop."""
        self._candidates()
        return self._by_start

    def _correction_from(self, start: int) -> Correction:
        revised = self.settings.two_sided_attitude
        return Correction(
            start=start,
            position=self._position[start:].copy(),
            velocity=self._velocity[start:].copy(),
            orientation=self._orientation_final[start:].copy() if revised else None,
        )

    def _hold(self, start: int, stop: int, position: Array) -> None:
        self._position[start:stop] = position
        self._velocity[start:stop] = 0.0

    def _gate(
        self, last: tuple[int, int], candidate: tuple[int, int], final: bool = False
    ) -> bool | None:
        """Is this candidate a real rest after the move from ``last``? None: not known yet.

        A cruise in the middle of a smooth move looks still to the sensors; the velocity
        integrated since the last rest, and the acceleration against that rest's offset,
        tell them apart. A candidate that lasts ``long_rest`` s is a rest whatever they say,
        and so is one of ``end_rest`` s that the recording ends in (``final``: a trial is
        stopped with the phone held still, not in the middle of a cruise).
        """
        s = self.settings
        n = self._t.shape[0]
        start, _ = self._trim(*candidate)
        closed = candidate[1] < n
        lasted = self._t[candidate[1] - 1] - self._t[candidate[0]]
        if lasted >= s.long_rest or not s.gates or self._is_stance(*candidate):
            return True
        # The flags of the last fraction of a second are not final when the recording ends.
        ending = self._t[n - 1] - self._t[candidate[1] - 1] <= s.rest.window
        if final and ending and s.end_rest is not None and lasted >= s.end_rest:
            return True
        window_stop = self._first_window_stop(start)
        if window_stop >= n and not closed:
            return None
        # The same candidate is asked again at every block until the rest after it is long
        # enough; what the gates test depends only on samples that are fixed by then.
        key = (last, start, window_stop)
        if key in self._gate_figures:
            speed, acceleration = self._gate_figures[key]
        else:
            first = last[1] - 1
            offset = self._offset_before_move(*last)
            velocity, _ = integrate(
                self._t[first : start + 1],
                self._force_world[first : start + 1] - GRAVITY * UP - offset,
            )
            speed = float(np.linalg.norm(velocity[-1]))
            acceleration = float(np.linalg.norm(self._offset(start, window_stop) - offset))
            if len(self._gate_figures) >= 32:  # candidates since older rests
                self._gate_figures.clear()
            self._gate_figures[key] = (speed, acceleration)
        if speed < s.velocity_gate and acceleration < s.acceleration_gate:
            return True
        return None if not closed else False

    def _end_window_ready(self, candidate: tuple[int, int]) -> bool:
        """The error-state smoother waits for ``end_window`` s of the rest after a move."""
        if self.settings.correction != "error_state":
            return True
        n = self._t.shape[0]
        if candidate[1] < n:
            return True
        start, _ = self._trim(*candidate)
        needed = self._t[start] + self.settings.end_window + self.settings.edge_margin
        return bool(self._t[n - 1] >= needed)

    def _settle(
        self, final: bool = False, *, dry: bool = False
    ) -> tuple[list[Correction], list[Segment]] | None:
        """Accept the rests the samples now confirm and solve the move before each.

        ``dry``: change nothing, only tell whether there is anything to accept (None if so)."""
        corrections: list[Correction] = []
        segments: list[Segment] = []
        candidates = self._candidates()
        n = self._t.shape[0]
        if not candidates:
            return corrections, segments
        if not self._accepted:
            first = self._first_rest(candidates, final)
            if first is None:
                return corrections, segments
            if dry:
                return None
            self._accepted.append(first[0])
            self._orientation_final[first[0]] = self._orientation_world[first[0]]
            if first[0] > 0:
                self._lead_in(first[0])
                corrections.append(self._correction_from(0))
        by_start = self._candidate_map()
        last_start = self._accepted[-1]
        last = (last_start, by_start.get(last_start, last_start + 1))
        following = bisect.bisect_right(candidates, last_start, key=lambda c: c[0])
        skipped: list[tuple[int, int]] = []  # candidates the gates refused since ``last``
        for candidate in candidates[following:]:
            verdict = self._gate(self._trim(*last), candidate, final)
            if verdict is None:
                break
            if not verdict:
                skipped.append(candidate)
                continue
            if not final and not self._end_window_ready(candidate):
                break
            stride = self._is_stance(*candidate) or self._is_stance(*last)
            if (
                not stride
                and self._t[candidate[0]] - self._t[last[1] - 1] < self.settings.minimum_move
            ):
                # Too short to be a move (a twitch): the rest goes on, nothing moved.
                if dry:
                    return None
                base = self._position[last_start].copy()
                self._hold(last_start, n, base)
                self._orientation_final[last_start:n] = self._orientation_final[last_start]
                self._accepted.append(candidate[0])
                self._position[candidate[0]] = base
                self._orientation_final[candidate[0]] = self._orientation_final[last_start]
                last_start, last = candidate[0], candidate
                skipped = []
                continue
            if dry:
                return None
            for rest in (*self._rests_within(last, skipped, candidate, last_start), candidate):
                segments.append(self._solve(self._trim(*last), self._trim(*rest), last_start))
                if self._refined_start is not None:
                    self._begin[rest[0]] = self._refined_start
                corrections.append(self._correction_from(last_start))
                self._accepted.append(rest[0])
                last_start, last = rest[0], rest
            skipped = []
        return corrections, segments

    def _rests_within(
        self,
        last: tuple[int, int],
        skipped: list[tuple[int, int]],
        candidate: tuple[int, int],
        hold_from: int,
    ) -> list[tuple[int, int]]:
        """The refused candidates between two rests that were rests after all.

        The gates judge a candidate with the velocity integrated since the last rest, which
        a short hand-held rest leaves metres per second off after a few seconds of move. Once
        the rest after the move is known, the move smoothed between both rests tells: a
        candidate the smoothed path crosses at under ``split_speed`` (mean over it) is a
        rest, and the move is solved in two. The trial solve is overwritten by the real ones.
        """
        s = self.settings
        if not skipped or s.split_speed is None or s.correction != "error_state":
            return []
        t = self._t
        inner = [
            c
            for c in skipped
            if t[c[0]] - t[last[1] - 1] >= s.minimum_move
            and t[candidate[0]] - t[c[1] - 1] >= s.minimum_move
        ]
        if not inner:
            return []
        refined = self._refined_start
        self._solve(self._trim(*last), self._trim(*candidate), hold_from)
        self._refined_start = refined
        first, velocity = self._solved_velocity
        out = []
        for c in inner:
            a, b = self._trim(*c)
            speeds = np.linalg.norm(velocity[a - first : b - first], axis=1)
            if speeds.size and float(np.mean(speeds)) < s.split_speed:
                out.append(c)
        return out

    def _first_rest(self, candidates: list[tuple[int, int]], final: bool) -> tuple[int, int] | None:
        """The first candidate that is surely a rest: one the recording starts in (its first
        window: the detector cannot flag the samples before it), one of ``long_rest`` s, or
        the one a finished recording ends in. None: no rest yet."""
        s = self.settings
        t = self._t
        n = t.shape[0]
        for candidate in candidates:
            lasted = t[candidate[1] - 1] - t[candidate[0]]
            if t[candidate[0]] - t[0] <= s.rest.window or lasted >= s.long_rest:
                return candidate
            ending = t[n - 1] - t[candidate[1] - 1] <= s.rest.window
            if final and ending and s.end_rest is not None and lasted >= s.end_rest:
                return candidate
        return None

    def _lead_in(self, first_start: int) -> None:
        """The recording began moving: velocity is zero at the first rest, so integrate back."""
        t = self._t[: first_start + 1]
        bounds = self.settings.bounds
        if bounds is not None and t[-1] - t[0] > bounds.hold_after:
            # Moving for longer than a move is trusted before the first rest: where that rest
            # lies from the start is unknown, so the start is held up to it.
            self._hold(0, first_start + 1, np.zeros(3))
            return
        acceleration = self._force_world[: first_start + 1] - GRAVITY * UP
        backwards, _ = integrate(t[::-1], acceleration[::-1])  # from v(first rest) = 0
        velocity = backwards[::-1]
        steps = 0.5 * (velocity[1:] + velocity[:-1]) * np.diff(t)[:, None]
        position = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        if bounds is not None:
            # Relative to the rest, weighed by the time before it (``core.bounds``); the start
            # stays the origin.
            weight = dead_reckoning_weight(t[-1] - t, bounds)[:, None]
            position = position[-1] + weight * (position - position[-1])
            position -= position[0]
            velocity = weight * velocity
        self._position[: first_start + 1] = position
        self._velocity[: first_start + 1] = velocity

    def _solve(self, last: tuple[int, int], rest: tuple[int, int], hold_from: int) -> Segment:
        """The move from the (trimmed) rest ``last`` to the (trimmed) rest ``rest``."""
        s = self.settings
        if s.correction == "error_state":
            return self._solve_error_state(last, rest, hold_from)
        rest_start, rest_stop = last
        next_start = rest[0]
        base = self._position[hold_from].copy()
        self._hold(hold_from, rest_stop, base)
        first = rest_stop - 1  # the rest's last sample: velocity ≈ 0
        move = slice(first, next_start + 1)
        t = self._t[move]
        if s.two_sided_attitude:
            before = self._window_before(rest_start, rest_stop)
            after = slice(next_start, self._first_window_stop(next_start))
            start_mean = self._calibrated[before].mean(axis=0)
            end_mean = self._calibrated[after].mean(axis=0)
            # The heading carries over from the rest before (held there: at rest the gyro
            # integrates only its bias); the tilt comes from each rest's accelerometer.
            held = self._orientation_final[hold_from]
            orientation = two_sided(
                t, self._gyroscope[move], held, start_mean, self._gyroscope_bias[first], end_mean
            )
            self._orientation_final[hold_from:first] = level(held, start_mean)
            self._orientation_final[move] = orientation
            self._orientation_final[next_start:] = orientation[-1]
            self._anchor_heading(first, next_start)
            rotation = quat.to_matrix(orientation)
            force = np.einsum("nij,nj->ni", rotation, self._calibrated[move])
            # Levelled at both rests: the offsets are vertical, |mean reading| − g.
            offset_start = (float(np.linalg.norm(start_mean)) - GRAVITY) * UP
            change = (float(np.linalg.norm(end_mean)) - float(np.linalg.norm(start_mean))) * UP
        else:
            rotation = self._rotation[move]
            force = self._force_world[move]
            offset_start = self._offset_before_move(rest_start, rest_stop)
            change = self._offset_after_move(next_start) - offset_start
        acceleration = force - GRAVITY * UP - offset_start
        if s.correction == "linear":
            solution = linear_dedrift(t, acceleration)
        else:
            solution = map_dedrift(t, acceleration, rotation, self._speed[move], change, s.drift)
        covariance, unresolved = self._write_move(
            first,
            next_start,
            base,
            solution.position,
            solution.velocity,
            solution.displacement_covariance,
        )
        end = self._position[next_start].copy()
        self._hold(next_start, self._t.shape[0], end)
        path = float(np.sum(np.linalg.norm(np.diff(self._position[move], axis=0), axis=1)))
        return Segment(
            start=first,
            stop=next_start + 1,
            displacement=end - base,
            displacement_sigma=covariance,
            path_length=path,
            unresolved=unresolved,
        )

    def _rounding_step(self, window: slice) -> float:
        """The browser's rounding step if these accelerometer samples are all rounded, else 0."""
        values = self._accelerometer_raw[window] / 0.1
        rounded = bool(np.all(np.abs(values - np.round(values)) < 1e-6))
        return 0.1 if rounded else 0.0

    def _smoothed_deviation(self, first: int, stop: int, reference: slice) -> Array:
        """|smoothed accelerometer − its mean over ``reference``| for samples [first, stop).

        In the device frame: a phone at rest reads a constant there, whatever the running
        filter's tilt does after a move (it re-levels over seconds)."""
        half = 0.5 * self.settings.boundary_smoothing
        lo = int(np.searchsorted(self._t, self._t[first] - half, side="left"))
        hi = int(np.searchsorted(self._t, self._t[stop - 1] + half, side="right"))
        c = np.concatenate([np.zeros((1, 3)), np.cumsum(self._calibrated[lo:hi], axis=0)])
        t = self._t[lo:hi]
        k = np.arange(first, stop) - lo
        a = np.searchsorted(t, t[k] - half, side="left")
        b = np.searchsorted(t, t[k] + half, side="right")
        smoothed = (c[b] - c[a]) / (b - a)[:, None]
        mean = self._calibrated[reference].mean(axis=0)
        return np.asarray(np.linalg.norm(smoothed - mean, axis=1))

    def _refine(
        self, rest_start: int, rest_stop: int, next_start: int, next_stop: int
    ) -> tuple[int, int]:
        """Each rest's boundary with the move moved back to where the smoothed acceleration
        last agreed with the rest's mean (at most ``boundary_search`` s, half the rest)."""
        s = self.settings
        t = self._t
        # The rest before: search its last part; the reference is the part before that.
        span = min(s.boundary_search, 0.5 * (t[rest_stop - 1] - t[rest_start]))
        cut = int(np.searchsorted(t, t[rest_stop - 1] - span, side="left"))
        cut = min(max(cut, rest_start + 1), rest_stop - 1)
        stop = rest_stop
        if cut > rest_start:  # a rest of a sample or two has no part to refer to
            d = self._smoothed_deviation(cut, rest_stop, slice(rest_start, cut))
            inside = np.flatnonzero(d <= s.boundary_threshold)
            stop = cut + int(inside[-1]) + 1 if inside.size else cut + 1
        # The rest after: its first part, against the part after that (what exists of it).
        until = min(next_stop, int(np.searchsorted(t, t[next_start] + 2.0 * s.end_window)))
        span = min(s.boundary_search, 0.5 * (t[until - 1] - t[next_start]))
        cut = int(np.searchsorted(t, t[next_start] + span, side="right"))
        cut = max(min(cut, until - 1), next_start + 1)
        if cut >= until:
            return stop, next_start
        d = self._smoothed_deviation(next_start, cut, slice(cut, until))
        inside = np.flatnonzero(d <= s.boundary_threshold)
        start = next_start + int(inside[0]) if inside.size else cut - 1
        # A hand's sway strays near the threshold; a move still ending strays well beyond it.
        if d[0] <= s.boundary_onset * s.boundary_threshold:
            start = next_start
        return stop, start

    def _solve_error_state(
        self, last: tuple[int, int], rest: tuple[int, int], hold_from: int
    ) -> Segment:
        """The move smoothed by the error-state model (``core.move_smoother``)."""
        s = self.settings
        rest_start, rest_stop = last
        next_start, next_stop = rest
        trimmed_start = next_start
        # A stance's boundaries stay: its still samples are few, and the swing's shake
        # reaches into any smoothing of them.
        stance_before = self._is_stance(rest_start, rest_stop)
        stance_after = self._is_stance(next_start, next_stop)
        refined_stop, refined_start = self._refine(rest_start, rest_stop, next_start, next_stop)
        if not stance_before:
            rest_stop = refined_stop
        if not stance_after:
            next_start = refined_start
        stride = stance_before or stance_after
        # Only a rest that began later than found holds from its refined start.
        self._refined_start = next_start if next_start != trimmed_start else None
        begin = self._begin.get(hold_from, hold_from)
        rest_stop = max(rest_stop, begin + 1)
        base = self._position[begin].copy()
        self._hold(begin, rest_stop, base)
        since = self._t[rest_stop - 1] - s.start_window
        a = max(rest_start, begin, int(np.searchsorted(self._t, since, side="left")))
        a = min(a, rest_stop - 1)
        until = self._t[next_start] + s.end_window
        e = max(next_start + 1, min(next_stop, int(np.searchsorted(self._t, until, side="left"))))
        # The gyro bias: the mean rate over both rests (hand sway averages out with time).
        rests = (slice(rest_start, rest_stop), slice(next_start, e))
        bias = np.concatenate([self._gyroscope[rest] for rest in rests]).mean(axis=0)
        if stride:
            # A stance's fraction of a second, the foot rolling, measures no bias: the running
            # filter's estimate at the rest before.
            bias = self._gyroscope_bias[rest_stop - 1]
        span = slice(a, e)
        held = self._orientation_final[begin]
        start_orientation = level(held, self._calibrated[a:rest_stop].mean(axis=0))
        smoother = s.gait_smoother if stride and s.gait_smoother is not None else s.smoother
        settings = replace(smoother, rounding_step=self._rounding_step(span))
        if s.gyro_sway_factor > 0.0 and not stride:
            sigma = rest_turning_sigma(
                self._t,
                self._gyroscope,
                bias,
                rests,
                settings.gyroscope_bias_sigma,
                s.gyro_sway_factor,
            )
            settings = replace(settings, gyroscope_bias_sigma=sigma)
        move = smooth_move(
            self._t[span],
            self._gyroscope[span] - bias,
            self._calibrated[span],
            start_orientation,
            rest_stop - a,
            next_start - a,
            settings,
        )
        first = rest_stop - 1
        self._orientation_final[begin:a] = start_orientation
        self._orientation_final[a : next_start + 1] = move.orientation[: next_start - a + 1]
        self._orientation_final[next_start:] = move.orientation[next_start - a]
        self._anchor_heading(first, next_start)
        local = slice(first - a, next_start - a + 1)
        covariance, unresolved = self._write_move(
            first,
            next_start,
            base,
            move.position[local],
            move.velocity[local],
            move.displacement_covariance,
            stride=stride,
            sway_level=move.sway_level,
        )
        end = self._position[next_start].copy()
        self._hold(next_start, self._t.shape[0], end)
        path = float(
            np.sum(np.linalg.norm(np.diff(self._position[first : next_start + 1], axis=0), axis=1))
        )
        return Segment(
            start=first,
            stop=next_start + 1,
            displacement=end - base,
            displacement_sigma=covariance,
            path_length=path,
            unresolved=unresolved,
        )

    def _write_move(
        self,
        first: int,
        last: int,
        base: Array,
        position: Array,
        velocity: Array,
        covariance: Array,
        *,
        stride: bool = False,
        sway_level: float = 1.0,
    ) -> tuple[Array, str | None]:
        """Write a solved move's samples [first, last] (``position`` relative to ``base``),
        bounded by what a hand can do (``core.bounds``) when the tracker has bounds; the
        displacement's covariance and why the move is unresolved (or None)."""
        bounds = self.settings.bounds
        if bounds is not None and stride:
            bounds = replace(bounds, fastest_hand=self.settings.gait_fastest)
        rows = slice(first, last + 1)
        self._solved_velocity = (first, velocity)  # as solved, before any bound
        if bounds is None:
            self._position[rows] = base + position
            self._velocity[rows] = velocity
            return covariance, None
        relative = position - position[0]
        # The angle turned about horizontal and vertical world axes (the final orientation,
        # the gyro less the running filter's bias).
        rotation = quat.to_matrix(self._orientation_final[rows])
        rate = np.einsum("nij,nj->ni", rotation, self._gyroscope[rows] - self._gyroscope_bias[rows])
        steps = np.diff(self._t[rows], prepend=self._t[first])[:, None]
        tilt_turned = float(np.sum(np.linalg.norm(rate[:, :2], axis=1) * steps[:, 0]))
        yaw_turned = float(np.sum(np.abs(rate[:, 2]) * steps[:, 0]))
        duration = float(self._t[last] - self._t[first])
        covariance = bounds.smoother_scale**2 * covariance + np.eye(3) * turn_variance(
            duration, tilt_turned, yaw_turned, bounds
        )
        if stride:
            covariance = covariance + self._stride_variance(rows, relative[-1])
        bound = bound_move(
            duration=duration,
            covariance=covariance,
            peak_speed=float(np.max(np.linalg.norm(velocity, axis=1))),
            farthest=float(np.max(np.linalg.norm(relative, axis=1))),
            settings=bounds,
        )
        if bound.unresolved is None:
            if turned_in_place(
                turned=tilt_turned + yaw_turned,
                peak_acceleration=_peak_rate(self._t[rows], velocity, bounds.turn_window),
                displacement=relative[-1],
                covariance=bound.covariance,
                settings=bounds,
            ):
                self._position[rows] = base
                self._velocity[rows] = 0.0
                # The held turn's σ is the hand's sway between the two rests' edges: as
                # much more as the rests said the hand swayed.
                return np.eye(3) * (bounds.turn_sigma * sway_level) ** 2, None
            self._position[rows] = base + relative
            self._velocity[rows] = velocity
            return bound.covariance, None
        # Unresolved: the causal dead reckoning from the rest before, weighed as a move in
        # progress is (good for seconds, then held), not the solve that could not be trusted.
        t = self._t[rows]
        window = int(np.searchsorted(self._t, t[0] - self.settings.offset_window, side="left"))
        offset = self._offset(window, first + 1)
        reckoned, travelled = integrate(t, self._force_world[rows] - GRAVITY * UP - offset)
        turned = np.cumsum(self._tilt_steps(first, last + 1))
        weight = dead_reckoning_weight(
            t - t[0],
            bounds,
            since_start=t - self._t[0],
            distance=np.linalg.norm(travelled, axis=1),
            tilt_turned=turned - turned[0],
        )[:, None]
        self._position[rows] = base + weight * travelled
        self._velocity[rows] = weight * reckoned
        return bound.covariance, bound.unresolved

    def _stride_variance(self, rows: slice, displacement: Array) -> Array:
        """The covariance (m², diagonal) a stride's smoother leaves out (see the settings)."""
        s = self.settings
        dt = float(np.median(np.diff(self._t[rows]))) if rows.stop - rows.start > 1 else 0.0
        length = float(np.linalg.norm(displacement))
        horizontal = (s.gait_sampling_error[0] * dt + s.gait_stride_error[0]) * length
        vertical = (s.gait_sampling_error[1] * dt + s.gait_stride_error[1]) * length
        return np.diag(np.square([horizontal, horizontal, vertical]))

    def _tail(self) -> int:
        """Poses after the last accepted rest: held while it lasts, then integrated.

        Returns the index they start at (the last rest's start, or 0 with no rest). Rows
        computed at an earlier block are kept while what they depend on is unchanged (the
        accepted rests, the last one's extent): the sums continue in the same order, so the
        result is the same as computing them all again."""
        n = self._n
        if not self._accepted:
            if self.settings.bounds is not None:
                # No rest yet: the velocity is unknown, so the position is held at the start.
                self._hold(0, n, np.zeros(3))
                return 0
            key: tuple[object, ...] = ("moving", 0)
            if self._tail_state is None or self._tail_state.key != key:
                zero = np.zeros(3)
                self._start_tail(key, 0, zero, zero, None)
            self._continue_tail()
            return 0
        hold_from = self._accepted[-1]
        begin = self._begin.get(hold_from, hold_from)  # where the solved move really ended
        by_start = self._candidate_map()
        rest_stop = by_start.get(hold_from, hold_from + 1)
        count = len(self._accepted)
        if hold_from in by_start and rest_stop == n:
            key = ("rest", count, hold_from, begin)
            state = self._tail_state
            if state is None or state.key != key:
                base = self._position[begin].copy()
                state = self._tail_state = _Tail(key, begin, base, UP, None, UP, UP)
            held = self._orientation_final[begin].copy()
            self._hold(state.done, n, state.base)
            self._orientation_final[state.done : n] = held
            state.done = n
            return hold_from
        # The trimmed extent is a function of these (the sample times are fixed).
        key = ("moving", count, hold_from, begin, rest_stop)
        if self._tail_state is None or self._tail_state.key != key:
            start, stop = self._trim(hold_from, rest_stop)
            stop = max(stop, begin + 1)
            base = self._position[begin].copy()
            held = self._orientation_final[begin].copy()
            self._hold(begin, stop, base)
            self._orientation_final[begin:stop] = held
            first = stop - 1
            # After the rest, the running filter's orientation, turned to continue from the
            # held one.
            turn = quat.multiply(held, quat.conjugate(self._orientation_world[first]))
            offset = self._offset_before_move(start, stop)
            self._start_tail(key, first, base, offset, turn)
        self._continue_tail()
        return hold_from

    def _start_tail(
        self, key: tuple[object, ...], first: int, base: Array, offset: Array, turn: Array | None
    ) -> None:
        """Integration from rest at sample ``first``, held at ``base``."""
        self._position[first] = base
        self._velocity[first] = 0.0
        zero = np.zeros(3)
        since = float(self._t[first])
        self._tail_state = _Tail(key, first + 1, base, offset, turn, zero, zero, since)

    def _continue_tail(self) -> None:
        """Integrate the tail's rows not computed yet (trapezoids over the real timestamps,
        velocity then position, continuing the running sums)."""
        state = self._tail_state
        assert state is not None
        n, done = self._n, state.done
        if done >= n:
            return
        t = self._t[done - 1 : n]
        acceleration = self._force_world[done - 1 : n] - GRAVITY * UP - state.offset
        dt = (t[1:] - t[:-1])[:, None]
        steps = 0.5 * (acceleration[1:] + acceleration[:-1]) * dt
        velocity = np.cumsum(np.concatenate([state.velocity[None], steps]), axis=0)
        steps = 0.5 * (velocity[1:] + velocity[:-1]) * dt
        position = np.cumsum(np.concatenate([state.position[None], steps]), axis=0)
        bounds = self.settings.bounds
        if bounds is None:
            self._velocity[done:n] = velocity[1:]
            self._position[done:n] = state.base + position[1:]
        else:
            # Dead reckoning weighed against the hand's reach (``core.bounds``): the running
            # sums stay as integrated, only what is reported is bounded.
            turned = state.turned + np.cumsum(self._tilt_steps(done, n))
            weight = dead_reckoning_weight(
                t[1:] - state.since,
                bounds,
                since_start=t[1:] - self._t[0],
                distance=np.linalg.norm(position[1:], axis=1),
                tilt_turned=turned,
            )[:, None]
            self._velocity[done:n] = weight * velocity[1:]
            self._position[done:n] = state.base + weight * position[1:]
            state.turned = float(turned[-1])
        if state.turn is not None:
            self._orientation_final[done:n] = _turned(state.turn, self._orientation_world[done:n])
        state.velocity, state.position, state.done = velocity[-1], position[-1], n
