"""Rest detection that a hand holding a phone still passes, usable live.

A careful hand's move is smooth: a 1 m minimum-jerk move over 6 s never accelerates by more
than 0.16 m/s², and near its middle it cruises with almost no acceleration at all. So no
accelerometer test alone can tell a cruise from a rest; this module finds *candidate* rests
from the sensors, and the tracker confirms each with the velocity it integrated
(``core.trackers.strapdown``).

A sample k is *still* when the window of samples with times in (t_k − window, t_k]:
- spans at least 0.75 window;
- has each device-frame accelerometer axis with standard deviation under
  ``accelerometer_std`` (catches tremor bursts, taps and fast moves);
- has each gyroscope axis with standard deviation under ``gyroscope_std`` and a mean rate
  under ``rotation_rate`` (a gyro bias of 1 °/s passes; a steady turn does not);
- has the world-frame specific force, smoothed over ``smoothing`` s, within
  ``horizontal_acceleration`` (horizontally) and ``vertical_acceleration`` (vertically) of
  the window's mean at every sample: this catches the start and end of every move, whatever
  constant offset the accelerometer's bias and the browser's rounding leave.
The whole window is then flagged (a rest is known one window after it began). Flags depend
only on the samples, not on how they were cut into blocks.

Hand sway while "holding still" reaches a few hundredths of m/s² and the browser rounds
readings to 0.1 m/s² (σ ≈ 0.03 m/s² per axis), so the thresholds sit above both.
Units: s, m/s², rad/s. Frames: device for the accelerometer and gyro, world (z up) for the
specific force.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from phonepose.core.quaternion import Array

Index = NDArray[np.integer[Any]]  # sample indices


@dataclass(frozen=True)
class RestSettings:
    window: float = 0.4  # s, how long the phone must be still before a rest counts
    accelerometer_std: float = 0.12  # m/s², max per-axis std over the window
    gyroscope_std: float = 0.03  # rad/s, max per-axis std over the window
    rotation_rate: float = 0.1  # rad/s, max |mean rate| over the window
    smoothing: float = 0.2  # s, moving average applied before the horizontal test
    horizontal_acceleration: float = 0.08  # m/s², max smoothed horizontal acceleration
    vertical_acceleration: float = 0.08  # m/s², max smoothed vertical deviation
    minimum_move: float = 0.0  # s; a shorter gap between two rests is part of the rest
    # The frame of the smoothness test. "world": the specific force turned by the running
    # filter, split into horizontal and vertical. "device": the accelerometer as read, one
    # limit (``device_acceleration``) per axis; a rest reads a constant
    # there whatever the filter does, where the world force still turns while the filter
    # re-levels after a long wave (by 0.4 m/s² over a 3 s rest, seen in simulation).
    smoothness_frame: Literal["world", "device"] = "world"
    device_acceleration: float = 0.12  # m/s², max smoothed deviation per device axis


def _rolling_sum(values: Array, starts: Index) -> Array:
    """sum(values[starts[k] .. k]) for every k, by cumulative sums."""
    c = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(values, axis=0)])
    return np.asarray(c[np.arange(values.shape[0]) + 1] - c[starts])


def _rolling_max(values: Array, starts: Index) -> Array:
    """max(values[starts[k] .. k]) for every k: a sparse table of maxima over runs of 2^j
    samples, each window the union of two runs (log₂ of the window's length passes)."""
    n = values.shape[0]
    if n == 0:
        return values.copy()
    stops = np.arange(n)
    lengths = stops - starts + 1
    levels = [values]
    span = 1
    while 2 * span <= int(lengths.max()):
        last = levels[-1]
        levels.append(np.maximum(last[:-span], last[span:]))
        span *= 2
    out = np.empty(n)
    level = np.floor(np.log2(lengths)).astype(np.int64)
    for j, table in enumerate(levels):
        ks = np.flatnonzero(level == j)
        if ks.size:
            out[ks] = np.maximum(table[starts[ks]], table[ks - (1 << j) + 1])
    return out


class RestDetector:
    """Streaming: feed blocks in order; :meth:`update` returns the flags of every sample so far
    (earlier flags may turn to rest when a later window covers them, never the other way).

    Each block computes the still test of its own samples only, from the samples their windows
    reach back to (one window and one smoothing span), so a live batch of a few samples costs
    a few dozen small array operations whatever the length of the trial.
    """

    def __init__(self, settings: RestSettings | None = None) -> None:
        self.settings = settings or RestSettings()
        s = self.settings
        self._history = 2.0 * (s.window + s.smoothing)  # s of samples kept between blocks
        self._t = np.zeros(0)
        # Per buffered sample: accelerometer, gyro (NaN → 0), world force, then the squares of
        # the accelerometer and gyro (one array, so one cumulative sum serves every test).
        self._x = np.zeros((0, 15))
        self._offset = 0  # index (since the first sample) of the first buffered sample
        self._flags = np.zeros(0, dtype=bool)  # capacity grows by doubling
        self._n = 0  # samples so far
        self._std_limits = np.array([s.accelerometer_std] * 3 + [s.gyroscope_std] * 3)

    @property
    def rest(self) -> Array:
        """The flags of every sample so far."""
        return self._flags[: self._n]

    @property
    def final_before(self) -> int:
        """Flags of samples before this index never change again."""
        return self._offset

    def update(self, t: Array, accelerometer: Array, gyroscope: Array, force_world: Array) -> Array:
        s = self.settings
        n_new = t.shape[0]
        if n_new == 0:
            return self.rest
        if not np.isfinite(gyroscope).all():
            gyroscope = np.nan_to_num(gyroscope)
        new = np.empty((n_new, 15))
        new[:, 0:3] = accelerometer
        new[:, 3:6] = gyroscope
        new[:, 6:9] = force_world
        np.multiply(new[:, 0:6], new[:, 0:6], out=new[:, 9:15])
        t_all = np.concatenate([self._t, t])
        x = np.concatenate([self._x, new])
        n = t_all.shape[0]
        first_new = n - n_new
        t_new = t_all[first_new:]

        # The windows (t_k − window, t_k] of the new samples k start at or after ``lo``; the
        # smoothed force there reaches back one smoothing span further, to ``origin``. Rolling
        # sums are differences of one cumulative sum from ``origin``.
        starts = t_all.searchsorted(t_new - s.window, side="right")
        lo = int(starts[0])
        origin = int(t_all.searchsorted(t_all[lo] - s.smoothing, side="right"))
        c = np.empty((n - origin + 1, 15))
        c[0] = 0.0
        np.cumsum(x[origin:], axis=0, out=c[1:])
        ends = np.arange(first_new - origin + 1, n - origin + 1)  # k + 1, from origin
        begins = starts - origin
        count = (ends - begins)[:, None]
        window = (c[ends] - c[begins]) / count
        mean = window[:, 0:6]
        std = np.sqrt(np.maximum(window[:, 9:15] - mean * mean, 0.0))
        gyro_mean = mean[:, 3:6]
        still = t_new - t_all[starts] >= 0.75 * s.window
        still &= (std < self._std_limits).all(axis=1)
        still &= np.sqrt(np.add.reduce(gyro_mean * gyro_mean, axis=1)) < s.rotation_rate

        if still.any():
            # The world specific force, smoothed, may not stray from its window mean: this
            # catches the start and end of every move whatever the tilt offset left by the
            # accelerometer's bias or the browser's rounding (a constant, which the mean
            # absorbs). Smoothed for the samples j in [lo, n) the windows cover.
            smooth_begins = t_all.searchsorted(t_all[lo:] - s.smoothing, side="right") - origin
            smooth_ends = np.arange(lo - origin + 1, n - origin + 1)
            smooth_count = (smooth_ends - smooth_begins)[:, None]
            columns = slice(6, 9) if s.smoothness_frame == "world" else slice(0, 3)
            smoothed = (c[smooth_ends, columns] - c[smooth_begins, columns]) / smooth_count
            cs = np.empty((n - lo + 1, 3))
            cs[0] = 0.0
            np.cumsum(smoothed, axis=0, out=cs[1:])
            local_ends, local_begins = ends + (origin - lo), begins + (origin - lo)
            window_mean = (cs[local_ends] - cs[local_begins]) / count
            # Deviation of each smoothed sample j in window k from window k's mean: bounded by
            # the window's max minus min, per axis.
            high, low = _window_extrema(smoothed, local_begins, local_ends - 1)
            spread = np.maximum(high - window_mean, window_mean - low)
            if s.smoothness_frame == "world":
                horizontal = spread[:, :2]
                still &= (
                    np.sqrt(np.add.reduce(horizontal * horizontal, axis=1))
                    < s.horizontal_acceleration
                )
                still &= spread[:, 2] < s.vertical_acceleration
            else:
                still &= (spread < s.device_acceleration).all(axis=1)

        # Flag the whole window of every still sample.
        self._grow(self._n + n_new)
        flags = self._flags
        base = self._offset
        for k in np.flatnonzero(still).tolist():
            flags[base + int(starts[k]) : base + first_new + k + 1] = True
        self._n += n_new

        keep = int(t_all.searchsorted(t_all[-1] - self._history, side="left"))
        self._t, self._x = t_all[keep:], x[keep:]
        self._offset += keep
        return self.rest

    def _grow(self, size: int) -> None:
        self._flags = grown_flags(self._flags, self._n, size)


# Above this many (window, sample) pairs the extrema come from a sparse table instead.
_GATHER_LIMIT = 4096
_STEPS = np.arange(_GATHER_LIMIT)


def _window_extrema(values: Array, starts: Index, stops: Index) -> tuple[Array, Array]:
    """Per-axis max and min of values[starts[i] .. stops[i]] (inclusive) for every i; the
    windows move forward (starts and stops non-decreasing)."""
    longest = int((stops - starts).max()) + 1
    if stops.shape[0] * longest <= _GATHER_LIMIT:
        # Few windows: gather each window's rows (padded by repeating its last one).
        index = np.minimum(starts[:, None] + _STEPS[:longest], stops[:, None])
        rows = values[index]
        return np.maximum.reduce(rows, axis=1), np.minimum.reduce(rows, axis=1)
    # Many windows (a whole recording at once): rolling maxima over every sample up to the last.
    m = int(stops[-1]) + 1
    every = np.zeros(m, dtype=np.int64)
    every[stops] = starts
    # Samples that end no window get a one-sample window (their result is not used).
    unused = np.ones(m, dtype=bool)
    unused[stops] = False
    every[unused] = np.flatnonzero(unused)
    high = np.stack([_rolling_max(values[:m, axis], every) for axis in range(3)], axis=1)
    low = -np.stack([_rolling_max(-values[:m, axis], every) for axis in range(3)], axis=1)
    return high[stops], low[stops]


def rest_intervals(rest: Array, t: Array, minimum_move: float) -> list[tuple[int, int]]:
    """Rest flags → [start, stop) index pairs; moves shorter than ``minimum_move`` s are merged."""
    intervals: list[tuple[int, int]] = []
    _extend_intervals(intervals, rest, t, 0, minimum_move)
    return intervals


def _extend_intervals(
    intervals: list[tuple[int, int]], rest: Array, t: Array, offset: int, minimum_move: float
) -> None:
    """Append the rests of ``rest[offset:]`` (``rest[offset - 1]`` is not a rest) to the
    rests found before it, merging as :func:`rest_intervals` does."""
    part = rest[offset:]
    padded = np.zeros(part.shape[0] + 2, dtype=np.int8)
    padded[1:-1] = part
    changes = np.flatnonzero(padded[1:] != padded[:-1]) + offset
    for start, stop in zip(changes[0::2].tolist(), changes[1::2].tolist(), strict=True):
        if intervals and t[start] - t[intervals[-1][1] - 1] < minimum_move:
            intervals[-1] = (intervals[-1][0], stop)
        else:
            intervals.append((start, stop))


class RestIntervals:
    """:func:`rest_intervals` of flags that grow and whose first entries are final, kept up to
    date by looking again only at the flags after the last rest that is final."""

    def __init__(self, minimum_move: float) -> None:
        self.minimum_move = minimum_move
        self._done: list[tuple[int, int]] = []  # the rests of flags [0, upto)
        self._upto = 0  # 0, or the stop of the last of them: a final flag that is not a rest

    def update(self, rest: Array, t: Array, final_before: int) -> list[tuple[int, int]]:
        """The rests of ``rest``, whose flags before ``final_before`` will not change."""
        intervals = list(self._done)
        _extend_intervals(intervals, rest, t, self._upto, self.minimum_move)
        for k in range(len(intervals), len(self._done), -1):
            if intervals[k - 1][1] < final_before:
                self._done = intervals[:k]
                self._upto = intervals[k - 1][1]
                break
        return intervals


def grown_flags(flags: NDArray[np.bool_], used: int, size: int) -> NDArray[np.bool_]:
    """``flags`` with room for ``size`` (doubling, at least 256), its first ``used`` kept."""
    if size <= flags.shape[0]:
        return flags
    grown = np.zeros(max(size, 2 * flags.shape[0], 256), dtype=bool)
    grown[:used] = flags[:used]
    return grown
