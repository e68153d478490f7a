"""kill -9 of the real server in the middle of trials: every acknowledged sample survives,
and a phone that comes back to the restarted server continues its trial.

``phonepose serve`` runs as a subprocess on a free loopback port (HTTP only). Several phones
(Python WebSocket clients) stream numbered batches without waiting for acknowledgements and
note which batches were acknowledged; once each has some, the server gets SIGKILL. A new
server on the same recordings folder must list each trial as interrupted, hold every
acknowledged batch exactly as sent, and replay the trial.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import json
import os
import signal
import socket
import subprocess
import time
import urllib.error
import urllib.request
from collections.abc import Coroutine, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

T = TypeVar("T")

REPOSITORY = Path(__file__).resolve().parents[2]
PHONEPOSE = REPOSITORY / ".venv" / "bin" / "phonepose"
LOOPBACK = "127.0.0.1"
START_TIMEOUT = 20.0  # s for the server to answer /api/health
PHONES = 4
ACKS_BEFORE_KILL = 12  # batches each phone has had acknowledged when the server is killed
BATCH = 6  # samples per batch (60 Hz, 0.1 s)
PACE = 0.04  # s between a phone's batches (under the server's message-rate limit)
GRAVITY = 9.80665


def _run(coroutine: Coroutine[Any, Any, T]) -> T:
    """asyncio.run on a thread of its own: the browser tests' Playwright keeps an event loop
    running on this one for the whole session."""
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        return pool.submit(asyncio.run, coroutine).result()


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind((LOOPBACK, 0))
        port: int = probe.getsockname()[1]
        return port


def _request(url: str, method: str = "GET") -> Any:
    request = urllib.request.Request(url, method=method)
    with urllib.request.urlopen(request, timeout=30) as response:
        body = response.read()
        content = response.headers.get("content-type", "")
        return json.loads(body) if content.startswith("application/json") else body


@contextlib.contextmanager
def _server(root: Path, log_name: str) -> Iterator[tuple[subprocess.Popen[bytes], str]]:
    port = _free_port()
    command = [
        str(PHONEPOSE),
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
        "--tracker",
        "seed",
    ]
    environment = {k: v for k, v in os.environ.items() if not k.startswith("PHONEPOSE_")}
    with (root / log_name).open("wb") as log:
        process = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=environment, cwd=REPOSITORY
        )
    url = f"http://{LOOPBACK}:{port}"
    try:
        deadline = time.monotonic() + START_TIMEOUT
        while True:
            assert process.poll() is None, (root / log_name).read_text(errors="replace")
            with contextlib.suppress(OSError):
                if _request(url + "/api/health")["status"] == "ok":
                    break
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.1)
        yield process, url
    finally:
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


@dataclass
class PhoneRecord:
    device_id: str
    trial_id: str | None = None
    device_token: str | None = None  # from the welcome: the resume after the restart shows it
    sent: dict[int, list[dict[str, Any]]] = field(default_factory=dict)
    acked: set[int] = field(default_factory=set)
    errors: list[dict[str, Any]] = field(default_factory=list)


def _samples(seq: int, device: int) -> list[dict[str, Any]]:
    return [
        {
            "t": 100.0 + (seq * BATCH + k) / 60,
            "a": [0.001 * device, 0.0001 * seq, GRAVITY + 0.00001 * k],
            "w": [0.0, 0.0, 0.001 * device],
        }
        for k in range(BATCH)
    ]


async def _phone(url: str, record: PhoneRecord, number: int, started: asyncio.Event) -> None:
    async with connect(url, max_size=None) as ws:
        hello = {"type": "hello", "protocol": 1, "device_id": record.device_id, "user_agent": "k"}
        await ws.send(json.dumps(hello))
        await ws.send(json.dumps({"type": "trial_start", "name": record.device_id}))
        async for text in ws:
            message = json.loads(text)
            if message["type"] == "welcome":
                record.device_token = message["device_token"]
            if message["type"] == "trial_started":
                record.trial_id = message["trial_id"]
                break
            assert message["type"] in ("welcome", "phones"), message

        async def read() -> None:
            async for text in ws:
                message = json.loads(text)
                if message["type"] == "ack":
                    record.acked.add(int(message["seq"]))
                elif message["type"] == "error":
                    record.errors.append(message)

        reader = asyncio.create_task(read())
        started.set()
        seq = 0
        try:
            while not reader.done():
                record.sent[seq] = _samples(seq, number)
                batch = {"type": "batch", "seq": seq, "samples": record.sent[seq]}
                await ws.send(json.dumps(batch))
                seq += 1
                await asyncio.sleep(PACE)
        except ConnectionClosed:
            pass
        with contextlib.suppress(ConnectionClosed):
            await reader


async def _stream_and_kill(url: str, process: subprocess.Popen[bytes]) -> list[PhoneRecord]:
    records = [PhoneRecord(f"crash-phone-{k}") for k in range(PHONES)]
    events = [asyncio.Event() for _ in records]
    ws_url = url.replace("http://", "ws://") + "/ws/phone"
    tasks = [
        asyncio.create_task(_phone(ws_url, record, k, event))
        for k, (record, event) in enumerate(zip(records, events, strict=True))
    ]
    for _ in range(2000):
        if all(len(r.acked) >= ACKS_BEFORE_KILL for r in records):
            break
        failed = [t for t in tasks if t.done()]
        assert not failed, [t.exception() for t in failed]
        await asyncio.sleep(0.01)
    else:
        raise AssertionError(f"too few acks: {[len(r.acked) for r in records]}")
    os.kill(process.pid, signal.SIGKILL)  # mid-trial: batches are in flight
    results = await asyncio.wait_for(asyncio.gather(*tasks, return_exceptions=True), 30)
    for result in results:
        assert result is None or isinstance(result, OSError | ConnectionClosed), result
    process.wait(10)
    return records


async def _resume(url: str, record: PhoneRecord, *, stored_batches: int) -> Any:
    """The phone comes back to the restarted server: its trial goes on from the next batch."""
    async with connect(url.replace("http://", "ws://") + "/ws/phone") as ws:
        hello = {
            "type": "hello",
            "protocol": 1,
            "device_id": record.device_id,
            "device_token": record.device_token,
            "trial_id": record.trial_id,
        }
        await ws.send(json.dumps(hello))
        welcome = await _receive(ws, "welcome")
        assert welcome["trial"]["trial_id"] == record.trial_id
        assert welcome["trial"]["next_seq"] == stored_batches
        batch = {"type": "batch", "seq": stored_batches, "samples": _samples(stored_batches, 0)}
        await ws.send(json.dumps(batch))
        assert (await _receive(ws, "ack"))["seq"] == stored_batches
        await ws.send(json.dumps({"type": "trial_stop"}))
        await _receive(ws, "trial_stopped")
    return _request(f"{url}/api/trials/{record.trial_id}")


async def _receive(ws: Any, kind: str) -> dict[str, Any]:
    async for text in ws:
        message: dict[str, Any] = json.loads(text)
        assert message["type"] != "error", message
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind} message")


def test_kill_9_mid_trial_loses_no_acknowledged_sample(tmp_path: Path) -> None:
    with _server(tmp_path, "first.log") as (process, url):
        records = _run(_stream_and_kill(url, process))
        assert process.returncode == -signal.SIGKILL
    for record in records:
        assert record.trial_id is not None and record.errors == [], record.errors
        assert len(record.sent) >= len(record.acked) >= ACKS_BEFORE_KILL
    with _server(tmp_path, "second.log") as (_, url):
        listed = _request(url + "/api/trials?status=interrupted")
        assert listed["total"] == PHONES
        acked_samples = 0
        stored_samples = 0
        for record in records:
            meta = _request(f"{url}/api/trials/{record.trial_id}")
            assert meta["status"] == "interrupted" and meta["phone_id"] == record.device_id
            raw = _request(f"{url}/api/trials/{record.trial_id}/samples.jsonl")
            stored = {
                batch["seq"]: batch["samples"]
                for batch in (json.loads(line) for line in raw.decode().splitlines())
            }
            assert sorted(stored) == list(range(len(stored)))  # whole batches, in order
            for seq in record.acked:
                assert stored.get(seq) == record.sent[seq], (record.trial_id, seq)
            for seq, samples in stored.items():  # stored but unacknowledged: still as sent
                assert samples == record.sent[seq]
            assert meta["samples"] == sum(len(s) for s in stored.values())
            if record is records[0]:
                first_stored = len(stored)
            acked_samples += BATCH * len(record.acked)
            stored_samples += meta["samples"]
        assert stored_samples >= acked_samples >= PHONES * ACKS_BEFORE_KILL * BATCH
        sent_samples = BATCH * sum(len(r.sent) for r in records)
        print(
            f"kill -9: {acked_samples} acknowledged, {stored_samples} stored, {sent_samples} sent"
        )
        resumed = _run(_resume(url, records[0], stored_batches=first_stored))
        assert resumed["status"] == "complete"
        assert resumed["samples"] == BATCH * (first_stored + 1)
        run = _request(f"{url}/api/trials/{records[0].trial_id}/runs?tracker=seed", "POST")
        assert (
            len(run["trajectory"]["t"])
            == _request(f"{url}/api/trials/{records[0].trial_id}")["samples"]
        )
