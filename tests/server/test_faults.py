"""Faults seen from outside, against a real ``phonepose serve`` process on loopback: a phone
that goes silent or vanishes without a close frame is timed out and its trial closed with every
acknowledged sample; a viewer that never reads slows neither the phone nor the archive."""

from __future__ import annotations

import base64
import contextlib
import json
import os
import socket
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Origin

from phonepose import loadbench
from phonepose.loadbench import LOOPBACK, ServerProcess

PHONE_TIMEOUT_S = 1.0  # s: the server's phone_timeout_s in these tests
RESUME_WINDOW_S = 1.0  # s: how long a dropped phone's trial waits for it
WAIT_S = 30.0  # s: generous bound for the server to act (a liveness bound, not a timing)
CLOSE_TIMEOUT = 4010  # live.py: no message within phone_timeout_s


class Server:
    """The server process and the client connections a test opened (closed at its end)."""

    def __init__(self, process: ServerProcess, connections: contextlib.ExitStack) -> None:
        self.process = process
        self.url = process.url
        self.connections = connections

    def ws(self, path: str) -> ClientConnection:
        url = self.url.replace("http://", "ws://") + path
        connection: ClientConnection = self.connections.enter_context(
            connect(url, proxy=None, open_timeout=10, close_timeout=2, max_size=None)
        )
        return connection


@pytest.fixture
def server(tmp_path: Path) -> Iterator[Server]:
    extra = ["--phone-timeout-s", str(PHONE_TIMEOUT_S), "--resume-window-s", str(RESUME_WINDOW_S)]
    process = loadbench.start_server(tmp_path, phones=8, key=None, extra=extra)
    try:
        with contextlib.ExitStack() as connections:
            yield Server(process, connections)
    finally:
        loadbench.stop_server(process)


def _receive(ws: ClientConnection, kind: str, *, seq: int | None = None) -> dict[str, Any]:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        message: dict[str, Any] = json.loads(ws.recv(timeout=WAIT_S))
        if message["type"] == "error":
            raise AssertionError(f"server refused: {message}")
        if message["type"] == kind and (seq is None or message.get("seq") == seq):
            return message
    raise AssertionError(f"no {kind}")


def _batch(seq: int, count: int) -> dict[str, Any]:
    samples = [
        {"t": 10.0 + (seq * count + k) / 60.0, "a": [0.01 * k, 0.0, 9.81], "w": [0.0, 0.0, 0.01]}
        for k in range(count)
    ]
    return {"type": "batch", "seq": seq, "samples": samples}


def _start_phone(server: Server, device_id: str) -> tuple[ClientConnection, str]:
    ws = server.ws("/ws/phone")
    ws.send(json.dumps({"type": "hello", "protocol": 1, "device_id": device_id}))
    _receive(ws, "welcome")
    ws.send(json.dumps({"type": "trial_start", "name": "faults", "tracker": "seed"}))
    return ws, str(_receive(ws, "trial_started")["trial_id"])


def _stream(ws: ClientConnection, batches: int, count: int, *, first: int = 0) -> int:
    """Send batches, each acknowledged before the next; the samples acknowledged."""
    acked = 0
    for seq in range(first, first + batches):
        ws.send(json.dumps(_batch(seq, count)))
        acked = int(_receive(ws, "ack", seq=seq)["samples"])
        time.sleep(0.04)  # pacing under max_messages_per_s, not a measurement
    return acked


def _trial(server: Server, trial_id: str) -> dict[str, Any]:
    meta: dict[str, Any] = loadbench._get_json(f"{server.url}/api/trials/{trial_id}")
    return meta


def _eventually(condition: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.1)
    raise AssertionError(f"not within {WAIT_S} s: {what}")


def _closed_trial(server: Server, trial_id: str) -> dict[str, Any]:
    _eventually(lambda: _trial(server, trial_id)["status"] != "recording", "trial closed")
    return _trial(server, trial_id)


def test_a_silent_phone_is_timed_out_and_its_trial_closed(server: Server) -> None:
    phone, trial_id = _start_phone(server, "silent-phone")
    acked = _stream(phone, 5, 6)
    assert acked == 30
    # The phone keeps its connection but sends nothing more (frozen page, lost radio).
    with pytest.raises(ConnectionClosed) as closed:
        while True:
            phone.recv(timeout=WAIT_S)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == CLOSE_TIMEOUT
    meta = _closed_trial(server, trial_id)
    assert meta["status"] == "complete" and meta["samples"] == acked
    # ... and the server goes on serving others.
    other, _ = _start_phone(server, "other-phone")
    assert _stream(other, 2, 6) == 12


