"""The live path: phones stream batches in, trackers run, viewers get poses out.

One :class:`Hub` per server. Each phone connection walks a small state machine
(:class:`PhoneState`); each accepted batch is stored by the archive *before* it is
acknowledged, then fed to the trial's tracker, whose poses (in the start frame) go to the
phone and to every viewer watching it. A viewer has a one-slot mailbox per phone, so a slow
viewer only ever misses old poses; it never slows a phone or the archive.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from starlette.websockets import WebSocket, WebSocketDisconnect

from phonepose import protocol
from phonepose.archive import Archive, ArchiveError, TrialWriter
from phonepose.core import trackers
from phonepose.core.samples import Samples
from phonepose.core.trackers.base import StartFrame, Tracker
from phonepose.protocol import Batch, Hello, Ping, ProtocolError, TrialStart, TrialStop, Watch

log = logging.getLogger("phonepose.live")

ANNOUNCE_INTERVAL_MS = 1000.0  # ms between refreshes of the viewers' phone list while streaming
RATE_WINDOW = 2.0  # s of sample times over which the sample rate is measured
PATH_POINTS_LIMIT = 4000  # path points kept in a slow viewer's mailbox before old ones go
MAX_ERRORS = 50  # refused messages in a row before a phone is disconnected (close 4008)
CLOSE_PROTOCOL_VERSION = 4002
CLOSE_TOO_MANY_ERRORS = 4008


def _now_ms() -> float:
    return time.time() * 1000.0


def samples_from_batch(batch: Batch) -> Samples:
    """Validated wire samples → arrays (NaN where the phone sent null)."""
    nan3 = [np.nan] * 3
    nan4 = [np.nan] * 4
    rows = batch.samples
    return Samples.create(
        t=np.array([s.t for s in rows]),
        accelerometer=np.array([s.a for s in rows]),
        gyroscope=np.array([s.w if s.w is not None else nan3 for s in rows]),
        os_orientation=np.array([s.q if s.q is not None else nan4 for s in rows]),
        linear_acceleration=np.array([s.la if s.la is not None else nan3 for s in rows]),
    )


class Stage(enum.Enum):
    AWAITING_HELLO = "awaiting_hello"
    READY = "ready"


@dataclass
class Trial:
    writer: TrialWriter
    tracker: Tracker
    tracker_name: str
    kind: str
    start_frame: StartFrame = field(default_factory=StartFrame)
    next_seq: int = 0
    samples: int = 0
    last_t: float | None = None
    last_pose: dict[str, Any] | None = None

    @property
    def trial_id(self) -> str:
        return self.writer.trial_id


@dataclass
class Phone:
    """What the server knows of a phone; it outlives a connection, so a trial can resume."""

    phone_id: str
    user_agent: str = ""
    label: str = ""
    socket: WebSocket | None = None
    trial: Trial | None = None
    sample_times: deque[float] = field(default_factory=lambda: deque(maxlen=1000))
    disconnected_at: float | None = None
    announced_ms: float = 0.0  # server clock of the last phones message about this phone

    @property
    def rate_hz(self) -> float:
        times = self.sample_times
        if len(times) < 2 or times[-1] <= times[0]:
            return 0.0
        return (len(times) - 1) / (times[-1] - times[0])

    def summary(self) -> dict[str, Any]:
        return {
            "phone_id": self.phone_id,
            "label": self.label,
            "user_agent": self.user_agent,
            "connected": self.socket is not None,
            "trial_id": self.trial.trial_id if self.trial else None,
            "tracker": self.trial.tracker_name if self.trial else None,
            "rate_hz": round(self.rate_hz, 2),
            "samples": self.trial.samples if self.trial else 0,
        }


class Viewer:
    """A viewer connection with a mailbox: the latest message per phone, sent when it can."""

    def __init__(self, socket: WebSocket) -> None:
        self.socket = socket
        self.watching: set[str] = set()  # empty: every phone
        self._poses: dict[str, dict[str, Any]] = {}
        self._phones: dict[str, Any] | None = None
        self._wake = asyncio.Event()

    def wants(self, phone_id: str) -> bool:
        return not self.watching or phone_id in self.watching

    def post_phones(self, message: dict[str, Any]) -> None:
        self._phones = message
        self._wake.set()

    def post_pose(self, message: dict[str, Any]) -> None:
        phone_id = message["phone_id"]
        waiting = self._poses.get(phone_id)
        if waiting is not None and waiting["trial_id"] == message["trial_id"]:
            # Not yet sent: replace the pose, keep the path so the drawn path has no gap.
            path = waiting["path"] + message["path"]
            message = {**message, "path": path[-PATH_POINTS_LIMIT:]}
        self._poses[phone_id] = message
        self._wake.set()

    async def pump(self) -> None:
        """Send what the mailbox holds until the connection ends."""
        while True:
            await self._wake.wait()
            self._wake.clear()
            if self._phones is not None:
                message, self._phones = self._phones, None
                await self.socket.send_json(message)
            while self._poses:
                phone_id = next(iter(self._poses))
                await self.socket.send_json(self._poses.pop(phone_id))


class Hub:
    def __init__(self, archive: Archive, *, default_tracker: str | None = None) -> None:
        self.archive = archive
        self.default_tracker = default_tracker or trackers.default_name()
        if self.default_tracker not in trackers.names():
            raise ValueError(f"unknown tracker {self.default_tracker!r}")
        self.phones: dict[str, Phone] = {}
        self.viewers: set[Viewer] = set()

    # -- viewers ---------------------------------------------------------------------------

    def phones_message(self) -> dict[str, Any]:
        return {"type": "phones", "phones": [p.summary() for p in self.phones.values()]}

    def _announce(self) -> None:
        message = self.phones_message()
        for viewer in self.viewers:
            viewer.post_phones(message)

    async def serve_viewer(self, socket: WebSocket) -> None:
        await socket.accept()
        viewer = Viewer(socket)
        self.viewers.add(viewer)
        viewer.post_phones(self.phones_message())
        for phone in self.phones.values():
            if phone.trial and phone.trial.last_pose:
                viewer.post_pose({**phone.trial.last_pose, "path": []})
        pump = asyncio.create_task(viewer.pump())
        try:
            while True:
                text = await socket.receive_text()
                try:
                    message = protocol.parse_viewer_message(text)
                except ProtocolError as error:
                    await socket.send_json(error.to_message())
                    continue
                if isinstance(message, Watch):
                    viewer.watching = set(message.phone_ids)
                elif isinstance(message, Ping):
                    await socket.send_json({"type": "pong", "id": message.id})
        except WebSocketDisconnect:
            pass
        finally:
            self.viewers.discard(viewer)
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await pump

    # -- phones ----------------------------------------------------------------------------

    async def serve_phone(self, socket: WebSocket) -> None:
        await socket.accept()
        stage = Stage.AWAITING_HELLO
        phone: Phone | None = None
        errors_in_a_row = 0
        try:
            while True:
                text = await socket.receive_text()
                try:
                    message = protocol.parse_phone_message(text)
                    if isinstance(message, Hello):
                        phone = self._hello(message, socket, phone)
                        stage = Stage.READY
                        await socket.send_json(self._welcome(phone))
                        self._announce()
                    elif isinstance(message, Ping):
                        await socket.send_json({"type": "pong", "id": message.id})
                    elif phone is None or stage is not Stage.READY:
                        raise ProtocolError("not_ready", "send hello first")
                    elif isinstance(message, TrialStart):
                        await socket.send_json(self._start_trial(phone, message))
                        self._announce()
                    elif isinstance(message, Batch):
                        await self._batch(phone, message)
                    elif isinstance(message, TrialStop):
                        await socket.send_json(self._stop_trial(phone))
                        self._announce()
                    errors_in_a_row = 0
                except ProtocolError as error:
                    errors_in_a_row += 1
                    await socket.send_json(error.to_message())
                    if error.code == "protocol_version":
                        await socket.close(CLOSE_PROTOCOL_VERSION, "unsupported protocol version")
                        return
                    if errors_in_a_row >= MAX_ERRORS:
                        await socket.close(CLOSE_TOO_MANY_ERRORS, "too many refused messages")
                        return
        except WebSocketDisconnect:
            pass
        finally:
            if phone is not None and phone.socket is socket:
                phone.socket = None
                phone.disconnected_at = time.monotonic()
                self._announce()

    def _hello(self, message: Hello, socket: WebSocket, current: Phone | None) -> Phone:
        phone = self.phones.get(message.device_id)
        if phone is None:
            phone = Phone(phone_id=message.device_id)
            self.phones[phone.phone_id] = phone
        if current is not None and current is not phone:
            current.socket = None
        phone.user_agent = message.user_agent
        phone.label = message.label
        phone.socket = socket
        phone.disconnected_at = None
        return phone

    def _welcome(self, phone: Phone) -> dict[str, Any]:
        trial = phone.trial
        return {
            "type": "welcome",
            "protocol": protocol.PROTOCOL_VERSION,
            "phone_id": phone.phone_id,
            "trackers": trackers.names(),
            "tracker": self.default_tracker,
            "server_time_ms": _now_ms(),
            # An open trial of this phone (it reconnected): resume it from next_seq.
            "trial": (
                {"trial_id": trial.trial_id, "next_seq": trial.next_seq, "kind": trial.kind}
                if trial
                else None
            ),
        }

    def _start_trial(self, phone: Phone, message: TrialStart) -> dict[str, Any]:
        name = message.tracker or self.default_tracker
        if name not in trackers.names():
            raise ProtocolError(
                "unknown_tracker", f"no tracker {name!r}; known: {', '.join(trackers.names())}"
            )
        if phone.trial is not None:
            self._close_trial(phone, status="complete")
        try:
            writer = self.archive.create(
                phone_id=phone.phone_id,
                user_agent=phone.user_agent,
                label=phone.label,
                name=message.name,
                kind=message.kind,
                tracker=name,
            )
        except ArchiveError as error:
            raise ProtocolError("storage", str(error)) from None
        phone.trial = Trial(
            writer=writer, tracker=trackers.create(name), tracker_name=name, kind=message.kind
        )
        phone.sample_times.clear()
        log.info("trial %s started by %s (%s)", writer.trial_id, phone.phone_id, name)
        return {
            "type": "trial_started",
            "trial_id": writer.trial_id,
            "tracker": name,
            "kind": message.kind,
        }

    def _close_trial(self, phone: Phone, *, status: str) -> dict[str, Any]:
        trial = phone.trial
        assert trial is not None
        phone.trial = None
        meta = trial.writer.meta
        first, last = meta.get("first_t"), meta.get("last_t")
        duration = (last - first) if first is not None and last is not None else 0.0
        final = trial.last_pose["p"] if trial.last_pose else [0.0, 0.0, 0.0]
        try:
            trial.writer.close(
                status=status,
                duration_s=duration,
                final_position_m=final,
                orientation_source=trial.tracker.orientation_source,
            )
        except ArchiveError as error:
            log.error("trial %s: %s", trial.trial_id, error)
        log.info("trial %s %s: %d samples", trial.trial_id, status, trial.samples)
        return {
            "type": "trial_stopped",
            "trial_id": trial.trial_id,
            "samples": trial.samples,
            "duration_s": duration,
        }

    def _stop_trial(self, phone: Phone) -> dict[str, Any]:
        if phone.trial is None:
            raise ProtocolError("not_ready", "no trial is open")
        return self._close_trial(phone, status="complete")

    async def _batch(self, phone: Phone, batch: Batch) -> None:
        trial = phone.trial
        if trial is None:
            raise ProtocolError("not_ready", "start a trial before sending batches", seq=batch.seq)
        socket = phone.socket
        assert socket is not None
        if batch.seq < trial.next_seq:
            # Already stored (a resend after a lost ack): acknowledge again, store nothing.
            await socket.send_json({"type": "ack", "seq": batch.seq, "samples": trial.samples})
            return
        if batch.seq > trial.next_seq:
            raise ProtocolError(
                "out_of_order",
                f"expected batch {trial.next_seq}, got {batch.seq}",
                seq=batch.seq,
                extra={"expected_seq": trial.next_seq},
            )
        if trial.last_t is not None and batch.samples[0].t <= trial.last_t:
            raise ProtocolError(
                "time_backwards",
                f"batch {batch.seq} starts at t={batch.samples[0].t} s, not after the last "
                f"stored sample (t={trial.last_t} s)",
                seq=batch.seq,
            )
        received = _now_ms()
        raw = [sample.model_dump(exclude_none=True) for sample in batch.samples]
        try:
            trial.writer.append(batch.seq, raw, received_ms=int(received))
        except ArchiveError as error:
            raise ProtocolError("storage", str(error), seq=batch.seq) from None
        trial.next_seq = batch.seq + 1
        trial.samples += len(batch.samples)
        trial.last_t = batch.samples[-1].t
        phone.sample_times.extend(s.t for s in batch.samples)
        while phone.sample_times and phone.sample_times[0] < trial.last_t - RATE_WINDOW:
            phone.sample_times.popleft()
        await socket.send_json({"type": "ack", "seq": batch.seq, "samples": trial.samples})
        if received - phone.announced_ms >= ANNOUNCE_INTERVAL_MS:
            # Viewers' phone lists carry the sample count and rate: refresh them now and then.
            phone.announced_ms = received
            self._announce()
        pose = self._track(phone, trial, batch, received)
        if pose is not None:
            await socket.send_json(pose)
            for viewer in self.viewers:
                if viewer.wants(phone.phone_id):
                    viewer.post_pose(pose)

    def _track(
        self, phone: Phone, trial: Trial, batch: Batch, received: float
    ) -> dict[str, Any] | None:
        try:
            update = trial.tracker.update(samples_from_batch(batch))
        except Exception:  # a tracker bug must not lose the stream; the data is already stored
            log.exception("tracker %s failed on trial %s", trial.tracker_name, trial.trial_id)
            return None
        poses = trial.start_frame.poses(update.poses)
        if not len(poses):
            return None
        pose = {
            "type": "pose",
            "phone_id": phone.phone_id,
            "trial_id": trial.trial_id,
            "tracker": trial.tracker_name,
            "seq": batch.seq,
            "t": float(poses.t[-1]),
            "q": [round(float(v), 6) for v in poses.orientation[-1]],
            "p": [round(float(v), 5) for v in poses.position[-1]],
            "v": [round(float(v), 5) for v in poses.velocity[-1]],
            "rest": bool(poses.rest[-1]),
            "path": [
                [round(float(t), 4), *(round(float(v), 5) for v in p)]
                for t, p in zip(poses.t, poses.position, strict=True)
            ],
            "rate_hz": round(phone.rate_hz, 2),
            "server_ms": received,
        }
        trial.last_pose = pose
        return pose

    def close_all(self, *, status: str = "interrupted") -> None:
        """Server shutdown: close every open trial, keeping what was stored."""
        for phone in self.phones.values():
            if phone.trial is not None:
                self._close_trial(phone, status=status)
