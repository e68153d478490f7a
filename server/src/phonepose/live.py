"""The live path: phones stream batches in, trackers run, viewers get poses out.

One :class:`Hub` per server. Each phone connection walks a small state machine
(:class:`Stage`); each accepted batch is stored by the archive *before* it is acknowledged,
then fed to the trial's tracker. Its poses (in the start frame) go to the phone and to every
viewer allowed to see it; when the tracker revises a finished move, a ``correction`` replaces
the provisional path, and the move's ``measurement`` (the tape measure) follows.

A viewer has a mailbox (:mod:`phonepose.live_viewers`): the latest pose per phone (a slow viewer
only ever misses old poses; it never slows a phone or the archive) and an ordered queue of the
rare messages that must not be dropped (corrections, measurements). The calibration a trial
applies, and the fit that ends a calibration trial, are in :mod:`phonepose.live_calibrations`.

Who sees what: with no access key configured the server is open (every viewer sees every
phone). With one, a viewer sees the phones paired with its session (:mod:`phonepose.pairing`),
or every phone when it gives the key. A phone is the device whose token it shows: a hello that
names a device the server knows, or a trial to resume, without that device's token is refused
(``bad_device_token``) and changes nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import math
import secrets
import time
import weakref
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import Any

import orjson
from starlette.websockets import WebSocket, WebSocketDisconnect, WebSocketState

from phonepose import protocol
from phonepose.archive import Archive, ArchiveError, TrialWriter, commit, commit_mode_available
from phonepose.core import lever_arm, trackers
from phonepose.core.calibration import AccelerometerCalibration
from phonepose.core.orientation import q_reference_of
from phonepose.core.samples import Samples
from phonepose.live_calibrations import (
    calibration_for,
    calibration_summary,
    current_calibration,
    fit_calibration,
    stored_calibration,
)
from phonepose.live_viewers import Viewer
from phonepose.pairing import Pairings
from phonepose.protocol import (
    Batch,
    Hello,
    Ping,
    ProtocolError,
    TrialStart,
    TrialStop,
    Visibility,
    Watch,
)
from phonepose.tracking import (
    Final,
    InProcess,
    Output,
    Trackers,
    TrackingLost,
    TrialSpec,
    encode,
)

log = logging.getLogger("phonepose.live")

ANNOUNCE_INTERVAL_MS = 1000.0  # ms between refreshes of the viewers' phone list while streaming
RATE_WINDOW = 2.0  # s of sample times over which the sample rate is measured
LATENCY_KEPT = 200_000  # batches whose arrival → broadcast time the hub keeps (a few minutes)
MAX_ERRORS = 50  # refused messages in a row before a phone is disconnected (close 4008)
# Wrong pair codes and refused device tokens on one connection before it is closed (4003).
MAX_CREDENTIAL_FAILURES = 5
# Devices welcomed since the server started that it remembers without a trial in the archive
# (a hello naming one must show its token); beyond this the oldest are forgotten.
MAX_KNOWN_DEVICES = 100_000
REAP_INTERVAL_S = 1.0  # s between checks for timed-out phones and abandoned trials
# Threads that write and fsync batches: on the event loop a disk's stall would stall every
# connection. With one fsync per trial, an fsync takes milliseconds and the file system
# commits concurrent ones together, so a round spreads them over a few threads; with one
# syncfs per round (the default on Linux), one thread writes them all and syncs once.
STORAGE_THREADS = 16
COMMIT_THREADS = 8  # storage threads one commit round spreads its per-trial fsyncs over

CLOSE_PROTOCOL_VERSION = 4002
CLOSE_FORBIDDEN = 4003
CLOSE_TOO_MANY_ERRORS = 4008
CLOSE_TIMEOUT = 4010
CLOSE_SERVER_FULL = 4013


@dataclass(frozen=True)
class LiveLimits:
    """Limits of the live path (the README's settings table gives the why of each)."""

    max_messages_per_s: float = 50.0  # per connection, sustained; bursts of twice that pass
    max_phones: int = 250  # phones connected or holding an open trial
    phone_timeout_s: float = 20.0  # s without any message before a phone's socket is closed
    resume_window_s: float = 300.0  # s a disconnected phone's trial waits to be resumed
    max_batch_samples: int = protocol.MAX_SAMPLES_PER_BATCH  # samples in one batch
    # s between commit rounds: each writes and fsyncs what every phone sent since the last,
    # then acknowledges it (a ping or a trial_stop does not wait for the next round).
    commit_interval_s: float = 0.2
    # How a round makes its batches durable (archive.commit): "filesystem", one syncfs of the
    # archive's file system (Linux; elsewhere "file"), or "file", one fsync per trial.
    commit_sync: str = "filesystem"


def _now_ms() -> float:
    return time.time() * 1000.0


class Stage(enum.Enum):
    AWAITING_HELLO = "awaiting_hello"
    READY = "ready"


class RateLimit:
    """A token bucket: ``rate`` messages a second sustained, bursts of ``2 · rate``."""

    def __init__(self, rate: float) -> None:
        self.rate = rate
        self.capacity = 2.0 * rate
        self.tokens = self.capacity
        self.last = time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.capacity, self.tokens + (now - self.last) * self.rate)
        self.last = now
        if self.tokens < 1.0:
            return False
        self.tokens -= 1.0
        return True


