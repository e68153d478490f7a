"""End to end, the laptop's pages: the live viewer (WebGL renders, the model turns with the phone,
several phones in their colours, plots, pairing code), the trial list and trial page (search,
downloads that re-import to the same samples, replay scrubbing to the recorded pose, re-run,
compare, delete), and the report page (its table equals the server's numbers). Every page is
watched for console errors.

Frames: the replay's model is in the run's start frame, as the server's run trajectory is, so the
two compare directly.
"""

from __future__ import annotations

import json
import math
import re
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect

from phonepose.canonical_csv import write_csv
from phonepose.core import simulate as sim

from .conftest import VIEWPORT
from .support import (
    GRAVITY,
    ConsoleErrors,
    MotionState,
    Server,
    VirtualSensors,
    angle_between,
    axis_angle,
    get_text,
    play,
    running_server,
    save_screenshot,
    wait_for,
)

pytestmark = pytest.mark.browser

Z_AXIS = (0.0, 0.0, 1.0)
FLAT_S = 1.5  # s, the phone lies flat
TURN_S = 2.0  # s, then turns 90° about z
HOLD_S = 1.5  # s, then holds
TURN_RATE = (math.pi / 2) / TURN_S  # rad/s
TURNED = axis_angle(Z_AXIS, math.pi / 2)
EVENTS_TIMEOUT = 10.0  # s
RUN_TIMEOUT = 60.0  # s for a tracker run on the server (2 shared cores)
PIXELS = (96, 60)  # the canvas read back at this size
CHANGED_LEVEL = 40  # 0–255 summed over RGB: a pixel that changed
MIN_CHANGED_PIXELS = 150  # of 96 × 60 (the middle of the view); a 90° turn from above: ~330
PAIR_CODE = re.compile(r"^[A-Z2-9]{6}$")
REPLAY_AT_S = 3.3  # s from the start of the trial
POSITION_TOLERANCE = 1e-6  # m, the drawn model against the interpolated run
ANGLE_TOLERANCE_DEG = 0.05  # the same for the orientation
# Live: the phone's pose against the script, loosely: this test is about drawing what the server
# sends (ANGLE_DRAWN_DEG), and test_live.py bounds the pipeline's own error (5°) with one phone.
# With two phones and WebGL on two shared cores the turn was measured 7–15° short; 30° still
# fails on a wrong axis, sign or frame (those give ≥ 45°).
ANGLE_LIVE_DEG = 30.0
ANGLE_DRAWN_DEG = 0.5  # the drawn model against the phone's latest pose, once caught up


def turning(t: float) -> MotionState:
    if t < FLAT_S:
        return MotionState(orientation=(1.0, 0.0, 0.0, 0.0))
    if t < FLAT_S + TURN_S:
        angle = TURN_RATE * (t - FLAT_S)
        return MotionState(orientation=axis_angle(Z_AXIS, angle), gyroscope=(0.0, 0.0, TURN_RATE))
    return MotionState(orientation=TURNED)


MOVE_ACCELERATION = 1.5  # m/s², along the device's x axis, then as much back
MOVE_S = 1.2  # s: half speeding up, half slowing down (about 0.5 m)
REST_AFTER_MOVE_S = 2.5  # s, still: long enough for the rest that ends the move
CORRECTION_TIMEOUT = 10.0  # s


def moving(t: float) -> MotionState:
    """Turned (as `turning` ends), a push along device x and back, then still."""
    if t < MOVE_S / 2:
        a = MOVE_ACCELERATION
    elif t < MOVE_S:
        a = -MOVE_ACCELERATION
    else:
        a = 0.0
    return MotionState(
        orientation=TURNED, accelerometer=(a, 0.0, GRAVITY), linear_acceleration=(a, 0.0, 0.0)
    )


def state(page: Page) -> dict[str, Any]:
    found: dict[str, Any] = page.evaluate("() => JSON.parse(JSON.stringify(window.__phonepose))")
    return found


CANVAS_PIXELS = """([selector, width, height]) => {
  const source = document.querySelector(selector);
  const small = document.createElement("canvas");
  small.width = width;
  small.height = height;
  const context = small.getContext("2d");
  // The middle of the view, where the follow and top cameras keep the chosen phone.
  const w = source.width * 0.3, h = source.height * 0.4;
  const x = (source.width - w) / 2, y = (source.height - h) / 2;
  context.drawImage(source, x, y, w, h, 0, 0, width, height);
  return Array.from(context.getImageData(0, 0, width, height).data);
}"""


