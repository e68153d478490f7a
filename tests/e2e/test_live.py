"""End to end: real server, headless Chromium, CDP virtual sensors → phone page → server tracker →
viewer page, and the archive afterwards.

Frames: the script's orientation is device → earth, with the earth frame chosen equal to the
tracker's start frame (the phone starts flat, face up, so its x axis is horizontal and becomes the
start frame's x). The viewer's `modelQuaternion` is device → start frame, so the two compare
directly.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import BrowserContext, Page, expect

from .support import (
    GRAVITY,
    INSECURE_HOST,
    LOOPBACK,
    ConsoleErrors,
    MotionState,
    Quaternion,
    Server,
    VirtualSensors,
    angle_between,
    axis_angle,
    get_json,
    get_text,
    https_context,
    multiply,
    play,
    running_server,
    save_screenshot,
    wait_for,
)

pytestmark = pytest.mark.browser

# The scripted motion, s of script time.
FLAT = 2.0  # lie flat, face up
TURN = 2.0  # rotate 90° about z (counter-clockwise seen from above)
HOLD_AFTER_TURN = 1.0
TILT = 2.0  # rotate 90° about the device's x axis: the top edge comes up, the screen faces us
HOLD_AT_END = 2.0
TURN_END = FLAT + TURN
TILT_START = TURN_END + HOLD_AFTER_TURN
TILT_END = TILT_START + TILT
SCRIPT_END = TILT_END + HOLD_AT_END
QUARTER_TURN = math.pi / 2  # rad
TURN_RATE = QUARTER_TURN / TURN  # rad/s
TILT_RATE = QUARTER_TURN / TILT  # rad/s
Z_AXIS = (0.0, 0.0, 1.0)
X_AXIS = (1.0, 0.0, 0.0)
TURNED = axis_angle(Z_AXIS, QUARTER_TURN)
UPRIGHT = multiply(TURNED, axis_angle(X_AXIS, QUARTER_TURN))  # turn, then tilt about the new x

# Checkpoints: late in each hold, so the filter has settled and the last pose has arrived.
CHECK_TURNED = TILT_START - 0.15  # s
# The tilt is checked once the script ends, while the phone keeps holding the last pose: the
# accelerometer corrects tilt over about a second, and on a loaded machine the pages and the
# tracker run late, so a check at a fixed instant can catch it settling. A wrong axis, sign or
# frame never settles. (Yaw has no reference to settle to: it is checked at its instant.)
SETTLE_TIMEOUT = 5.0  # s of holding still for the tilt to come within the tolerance
HOLD_STEP = 0.2  # s of readings pushed between two looks at the viewer

# Orientation tolerance. What limits agreement with the script:
# - Chromium rounds rotation rates to 0.1 °/s (exact here: 45 °/s) and angles to 0.1°;
# - the script switches the gyroscope on and off on a wall-clock tick (~16.7 ms) while the
#   events sample it on their own 60 Hz clock: up to one event period at 45 °/s, ≈ 0.75° per
#   switch, and yaw has no reference (no magnetometer) to pull it back;
# - the fused orientation lags the script by its filter (the accelerometer correction settles
#   tilt over ~1 s), and the viewer draws the pose of the last batch (50 ms of samples).
# 5° leaves room for those and still fails on a wrong axis, sign or frame (those give ≥ 45°).
ORIENTATION_TOLERANCE = math.radians(5.0)

EVENTS_TIMEOUT = 5.0  # s for the first samples to reach the server
STOP_TIMEOUT = 10.0  # s for every batch to be acknowledged and the trial closed


def scripted_motion(t: float) -> MotionState:
    """The test's motion at script time t (s): flat, turn about z, hold, tilt upright, hold."""
    if t < FLAT:
        return MotionState(orientation=(1.0, 0.0, 0.0, 0.0))
    if t < TURN_END:
        yaw = TURN_RATE * (t - FLAT)
        return MotionState(orientation=axis_angle(Z_AXIS, yaw), gyroscope=(0.0, 0.0, TURN_RATE))
    if t < TILT_START:
        return MotionState(orientation=TURNED)
    if t < TILT_END:
        tilt = TILT_RATE * (t - TILT_START)
        # Gravity's reaction in the device frame goes from +z (face up) to +y (top edge up).
        return MotionState(
            orientation=multiply(TURNED, axis_angle(X_AXIS, tilt)),
            gyroscope=(TILT_RATE, 0.0, 0.0),
            accelerometer=(0.0, GRAVITY * math.sin(tilt), GRAVITY * math.cos(tilt)),
        )
    return MotionState(orientation=UPRIGHT, accelerometer=(0.0, GRAVITY, 0.0))


