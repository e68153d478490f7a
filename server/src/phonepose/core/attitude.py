"""Attitude over one move, anchored at both rests (a two-sided strapdown).

During a move the accelerometer also measures the hand's acceleration, so a filter that keeps
levelling on it leans toward that acceleration, and the lean leaks gravity into the position.
At a rest the accelerometer measures gravity alone. So over a move from rest A to rest B:

1. at A, the tilt is set from A's mean accelerometer reading; the heading is kept;
2. the gyro, less the running filter's bias estimate (seconds of averaging: a rest's own mean
   rate carries the hand's sway), is integrated forward over the move;
3. at B, the tilt the integration disagrees with B's mean reading is removed linearly in time,
   the drift a constant bias error makes.

Frames: device → world (z up). Units: s, rad/s, m/s².
"""

from __future__ import annotations

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.quaternion import Array

UP = np.array([0.0, 0.0, 1.0])


def level(orientation: Array, accelerometer_mean: Array) -> Array:
    """``orientation`` turned the least so that the measured gravity points up in the world."""
    measured_up = quat.rotate(orientation, accelerometer_mean)
    return quat.normalize(quat.multiply(quat.from_two_vectors(measured_up, UP), orientation))


def _steps(t: Array, gyroscope: Array) -> Array:
    """Rotation of each interval k−1 → k (device frame), from the mean of its two rates."""
    rates = 0.5 * (gyroscope[1:] + gyroscope[:-1])
    return quat.from_rotation_vector(rates * np.diff(t)[:, None])


def _chain(start: Array, steps: Array) -> Array:
    out = np.empty((steps.shape[0] + 1, 4))
    q = start
    out[0] = q
    for k in range(steps.shape[0]):
        q = quat.multiply(q, steps[k])
        out[k + 1] = q
    return out


def two_sided(
    t: Array,
    gyroscope: Array,
    start_orientation: Array,
    start_accelerometer: Array,
    gyroscope_bias: Array,
    end_accelerometer: Array,
) -> Array:
    """Orientations (n, 4) from the rest sample t[0] to the rest sample t[-1].

    The gyro, less ``gyroscope_bias``, is integrated forward from the start rest's levelled
    orientation; the tilt it disagrees with at the end rest is removed linearly in time (the
    drift a constant bias error would make), the heading left as integrated.
    """
    q0 = level(start_orientation, start_accelerometer)
    forward = _chain(q0, _steps(t, gyroscope - gyroscope_bias))
    measured_up = quat.rotate(forward[-1], end_accelerometer)
    tilt = quat.to_rotation_vector(quat.from_two_vectors(measured_up, UP))  # world frame
    span = t[-1] - t[0]
    weight = (t - t[0]) / span if span > 0 else np.zeros_like(t)
    return quat.normalize(quat.multiply(quat.from_rotation_vector(weight[:, None] * tilt), forward))
