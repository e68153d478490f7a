"""A trial's tracker and the messages it makes, in the server's process or in worker processes.

:class:`TrialTracking` holds everything a live trial computes from its samples: the tracker,
the start frame, the trajectory as corrected so far, and the tape measure's measurements. It
turns each batch into the ``pose`` message (already encoded: the phone and every viewer get
the same bytes), the ``correction`` and ``measurement`` messages the tracker's revisions
call for, and at the end the trial's result.

Where it runs is the job of a :class:`Trackers` engine:

- :class:`InProcess` runs every trial on the event loop (tests, one-core machines);
- :class:`WorkerPool` spreads trials over worker processes, so the trackers use the other
  cores while the server's own process does the networking and the archive. A trial stays on
  one worker; its batches reach it in order over a pipe. A worker that dies fails the calls
  under way with :class:`TrackingLost`, and the hub rebuilds those trials on a fresh worker
  from what the archive holds.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import multiprocessing
import os
import pickle
import queue
import select
import socket
import struct
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np
import orjson

from phonepose.core import quaternion as quat
from phonepose.core import trackers
from phonepose.core.bounds import distance_sigma
from phonepose.core.calibration import GRAVITY
from phonepose.core.lever_arm import REFERENCE_POINT_KEY, SENSOR_POINT_KEY, with_lever_arm
from phonepose.core.orientation import heading_text
from phonepose.core.samples import Samples
from phonepose.core.trackers.base import (
    Correction,
    Poses,
    Segment,
    StartFrame,
    TrajectoryBuilder,
    Update,
)
from phonepose.runtime import settle_gc

log = logging.getLogger("phonepose.tracking")

_NUMPY = orjson.OPT_SERIALIZE_NUMPY


def encode(message: dict[str, Any]) -> str:
    """Compact JSON of a message (numpy arrays allowed; NaN and infinities become null)."""
    return orjson.dumps(message, option=_NUMPY).decode()


_NAN3 = (np.nan,) * 3
_NAN4 = (np.nan,) * 4
# A wire sample as one row of floats: t, a (3), w (3), q (4), la (3).
_COLUMNS = 14


def samples_from_rows(rows: list[dict[str, Any]]) -> Samples:
    """Validated wire samples (as the phone sent them) → arrays, NaN where a field is absent.

    One array from one flat list: an array per field from nested lists cost more than
    the tracker's orientation filter for a batch of six."""
    flat: list[float] = []
    for row in rows:
        flat.append(row["t"])
        flat += row["a"]
        flat += row.get("w") or _NAN3
        flat += row.get("q") or _NAN4
        flat += row.get("la") or _NAN3
    table = np.array(flat, dtype=np.float64).reshape(len(rows), _COLUMNS)
    return Samples(
        t=table[:, 0],
        accelerometer=table[:, 1:4],
        gyroscope=table[:, 4:7],
        os_orientation=table[:, 7:11],
        linear_acceleration=table[:, 11:14],
    )


@dataclass(frozen=True)
class TrialSpec:
    """What it takes to make a trial's tracker (plain data: it crosses to a worker)."""

    trial_id: str
    phone_id: str
    tracker_name: str
    gain: list[list[float]] | None = None
    bias: list[float] | None = None
    calibration_method: str | None = None  # how gain and bias were fitted ("four-pose", …)
    truth: dict[str, Any] | None = None
    # m, device frame: the accelerometer's offset from the reference point (core.lever_arm);
    # None: no fit, the poses are of the sensor as before
    lever_arm: list[float] | None = None
    # What the samples' OS orientation is: "absolute" (north), "relative", or None (not said).
    q_reference: str | None = None

    @property
    def point(self) -> str:
        """What the poses are of: the reference point, or the accelerometer (no fit)."""
        return SENSOR_POINT_KEY if self.lever_arm is None else REFERENCE_POINT_KEY