@dataclass
class Trial:
    """An open trial: its archive writer and how far it got. Its tracker is the hub's
    :class:`~phonepose.tracking.Trackers` engine's to run (in a worker process, usually)."""

    writer: TrialWriter
    spec: TrialSpec
    kind: str
    truth: dict[str, Any] | None = None
    calibration_id: str | None = None
    stated_width_m: float | None = None  # m, kind lever_arm: the phone's width as the user gave it
    hidden_intervals: list[list[float | None]] = field(default_factory=list)
    next_seq: int = 0
    samples: int = 0
    last_t: float | None = None
    last_pose: str | None = None  # the last pose message, encoded
    synced_seq: int = -1  # the last batch fsynced and acknowledged
    synced_samples: int = 0  # samples stored up to it
    sync_failed: bool = False  # the last commit of this trial's batches failed
    # Sends the revision (a move's solve) a batch's pose went out before, when the tracker
    # has made it (the trial's poses go on meanwhile; the trial's end waits for it).
    revising: asyncio.Task[None] | None = None

    @property
    def trial_id(self) -> str:
        trial_id: str = self.writer.trial_id
        return trial_id

    @property
    def tracker_name(self) -> str:
        return self.spec.tracker_name


@dataclass
class Phone:
    """What the server knows of a phone; it outlives a connection, so a trial can resume."""

    phone_id: str
    user_agent: str = ""
    label: str = ""
    socket: WebSocket | None = None
    trial: Trial | None = None
    sample_times: deque[float] = field(default_factory=lambda: deque(maxlen=1000))
    disconnected_at: float | None = None  # time.monotonic() of the last disconnect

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
            "kind": self.trial.kind if self.trial else None,
            # What the trial's OS orientation is (trial_start.q_reference): where its heading
            # comes from once q arrives.
            "q_reference": self.trial.spec.q_reference if self.trial else None,
            "rate_hz": round(self.rate_hz, 2),
            "samples": self.trial.samples if self.trial else 0,
        }


