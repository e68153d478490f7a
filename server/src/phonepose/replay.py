"""Replay a recording through any tracker and report it in the start frame.

Used by ``phonepose replay``, by the benchmark and by the server's re-runs, so every place
that judges a tracker judges the same numbers. No file I/O here.

Rest rule for ``segments``: a rest is a stretch in which a 0.4 s window is still (see
``core.rest``), so every rest lasts at least 0.3 s; a move is what lies between two rests.
Trackers that find their own rests (``smoother``, ``smoother-os``, ``xio``) report theirs;
for the others (``seed``) the same detector runs on the samples and the tracker's positions
at the rests' edges give the displacement.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core import trackers
from phonepose.core.bounds import distance_sigma
from phonepose.core.calibration import AccelerometerCalibration
from phonepose.core.lever_arm import (
    REFERENCE_POINT,
    REFERENCE_POINT_KEY,
    SENSOR_POINT_KEY,
    with_lever_arm,
)
from phonepose.core.orientation import (
    FusedOrientation,
    heading_text,
    q_reference_of,
    sample_time_for,
)
from phonepose.core.quaternion import Array
from phonepose.core.rest import RestDetector, rest_intervals
from phonepose.core.samples import Recording, Samples
from phonepose.core.trackers.base import Poses, Segment, StartFrame, Trajectory, run

REST_RULE = (
    "a rest is where a 0.4 s window of samples is still (accelerometer and gyro steady, "
    "world acceleration within 0.08 m/s² of its mean) and, after a move, reached at under "
    "0.06 m/s or held 1.5 s; rests last at least 0.3 s; a move lies between two rests"
)


@dataclass(frozen=True)
class Replay:
    tracker: str
    orientation_source: str
    samples: Recording
    trajectory: Poses  # start frame
    segments: list[dict[str, Any]]
    lever_arm: Array | None = None  # m, device frame: the sensor's offset from the point tracked
    heading_source: str = "gyroscope"  # the tracker's: "os" (the OS orientation's) or "gyroscope"

    @property
    def heading(self) -> str:
        """Where the heading came from, in words (``core.orientation.heading_text``)."""
        return heading_text(self.heading_source, q_reference_of(self.samples.metadata))

    def summary(self) -> dict[str, Any]:
        t = self.samples.samples.t
        return {
            "tracker": self.tracker,
            "orientation_source": self.orientation_source,
            "heading": self.heading,
            "samples": len(self.samples.samples),
            "duration_s": float(t[-1] - t[0]) if len(t) else 0.0,
            "final_position_m": [float(v) for v in self.trajectory.position[-1]],
            "final_orientation": [float(v) for v in self.trajectory.orientation[-1]],
            "path_length_m": float(
                np.sum(np.linalg.norm(np.diff(self.trajectory.position, axis=0), axis=1))
            ),
            "segments": self.segments,
            "rest_rule": REST_RULE,
            "frame": "start frame: origin at the first sample, z up, x along the device's "
            "initial horizontal x axis",
            "point": SENSOR_POINT_KEY if self.lever_arm is None else REFERENCE_POINT_KEY,
            "point_text": (
                "the accelerometer (no lever-arm fit)"
                if self.lever_arm is None
                else REFERENCE_POINT
            ),
            "lever_arm_m": None if self.lever_arm is None else [float(v) for v in self.lever_arm],
        }

    def trajectory_csv(self) -> str:
        p = self.trajectory
        header = "t,px,py,pz,qw,qx,qy,qz\n"
        table = np.column_stack([p.t, p.position, p.orientation])
        rows = (",".join(repr(float(v)) for v in row) for row in table)
        return header + "\n".join(rows) + "\n"


def _fallback_segments(samples: Samples, poses: Poses) -> list[Segment]:
    """Segments from the shared rest detector, for trackers that find no rests themselves."""
    orientation = FusedOrientation().update(samples.t, samples.gyroscope, samples.accelerometer)
    force = quat.rotate(orientation.orientation, samples.accelerometer)
    detector = RestDetector()
    flags = detector.update(samples.t, samples.accelerometer, samples.gyroscope, force)
    intervals = rest_intervals(flags, samples.t, detector.settings.minimum_move)
    out = []
    for (_, stop), (start, _) in itertools.pairwise(intervals):
        first = stop - 1
        segment_positions = poses.position[first : start + 1]
        out.append(
            Segment(
                start=first,
                stop=start + 1,
                displacement=poses.position[start] - poses.position[first],
                displacement_sigma=np.full((3, 3), np.nan),
                path_length=float(
                    np.sum(np.linalg.norm(np.diff(segment_positions, axis=0), axis=1))
                ),
            )
        )
    return out


def _segment_json(segment: Segment, t: Array, frame: StartFrame) -> dict[str, Any]:
    displacement = frame.vector(segment.displacement)
    covariance = frame.covariance(segment.displacement_sigma)
    distance = float(np.linalg.norm(displacement))
    out: dict[str, Any] = {
        "start_s": float(t[segment.start] - t[0]),
        "end_s": float(t[segment.stop - 1] - t[0]),
        "displacement_m": [float(v) for v in displacement],
        "distance_m": distance,
        "path_length_m": segment.path_length,
    }
    if segment.unresolved is not None:
        out["unresolved"] = segment.unresolved
    if np.all(np.isfinite(covariance)):
        sigma_axes = np.sqrt(np.clip(np.diag(covariance), 0.0, None))
        out["displacement_sigma_m"] = [float(v) for v in sigma_axes]
        out["displacement_covariance_m2"] = [[float(v) for v in row] for row in covariance]
        out["distance_sigma_m"] = distance_sigma(displacement, covariance)
    return out


def replay(
    recording: Recording,
    tracker_name: str | None = None,
    *,
    calibration: AccelerometerCalibration | None = None,
    chunk: int | None = None,
    lever_arm: Array | None = None,
) -> Replay:
    """Run a tracker over every sample (in blocks of ``chunk``, or at once).

    ``lever_arm`` (m, device frame): the accelerometer's offset from the reference point; given,
    its accelerations are removed from the samples first and the poses are of that point
    (``core.lever_arm``), else of the sensor, as the samples are."""
    name = tracker_name or trackers.default_name()
    tracker = with_lever_arm(
        trackers.create(
            name,
            gain=None if calibration is None else calibration.gain,
            bias=None if calibration is None else calibration.bias,
            sample_time=sample_time_for(recording.samples.t),
            calibration_method=None if calibration is None else calibration.method,
        ),
        None if lever_arm is None else np.asarray(lever_arm, dtype=np.float64),
    )
    result: Trajectory = run(tracker, recording.samples, chunk=chunk)
    segments = result.segments or (
        _fallback_segments(recording.samples, result.poses) if name == "seed" else []
    )
    frame = StartFrame()
    poses = frame.poses(result.poses)
    t = recording.samples.t
    return Replay(
        tracker=name,
        orientation_source=tracker.orientation_source,
        samples=recording,
        trajectory=poses,
        segments=[_segment_json(s, t, frame) for s in segments],
        lever_arm=None if lever_arm is None else np.asarray(lever_arm, dtype=np.float64),
        heading_source=tracker.heading_source,
    )