@dataclass
class Output:
    """What one batch gave: the encoded pose (None before the first pose), the pose's position
    and the corrections and measurements to send after it, in order.

    A move's end is solved after its pose is sent (:meth:`TrialTracking.track`): ``revising``
    says a revision follows, and a worker engine gives it as ``revision``, a future of its
    messages (the in-process engine puts them in ``events``)."""

    pose: str | None = None
    position: list[float] | None = None
    events: list[dict[str, Any]] = field(default_factory=list)
    failed: str | None = None  # the tracker raised: the batch is stored, its pose is not sent
    revising: bool = False
    revision: asyncio.Future[list[dict[str, Any]]] | None = None

    def __getstate__(self) -> dict[str, Any]:  # a future stays in the process it belongs to
        return {**self.__dict__, "revision": None}


@dataclass
class Final:
    """A trial's end: the last revisions, the result the phone shows, what the archive keeps."""

    events: list[dict[str, Any]]
    result: dict[str, Any]
    measurements: list[dict[str, Any]]
    orientation_source: str
    final_position: list[float]
    failed: str | None = None


class TrialTracking:
    """One live trial's tracker and the messages it makes."""

    def __init__(self, spec: TrialSpec) -> None:
        self.spec = spec
        self.tracker = with_lever_arm(
            trackers.create(
                spec.tracker_name,
                gain=None if spec.gain is None else np.asarray(spec.gain, dtype=np.float64),
                bias=None if spec.bias is None else np.asarray(spec.bias, dtype=np.float64),
                calibration_method=spec.calibration_method,
            ),
            None if spec.lever_arm is None else np.asarray(spec.lever_arm, dtype=np.float64),
        )
        self.start_frame = StartFrame()
        self.builder = TrajectoryBuilder()
        self.times: list[np.ndarray] = []  # sample times of every batch
        self.measurements: list[dict[str, Any]] = []
        self.position: list[float] | None = None  # of the last pose sent

    def all_times(self) -> np.ndarray:
        if len(self.times) > 1:
            self.times = [np.concatenate(self.times)]
        return self.times[0] if self.times else np.zeros(0)

    def update(
        self,
        samples: Samples,
        *,
        seq: int | None = None,
        rate_hz: float = 0.0,
        received_ms: float = 0.0,
    ) -> Output:
        """Track a batch; ``seq`` None replays stored samples (no pose, only the revisions).

        Live batches (``seq`` given) come back with the tracker's revisions left for
        :meth:`revise` when ``revising``: the pose does not wait for a move's solve."""
        # A replay comes after what is due (live batches may be tracked while it waits).
        left = self.revise() if seq is None and self.tracker.revision_due else []
        try:
            update = self.tracker.update(samples) if seq is None else self.tracker.track(samples)
        except Exception as error:  # a tracker bug must not lose the stream: the data is stored
            log.exception("tracker %s failed on trial %s", self.spec.tracker_name, self.trial_id)
            return Output(events=left, failed=f"{type(error).__name__}: {error}")
        self.times.append(samples.t)
        out = Output()
        poses = self.start_frame.poses(update.poses)
        if seq is not None and len(poses):
            out.pose = self._pose(seq, samples, poses, rate_hz, received_ms, update.note)
        elif len(poses):
            self.position = poses.position[-1].tolist()
        out.events = left + self._revisions(update)
        out.revising = self.tracker.revision_due
        return out

    def revise(self) -> list[dict[str, Any]]:
        """The corrections and measurements the last live batch left to solve."""
        try:
            update = self.tracker.revise()
        except Exception:  # a tracker bug must not lose the stream: the data is stored
            log.exception("tracker %s failed on trial %s", self.spec.tracker_name, self.trial_id)
            return []
        return self._revisions(update)

    def finish(self) -> Final:
        failed = None
        events = self.revise() if self.tracker.revision_due else []
        try:
            update = self.tracker.finish()
        except Exception as error:  # a tracker bug must not lose the trial: the data is stored
            log.exception("tracker %s failed to finish %s", self.spec.tracker_name, self.trial_id)
            update, failed = Update(poses=Poses.empty()), f"{type(error).__name__}: {error}"
        if len(update.poses):  # finish() gives no poses; kept for safety
            self.times.append(update.poses.t)
            self.start_frame.poses(update.poses)
        events += self._revisions(update)
        return Final(
            events=events,
            result=self._result(),
            measurements=self.measurements,
            orientation_source=self.tracker.orientation_source,
            final_position=self.position or [0.0, 0.0, 0.0],
            failed=failed,
        )

    @property
    def trial_id(self) -> str:
        return self.spec.trial_id

    # -- messages ---------------------------------------------------------------------------

    def _revisions(self, update: Update) -> list[dict[str, Any]]:
        self.builder.add(update)
        if not self.start_frame.ready or not (update.corrections or update.segments):
            return []
        times = self.all_times()
        out = [self._correction(c, times) for c in update.corrections]
        for segment in update.segments:
            message = self._measurement(segment, times)
            self.measurements.append({k: v for k, v in message.items() if k != "phone_id"})
            out.append(message)
        return out

    def _pose(
        self,
        seq: int,
        samples: Samples,
        poses: Poses,
        rate_hz: float,
        received_ms: float,
        note: str | None,
    ) -> str:
        n = len(poses)
        # Gravity-free acceleration in the start frame, for the plots (raw readings).
        force = quat.rotate_each(poses.orientation, samples.accelerometer[:n])
        force[:, 2] -= GRAVITY
        # Rounded by numpy, one rounding per precision, and encoded from plain lists: per
        # value in Python it would cost more than the tracker, and an array operation per
        # field costs as much as the tracker's rest test (non-finite gyro readings become
        # null). Columns: t, a, a_world, w (4 digits); position, velocity (5 digits).
        fine = np.empty((n, 10))
        fine[:, 0] = poses.t
        fine[:, 1:4] = samples.accelerometer[:n]
        fine[:, 4:7] = force
        fine[:, 7:10] = samples.gyroscope[:n]
        coarse = np.empty((n, 6))
        coarse[:, 0:3] = poses.position
        coarse[:, 3:6] = poses.velocity
        fine_rows = np.round(fine, 4).tolist()
        coarse_rows = np.round(coarse, 5).tolist()
        t = [row[0] for row in fine_rows]
        position = [row[0:3] for row in coarse_rows]
        velocity = [row[3:6] for row in coarse_rows]
        self.position = position[-1]
        return encode(
            {
                "type": "pose",
                "phone_id": self.spec.phone_id,
                "trial_id": self.trial_id,
                "tracker": self.spec.tracker_name,
                "seq": seq,
                "t": float(poses.t[-1]),
                "q": np.round(poses.orientation[-1], 6),
                "p": position[-1],
                "v": velocity[-1],
                "rest": bool(poses.rest[-1]),
                "point": self.spec.point,
                "path": [[row[0], *p] for row, p in zip(fine_rows, position, strict=True)],
                "series": {
                    "t": t,
                    "a": [row[1:4] for row in fine_rows],
                    "a_world": [row[4:7] for row in fine_rows],
                    "w": [row[7:10] for row in fine_rows],
                    "v": velocity,
                    "rest": poses.rest.astype(bool),
                },
                "rate_hz": round(rate_hz, 2),
                "server_ms": received_ms,
                "note": note,
            }
        )

    def _correction(self, correction: Correction, times: np.ndarray) -> dict[str, Any]:
        stop = correction.start + correction.position.shape[0]
        t = times[correction.start : stop]
        position = self.start_frame.position(correction.position)
        return {
            "type": "correction",
            "phone_id": self.spec.phone_id,
            "trial_id": self.trial_id,
            "tracker": self.spec.tracker_name,
            "from_t": round(float(t[0]), 4) if len(t) else None,
            "path": np.column_stack([np.round(t, 4), np.round(position[: len(t)], 5)]).tolist(),
        }

    def _measurement(self, segment: Segment, times: np.ndarray) -> dict[str, Any]:
        frame = self.start_frame
        displacement = frame.vector(segment.displacement)
        distance = float(np.linalg.norm(displacement))
        covariance = frame.covariance(segment.displacement_sigma)
        if np.all(np.isfinite(covariance)):
            distance_1sigma: float | None = distance_sigma(displacement, covariance)
            axes_sigma: list[float] | None = _round_list(
                np.sqrt(np.clip(np.diag(covariance), 0.0, None)), 5
            )
        else:
            distance_1sigma, axes_sigma = None, None
        unresolved = {} if segment.unresolved is None else {"unresolved": segment.unresolved}
        return {
            "type": "measurement",
            "phone_id": self.spec.phone_id,
            "trial_id": self.trial_id,
            **unresolved,
            "index": len(self.measurements),
            "t_start": round(float(times[segment.start]), 4),
            "t_end": round(float(times[segment.stop - 1]), 4),
            "distance_m": round(distance, 5),
            "distance_sigma_m": None if distance_1sigma is None else round(distance_1sigma, 5),
            "displacement_m": _round_list(displacement, 5),
            "displacement_sigma_m": axes_sigma,
            "path_length_m": round(float(segment.path_length), 5),
        }

    def _result(self) -> dict[str, Any]:
        """The finished trial as the phone shows it: distance, displacement, error."""
        built = self.builder.build()
        poses = self.start_frame.poses(built.poses) if len(built.poses) else built.poses
        if len(poses):
            steps = np.linalg.norm(np.diff(poses.position, axis=0), axis=1)
            distance = float(np.sum(steps))
            displacement = poses.position[-1] - poses.position[0]
            duration = float(poses.t[-1] - poses.t[0])
        else:
            distance, displacement, duration = 0.0, np.zeros(3), 0.0
        truth = self.spec.truth
        error: float | None = None
        if truth is not None:
            moved = float(np.linalg.norm(displacement))
            expected = truth["distance_m"] if truth["kind"] == "distance" else 2 * truth["radius_m"]
            error = abs(moved - expected)
        return {
            "tracker": self.spec.tracker_name,
            "distance_m": round(distance, 5),
            "displacement_m": _round_list(displacement, 5),
            "duration_s": round(duration, 3),
            "measurements": self.measurements,
            "truth": truth,
            "error_m": None if error is None else round(error, 5),
            "notes": self.tracker.notes,
            "heading": heading_text(self.tracker.heading_source, self.spec.q_reference),
            "point": self.spec.point,
            "lever_arm_m": self.spec.lever_arm,
        }


