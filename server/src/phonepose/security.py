"""What stands between the network and the app: headers, WebSocket gates, body limits, access.

:class:`SecurityMiddleware` is plain ASGI (it wraps ``receive`` and ``send``; it never buffers a
response), so WebSockets pass through it untouched once admitted:

- HTTP responses get security headers: a Content-Security-Policy without inline script or style
  (the built pages load only their own files), ``nosniff``, no referrer (a ``?key=`` never leaks
  to another site), no framing, and a Permissions-Policy that lets only this origin read the
  motion sensors. FastAPI's developer pages (``/docs``, ``/redoc``) load their scripts from a
  CDN with an inline bootstrap script, so they get a looser policy of their own.
- HTTP request bodies are limited to ``settings.max_upload_bytes`` (413 with a JSON error).
- A WebSocket is admitted only when its ``Origin`` is the server's own address (the request's
  ``Host``), a loopback address, or one of ``settings.allowed_origins``; a client that sends no
  Origin (not a browser: the load benchmark, scripts) is admitted. Refused: close code 4003.
- At most ``settings.max_connections_per_client`` WebSockets per client IP; beyond: close 4009.
- A WebSocket message larger than ``settings.max_message_bytes`` closes the connection with
  1009 (uvicorn's ``ws_max_size`` does the same before the bytes are even buffered; this is the
  same rule for any other server and for tests).

Closing codes are sent after accepting the handshake, because a browser sees no HTTP status
for a refused WebSocket upgrade, only a close code and reason.

Access: :func:`access_granted` compares a presented key with the configured one in constant
time; :func:`require_access` is the FastAPI dependency for REST routes that serve trial data.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import re
import secrets
import stat
import textwrap
from collections import Counter
from collections.abc import Awaitable, Callable, MutableMapping
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import urlsplit

from fastapi import Depends, FastAPI, Header, HTTPException, Query, Request

from phonepose.settings import Settings
from phonepose.tls import write_private

Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]

CLOSE_ORIGIN_REFUSED = 4003  # the page that opened the socket is not from this server
CLOSE_TOO_MANY_CONNECTIONS = 4009  # too many sockets from one address
CLOSE_MESSAGE_TOO_BIG = 1009  # RFC 6455: message too big to process

ACCESS_KEY_FILE = "access-key"  # in the state folder, mode 0600
ACCESS_KEY_BYTES = 24  # random bytes of a generated key (32 URL-safe characters)
KEY_HEADER = "X-Phonepose-Key"
TOKEN_HEADER = "X-Phonepose-Token"

LOOPBACK_NAMES = frozenset({"localhost"})
DEFAULT_PORTS = {"http": 80, "ws": 80, "https": 443, "wss": 443}
_SAFE_HOST = re.compile(r"^[A-Za-z0-9.:\[\]-]{1,255}$")  # what may be echoed into the CSP

# The built web app (vite) loads one module script and one stylesheet per page from /assets;
# three.js draws with WebGL and needs neither eval nor inline code.
APP_CSP = (
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data: blob:; "
    "font-src 'self'; connect-src 'self'{ws}; worker-src 'self' blob:; object-src 'none'; "
    "base-uri 'none'; form-action 'self'; frame-ancestors 'none'"
)
# FastAPI's /docs and /redoc: scripts and styles from a CDN and one inline bootstrap script.
DOCS_CSP = (
    "default-src 'self'; script-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net; "
    "style-src 'self' 'unsafe-inline' https://cdn.jsdelivr.net https://fonts.googleapis.com; "
    "font-src https://fonts.gstatic.com; img-src 'self' data: https://fastapi.tiangolo.com "
    "https://cdn.redoc.ly; worker-src 'self' blob:; connect-src 'self'; object-src 'none'; "
    "base-uri 'none'; frame-ancestors 'none'"
)
DOCS_PATHS = ("/docs", "/redoc")
STATIC_HEADERS: tuple[tuple[bytes, bytes], ...] = (
    (b"x-content-type-options", b"nosniff"),
    (b"referrer-policy", b"no-referrer"),
    (b"x-frame-options", b"DENY"),
    (
        b"permissions-policy",
        b"accelerometer=(self), gyroscope=(self), magnetometer=(self), camera=(), "
        b"microphone=(), geolocation=(), payment=(), usb=()",
    ),
    # No Cross-Origin-Opener-Policy: the pages open no other windows, and on the plain-HTTP LAN
    # address (an untrustworthy origin) Chromium logs it as an error on every page load.
)


# -- access --------------------------------------------------------------------------------


def access_granted(key: str | None, settings: Settings) -> bool:
    """True when ``key`` is the configured access key (constant-time comparison).

    No configured key grants nothing: ``phonepose serve`` always has one (given or generated).
    """
    expected = settings.access_key
    if key is None or expected is None:
        return False
    return secrets.compare_digest(key.encode("utf-8"), expected.encode("utf-8"))


def access_key_path(settings: Settings) -> Path:
    return settings.state_dir / ACCESS_KEY_FILE


def ensure_access_key(settings: Settings) -> tuple[Settings, bool]:
    """Settings with an access key: the configured one, else the one kept in the state folder,
    else a new random one written there (0600). The flag says whether the key was configured."""
    if settings.access_key is not None:
        return settings, True
    path = access_key_path(settings)
    key = ""
    if path.is_file():
        key = path.read_text(encoding="utf-8").strip()
        if path.stat().st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            path.chmod(0o600)  # someone loosened it: the key is a password
    if not re.fullmatch(r"[A-Za-z0-9_-]{16,128}", key):
        key = secrets.token_urlsafe(ACCESS_KEY_BYTES)
        settings.state_dir.mkdir(parents=True, exist_ok=True)
        write_private(path, (key + "\n").encode("ascii"))
    return settings.model_copy(update={"access_key": key}), False


def binds_beyond_loopback(settings: Settings) -> list[str]:
    """The listening addresses other machines can reach ("HTTP 0.0.0.0:8000", ...)."""
    out = []
    if not _is_loopback_bind(settings.http_host):
        out.append(f"HTTP {settings.http_host or '0.0.0.0'}:{settings.http_port}")
    if settings.https and not _is_loopback_bind(settings.https_host):
        out.append(f"HTTPS {settings.https_host or '0.0.0.0'}:{settings.https_port}")
    return out


def _is_loopback_bind(host: str) -> bool:
    return bool(host) and is_loopback(host.strip("[]").lower())


def prepare_access(settings: Settings) -> tuple[Settings, bool]:
    """What ``phonepose serve`` runs with, and whether the access key was configured.

    A server other machines can reach always has a key: the configured one, else one generated
    at first start and kept (0600) in the state folder. A loopback-only server without a
    configured key stays open: only this machine reaches it."""
    if settings.access_key is not None:
        return settings, True
    if not binds_beyond_loopback(settings):
        return settings, False
    return ensure_access_key(settings)


def exposure_warning(settings: Settings, key_configured: bool) -> str | None:
    """One paragraph for stderr when the server is reachable from the network without a
    configured access key (None otherwise)."""
    exposed = binds_beyond_loopback(settings)
    if not exposed or key_configured:
        return None
    text = (
        f"WARNING: phonepose listens on {' and '.join(exposed)}, which other machines on this "
        "network can reach, and no access key was set. Anyone there can open the phone page "
        "and stream into this server; whoever has the access key sees every phone's live pose "
        "and downloads every recording (trial CSV, raw samples, zip) and calibration. A key "
        f"was generated and stored in {access_key_path(settings)} (mode 0600); it is in the "
        "laptop viewer URL above, so share that URL with no one. A viewer without the key sees "
        "only the phones that scanned its pairing code. To choose the key yourself set "
        "PHONEPOSE_ACCESS_KEY (16-128 of A-Z a-z 0-9 _ -; the environment keeps it out of the "
        "process list, unlike --access-key); to serve this machine only, bind 127.0.0.1."
    )
    if not _is_loopback_bind(settings.http_host):
        text += (
            " The HTTP port is not encrypted: a key or recording sent over it can be read on "
            "the network; keep http_host on 127.0.0.1 and let phones use HTTPS."
        )
    return textwrap.fill(text, width=96)


# key=, token= and device_token= (a phone's, for its calibrations): `\b` alone would miss the last.
_SECRET_QUERY = re.compile(r"\b(key|token|device_token)=[^&\s\"']*")


class RedactSecrets(logging.Filter):
    """Replaces ``key=``, ``token=`` and ``device_token=`` values in log records (uvicorn's
    access log)."""

    def filter(self, record: logging.LogRecord) -> bool:
        if isinstance(record.args, tuple):
            record.args = tuple(
                _SECRET_QUERY.sub(r"\1=…", a) if isinstance(a, str) else a for a in record.args
            )
        if isinstance(record.msg, str):
            record.msg = _SECRET_QUERY.sub(r"\1=…", record.msg)
        return True


def redact_secrets() -> None:
    """Keep access keys and viewer tokens out of uvicorn's logs (call after uvicorn's Config)."""
    for name in ("uvicorn.access", "uvicorn.error"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, RedactSecrets) for f in logger.filters):
            logger.addFilter(RedactSecrets())


TokenChecker = Callable[[str, str | None], bool]
"""``checker(viewer_token, trial_id)``: may this viewer see that trial (``None``: any at all)?"""


def set_token_checker(app: FastAPI, checker: TokenChecker) -> None:
    """The live hub says which viewer tokens may see which trials (paired viewers)."""
    app.state.token_checker = checker


@dataclass(frozen=True)
class Access:
    """Who is asking: ``everything`` with the access key, else a paired viewer's ``token``."""

    everything: bool
    token: str | None = None


