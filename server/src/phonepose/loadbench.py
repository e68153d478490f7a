"""``phonepose bench load``: many simulated phones, each with a paired viewer, on a real server.

The benchmark starts ``phonepose serve`` as its own process (HTTP only, free loopback port,
temporary archive and state folder), then runs N phones and N viewers over real WebSockets on
127.0.0.1. Each viewer connects first and shows a pair code; its phone says hello with that code
(so the two are paired, as a phone that scanned the viewer's QR code), starts a trial and
streams simulated samples (:mod:`phonepose.core.simulate`, phone-grade errors) at 60 Hz, six
samples a batch every 100 ms, phones spread evenly over the 100 ms. The viewer watches its
phone only. The server has an access key (``--key``, else a random one); viewers give it only
with ``--key``, so by default each sees only the phone paired with it.

What it measures, over the streaming time after a warm-up:

- ``p50_ms`` / ``p99_ms``: from a batch's arrival at the server (``server_ms`` in the pose,
  the server's clock) to the viewer's receipt of that pose (the same machine's clock);
- ``broadcast_p50_ms`` / ``broadcast_p99_ms``: from the arrival to the phone's receipt of its
  own pose, which the server sends just before it posts the pose to the viewers;
- ``end_to_end_p99_ms``: from the phone's send to the viewer's receipt;
- ``lost``: samples sent but not in the archive at the end (each phone's trial is read back
  over REST after it stopped), and ``acked`` / ``archived`` beside ``sent``;
- ``cpu_percent``: the server process's CPU time over the streaming time (100 = one core),
  ``peak_rss_mb`` its peak resident memory (``VmHWM``), both from ``/proc``;
- ``phones``: the phones that streamed to the end with every batch acknowledged and no
  error or close from the server (``phones_requested`` is N).

The load generator runs on the same cores as the server, at a lower CPU priority
(``CLIENT_NICENESS``); ``client_cpu_percent`` says how much it took. Its connections are
:mod:`phonepose.wsclient`'s, which hand each message to a callback as it is parsed (a general
client library took half again as much CPU, all of it the server's to lose). Above 100 phones
it is split over several processes so that it is not the bottleneck.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import functools
import json
import math
import multiprocessing
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from collections import Counter, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import orjson

from phonepose import wsclient
from phonepose.runtime import run as fast_loop
from phonepose.runtime import settle_gc

LOOPBACK = "127.0.0.1"
BATCH_SAMPLES = 6  # samples per batch: 60 Hz in batches every 100 ms, as the phone page sends
BATCH_INTERVAL_S = 0.1  # s between a phone's batches
PHONES_PER_WORKER = 100  # phones (and their viewers) one load-generating process drives
# How much lower the load generator's CPU priority is than the server's (whose tracker workers
# are at +5): the simulated phones take the CPU the server leaves, as phones on their own
# hardware take none of it. At 0 they took the cores from the tracker workers, whose backlog
# then made the tail: in 5 runs of 100 phones alternated with runs at 0, each run at 10 had
# its p99 2-5 ms lower (the server's own arrival-to-broadcast timing 4-6 ms lower).
CLIENT_NICENESS = 10
SERVER_START_TIMEOUT_S = 30.0
SETUP_TIMEOUT_S = 60.0  # s for every phone and viewer to connect, pair and start its trial
DRAIN_TIMEOUT_S = 15.0  # s after the last batch for acks and trial_stopped to arrive
WARM_UP_S = 1.0  # s of streaming left out of the latency figures (trackers settle, caches fill)
# s over which the phones join, one after another, as a class's phones do (in lockstep all
# join at once). The figures are over the `seconds` after every phone has joined and streamed
# WARM_UP_S.
RAMP_S = 5.0
GOLDEN = 0.6180339887498949  # spreads the phones' send instants evenly, whatever their number
STREAM_SETUP_S = 0.25  # s to simulate one stream (before the phones connect)
STREAMS = 20  # simulated streams (seeds) the phones share: each phone starts its own way
TRAJECTORIES = ("l_shape", "semicircle", "line_1m", "figure8_tilt", "line_30cm")
JSON_KEYS = ("phones", "samples_per_s", "p50_ms", "p99_ms", "lost", "cpu_percent", "peak_rss_mb")


def _now_ms() -> float:
    return time.time() * 1000.0


def _wire(message: dict[str, Any]) -> str:
    """A message as a phone page sends it: compact JSON (the load generator's CPU is the
    server's machine's CPU too, so it encodes and decodes as cheaply as it can)."""
    return orjson.dumps(message).decode()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind((LOOPBACK, 0))
        port: int = probe.getsockname()[1]
        return port


# -- the simulated stream ------------------------------------------------------------------


class Stream:
    """Wire samples of one simulated phone: trajectories one after another, as long as needed."""

    def __init__(self, seed: int) -> None:
        from phonepose.core import simulate

        self.rows: list[dict[str, Any]] = []
        self.starts: list[int] = []  # the row each trajectory (each begins at rest) starts at
        offset = 10.0  # s; a page's event time does not start at 0
        for k, name in enumerate(TRAJECTORIES):
            self.starts.append(len(self.rows))
            samples = simulate.simulate(name, seed=seed * 10 + k).samples
            t = samples.t - samples.t[0] + offset
            for i in range(len(t)):
                row: dict[str, Any] = {
                    "t": round(float(t[i]), 6),
                    "a": [round(float(v), 4) for v in samples.accelerometer[i]],
                    "w": [round(float(v), 5) for v in samples.gyroscope[i]],
                }
                q = samples.os_orientation[i]
                if np.all(np.isfinite(q)):
                    row["q"] = [float(v) for v in q / np.linalg.norm(q)]
                self.rows.append(row)
            offset = float(t[-1]) + 1.0 / 60.0
        self.period = offset - 10.0  # s of samples before the stream starts over

    def batch(self, seq: int, start: int = 0) -> list[dict[str, Any]]:
        """Batch ``seq`` of a phone that began at row ``start`` (a trajectory's first)."""
        out = []
        n = len(self.rows)
        first = start + seq * BATCH_SAMPLES
        for index in range(first, first + BATCH_SAMPLES):
            cycle, i = divmod(index, n)
            row = self.rows[i]
            out.append({**row, "t": round(row["t"] + cycle * self.period, 6)} if cycle else row)
        return out


# -- one phone and its viewer --------------------------------------------------------------


@dataclass
class PhoneRun:
    index: int
    phone_id: str
    trial_id: str | None = None
    sent: int = 0  # samples
    acked: int = 0  # samples, the last ack's count
    batches_sent: int = 0
    acked_seq: int = -1
    last_ack_s: float = 0.0  # wall clock (time.time) of the last ack
    begin_s: float = 0.0  # wall clock of the first batch
    stopped_samples: int | None = None
    send_ms: dict[int, float] = field(default_factory=dict)  # seq → client clock at send
    broadcast_ms: list[float] = field(default_factory=list)
    viewer_ms: list[float] = field(default_factory=list)
    end_to_end_ms: list[float] = field(default_factory=list)
    viewer_poses: int = 0
    errors: Counter[str] = field(default_factory=Counter)
    closed_by_server: str | None = None
    warm_until_ms: float = 0.0


class _Inbox:
    """What one connection receives, each message parsed on arrival (with the time it came):
    during set-up kept until :meth:`expect` asks for its type, then given to ``handle``."""

    def __init__(self) -> None:
        self.handle: Callable[[dict[str, Any], float], None] | None = None
        self.connection: wsclient.Connection | None = None
        self._kept: deque[dict[str, Any]] = deque()
        self._waiting: tuple[str, asyncio.Future[dict[str, Any]]] | None = None

    def __call__(self, data: bytes) -> None:
        now = _now_ms()
        message: dict[str, Any] = orjson.loads(data)
        if self.handle is not None:
            self.handle(message, now)
            return
        self._kept.append(message)
        if self._waiting is not None:
            self._take()

    async def expect(self, kind: str, timeout: float) -> dict[str, Any]:
        """The next message of this type (an error message instead raises)."""
        assert self.connection is not None
        future: asyncio.Future[dict[str, Any]] = asyncio.get_running_loop().create_future()
        self._waiting = (kind, future)
        self._take()
        closed = self.connection.closed
        waits: set[asyncio.Future[Any]] = {future, closed}
        try:
            await asyncio.wait(waits, timeout=timeout, return_when=asyncio.FIRST_COMPLETED)
        finally:
            self._waiting = None
        if future.done():
            return future.result()
        if closed.done():
            code, reason = closed.result()
            raise RuntimeError(f"server closed the connection ({code} {reason}) before {kind}")
        raise TimeoutError(f"no {kind} within {timeout:g} s")

    def _take(self) -> None:
        assert self._waiting is not None
        kind, future = self._waiting
        while self._kept and not future.done():
            message = self._kept.popleft()
            if message.get("type") == kind:
                future.set_result(message)
            elif message.get("type") == "error":
                future.set_exception(RuntimeError(f"server refused: {message}"))


async def _open(
    url: str, connections: contextlib.AsyncExitStack
) -> tuple[wsclient.Connection, _Inbox]:
    """A connection and its inbox, closed (closing handshake) when ``connections`` is."""
    inbox = _Inbox()
    # No keepalive pings (a browser sends none either), no extensions.
    connection = inbox.connection = await wsclient.connect(url, inbox, SETUP_TIMEOUT_S)
    connections.push_async_callback(connection.close)
    return connection, inbox


def _viewer_message(run: PhoneRun, message: dict[str, Any], now: float) -> None:
    if message.get("type") != "pose" or message.get("phone_id") != run.phone_id:
        return
    run.viewer_poses += 1
    sent = run.send_ms.get(message["seq"])
    if sent is None or sent < run.warm_until_ms:
        return
    run.viewer_ms.append(now - message["server_ms"])
    run.end_to_end_ms.append(now - sent)


def _phone_message(
    run: PhoneRun, stopped: asyncio.Event, message: dict[str, Any], now: float
) -> None:
    kind = message.get("type")
    if kind == "ack":
        run.acked = max(run.acked, int(message["samples"]))
        run.acked_seq = max(run.acked_seq, int(message["seq"]))
        run.last_ack_s = now / 1000.0
    elif kind == "pose":
        sent = run.send_ms.get(message["seq"])
        if sent is not None and sent >= run.warm_until_ms:
            run.broadcast_ms.append(now - message["server_ms"])
    elif kind == "error":
        run.errors[str(message.get("code"))] += 1
    elif kind == "trial_stopped":
        run.stopped_samples = int(message.get("samples", 0))
        stopped.set()


def _phone_closed(run: PhoneRun, stopped: asyncio.Event, code: int, reason: str) -> None:
    """The phone's connection ended: a close from the server other than normal is counted."""
    if code not in (1000, wsclient.ABNORMAL_CLOSURE):
        run.closed_by_server = f"{code} {reason}".strip()
    stopped.set()


async def _one(
    run: PhoneRun,
    base_url: str,
    key: str | None,
    stream: Stream,
    trajectory: int,
    start_at: float,
    seconds: float,
    phase: float,
    window: float,
    ready: asyncio.Event,
) -> None:
    ws_url = base_url.replace("http://", "ws://")
    query = f"?key={key}" if key else ""
    async with contextlib.AsyncExitStack() as connections:  # closed in turn, phone first
        viewer, viewer_inbox = await _open(f"{ws_url}/ws/viewer{query}", connections)
        welcome = await viewer_inbox.expect("viewer_welcome", SETUP_TIMEOUT_S)
        phone, phone_inbox = await _open(f"{ws_url}/ws/phone", connections)
        hello = {
            "type": "hello",
            "protocol": 1,
            "device_id": run.phone_id,
            "user_agent": "phonepose bench load",
            "label": f"bench {run.index}",
            "pair": welcome["pair_code"],
        }
        phone.send(_wire(hello))
        await phone_inbox.expect("welcome", SETUP_TIMEOUT_S)
        viewer.send(_wire({"type": "watch", "phone_ids": [run.phone_id]}))
        phone.send(
            _wire({"type": "trial_start", "name": f"bench load {run.index}", "kind": "trial"})
        )
        run.trial_id = (await phone_inbox.expect("trial_started", SETUP_TIMEOUT_S))["trial_id"]
        ready.set()
        stopped = asyncio.Event()
        # From here each message is handled as it arrives (no task per connection).
        phone_inbox.handle = functools.partial(_phone_message, run, stopped)
        viewer_inbox.handle = functools.partial(_viewer_message, run)
        phone.closed.add_done_callback(lambda done: _phone_closed(run, stopped, *done.result()))
        loop = asyncio.get_running_loop()
        # Wall clock → loop clock; the phone joins at start_at + phase, every phone streams until
        # the measured window (from `window`, wall clock) ends.
        offset = loop.time() - time.time()
        begin = start_at + phase + offset
        end = window + seconds + offset
        run.warm_until_ms = window * 1000.0
        run.begin_s = start_at + phase
        await asyncio.sleep(max(0.0, begin - loop.time()))
        seq = 0
        tick = begin
        while tick < end and not stopped.is_set():
            samples = stream.batch(seq, stream.starts[trajectory])
            run.send_ms[seq] = _now_ms()
            phone.send(_wire({"type": "batch", "seq": seq, "samples": samples}))
            run.sent += len(samples)
            run.batches_sent += 1
            seq += 1
            tick += BATCH_INTERVAL_S
            await asyncio.sleep(max(0.0, tick - loop.time()))
        deadline = loop.time() + DRAIN_TIMEOUT_S
        while run.acked_seq < seq - 1 and loop.time() < deadline and not stopped.is_set():
            await asyncio.sleep(0.05)
        if not stopped.is_set():
            phone.send(_wire({"type": "trial_stop"}))
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(stopped.wait(), DRAIN_TIMEOUT_S)
        viewer_inbox.handle = _ignore  # the viewer's figures end with its phone's trial


def _ignore(message: dict[str, Any], now: float) -> None:
    pass


def _measured_from(start_at: float, lockstep: bool) -> float:
    """Wall clock the figures start at: every phone has joined (over RAMP_S, at once in
    lockstep) and streamed WARM_UP_S."""
    return start_at + (0.0 if lockstep else RAMP_S) + WARM_UP_S


def _phase(index: int, n: int, lockstep: bool) -> float:
    """When phone ``index`` of ``n`` sends its first batch, in s after the start: phones send
    at instants spread evenly over the 100 ms between batches (a real class's are random),
    and join one after another over RAMP_S (in lockstep: all within one interval)."""
    spread = BATCH_INTERVAL_S * ((index * GOLDEN) % 1.0)
    return spread if lockstep else RAMP_S * index / n + spread


async def _drive(
    indices: list[int],
    base_url: str,
    key: str | None,
    seconds: float,
    start_at: float,
    n: int,
    lockstep: bool = False,
) -> tuple[list[PhoneRun], float]:
    """The phones' runs, and this process's CPU time (s) when streaming began (what came
    before, simulating the streams and connecting, is not load)."""
    # Phones move independently, as people do: each has its own simulated stream (one of
    # STREAMS seeds) and begins at its own trajectory of it. Phones in lockstep (the same
    # motion within the same 100 ms) would all end a move, and so all have it smoothed, at
    # once: `lockstep` runs that harder case.
    count = 1 if lockstep else STREAMS
    streams = {seed: Stream(seed) for seed in sorted({i % count for i in indices})}
    # The load generator times what it receives: its own collector's pauses are not the
    # server's latency.
    settle_gc()
    # Device ids new to the server at each run (every process of a run makes the same ones): a
    # server that kept an earlier run's trials knows those devices, and would want their tokens.
    run_tag = f"{int(start_at * 1000):x}"
    runs = [PhoneRun(index=i, phone_id=f"bench-{run_tag}-{i:04d}") for i in indices]
    readies = [asyncio.Event() for _ in runs]
    window = _measured_from(start_at, lockstep)
    tasks = [
        asyncio.create_task(
            _one(
                run,
                base_url,
                key,
                streams[run.index % count],
                0 if lockstep else (run.index // count) % len(TRAJECTORIES),
                start_at,
                seconds,
                # Joined one after another over the ramp; in lockstep, spread only over one
                # batch interval (the same motion within the same 100 ms).
                _phase(run.index, n, lockstep),
                window,
                ready,
            )
        )
        for run, ready in zip(runs, readies, strict=True)
    ]
    marks: list[float] = []

    async def mark() -> None:
        await asyncio.sleep(max(0.0, window - time.time()))
        marks.append(time.process_time())

    marker = asyncio.create_task(mark())
    results = await asyncio.gather(*tasks, return_exceptions=True)
    await marker
    for run, result in zip(runs, results, strict=True):
        if isinstance(result, BaseException):
            run.errors[f"client: {type(result).__name__}: {result}"[:120]] += 1
    return runs, marks[0] if marks else time.process_time()


def _worker(job: dict[str, Any]) -> dict[str, Any]:
    """One load-generating process: drives its share of phones; returns raw figures."""
    runs, cpu0 = fast_loop(
        _drive(
            job["indices"],
            job["url"],
            job["key"],
            job["seconds"],
            job["start_at"],
            job["n"],
            job["lockstep"],
        )
    )
    return {
        "runs": [_run_to_json(run) for run in runs],
        "cpu_s": time.process_time() - cpu0,
    }


def _run_to_json(run: PhoneRun) -> dict[str, Any]:
    return {
        "index": run.index,
        "phone_id": run.phone_id,
        "trial_id": run.trial_id,
        "sent": run.sent,
        "acked": run.acked,
        "batches_sent": run.batches_sent,
        "acked_seq": run.acked_seq,
        "last_ack_s": run.last_ack_s,
        "begin_s": run.begin_s,
        "stopped_samples": run.stopped_samples,
        "broadcast_ms": run.broadcast_ms,
        "viewer_ms": run.viewer_ms,
        "end_to_end_ms": run.end_to_end_ms,
        "viewer_poses": run.viewer_poses,
        "errors": dict(run.errors),
        "closed_by_server": run.closed_by_server,
    }


# -- the server process --------------------------------------------------------------------


@dataclass
class ServerProcess:
    process: subprocess.Popen[bytes]
    url: str
    log: Path

    @property
    def pid(self) -> int:
        return self.process.pid


def _opener() -> urllib.request.OpenerDirector:
    return urllib.request.build_opener(urllib.request.ProxyHandler({}))


def _get_json(url: str, key: str | None = None) -> Any:
    request = urllib.request.Request(url, headers={"X-Phonepose-Key": key} if key else {})
    with _opener().open(request, timeout=10) as response:
        return json.load(response)


def start_server(
    root: Path, phones: int, key: str | None, extra: list[str], profile: Path | None = None
) -> ServerProcess:
    port = free_port()
    profiler = ["-m", "cProfile", "-o", str(profile)] if profile else []
    command = [
        sys.executable,
        *profiler,
        "-m",
        "phonepose.cli",
        "serve",
        "--http-host",
        LOOPBACK,
        "--http-port",
        str(port),
        "--no-https",
        "--recordings",
        str(root / "recordings"),
        "--state-dir",
        str(root / "state"),
        "--log-level",
        "warning",
        # One machine plays every phone and viewer: the per-address limit must let it.
        "--max-connections-per-client",
        str(2 * phones + 16),
        "--max-phones",
        str(max(250, phones)),
        *extra,
    ]
    environment = {k: v for k, v in os.environ.items() if not k.startswith("PHONEPOSE_")}
    if key:
        environment["PHONEPOSE_ACCESS_KEY"] = key
    log = root / "server.log"
    with log.open("wb") as out:
        process = subprocess.Popen(command, stdout=out, stderr=subprocess.STDOUT, env=environment)
    url = f"http://{LOOPBACK}:{port}"
    deadline = time.monotonic() + SERVER_START_TIMEOUT_S
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(f"the server exited ({process.returncode}):\n{log.read_text()}")
        try:
            if _get_json(url + "/api/health")["status"] == "ok":
                return ServerProcess(process, url, log)
        except OSError:
            time.sleep(0.1)
    process.kill()
    raise RuntimeError(f"the server did not answer on {url} within {SERVER_START_TIMEOUT_S} s")


def stop_server(server: ServerProcess) -> None:
    server.process.send_signal(signal.SIGINT)
    try:
        server.process.wait(10)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait()


def _tree(pid: int) -> list[int]:
    """A process and its descendants (the server and its tracker workers), from /proc."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        current = todo.pop()
        out.append(current)
        todo.extend(children.get(current, []))
    return out


def cpu_seconds(pid: int, *, descendants: bool = True) -> float:
    """User + system CPU time of a process and its descendants (s), from /proc/<pid>/stat."""
    total = 0
    for member in _tree(pid) if descendants else [pid]:
        try:
            fields = Path(f"/proc/{member}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # ended meanwhile
        total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14 and 15 of stat)
    return total / os.sysconf("SC_CLK_TCK")


def peak_rss_mb(pid: int) -> float:
    """Peak resident memory (MiB) of a process and its descendants, summed: VmHWM from
    /proc/<pid>/status."""
    total = 0.0
    for member in _tree(pid):
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/{member}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    total += int(line.split()[1]) / 1024.0
    return total if total else float("nan")


# -- the run -------------------------------------------------------------------------------


def _percentile(values: list[float], q: float) -> float | None:
    if not values:
        return None
    return round(float(np.percentile(np.asarray(values), q)), 2)


def run(
    phones: int,
    seconds: float,
    *,
    key: str | None = None,
    workers: int | None = None,
    server_args: list[str] | None = None,
    profile: Path | None = None,
    lockstep: bool = False,
    tracker_workers: int | None = None,
) -> dict[str, Any]:
    """Start a server, drive ``phones`` phones and viewers for ``seconds``; the figures.

    ``lockstep``: every phone streams the same motion, within the same 100 ms (the worst
    case: every phone's move ends, and is smoothed, at once). ``tracker_workers``: the
    server's setting (default: its own default)."""
    if phones < 1 or seconds <= 0:
        raise ValueError("need at least one phone and a positive duration")
    count = workers or max(1, math.ceil(phones / PHONES_PER_WORKER))
    shares = [list(range(phones))[k::count] for k in range(count)]
    with tempfile.TemporaryDirectory(prefix="phonepose-load-") as folder:
        # The server has an access key, as any server on a LAN has; viewers give it only when
        # asked to (--key), otherwise each sees just the phone paired with it.
        server_key = key or secrets.token_urlsafe(24)
        extra = list(server_args or [])
        if tracker_workers is not None:
            extra += ["--tracker-workers", str(tracker_workers)]
        server = start_server(Path(folder), phones, server_key, extra, profile)
        with contextlib.suppress(OSError):  # the server is started: it keeps its priority
            os.nice(CLIENT_NICENESS)  # this process and the load generators it starts
        try:
            streams = 1 if lockstep else min(STREAMS, phones)
            setup_s = min(SETUP_TIMEOUT_S, 2.0 + phones * 0.03 + STREAM_SETUP_S * streams)
            start_at = time.time() + setup_s + (1.5 if count > 1 else 0.0)
            window_at = _measured_from(start_at, lockstep)
            jobs = [
                {
                    "indices": share,
                    "url": server.url,
                    "key": key,
                    "seconds": seconds,
                    "start_at": start_at,
                    "n": phones,
                    "lockstep": lockstep,
                }
                for share in shares
            ]
            cpu_before: list[float] = []

            async def sample_cpu() -> None:
                await asyncio.sleep(max(0.0, window_at - time.time()))
                cpu_before.append(cpu_seconds(server.pid))
                cpu_before.append(time.monotonic())
                cpu_before.append(cpu_seconds(server.pid, descendants=False))

            if count == 1:

                async def alone() -> list[dict[str, Any]]:
                    sampler = asyncio.create_task(sample_cpu())
                    runs, cpu0 = await _drive(
                        shares[0], server.url, key, seconds, start_at, phones, lockstep
                    )
                    await sampler
                    return [
                        {
                            "runs": [_run_to_json(r) for r in runs],
                            "cpu_s": time.process_time() - cpu0,
                        }
                    ]

                results = fast_loop(alone())
            else:
                context = multiprocessing.get_context("spawn")
                with context.Pool(count) as pool:
                    pending = pool.map_async(_worker, jobs)
                    asyncio.run(sample_cpu())
                    results = pending.get(
                        timeout=window_at
                        - time.time()
                        + seconds
                        + SETUP_TIMEOUT_S
                        + 4 * DRAIN_TIMEOUT_S
                    )
            streaming_end = time.monotonic()
            cpu_after = cpu_seconds(server.pid)
            main_after = cpu_seconds(server.pid, descendants=False)
            peak = peak_rss_mb(server.pid)
            runs = [r for result in results for r in result["runs"]]
            archived = _archived(server.url, server_key, runs)
            since = window_at * 1000.0
            try:
                measured = _get_json(f"{server.url}/api/live/latency?since_ms={since}", server_key)
            except (OSError, ValueError):
                measured = {}
        finally:
            stop_server(server)
        wall = max(streaming_end - cpu_before[1], 1e-9) if len(cpu_before) == 3 else float("nan")
        server_cpu = (cpu_after - cpu_before[0]) / wall * 100 if len(cpu_before) == 3 else None
        client_cpu = sum(r["cpu_s"] for r in results) / wall * 100
        result = _figures(
            phones, seconds, runs, archived, server_cpu, client_cpu, peak, count, wall, start_at
        )
        if len(cpu_before) == 3 and result["archived"]:
            # The server's CPU time per stored batch: what capacity comes from, and what
            # other work on a shared machine does not change much (latency it does).
            per_batch = (cpu_after - cpu_before[0]) / (result["archived"] / BATCH_SAMPLES)
            result["server_cpu_ms_per_batch"] = round(per_batch * 1000.0, 3)
            # The server's own process (networking, validation, archive) apart from its
            # tracker workers.
            result["main_cpu_percent"] = round((main_after - cpu_before[2]) / wall * 100, 1)
        result["load_average"] = round(os.getloadavg()[0], 2)
        # Arrival → broadcast as the server itself timed it (the pose written to the phone's
        # connection): the client's figures above add its own scheduling and reading.
        result["server_broadcast_p50_ms"] = measured.get("p50_ms")
        result["server_broadcast_p99_ms"] = measured.get("p99_ms")
        result["server_broadcast_max_ms"] = measured.get("max_ms")
        result["tracker_workers_used"] = measured.get("tracker_workers")
        result["lockstep"] = lockstep
        result["tracker_workers"] = tracker_workers
        return result


def _archived(url: str, key: str | None, runs: list[dict[str, Any]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in runs:
        if r["trial_id"] is None:
            continue
        try:
            out[r["trial_id"]] = int(_get_json(f"{url}/api/trials/{r['trial_id']}", key)["samples"])
        except (OSError, KeyError, ValueError):
            out[r["trial_id"]] = 0
    return out


def _figures(
    phones: int,
    seconds: float,
    runs: list[dict[str, Any]],
    archived: dict[str, int],
    server_cpu: float | None,
    client_cpu: float,
    peak: float,
    workers: int,
    wall: float,
    start_at: float,
) -> dict[str, Any]:
    viewer = [v for r in runs for v in r["viewer_ms"]]
    broadcast = [v for r in runs for v in r["broadcast_ms"]]
    end_to_end = [v for r in runs for v in r["end_to_end_ms"]]
    sent = sum(r["sent"] for r in runs)
    acked = sum(r["acked"] for r in runs)
    stored = sum(archived.get(r["trial_id"] or "", 0) for r in runs)
    errors: Counter[str] = Counter()
    for r in runs:
        errors.update(r["errors"])
        if r["closed_by_server"]:
            errors[f"closed {r['closed_by_server']}"] += 1
    sustained = sum(
        1
        for r in runs
        if r["trial_id"] is not None
        and not r["errors"]
        and not r["closed_by_server"]
        and r["acked_seq"] == r["batches_sent"] - 1
        and archived.get(r["trial_id"], -1) == r["sent"]
    )
    return {
        "phones": sustained,
        "phones_requested": phones,
        "seconds": seconds,
        # Stored samples over the time from the first batch to the last ack.
        "samples_per_s": round(
            sum(
                archived.get(r["trial_id"] or "", 0)
                / max(r["last_ack_s"] - r["begin_s"], seconds, 1e-9)
                for r in runs
            ),
            1,
        ),
        "p50_ms": _percentile(viewer, 50),
        "p99_ms": _percentile(viewer, 99),
        "broadcast_p50_ms": _percentile(broadcast, 50),
        "broadcast_p99_ms": _percentile(broadcast, 99),
        "end_to_end_p99_ms": _percentile(end_to_end, 99),
        "lost": sent - stored,
        "sent": sent,
        "acked": acked,
        "archived": stored,
        "viewer_poses": sum(r["viewer_poses"] for r in runs),
        "batches": sum(r["batches_sent"] for r in runs),
        "errors": dict(errors),
        "cpu_percent": None if server_cpu is None else round(server_cpu, 1),
        "peak_rss_mb": round(peak, 1),
        "client_cpu_percent": round(client_cpu, 1),
        "client_processes": workers,
        "client_niceness": os.getpriority(os.PRIO_PROCESS, 0),
        "cores": os.cpu_count(),
    }


def _text(result: dict[str, Any]) -> str:
    return "\n".join(
        [
            f"phones sustained     {result['phones']} of {result['phones_requested']}"
            f" for {result['seconds']:g} s",
            f"samples/s            {result['samples_per_s']:,.0f}",
            f"arrival → viewer     p50 {result['p50_ms']} ms, p99 {result['p99_ms']} ms",
            f"arrival → broadcast  p50 {result['broadcast_p50_ms']} ms, "
            f"p99 {result['broadcast_p99_ms']} ms",
            f"phone send → viewer  p99 {result['end_to_end_p99_ms']} ms",
            f"arrival → broadcast  p50 {result.get('server_broadcast_p50_ms')} ms, p99 "
            f"{result.get('server_broadcast_p99_ms')} ms, as the server timed it "
            f"({result.get('tracker_workers_used')} tracker workers)",
            f"lost samples         {result['lost']} (sent {result['sent']}, acked "
            f"{result['acked']}, archived {result['archived']})",
            f"server CPU           {result['cpu_percent']} % of one core (its own process "
            f"{result.get('main_cpu_percent')} %, the rest its tracker workers), peak RSS "
            f"{result['peak_rss_mb']} MiB",
            f"load generator CPU   {result['client_cpu_percent']} % of one core in "
            f"{result['client_processes']} process(es) at nice {result.get('client_niceness')}; "
            f"{result['cores']} cores",
            f"server CPU per batch {result.get('server_cpu_ms_per_batch')} ms; machine load "
            f"average {result['load_average']}",
            f"errors               {result['errors'] or 'none'}",
        ]
    )


def main(args: argparse.Namespace) -> int:
    """``phonepose bench load``: prints the figures (``--json``: one JSON object)."""
    if args.phones < 1 or args.seconds <= 0:
        sys.stderr.write("phonepose: bench load needs --phones >= 1 and --seconds > 0\n")
        return 2
    profile = getattr(args, "profile", None)
    result = run(
        args.phones,
        args.seconds,
        key=getattr(args, "key", None),
        profile=Path(profile).resolve() if profile else None,
        lockstep=bool(getattr(args, "lockstep", False)),
        tracker_workers=getattr(args, "tracker_workers", None),
    )
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2, allow_nan=False) + "\n")
    else:
        sys.stdout.write(_text(result) + "\n")
    return 0
