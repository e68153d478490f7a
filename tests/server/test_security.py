"""Security headers, WebSocket gates, body limits, the access key and the TLS key's permissions."""

from __future__ import annotations

import logging
import stat
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from phonepose import security
from phonepose.app import create_app
from phonepose.security import AccessDependency, access_granted, ensure_access_key
from phonepose.settings import Settings, SettingsError, load_settings
from phonepose.tls import ensure_certificate

KEY = "k" * 16 + "-_0123456789AbCd"


def _settings(tmp_path: Path, **values: Any) -> Settings:
    web = tmp_path / "web"
    web.mkdir(exist_ok=True)
    (web / "index.html").write_text("<!doctype html><title>x</title>")
    return Settings(
        recordings=tmp_path / "recordings",
        state_dir=tmp_path / "state",
        web_dist=web,
        https=False,
        **values,
    )


@pytest.fixture
def client(tmp_path: Path) -> TestClient:
    return TestClient(create_app(_settings(tmp_path)))


# -- headers -------------------------------------------------------------------------------


@pytest.mark.parametrize("path", ["/api/health", "/", "/api/trials/nope", "/nowhere.js"])
def test_every_response_carries_the_security_headers(client: TestClient, path: str) -> None:
    response = client.get(path)
    csp = response.headers["content-security-policy"]
    directives = dict(d.strip().split(" ", 1) for d in csp.split(";"))
    assert directives["script-src"] == "'self'" and directives["style-src"] == "'self'"
    assert "unsafe-inline" not in csp and "unsafe-eval" not in csp
    assert directives["frame-ancestors"] == "'none'"
    assert "ws://testserver" in directives["connect-src"]
    assert "wss://testserver" in directives["connect-src"]
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.headers["referrer-policy"] == "no-referrer"
    assert response.headers["x-frame-options"] == "DENY"
    policy = response.headers["permissions-policy"]
    assert "accelerometer=(self)" in policy and "gyroscope=(self)" in policy


def test_a_strange_host_header_is_not_echoed_into_the_policy(client: TestClient) -> None:
    response = client.get("/api/health", headers={"host": "evil; script-src *"})
    csp = response.headers["content-security-policy"]
    assert "evil" not in csp and "script-src 'self';" in csp


def test_the_developer_docs_get_their_own_policy(client: TestClient) -> None:
    response = client.get("/docs")
    assert response.status_code == 200
    csp = response.headers["content-security-policy"]
    assert "https://cdn.jsdelivr.net" in csp and "frame-ancestors 'none'" in csp
    # ... and the app's pages do not.
    assert "jsdelivr" not in client.get("/").headers["content-security-policy"]


class _InlineFinder(HTMLParser):
    """Everything in a page that a CSP without 'unsafe-inline' would block."""

    def __init__(self) -> None:
        super().__init__()
        self.blocked: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        names = dict(attrs)
        if tag == "script" and not names.get("src"):
            self.blocked.append("inline <script>")
        if tag == "style":
            self.blocked.append("<style> element")
        if "style" in names:
            self.blocked.append(f"style attribute on <{tag}>")
        self.blocked += [f"{n} handler on <{tag}>" for n in names if n.startswith("on")]
        if names.get("href", "") and str(names["href"]).startswith("javascript:"):
            self.blocked.append("javascript: URL")


def _pages(repository: Path) -> list[Path]:
    web = repository / "web"
    sources = [web / "index.html", *sorted(web.glob("*/index.html"))]
    return sources + sorted((web / "dist").rglob("*.html"))


def test_the_web_pages_have_nothing_inline_that_the_policy_blocks(repository: Path) -> None:
    pages = _pages(repository)
    assert pages
    for page in pages:
        finder = _InlineFinder()
        finder.feed(page.read_text(encoding="utf-8"))
        assert finder.blocked == [], f"{page}: {finder.blocked}"


def test_the_built_scripts_need_no_eval(repository: Path) -> None:
    scripts = sorted((repository / "web" / "dist" / "assets").glob("*.js"))
    for script in scripts:
        text = script.read_text(encoding="utf-8")
        assert "new Function(" not in text and "eval(" not in text, script


# -- HTTP body limit -----------------------------------------------------------------------


