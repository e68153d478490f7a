"""Orientation fused on the server from the raw gyroscope and accelerometer.

Uses VQF (Laidig & Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation
and magnetic disturbance rejection", Information Fusion 91, 2023), 6D mode (no magnetometer),
so the heading starts at zero and drifts only with the residual gyro bias.

VQF assumes a fixed sample time. Browser events jitter and sometimes drop bursts, so each gyro
sample is scaled by dt / Ts before it is given to VQF: VQF integrates ``gyroscope · Ts`` per
step, which then equals the true ``gyroscope · dt``, so the integrated angle is exact whatever
the jitter. The accelerometer filter time constants are only approximately respected under
jitter; they are seconds long, so that is harmless.

Frames: input device frame (m/s², rad/s); output quaternion [w, x, y, z] device → world, world
z up with VQF's arbitrary initial heading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import vqf

from phonepose.core.quaternion import Array

NOMINAL_SAMPLE_TIME = 1.0 / 60.0  # s, the browser's usual rate
MAX_STEP = 1.0  # s; a gap longer than this (a hidden page) is integrated as this long
RATE_TOLERANCE = 0.25  # –, a recording within this of 60 Hz keeps the nominal sample time


def sample_time_for(t: Array) -> float:
    """The Ts to build VQF with for a whole recording: the browser's 1/60 s unless the
    recording's median rate is more than 25 % away (an import at 100–400 Hz), then its own.

    VQF's time constants count steps of Ts: at 286 Hz with Ts = 1/60 its 3 s accelerometer
    time constant acts as 0.6 s and the tilt leans toward every acceleration (4.7° RMS on a
    real recording where VQF at its own rate keeps 0.4°). Live trials come from browsers at
    ~60 Hz and keep 1/60, so a replay of one builds the same filter."""
    if t.shape[0] < 2:
        return NOMINAL_SAMPLE_TIME
    median = float(np.median(np.diff(t)))
    if median <= 0.0 or abs(NOMINAL_SAMPLE_TIME / median - 1.0) <= RATE_TOLERANCE:
        return NOMINAL_SAMPLE_TIME
    return median


@dataclass(frozen=True)
class OrientationSettings:
    sample_time: float = NOMINAL_SAMPLE_TIME  # s, the Ts VQF is built with
    tau_accelerometer: float = 3.0  # s, VQF's accelerometer correction time constant
    rest_bias_estimation: bool = True  # VQF's gyro-bias estimation at rest
    motion_bias_estimation: bool = True  # VQF's gyro-bias estimation while moving


@dataclass(frozen=True)
class OrientationBlock:
    orientation: Array  # (N, 4) device → world
    gyroscope_bias: Array  # (N, 3) rad/s, VQF's estimate after each sample
    rest: Array  # (N,) bool, VQF's own rest flag


class FusedOrientation:
    """Streaming VQF: feed blocks in order; results do not depend on how they are cut."""

    def __init__(self, settings: OrientationSettings | None = None) -> None:
        self.settings = settings or OrientationSettings()
        s = self.settings
        self._filter = vqf.VQF(
            s.sample_time,
            tauAcc=s.tau_accelerometer,
            restBiasEstEnabled=s.rest_bias_estimation,
            motionBiasEstEnabled=s.motion_bias_estimation,
        )
        self._last_t: float | None = None

    def update(self, t: Array, gyroscope: Array, accelerometer: Array) -> OrientationBlock:
        t = np.asarray(t, dtype=np.float64)
        previous = t[0] if self._last_t is None else self._last_t
        # np.diff(t, prepend=previous) clipped to [0, MAX_STEP], in fewer array operations
        # (a live batch is a few samples, where each operation's fixed cost dominates).
        dt = np.empty(t.shape[0])
        dt[0] = t[0] - previous
        np.subtract(t[1:], t[:-1], out=dt[1:])
        dt = np.minimum(np.maximum(dt, 0.0), MAX_STEP)
        self._last_t = float(t[-1])
        gyro = np.asarray(gyroscope, dtype=np.float64)
        if not np.isfinite(gyro).all():
            gyro = np.nan_to_num(gyro)
        scaled = np.ascontiguousarray(gyro * (dt / self.settings.sample_time)[:, None])
        out = self._filter.updateBatch(scaled, np.ascontiguousarray(accelerometer, np.float64))
        # The bias VQF estimates is of the scaled rate; at a steady rate that is the true one.
        return OrientationBlock(
            orientation=np.asarray(out["quat6D"]),
            gyroscope_bias=np.asarray(out["bias"]),
            rest=np.asarray(out["restDetected"], dtype=bool),
        )


def offline(
    t: Array, gyroscope: Array, accelerometer: Array, settings: OrientationSettings
) -> Array:
    """VQF's offline estimate (forward and backward over the whole recording) of every
    sample: (N, 4) device → world. The gyro is scaled by dt / Ts as in
    :class:`FusedOrientation`."""
    dt = np.minimum(np.maximum(np.diff(t, prepend=t[0]), 0.0), MAX_STEP)
    gyro = np.nan_to_num(np.asarray(gyroscope, dtype=np.float64))
    scaled = np.ascontiguousarray(gyro * (dt / settings.sample_time)[:, None])
    out = vqf.offlineVQF(
        scaled,
        np.ascontiguousarray(accelerometer, np.float64),
        None,
        settings.sample_time,
    )
    return np.asarray(out["quat6D"])
