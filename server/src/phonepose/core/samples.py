"""The arrays that flow into and out of every tracker.

A :class:`Samples` block is what a phone measured (device frame, SI units); a :class:`Truth`
is what a motion-capture system, a simulator or a person says really happened, kept for
evaluation and never read by a tracker. Missing values are NaN.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phonepose.core.quaternion import Array


def _nan(rows: int, columns: int) -> Array:
    return np.full((rows, columns), np.nan)


@dataclass(frozen=True)
class Samples:
    """N samples, time-ordered."""

    t: Array  # (N,) s, strictly increasing, any origin
    accelerometer: Array  # (N, 3) m/s², including gravity, device frame (face up: z ≈ +9.81)
    gyroscope: Array  # (N, 3) rad/s, device frame; NaN rows where the phone has none
    os_orientation: Array  # (N, 4) [w, x, y, z] device → earth (z up, yaw arbitrary); NaN if none
    linear_acceleration: Array  # (N, 3) m/s², the OS's gravity-free estimate; NaN if none

    @staticmethod
    def create(
        t: Array,
        accelerometer: Array,
        gyroscope: Array | None = None,
        os_orientation: Array | None = None,
        linear_acceleration: Array | None = None,
    ) -> Samples:
        t = np.asarray(t, dtype=np.float64).reshape(-1)
        n = t.shape[0]
        return Samples(
            t=t,
            accelerometer=np.asarray(accelerometer, dtype=np.float64).reshape(n, 3),
            gyroscope=_nan(n, 3) if gyroscope is None else np.asarray(gyroscope, np.float64),
            os_orientation=(
                _nan(n, 4) if os_orientation is None else np.asarray(os_orientation, np.float64)
            ),
            linear_acceleration=(
                _nan(n, 3)
                if linear_acceleration is None
                else np.asarray(linear_acceleration, np.float64)
            ),
        )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def slice(self, start: int, stop: int) -> Samples:
        return Samples(
            t=self.t[start:stop],
            accelerometer=self.accelerometer[start:stop],
            gyroscope=self.gyroscope[start:stop],
            os_orientation=self.os_orientation[start:stop],
            linear_acceleration=self.linear_acceleration[start:stop],
        )

    @staticmethod
    def concatenate(blocks: list[Samples]) -> Samples:
        return Samples(
            t=np.concatenate([b.t for b in blocks]),
            accelerometer=np.concatenate([b.accelerometer for b in blocks]),
            gyroscope=np.concatenate([b.gyroscope for b in blocks]),
            os_orientation=np.concatenate([b.os_orientation for b in blocks]),
            linear_acceleration=np.concatenate([b.linear_acceleration for b in blocks]),
        )

    @property
    def has_gyroscope(self) -> bool:
        return bool(np.all(np.isfinite(self.gyroscope)))

    @property
    def has_os_orientation(self) -> bool:
        return bool(np.all(np.isfinite(self.os_orientation)))


@dataclass(frozen=True)
class Truth:
    """Ground truth aligned sample by sample with a :class:`Samples` block (world z up)."""

    position: Array | None = None  # (N, 3) m, first valid sample at the origin
    orientation: Array | None = None  # (N, 4) [w, x, y, z] device → world


@dataclass(frozen=True)
class Recording:
    """A trial as the tracker core sees it: samples, optional truth, and free metadata."""

    samples: Samples
    truth: Truth = field(default_factory=Truth)
    metadata: dict[str, object] = field(default_factory=dict)