def require_access(
    request: Request,
    key: Annotated[
        str | None, Query(description="the access key: every trial", max_length=256)
    ] = None,
    token: Annotated[
        str | None,
        Query(description="a viewer token: the trials it is paired with", max_length=256),
    ] = None,
    key_header: Annotated[
        str | None, Header(alias=KEY_HEADER, include_in_schema=False, max_length=256)
    ] = None,
    token_header: Annotated[
        str | None, Header(alias=TOKEN_HEADER, include_in_schema=False, max_length=256)
    ] = None,
) -> Access:
    """FastAPI dependency for trial data: the access key (``?key=`` or ``X-Phonepose-Key``)
    grants everything; a viewer token (``?token=`` or ``X-Phonepose-Token``) grants what the
    hub's token checker allows for this route's ``trial_id`` (403 otherwise). With no access key
    configured (``phonepose serve`` always has one) everything is open, as in the live hub."""
    settings: Settings = request.app.state.settings
    if settings.access_key is None:
        return Access(everything=True)  # no key configured (tests, embedding): the hub is open
    presented = key if key is not None else key_header
    if access_granted(presented, settings):
        return Access(everything=True)
    viewer = token if token is not None else token_header
    checker: TokenChecker | None = getattr(request.app.state, "token_checker", None)
    if viewer is not None and checker is not None:
        trial_id = request.path_params.get("trial_id")
        if checker(viewer, str(trial_id) if trial_id is not None else None):
            return Access(everything=False, token=viewer)
    if presented is not None:
        raise HTTPException(status_code=403, detail="wrong access key")
    if viewer is not None:
        raise HTTPException(status_code=403, detail="this viewer is not paired with that trial")
    raise HTTPException(
        status_code=403,
        detail=f"trial data needs the access key (?key= or {KEY_HEADER}) or a paired viewer's "
        "token (?token=)",
    )


