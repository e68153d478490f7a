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
from typing import Any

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
    (earlier flags may turn to rest when a later window covers them, never the other way)."""

    def __init__(self, settings: RestSettings | None = None) -> None:
        self.settings = settings or RestSettings()
        s = self.settings
        self._history = 2.0 * (s.window + s.smoothing)  # s of samples kept between blocks
        self._t = np.zeros(0)
        self._accelerometer = np.zeros((0, 3))
        self._gyroscope = np.zeros((0, 3))
        self._force = np.zeros((0, 3))
        self._offset = 0  # index (since the first sample) of the first buffered sample
        self._ready = 0  # buffer index from which still flags are still to be computed
        self.rest = np.zeros(0, dtype=bool)

    def update(self, t: Array, accelerometer: Array, gyroscope: Array, force_world: Array) -> Array:
        s = self.settings
        n_new = t.shape[0]
        t_all = np.concatenate([self._t, t])
        a_all = np.concatenate([self._accelerometer, accelerometer])
        g_all = np.concatenate([self._gyroscope, np.nan_to_num(gyroscope)])
        f_all = np.concatenate([self._force, force_world])
        n = t_all.shape[0]
        first_new = n - n_new

        starts = np.searchsorted(t_all, t_all - s.window, side="right")
        count = (np.arange(n) - starts + 1)[:, None]

        def std(x: Array) -> Array:
            mean = _rolling_sum(x, starts) / count
            return np.asarray(
                np.sqrt(np.maximum(_rolling_sum(x * x, starts) / count - mean * mean, 0.0))
            )

        still = t_all - t_all[starts] >= 0.75 * s.window
        still &= std(a_all).max(axis=1) < s.accelerometer_std
        still &= std(g_all).max(axis=1) < s.gyroscope_std
        still &= np.linalg.norm(_rolling_sum(g_all, starts) / count, axis=1) < s.rotation_rate
        # The world specific force, smoothed, may not stray from its window mean: this catches
        # the start and end of every move whatever the tilt offset left by the accelerometer's
        # bias or the browser's rounding (a constant, which the mean absorbs).
        smooth_starts = np.searchsorted(t_all, t_all - s.smoothing, side="right")
        smooth_count = (np.arange(n) - smooth_starts + 1)[:, None]
        smoothed = _rolling_sum(f_all, smooth_starts) / smooth_count
        window_mean = _rolling_sum(smoothed, starts) / count
        # Deviation of each smoothed sample j in window k from window k's mean: bounded by the
        # window's max minus min, per axis, which rolling maxima give.
        high = np.stack([_rolling_max(smoothed[:, axis], starts) for axis in range(3)], axis=1)
        low = -np.stack([_rolling_max(-smoothed[:, axis], starts) for axis in range(3)], axis=1)
        spread = np.maximum(high - window_mean, window_mean - low)
        still &= np.linalg.norm(spread[:, :2], axis=1) < s.horizontal_acceleration
        still &= spread[:, 2] < s.vertical_acceleration

        flags = np.concatenate([self.rest, np.zeros(n_new, dtype=bool)])
        ks = np.flatnonzero(still[first_new:]) + first_new
        marks = np.zeros(n + 1, dtype=np.int64)
        np.add.at(marks, starts[ks], 1)
        np.add.at(marks, ks + 1, -1)
        flags[self._offset : self._offset + n] |= np.cumsum(marks[:n]) > 0
        self.rest = flags

        keep = int(np.searchsorted(t_all, t_all[-1] - self._history, side="left"))
        self._t, self._accelerometer = t_all[keep:], a_all[keep:]
        self._gyroscope, self._force = g_all[keep:], f_all[keep:]
        self._offset += keep
        return flags


def rest_intervals(rest: Array, t: Array, minimum_move: float) -> list[tuple[int, int]]:
    """Rest flags → [start, stop) index pairs; moves shorter than ``minimum_move`` s are merged."""
    edges = np.diff(np.concatenate([[0], rest.astype(np.int8), [0]]))
    starts = np.flatnonzero(edges == 1)
    stops = np.flatnonzero(edges == -1)
    intervals: list[tuple[int, int]] = []
    for start, stop in zip(starts.tolist(), stops.tolist(), strict=True):
        if intervals and t[start] - t[intervals[-1][1] - 1] < minimum_move:
            intervals[-1] = (intervals[-1][0], stop)
        else:
            intervals.append((start, stop))
    return intervals