def canvas_pixels(page: Page, selector: str) -> list[int]:
    pixels: list[int] = page.evaluate(CANVAS_PIXELS, [selector, *PIXELS])
    return pixels


def changed_pixels(a: list[int], b: list[int]) -> int:
    count = 0
    for k in range(0, len(a), 4):
        if sum(abs(a[k + c] - b[k + c]) for c in range(3)) > CHANGED_LEVEL:
            count += 1
    return count


def model_angle(page: Page, expected: tuple[float, float, float, float]) -> float:
    """deg between the drawn model's orientation and the expected one."""
    w, x, y, z = state(page)["modelQuaternion"]
    return math.degrees(angle_between((w, x, y, z), expected))


def settled_near(page: Page, expected: tuple[float, float, float, float]) -> bool:
    """The drawn model shows the phone's latest pose (interpolation caught up), and that pose is
    near the scripted one."""
    found = state(page)
    if found["pose"] is None:
        return False
    w, x, y, z = found["pose"]["q"]
    latest = (w, x, y, z)
    return (
        model_angle(page, latest) < ANGLE_DRAWN_DEG
        and math.degrees(angle_between(latest, expected)) < ANGLE_LIVE_DEG
    )


def distinct_colours(pixels: list[int]) -> int:
    return len({tuple(pixels[k : k + 3]) for k in range(0, len(pixels), 4)})


def open_phone(
    context: BrowserContext, server: Server, console: ConsoleErrors, name: str
) -> tuple[Page, VirtualSensors]:
    page = context.new_page()
    console.watch(page, name)
    sensors = VirtualSensors(context, page)
    sensors.enable(turning(0.0))
    page.goto(server.url + "/phone/")
    page.get_by_test_id("start").click()
    return page, sensors


def post(url: str, body: bytes, content_type: str = "text/csv") -> Any:
    request = urllib.request.Request(
        url, data=body, method="POST", headers={"Content-Type": content_type}
    )
    with urllib.request.urlopen(request, timeout=RUN_TIMEOUT) as response:
        return json.load(response)


def import_simulated(server: Server, name: str, seed: int) -> str:
    csv_text = write_csv(sim.simulate("semicircle", seed=seed))
    meta = post(f"{server.url}/api/trials/import?name={quote(name)}", csv_text.encode("utf-8"))
    trial_id: str = meta["trial_id"]
    return trial_id


def stored_samples(server: Server, trial_id: str) -> list[dict[str, Any]]:
    text = get_text(f"{server.url}/api/trials/{trial_id}/samples.jsonl")
    return [s for line in text.splitlines() if line for s in json.loads(line)["samples"]]


# -- the live viewer -------------------------------------------------------------------------