def _round_list(values: Any, digits: int) -> list[float]:
    return [round(float(v), digits) for v in values]


# -- engines ---------------------------------------------------------------------------------


class TrackingLost(Exception):
    """The worker holding a trial's tracker is gone; the trial must be rebuilt from storage."""


class Trackers(ABC):
    """Where live trials' trackers run. Calls for one trial are answered in the order made."""

    @abstractmethod
    def open(self, spec: TrialSpec) -> None:
        """Make a trial's tracker (its first update may follow at once)."""

    @abstractmethod
    async def update(
        self,
        trial_id: str,
        rows: list[dict[str, Any]] | Samples,
        *,
        seq: int | None = None,
        rate_hz: float = 0.0,
        received_ms: float = 0.0,
    ) -> Output:
        """Track a batch (wire rows) or stored samples (``seq`` None: a replay, no pose)."""

    @abstractmethod
    async def finish(self, trial_id: str) -> Final:
        """End a trial: its last revisions and result; the tracker is then dropped."""

    def start(self) -> None:  # noqa: B027 - engines without processes have nothing to start
        """Start workers, if any (called on the running event loop)."""

    def close(self) -> None:  # noqa: B027 - engines without processes have nothing to stop
        """Stop workers, if any."""

    @property
    def workers(self) -> int:
        return 0