AccessDependency = Annotated[Access, Depends(require_access)]


# -- origins -------------------------------------------------------------------------------


def _header(scope: Scope, name: bytes) -> str | None:
    for key, value in scope.get("headers", []):
        if key.lower() == name:
            text: str = value.decode("latin-1")
            return text
    return None


def _split_host(netloc: str, scheme: str) -> tuple[str, int] | None:
    """``host[:port]`` → (lower-case host without brackets, port with the scheme's default)."""
    try:
        parts = urlsplit(f"//{netloc}")
        host, port = parts.hostname, parts.port
    except ValueError:
        return None
    if not host:
        return None
    return host.lower(), port if port is not None else DEFAULT_PORTS.get(scheme, 0)


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES or host.endswith(".localhost"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def origin_allowed(origin: str | None, host_header: str | None, settings: Settings) -> bool:
    """May a page from ``origin`` open a WebSocket on the server reached as ``host_header``?

    No Origin (not a browser) may. Otherwise: the same host and port as the request's Host, a
    loopback host, or an origin listed in ``settings.allowed_origins``."""
    if origin is None:
        return True
    origin = origin.strip().lower().rstrip("/")
    if origin in settings.allowed_origins:
        return True
    try:
        parts = urlsplit(origin)
    except ValueError:
        return False
    if parts.scheme not in ("http", "https") or parts.path or parts.query:
        return False  # "null" (sandboxed or file pages), extensions, anything odd
    seen = _split_host(parts.netloc, parts.scheme)
    if seen is None:
        return False
    if is_loopback(seen[0]):
        return True
    if host_header is None:
        return False
    served = _split_host(host_header.strip(), parts.scheme)
    return served is not None and served == seen


# -- the middleware ------------------------------------------------------------------------


def _too_big(message: Message, limit: int) -> bool:
    data = message.get("bytes")
    if data is not None:
        return len(data) > limit
    text = message.get("text")
    if text is None or len(text) * 4 <= limit:  # UTF-8 takes at most 4 bytes a character
        return False
    return len(text) > limit or len(text.encode("utf-8")) > limit


class SecurityMiddleware:
    """Security headers, body limit, WebSocket origin, connection and message-size limits."""

    def __init__(self, app: ASGIApp, settings: Settings) -> None:
        self.app = app
        self.settings = settings
        self.connections: Counter[str] = Counter()  # open WebSockets per client address

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            await self._http(scope, receive, send)
        elif scope["type"] == "websocket":
            await self._websocket(scope, receive, send)
        else:
            await self.app(scope, receive, send)

    # -- HTTP ------------------------------------------------------------------------------

    def _headers(self, scope: Scope) -> list[tuple[bytes, bytes]]:
        path: str = scope.get("path", "")
        if path.startswith(DOCS_PATHS):
            csp = DOCS_CSP
        else:
            host = _header(scope, b"host")
            ws = f" ws://{host} wss://{host}" if host and _SAFE_HOST.match(host) else ""
            csp = APP_CSP.format(ws=ws)
        return [(b"content-security-policy", csp.encode("ascii")), *STATIC_HEADERS]

    async def _http(self, scope: Scope, receive: Receive, send: Send) -> None:
        extra = self._headers(scope)
        limit = self.settings.max_upload_bytes
        state = {"started": False, "refused": False}

        async def send_with_headers(message: Message) -> None:
            if state["refused"]:
                return  # a 413 went out instead
            if message["type"] == "http.response.start":
                state["started"] = True
                present = {name.lower() for name, _ in message.get("headers", [])}
                headers = list(message.get("headers", []))
                headers += [(name, value) for name, value in extra if name not in present]
                message = {**message, "headers": headers}
            await send(message)

        async def refuse() -> None:
            body = json.dumps(
                {"detail": f"the request body is larger than {limit} bytes (max_upload_bytes)"}
            ).encode("utf-8")
            await send_with_headers(
                {
                    "type": "http.response.start",
                    "status": 413,
                    "headers": [
                        (b"content-type", b"application/json"),
                        (b"content-length", str(len(body)).encode("ascii")),
                        (b"connection", b"close"),
                    ],
                }
            )
            await send_with_headers({"type": "http.response.body", "body": body})
            state["refused"] = True

        declared = _header(scope, b"content-length")
        if declared is not None and declared.strip().isdigit() and int(declared) > limit:
            await refuse()
            return

        received = 0

        async def limited_receive() -> Message:
            nonlocal received
            if state["refused"]:
                return {"type": "http.disconnect"}
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > limit:
                    if not state["started"]:
                        await refuse()
                    state["refused"] = True
                    return {"type": "http.disconnect"}
            return message

        try:
            await self.app(scope, limited_receive, send_with_headers)
        except Exception:
            if not state["refused"]:
                raise
            # The app saw the body end early (a disconnect) after the 413 went out: expected.

    # -- WebSockets ------------------------------------------------------------------------

    async def _websocket(self, scope: Scope, receive: Receive, send: Send) -> None:
        settings = self.settings
        origin = _header(scope, b"origin")
        if not origin_allowed(origin, _header(scope, b"host"), settings):
            await _refuse(
                receive,
                send,
                CLOSE_ORIGIN_REFUSED,
                f"origin {origin[:100] if origin else ''} may not connect; add it to "
                "allowed_origins",
            )
            return
        client = scope.get("client")
        address = str(client[0]) if client else "unknown"
        if self.connections[address] >= settings.max_connections_per_client:
            await _refuse(
                receive,
                send,
                CLOSE_TOO_MANY_CONNECTIONS,
                f"more than {settings.max_connections_per_client} connections from {address}",
            )
            return
        self.connections[address] += 1
        limit = settings.max_message_bytes
        closed = False

        async def limited_receive() -> Message:
            nonlocal closed
            if closed:
                return {"type": "websocket.disconnect", "code": CLOSE_MESSAGE_TOO_BIG}
            message = await receive()
            if message["type"] == "websocket.receive" and _too_big(message, limit):
                closed = True
                await send(
                    {
                        "type": "websocket.close",
                        "code": CLOSE_MESSAGE_TOO_BIG,
                        "reason": f"message larger than {limit} bytes",
                    }
                )
                return {"type": "websocket.disconnect", "code": CLOSE_MESSAGE_TOO_BIG}
            return message

        async def guarded_send(message: Message) -> None:
            if not closed:  # after a 1009 the connection is gone: what the app sends is dropped
                await send(message)

        try:
            await self.app(scope, limited_receive, guarded_send)
        finally:
            self.connections[address] -= 1
            if self.connections[address] <= 0:
                del self.connections[address]


async def _refuse(receive: Receive, send: Send, code: int, reason: str) -> None:
    """Accept the handshake, then close with ``code`` and ``reason`` (browsers see those)."""
    message = await receive()
    if message["type"] != "websocket.connect":
        return
    await send({"type": "websocket.accept"})
    printable = "".join(c if " " <= c <= "~" else "?" for c in reason)
    await send({"type": "websocket.close", "code": code, "reason": printable[:120]})


def install(app: FastAPI, settings: Settings) -> None:
    """Add the middleware to ``app`` (call once, in create_app)."""
    app.add_middleware(SecurityMiddleware, settings=settings)