def test_a_body_over_the_limit_is_refused_with_413(tmp_path: Path) -> None:
    client = TestClient(create_app(_settings(tmp_path, max_upload_bytes=4096)))
    response = client.post("/api/trials/import", content=b"t,ax\n" * 2000)
    assert response.status_code == 413
    assert "max_upload_bytes" in response.json()["detail"]
    assert response.headers["x-content-type-options"] == "nosniff"
    # ... and a body under it reaches the route (here: not a valid CSV).
    small = client.post("/api/trials/import", content=b"not,a,csv\n1,2,3\n")
    assert small.status_code == 422


def test_a_streamed_body_over_the_limit_is_refused(tmp_path: Path) -> None:
    client = TestClient(create_app(_settings(tmp_path, max_upload_bytes=4096)))

    def chunks() -> Any:
        for _ in range(10):
            yield b"x" * 1000

    response = client.post("/api/trials/import", content=chunks())
    assert response.status_code == 413
    assert client.get("/api/health").status_code == 200


# -- WebSockets ----------------------------------------------------------------------------


def _close_code(client: TestClient, path: str, headers: dict[str, str]) -> tuple[int, str]:
    with (
        pytest.raises(WebSocketDisconnect) as closed,
        client.websocket_connect(path, headers=headers) as ws,
    ):
        for _ in range(5):
            ws.receive_json()
    return closed.value.code, closed.value.reason


@pytest.mark.parametrize("path", ["/ws/phone", "/ws/viewer"])
def test_a_foreign_origin_is_refused_with_4003(client: TestClient, path: str) -> None:
    code, reason = _close_code(client, path, {"origin": "https://evil.example"})
    assert code == security.CLOSE_ORIGIN_REFUSED
    assert "https://evil.example" in reason and "allowed_origins" in reason


@pytest.mark.parametrize(
    "headers",
    [
        {},  # not a browser
        {"origin": "http://testserver"},  # the server's own page
        {"origin": "http://127.0.0.1:5173"},  # loopback
        {"origin": "http://localhost:8000"},
    ],
)
def test_own_loopback_and_originless_clients_are_admitted(
    client: TestClient, headers: dict[str, str]
) -> None:
    with client.websocket_connect("/ws/phone", headers=headers) as ws:
        ws.send_json({"type": "ping", "id": 7})
        assert _receive_type(ws, "pong")["id"] == 7


def test_allowed_origins_are_admitted(tmp_path: Path) -> None:
    settings = _settings(tmp_path, allowed_origins="https://lab.example:9443")
    client = TestClient(create_app(settings))
    with client.websocket_connect(
        "/ws/phone", headers={"origin": "https://lab.example:9443"}
    ) as ws:
        ws.send_json({"type": "ping", "id": 1})
        assert _receive_type(ws, "pong")["id"] == 1
    code, _ = _close_code(client, "/ws/phone", {"origin": "https://lab.example:9444"})
    assert code == security.CLOSE_ORIGIN_REFUSED


def _receive_type(ws: Any, kind: str) -> dict[str, Any]:
    for _ in range(10):
        message: dict[str, Any] = ws.receive_json()
        if message["type"] == kind:
            return message
    raise AssertionError(f"no {kind}")


@pytest.mark.parametrize(
    ("origin", "host", "allowed"),
    [
        (None, None, True),
        ("https://192.168.1.5:8443", "192.168.1.5:8443", True),
        ("https://192.168.1.5", "192.168.1.5:443", True),  # default port either way
        ("HTTPS://Phone.Local:8443/", "phone.local:8443", True),
        ("https://192.168.1.5:8443", "192.168.1.5:8000", False),  # another port
        ("https://192.168.1.6:8443", "192.168.1.5:8443", False),
        ("http://[::1]:1234", "192.168.1.5:8443", True),
        ("http://localhost", None, True),
        ("null", "192.168.1.5:8443", False),
        ("chrome-extension://abc", "abc", False),
        ("https://evil.example", None, False),
        ("https://evil.example/x", "evil.example", False),
        ("https://[zz", "x", False),
    ],
)
def test_origin_rules(origin: str | None, host: str | None, allowed: bool) -> None:
    assert security.origin_allowed(origin, host, Settings()) is allowed