def _samples(rows: list[dict[str, Any]] | Samples) -> Samples:
    return rows if isinstance(rows, Samples) else samples_from_rows(rows)


class InProcess(Trackers):
    """Every trial's tracker on the event loop."""

    def __init__(self) -> None:
        self._trials: dict[str, TrialTracking] = {}

    def open(self, spec: TrialSpec) -> None:
        self._trials[spec.trial_id] = TrialTracking(spec)

    async def update(
        self,
        trial_id: str,
        rows: list[dict[str, Any]] | Samples,
        *,
        seq: int | None = None,
        rate_hz: float = 0.0,
        received_ms: float = 0.0,
    ) -> Output:
        tracking = self._trials[trial_id]
        out = tracking.update(_samples(rows), seq=seq, rate_hz=rate_hz, received_ms=received_ms)
        if out.revising:  # on the event loop either way: at once, after the pose
            out.events += tracking.revise()
            out.revising = False
        return out

    async def finish(self, trial_id: str) -> Final:
        return self._trials.pop(trial_id).finish()


# The worker side: one loop per process, answering requests in the order they come.
_OPEN, _UPDATE, _FINISH = "open", "update", "finish"
# How an answer went: a call's result or error; a revision's messages or error (the revision
# a live update left, under the update's number).
_OK, _FAILED, _REVISED, _REVISION_FAILED = "ok", "failed", "revised", "revision_failed"
WORKER_NICENESS = 5  # how much lower a worker's CPU priority is than the server process's
# s a revision may wait while batches keep a worker busy (its phone's viewers get the move's
# correction and measurement that much later; its poses go on meanwhile)
REVISION_DELAY_S = 1.0
# s a revision runs before a batch that waits takes the worker's interpreter (its switch
# interval; the default 5 ms is longer than most solves)
REVISION_SLICE_S = 0.0005


