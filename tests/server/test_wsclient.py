"""The load benchmark's lean WebSocket client: its frames as the RFC lays them out, against a
scripted peer on loopback (fragments, pings, close codes) and against a real server."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import json
import struct
from collections.abc import Awaitable, Callable, Coroutine
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import pytest

from phonepose import loadbench, wsclient
from phonepose.wsclient import encode_frame

T = TypeVar("T")

GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"


def _on_own_loop(coroutine: Coroutine[Any, Any, T]) -> T:
    """Run on a thread of its own: in a full run the browser tests hold this thread's loop."""
    with ThreadPoolExecutor(1) as thread:
        return thread.submit(asyncio.run, coroutine).result()


def _unmask(frame: bytes) -> tuple[int, int, bytes]:
    """(first byte, payload length, payload) of one client frame."""
    first, second = frame[0], frame[1]
    assert second & 0x80, "a client's frames are masked"
    length, at = second & 0x7F, 2
    if length == 126:
        (length,), at = struct.unpack_from("!H", frame, 2), 4
    elif length == 127:
        (length,), at = struct.unpack_from("!Q", frame, 2), 10
    key = frame[at : at + 4]
    payload = bytes(b ^ key[i % 4] for i, b in enumerate(frame[at + 4 :]))
    assert len(payload) == length
    return first, length, payload


@pytest.mark.parametrize("size", [0, 1, 125, 126, 65535, 65536, 70001])
def test_a_frame_carries_its_length_in_the_form_the_rfc_gives_and_unmasks_to_the_payload(
    size: int,
) -> None:
    payload = bytes(range(256)) * (size // 256) + bytes(range(size % 256))
    frame = encode_frame(0x1, payload, key=b"\x12\x34\x56\x78")
    first, length, unmasked = _unmask(frame)
    assert first == 0x81 and length == size and unmasked == payload
    header = 2 if size < 126 else 4 if size < 65536 else 10
    assert len(frame) == header + 4 + size


def _run(peer: Callable[[asyncio.StreamReader, asyncio.StreamWriter], Awaitable[None]]) -> Any:
    """Connect the client to a scripted peer; (messages, close code and reason, what it sent)."""

    async def serve(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            await peer(reader, writer)
        finally:
            writer.close()
            with contextlib.suppress(ConnectionError):
                await writer.wait_closed()

    async def main() -> tuple[list[bytes], tuple[int, str]]:
        server = await asyncio.start_server(serve, "127.0.0.1", 0)
        try:
            port = server.sockets[0].getsockname()[1]
            messages: list[bytes] = []
            url = f"ws://127.0.0.1:{port}/ws?x=1"
            connection = await wsclient.connect(url, messages.append, 10)
            connection.send("hello")
            closed = await asyncio.wait_for(connection.closed, 10)
        finally:
            server.close()
            await server.wait_closed()
        return messages, closed

    return _on_own_loop(main())


async def _handshake(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> str:
    head = (await reader.readuntil(b"\r\n\r\n")).decode()
    key = next(
        line.split(":", 1)[1].strip()
        for line in head.split("\r\n")
        if line.lower().startswith("sec-websocket-key")
    )
    accept = base64.b64encode(hashlib.sha1(key.encode() + GUID).digest()).decode()
    writer.write(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
        f"Sec-WebSocket-Accept: {accept}\r\n\r\n".encode()
    )
    return head.split("\r\n")[0]


async def _client_frame(reader: asyncio.StreamReader) -> tuple[int, bytes]:
    head = await reader.readexactly(2)
    length, extra = head[1] & 0x7F, b""
    if length == 126:
        extra = await reader.readexactly(2)
        (length,) = struct.unpack("!H", extra)
    rest = await reader.readexactly(4 + length)
    return _unmask(head + extra + rest)[0] & 0x0F, _unmask(head + extra + rest)[2]


def test_fragments_join_pings_are_answered_and_the_servers_close_code_is_kept() -> None:
    seen: dict[str, object] = {}

    async def peer(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        seen["request"] = await _handshake(reader, writer)
        seen["first"] = await _client_frame(reader)
        # One message in three fragments, a ping between them, all in one write split oddly.
        frames = (
            bytes([0x01, 3]) + b"abc"
            + bytes([0x89, 2]) + b"hi"
            + bytes([0x00, 2]) + b"de"
            + bytes([0x80, 126]) + struct.pack("!H", 200) + b"f" * 200
            + bytes([0x81, 1]) + b"g"
        )  # fmt: skip
        writer.write(frames[:5])
        await writer.drain()
        writer.write(frames[5:])
        seen["pong"] = await _client_frame(reader)
        writer.write(bytes([0x88, 2 + 6]) + struct.pack("!H", 4010) + b"silent")
        seen["close echo"] = await _client_frame(reader)
        writer.close()

    messages, closed = _run(peer)
    assert seen["request"] == "GET /ws?x=1 HTTP/1.1"
    assert seen["first"] == (0x1, b"hello")
    assert messages == [b"abcde" + b"f" * 200, b"g"]
    assert seen["pong"] == (0xA, b"hi")
    assert closed == (4010, "silent")
    assert seen["close echo"] == (0x8, struct.pack("!H", 4010))


def test_a_refused_handshake_says_what_the_server_answered() -> None:
    async def peer(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await reader.readuntil(b"\r\n\r\n")
        writer.write(b"HTTP/1.1 403 Forbidden\r\nContent-Length: 0\r\n\r\n")
        await writer.drain()
        writer.close()

    with pytest.raises(wsclient.HandshakeError, match="403 Forbidden"):
        _run(peer)


def test_a_masked_frame_from_the_server_ends_the_connection_with_a_protocol_error() -> None:
    async def peer(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        await _handshake(reader, writer)
        await _client_frame(reader)
        writer.write(bytes([0x81, 0x81]) + b"\0\0\0\0" + b"x")
        await writer.drain()
        await reader.read()  # until the client hangs up

    messages, closed = _run(peer)
    assert messages == [] and closed == (1002, "a server's frames must not be masked")


def test_against_the_real_server_a_phone_is_welcomed_and_a_huge_message_closes_with_1009(
    tmp_path: Path,
) -> None:
    process = loadbench.start_server(tmp_path, phones=2, key=None, extra=[])

    async def main() -> tuple[dict[str, object], tuple[int, str]]:
        url = process.url.replace("http://", "ws://") + "/ws/phone"
        received: list[bytes] = []
        phone = await wsclient.connect(url, received.append, 10)
        phone.send(json.dumps({"type": "hello", "protocol": 1, "device_id": "client-test"}))
        while not received:
            await asyncio.sleep(0.01)
        welcome = json.loads(received[0])
        phone.send("x" * 2_000_000)  # past the server's message limit (a 64-bit length)
        closed = await asyncio.wait_for(phone.closed, 30)
        return welcome, closed

    try:
        welcome, closed = _on_own_loop(main())
    finally:
        loadbench.stop_server(process)
    assert welcome["type"] == "welcome"
    assert closed[0] == 1009
