"""A lean WebSocket client (RFC 6455) for the load benchmark's simulated phones and viewers.

The benchmark runs its phones on the same cores as the server it measures, so what the phones
cost is taken from the server. A general client library spends tens of microseconds of Python
per message on queues, futures and task switches; here each connection is an
:class:`asyncio.Protocol` that parses frames as bytes arrive and hands every complete message
to a callback, and a send is one ``transport.write``. That is all the benchmark needs: text
messages, pings answered, the closing handshake with its code and reason. No extensions (no
compression) are offered, so frames are never compressed.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import hashlib
import os
import struct
from collections.abc import Callable
from typing import cast
from urllib.parse import urlsplit

_GUID = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"  # RFC 6455, section 1.3
_TEXT, _BINARY, _CONTINUATION = 0x1, 0x2, 0x0
_CLOSE, _PING, _PONG = 0x8, 0x9, 0xA
ABNORMAL_CLOSURE = 1006  # the connection ended without a close frame
MAX_MESSAGE = 16 << 20  # bytes; a larger message from the server ends the connection


class HandshakeError(Exception):
    """The server did not accept the WebSocket (its status line says why)."""


class ConnectionClosed(Exception):
    def __init__(self, code: int, reason: str) -> None:
        super().__init__(f"connection closed: {code} {reason}".strip())
        self.code = code
        self.reason = reason


def _mask(payload: bytes, key: bytes) -> bytes:
    """payload XOR the 4-byte key repeated (one big-integer XOR: no per-byte Python loop)."""
    n = len(payload)
    if n == 0:
        return b""
    repeated = (key * (n // 4 + 1))[:n]
    return (int.from_bytes(payload, "little") ^ int.from_bytes(repeated, "little")).to_bytes(
        n, "little"
    )


def encode_frame(opcode: int, payload: bytes, key: bytes | None = None) -> bytes:
    """One final frame as a client sends it: masked with ``key`` (random when None)."""
    key = os.urandom(4) if key is None else key
    n = len(payload)
    if n < 126:
        header = struct.pack("!BB", 0x80 | opcode, 0x80 | n)
    elif n < 1 << 16:
        header = struct.pack("!BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        header = struct.pack("!BBQ", 0x80 | opcode, 0x80 | 127, n)
    return header + key + _mask(payload, key)


class Connection(asyncio.Protocol):
    """One client connection. ``on_message`` gets each complete text or binary message's
    bytes, in order, on the event loop; ``closed`` resolves to (code, reason) once the
    connection is gone."""

    def __init__(self, request: bytes, key: bytes, on_message: Callable[[bytes], None]) -> None:
        self.on_message = on_message
        self._request = request
        self._accept = base64.b64encode(hashlib.sha1(key + _GUID).digest())
        self._transport: asyncio.WriteTransport | None = None
        self._buffer = bytearray()
        self._fragments: list[bytes] = []
        self._close_sent = False
        loop = asyncio.get_running_loop()
        self.opened: asyncio.Future[None] = loop.create_future()
        self.closed: asyncio.Future[tuple[int, str]] = loop.create_future()

    # -- asyncio.Protocol ------------------------------------------------------------------

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self._transport = cast(asyncio.WriteTransport, transport)  # a TCP stream's
        self._transport.write(self._request)

    def data_received(self, data: bytes) -> None:
        self._buffer += data
        if not self.opened.done():
            end = self._buffer.find(b"\r\n\r\n")
            if end < 0:
                return
            head = bytes(self._buffer[:end]).decode("latin-1")
            del self._buffer[: end + 4]
            problem = self._check_handshake(head)
            if problem is not None:
                self.opened.set_exception(HandshakeError(problem))
                self._abort()
                return
            self.opened.set_result(None)
        self._frames()

    def connection_lost(self, exc: Exception | None) -> None:
        if not self.opened.done():
            self.opened.set_exception(
                HandshakeError("the server closed the connection during the handshake")
            )
        if not self.closed.done():
            self.closed.set_result((ABNORMAL_CLOSURE, ""))

    # -- sending ---------------------------------------------------------------------------

    def send(self, text: str) -> None:
        """Send a text message (it waits in the transport's buffer if the socket is full)."""
        if self.closed.done() or self._close_sent or self._transport is None:
            code, reason = self.closed.result() if self.closed.done() else (ABNORMAL_CLOSURE, "")
            raise ConnectionClosed(code, reason)
        self._transport.write(encode_frame(_TEXT, text.encode()))

    async def close(self, code: int = 1000, timeout: float = 5.0) -> tuple[int, str]:
        """The closing handshake: send a close frame, wait for the server's (or ``timeout``)."""
        if not self.closed.done() and not self._close_sent and self._transport is not None:
            self._close_sent = True
            self._transport.write(encode_frame(_CLOSE, struct.pack("!H", code)))
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(asyncio.shield(self.closed), timeout)
        self._abort()
        return self.closed.result() if self.closed.done() else (ABNORMAL_CLOSURE, "")

    # -- receiving -------------------------------------------------------------------------

    def _check_handshake(self, head: str) -> str | None:
        lines = head.split("\r\n")
        status = lines[0].split(" ", 2)
        if len(status) < 2 or status[1] != "101":
            return f"the server answered {lines[0]!r}"
        headers = {}
        for line in lines[1:]:
            name, _, value = line.partition(":")
            headers[name.strip().lower()] = value.strip()
        if headers.get("sec-websocket-accept", "").encode() != self._accept:
            return "the server's Sec-WebSocket-Accept does not match the key"
        if headers.get("sec-websocket-extensions"):
            return "the server chose an extension that was not offered"
        return None

    def _frames(self) -> None:
        buffer = self._buffer
        while len(buffer) >= 2:
            first, second = buffer[0], buffer[1]
            if second & 0x80:
                self._fail(1002, "a server's frames must not be masked")
                return
            length = second & 0x7F
            at = 2
            if length == 126:
                if len(buffer) < 4:
                    return
                (length,) = struct.unpack_from("!H", buffer, 2)
                at = 4
            elif length == 127:
                if len(buffer) < 10:
                    return
                (length,) = struct.unpack_from("!Q", buffer, 2)
                at = 10
            if length > MAX_MESSAGE:
                self._fail(1009, "message too big")
                return
            if len(buffer) < at + length:
                return
            payload = bytes(buffer[at : at + length])
            del buffer[: at + length]
            self._frame(first & 0x80 != 0, first & 0x0F, payload)
            if self.closed.done():
                return

    def _frame(self, final: bool, opcode: int, payload: bytes) -> None:
        if opcode in (_TEXT, _BINARY, _CONTINUATION):
            if opcode != _CONTINUATION and self._fragments:
                self._fail(1002, "a new message began before the last one ended")
                return
            if not final:
                self._fragments.append(payload)
                return
            if self._fragments:
                payload = b"".join([*self._fragments, payload])
                self._fragments.clear()
            self.on_message(payload)
        elif opcode == _PING:
            if self._transport is not None and not self._close_sent:
                self._transport.write(encode_frame(_PONG, payload))
        elif opcode == _CLOSE:
            code = struct.unpack_from("!H", payload)[0] if len(payload) >= 2 else 1005
            reason = payload[2:].decode("utf-8", "replace")
            if self._transport is not None and not self._close_sent:
                self._close_sent = True
                self._transport.write(encode_frame(_CLOSE, payload[:2]))
            if not self.closed.done():
                self.closed.set_result((code, reason))
            self._abort()
        elif opcode != _PONG:
            self._fail(1002, f"unknown opcode {opcode}")

    def _fail(self, code: int, reason: str) -> None:
        if not self.closed.done():
            self.closed.set_result((code, reason))
        self._abort()

    def _abort(self) -> None:
        if self._transport is not None:
            self._transport.close()


async def connect(
    url: str, on_message: Callable[[bytes], None], timeout: float = 30.0
) -> Connection:
    """Open ``ws://host:port/path?query`` (plain WebSocket only: the benchmark is on
    loopback)."""
    parts = urlsplit(url)
    host = parts.hostname
    if parts.scheme != "ws" or host is None:
        raise ValueError(f"not a ws:// URL: {url}")
    port = parts.port or 80
    target = parts.path or "/"
    if parts.query:
        target += "?" + parts.query
    key = base64.b64encode(os.urandom(16))
    request = (
        f"GET {target} HTTP/1.1\r\n"
        f"Host: {host}:{port}\r\n"
        "Upgrade: websocket\r\n"
        "Connection: Upgrade\r\n"
        f"Sec-WebSocket-Key: {key.decode()}\r\n"
        "Sec-WebSocket-Version: 13\r\n"
        "\r\n"
    ).encode()
    loop = asyncio.get_running_loop()

    async def opening() -> Connection:
        _, protocol = await loop.create_connection(
            lambda: Connection(request, key, on_message), host, port
        )
        await protocol.opened
        return protocol

    return await asyncio.wait_for(opening(), timeout)