def _serve(connection: Connection) -> None:
    """A worker process: trials by id; requests (id, op, trial_id, args) → (id, how, value),
    each answered as soon as it is done (the server sends its requests many to a write).

    A live update's pose is answered before its revision (a move's solve, milliseconds) is
    made. Revisions wait until no request does, at most REVISION_DELAY_S, and a trial's is
    made before its finish, a reopening or a replay. Its messages cover every pose the trial
    was sent so far, and go out before any later pose of it.

    A revision runs on a thread of its own (:class:`_Reviser`), so that batches arriving
    meanwhile do not wait for the solve: they take the interpreter from it every
    REVISION_SLICE_S. The trial under revision waits: its requests are held, in order, until
    the revision's answer is sent."""
    channel = socket.socket(fileno=os.dup(connection.fileno()))
    connection.close()
    channel.setblocking(True)
    _warm_up()
    settle_gc()
    with contextlib.suppress(OSError):
        # The server's own process moves every phone's messages: when both want a core, it
        # goes first, and the trackers take what is left.
        os.nice(WORKER_NICENESS)
    sys.setswitchinterval(REVISION_SLICE_S)
    trials: dict[str, TrialTracking] = {}
    # Trial → (the number of the update whose revision is due, since when), oldest first.
    later: dict[str, tuple[int, float]] = {}
    reader = _FrameReader()
    sending = threading.Lock()  # the channel's frames, whole, from either thread

    def send(answer: Any) -> None:
        frame = _frame(answer)
        with sending:
            channel.sendall(frame)

    reviser = _Reviser(send)
    requests_waiting = select.poll()
    requests_waiting.register(channel, select.POLLIN)
    anything = select.poll()  # a request, or the reviser done
    anything.register(channel, select.POLLIN)
    anything.register(reviser.done, select.POLLIN)
    held: list[Any] = []  # requests of the trial under revision, in order

    def revise_here(trial_id: str) -> None:
        number, _ = later.pop(trial_id)
        send(_revision(trials.get(trial_id), number))

    def serve(request: Any) -> None:
        number, op, trial_id, args = request
        live = op == _UPDATE and args[1] is not None
        if trial_id in later and not live:
            revise_here(trial_id)
        answer = _answer(trials, request)
        if answer is None:
            return
        value = answer[2]
        if isinstance(value, Output) and value.revising:
            if trial_id in later:
                value.revising = False  # the revision due already covers this batch
            else:
                later[trial_id] = (number, time.monotonic())
        send(answer)  # at once: a pose does not wait for others

    with contextlib.suppress(KeyboardInterrupt, OSError):  # Ctrl-C reaches the process group
        while True:
            if later and reviser.trial_id is None:
                oldest = next(iter(later))
                overdue = time.monotonic() - later[oldest][1] >= REVISION_DELAY_S
                if overdue or not _waiting(requests_waiting):
                    number, _ = later.pop(oldest)
                    reviser.start(oldest, trials.get(oldest), number)
            ready = {descriptor for descriptor, _ in anything.poll()}
            if reviser.done in ready:
                reviser.finished()
                for request in held:
                    serve(request)
                held.clear()
            if channel.fileno() not in ready:
                continue
            if not reader.receive(channel):
                return
            for request in reader.frames():
                if request is None:
                    return
                if request[2] == reviser.trial_id:
                    held.append(request)
                else:
                    serve(request)


