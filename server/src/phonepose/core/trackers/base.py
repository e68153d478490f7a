"""The one tracker interface that the live path and replay both use.

A tracker is fed :class:`~phonepose.core.samples.Samples` blocks in time order, through
:meth:`Tracker.update`, and answers with the poses of exactly those samples, plus any
:class:`Correction` of poses it gave earlier (a smoother that revises a finished move).
Live, the server calls ``update`` once per phone batch; replay calls it once with every sample
(or in chunks: the answer must not depend on how the samples were cut, and a test checks it).

Poses are in the tracker's own world frame (z up, yaw as the tracker chose). The start frame
(see ``core.frames.start_frame_rotation``) is applied outside trackers, by :class:`StartFrame`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from phonepose.core import quaternion as quat
from phonepose.core.frames import start_frame_rotation
from phonepose.core.quaternion import Array
from phonepose.core.samples import Samples


@dataclass(frozen=True)
class Poses:
    """One pose per sample."""

    t: Array  # (N,) s
    orientation: Array  # (N, 4) [w, x, y, z] device → world
    position: Array  # (N, 3) m, world
    velocity: Array  # (N, 3) m/s, world
    rest: Array  # (N,) bool, the tracker believes the device is still

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @staticmethod
    def empty() -> Poses:
        return Poses(
            t=np.zeros(0),
            orientation=np.zeros((0, 4)),
            position=np.zeros((0, 3)),
            velocity=np.zeros((0, 3)),
            rest=np.zeros(0, dtype=bool),
        )

    @staticmethod
    def concatenate(blocks: list[Poses]) -> Poses:
        if not blocks:
            return Poses.empty()
        return Poses(
            t=np.concatenate([b.t for b in blocks]),
            orientation=np.concatenate([b.orientation for b in blocks]),
            position=np.concatenate([b.position for b in blocks]),
            velocity=np.concatenate([b.velocity for b in blocks]),
            rest=np.concatenate([b.rest for b in blocks]),
        )


@dataclass(frozen=True)
class Correction:
    """Replaces every pose from sample ``start`` (index since the trial began) to the last one.

    It is applied after the poses of the update that carries it, so ``start + M`` is the
    number of poses given so far, that update's included.
    """

    start: int
    position: Array  # (M, 3) m, world
    velocity: Array  # (M, 3) m/s, world
    orientation: Array | None = None  # (M, 4) device → world, when the tracker revises it


@dataclass(frozen=True)
class Segment:
    """A move between two rests (indices since the trial began, stop exclusive)."""

    start: int
    stop: int
    displacement: Array  # (3,) m, world
    displacement_sigma: Array  # (3, 3) m², covariance of the displacement; NaN if unknown
    path_length: float  # m
    # Why the move has no measurement (the tracker held it: ``core.bounds``), or None.
    unresolved: str | None = None


@dataclass(frozen=True)
class Update:
    """What a tracker answers to one block of samples."""

    poses: Poses
    corrections: tuple[Correction, ...] = ()
    segments: tuple[Segment, ...] = ()
    # What the position of the last pose is worth, when the tracker bounds or holds it
    # ("position held: no rest for 14 s"), or None while it is trusted.
    note: str | None = None


class Tracker(ABC):
    """Base of every tracker; subclasses keep their state between calls to :meth:`update`."""

    name: str  # how `phonepose trackers` lists it; set per class or per instance
    description: str
    version: str = "1"  # raise it when the tracker's output changes for the same samples

    @property
    def orientation_source(self) -> str:
        """Where the orientation comes from: ``os`` or the server's ``fusion``."""
        return "fusion"

    @property
    def heading_source(self) -> str:
        """Where the heading comes from: ``os`` (the OS orientation's) or ``gyroscope``."""
        return "os" if self.orientation_source == "os" else "gyroscope"

    @abstractmethod
    def update(self, samples: Samples) -> Update:
        """Poses of these samples (which follow every sample given before)."""

    def finish(self) -> Update:
        """The trial ended: final corrections and segments, with no new poses."""
        return Update(poses=Poses.empty())

    # Live, a batch's pose goes out before any costly revision its samples call for: the
    # server calls track(), sends the poses, and calls revise() once revision_due, when it has
    # time (more track() calls may come first; update() and finish() may not). The trajectory
    # built from them is the one update() gives; trackers without costly revisions keep these
    # defaults (track is update).

    def track(self, samples: Samples) -> Update:
        """The poses of these samples; the revisions they call for may be left to revise()."""
        return self.update(samples)

    @property
    def revision_due(self) -> bool:
        """A track() left a revision: revise() before update() or finish()."""
        return False

    def revise(self) -> Update:
        """The corrections and segments the track() calls since the last revise() left, and
        corrections of the poses they gave (no poses)."""
        return Update(poses=Poses.empty())

    @property
    def notes(self) -> list[str]:
        """The last note of each stretch whose position was held or uncertain, the one still
        going on included: the same however the samples were fed (update, or track and
        revise), where the notes of live poses may come before a revision."""
        return []


