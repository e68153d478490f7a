"""Helpers of the browser tests (fixtures are in conftest.py): starting the real server, watching
consoles, CDP virtual motion sensors that make Chromium fire real, trusted motion events, and the
quaternion arithmetic the checks need.

Everything listens and connects on 127.0.0.1 only (HTTP and HTTPS).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import signal
import socket
import ssl
import subprocess
import time
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from playwright.sync_api import BrowserContext, CDPSession, ConsoleMessage, Page
from playwright.sync_api import Error as PlaywrightError

REPOSITORY = Path(__file__).resolve().parents[2]
ARTIFACTS = REPOSITORY / "test-artifacts"
PHONEPOSE = REPOSITORY / ".venv" / "bin" / "phonepose"
CHROMIUM = "/usr/bin/chromium"
LOOPBACK = "127.0.0.1"
# A name that resolves to 127.0.0.1 inside the browser only: an insecure (non-localhost) origin.
INSECURE_HOST = "phonepose-lan.invalid"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    f"--host-resolver-rules=MAP {INSECURE_HOST} {LOOPBACK}",
]
SERVER_START_TIMEOUT = 15.0  # s
SERVER_STOP_TIMEOUT = 5.0  # s, after SIGINT before SIGKILL
MOTION_SENSORS = ("accelerometer", "linear-acceleration", "gyroscope", "relative-orientation")
GRAVITY = 9.81  # m/s², what the scripted accelerometer reads at rest
# Console messages that are not errors even at level "error" (none so far). SwiftShader's
# "GPU stall due to ReadPixels" arrives as a warning and is not collected at all.
HARMLESS_CONSOLE: tuple[str, ...] = ()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind((LOOPBACK, 0))
        port: int = probe.getsockname()[1]
        return port


def get_json(url: str, *, context: ssl.SSLContext | None = None) -> Any:
    with urllib.request.urlopen(url, timeout=5, context=context) as response:
        return json.load(response)


def get_text(url: str) -> str:
    with urllib.request.urlopen(url, timeout=5) as response:
        text: str = response.read().decode("utf-8")
        return text


# -- the server ------------------------------------------------------------------------------


@dataclass
class Server:
    http_port: int
    https_port: int
    recordings: Path
    state_dir: Path
    log: Path
    tracker: str | None

    @property
    def url(self) -> str:
        return f"http://{LOOPBACK}:{self.http_port}"

    def api(self, path: str) -> Any:
        return get_json(self.url + path)

    def log_text(self) -> str:
        return self.log.read_text(encoding="utf-8", errors="replace")


def _wait_healthy(url: str, process: subprocess.Popen[bytes], log: Path) -> None:
    deadline = time.monotonic() + SERVER_START_TIMEOUT
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise RuntimeError(
                f"phonepose serve exited ({process.returncode}):\n"
                + log.read_text(errors="replace")
            )
        try:
            if get_json(url)["status"] == "ok":
                return
        except OSError:
            time.sleep(0.1)
    raise RuntimeError(f"no answer from {url} in {SERVER_START_TIMEOUT} s")


@contextlib.contextmanager
def running_server(
    root: Path,
    *,
    tracker: str | None = None,
    http_port: int | None = None,
    https_port: int | None = None,
    log_name: str = "server.log",
    extra_args: tuple[str, ...] = (),
) -> Iterator[Server]:
    """``phonepose serve`` on loopback ports (free ones by default), healthy; stopped by SIGINT
    (then kill). Its archive and certificate live under ``root``, so a second server on the
    same root and ports is the same server restarted."""
    found = Server(
        http_port=http_port or free_port(),
        https_port=https_port or free_port(),
        recordings=root / "recordings",
        state_dir=root / "state",
        log=root / log_name,
        tracker=tracker,
    )
    command = [
        str(PHONEPOSE),
        "serve",
        "--http-host",
        LOOPBACK,
        "--http-port",
        str(found.http_port),
        "--https-port",
        str(found.https_port),
        "--https-host",
        LOOPBACK,
        "--recordings",
        str(found.recordings),
        "--state-dir",
        str(found.state_dir),
    ]
    if tracker:
        command += ["--tracker", tracker]
    command += list(extra_args)  # e.g. ("--access-key", KEY)
    # The settings read PHONEPOSE_* variables; none of the caller's may reach this server.
    environment = {k: v for k, v in os.environ.items() if not k.startswith("PHONEPOSE_")}
    with found.log.open("wb") as log:
        process = subprocess.Popen(
            command, stdout=log, stderr=subprocess.STDOUT, env=environment, cwd=REPOSITORY
        )
    try:
        _wait_healthy(found.url + "/api/health", process, found.log)
        yield found
    finally:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(SERVER_STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def https_context(server: Server) -> ssl.SSLContext:
    """Trusts only the CA the server generated in its state folder."""
    return ssl.create_default_context(cafile=str(server.state_dir / "ca.pem"))


# -- the browser -----------------------------------------------------------------------------


@dataclass
class ConsoleErrors:
    """Console errors and uncaught exceptions of the pages it watches."""

    errors: list[str] = field(default_factory=list)
    allowed: list[Callable[[str], bool]] = field(default_factory=list)

    def watch(self, page: Page, name: str) -> None:
        def on_console(message: ConsoleMessage) -> None:
            if message.type == "error" and not message.text.startswith(HARMLESS_CONSOLE):
                self.errors.append(f"{name} console: {message.text}")

        page.on("console", on_console)
        page.on("pageerror", lambda error: self.errors.append(f"{name} pageerror: {error}"))

    def unexpected(self) -> list[str]:
        return [e for e in self.errors if not any(allow(e) for allow in self.allowed)]


# -- scripted motion -------------------------------------------------------------------------

Quaternion = tuple[float, float, float, float]  # [w, x, y, z], device → earth (here start frame)
Vector = tuple[float, float, float]


def axis_angle(axis: Vector, angle: float) -> Quaternion:
    """Rotation by ``angle`` (rad) about the unit ``axis``."""
    s = math.sin(angle / 2)
    return (math.cos(angle / 2), axis[0] * s, axis[1] * s, axis[2] * s)


def multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """a ⊗ b: rotate by b, then by a (intrinsically: a first, then b about the new axes)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def angle_between(a: Quaternion, b: Quaternion) -> float:
    """rad, the angle of the rotation that takes orientation a to b (sign of q ignored)."""
    norm_a = math.sqrt(sum(v * v for v in a))
    norm_b = math.sqrt(sum(v * v for v in b))
    dot = abs(sum(x * y for x, y in zip(a, b, strict=True))) / (norm_a * norm_b)
    return 2 * math.acos(min(1.0, dot))