def _revision(tracking: TrialTracking | None, number: int) -> tuple[int, str, Any]:
    """The answer of a revision: its messages, or what went wrong."""
    try:
        return (number, _REVISED, tracking.revise() if tracking is not None else [])
    except Exception as error:
        return (number, _REVISION_FAILED, f"{type(error).__name__}: {error}")


class _Reviser:
    """A worker's thread for revisions: one at a time, its answer sent from the thread, then
    ``done`` (a pipe's read end) readable for the worker's loop."""

    def __init__(self, send: Callable[[Any], None]) -> None:
        self._send = send
        self.trial_id: str | None = None  # the trial under revision
        self.done, self._signal = os.pipe()
        self._jobs: queue.SimpleQueue[tuple[TrialTracking | None, int]] = queue.SimpleQueue()
        threading.Thread(target=self._run, name="reviser", daemon=True).start()

    def start(self, trial_id: str, tracking: TrialTracking | None, number: int) -> None:
        self.trial_id = trial_id
        self._jobs.put((tracking, number))

    def finished(self) -> None:
        """On the worker's loop, once ``done`` is readable: the trial takes requests again."""
        os.read(self.done, 1)
        self.trial_id = None

    def _run(self) -> None:
        while True:
            tracking, number = self._jobs.get()
            try:
                self._send(_revision(tracking, number))
            except OSError:  # the channel is gone: the worker's loop ends too
                return
            finally:
                os.write(self._signal, b"x")


def _waiting(poller: select.poll) -> bool:
    """Has the server sent anything not read yet (or closed the channel)?"""
    return bool(poller.poll(0))