def page_state(page: Page) -> dict[str, Any]:
    state: dict[str, Any] = page.evaluate("() => JSON.parse(JSON.stringify(window.__phonepose))")
    return state


def open_phone(
    context: BrowserContext, url: str, console: ConsoleErrors, first: MotionState | None
) -> tuple[Page, VirtualSensors | None]:
    """The phone page, virtual sensors enabled before goto (Chromium needs that), Start pressed."""
    page = context.new_page()
    console.watch(page, "phone")
    sensors = None
    if first is not None:
        sensors = VirtualSensors(context, page)
        sensors.enable(first)
    page.goto(url)
    page.get_by_test_id("start").click()
    return page, sensors


def stored_times(server: Server, trial_id: str) -> list[float]:
    """s, every stored sample time of a trial, in file order; checks the batches are 0, 1, 2 …"""
    lines = get_text(f"{server.url}/api/trials/{trial_id}/samples.jsonl").splitlines()
    batches = [json.loads(line) for line in lines]
    assert [batch["seq"] for batch in batches] == list(range(len(batches)))
    return [sample["t"] for batch in batches for sample in batch["samples"]]


def stop_and_wait(server: Server, phone: Page) -> tuple[dict[str, Any], dict[str, Any]]:
    """Stop; wait until every batch is acknowledged and the trial closed: (page state, meta)."""
    phone.get_by_test_id("stop").click()
    wait_for(
        lambda: (s := page_state(phone))["samplesAcked"] == s["samplesSent"],
        STOP_TIMEOUT,
        "every sample acknowledged",
    )
    state = page_state(phone)
    trial_id = state["trialId"]
    assert trial_id, "the phone never learned its trial id"
    wait_for(
        lambda: server.api(f"/api/trials/{trial_id}")["status"] == "complete",
        STOP_TIMEOUT,
        "the trial to be closed",
    )
    listed = {t["trial_id"]: t for t in server.api("/api/trials")["trials"]}
    return state, listed[trial_id]


def stop_and_check_archive(server: Server, phone: Page) -> tuple[dict[str, Any], dict[str, Any]]:
    """Stop, then: the trial holds exactly the acknowledged samples, once each, in time order."""
    state, meta = stop_and_wait(server, phone)
    assert meta["samples"] == state["samplesAcked"] > 0
    times = stored_times(server, state["trialId"])
    assert len(times) == meta["samples"]
    assert all(a < b for a, b in itertools.pairwise(times)), "stored twice or out of order"
    return state, meta


def test_server_answers_https_on_loopback(server: Server) -> None:
    url = f"https://{LOOPBACK}:{server.https_port}/api/health"
    assert get_json(url, context=https_context(server))["status"] == "ok"


