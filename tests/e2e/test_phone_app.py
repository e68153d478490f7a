"""End to end, the phone app as a person uses it: real server, headless Chromium at phone size,
CDP virtual sensors (real, trusted motion events), and the archive afterwards.

Covered: the calibration wizard (a wrong pose refused with a hint, then corrected; the six-face
extension; the server's fit shown and stored; choosing a calibration again), a trial with ground
truth and a scripted 1 m move, the tape measure (one reading per move), visibility marks, a
30 s network drop with a page reload in the middle (IndexedDB backlog, service worker), a
server restart with a reload, and the PWA (manifest, service worker, offline start).

Frames: the scripted orientation is device → earth; the phone starts flat, face up, so the
earth frame is the tracker's start frame and a move along the device's x is a move along x.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, ViewportSize, expect

from .support import (
    GRAVITY,
    MOTION_SENSORS,
    ConsoleErrors,
    MotionState,
    Quaternion,
    Server,
    Vector,
    VirtualSensors,
    angle_between,
    axis_angle,
    get_json,
    get_text,
    multiply,
    running_server,
    save_screenshot,
    wait_for,
)

pytestmark = pytest.mark.browser

PORTRAIT: ViewportSize = {"width": 360, "height": 640}  # px, the smallest phone the app supports
LANDSCAPE: ViewportSize = {"width": 640, "height": 360}
RATE_HZ = 60.0  # readings pushed per second
HOLD_S = 3  # s per calibration pose (?hold=3); the server keeps a pose still for >= 2 s
ACK_TIMEOUT = 10.0  # s for the first acknowledgements
STOP_TIMEOUT = 20.0  # s for every batch acknowledged and the trial closed
CATCH_UP_TIMEOUT = 40.0  # s for a backlog to go after the network is back (reconnect backoff ≤ 8 s)

X_AXIS: Vector = (1.0, 0.0, 0.0)
Y_AXIS: Vector = (0.0, 1.0, 0.0)
QUARTER = math.pi / 2

# Device → earth orientation of each calibration pose. At rest the accelerometer reads
# R(q)ᵀ·(0, 0, g): the device axis that points up reads +g.
POSE_ORIENTATION: dict[str, Quaternion] = {
    "face_up": (1.0, 0.0, 0.0, 0.0),  # +z up
    "bottom_edge": axis_angle(X_AXIS, QUARTER),  # +y up
    "left_edge": axis_angle(Y_AXIS, -QUARTER),  # +x up: the right edge up
    "face_down": axis_angle(X_AXIS, math.pi),  # -z up
    "top_edge": axis_angle(X_AXIS, -QUARTER),  # -y up
    "right_edge": axis_angle(Y_AXIS, QUARTER),  # -x up
}
POSE_ORIENTATION["face_up_again"] = POSE_ORIENTATION["face_up"]


# -- quaternions -------------------------------------------------------------------------------


def conjugate(q: Quaternion) -> Quaternion:
    return (q[0], -q[1], -q[2], -q[3])


def rotate(q: Quaternion, v: Vector) -> Vector:
    """q ⊗ v ⊗ q*: v rotated by q."""
    w, x, y, z = multiply(multiply(q, (0.0, *v)), conjugate(q))
    del w
    return (x, y, z)


def resting_reading(q: Quaternion) -> Vector:
    """m/s², what the accelerometer reads at rest in orientation q (device → earth)."""
    return rotate(conjugate(q), (0.0, 0.0, GRAVITY))


def still(q: Quaternion) -> MotionState:
    return MotionState(orientation=q, accelerometer=resting_reading(q))


# -- scripted motion ---------------------------------------------------------------------------


class Script:
    """Pushes readings at RATE_HZ on the wall clock, from the current orientation on."""

    def __init__(self, sensors: VirtualSensors, start: Quaternion) -> None:
        self.sensors = sensors
        self.q = start

    def run(self, seconds: float, state: Callable[[float], MotionState]) -> None:
        began = time.monotonic()
        tick = 1.0 / RATE_HZ
        next_tick = began
        while (now := time.monotonic() - began) < seconds:
            self.sensors.set(state(now))
            next_tick += tick
            time.sleep(max(0.0, next_tick - time.monotonic()))
        self.sensors.set(state(seconds))

    def hold(self, seconds: float) -> None:
        q = self.q
        self.run(seconds, lambda _: still(q))

    def hold_until(self, condition: Callable[[], bool], timeout: float, what: str) -> None:
        """Keep still (readings keep flowing) until condition() holds."""
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout} s waiting for {what}")
            self.hold(0.2)

    def turn_to(self, target: Quaternion, seconds: float = 1.0) -> None:
        """A steady rotation about one body axis from the current orientation to target."""
        start = self.q
        relative = multiply(conjugate(start), target)  # body frame
        if relative[0] < 0:
            relative = (-relative[0], -relative[1], -relative[2], -relative[3])
        angle = 2 * math.acos(min(1.0, relative[0]))
        s = math.sin(angle / 2)
        axis: Vector = (relative[1] / s, relative[2] / s, relative[3] / s) if s > 1e-9 else X_AXIS
        rate = angle / seconds  # rad/s

        def state(t: float) -> MotionState:
            q = multiply(start, axis_angle(axis, rate * min(t, seconds)))
            gyro: Vector = (axis[0] * rate, axis[1] * rate, axis[2] * rate)
            return MotionState(
                orientation=q,
                gyroscope=gyro if t < seconds else (0.0, 0.0, 0.0),
                accelerometer=resting_reading(q),
            )

        self.run(seconds, state)
        self.q = target

    def slide_x(self, distance: float, seconds: float) -> None:
        """Face up, a rest-to-rest move of ``distance`` m along x (velocity a raised cosine)."""
        peak = 2 * math.pi * distance / seconds**2  # m/s²

        def state(t: float) -> MotionState:
            a = peak * math.sin(2 * math.pi * t / seconds) if t < seconds else 0.0
            return MotionState(
                orientation=(1.0, 0.0, 0.0, 0.0),
                accelerometer=(a, 0.0, GRAVITY),
                linear_acceleration=(a, 0.0, 0.0),
            )

        self.run(seconds, state)


# -- the page ----------------------------------------------------------------------------------


def page_state(page: Page) -> dict[str, Any]:
    state: dict[str, Any] = page.evaluate("() => JSON.parse(JSON.stringify(window.__phonepose))")
    return state


@pytest.fixture
def phone_context(browser: Browser) -> Iterator[BrowserContext]:
    fresh = browser.new_context(viewport=PORTRAIT, device_scale_factor=1)
    yield fresh
    fresh.close()


def open_app(
    context: BrowserContext, url: str, console: ConsoleErrors, start: Quaternion | None = None
) -> tuple[Page, Script]:
    page = context.new_page()
    console.watch(page, "phone")
    sensors = VirtualSensors(context, page)
    first = start or POSE_ORIENTATION["face_up"]
    sensors.enable(still(first))
    page.goto(url)
    return page, Script(sensors, first)


def wait_for_acks(page: Page, script: Script) -> None:
    script.hold_until(lambda: page_state(page)["samplesAcked"] > 0, ACK_TIMEOUT, "first acks")


def wait_all_acked(page: Page, script: Script | None = None) -> dict[str, Any]:
    def done() -> bool:
        s = page_state(page)
        return not s["recording"] and s["samplesAcked"] == s["samplesSent"] and s["backlog"] == 0

    if script is None:
        wait_for(done, STOP_TIMEOUT, "every sample acknowledged")
    else:
        script.hold_until(done, STOP_TIMEOUT, "every sample acknowledged")
    return page_state(page)


def stored_samples(server: Server, trial_id: str) -> list[float]:
    """s, the stored sample times, checked to be in batch order 0, 1, 2 … and increasing."""
    lines = get_text(f"{server.url}/api/trials/{trial_id}/samples.jsonl").splitlines()
    batches = [json.loads(line) for line in lines]
    assert [batch["seq"] for batch in batches] == list(range(len(batches)))
    times = [sample["t"] for batch in batches for sample in batch["samples"]]
    assert all(a < b for a, b in itertools.pairwise(times)), "stored twice or unordered"
    return times


# -- calibration -------------------------------------------------------------------------------


def test_calibration_wizard_refuses_a_wrong_pose_then_fits_six_faces(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    page, script = open_app(phone_context, f"{server.url}/phone/?hold={HOLD_S}", console_errors)
    page.get_by_test_id("tab-calibrate").click()
    page.get_by_test_id("calibrate").click()
    wizard = page.get_by_test_id("wizard")
    expect(wizard).to_be_visible()

    def calibration() -> dict[str, Any]:
        state: dict[str, Any] = page_state(page)["calibration"]
        return state

    def complete(step: int, pose: str) -> None:
        """Turn into the asked pose and hold it until the wizard moves on."""
        assert calibration()["pose"] == pose, calibration()
        expect(
            page.get_by_test_id("pose-picture").locator(f'svg[data-pose="{pose}"]')
        ).to_be_visible()
        script.turn_to(POSE_ORIENTATION[pose])
        script.hold_until(
            lambda: calibration()["step"] > step or calibration()["phase"] != "pose",
            HOLD_S + 10,
            f"pose {step} ({pose}) to be taken",
        )

    complete(0, "face_up")
    # Step 1 asks for the bottom edge; the phone is stood on its left edge instead.
    assert calibration()["pose"] == "bottom_edge"
    script.turn_to(POSE_ORIENTATION["left_edge"])
    script.hold(1.5)  # still, but wrong: shorter than the server keeps as a pose (2 s)
    wrong = calibration()
    feedback = page.get_by_test_id("pose-feedback")
    print(f"wrong pose: {wrong['feedback']}: {feedback.inner_text()}")
    assert wrong["step"] == 1 and wrong["feedback"] == "wrong" and wrong["progress"] == 0
    assert feedback.get_attribute("data-state") == "wrong"
    # Where it is, which way to turn (a quarter turn in the screen's plane), and what is wanted.
    text = feedback.inner_text()
    assert "left edge" in text and "clockwise" in text and "top edge points up" in text
    save_screenshot(page, "phone-wizard-wrong-pose.png")
    complete(1, "bottom_edge")
    complete(2, "left_edge")
    complete(3, "face_up_again")
    offer = page.get_by_test_id("wizard-offer")
    expect(offer).to_be_visible()
    assert calibration()["phase"] == "offer_six"
    page.get_by_test_id("calibrate-six").click()
    complete(4, "face_down")
    complete(5, "top_edge")
    complete(6, "right_edge")
    script.hold_until(
        lambda: calibration()["phase"] in ("done", "failed"), STOP_TIMEOUT, "the server's fit"
    )
    done = calibration()
    assert done["phase"] == "done", done["error"]
    result = done["result"]
    print(f"calibration: {result['method']} {result['verdict']}: {result['verdict_text']}")
    assert result["method"].startswith("six") and result["verdict"] == "good"
    assert len(done["held"]) == 7
    # Noise-free readings rounded to 0.1 m/s²: the fit is exact to well under the verdict's limit.
    assert all(abs(b) < 0.05 for b in result["bias"])
    assert all(abs(p["residual_mg"]) < 5 for p in result["poses"])
    shown = page.get_by_test_id("calibration-result")
    expect(shown).to_be_visible()
    expect(page.get_by_test_id("calibration-verdict")).to_contain_text("GOOD")
    save_screenshot(page, "phone-calibration-result.png")
    # Stored: on the server, as the device's current one, and in the browser.
    device = page_state(page)["deviceId"]
    listed = server.api(f"/api/calibrations?device={device}")["calibrations"]
    assert result["calibration_id"] in [c["calibration_id"] for c in listed]
    stored = json.loads(page.evaluate("() => localStorage.getItem('phonepose.calibration')"))
    assert stored["calibration_id"] == result["calibration_id"]
    assert page_state(page)["calibration"]["current"]["calibration_id"] == result["calibration_id"]

    # A reload shows it (from the browser and the server's welcome), and it can be chosen again.
    page.reload()
    page.get_by_test_id("tab-calibrate").click()
    expect(page.get_by_test_id("calibration-current")).to_contain_text("good")
    page.get_by_test_id("calibration-choose").click()
    choice = page.locator(
        f'[data-testid="calibration-choice"][data-calibration-id="{result["calibration_id"]}"]'
    )
    expect(choice).to_be_visible()
    choice.click()
    wait_for(
        lambda: page.get_by_test_id("calibration-list").is_hidden(), 5.0, "the choice to be made"
    )
    assert not page_state(page)["lastError"]


# -- trials ------------------------------------------------------------------------------------

MOVE_M = 1.0  # m
MOVE_S = 2.0  # s, rest to rest
REST_BEFORE_S = 2.0
REST_AFTER_S = 2.5
# Tolerance on the measured straight distance of the scripted 1 m move: 5 cm. The benchmark
# (README, "Trackers") gives 5.5 cm median endpoint error on a 1 m line for the default tracker
# with phone-grade sensor errors (bias, noise, jitter, hand-held rests). A scripted CDP move has
# none of those; what is left is Chromium's rounding of each reading to 0.1 m/s² (zero mean over
# the ~120 samples of the move: ~0.3 cm), the push clock against the sensor's own 60 Hz clock
# (one 16.7 ms event at up to 0.8 m/s: ~1 cm at each end), and the tracker's drift removal at
# the rests. Measured: 0.04 cm (smoother) and 0.5–2.7 cm (eskf) over runs. 5 cm still fails on
# a wrong axis, sign, unit or a lost stretch of samples (tens of cm or more).
DISTANCE_TOLERANCE_M = 0.05


def test_trial_with_truth_measures_a_scripted_metre(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
    page.get_by_test_id("trial-name").fill("one metre along x")
    page.get_by_test_id("truth-kind").select_option("distance")
    page.get_by_test_id("truth-value").fill("1.00")
    page.get_by_test_id("trial-start").click()
    wait_for_acks(page, script)
    script.hold(REST_BEFORE_S)
    script.slide_x(MOVE_M, MOVE_S)
    script.hold(REST_AFTER_S)
    page.get_by_test_id("trial-stop").click()
    state = wait_all_acked(page, script)
    wait_for(lambda: page_state(page)["lastResult"] is not None, STOP_TIMEOUT, "the result")
    state = page_state(page)
    result = state["lastResult"]
    d = result["displacement_m"]
    distance = math.hypot(*d)
    print(
        f"trial: straight {distance:.4f} m, path {result['distance_m']:.4f} m, displacement {d}, "
        f"error {result['error_m']}, tracker {result['tracker']}, rate {state['rateHz']:.1f} Hz"
    )
    assert result["truth"] == {"kind": "distance", "distance_m": 1.0}
    assert abs(distance - MOVE_M) < DISTANCE_TOLERANCE_M
    assert abs(d[0]) > 0.9 and abs(d[1]) < DISTANCE_TOLERANCE_M and abs(d[2]) < DISTANCE_TOLERANCE_M
    assert result["error_m"] == pytest.approx(abs(distance - MOVE_M), abs=1e-3)
    shown = page.get_by_test_id("trial-result")
    expect(shown).to_be_visible()
    expect(shown.locator('[data-field="distance"]')).to_have_text(f"{distance:.3f} m")
    expect(shown.locator('[data-field="error"]')).to_be_visible()
    save_screenshot(page, "phone-trial-result.png")
    meta = server.api(f"/api/trials/{state['trialId']}")
    assert meta["name"] == "one metre along x" and meta["truth"] == result["truth"]
    assert meta["samples"] == state["samplesSent"]


@pytest.mark.parametrize("absolute", [True, False], ids=["absolute", "relative"])
def test_the_page_says_whether_its_orientation_is_absolute(
    server: Server,
    browser: Browser,
    phone_context: BrowserContext,
    console_errors: ConsoleErrors,
    absolute: bool,
) -> None:
    # CDP's absolute-orientation sensor drives deviceorientationabsolute (north 40° from the
    # relative frame's zero); without it the page has deviceorientation only.
    page = phone_context.new_page()
    console_errors.watch(page, "phone")
    driven = MOTION_SENSORS + (("absolute-orientation",) if absolute else ())
    sensors = VirtualSensors(phone_context, page, driven)
    sensors.north_offset = math.radians(40.0)
    first = still(POSE_ORIENTATION["face_up"])
    sensors.enable(first)
    page.goto(f"{server.url}/phone/")
    script = Script(sensors, first.orientation)
    script.hold(0.5)  # the page has its orientation before the tap, as a phone in the hand
    page.get_by_test_id("trial-start").click()
    wait_for_acks(page, script)
    said = "OS absolute (north)" if absolute else "OS relative"
    # The viewer says where the chosen phone's heading comes from.
    viewer_context = browser.new_context()
    viewer = viewer_context.new_page()
    viewer.goto(server.url + "/")
    device_id = page.evaluate("() => window.__phonepose.deviceId")
    phone_item = viewer.locator(f'[data-phone-id="{device_id}"]')
    script.hold_until(lambda: phone_item.count() > 0, ACK_TIMEOUT, "the phone in the viewer")
    phone_item.first.click()
    expect(viewer.get_by_test_id("heading")).to_have_text(said)
    viewer_context.close()
    script.hold(1.0)
    page.get_by_test_id("trial-stop").click()
    wait_all_acked(page, script)
    wait_for(lambda: page_state(page)["lastResult"] is not None, STOP_TIMEOUT, "the result")
    state = page_state(page)
    meta = server.api(f"/api/trials/{state['trialId']}")
    expected = "absolute" if absolute else "relative"
    assert meta["q_reference"] == expected
    # Every stored q is of that reference: the absolute one is the relative one turned by 40°.
    lines = get_text(f"{server.url}/api/trials/{state['trialId']}/samples.jsonl").splitlines()
    stored = [sample["q"] for line in lines for sample in json.loads(line)["samples"]]
    want = sensors.absolute(first) if absolute else first.orientation
    assert stored and all(q is not None for q in stored)
    assert max(angle_between(tuple(q), want) for q in stored) < math.radians(0.5)
    assert state["lastResult"]["heading"].startswith(f"heading: {said}")
    shown = page.get_by_test_id("trial-result")
    expect(shown.locator('[data-field="heading"]')).to_contain_text(said)


def test_tape_measure_gives_one_reading_per_move(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
    page.get_by_test_id("tab-measure").click()
    page.get_by_test_id("measure").click()
    wait_for_acks(page, script)
    script.hold(REST_BEFORE_S)
    moves = [0.5, -0.3]  # m along x: out, then part of the way back

    def readings_at_least(count: int) -> Callable[[], bool]:
        return lambda: len(page_state(page)["measurements"]) >= count

    for index, move in enumerate(moves):
        script.slide_x(move, 1.5)
        script.hold_until(readings_at_least(index + 1), 10.0, f"measurement {index}")
        script.hold(1.0)
        last = page_state(page)["lastMeasurement"]
        print(f"move {move:+.2f} m: {last['distance_m']:.4f} ± {last['distance_sigma_m']} m")
        assert abs(last["distance_m"] - abs(move)) < DISTANCE_TOLERANCE_M
        assert last["distance_sigma_m"] is None or last["distance_sigma_m"] >= 0
        expect(page.get_by_test_id("measurement-value")).to_have_text(f"{last['distance_m']:.3f} m")
    save_screenshot(page, "phone-tape-measure.png")
    items = page.get_by_test_id("measurement-item")
    expect(items).to_have_count(len(moves))
    page.get_by_test_id("measure-stop").click()
    wait_all_acked(page, script)
    assert len(page_state(page)["measurements"]) == len(moves)


# A wave with no rest in it: the phone swings along x and y at WAVE_ACCELERATION and turns about
# z, never still for WAVE_S. The tracker's bounds (core/bounds.py) doubt a position 3 s after a
# rest and hold it after 8 s; a 12 s wave leaves 4 s of margin for the held note. Its integral
# drifts about 6 m from the rest, beyond the 3 m a hand's move may go: no reading then, whatever
# the rounding of the readings (and a 12 s move's σ is beyond "too uncertain" too).
WAVE_S = 12.0  # s
WAVE_ACCELERATION = 3.0  # m/s², peak along x (0.6 of it along y)
WAVE_HZ = 1.0  # Hz along x (0.7 of it along y)
WAVE_TURN = 1.5  # rad/s, peak turn rate about z (0.5 Hz)
OBSERVE_EVERY_S = 0.5  # s between looks at the pages during the wave
HELD = "position held: no rest for"


def wave(t: float) -> MotionState:
    """Face up, swinging and turning about z: no rest anywhere in it."""
    ax = WAVE_ACCELERATION * math.sin(2 * math.pi * WAVE_HZ * t)
    ay = 0.6 * WAVE_ACCELERATION * math.sin(2 * math.pi * 0.7 * WAVE_HZ * t)
    # The turn runs a quarter of a swing (0.25 s) out of step with it: the two never pass zero
    # together, so the reading held while the test looks at the pages (a few tenths of a second)
    # is never one of a phone at rest.
    rate = WAVE_TURN * math.sin(math.pi * t + math.pi / 4)  # rad/s
    yaw = WAVE_TURN / math.pi * (math.cos(math.pi / 4) - math.cos(math.pi * t + math.pi / 4))
    return MotionState(
        orientation=axis_angle((0.0, 0.0, 1.0), yaw),
        gyroscope=(0.0, 0.0, rate),
        accelerometer=(ax, ay, GRAVITY),
        linear_acceleration=(ax, ay, 0.0),
    )


def wave_from(offset: float) -> Callable[[float], MotionState]:
    """The wave from ``offset`` s into it on: each stretch goes on where the last one stopped."""
    return lambda t: wave(offset + t)


def test_a_wave_without_rest_is_said_held_on_phone_and_viewer_and_gives_no_reading(
    server: Server, phone_context: BrowserContext, browser: Browser, console_errors: ConsoleErrors
) -> None:
    viewer_context = browser.new_context(viewport={"width": 1100, "height": 700})
    viewer = viewer_context.new_page()
    console_errors.watch(viewer, "viewer")
    viewer.goto(f"{server.url}/")
    page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
    page.get_by_test_id("tab-measure").click()
    page.get_by_test_id("measure").click()
    wait_for_acks(page, script)
    device_id = page_state(page)["deviceId"]
    viewer.locator(f'[data-phone-id="{device_id}"]').click()
    script.hold(REST_BEFORE_S)
    assert page_state(page)["note"] is None  # at a rest the position is trusted
    expect(page.get_by_test_id("measure-note")).to_be_hidden()

    seen: dict[str, list[str]] = {"phone": [], "viewer": [], "viewer-panel": []}
    screenshots: list[str] = []

    def look() -> None:
        note = page_state(page)["note"]
        if note is not None:
            seen["phone"].append(note)
            expect(page.get_by_test_id("measure-note")).to_be_visible()
        viewer_note = viewer.evaluate("() => window.__phonepose.note")
        if viewer_note is not None:
            seen["viewer"].append(viewer_note)
            seen["viewer-panel"].append(viewer.get_by_test_id("pose-note").inner_text())
        if note is not None and note.startswith(HELD) and not screenshots:
            expect(page.get_by_test_id("measure-note")).to_contain_text("Position held")
            expect(viewer.get_by_test_id("scene-note")).to_contain_text("Position held")
            screenshots.append(str(save_screenshot(page, "phone-wave-held.png")))
            save_screenshot(viewer, "viewer-wave-held.png")

    began = time.monotonic()
    while (elapsed := time.monotonic() - began) < WAVE_S:
        script.run(min(OBSERVE_EVERY_S, WAVE_S - elapsed), wave_from(elapsed))
        look()
    print(f"notes seen: phone {sorted(set(seen['phone']))}, viewer {sorted(set(seen['viewer']))}")
    assert any(note.startswith(HELD) for note in seen["phone"]), seen["phone"]
    assert any(note.startswith(HELD) for note in seen["viewer"]), seen["viewer"]
    assert any(text.startswith("Position held: no rest for") for text in seen["viewer-panel"])
    assert screenshots, "no look at the pages while the position was held"
    assert viewer.evaluate("() => window.__phonepose.uncertainPoints") > 0

    # The rest after the wave ends the move: a measurement with a sentence instead of a number.
    script.hold_until(lambda: len(page_state(page)["measurements"]) >= 1, 15.0, "the move's end")
    script.hold_until(lambda: page_state(page)["note"] is None, 5.0, "the note to clear")
    measurement = page_state(page)["lastMeasurement"]
    print(f"measurement: {measurement}")
    why = measurement.get("unresolved")
    assert isinstance(why, str) and why, measurement
    expect(page.get_by_test_id("measure-note")).to_be_hidden()
    expect(page.get_by_test_id("measurement-value")).to_have_text("No reading")
    expect(page.get_by_test_id("measurement-sigma")).to_have_text("")
    expect(page.get_by_test_id("measurement-unresolved")).to_have_text(
        why[0].upper() + why[1:] + ("" if why.endswith(".") else ".")
    )
    item = page.get_by_test_id("measurement-item")
    expect(item).to_have_count(1)
    expect(item).to_have_attribute("data-unresolved", "true")
    expect(item).to_contain_text("No reading: ")
    # No reading with a ±: the only ± may be in the reason ("too uncertain to measure (±0.62 m
    # after 12 s)", where the wave's integral stayed within the 3 m a hand may go).
    reason = page.get_by_test_id("measurement-unresolved").inner_text()
    assert "±" not in item.inner_text().replace(reason, "")
    listed = viewer.get_by_test_id("viewer-measurement")
    expect(listed).to_have_count(1)
    expect(listed).to_contain_text("No reading: ")
    expect(viewer.get_by_test_id("scene-note")).to_be_hidden()
    viewer.get_by_test_id("measurements").scroll_into_view_if_needed()
    save_screenshot(viewer, "viewer-wave-unresolved.png")
    save_screenshot(page, "phone-wave-unresolved.png")

    # The session's result lists the held stretch.
    page.get_by_test_id("measure-stop").click()
    wait_all_acked(page, script)
    wait_for(lambda: page_state(page)["lastResult"] is not None, STOP_TIMEOUT, "the result")
    notes = page_state(page)["lastResult"]["notes"]
    assert any(note.startswith(HELD) for note in notes), notes
    expect(
        page.get_by_test_id("measure-notes").get_by_test_id("result-note").first
    ).to_contain_text("no rest")
    save_screenshot(page, "phone-wave-stopped.png")
    viewer_context.close()


def test_hidden_page_is_marked_in_the_trial(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
    page.get_by_test_id("trial-start").click()
    wait_for_acks(page, script)

    def set_hidden(hidden: bool) -> None:
        # Headless pages stay visible; the page's own visibilitychange path is what is tested.
        page.evaluate(
            """(hidden) => {
                Object.defineProperty(document, "visibilityState", {
                    configurable: true, get: () => (hidden ? "hidden" : "visible") });
                Object.defineProperty(document, "hidden", {
                    configurable: true, get: () => hidden });
                document.dispatchEvent(new Event("visibilitychange"));
            }""",
            hidden,
        )

    script.hold(1.0)
    set_hidden(True)
    script.hold(1.0)
    set_hidden(False)
    script.hold(1.0)
    expect(page.get_by_test_id("notice")).to_contain_text("hidden")
    assert page_state(page)["hiddenChanges"] == 2
    page.get_by_test_id("trial-stop").click()
    state = wait_all_acked(page, script)
    meta = server.api(f"/api/trials/{state['trialId']}")
    print(f"hidden intervals: {meta['hidden_intervals']}")
    assert len(meta["hidden_intervals"]) == 1


# -- nothing lost ------------------------------------------------------------------------------

OFFLINE_S = 30.0  # s without network, as the issue asks
RELOAD_AT_S = 12.0  # s into the drop: the page is reloaded (from the service worker's cache)


def wait_offline_ready(page: Page, script: Script) -> None:
    script.hold_until(
        lambda: page_state(page)["offlineReady"] and page_state(page)["backlogStorage"] is not None,
        15.0,
        "the service worker to control the page",
    )


def test_thirty_second_drop_and_a_reload_lose_no_sample(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    console_errors.allowed.append(lambda text: "WebSocket connection to" in text)
    console_errors.allowed.append(lambda text: "ERR_INTERNET_DISCONNECTED" in text)
    page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
    wait_offline_ready(page, script)
    page.get_by_test_id("trial-start").click()
    wait_for_acks(page, script)
    trial_id = page_state(page)["trialId"]
    script.hold(2.0)
    phone_context.set_offline(True)
    script.hold(RELOAD_AT_S)
    before = page_state(page)
    assert before["backlog"] > 0 and before["connection"] != "open"
    expect(page.get_by_test_id("backlog")).not_to_have_text("backlog 0")
    page.reload()  # offline: the service worker serves the app shell
    script.hold_until(
        lambda: page_state(page)["restored"] is not None, 10.0, "the backlog to be restored"
    )
    restored = page_state(page)
    print(f"before reload: sent {before['samplesSent']}, backlog {before['backlog']}")
    print(f"after reload: {restored['restored']}, sent {restored['samplesSent']}")
    assert restored["trialId"] == trial_id and restored["recording"]
    assert restored["restored"]["samples"] >= before["backlog"] - 30  # the last IndexedDB write
    assert restored["samplesSent"] >= before["samplesSent"] - 30
    expect(page.get_by_test_id("no-server")).to_be_visible(timeout=10_000)
    save_screenshot(page, "phone-offline-backlog.png")
    script.hold(OFFLINE_S - RELOAD_AT_S)
    phone_context.set_offline(False)
    script.hold_until(
        lambda: page_state(page)["backlog"] < 100 and page_state(page)["connection"] == "open",
        CATCH_UP_TIMEOUT,
        "the backlog to be sent",
    )
    script.hold(1.0)
    page.get_by_test_id("trial-stop").click()
    state = wait_all_acked(page, script)
    meta = server.api(f"/api/trials/{trial_id}")
    print(f"stored {meta['samples']} of {state['samplesSent']} made, status {meta['status']}")
    assert state["trialId"] == trial_id and meta["status"] == "complete"
    assert meta["samples"] == state["samplesSent"] == len(stored_samples(server, trial_id))


def test_server_restart_and_reload_mid_trial_lose_no_sample(
    tmp_path: Path, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    """The server stops mid-trial, the page is reloaded while it is down (the service worker
    serves it, IndexedDB gives back the backlog), the server comes back on the same ports and
    resumes the trial the phone names in hello: every sample the page made is stored once."""
    console_errors.allowed.append(lambda text: "WebSocket connection to" in text)
    console_errors.allowed.append(lambda text: "Failed to load resource" in text)
    with running_server(tmp_path) as first:
        page, script = open_app(phone_context, f"{first.url}/phone/", console_errors)
        wait_offline_ready(page, script)
        page.get_by_test_id("trial-start").click()
        wait_for_acks(page, script)
        trial_id = page_state(page)["trialId"]
        script.hold(2.0)
    script.hold(2.0)  # down: batches pile up
    page.reload()
    script.hold_until(
        lambda: page_state(page)["restored"] is not None, 10.0, "the backlog to be restored"
    )
    expect(page.get_by_test_id("no-server")).to_be_visible(timeout=10_000)
    script.hold(1.0)
    with running_server(
        tmp_path, http_port=first.http_port, https_port=first.https_port, log_name="server-2.log"
    ) as second:
        script.hold(3.0)
        page.get_by_test_id("trial-stop").click()
        state = wait_all_acked(page, script)
        meta = second.api(f"/api/trials/{state['trialId']}")
        times = stored_samples(second, state["trialId"])
    print(
        f"restart: trial {trial_id} → {state['trialId']}, stored {meta['samples']}, "
        f"made {state['samplesSent']}"
    )
    assert state["trialId"] == trial_id, "the server did not resume the trial"
    assert meta["status"] == "complete"
    assert meta["samples"] == len(times) == state["samplesSent"]


# -- PWA ---------------------------------------------------------------------------------------


def test_pwa_installs_and_opens_offline(
    tmp_path: Path, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    console_errors.allowed.append(lambda text: "WebSocket connection to" in text)
    console_errors.allowed.append(lambda text: "Failed to load resource" in text)
    with running_server(tmp_path) as server:
        manifest = get_json(f"{server.url}/phone/manifest.webmanifest")
        assert manifest["start_url"] == "/phone/" and manifest["scope"] == "/phone/"
        assert manifest["display"] == "standalone"
        sizes = {icon["sizes"] for icon in manifest["icons"]}
        assert {"192x192", "512x512"} <= sizes
        for icon in manifest["icons"]:
            assert (
                get_text(f"{server.url}{icon['src']}") if icon["type"] == "image/svg+xml" else True
            )
        page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
        linked = page.evaluate(
            "() => document.querySelector('link[rel=manifest]').getAttribute('href')"
        )
        assert linked == "/phone/manifest.webmanifest"
        wait_offline_ready(page, script)
        registration = page.evaluate(
            """async () => {
                const r = await navigator.serviceWorker.getRegistration("/phone/");
                return r ? { scope: r.scope, active: r.active !== null } : null;
            }"""
        )
        assert registration == {"scope": f"{server.url}/phone/", "active": True}
        assert page_state(page)["serviceWorker"] == "registered"
        expect(page.get_by_test_id("connection")).to_have_attribute("data-state", "open")
    # The server is gone: the page opens from the cache and says so.
    page.reload()
    expect(page.get_by_test_id("trial-start")).to_be_visible()
    expect(page.get_by_test_id("no-server")).to_be_visible(timeout=10_000)
    expect(page.get_by_test_id("no-server")).to_contain_text("No server")
    assert page_state(page)["serverReachable"] is False
    save_screenshot(page, "phone-offline-start.png")
    page.set_viewport_size(LANDSCAPE)
    save_screenshot(page, "phone-offline-landscape.png")


# -- identity ----------------------------------------------------------------------------------

STORED_IDENTITY = """() => ({
    id: localStorage.getItem("phonepose.device_id"),
    token: JSON.parse(localStorage.getItem("phonepose.device_token") ?? "null"),
})"""


def test_a_page_that_lost_its_token_goes_on_as_a_new_device(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    """The token the welcome gave is kept with the device id and never shown; without it the
    server refuses the known id, and the page says hello again as a new device."""
    page, script = open_app(phone_context, f"{server.url}/phone/", console_errors)
    script.hold_until(
        lambda: page.evaluate(STORED_IDENTITY)["token"] is not None, ACK_TIMEOUT, "a token"
    )
    first = page.evaluate(STORED_IDENTITY)
    token = first["token"]["token"]
    assert first["token"]["device_id"] == first["id"] == page_state(page)["deviceId"]
    assert token not in page.evaluate("() => document.documentElement.outerHTML")
    assert token not in json.dumps(page_state(page))
    page.evaluate('() => localStorage.removeItem("phonepose.device_token")')
    page.reload()
    script.hold_until(
        lambda: page.evaluate(STORED_IDENTITY)["token"] is not None, ACK_TIMEOUT, "a new token"
    )
    again = page.evaluate(STORED_IDENTITY)
    assert again["id"] != first["id"] and again["token"]["device_id"] == again["id"]
    assert page_state(page)["deviceId"] == again["id"]
    assert page_state(page)["lastError"]["code"] == "bad_device_token"
    expect(page.get_by_test_id("connection")).to_have_attribute("data-state", "open")
    expect(page.get_by_test_id("device-id")).to_have_text(again["id"])
    log = server.log_text()
    assert token not in log and again["token"]["token"] not in log


# -- layout ------------------------------------------------------------------------------------

MIN_TOUCH_PX = 44  # px, the smallest touch target the platforms recommend


@pytest.mark.parametrize("viewport", [PORTRAIT, LANDSCAPE], ids=["portrait", "landscape"])
def test_layout_fits_small_screens_with_large_targets(
    server: Server, browser: Browser, console_errors: ConsoleErrors, viewport: ViewportSize
) -> None:
    context = browser.new_context(viewport=viewport, device_scale_factor=1)
    try:
        page, script = open_app(context, f"{server.url}/phone/?hold={HOLD_S}", console_errors)
        name = "portrait" if viewport is PORTRAIT else "landscape"
        for tab, controls in [
            ("tab-trial", ["trial-start", "trial-stop", "trial-name", "truth-kind"]),
            ("tab-measure", ["measure", "measure-stop"]),
            ("tab-calibrate", ["calibrate", "calibration-choose"]),
        ]:
            page.get_by_test_id(tab).click()
            for control in [tab, *controls]:
                box = page.get_by_test_id(control).bounding_box()
                assert box is not None, control
                assert box["height"] >= MIN_TOUCH_PX and box["width"] >= MIN_TOUCH_PX, control
                assert box["x"] >= 0 and box["x"] + box["width"] <= viewport["width"], control
            width = page.evaluate("() => document.documentElement.scrollWidth")
            assert width <= viewport["width"], f"{tab}: scrolls sideways ({width} px)"
            save_screenshot(page, f"phone-{name}-{tab.removeprefix('tab-')}.png")
        page.get_by_test_id("calibrate").click()
        expect(page.get_by_test_id("wizard")).to_be_visible()
        script.hold(1.5)
        # The wizard's picture, instruction and feedback are on screen without scrolling.
        for part in ["pose-picture", "pose-feedback", "calibrate-cancel"]:
            box = page.get_by_test_id(part).bounding_box()
            assert box is not None and box["y"] + box["height"] <= viewport["height"] + 1, part
        save_screenshot(page, f"phone-{name}-wizard.png")
        page.get_by_test_id("calibrate-cancel").click()
    finally:
        context.close()


# -- find the sensor ----------------------------------------------------------------------------

LEVER_ARM = (0.012, 0.061, 0.0005)  # m, the simulated sensor's offset from the bottom edge's middle
LEVER_SEED = 11
LEVER_TIMEOUT = 60.0  # s for one corner's turns, looped until the page has counted enough
LEVER_REST_MARGIN = 0.05  # s cut from each end of a recorded rest before it is looped
# m, |estimated − true| in 3D of one run. The 3 mm is a median: six runs through the
# browser measured 0.8–4.3 mm (median 1.4 mm), the spread from the load on the shared cores;
# the faults this test found gave 14 mm and, under a stall, 21 mm.
LEVER_TOLERANCE = 0.006


def test_find_the_sensor_recovers_a_simulated_lever_arm(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    """The wizard's lever-arm step end to end: the simulator's corner turns (phone-grade errors,
    the sensor at LEVER_ARM) pushed through the virtual sensors; the page checks the motion and
    counts the turning, the server fits and stores the sensor's position, and the trial page
    then says the positions are of the bottom edge's middle."""
    import numpy as np

    from phonepose.core import simulate as sim
    from phonepose.core.simulate_lever_arm import simulate_corner_turns

    turns = simulate_corner_turns(
        seed=LEVER_SEED, phone=sim.draw_phone(LEVER_SEED), lever_arm=LEVER_ARM, rate_hz=240.0
    )
    recording = turns.recording
    samples, truth = recording.samples, recording.truth
    assert truth.orientation is not None
    moves: list[dict[str, float]] = recording.metadata["moves"]  # type: ignore[assignment]
    rests: list[list[float]] = recording.metadata["rests"]  # type: ignore[assignment]

    def state_at(t: float) -> MotionState:
        """The recording's readings at t (s, recording time), linearly interpolated."""
        k = int(np.clip(np.searchsorted(samples.t, t) - 1, 0, len(samples) - 2))
        f = float(np.clip((t - samples.t[k]) / (samples.t[k + 1] - samples.t[k]), 0.0, 1.0))

        def mix(values: np.ndarray) -> tuple[float, float, float]:
            row = (1 - f) * values[k] + f * values[k + 1]
            return (float(row[0]), float(row[1]), float(row[2]))

        q = truth.orientation[k]  # type: ignore[index]
        return MotionState(
            orientation=(float(q[0]), float(q[1]), float(q[2]), float(q[3])),
            gyroscope=mix(samples.gyroscope),
            accelerometer=mix(samples.accelerometer),
        )

    first = state_at(0.0)
    page, script = open_app(
        phone_context, f"{server.url}/phone/", console_errors, first.orientation
    )
    expect(page.get_by_test_id("tracked-point")).to_contain_text("accelerometer")
    page.get_by_test_id("tab-calibrate").click()
    page.get_by_test_id("lever-width").select_option("71.5")
    page.get_by_test_id("find-sensor").click()
    expect(page.get_by_test_id("lever-wizard")).to_be_visible()

    def lever() -> dict[str, Any]:
        state: dict[str, Any] = page_state(page)["lever"]
        return state

    def rest(index: int, until: Callable[[], bool], what: str) -> None:
        """Play the recording's rest (its noisy readings, looped) until the page moves on.

        Not one reading held: a rest's readings average to the phone's still specific force,
        and the fit takes gravity and the accelerometer's offset from them. A single held
        sample is off by its noise and rounding, or, taken at a swing's end, by the swing's
        tangential acceleration (0.3 m/s²), which the fit then puts into the offset (14 mm)."""
        start, end = (float(v) for v in rests[index])
        start, end = start + LEVER_REST_MARGIN, end - LEVER_REST_MARGIN
        deadline = time.monotonic() + LEVER_TIMEOUT
        while not until():
            assert time.monotonic() < deadline, f"timed out waiting for {what}: {lever()}"
            script.run(end - start, lambda now: state_at(start + now))

    def turn(move: dict[str, float], phase: str) -> None:
        """Play one corner's swings (they end where they began) until the page moves on."""
        start, end = float(move["start_s"]), float(move["end_s"])
        deadline = time.monotonic() + LEVER_TIMEOUT
        while lever()["phase"] == phase:
            assert time.monotonic() < deadline, f"timed out turning ({phase}): {lever()}"
            script.run(end - start, lambda now: state_at(start + now))

    rest(0, lambda: lever()["phase"] == "left", "the first rest")
    expect(page.get_by_test_id("lever-title")).to_contain_text("bottom-left corner")
    turn(moves[0], "left")
    assert lever()["turnedDeg"][0] >= 360
    rest(1, lambda: lever()["phase"] == "right", "the second rest")
    expect(page.get_by_test_id("lever-title")).to_contain_text("bottom-right corner")
    turn(moves[1], "right")
    rest(2, lambda: lever()["phase"] in ("done", "failed"), "the server's fit")
    final = lever()
    assert final["phase"] == "done", final
    arm = final["result"]["lever_arm"]
    error = np.asarray(arm["offset_m"]) - np.asarray(LEVER_ARM)
    print(f"lever arm {arm['offset_m']} ± {arm['sigma_m']}, error {error * 1000} mm")
    assert float(np.linalg.norm(error)) <= LEVER_TOLERANCE, error
    assert arm["width_m"] == pytest.approx(sim.PHONE_SIZE[0], abs=0.006)
    expect(page.get_by_test_id("lever-result")).to_contain_text("mm from the middle")
    save_screenshot(page, "phone-find-the-sensor.png")
    page.get_by_test_id("tab-trial").click()
    expect(page.get_by_test_id("tracked-point")).to_contain_text(
        "middle of the phone's bottom edge"
    )