def test_a_phone_that_vanishes_without_a_close_frame_has_its_trial_closed(
    server: Server,
) -> None:
    phone, trial_id = _start_phone(server, "vanishing-phone")
    acked = _stream(phone, 4, 6)
    raw = phone.socket
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    raw.close()  # a reset, no close frame: the phone is simply gone
    meta = _closed_trial(server, trial_id)
    assert meta["status"] == "complete" and meta["samples"] == acked == 24


# -- a viewer that never reads -------------------------------------------------------------


def _stalled_viewer(server: Server) -> tuple[socket.socket, bytes]:
    """A WebSocket viewer on a raw socket with a tiny receive buffer that it never reads."""
    port = int(server.url.rsplit(":", 1)[1])
    raw = socket.socket()
    raw.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    raw.connect((LOOPBACK, port))
    key = base64.b64encode(os.urandom(16)).decode("ascii")
    raw.sendall(
        (
            f"GET /ws/viewer HTTP/1.1\r\nHost: {LOOPBACK}:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode("ascii")
    )
    data = b""
    while b"\r\n\r\n" not in data:
        data += raw.recv(4096)
    head, rest = data.split(b"\r\n\r\n", 1)
    assert head.startswith(b"HTTP/1.1 101"), head
    return raw, rest


def _frames(data: bytes) -> Iterator[tuple[int, bytes]]:
    """(opcode, payload) of the complete unmasked server frames in ``data``."""
    at = 0
    while at + 2 <= len(data):
        opcode, length = data[at] & 0x0F, data[at + 1] & 0x7F
        at += 2
        if length == 126:
            (length,) = struct.unpack(">H", data[at : at + 2])
            at += 2
        elif length == 127:
            (length,) = struct.unpack(">Q", data[at : at + 8])
            at += 8
        if at + length > len(data):
            return
        yield opcode, data[at : at + length]
        at += length


def _drain(raw: socket.socket, data: bytes) -> list[dict[str, Any]]:
    raw.settimeout(5.0)  # s of silence that ends the read: the server has sent all it had
    with contextlib.suppress(TimeoutError, OSError):
        while chunk := raw.recv(1 << 16):
            data += chunk
    return [json.loads(payload) for opcode, payload in _frames(data) if opcode == 1]


def test_a_stalled_viewer_slows_neither_the_phone_nor_the_archive(server: Server) -> None:
    stalled, leftover = _stalled_viewer(server)
    watcher = server.ws("/ws/viewer")
    _receive(watcher, "viewer_welcome")
    phone, trial_id = _start_phone(server, "streaming-phone")
    # 40 000 samples in full batches: each pose carries 1000 path points and series (~200 kB),
    # 8 MB in all, more than the kernel buffers between the server and the stalled viewer hold.
    batches, count = 40, 1000
    # Every batch is acknowledged before the next is sent: a phone held up by the viewer
    # would get no ack at all and fail here.
    assert _stream(phone, batches, count) == batches * count
    phone.send(json.dumps({"type": "trial_stop"}))
    assert _receive(phone, "trial_stopped")["samples"] == batches * count
    meta = _trial(server, trial_id)
    assert meta["status"] == "complete" and meta["samples"] == batches * count
    # A viewer that reads gets poses as they come.
    assert _receive(watcher, "pose")["trial_id"] == trial_id
    # The stalled one, once it reads, gets the latest state: old poses were dropped for it.
    poses = [m for m in _drain(stalled, leftover) if m["type"] == "pose"]
    stalled.close()
    assert poses, "the stalled viewer got nothing at all"
    assert poses[-1]["seq"] == batches - 1
    assert len(poses) < batches, "the viewer never stalled: no pose was dropped"


def test_the_real_server_limits_message_size_and_checks_origins(server: Server) -> None:
    phone = server.ws("/ws/phone")
    # Just over max_message_bytes (1 MiB): uvicorn's ws_max_size refuses it from the frame's
    # header. A little over, so the whole frame fits the loopback socket's buffers and the
    # client is still there to read the close (with much more, the server's close can reset
    # the connection while the client is still writing).
    phone.send("x" * (1024 * 1024 + 1024))
    with pytest.raises(ConnectionClosed) as closed:
        phone.recv(timeout=WAIT_S)
    assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
    url = server.url.replace("http://", "ws://") + "/ws/viewer"
    evil = Origin("https://evil.example")
    with (
        connect(url, proxy=None, origin=evil, close_timeout=2) as foreign,
        pytest.raises(ConnectionClosed) as refused,
    ):
        foreign.recv(timeout=WAIT_S)
    assert refused.value.rcvd is not None and refused.value.rcvd.code == 4003
    # ... and a phone from the server's own page still works.
    own = server.ws("/ws/phone")
    own.send(json.dumps({"type": "ping", "id": 3}))
    assert _receive(own, "pong")["id"] == 3