def _warm_up() -> None:
    """Track one simulated move before the first phone's: what a tracker imports or builds on
    first use (tens of milliseconds) is then not paid by a live batch."""
    from phonepose.core.simulate import simulate

    try:
        samples = simulate("line_30cm", seed=0).samples
        tracking = TrialTracking(
            TrialSpec(trial_id="warm-up", phone_id="warm-up", tracker_name=trackers.default_name())
        )
        for start in range(0, len(samples), 6):
            if tracking.update(samples.slice(start, start + 6), seq=start // 6).revising:
                tracking.revise()
        tracking.finish()
    except Exception:  # a warm-up that fails costs the first phone time, nothing else
        log.exception("tracker warm-up failed")


def _answer(trials: dict[str, TrialTracking], request: Any) -> Any:
    number, op, trial_id, args = request
    try:
        value: Any
        if op == _OPEN:
            trials[trial_id] = TrialTracking(args)
            return None  # no answer: the next call on this trial tells if it failed
        if op == _UPDATE:
            rows, seq, rate_hz, received_ms = args
            value = trials[trial_id].update(
                _samples(rows), seq=seq, rate_hz=rate_hz, received_ms=received_ms
            )
        elif op == _FINISH:
            value = trials.pop(trial_id).finish()
        else:
            raise ValueError(f"unknown request {op!r}")
        return (number, _OK, value)
    except Exception as error:
        return (number, _FAILED, f"{type(error).__name__}: {error}")


BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """A worker's numpy does its small matrix products on one thread: BLAS's own threads,
    one per core in every worker, spin while they wait and took whole milliseconds of CPU
    from the other processes at every move's smoothing (the environment is read once, when
    the worker's numpy loads; the server's own is left as it was)."""
    saved = {name: os.environ.get(name) for name in BLAS_THREAD_VARIABLES}
    for name in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(name, "1")
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


_HEADER = struct.Struct("!I")  # a frame: its length, then that many bytes of pickle


def _frame(value: Any) -> bytes:
    payload = pickle.dumps(value, protocol=pickle.HIGHEST_PROTOCOL)
    return _HEADER.pack(len(payload)) + payload


class _FrameReader:
    """Frames from a socket: received into one buffer kept between reads (a fresh buffer per
    read costs more than the read), each complete frame unpickled where it lies, and the bytes
    read dropped once per read, not once per frame."""

    def __init__(self) -> None:
        self._buffer = bytearray(1 << 16)
        self._start = 0  # the first byte not yet read as a frame
        self._end = 0  # the end of the bytes received

    def receive(self, channel: socket.socket) -> int:
        """Read what the socket has (blocking or not, as the socket is); 0 when it closed."""
        if self._end == len(self._buffer):
            self._make_room(len(self._buffer))
        with memoryview(self._buffer) as view:
            received = channel.recv_into(view[self._end :])
        self._end += received
        return received

    def frames(self) -> Iterator[Any]:
        """The complete frames received, unpickled, in order."""
        buffer = self._buffer
        while self._end - self._start >= _HEADER.size:
            (length,) = _HEADER.unpack_from(buffer, self._start)
            stop = self._start + _HEADER.size + length
            if stop > self._end:
                if stop - self._start > len(buffer):  # a frame larger than the buffer
                    self._make_room(stop - self._start)
                return
            with memoryview(buffer) as view:
                value = pickle.loads(view[self._start + _HEADER.size : stop])
            self._start = stop
            yield value
        if self._start == self._end:
            self._start = self._end = 0

    def _make_room(self, needed: int) -> None:
        """Move the unread bytes to the front, growing the buffer to hold ``needed`` bytes and
        more to come."""
        unread = self._buffer[self._start : self._end]
        size = len(self._buffer)
        while size < needed or size - len(unread) < size // 4:
            size *= 2
        if size != len(self._buffer):
            self._buffer = bytearray(size)
        self._buffer[: len(unread)] = unread
        self._start, self._end = 0, len(unread)


class _Worker:
    """The server's end of one worker: pickled frames over a socket pair, both ways without
    blocking the event loop (a frame that does not fit the socket's buffer waits in ours)."""

    def __init__(self, index: int) -> None:
        context = multiprocessing.get_context("spawn")  # no fork of a threaded event loop
        ours, theirs = socket.socketpair()
        child = Connection(os.dup(theirs.fileno()))
        theirs.close()
        self.process = context.Process(
            target=_serve, args=(child,), name=f"phonepose-tracker-{index}", daemon=True
        )
        with _single_threaded_blas():
            self.process.start()
        child.close()
        ours.setblocking(False)
        self._socket = ours
        self._reader = _FrameReader()
        self._unsent = bytearray()
        self._flush_soon = False  # a flush is scheduled
        self._writing = False  # waiting for the socket to take the rest
        self.trials: set[str] = set()
        self.pending: dict[int, asyncio.Future[Any]] = {}
        self.alive = True
        self._loop = asyncio.get_running_loop()
        self._loop.add_reader(ours.fileno(), self._readable)

    def call(self, op: str, number: int, trial_id: str, args: Any) -> asyncio.Future[Any] | None:
        if not self.alive:
            raise TrackingLost(f"the tracker worker of trial {trial_id} is gone")
        future: asyncio.Future[Any] | None = None
        if op != _OPEN:
            future = self.pending[number] = self._loop.create_future()
        self._unsent += _frame((number, op, trial_id, args))
        if not self._flush_soon and not self._writing:
            # Sent once the handlers that are ready have run: many batches, one write.
            self._flush_soon = True
            self._loop.call_soon(self._flush)
        return future

    def _flush(self) -> None:
        self._flush_soon = False
        if self._writing or not self._unsent or not self.alive:
            return
        try:
            sent = self._socket.send(self._unsent)
        except BlockingIOError:
            sent = 0
        except OSError:
            self._lost()
            return
        del self._unsent[:sent]
        if self._unsent:  # the socket's buffer is full: the rest when it drains
            self._writing = True
            self._loop.add_writer(self._socket.fileno(), self._writable)

    def _writable(self) -> None:
        try:
            sent = self._socket.send(self._unsent)
        except BlockingIOError:
            return
        except OSError:
            self._lost()
            return
        del self._unsent[:sent]
        if not self._unsent:
            self._writing = False
            self._loop.remove_writer(self._socket.fileno())

    def _readable(self) -> None:
        try:
            received = self._reader.receive(self._socket)
        except BlockingIOError:
            return
        except OSError:
            received = 0
        if not received:
            self._lost()
            return
        for number, how, value in self._reader.frames():
            future = self.pending.pop(number, None)
            if isinstance(value, Output) and value.revising:
                # Its revision comes in a frame of its own, under the same number.
                value.revision = self.pending[number] = self._loop.create_future()
            if future is None or future.done():
                continue
            if how in (_OK, _REVISED):
                future.set_result(value)
            else:
                future.set_exception(RuntimeError(value))

    def _lost(self) -> None:
        if not self.alive:
            return
        self.alive = False
        self._detach()
        log.error(
            "tracker worker %s stopped (exit code %s); its %d trials are rebuilt from storage",
            self.process.name,
            self.process.exitcode,
            len(self.trials),
        )
        for future in self.pending.values():
            if not future.done():
                future.set_exception(TrackingLost("the tracker worker stopped"))
        self.pending.clear()

    def _detach(self) -> None:
        with contextlib.suppress(Exception):
            self._loop.remove_reader(self._socket.fileno())
        with contextlib.suppress(Exception):
            self._loop.remove_writer(self._socket.fileno())

    def stop(self) -> None:
        if self.alive:
            self._detach()
            with contextlib.suppress(Exception):
                self._socket.setblocking(True)
                self._socket.settimeout(2.0)
                self._socket.sendall(bytes(self._unsent))
                self._socket.sendall(_frame(None))
        self.alive = False
        self.process.join(2.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(2.0)
        self._socket.close()


class WorkerPool(Trackers):
    """Trials spread over worker processes (the fewest trials first); one trial, one worker."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise ValueError("a worker pool needs at least one worker")
        self._size = workers
        self._workers: list[_Worker] = []
        self._of: dict[str, _Worker] = {}
        self._numbers = itertools.count()
        self._started = 0

    @property
    def workers(self) -> int:
        return self._size

    def start(self) -> None:
        while len(self._workers) < self._size:
            self._workers.append(_Worker(self._started))
            self._started += 1

    def _replace_dead(self) -> None:
        dead = [w for w in self._workers if not w.alive]
        for worker in dead:
            self._workers.remove(worker)
            with contextlib.suppress(Exception):
                worker.stop()
        if dead:
            self.start()

    def open(self, spec: TrialSpec) -> None:
        self._replace_dead()
        if not self._workers:
            self.start()
        worker = min(self._workers, key=lambda w: len(w.trials))
        worker.trials.add(spec.trial_id)
        self._of[spec.trial_id] = worker
        worker.call(_OPEN, next(self._numbers), spec.trial_id, spec)

    def _worker(self, trial_id: str) -> _Worker:
        worker = self._of.get(trial_id)
        if worker is None:
            raise TrackingLost(f"trial {trial_id} has no tracker")
        if not worker.alive:
            self._forget(trial_id)
            raise TrackingLost(f"the tracker worker of trial {trial_id} is gone")
        return worker

    def _forget(self, trial_id: str) -> None:
        worker = self._of.pop(trial_id, None)
        if worker is not None:
            worker.trials.discard(trial_id)

    async def update(
        self,
        trial_id: str,
        rows: list[dict[str, Any]] | Samples,
        *,
        seq: int | None = None,
        rate_hz: float = 0.0,
        received_ms: float = 0.0,
    ) -> Output:
        worker = self._worker(trial_id)
        future = worker.call(
            _UPDATE, next(self._numbers), trial_id, (rows, seq, rate_hz, received_ms)
        )
        assert future is not None
        try:
            output: Output = await future
        except TrackingLost:
            self._forget(trial_id)
            raise
        return output

    async def finish(self, trial_id: str) -> Final:
        worker = self._worker(trial_id)
        future = worker.call(_FINISH, next(self._numbers), trial_id, None)
        assert future is not None
        try:
            final: Final = await future
        finally:
            self._forget(trial_id)
        return final

    def close(self) -> None:
        for worker in self._workers:
            worker.stop()
        self._workers.clear()
        self._of.clear()


def default_workers() -> int:
    """One tracker worker per core beyond the one the server's own process uses, and at least
    two on two cores (at 100 phones one worker took less CPU per batch but gave no better
    latency, and its one core caps the phones a server takes); 0 on one core (the trackers then
    run in the server's process)."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    cores = cores or 1
    return 0 if cores < 2 else max(2, cores - 1)


def make(workers: int) -> Trackers:
    return WorkerPool(workers) if workers > 0 else InProcess()