def test_connections_per_client_are_limited_with_4009(tmp_path: Path) -> None:
    client = TestClient(create_app(_settings(tmp_path, max_connections_per_client=2)))
    with client.websocket_connect("/ws/viewer") as first:
        first.receive_json()
        with client.websocket_connect("/ws/viewer") as second:
            second.receive_json()
            code, reason = _close_code(client, "/ws/viewer", {})
            assert code == security.CLOSE_TOO_MANY_CONNECTIONS and "more than 2" in reason
            second.send_json({"type": "ping", "id": 2})
            assert _receive_type(second, "pong")["id"] == 2  # the others keep working
    with client.websocket_connect("/ws/viewer") as again:  # closed ones are counted off
        again.send_json({"type": "ping", "id": 3})
        assert _receive_type(again, "pong")["id"] == 3


def test_a_message_over_the_size_limit_closes_with_1009(tmp_path: Path) -> None:
    client = TestClient(create_app(_settings(tmp_path, max_message_bytes=2048)))
    with client.websocket_connect("/ws/viewer") as bystander:
        bystander.receive_json()
        with client.websocket_connect("/ws/phone") as ws:
            ws.send_text('{"type": "ping", "id": 1, "pad": "' + "é" * 1500 + '"}')
            with pytest.raises(WebSocketDisconnect) as closed:
                for _ in range(5):
                    ws.receive_json()
            assert closed.value.code == security.CLOSE_MESSAGE_TOO_BIG
            assert "2048 bytes" in closed.value.reason
        bystander.send_json({"type": "ping", "id": 9})
        assert _receive_type(bystander, "pong")["id"] == 9


# -- access --------------------------------------------------------------------------------


def test_access_granted_only_for_the_configured_key() -> None:
    settings = Settings(access_key=KEY)
    assert access_granted(KEY, settings)
    assert not access_granted(KEY[:-1], settings)
    assert not access_granted(KEY + "x", settings)
    assert not access_granted(None, settings)
    assert not access_granted("", settings)
    assert not access_granted(KEY, Settings())  # no key configured grants nothing


@pytest.mark.parametrize("bad", ["short", "has space in it here", "ü" * 20, "x" * 129])
def test_an_access_key_that_cannot_work_is_refused(bad: str) -> None:
    with pytest.raises(SettingsError, match="access_key"):
        load_settings({"access_key": bad})


def test_a_generated_access_key_is_kept_private_and_reused(tmp_path: Path) -> None:
    settings = Settings(state_dir=tmp_path / "state")
    first, configured = ensure_access_key(settings)
    assert not configured and first.access_key is not None and len(first.access_key) >= 32
    path = security.access_key_path(settings)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    path.chmod(0o644)
    again, _ = ensure_access_key(settings)
    assert again.access_key == first.access_key
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    given, configured = ensure_access_key(Settings(state_dir=tmp_path / "state", access_key=KEY))
    assert configured and given.access_key == KEY


def test_a_damaged_key_file_is_replaced(tmp_path: Path) -> None:
    settings = Settings(state_dir=tmp_path)
    security.access_key_path(settings).write_text("??")
    made, _ = ensure_access_key(settings)
    assert made.access_key is not None and made.access_key != "??"
    assert security.access_key_path(settings).read_text().strip() == made.access_key


def _guarded_app(tmp_path: Path) -> TestClient:
    app = FastAPI()
    app.state.settings = Settings(access_key=KEY, state_dir=tmp_path)

    @app.get("/trials/{trial_id}")
    def one(trial_id: str, access: AccessDependency) -> dict[str, Any]:
        return {"trial_id": trial_id, "everything": access.everything, "token": access.token}

    security.set_token_checker(app, lambda token, trial: token == "T1" and trial in ("a", None))
    return TestClient(app)


def test_require_access_key_by_query_or_header(tmp_path: Path) -> None:
    client = _guarded_app(tmp_path)
    assert client.get("/trials/a", params={"key": KEY}).json()["everything"] is True
    assert client.get("/trials/b", headers={"X-Phonepose-Key": KEY}).json()["everything"]
    wrong = client.get("/trials/a", params={"key": KEY[::-1]})
    assert wrong.status_code == 403 and wrong.json()["detail"] == "wrong access key"
    none = client.get("/trials/a")
    assert none.status_code == 403 and "access key" in none.json()["detail"]