class Hub:
    def __init__(
        self,
        archive: Archive,
        *,
        default_tracker: str | None = None,
        pairings: Pairings | None = None,
        access_key: str | None = None,
        phone_url: str = "",
        limits: LiveLimits | None = None,
        tracking: Trackers | None = None,
    ) -> None:
        self.archive = archive
        # Where trials' trackers run: worker processes (the server's) or this event loop.
        self.tracking = tracking if tracking is not None else InProcess()
        self.default_tracker = default_tracker or trackers.default_name()
        if self.default_tracker not in trackers.names():
            raise ValueError(f"unknown tracker {self.default_tracker!r}")
        self.pairings = pairings if pairings is not None else Pairings()
        self.access_key = access_key or None
        self.phone_url = phone_url  # the phone page's URL, without the pair code
        self.limits = limits or LiveLimits()
        wanted = self.limits.commit_sync
        self._commit_mode = wanted if commit_mode_available(wanted) else "file"
        self.phones: dict[str, Phone] = {}
        # Devices welcomed since start-up, oldest first (a dict as an ordered set): with the
        # phones and the archive's trials, the devices whose hello must carry their token.
        self._known_devices: dict[str, None] = {}
        self.viewers: set[Viewer] = set()
        self._audiences: dict[str, list[Viewer]] = {}  # phone → viewers it goes to (a cache)
        self._storage = ThreadPoolExecutor(STORAGE_THREADS, thread_name_prefix="phonepose-store")
        # Group commit (see _commit_rounds), per event loop: a server has one; a test client
        # may run each connection on its own.
        self._commit_states: weakref.WeakKeyDictionary[asyncio.AbstractEventLoop, _Commits] = (
            weakref.WeakKeyDictionary()
        )
        self.announced_ms = 0.0  # server clock of the last phones message
        # (arrival, ms from a batch's arrival to its pose's broadcast) of recent batches: what
        # `phonepose bench load` reads at /api/live/latency.
        self.broadcasts: deque[tuple[float, float]] = deque(maxlen=LATENCY_KEPT)

    # -- access ----------------------------------------------------------------------------

    @property
    def open_access(self) -> bool:
        """No access key configured: every viewer sees every phone."""
        return self.access_key is None

    def key_valid(self, key: str | None) -> bool:
        if self.access_key is None or not key:
            return False
        return secrets.compare_digest(key.encode(), self.access_key.encode())

    def token_phones(self, token: str | None) -> set[str] | None:
        """The phones a viewer token may see (None: the token is unknown)."""
        if not token:
            return None
        session = self.pairings.by_token(token)
        return None if session is None else set(session.phones)

    # -- viewers ---------------------------------------------------------------------------

    def phones_message(self, viewer: Viewer | None = None) -> dict[str, Any]:
        phones = [
            p.summary()
            for p in self.phones.values()
            if viewer is None or viewer.may_see(p.phone_id)
        ]
        return {"type": "phones", "phones": phones}

    def _announce(self) -> None:
        """Every viewer's phone list, from one summary per phone (a viewer filters by set)."""
        self.announced_ms = _now_ms()
        summaries = [p.summary() for p in self.phones.values()]
        everything = {"type": "phones", "phones": summaries}
        # A paired viewer's list in the hub's order, from its own few phones: filtering every
        # summary for every viewer was 10,000 checks a second with 100 of each.
        order = {summary["phone_id"]: k for k, summary in enumerate(summaries)}
        for viewer in self.viewers:
            if viewer.sees_all:
                viewer.post_phones(everything)
            else:
                mine = sorted(order[p] for p in viewer.session.phones if p in order)
                viewer.post_phones({"type": "phones", "phones": [summaries[k] for k in mine]})

    def _viewer_welcome(self, viewer: Viewer) -> dict[str, Any]:
        code = viewer.session.code
        return {
            "type": "viewer_welcome",
            "viewer_token": viewer.session.token,
            "pair_code": code,
            "phone_url": f"{self.phone_url}?pair={code}" if self.phone_url else "",
            "access": "all" if viewer.sees_all else "paired",
        }

    async def serve_viewer(self, socket: WebSocket) -> None:
        await socket.accept()
        token = socket.query_params.get("token")
        key = socket.query_params.get("key")
        if key and not self.open_access and not self.key_valid(key):
            await socket.send_text(
                encode(
                    {"type": "error", "code": "bad_key", "message": "the access key is not valid"}
                )
            )
            await socket.close(CLOSE_FORBIDDEN, "the access key is not valid")
            return
        session = self.pairings.session(token)
        viewer = Viewer(socket, session, sees_all=self.open_access or self.key_valid(key))
        self.viewers.add(viewer)
        self._audiences_changed()
        await socket.send_text(encode(self._viewer_welcome(viewer)))
        viewer.post_phones(self.phones_message(viewer))
        for phone in self.phones.values():
            trial = phone.trial
            if trial and trial.last_pose and viewer.may_see(phone.phone_id):
                # Where the phone is now; its path so far comes with the trial's replay.
                pose = {**orjson.loads(trial.last_pose), "path": [], "series": _empty_series()}
                viewer.post_pose(phone.phone_id, trial.trial_id, encode(pose))
        pump = asyncio.create_task(viewer.pump())
        limit = RateLimit(self.limits.max_messages_per_s)
        try:
            while True:
                text = await socket.receive_text()
                try:
                    if not limit.allow():
                        raise ProtocolError("rate_limited", "too many messages; slow down")
                    message = protocol.parse_viewer_message(text)
                except ProtocolError as error:
                    await socket.send_text(encode(error.to_message()))
                    continue
                if isinstance(message, Watch):
                    viewer.watching = set(message.phone_ids)
                    self._audiences_changed()
                elif isinstance(message, Ping):
                    viewer.post_event({"type": "pong", "id": message.id})
        except WebSocketDisconnect:
            pass
        finally:
            self.viewers.discard(viewer)
            self._audiences_changed()
            pump.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await pump

    def _audience(self, phone_id: str) -> list[Viewer]:
        """The viewers a phone's messages go to; cached until viewers, watches or pairings
        change (with a hundred of each, asking every viewer at every batch costs more than
        the tracker)."""
        found = self._audiences.get(phone_id)
        if found is None:
            found = self._audiences[phone_id] = [v for v in self.viewers if v.wants(phone_id)]
        return found

    def _audiences_changed(self) -> None:
        self._audiences.clear()

    def _post_events(self, phone: Phone, messages: list[dict[str, Any]]) -> None:
        """Corrections and measurements to the phone's viewers, after the poses they revise."""
        if messages:
            for viewer in self._audience(phone.phone_id):
                for message in messages:
                    viewer.post_event(message)

    # -- phones ----------------------------------------------------------------------------

    async def serve_phone(self, socket: WebSocket) -> None:
        await socket.accept()
        stage = Stage.AWAITING_HELLO
        phone: Phone | None = None
        errors_in_a_row = 0
        credential_failures = 0  # wrong pair codes and refused device tokens
        limit = RateLimit(self.limits.max_messages_per_s)
        try:
            while True:
                try:
                    # (a timeout scope, not wait_for: that makes a task per message)
                    async with asyncio.timeout(self.limits.phone_timeout_s):
                        text = await socket.receive_text()
                except TimeoutError:
                    log.info(
                        "phone %s sent nothing for %g s",
                        phone and phone.phone_id,
                        self.limits.phone_timeout_s,
                    )
                    await socket.close(CLOSE_TIMEOUT, "no message within the timeout")
                    return
                try:
                    if not limit.allow():
                        raise ProtocolError(
                            "rate_limited",
                            f"more than {self.limits.max_messages_per_s:g} messages a second; "
                            "batch samples together",
                        )
                    message, data = protocol.parse_phone_message_and_data(text)
                    if isinstance(message, Hello):
                        phone = await self._hello(message, socket, phone)
                        stage = Stage.READY
                        paired = self._pair(message, phone)
                        await socket.send_text(encode(self._welcome(phone, paired=paired)))
                        self._announce()
                        if message.pair is not None and not paired:
                            raise ProtocolError(
                                "unknown_pair_code",
                                f"no viewer shows the code {message.pair}; "
                                "open the phone link from the viewer again",
                            )
                    elif isinstance(message, Ping):
                        if phone is not None and phone.trial is not None:
                            await self._synced(phone.trial)  # a pong follows the acks before it
                        await socket.send_text(encode({"type": "pong", "id": message.id}))
                    elif phone is None or stage is not Stage.READY:
                        raise ProtocolError("not_ready", "send hello first")
                    elif isinstance(message, TrialStart):
                        await socket.send_text(encode(await self._start_trial(phone, message)))
                        self._announce()
                    elif isinstance(message, Batch):
                        await self._batch(phone, message, data["samples"])
                    elif isinstance(message, TrialStop):
                        await self._stop_trial(phone)
                        self._announce()
                    elif isinstance(message, Visibility):
                        self._visibility(phone, message)
                    errors_in_a_row = 0
                except ProtocolError as error:
                    errors_in_a_row += 1
                    if error.code in ("unknown_pair_code", protocol.BAD_DEVICE_TOKEN):
                        credential_failures += 1
                        # (Its words name the device id, never a token: ids are not secrets.)
                        log.warning("hello refused (%s): %s", error.code, error.message)
                    await socket.send_text(encode(error.to_message()))
                    if error.code == "protocol_version":
                        await socket.close(CLOSE_PROTOCOL_VERSION, "unsupported protocol version")
                        return
                    if error.code == "server_full":
                        await socket.close(CLOSE_SERVER_FULL, "too many phones on this server")
                        return
                    if credential_failures >= MAX_CREDENTIAL_FAILURES:
                        await socket.close(
                            CLOSE_FORBIDDEN, "too many wrong pair codes or device tokens"
                        )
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
                if phone.trial is None and self.phones.get(phone.phone_id) is phone:
                    del self.phones[phone.phone_id]  # nothing to resume: off the viewers' lists
                self._announce()
            if socket.application_state is not WebSocketState.DISCONNECTED:
                with contextlib.suppress(Exception):
                    await socket.close()

    def _active_phones(self) -> int:
        return sum(1 for p in self.phones.values() if p.socket is not None or p.trial is not None)

    async def _hello(self, message: Hello, socket: WebSocket, current: Phone | None) -> Phone:
        # Before anything changes: a refused hello leaves the phone it named, its connection
        # and its trial as they were (and this connection as it was).
        self._check_device_token(message)
        phone = self.phones.get(message.device_id)
        joining = phone is None or (phone.socket is None and phone.trial is None)
        if joining and self._active_phones() >= self.limits.max_phones:
            raise ProtocolError(
                "server_full",
                f"this server already serves {self.limits.max_phones} phones; try later",
            )
        if phone is None:
            phone = Phone(phone_id=message.device_id)
            self.phones[phone.phone_id] = phone
        if current is not None and current is not phone:
            current.socket = None
        phone.user_agent = message.user_agent
        phone.label = message.label
        phone.socket = socket
        phone.disconnected_at = None
        self._remember_device(phone.phone_id)
        if phone.trial is None and message.trial_id is not None:
            await self._resume(phone, message.trial_id)
        return phone

    def _check_device_token(self, message: Hello) -> None:
        """A device the server knows, or one resuming a trial, must show the token its welcome
        gave (compared in constant time); a new device gets one in its welcome."""
        device_id = message.device_id
        if self.pairings.device_token_valid(device_id, message.device_token):
            return
        if message.device_token is None and not self._device_known(device_id):
            return
        said = "a wrong" if message.device_token is not None else "no"
        raise ProtocolError(
            protocol.BAD_DEVICE_TOKEN,
            f"device {device_id} is known to this server and this hello has {said} device "
            "token for it; a phone without its token says hello as a new device",
        )

    def _device_known(self, device_id: str) -> bool:
        """Has this device a live session, a welcome since start-up, or trials or a current
        calibration in the archive? (An archive that cannot say counts as yes.)"""
        if device_id in self.phones or device_id in self._known_devices:
            return True
        try:
            return self.archive.knows_device(device_id)
        except ArchiveError as error:
            log.warning("device %s: the archive cannot say if it is known: %s", device_id, error)
            return True

    def _remember_device(self, device_id: str) -> None:
        self._known_devices.pop(device_id, None)
        self._known_devices[device_id] = None  # the newest last
        while len(self._known_devices) > MAX_KNOWN_DEVICES:
            del self._known_devices[next(iter(self._known_devices))]

    async def _resume(self, phone: Phone, trial_id: str) -> None:
        """After a server restart: continue the phone's interrupted trial where it stopped.

        The tracker is brought to the same state by replaying the stored samples, so the
        trial's poses, corrections and measurements go on as if nothing had happened.
        """
        try:
            meta = self.archive.resumable_trial(phone.phone_id)
            if meta is None or meta["trial_id"] != trial_id:
                return
            writer = self.archive.reopen(trial_id)
            recording = self.archive.recording(trial_id)
            calibration = stored_calibration(self.archive, meta.get("calibration_id"))
            arm = self._stored_lever_arm(meta.get("calibration_id"), str(meta.get("kind")))
        except ArchiveError as error:
            log.warning("trial %s of %s not resumed: %s", trial_id, phone.phone_id, error)
            return
        name = str(meta.get("tracker") or self.default_tracker)
        if name not in trackers.names():
            name = self.default_tracker
        truth = meta.get("truth")
        trial = Trial(
            writer=writer,
            spec=_spec(
                trial_id, phone.phone_id, name, calibration, truth, arm, q_reference_of(meta)
            ),
            kind=str(meta.get("kind") or "trial"),
            truth=truth if isinstance(truth, dict) else None,
            calibration_id=meta.get("calibration_id"),
            hidden_intervals=list(meta.get("hidden_intervals") or []),
            next_seq=writer.next_seq,
            samples=writer.samples,
            synced_seq=writer.next_seq - 1,  # what the archive holds after a restart is on disk
            synced_samples=writer.samples,
            last_t=writer.last_t,
        )
        phone.trial = trial
        await self._track(phone, trial, recording.samples if len(recording.samples) else None)
        log.info("trial %s resumed by %s at batch %d", trial_id, phone.phone_id, trial.next_seq)

    async def _track(
        self, phone: Phone, trial: Trial, stored: Samples | None, *, quiet: bool = False
    ) -> None:
        """Give a trial a tracker, brought to where the stored samples leave it (a replay:
        its revisions go to viewers, unless ``quiet``, when they had them already)."""
        self.tracking.open(trial.spec)
        if stored is None:
            return
        try:
            output = await self.tracking.update(trial.trial_id, stored)
        except Exception:
            log.exception("tracker %s failed replaying %s", trial.tracker_name, trial.trial_id)
            return
        if not quiet:
            self._post_events(phone, output.events)

    def _pair(self, message: Hello, phone: Phone) -> bool:
        self._audiences_changed()
        if message.pair is None:
            return self.pairings.paired(phone.phone_id)
        return self.pairings.join(message.pair, phone.phone_id) is not None

    def _welcome(self, phone: Phone, *, paired: bool) -> dict[str, Any]:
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
            "calibration": current_calibration(self.archive, phone.phone_id),
            "paired": paired,
            # The phone's credential for its own calibrations over REST (X-Phonepose-Device).
            "device_token": self.pairings.device_token(phone.phone_id),
        }

    async def _start_trial(self, phone: Phone, message: TrialStart) -> dict[str, Any]:
        name = message.tracker or self.default_tracker
        if name not in trackers.names():
            raise ProtocolError(
                "unknown_tracker", f"no tracker {name!r}; known: {', '.join(trackers.names())}"
            )
        calibration_id, calibration = calibration_for(self.archive, phone.phone_id, message)
        try:
            arm = self._stored_lever_arm(calibration_id, message.kind)
        except ArchiveError:
            arm = None
        if phone.trial is not None:
            await self._close_trial(phone, status="complete")
        truth = message.truth.model_dump() if message.truth is not None else None
        try:
            writer = self.archive.create(
                phone_id=phone.phone_id,
                user_agent=phone.user_agent,
                label=phone.label,
                name=message.name,
                kind=message.kind,
                tracker=name,
                tracker_version=trackers.version(name),
                truth=truth,
                calibration_id=calibration_id,
                hidden_intervals=[],
                q_reference=message.q_reference,
            )
        except ArchiveError as error:
            raise ProtocolError("storage", str(error)) from None
        phone.trial = Trial(
            writer=writer,
            spec=_spec(
                writer.trial_id, phone.phone_id, name, calibration, truth, arm, message.q_reference
            ),
            kind=message.kind,
            truth=truth,
            calibration_id=calibration_id,
            stated_width_m=message.phone_width_m,
        )
        await self._track(phone, phone.trial, None)
        phone.sample_times.clear()
        log.info("trial %s started by %s (%s)", writer.trial_id, phone.phone_id, name)
        return {
            "type": "trial_started",
            "trial_id": writer.trial_id,
            "tracker": name,
            "kind": message.kind,
            "calibration_id": calibration_id,
            "point": phone.trial.spec.point,
        }

    def _visibility(self, phone: Phone, message: Visibility) -> None:
        trial = phone.trial
        if trial is None:
            return
        intervals = trial.hidden_intervals
        if message.hidden:
            if not intervals or intervals[-1][1] is not None:
                intervals.append([message.t, None])
        elif intervals and intervals[-1][1] is None:
            intervals[-1][1] = message.t
        try:
            trial.writer.update_meta(hidden_intervals=intervals, was_hidden=True)
        except ArchiveError as error:
            raise ProtocolError("storage", str(error)) from None

    def _stored_lever_arm(self, calibration_id: Any, kind: str) -> list[float] | None:
        """The lever arm a trial's calibration carries; none for the fits' own recordings."""
        if not isinstance(calibration_id, str) or kind in ("calibration", "lever_arm"):
            return None
        offset = lever_arm.offset_of(self.archive.calibration(calibration_id))
        return None if offset is None else [float(v) for v in offset]

    def _fit_lever_arm(
        self, phone: Phone, trial: Trial
    ) -> tuple[dict[str, Any] | None, str | None]:
        """The sensor's position from the corner turns, stored with the device's calibration
        (a copy of the current one, or of none, with ``lever_arm`` added)."""
        try:
            recording = self.archive.recording(trial.trial_id)
            current = (
                self.archive.calibration(trial.calibration_id) if trial.calibration_id else None
            )
        except ArchiveError as error:
            return None, f"the recording cannot be read: {error}"
        samples = recording.samples
        model = (
            AccelerometerCalibration.identity()
            if current is None
            else AccelerometerCalibration.from_json(current["model"])
        )
        try:
            fit = lever_arm.fit_lever_arm(
                samples.t,
                model.apply(samples.accelerometer),
                samples.gyroscope,
                stated_width=trial.stated_width_m,
            )
        except lever_arm.LeverArmError as error:
            return None, str(error)
        created = int(_now_ms())
        if current is None:
            summary = calibration_summary(model, device_id=phone.phone_id, created_ms=created)
            summary["verdict"] = "none"
            summary["verdict_text"] = "no accelerometer calibration (the lever arm only)"
        else:
            summary = {
                k: v for k, v in current.items() if k not in ("calibration_id", "created_ms")
            }
            summary["created_ms"] = created
        summary["lever_arm"] = {**fit.to_json(), "text": lever_arm.describe(fit)}
        summary["lever_arm_trial_id"] = trial.trial_id
        try:
            summary["calibration_id"] = self.archive.save_calibration(phone.phone_id, summary)
        except ArchiveError as error:
            return None, f"the lever arm could not be stored: {error}"
        return summary, None

    async def _final(self, phone: Phone, trial: Trial) -> Final:
        """The tracker's last word on a trial; rebuilt from storage if its worker is gone."""
        for attempt in range(2):
            try:
                return await self.tracking.finish(trial.trial_id)
            except TrackingLost:
                if attempt == 0:
                    await self._track(phone, trial, self._stored(trial), quiet=True)
            except Exception as error:  # a tracker bug must not lose the trial: it is stored
                log.exception("tracker %s failed to finish %s", trial.tracker_name, trial.trial_id)
                return _no_final(trial, f"{type(error).__name__}: {error}")
        return _no_final(trial, "the tracker's worker stopped twice")

    def _stored(self, trial: Trial) -> Samples | None:
        try:
            trial.writer.flush()  # what is queued, so the recording read back has it
            samples = self.archive.recording(trial.trial_id).samples
        except ArchiveError as error:
            log.error("trial %s cannot be read back: %s", trial.trial_id, error)
            return None
        return samples if len(samples) else None

    async def _close_trial(self, phone: Phone, *, status: str) -> dict[str, Any]:
        trial = phone.trial
        assert trial is not None
        phone.trial = None
        with contextlib.suppress(ArchiveError):  # (close() says what failed)
            trial.writer.flush()  # what is queued, before a calibration is fitted from the file
        final = await self._final(phone, trial)
        await self._revisions_sent(trial)
        self._post_events(phone, final.events)
        meta = trial.writer.meta
        first, last = meta.get("first_t"), meta.get("last_t")
        duration = (last - first) if first is not None and last is not None else 0.0
        stopped: dict[str, Any] = {
            "type": "trial_stopped",
            "trial_id": trial.trial_id,
            "samples": trial.writer.samples,  # stored (not a refused write)
            "duration_s": duration,
            "kind": trial.kind,
        }
        fields: dict[str, Any] = {}
        if trial.kind in ("calibration", "lever_arm"):
            if trial.kind == "calibration":
                calibration, problem = fit_calibration(self.archive, phone.phone_id, trial.trial_id)
            else:
                calibration, problem = self._fit_lever_arm(phone, trial)
            stopped["calibration"] = calibration
            stopped["calibration_error"] = problem
            fields["calibration_result_id"] = calibration and calibration["calibration_id"]
            fields["calibration_error"] = problem
        else:
            stopped["result"] = final.result
            fields["result"] = {k: v for k, v in final.result.items() if k != "measurements"}
            fields["measurements"] = final.measurements
        try:
            trial.writer.close(
                status=status,
                duration_s=duration,
                final_position_m=final.final_position,
                orientation_source=final.orientation_source,
                **fields,
            )
        except ArchiveError as error:
            log.error("trial %s: %s", trial.trial_id, error)
        log.info("trial %s %s: %d samples", trial.trial_id, status, trial.writer.samples)
        return stopped

    async def _stop_trial(self, phone: Phone) -> None:
        if phone.trial is None:
            raise ProtocolError("not_ready", "no trial is open")
        await self._synced(phone.trial)  # the last acks before trial_stopped
        if phone.trial is None:
            raise ProtocolError("not_ready", "no trial is open")
        await self._send_phone(phone, await self._close_trial(phone, status="complete"))

    async def _send_phone(self, phone: Phone, message: dict[str, Any]) -> None:
        if phone.socket is not None:
            with contextlib.suppress(Exception):
                await phone.socket.send_text(encode(message))

    async def _batch(
        self, phone: Phone, batch: Batch, raw: list[dict[str, Any]] | None = None
    ) -> None:
        """Store, acknowledge, track and broadcast one batch; ``raw`` is its samples as the
        phone sent them (validated), stored as they are."""
        trial = phone.trial
        if trial is None:
            raise ProtocolError("not_ready", "start a trial before sending batches", seq=batch.seq)
        socket = phone.socket
        assert socket is not None
        if len(batch.samples) > self.limits.max_batch_samples:
            raise ProtocolError(
                "batch_too_large",
                f"batch {batch.seq} has {len(batch.samples)} samples; this server takes at most "
                f"{self.limits.max_batch_samples}: split it",
                seq=batch.seq,
            )
        if batch.seq < trial.next_seq:
            # Already stored (a resend after a lost ack): acknowledge again, store nothing.
            if batch.seq <= trial.synced_seq:
                await socket.send_text(
                    encode(
                        {"type": "ack", "seq": trial.synced_seq, "samples": trial.synced_samples}
                    )
                )
            else:
                self._sync_soon(phone, trial)  # its ack comes with the fsync under way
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
        if raw is None:
            raw = [sample.model_dump(exclude_none=True) for sample in batch.samples]
        try:
            # Queued now (counted at once); the next commit round writes and fsyncs it with
            # whatever else arrives meanwhile, and it is acknowledged only then.
            trial.writer.append(batch.seq, raw, received_ms=int(received), sync=False)
        except ArchiveError as error:
            raise ProtocolError("storage", str(error), seq=batch.seq) from None
        trial.next_seq = batch.seq + 1
        trial.samples += len(batch.samples)
        trial.last_t = batch.samples[-1].t
        phone.sample_times.extend(s.t for s in batch.samples)
        while phone.sample_times and phone.sample_times[0] < trial.last_t - RATE_WINDOW:
            phone.sample_times.popleft()
        self._sync_soon(phone, trial)
        if received - self.announced_ms >= ANNOUNCE_INTERVAL_MS:
            # Viewers' phone lists carry sample counts and rates: refresh them now and then
            # (once a second for all phones, not once per phone).
            self._announce()
        # The batch is in the archive's queue: whatever the tracker does now, it is kept.
        try:
            output = await self.tracking.update(
                trial.trial_id, raw, seq=batch.seq, rate_hz=phone.rate_hz, received_ms=received
            )
        except TrackingLost:
            # Its worker stopped: a new one replays what is stored (this batch included);
            # this batch's pose is skipped, the next one's is sent.
            if phone.trial is trial:
                await self._track(phone, trial, self._stored(trial), quiet=True)
            return
        except Exception:
            log.exception("tracker %s failed on trial %s", trial.tracker_name, trial.trial_id)
            return
        await self._broadcast(phone, trial, socket, output, received)
        if output.revision is not None:
            trial.revising = asyncio.create_task(
                self._revised(phone, trial, socket, output.revision)
            )

    async def _revised(
        self,
        phone: Phone,
        trial: Trial,
        socket: WebSocket,
        revision: asyncio.Future[list[dict[str, Any]]],
    ) -> None:
        """The revision a batch's pose went out before (the worker makes it when no batch
        waits, within a second): its corrections and measurements to the phone and its
        viewers. They come before any later pose of the trial: the worker sends them first,
        and the futures of its answers resolve in the order it sent them."""
        try:
            events = await revision
        except TrackingLost:
            return  # the trial is rebuilt from storage at its next batch
        except Exception:
            log.exception("tracker %s failed on trial %s", trial.tracker_name, trial.trial_id)
            return
        with contextlib.suppress(Exception):  # the phone may be gone: its viewers are not
            for message in events:
                await socket.send_text(encode(message))
        self._post_events(phone, events)

    async def _revisions_sent(self, trial: Trial) -> None:
        """Wait until the revision a pose went out before (if any) is sent."""
        task = trial.revising
        if task is not None:
            trial.revising = None
            await task

    async def _broadcast(
        self, phone: Phone, trial: Trial, socket: WebSocket, output: Output, received: float
    ) -> None:
        """A batch's pose to the phone and its viewers (the same text), then its revisions."""
        if output.failed is not None:
            log.error("tracker %s, trial %s: %s", trial.tracker_name, trial.trial_id, output.failed)
        if output.pose is not None:
            trial.last_pose = output.pose
            for viewer in self._audience(phone.phone_id):
                viewer.post_pose(phone.phone_id, trial.trial_id, output.pose)
        with contextlib.suppress(Exception):  # the phone may be gone: its viewers are not
            if output.pose is not None:
                await socket.send_text(output.pose)  # written to the phone's connection
                self.broadcasts.append((received, _now_ms() - received))
            for message in output.events:
                await socket.send_text(encode(message))
        self._post_events(phone, output.events)

    def _commits(self) -> _Commits:
        loop = asyncio.get_running_loop()
        state = self._commit_states.get(loop)
        if state is None:
            state = self._commit_states[loop] = _Commits()
        return state

    def _sync_soon(self, phone: Phone, trial: Trial) -> None:
        state = self._commits()
        state.dirty[trial.trial_id] = (phone, trial)
        if state.committer is None or state.committer.done():
            state.committer = asyncio.create_task(self._commit_rounds(state))

    async def _commit_rounds(self, state: _Commits) -> None:
        """Group commit across phones: batches are acknowledged only once on disk, but one
        round of fsyncs covers every batch every phone wrote since the last round.

        Rounds are at least ``commit_interval_s`` apart (unless a ping or a stop waits for its
        acks) and their fsyncs run on a few storage threads together: a hundred phones cost
        a few rounds a second, not a thousand fsyncs and thread hand-offs. The pose of a batch
        never waits for any of it.
        """
        loop = asyncio.get_running_loop()
        while state.dirty:
            wait = state.committed_at + self.limits.commit_interval_s - loop.time()
            if wait > 0 and not state.hurry:
                await state.gather(wait)
                continue
            state.committed_at = loop.time()
            if state.round_done is None or state.round_done.done():
                state.round_done = loop.create_future()
            done = state.round_done
            batch = [
                (phone, trial, trial.next_seq - 1, trial.samples)
                for phone, trial in state.dirty.values()
            ]
            state.dirty.clear()
            writers = [trial.writer for _, trial, _, _ in batch]
            mode = self._commit_mode
            threads = 1 if mode == "filesystem" else COMMIT_THREADS
            shares = [writers[k::threads] for k in range(min(threads, len(writers)))]
            problems: dict[int, str] = {}
            for found in await asyncio.gather(
                *(
                    loop.run_in_executor(self._storage, commit, self.archive, share, mode)
                    for share in shares
                )
            ):
                problems.update(found)
            for phone, trial, target, samples in batch:
                problem = problems.get(id(trial.writer))
                if problem is not None:
                    trial.sync_failed = True
                    if not trial.writer.closed:
                        await self._storage_failed(phone, trial, problem)
                elif target > trial.synced_seq:
                    trial.sync_failed = False
                    trial.synced_seq, trial.synced_samples = target, samples
                    await self._send_phone(
                        phone, {"type": "ack", "seq": target, "samples": samples}
                    )
            done.set_result(None)

    async def _storage_failed(self, phone: Phone, trial: Trial, problem: str) -> None:
        """The disk refused batches already tracked: the trial goes back to what the file
        holds (the phone sends the rest again: they were not acknowledged) and its tracker
        is rebuilt from there."""
        writer = trial.writer
        dropped = writer.next_seq  # the first batch not stored
        if dropped <= trial.next_seq - 1:
            trial.next_seq, trial.samples, trial.last_t = (
                writer.next_seq,
                writer.samples,
                writer.last_t,
            )
            error = ProtocolError("storage", problem, seq=dropped)
            await self._send_phone(phone, error.to_message())
            if phone.trial is trial:
                with contextlib.suppress(Exception):  # its state counted the dropped batches
                    await self.tracking.finish(trial.trial_id)
                await self._track(phone, trial, self._stored(trial), quiet=True)
        else:  # the write went through; the fsync failed: the trial takes no more batches
            error = ProtocolError("storage", problem, seq=trial.next_seq - 1)
            await self._send_phone(phone, error.to_message())

    async def _synced(self, trial: Trial) -> None:
        """Wait until every written batch of the trial is fsynced and acknowledged (or its
        commit failed: the phone was told)."""
        state = self._commits()
        state.hurry += 1
        try:
            while (
                trial.synced_seq < trial.next_seq - 1
                and not trial.writer.closed
                and state.committer is not None
                and not state.committer.done()
            ):
                if state.gathering is not None and not state.gathering.done():
                    state.gathering.set_result(None)  # no more gathering: commit now
                if state.round_done is None or state.round_done.done():
                    await asyncio.sleep(0)  # the round is about to begin
                    continue
                await asyncio.shield(state.round_done)
                if trial.sync_failed:
                    return
        finally:
            state.hurry -= 1

    # -- housekeeping ----------------------------------------------------------------------

    async def reap(self) -> None:
        """Close trials whose phone has been gone past the resume window; forget idle phones."""
        now = time.monotonic()
        changed = False
        for phone_id, phone in list(self.phones.items()):
            if phone.socket is not None or phone.disconnected_at is None:
                continue
            if now - phone.disconnected_at < self.limits.resume_window_s:
                continue
            if phone.trial is not None:
                log.info("phone %s gone; closing trial %s", phone_id, phone.trial.trial_id)
                await self._close_trial(phone, status="complete")
            if phone.socket is None and self.phones.get(phone_id) is phone:
                del self.phones[phone_id]  # (unless it came back while its trial closed)
                changed = True
        if changed:
            self._announce()

    async def run_reaper(self) -> None:
        while True:
            await asyncio.sleep(REAP_INTERVAL_S)
            try:
                await self.reap()
            except Exception:
                log.exception("reaper failed")

    def latency(self, since_ms: float = 0.0) -> dict[str, Any]:
        """Arrival → broadcast of the batches that arrived since ``since_ms`` (server clock)."""
        values = [ms for arrived, ms in self.broadcasts if arrived >= since_ms]
        figures: dict[str, Any] = {"batches": len(values), "tracker_workers": self.tracking.workers}
        if values:
            ordered = sorted(values)
            for q in (50, 90, 99, 99.9):
                index = min(len(ordered) - 1, round(q / 100 * (len(ordered) - 1)))
                figures[f"p{q:g}_ms"] = round(ordered[index], 3)
            figures["max_ms"] = round(ordered[-1], 3)
        return figures

    def start(self) -> None:
        """On the running event loop, before serving: start the tracker workers."""
        self.tracking.start()

    async def close_all(self, *, status: str = "interrupted") -> None:
        """Server shutdown: close every open trial, keeping what was stored."""
        for phone in list(self.phones.values()):
            if phone.trial is not None:
                await self._close_trial(phone, status=status)
        self._storage.shutdown(wait=True)
        self.tracking.close()


