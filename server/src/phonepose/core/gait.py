"""Stance phases of a foot-mounted sensor's gait, usable live: the rests of a walk.

A sensor on a shoe is still for a moment at every step (the stance, 0.1–0.6 s: the gyro near
zero, |a| ≈ g) between swings that turn it by several rad/s and shake it by tens of m/s² at
toe-off and heel strike, about once a second. A hand never does that: its fastest moves reach
a few m/s² and rad/s, and what it holds for a moment between them is not known to be still
(``core.rest`` wants 0.4 s of a hand's stillness). So a short quiet run counts here only as
part of a gait, and conservatively:

- a sample is *quiet* when |ω| < ``quiet_rate`` and | |a| − g | < ``quiet_acceleration``
  (the device-frame accelerometer's norm: no orientation needed);
- quiet runs split by a gap of at most ``merge_gap`` s in which |ω| stays under
  ``merge_rate`` and | |a| − g | under ``merge_acceleration`` are one run (a foot rolling
  onto its toe, a browser's rounding); a run shorter than a stance is part of the swing;
- a *stance candidate* is a run of ``shortest_stance``–``longest_stance`` s (and three
  samples or more) that has ended;
- two consecutive runs are *linked* by a *swing* when the gap between them lasts
  ``shortest_swing``–``longest_swing`` s and in it |ω| exceeds ``swing_rate`` and
  | |a| − g | exceeds ``swing_acceleration``, both beyond anything a hand does;
- a candidate is a *stance* when it is one of ``chain`` consecutive candidates linked by
  swings (3: a swing on each side of it and one more before or after): a walk of a few steps.

Flags depend only on the samples, not on how they were cut into blocks: each stance is
decided from the candidates within a bounded span around it, which the buffer keeps, and a
flag once set never clears. A sample's flag is final once ``lookahead`` s of later samples
exist (every candidate that could link it has ended by then).
Units: s, rad/s, m/s².
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from phonepose.core.quaternion import Array
from phonepose.core.rest import grown_flags

GRAVITY = 9.81  # m/s², the norm a still accelerometer reads (to within its gain error)


@dataclass(frozen=True)
class GaitSettings:
    quiet_rate: float = 0.6  # rad/s, max |ω| of a stance sample
    quiet_acceleration: float = 1.5  # m/s², max | |a| − g | of a stance sample
    merge_gap: float = 0.1  # s, quiet runs split by a shorter stir are one run
    merge_rate: float = 1.5  # rad/s, ... if |ω| stays under this in the stir
    merge_acceleration: float = 3.0  # m/s², ... and | |a| − g | under this
    shortest_stance: float = 0.05  # s
    longest_stance: float = 1.0  # s, a longer still run is a rest (``core.rest`` finds it)
    shortest_swing: float = 0.25  # s
    longest_swing: float = 1.5  # s
    swing_rate: float = 4.0  # rad/s, peak |ω| of a swing (a hand's fast moves reach ~2–6)
    swing_acceleration: float = 8.0  # m/s², peak | |a| − g | (a hand's fast moves: ≤ 5)
    chain: int = 3  # consecutive linked candidates that make a walk

    @property
    def lookahead(self) -> float:
        """s after a sample by which its flag is final."""
        return (
            self.chain * self.longest_stance
            + (self.chain - 1) * self.longest_swing
            + 2 * self.merge_gap
        )

    @property
    def history(self) -> float:
        """s of samples kept between blocks: what the undecided samples' stances depend on."""
        return 2.0 * self.lookahead + 1.0


def _runs(mask: NDArray[np.bool_]) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """[start, stop) of every run of True."""
    padded = np.zeros(mask.shape[0] + 2, dtype=np.int8)
    padded[1:-1] = mask
    changes = np.flatnonzero(padded[1:] != padded[:-1])
    return changes[0::2], changes[1::2]