@dataclass(frozen=True)
class MotionState:
    """What the virtual sensors read at one moment, device frame."""

    orientation: Quaternion  # device → earth
    gyroscope: Vector = (0.0, 0.0, 0.0)  # rad/s
    accelerometer: Vector = (0.0, 0.0, GRAVITY)  # m/s², including gravity
    linear_acceleration: Vector = (0.0, 0.0, 0.0)  # m/s²


class VirtualSensors:
    """Drives a page's motion sensors through CDP virtual sensors (Emulation.setSensorOverride*)."""

    def __init__(
        self, context: BrowserContext, page: Page, sensors: tuple[str, ...] = MOTION_SENSORS
    ) -> None:
        """``sensors``: the CDP sensor types driven; the others stay off, so the page's events
        carry null there (as a phone without that sensor gives)."""
        self.cdp: CDPSession = context.new_cdp_session(page)
        self.sensors = sensors

    # rad, the absolute orientation's yaw beyond the relative one's (where north is from the
    # relative frame's zero): what a phone's magnetometer adds.
    north_offset: float = 0.0

    def absolute(self, state: MotionState) -> Quaternion:
        """The absolute orientation of a state: its orientation turned about the vertical."""
        return multiply(axis_angle((0.0, 0.0, 1.0), self.north_offset), state.orientation)

    def enable(self, first: MotionState) -> None:
        """Call before page.goto: no motion event fires until every sensor has a reading."""
        for sensor in self.sensors:
            self.cdp.send("Emulation.setSensorOverrideEnabled", {"enabled": True, "type": sensor})
        self.set(first)

    def set(self, state: MotionState) -> None:
        w, x, y, z = state.orientation
        readings: dict[str, dict[str, Any]] = {
            "accelerometer": {"xyz": _xyz(state.accelerometer)},
            "linear-acceleration": {"xyz": _xyz(state.linear_acceleration)},
            "gyroscope": {"xyz": _xyz(state.gyroscope)},
            "relative-orientation": {"quaternion": {"x": x, "y": y, "z": z, "w": w}},
            # The earth frame's y is north: the same quaternion, turned by the heading.
            "absolute-orientation": {"quaternion": _quaternion(self.absolute(state))},
        }
        for sensor, reading in readings.items():
            if sensor not in self.sensors:
                continue
            self.cdp.send(
                "Emulation.setSensorOverrideReadings", {"type": sensor, "reading": reading}
            )


def _quaternion(q: Quaternion) -> dict[str, float]:
    w, x, y, z = q
    return {"x": x, "y": y, "z": z, "w": w}


def _xyz(vector: Vector) -> dict[str, float]:
    return {"x": vector[0], "y": vector[1], "z": vector[2]}


def play(
    sensors: VirtualSensors,
    script: Callable[[float], MotionState],
    duration: float,
    *,
    rate_hz: float = 60.0,
    at: dict[float, Callable[[], None]] | None = None,
) -> None:
    """Pushes ``script(t)`` at ``rate_hz`` for ``duration`` s of wall time.

    Readings follow the wall clock, not a tick count, so a slow CDP call shortens a step rather
    than stretching the motion. ``at`` maps script times to callbacks (checkpoints), each run once
    at the first tick at or after its time.
    """
    waiting = sorted((at or {}).items())
    start = time.monotonic()
    tick = 1.0 / rate_hz
    next_tick = start
    while True:
        now = time.monotonic() - start
        if now >= duration:
            break
        sensors.set(script(now))
        while waiting and waiting[0][0] <= now:
            waiting.pop(0)[1]()
        next_tick += tick
        time.sleep(max(0.0, next_tick - time.monotonic()))
    sensors.set(script(duration))
    for _, callback in waiting:
        callback()


def wait_for(condition: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if condition():
                return
        except (OSError, PlaywrightError):
            pass
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def save_screenshot(page: Page, name: str) -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / name
    page.screenshot(path=str(path))
    return path
