"""The thesis's method, kept faithful as the baseline (Carlson 2018, chapters 3 and 5).

Per sample (the thesis works per rendered frame on the mean of that frame's accelerometer
events; a browser delivers one event per frame at ~60 Hz, so a sample is a frame here):

1. calibration ``c = K (u − i)`` (eq. 5.3.1 with b = K i), identity until calibrated;
2. orientation from the OS (``deviceorientation``), or the server's fusion when the phone
   sends none (then ``orientation_source`` says so);
3. gravity removed: rotate c to the world, subtract g on the world up axis, rotate back to the
   device frame (section 5.4, appendix 8.1.3);
4. ``dv_device = a · dt``, and each component under 0.001 g·s set to zero (section 5.5,
   appendix 8.1.4: the threshold is applied in g·s, before the conversion to m/s);
5. ``dv_world = R dv_device``; velocity is the sum of the last 64 ``dv_world`` (eq. 5.6.1);
6. position += velocity · dt (eq. 3.2.1 with t2 · q1 ≈ v dt).

Frames: device frame in, world z up out (the OS earth frame, or the fusion's frame).
Units: SI inside; the thesis's g units appear only in the threshold.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.orientation import FusedOrientation
from phonepose.core.quaternion import Array
from phonepose.core.samples import Samples
from phonepose.core.trackers.base import Poses, Tracker, Update

GRAVITY = 9.80665  # m/s², standard gravity; the thesis works in units of g
VELOCITY_THRESHOLD = 0.001  # g·s, section 5.5
VELOCITY_WINDOW = 64  # samples, section 5.6
UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class SeedSettings:
    gain: Array = field(default_factory=lambda: np.eye(3))  # K, dimensionless (3, 3)
    bias: Array = field(default_factory=lambda: np.zeros(3))  # i, m/s², device frame
    velocity_threshold: float = VELOCITY_THRESHOLD  # g·s
    velocity_window: int = VELOCITY_WINDOW  # samples


class SeedTracker(Tracker):
    name = "seed"
    description = "the 2018 thesis's method: OS orientation, 0.001 g·s dead-band, 64-sample window"

    def __init__(self, settings: SeedSettings | None = None, *, prefer_os: bool = True) -> None:
        self.settings = settings or SeedSettings()
        self._prefer_os = prefer_os
        self._source: str | None = None
        self._fusion: FusedOrientation | None = None
        self._window = np.zeros((self.settings.velocity_window, 3))  # m/s, world dv ring
        self._window_index = 0
        self._velocity = np.zeros(3)  # m/s, world, the sum of the ring
        self._position = np.zeros(3)  # m, world
        self._last_t: float | None = None
        self._last_q = quat.IDENTITY.copy()  # the last orientation used, device → world

    @property
    def orientation_source(self) -> str:
        return self._source or ("os" if self._prefer_os else "fusion")

    def _orientation(self, samples: Samples) -> Array:
        if self._source is None:
            use_os = self._prefer_os and samples.has_os_orientation
            self._source = "os" if use_os else "fusion"
        if self._source == "os":
            q = samples.os_orientation
            if np.all(np.isfinite(q)):
                return quat.normalize(q)
            # The OS stopped reporting mid-trial: hold the last good orientation.
            q = q.copy()
            for k in range(q.shape[0]):
                if not np.all(np.isfinite(q[k])):
                    q[k] = q[k - 1] if k else self._last_q
            return quat.normalize(q)
        if self._fusion is None:
            self._fusion = FusedOrientation()
        return self._fusion.update(samples.t, samples.gyroscope, samples.accelerometer).orientation

    def update(self, samples: Samples) -> Update:
        s = self.settings
        n = len(samples)
        orientation = self._orientation(samples)
        self._last_q = orientation[-1]
        # Step 1: c = K (u − i), eq. 5.3.1.
        calibrated = (samples.accelerometer - s.bias) @ s.gain.T
        # Step 3: gravity out in the world, then back to the device frame (section 5.4).
        acceleration_world = quat.rotate(orientation, calibrated) - GRAVITY * UP
        acceleration_device = quat.rotate(quat.conjugate(orientation), acceleration_world)
        previous = samples.t[0] if self._last_t is None else self._last_t
        dt = np.diff(samples.t, prepend=previous)
        self._last_t = float(samples.t[-1])
        # Step 4: dv in g·s, dead-band per component, then m/s (appendix 8.1.4).
        dv_device_g = acceleration_device * dt[:, None] / GRAVITY
        dv_device_g[np.abs(dv_device_g) < s.velocity_threshold] = 0.0
        dv_world = quat.rotate(orientation, dv_device_g * GRAVITY)
        position = np.empty((n, 3))
        velocity = np.empty((n, 3))
        for k in range(n):
            # Step 5: the 64-sample moving window (appendix 8.1.1).
            self._velocity -= self._window[self._window_index]
            self._window[self._window_index] = dv_world[k]
            self._velocity += dv_world[k]
            self._window_index = (self._window_index + 1) % s.velocity_window
            # Step 6: integrate.
            self._position = self._position + self._velocity * dt[k]
            position[k] = self._position
            velocity[k] = self._velocity
        return Update(
            poses=Poses(
                t=samples.t.copy(),
                orientation=orientation,
                position=position,
                velocity=velocity,
                rest=np.zeros(n, dtype=bool),
            )
        )