class _Commits:
    """The group commit's state on one event loop."""

    def __init__(self) -> None:
        self.dirty: dict[str, tuple[Phone, Trial]] = {}  # trials written since the last round
        self.committer: asyncio.Task[None] | None = None
        self.committed_at = -math.inf  # event-loop time the last round began
        self.gathering: asyncio.Future[None] | None = None  # set while a round waits
        self.round_done: asyncio.Future[None] | None = None  # resolved as each round ends
        self.hurry = 0  # waiters (a ping, a stop) that want their acks now

    async def gather(self, seconds: float) -> None:
        """Let batches gather for one round, unless someone waits for their acks."""
        loop = asyncio.get_running_loop()
        self.gathering = waiter = loop.create_future()
        timer = loop.call_later(seconds, _settle, waiter)
        try:
            await waiter
        finally:
            timer.cancel()
            self.gathering = None


def _settle(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_result(None)


def _spec(
    trial_id: str,
    phone_id: str,
    tracker_name: str,
    calibration: AccelerometerCalibration | None,
    truth: dict[str, Any] | None,
    arm: list[float] | None = None,
    q_reference: str | None = None,
) -> TrialSpec:
    return TrialSpec(
        lever_arm=arm,
        q_reference=q_reference,
        trial_id=trial_id,
        phone_id=phone_id,
        tracker_name=tracker_name,
        gain=None if calibration is None else calibration.gain.tolist(),
        bias=None if calibration is None else calibration.bias.tolist(),
        calibration_method=None if calibration is None else calibration.method,
        truth=truth,
    )


def _no_final(trial: Trial, problem: str) -> Final:
    """A trial whose tracker could not finish: the result says nothing was tracked."""
    result = {
        "tracker": trial.tracker_name,
        "distance_m": 0.0,
        "displacement_m": [0.0, 0.0, 0.0],
        "duration_s": 0.0,
        "measurements": [],
        "truth": trial.truth,
        "error_m": None,
        "point": trial.spec.point,
        "lever_arm_m": trial.spec.lever_arm,
    }
    position = orjson.loads(trial.last_pose)["p"] if trial.last_pose else [0.0, 0.0, 0.0]
    return Final([], result, [], "unknown", position, failed=problem)


def _empty_series() -> dict[str, list[Any]]:
    return {"t": [], "a": [], "a_world": [], "w": [], "v": [], "rest": []}