def stances(t: Array, rate: Array, deviation: Array, settings: GaitSettings) -> Array:
    """Stance flags of samples with times ``t``, |ω| ``rate`` and | |a| − g | ``deviation``.

    A run that begins within ``merge_gap`` of the first sample is not a candidate (it may
    have begun earlier, or merge with a run before): so every candidate found in a stretch of
    samples is one in the whole recording, and so is every stance."""
    s = settings
    n = t.shape[0]
    flags = np.zeros(n, dtype=bool)
    if n == 0:
        return flags
    quiet = (rate < s.quiet_rate) & (deviation < s.quiet_acceleration)
    starts, stops = _runs(quiet)
    if starts.size == 0:
        return flags
    # Merge runs split by a short, gentle stir.
    merged: list[list[int]] = [[int(starts[0]), int(stops[0])]]
    for a, b in zip(starts[1:].tolist(), stops[1:].tolist(), strict=True):
        last = merged[-1]
        gap = slice(last[1], a)
        if (
            t[a] - t[last[1] - 1] <= s.merge_gap
            and float(rate[gap].max()) < s.merge_rate
            and float(deviation[gap].max()) < s.merge_acceleration
        ):
            last[1] = b
        else:
            merged.append([a, b])
    # A quiet moment too short to be a stance (the heel strike's jolt passing through g)
    # is part of the swing around it.
    merged = [
        [a, b]
        for a, b in merged
        if (b - a >= 3 and t[b - 1] - t[a] >= s.shortest_stance) or a == 0 or b >= n
    ]
    m = len(merged)
    candidate = np.zeros(m, dtype=bool)
    for i, (a, b) in enumerate(merged):
        if t[a] - t[0] <= s.merge_gap or b >= n:
            continue  # may have begun before these samples, or going on
        # Ended: nothing later can merge into it.
        after = rate[b:n]
        ended = t[n - 1] - t[b - 1] > s.merge_gap or float(after.max()) >= s.merge_rate
        if not ended and i + 1 < m:
            ended = t[merged[i + 1][0]] - t[b - 1] > s.merge_gap
        lasted = t[b - 1] - t[a]
        candidate[i] = ended and b - a >= 3 and s.shortest_stance <= lasted <= s.longest_stance
    link = np.zeros(max(m - 1, 0), dtype=bool)
    for i in range(m - 1):
        if not (candidate[i] and candidate[i + 1]):
            continue
        b, a = merged[i][1], merged[i + 1][0]
        swing = t[a] - t[b - 1]
        link[i] = (
            s.shortest_swing <= swing <= s.longest_swing
            and float(rate[b:a].max()) > s.swing_rate
            and float(deviation[b:a].max()) > s.swing_acceleration
        )
    # In a chain of ``chain`` linked candidates: a run of chain − 1 consecutive links.
    need = s.chain - 1
    in_chain = np.zeros(m, dtype=bool)
    count = 0
    for i in range(m - 1):
        count = count + 1 if link[i] else 0
        if count >= need:
            in_chain[i + 1 - need : i + 2] = True
    for i in np.flatnonzero(in_chain).tolist():
        a, b = merged[i]
        flags[a:b] = True
    return flags


class GaitDetector:
    """Streaming: feed blocks in order; :meth:`update` returns the stance flags of every
    sample so far (flags only ever turn on; those before :attr:`final_before` are final).

    Until a block holds a swing-sized shake (| |a| − g | beyond ``swing_acceleration``) in
    the samples kept, nothing is computed: a hand's motion costs one comparison per sample.
    """

    def __init__(self, settings: GaitSettings | None = None) -> None:
        self.settings = settings or GaitSettings()
        self._t = np.zeros(0)
        self._rate = np.zeros(0)
        self._deviation = np.zeros(0)
        self._offset = 0  # index (since the first sample) of the first buffered sample
        self._flags = np.zeros(0, dtype=bool)  # capacity grows by doubling
        self._n = 0
        self._last_shake = -np.inf  # s, the last sample beyond swing_acceleration
        self.final_before = 0

    @property
    def rest(self) -> Array:
        return self._flags[: self._n]

    def update(self, t: Array, accelerometer: Array, gyroscope: Array) -> Array:
        s = self.settings
        n_new = t.shape[0]
        if n_new == 0:
            return self.rest
        gyroscope = np.nan_to_num(gyroscope)
        rate = np.sqrt(np.add.reduce(gyroscope * gyroscope, axis=1))
        deviation = np.abs(np.sqrt(np.add.reduce(accelerometer * accelerometer, axis=1)) - GRAVITY)
        shaken = np.flatnonzero(deviation > s.swing_acceleration)
        if shaken.size:
            self._last_shake = float(t[shaken[-1]])
        self._t = np.concatenate([self._t, t])
        self._rate = np.concatenate([self._rate, rate])
        self._deviation = np.concatenate([self._deviation, deviation])
        self._grow(self._n + n_new)
        self._n += n_new
        last = float(self._t[-1])
        if last - self._last_shake <= s.history:
            found = stances(self._t, self._rate, self._deviation, s)
            hits = np.flatnonzero(found)
            self._flags[self._offset + hits] = True
        self.final_before = self._offset + int(
            np.searchsorted(self._t, last - s.lookahead, side="left")
        )
        keep = int(np.searchsorted(self._t, last - s.history, side="left"))
        self._t, self._rate, self._deviation = (
            self._t[keep:],
            self._rate[keep:],
            self._deviation[keep:],
        )
        self._offset += keep
        return self.rest

    def _grow(self, size: int) -> None:
        self._flags = grown_flags(self._flags, self._n, size)