@dataclass
class Trajectory:
    """Poses with every correction applied, and the moves found: the result of a replay."""

    poses: Poses
    segments: list[Segment]


class TrajectoryBuilder:
    """Collects a tracker's updates into the final trajectory (the same live and in replay)."""

    def __init__(self) -> None:
        self._blocks: list[Poses] = []
        self._segments: list[Segment] = []
        self._corrections: list[Correction] = []

    def add(self, update: Update) -> None:
        if len(update.poses):
            self._blocks.append(update.poses)
        self._corrections.extend(update.corrections)
        self._segments.extend(update.segments)

    def build(self) -> Trajectory:
        poses = Poses.concatenate(self._blocks)
        position = poses.position.copy()
        velocity = poses.velocity.copy()
        orientation = poses.orientation.copy()
        for correction in self._corrections:
            stop = correction.start + correction.position.shape[0]
            position[correction.start : stop] = correction.position
            velocity[correction.start : stop] = correction.velocity
            if correction.orientation is not None:
                orientation[correction.start : stop] = correction.orientation
        final = Poses(poses.t, orientation, position, velocity, poses.rest)
        return Trajectory(poses=final, segments=list(self._segments))


def run(tracker: Tracker, samples: Samples, *, chunk: int | None = None) -> Trajectory:
    """Replay: feed every sample (in chunks of ``chunk`` samples, or all at once)."""
    builder = TrajectoryBuilder()
    step = len(samples) if chunk is None else chunk
    for start in range(0, len(samples), max(step, 1)):
        builder.add(tracker.update(samples.slice(start, start + step)))
    builder.add(tracker.finish())
    return builder.build()


class StartFrame:
    """Maps world-frame poses into the start frame, fixed by the first pose it sees."""

    def __init__(self) -> None:
        self._rotation: Array | None = None
        self._origin: Array | None = None
        # The rotation as matrices, fixed once: a live batch of a few poses costs one matrix
        # product each instead of the quaternion functions' many small array operations.
        self._matrix = np.eye(3)  # v_start = R v_world
        self._left = np.eye(4)  # q_start = L q_world (the Hamilton product rotation ⊗ q)

    @property
    def ready(self) -> bool:
        return self._rotation is not None

    def fix(self, first_orientation: Array, first_position: Array) -> None:
        self._rotation = start_frame_rotation(first_orientation)
        self._origin = np.asarray(first_position, dtype=np.float64).copy()
        self._matrix = quat.to_matrix(self._rotation)
        w, x, y, z = self._rotation
        self._left = np.array(
            [[w, -x, -y, -z], [x, w, -z, y], [y, z, w, -x], [z, -y, x, w]], dtype=np.float64
        )

    def orientation(self, orientation_world: Array) -> Array:
        assert self._rotation is not None
        return quat.canonical(np.asarray(orientation_world, dtype=np.float64) @ self._left.T)

    def position(self, position_world: Array) -> Array:
        assert self._rotation is not None and self._origin is not None
        return (np.asarray(position_world, dtype=np.float64) - self._origin) @ self._matrix.T

    def vector(self, vector_world: Array) -> Array:
        """A free vector (velocity, displacement): rotated, not shifted."""
        assert self._rotation is not None
        return np.asarray(vector_world, dtype=np.float64) @ self._matrix.T

    def covariance(self, covariance_world: Array) -> Array:
        assert self._rotation is not None
        r = self._matrix
        return r @ covariance_world @ r.T

    def poses(self, poses: Poses) -> Poses:
        if not self.ready and len(poses):
            self.fix(poses.orientation[0], poses.position[0])
        if not len(poses):
            return poses
        return Poses(
            t=poses.t,
            orientation=self.orientation(poses.orientation),
            position=self.position(poses.position),
            velocity=self.vector(poses.velocity),
            rest=poses.rest,
        )