def test_live_viewer_renders_turns_the_model_and_shows_every_phone(
    server: Server, context: BrowserContext, browser: Browser, console_errors: ConsoleErrors
) -> None:
    # Each page in its own browser profile: its own window (none is a background tab, which
    # Chromium throttles) and its own device id (the server sees two phones).
    viewer_context = browser.new_context(viewport=VIEWPORT)
    other_context = browser.new_context()
    viewer = viewer_context.new_page()
    console_errors.watch(viewer, "viewer")
    viewer.goto(server.url + "/")
    wait_for(lambda: state(viewer)["pairCode"] is not None, EVENTS_TIMEOUT, "the viewer welcome")
    code = state(viewer)["pairCode"]
    assert PAIR_CODE.match(code), code
    expect(viewer.get_by_test_id("pair-code")).to_have_text(code)
    qr = viewer.get_by_test_id("pair-qr")
    expect(qr).to_be_visible()
    wait_for(lambda: qr.evaluate("img => img.naturalWidth") > 0, EVENTS_TIMEOUT, "the QR code")
    assert f"pair={code}" in (qr.get_attribute("src") or "").replace("%3D", "=")

    phone, sensors = open_phone(context, server, console_errors, "phone")
    second, _ = open_phone(other_context, server, console_errors, "second phone")
    wait_for(lambda: len(state(viewer)["phonesSeen"]) >= 2, EVENTS_TIMEOUT, "two phones drawn")
    device_id = phone.evaluate("() => window.__phonepose.deviceId")
    viewer.locator(f'[data-phone-id="{device_id}"]').click()
    viewer.get_by_test_id("camera-top").click()
    play(sensors, turning, FLAT_S - 0.2)
    wait_for(lambda: settled_near(viewer, (1.0, 0.0, 0.0, 0.0)), EVENTS_TIMEOUT, "the model flat")
    flat = state(viewer)
    before = canvas_pixels(viewer, "[data-testid=scene] canvas")
    save_screenshot(viewer, "viewer-app-flat.png")
    play(sensors, lambda t: turning(t + FLAT_S - 0.2), TURN_S + HOLD_S)
    # The phone's batches may trail the script on a loaded machine: wait for the turned pose.
    wait_for(lambda: settled_near(viewer, TURNED), EVENTS_TIMEOUT, "the model turned")
    frames = state(viewer)["framesRendered"]
    wait_for(lambda: state(viewer)["framesRendered"] > frames + 3, EVENTS_TIMEOUT, "new frames")
    turned = state(viewer)
    after = canvas_pixels(viewer, "[data-testid=scene] canvas")
    save_screenshot(viewer, "viewer-app-turned.png")

    # The canvas draws a scene (not one flat colour) and the model visibly turned.
    assert distinct_colours(before) > 20
    changed = changed_pixels(before, after)
    print(f"changed pixels {changed} of {PIXELS[0] * PIXELS[1]}")
    assert changed >= MIN_CHANGED_PIXELS
    assert turned["selected"] == device_id and flat["selected"] == device_id
    assert turned["restMarkers"] >= 1  # it lay still before turning: a rest on its path
    # Interpolated: drawn a little behind the newest pose, never ahead of it.
    assert turned["displayTime"] is not None and turned["displayTime"] <= turned["pose"]["t"]
    # Handles: phones seen, the chosen phone's pose and path, plots from the pose series.
    assert turned["cameraMode"] == "top" and turned["pathPoints"] > 0
    assert turned["pathLength"] >= 0.0 and turned["plotPoints"] > 0
    assert turned["selected"] in turned["phonesSeen"]
    # Two phones, two colours in the list (the session's server may still list phones of
    # earlier tests whose trials wait to be resumed: look at these two).
    ours = (device_id, second.evaluate("() => window.__phonepose.deviceId"))
    swatches = [
        viewer.locator(f'[data-testid=phone-item][data-phone-id="{phone_id}"] .swatch')
        for phone_id in ours
    ]
    for swatch in swatches:
        expect(swatch).to_have_count(1)
    colours = {swatch.evaluate("e => getComputedStyle(e).backgroundColor") for swatch in swatches}
    assert len(colours) == 2, colours
    # A move, then a rest: the tracker corrects the move and the viewer splices it in.
    play(sensors, moving, MOVE_S + REST_AFTER_MOVE_S)
    wait_for(lambda: state(viewer)["corrections"] >= 1, CORRECTION_TIMEOUT, "a correction")
    moved = state(viewer)
    assert moved["pathLength"] > 0.05 and moved["restMarkers"] >= 2
    save_screenshot(viewer, "viewer-app-moved.png")
    # The read-only handle refuses writes.
    viewer.evaluate("() => { try { window.__phonepose.pathLength = -1 } catch {} }")
    assert state(viewer)["pathLength"] >= 0.0
    phone.close()
    other_context.close()
    viewer_context.close()