def test_scripted_motion_reaches_viewer_and_archive(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    began = time.monotonic()
    viewer = context.new_page()
    console_errors.watch(viewer, "viewer")
    viewer.goto(server.url + "/")
    phone, sensors = open_phone(
        context, server.url + "/phone/", console_errors, scripted_motion(0.0)
    )
    assert sensors is not None
    wait_for(lambda: page_state(phone)["samplesAcked"] > 0, EVENTS_TIMEOUT, "first acks")
    device_id = page_state(phone)["deviceId"]
    wait_for(
        lambda: page_state(viewer)["selected"] == device_id,
        EVENTS_TIMEOUT,
        "the viewer to list and pick the phone",
    )
    # The list is redrawn when the server refreshes it (every second): wait, do not sample.
    expect(viewer.locator(f'[data-phone-id="{device_id}"]')).to_be_visible(timeout=5000)

    measured: dict[str, float] = {}

    def check(name: str, expected: Quaternion) -> None:
        w, x, y, z = page_state(viewer)["modelQuaternion"]
        q = (w, x, y, z)
        measured[name] = math.degrees(angle_between(q, expected))
        print(f"{name}: viewer q = {q}, error {measured[name]:.2f}°")

    play(sensors, scripted_motion, SCRIPT_END, at={CHECK_TURNED: lambda: check("turned", TURNED)})
    settle_by = time.monotonic() + SETTLE_TIMEOUT
    check("upright", UPRIGHT)
    while measured["upright"] >= math.degrees(ORIENTATION_TOLERANCE) and (
        time.monotonic() < settle_by
    ):
        play(sensors, lambda _: scripted_motion(SCRIPT_END), HOLD_STEP)
        check("upright", UPRIGHT)
    save_screenshot(viewer, "viewer.png")
    viewer_state = page_state(viewer)
    assert viewer_state["pose"] is not None and viewer_state["framesRendered"] > 0
    _, meta = stop_and_check_archive(server, phone)
    print(
        f"samples {meta['samples']}, tracker {meta['tracker']}, "
        f"{time.monotonic() - began:.1f} s, errors {measured}"
    )
    assert measured["turned"] < math.degrees(ORIENTATION_TOLERANCE), measured
    assert measured["upright"] < math.degrees(ORIENTATION_TOLERANCE), measured


@pytest.mark.parametrize(
    ("host", "sensors", "problem"),
    [
        (LOOPBACK, False, "no_sensor"),  # headless Chromium: one devicemotion with every field null
        (INSECURE_HOST, True, "insecure_context"),  # http:// on a LAN-like name: no events at all
    ],
)
def test_phone_page_explains_missing_motion(
    server: Server,
    context: BrowserContext,
    console_errors: ConsoleErrors,
    host: str,
    sensors: bool,
    problem: str,
) -> None:
    url = f"http://{host}:{server.http_port}/phone/"
    phone, _ = open_phone(context, url, console_errors, scripted_motion(0.0) if sensors else None)
    box = phone.get_by_test_id("problem")
    box.wait_for(state="visible", timeout=3000)  # the page explains 1.5 s after Start
    state = page_state(phone)
    assert state["problem"] == problem and state["samplesSent"] == 0
    assert box.get_attribute("data-problem") == problem
    assert len(box.inner_text()) > 40


OFFLINE = 3.0  # s without network
STREAM_BEFORE = 2.0  # s
STREAM_AFTER = 3.0  # s
STALL_SAMPLES = 60  # samples (~1 s) at least waiting for acks at the end of the offline window


def test_network_drop_loses_no_samples(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    phone, sensors = open_phone(
        context, server.url + "/phone/", console_errors, scripted_motion(0.0)
    )
    assert sensors is not None
    wait_for(lambda: page_state(phone)["samplesAcked"] > 0, EVENTS_TIMEOUT, "first acks")
    trial_id = page_state(phone)["trialId"]
    play(sensors, scripted_motion, STREAM_BEFORE)
    context.set_offline(True)
    play(sensors, scripted_motion, OFFLINE)
    offline_end = page_state(phone)
    context.set_offline(False)
    play(sensors, scripted_motion, STREAM_AFTER)
    state, meta = stop_and_check_archive(server, phone)
    print(
        f"end of offline: {offline_end['connection']}, sent {offline_end['samplesSent']}, "
        f"acked {offline_end['samplesAcked']}; after Stop: sent {state['samplesSent']}, "
        f"stored {meta['samples']}"
    )
    # The drop was real: acks stopped while batches kept being made.
    assert offline_end["samplesSent"] - offline_end["samplesAcked"] >= STALL_SAMPLES
    assert state["trialId"] == trial_id
    assert meta["samples"] == state["samplesSent"]


def test_server_restart_keeps_every_sample(
    tmp_path: Path, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    """The server stops (its open trial is kept as interrupted) and comes back on the same
    ports: the phone reconnects, says which trial it holds, the server resumes it, and the one
    trial has every sample the page made, each once."""
    # While the server is down, Chromium reports each failed reconnect or fetch as an error.
    console_errors.allowed.append(lambda text: "WebSocket connection to" in text)
    console_errors.allowed.append(lambda text: "ERR_CONNECTION_REFUSED" in text)
    with running_server(tmp_path) as first:
        phone, sensors = open_phone(
            context, first.url + "/phone/", console_errors, scripted_motion(0.0)
        )
        assert sensors is not None
        wait_for(lambda: page_state(phone)["samplesAcked"] > 0, EVENTS_TIMEOUT, "first acks")
        first_trial = page_state(phone)["trialId"]
        play(sensors, scripted_motion, STREAM_BEFORE)
    # Down: the phone keeps making batches, and keeps trying to reconnect.
    play(sensors, scripted_motion, 1.0)
    with running_server(
        tmp_path, http_port=first.http_port, https_port=first.https_port, log_name="server-2.log"
    ) as second:
        play(sensors, scripted_motion, STREAM_AFTER)
        state, _ = stop_and_wait(second, phone)
        meta = second.api(f"/api/trials/{first_trial}")
        times = stored_times(second, first_trial)
    print(
        f"restart: trial {meta['status']} {meta['samples']} samples, resumed "
        f"{len(meta.get('resumed_ms', []))} time(s), sent {state['samplesSent']}"
    )
    assert state["trialId"] == first_trial and meta["status"] == "complete"
    assert len(meta.get("resumed_ms", [])) == 1
    assert len(times) == len(set(times)) == state["samplesSent"], "samples were lost or doubled"