def test_require_access_asks_the_hub_about_viewer_tokens(tmp_path: Path) -> None:
    client = _guarded_app(tmp_path)
    paired = client.get("/trials/a", params={"token": "T1"}).json()
    assert paired == {"trial_id": "a", "everything": False, "token": "T1"}
    assert client.get("/trials/a", headers={"X-Phonepose-Token": "T1"}).status_code == 200
    other = client.get("/trials/b", params={"token": "T1"})
    assert other.status_code == 403 and "not paired" in other.json()["detail"]
    assert client.get("/trials/a", params={"token": "T2"}).status_code == 403


def test_require_access_is_open_without_a_configured_key(tmp_path: Path) -> None:
    client = _guarded_app(tmp_path)
    client.app.state.settings = Settings(state_dir=tmp_path)  # type: ignore[attr-defined]
    assert client.get("/trials/b").json()["everything"] is True


def test_a_loopback_server_without_a_key_stays_open_and_quiet(tmp_path: Path) -> None:
    settings = Settings(state_dir=tmp_path, http_host="127.0.0.1", https_host="127.0.0.1")
    prepared, configured = security.prepare_access(settings)
    assert prepared.access_key is None and not configured
    assert security.exposure_warning(prepared, configured) is None
    assert not security.access_key_path(settings).exists()


def test_a_reachable_server_gets_a_key_and_a_warning_saying_what_is_exposed(
    tmp_path: Path,
) -> None:
    settings = Settings(state_dir=tmp_path, http_host="0.0.0.0", https_host="0.0.0.0")
    prepared, configured = security.prepare_access(settings)
    assert prepared.access_key is not None and not configured
    warning = security.exposure_warning(prepared, configured)
    assert warning is not None
    text = " ".join(warning.split())
    assert "HTTP 0.0.0.0:8000 and HTTPS 0.0.0.0:8443" in text
    assert "live pose" in text and "recording" in text and "PHONEPOSE_ACCESS_KEY" in text
    assert str(security.access_key_path(settings)) in text
    assert "not encrypted" in text  # plain HTTP on the LAN
    assert prepared.access_key not in text  # the key itself is only in the URL line


def test_a_configured_key_silences_the_warning(tmp_path: Path) -> None:
    settings = Settings(state_dir=tmp_path, https_host="0.0.0.0", access_key=KEY)
    prepared, configured = security.prepare_access(settings)
    assert configured and prepared.access_key == KEY
    assert security.exposure_warning(prepared, configured) is None
    assert not security.access_key_path(settings).exists()


def test_keys_and_tokens_are_redacted_from_access_logs() -> None:
    record = logging.LogRecord(
        "uvicorn.access",
        logging.INFO,
        __file__,
        1,
        '%s - "%s %s HTTP/%s" %d',
        ("127.0.0.1:5", "GET", f"/api/trials?key={KEY}&q=x&token=T9&device_token=D7", "1.1", 200),
        None,
    )
    assert security.RedactSecrets().filter(record)
    message = record.getMessage()
    assert KEY not in message and "T9" not in message and "D7" not in message
    assert "q=x" in message and "device_token=…" in message


# -- TLS -----------------------------------------------------------------------------------


def test_private_keys_are_written_0600(tmp_path: Path) -> None:
    paths = ensure_certificate(tmp_path, ["127.0.0.1", "localhost"])
    for key in (paths.key, tmp_path / "ca-key.pem"):
        assert stat.S_IMODE(key.stat().st_mode) == 0o600, key
    paths.key.chmod(0o644)
    renewed = ensure_certificate(tmp_path, ["127.0.0.1", "localhost", "192.168.9.9"])
    assert stat.S_IMODE(renewed.key.stat().st_mode) == 0o600


def test_every_trial_route_needs_the_key_when_one_is_set(tmp_path: Path) -> None:
    app = create_app(_settings(tmp_path, access_key=KEY))
    client = TestClient(app)
    spec = app.openapi()
    routes = [
        path.replace("{trial_id}", "20260101-000000-abcdef").replace("{tracker}", "seed")
        for path, item in spec["paths"].items()
        if path.startswith("/api/trials") and "get" in item
    ]
    assert "/api/trials" in routes and len(routes) >= 5
    for path in routes:
        refused = client.get(path)
        assert refused.status_code == 403, path
        assert "access key" in refused.json()["detail"], path
        allowed = client.get(path, headers={"X-Phonepose-Key": KEY})
        assert allowed.status_code in (200, 404), (path, allowed.status_code)
        assert client.get(path, params={"key": KEY}).status_code == allowed.status_code