def test_viewer_keeps_its_pair_code_across_a_reload(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    viewer = context.new_page()
    console_errors.watch(viewer, "viewer")
    viewer.goto(server.url + "/")
    wait_for(lambda: state(viewer)["pairCode"] is not None, EVENTS_TIMEOUT, "the viewer welcome")
    code = state(viewer)["pairCode"]
    viewer.reload()
    wait_for(lambda: state(viewer)["pairCode"] is not None, EVENTS_TIMEOUT, "the welcome again")
    assert state(viewer)["pairCode"] == code


ACCESS_KEY = "viewer-app-test-key-0123456789"  # the paired server's access key
PAIR_TIMEOUT = 10.0  # s


def test_pairing_a_phone_shows_it_to_that_viewer_only_and_survives_reloads(
    tmp_path: Path, browser: Browser, console_errors: ConsoleErrors
) -> None:
    """A server with an access key: viewers see only the phones paired with their code."""
    with running_server(tmp_path, extra_args=("--access-key", ACCESS_KEY)) as paired_server:
        contexts = [browser.new_context(viewport=VIEWPORT) for _ in range(3)]
        try:
            mine, other, phone_context = contexts
            viewer = mine.new_page()
            console_errors.watch(viewer, "paired viewer")
            viewer.goto(paired_server.url + "/")
            wait_for(lambda: state(viewer)["pairCode"] is not None, PAIR_TIMEOUT, "a pair code")
            code = state(viewer)["pairCode"]
            assert state(viewer)["access"] == "paired"
            stranger = other.new_page()
            console_errors.watch(stranger, "other viewer")
            stranger.goto(paired_server.url + "/")
            wait_for(lambda: state(stranger)["pairCode"] is not None, PAIR_TIMEOUT, "its code")
            assert state(stranger)["pairCode"] != code

            # The phone opens the URL the QR code holds (on loopback: the HTTP phone page).
            phone = phone_context.new_page()
            console_errors.watch(phone, "paired phone")
            sensors = VirtualSensors(phone_context, phone)
            sensors.enable(turning(0.0))
            phone.goto(f"{paired_server.url}/phone/?pair={code}")
            phone.get_by_test_id("start").click()
            device_id = phone.evaluate("() => window.__phonepose.deviceId")
            wait_for(lambda: device_id in state(viewer)["phonesSeen"], PAIR_TIMEOUT, "paired")
            play(sensors, turning, 1.0)
            assert state(stranger)["phonesSeen"] == []
            assert all(p["phone_id"] != device_id for p in state(stranger)["phones"])

            # Reload both sides: the same code, still paired.
            viewer.reload()
            wait_for(lambda: state(viewer)["pairCode"] is not None, PAIR_TIMEOUT, "the code")
            assert state(viewer)["pairCode"] == code
            phone.reload()  # the pair code is kept by the phone page; it resumes its trial
            resumed = phone.get_by_test_id("start")
            if resumed.is_enabled():
                resumed.click()
            viewer.reload()  # a fresh viewer state: only poses sent after the phone came back
            wait_for(lambda: device_id in state(viewer)["phonesSeen"], PAIR_TIMEOUT, "still paired")
            assert state(viewer)["pairCode"] == code
            assert state(stranger)["phonesSeen"] == []
            save_screenshot(viewer, "viewer-app-paired.png")
        finally:
            for context in contexts:
                context.close()


# -- trials ----------------------------------------------------------------------------------


def test_trial_list_search_and_filters(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    first = import_simulated(server, "listcheck-alpha", 21)
    second = import_simulated(server, "listcheck-beta", 22)
    page = context.new_page()
    console_errors.watch(page, "trials")
    page.goto(server.url + "/trials/")
    page.get_by_test_id("filter-q").fill("listcheck")
    page.get_by_test_id("filter-apply").click()
    wait_for(lambda: set(state(page)["trials"]) == {first, second}, EVENTS_TIMEOUT, "two rows")
    page.get_by_test_id("filter-q").fill("listcheck beta")
    page.get_by_test_id("filter-apply").click()
    wait_for(lambda: state(page)["trials"] == [second], EVENTS_TIMEOUT, "one row")
    expect(page.get_by_test_id("trial-row")).to_have_count(1)
    page.get_by_test_id("filter-truth").select_option("false")  # both have truth: none left
    wait_for(lambda: state(page)["trials"] == [], EVENTS_TIMEOUT, "no row")
    page.get_by_test_id("filter-truth").select_option("true")
    wait_for(lambda: state(page)["trials"] == [second], EVENTS_TIMEOUT, "the row again")
    page.get_by_test_id("filter-from").fill("2001-01-01")
    page.get_by_test_id("filter-to").fill("2001-01-02")
    page.get_by_test_id("filter-to").dispatch_event("change")
    wait_for(lambda: state(page)["trials"] == [], EVENTS_TIMEOUT, "no trial in 2001")
    save_screenshot(page, "viewer-app-trials.png")


def test_trial_page_downloads_replay_rerun_compare_and_delete(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors, tmp_path: Path
) -> None:
    trial_id = import_simulated(server, "detailcheck", 31)
    page = context.new_page()
    console_errors.watch(page, "trial")
    page.goto(f"{server.url}/trial/?id={trial_id}")
    wait_for(lambda: state(page)["runPoints"] > 0, RUN_TIMEOUT, "the first run")

    # A downloaded CSV re-imports to identical samples.
    with page.expect_download() as download:
        page.get_by_test_id("download-csv").click()
    path = tmp_path / "trial.csv"
    download.value.save_as(path)
    again = post(f"{server.url}/api/trials/import?name=reimported", path.read_bytes())
    original, copy = stored_samples(server, trial_id), stored_samples(server, again["trial_id"])
    assert len(copy) == len(original) > 0
    t0 = original[0]["t"]
    for a, b in zip(original, copy, strict=True):
        assert b["t"] == a["t"] - t0
        assert {k: v for k, v in b.items() if k != "t"} == {k: v for k, v in a.items() if k != "t"}
    assert get_text(f"{server.url}/api/trials/{again['trial_id']}/trial.csv") == path.read_text()
    for testid in ("download-jsonl", "download-zip"):
        href = page.get_by_test_id(testid).get_attribute("href")
        assert href is not None
        with urllib.request.urlopen(server.url + href, timeout=10) as response:
            assert response.status == 200 and len(response.read()) > 0

    # Scrubbing moves the model to the recorded pose at that time.
    tracker = state(page)["tracker"]
    run = post(f"{server.url}/api/trials/{trial_id}/runs?tracker={tracker}", b"", "text/plain")
    page.get_by_test_id("replay-scrub").fill(str(REPLAY_AT_S))
    frames = state(page)["framesRendered"]
    wait_for(lambda: state(page)["framesRendered"] > frames + 2, EVENTS_TIMEOUT, "frames")
    shown = state(page)
    assert shown["replayTime"] == pytest.approx(REPLAY_AT_S)
    expected_p, expected_q = pose_at(run["trajectory"], shown["t0"] + REPLAY_AT_S)
    assert all(
        abs(a - b) < POSITION_TOLERANCE
        for a, b in zip(shown["modelPosition"], expected_p, strict=True)
    ), (shown["modelPosition"], expected_p)
    error = math.degrees(angle_between(tuple(shown["modelQuaternion"]), expected_q))  # type: ignore[arg-type]
    assert error < ANGLE_TOLERANCE_DEG
    save_screenshot(page, "viewer-app-trial.png")

    # Play advances the time; pause stops it.
    page.get_by_test_id("replay-play").click()
    wait_for(lambda: state(page)["replayTime"] > REPLAY_AT_S + 0.2, EVENTS_TIMEOUT, "playing")
    page.get_by_test_id("replay-play").click()
    assert state(page)["playing"] is False

    # Re-run with another tracker.
    other = "seed" if tracker != "seed" else "smoother"
    page.get_by_test_id("run-tracker").select_option(other)
    page.get_by_test_id("run-button").click()
    wait_for(lambda: state(page)["tracker"] == other, RUN_TIMEOUT, f"the {other} run")

    # Compare every tracker: the table shows the server's figures.
    page.get_by_test_id("compare-button").click()
    trackers = [t["name"] for t in get_json_url(server, "/api/trackers")["trackers"]]
    wait_for(lambda: len(state(page)["compared"]) == len(trackers), RUN_TIMEOUT * 2, "all runs")
    rows = page.get_by_test_id("compare-row")
    expect(rows).to_have_count(len(trackers))
    # One path per tracker and the truth (dashed), in both views.
    expect(page.locator("[data-testid=compare-top] polyline")).to_have_count(len(trackers) + 1)
    expect(page.locator("[data-testid=compare-side] polyline")).to_have_count(len(trackers) + 1)
    truth = get_json_url(server, f"/api/trials/{trial_id}/truth")
    truth_cells = page.get_by_test_id("compare-truth").locator("td").all_inner_texts()
    assert truth_cells[1] == ", ".join(f"{v:.3f}" for v in truth["p"][-1])
    for k in range(len(trackers)):
        row = rows.nth(k)
        name = row.get_attribute("data-tracker")
        figures = post(
            f"{server.url}/api/trials/{trial_id}/runs?tracker={name}", b"", "text/plain"
        )["figures"]
        cells = row.locator("td").all_inner_texts()
        assert cells[1] == ", ".join(f"{v:.3f}" for v in figures["endpoint_m"])
        assert cells[3] == f"{figures['path_length_m']:.3f}"
        if figures["endpoint_error_m"] is not None:
            assert cells[4] == f"{figures['endpoint_error_m'] * 100:.1f}"
    page.get_by_test_id("compare-top").scroll_into_view_if_needed()
    save_screenshot(page, "viewer-app-compare.png")

    # Delete, with a confirmation: cancel keeps the trial, confirm deletes it.
    page.get_by_test_id("delete-button").click()
    expect(page.get_by_test_id("delete-dialog")).to_be_visible()
    page.get_by_test_id("delete-cancel").click()
    assert get_json_url(server, f"/api/trials/{trial_id}")["trial_id"] == trial_id
    page.get_by_test_id("delete-button").click()
    page.get_by_test_id("delete-confirm").click()
    page.wait_for_url("**/trials/")
    with pytest.raises(urllib.error.HTTPError) as missing:
        get_json_url(server, f"/api/trials/{trial_id}")
    assert missing.value.code == 404
    missing.value.close()


def get_json_url(server: Server, path: str) -> Any:
    with urllib.request.urlopen(server.url + path, timeout=10) as response:
        return json.load(response)


def pose_at(
    trajectory: dict[str, Any], t: float
) -> tuple[list[float], tuple[float, float, float, float]]:
    """The recorded pose at t: position linear, orientation slerp, between the two samples."""
    times = trajectory["t"]
    k = max(i for i, v in enumerate(times) if v <= t)
    u = (t - times[k]) / (times[k + 1] - times[k])
    p0, p1 = trajectory["p"][k], trajectory["p"][k + 1]
    q0, q1 = trajectory["q"][k], trajectory["q"][k + 1]
    dot = sum(a * b for a, b in zip(q0, q1, strict=True))
    sign = -1.0 if dot < 0 else 1.0
    angle = math.acos(min(1.0, abs(dot)))
    if angle < 1e-9:
        wa, wb = 1 - u, u
    else:
        wa, wb = math.sin((1 - u) * angle) / math.sin(angle), math.sin(u * angle) / math.sin(angle)
    q = [wa * a + sign * wb * b for a, b in zip(q0, q1, strict=True)]
    norm = math.sqrt(sum(v * v for v in q))
    w, x, y, z = (v / norm for v in q)
    return [a + (b - a) * u for a, b in zip(p0, p1, strict=True)], (w, x, y, z)


# -- the report ------------------------------------------------------------------------------


def test_report_page_shows_the_servers_numbers(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    for seed in (41, 42, 43):
        import_simulated(server, f"reportcheck semicircle {seed}", seed)
    trackers = "seed,smoother"
    page = context.new_page()
    console_errors.watch(page, "report")
    page.goto(f"{server.url}/report/?q=reportcheck&trackers={trackers}")
    wait_for(lambda: state(page)["report"] is not None, RUN_TIMEOUT * 2, "the report")
    expected = get_json_url(server, f"/api/report?q=reportcheck&trackers={trackers}")
    assert len(expected["trial_ids"]) == 3
    for section in expected["trackers"]:
        name = section["tracker"]
        table = page.get_by_test_id(f"table-6.2.3-{name}")
        rows = table.locator("tbody tr")
        expect(rows).to_have_count(len(section["trials"]) + 2)  # + mean, thesis
        for k, trial in enumerate(section["trials"]):
            cells = rows.nth(k).locator("td").all_inner_texts()
            assert cells[1:4] == [
                f"{trial['a1_percent']:.2f}",
                f"{trial['a2_percent']:.2f}",
                f"{trial['average_percent']:.2f}",
            ]
            model = page.get_by_test_id(f"table-6.2.1-{name}").locator("tbody tr").nth(k)
            assert model.locator("td").all_inner_texts()[3:6] == [
                f"{v:.4f}" for v in trial["model_endpoint_m"]
            ]
        mean = rows.nth(len(section["trials"])).locator("td").all_inner_texts()
        assert mean[3] == f"{section['means']['average_percent']:.2f}"
        for figure in ("fig-6.2.1", "fig-6.2.2", "fig-6.2.3", "fig-6.2.4"):
            expect(page.get_by_test_id(f"{figure}-{name}").locator("svg")).to_have_count(1)
    csv_href = page.get_by_test_id("report-csv").get_attribute("href")
    assert csv_href is not None and "reportcheck" in csv_href
    csv_text = get_text(server.url + csv_href)
    assert csv_text.count("\n") == 1 + 2 * (3 + 1)  # header + per tracker 3 trials and a mean
    save_screenshot(page, "viewer-app-report.png")
    html_page = context.new_page()
    console_errors.watch(html_page, "report.html")
    html_page.goto(f"{server.url}/api/report.html?q=reportcheck&trackers=seed")
    expect(html_page.locator("table")).to_have_count(3)
