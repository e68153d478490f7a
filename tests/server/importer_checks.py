"""Checks every imported variant must pass: canonical signs (face up reads az ≈ +9.8, the
gyroscope turns gravity the way the accelerometer sees it turn) and sample-exact values."""

from __future__ import annotations

import numpy as np

from phonepose.core.samples import Samples

FACE_UP_S = 1.0  # s at the start of a four-pose recording: face up, still
TURNING = 0.3  # rad/s: samples turning faster than this judge the gyroscope


def face_up_reads_plus_g(samples: Samples) -> None:
    first = samples.accelerometer[samples.t < FACE_UP_S].mean(axis=0)
    assert 9.5 < first[2] < 10.1, first
    assert np.hypot(first[0], first[1]) < 1.0, first


def gyroscope_turns_gravity(samples: Samples) -> float:
    """The slope of d(â)/dt against −ω × â while turning (â = a/|a|, the "up" the
    accelerometer sees in the device frame: it turns opposite to the device). ≈ 1 if the
    gyroscope's sign, axes and unit agree with the accelerometer's."""
    up = samples.accelerometer / np.linalg.norm(samples.accelerometer, axis=1, keepdims=True)
    measured = np.gradient(up, samples.t, axis=0)
    predicted = -np.cross(samples.gyroscope, up)
    turning = np.linalg.norm(samples.gyroscope, axis=1) > TURNING
    assert np.count_nonzero(turning) > 50
    slope = float(np.sum(measured[turning] * predicted[turning]) / np.sum(predicted[turning] ** 2))
    return slope


def canonical_signs(samples: Samples) -> None:
    face_up_reads_plus_g(samples)
    assert 0.9 < gyroscope_turns_gravity(samples) < 1.1
