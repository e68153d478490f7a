"""End to end, the point the phone model turns about (pose.point): a phone whose device has a
lever-arm fit and one without stream the same turn (90° about z, then a tilt) through the CDP
virtual sensors while the live viewer watches; then the trial page replays both trials.

With a fit the positions are of the middle of the phone's bottom edge and the model is drawn
with that point of its body at the pose's position, so a turn about z leaves the model's
position where it is and swings the body's centre round it. Without a fit the positions are of
the accelerometer and the body stays centred on them.

Frames: the script's orientation is device → earth, the earth frame chosen equal to the start
frame (the phone starts flat, face up). Positions are start-frame metres, which are the scene's
units; the drawn model is larger than the phone (the page's scale), so every length of the body
is taken from what the page reads back from its meshes (`modelSize`), none from here.

The scripted readings are those of a sensor at the fitted lever arm r turning about the bottom
edge's middle: R(q)ᵀ·(0, 0, g) + ω×(ω×r) + α×r (the phone without a fit turns about its sensor:
r = 0). Each turn's rate is a raised cosine, so α stays finite. The device's fit comes from the
simulator's corner turns sent over the phone protocol, as the wizard sends them (the wizard
itself is driven through the browser in tests/e2e/test_phone_app.py).
"""

from __future__ import annotations

import itertools
import json
import math
import time
import uuid
from collections.abc import Callable
from typing import Any

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, ViewportSize, expect
from websockets.sync.client import connect

from .conftest import VIEWPORT
from .support import (
    GRAVITY,
    ConsoleErrors,
    MotionState,
    Quaternion,
    Server,
    Vector,
    VirtualSensors,
    angle_between,
    axis_angle,
    multiply,
    save_screenshot,
    wait_for,
)

pytestmark = pytest.mark.browser

RATE_HZ = 60.0  # readings pushed per second, to every phone
FLAT_S = 1.5  # s lying flat before the turn (the tracker's first rest)
TURN_S = 2.0  # s for 90° about z, counter-clockwise seen from above
TILT_S = 2.0  # s for 90° about the device's x: the top edge comes up, the screen faces −y'
QUARTER = math.pi / 2
Z_AXIS: Vector = (0.0, 0.0, 1.0)
X_AXIS: Vector = (1.0, 0.0, 0.0)
FLAT: Quaternion = (1.0, 0.0, 0.0, 0.0)
TURNED = axis_angle(Z_AXIS, QUARTER)
UPRIGHT = multiply(TURNED, axis_angle(X_AXIS, QUARTER))
REPLAY_CHECKS = 3  # frames of the live turn looked at again in the trial page's replay
LEVER_SEED = 7  # the simulated corner turns whose fit the device gets
# m, their sensor's offset from the bottom edge's middle: none, so the tracker holds the fitted
# phone's position through the turn as it holds the other's, and what differs is only what the
# positions are of, the thing under test. (The arm's subtraction is pinned by
# tests/server/test_live.py and `bench lever-arm`. Through the browser it does not hold the point
# this still: Chromium gives acceleration in steps of 0.1 m/s², about the size of a 1–11 cm arm's
# accelerations in this turn, and on loaded cores repeats a third to most gyroscope readings, so
# the subtraction leaves spikes the tracker integrates: the point moved 1.0–8.1 cm over eleven
# runs with a 6 cm arm, 1.5 cm with a 1.3 cm arm.)
LEVER_ARM: Vector = (0.0, 0.0, 0.0)
PHONE_WIDTH_M = 0.072
TIMEOUT = 20.0  # s for a page or the server to catch up (the viewer trails on a loaded machine)
# The drawn body against the pose (scene units): the meshes' vertices are float32.
GEOMETRY_TOLERANCE = 1e-5
# m, how far the fitted phone's tracked point may move during the turn about it (1–2 mm
# measured, from the fit's own 1 mm arm). A model whose root moved with its body would move by
# the body centre's chord, 20 cm here (half the drawn height · √2).
PIVOT_TOLERANCE = 0.01
# A live pose against the script: the turn arrives late and short on two loaded cores
# (tests/e2e/test_viewer_app.py measured 7–15°); a wrong axis, sign or frame gives ≥ 45°.
ANGLE_LIVE_DEG = 30.0
ANGLE_DRAWN_DEG = 0.5  # the drawn model against the phone's latest pose, once caught up


# -- quaternions and the scripted motion ---------------------------------------------------------


def conjugate(q: Quaternion) -> Quaternion:
    return (q[0], -q[1], -q[2], -q[3])


def rotate(q: Quaternion, v: Vector) -> Vector:
    """v rotated by q (q ⊗ v ⊗ q*)."""
    _, x, y, z = multiply(multiply(q, (0.0, *v)), conjugate(q))
    return (x, y, z)


def cross(a: Vector, b: Vector) -> Vector:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def add(*vectors: Vector) -> Vector:
    return (
        sum(v[0] for v in vectors),
        sum(v[1] for v in vectors),
        sum(v[2] for v in vectors),
    )


def sub(a: Vector, b: Vector) -> Vector:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def norm(v: Vector) -> float:
    return math.sqrt(v[0] ** 2 + v[1] ** 2 + v[2] ** 2)


def raised_cosine(angle: float, seconds: float, t: float) -> tuple[float, float, float]:
    """(θ, θ', θ'') of a turn by ``angle`` in ``seconds`` whose rate rises and falls smoothly."""
    tau = min(max(t, 0.0), seconds)
    w = 2 * math.pi / seconds
    theta = angle / seconds * (tau - math.sin(w * tau) / w)
    if not 0.0 < t < seconds:
        return theta, 0.0, 0.0
    return theta, angle / seconds * (1 - math.cos(w * tau)), angle / seconds * w * math.sin(w * tau)


def reading(q: Quaternion, rate: Vector, acceleration: Vector, arm: Vector) -> MotionState:
    """What a sensor at ``arm`` (m, device frame) from a fixed pivot reads, turning at ``rate``
    (rad/s, device frame) with angular acceleration ``acceleration`` (rad/s²)."""
    lever = add(cross(rate, cross(rate, arm)), cross(acceleration, arm))
    return MotionState(
        orientation=q,
        gyroscope=rate,
        accelerometer=add(rotate(conjugate(q), (0.0, 0.0, GRAVITY)), lever),
        linear_acceleration=lever,
    )


def flat(arm: Vector) -> Callable[[float], MotionState]:
    return lambda _: reading(FLAT, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), arm)


def turn(arm: Vector) -> Callable[[float], MotionState]:
    def state(t: float) -> MotionState:
        theta, rate, acceleration = raised_cosine(QUARTER, TURN_S, t)
        return reading(axis_angle(Z_AXIS, theta), (0, 0, rate), (0, 0, acceleration), arm)

    return state


def tilt(arm: Vector) -> Callable[[float], MotionState]:
    def state(t: float) -> MotionState:
        phi, rate, acceleration = raised_cosine(QUARTER, TILT_S, t)
        q = multiply(TURNED, axis_angle(X_AXIS, phi))
        return reading(q, (rate, 0, 0), (acceleration, 0, 0), arm)

    return state


def held(q: Quaternion, arm: Vector) -> Callable[[float], MotionState]:
    return lambda _: reading(q, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), arm)


class Phones:
    """Both phones' virtual sensors, each pushed its own readings of the same motion."""

    def __init__(self, sensors: dict[str, VirtualSensors], arms: dict[str, Vector]) -> None:
        self.sensors = sensors
        self.arms = arms

    def run(
        self,
        seconds: float,
        motion: Callable[[Vector], Callable[[float], MotionState]],
        at: dict[float, Callable[[], None]] | None = None,
    ) -> None:
        """Push ``motion(arm)(t)`` for ``seconds`` of wall time; ``at``: callbacks run once at
        the first tick at or after their time (s)."""
        scripts = {name: motion(self.arms[name]) for name in self.sensors}
        waiting = sorted((at or {}).items())
        began = time.monotonic()
        next_tick = began
        while (now := time.monotonic() - began) < seconds:
            for name, sensors in self.sensors.items():
                sensors.set(scripts[name](now))
            while waiting and waiting[0][0] <= now:
                waiting.pop(0)[1]()
            next_tick += 1.0 / RATE_HZ
            time.sleep(max(0.0, next_tick - time.monotonic()))
        for name, sensors in self.sensors.items():
            sensors.set(scripts[name](seconds))
        for _, callback in waiting:
            callback()

    def hold_until(self, q: Quaternion, condition: Callable[[], bool], what: str) -> None:
        """Keep still at q, readings flowing, until condition() holds."""
        deadline = time.monotonic() + TIMEOUT
        while not condition():
            assert time.monotonic() < deadline, f"timed out after {TIMEOUT} s waiting for {what}"
            self.run(0.1, lambda arm: held(q, arm))


# -- the server: a device with a lever-arm fit ---------------------------------------------------


def receive_until(ws: Any, kind: str) -> dict[str, Any]:
    while True:
        message: dict[str, Any] = json.loads(ws.recv(timeout=TIMEOUT))
        assert message["type"] != "error", message
        if message["type"] == kind:
            return message


def fitted_device(server: Server) -> tuple[str, str, Vector, Vector]:
    """A new device whose calibration holds a lever-arm fit from simulated corner turns, made
    over the phone protocol as the wizard makes it: (device id, its token, the fitted offset,
    the simulated one)."""
    from phonepose.core.simulate_lever_arm import simulate_corner_turns

    turns = simulate_corner_turns(seed=LEVER_SEED, lever_arm=LEVER_ARM)
    samples = turns.recording.samples
    rows = [
        {
            "t": float(samples.t[k]),
            "a": samples.accelerometer[k].tolist(),
            "w": samples.gyroscope[k].tolist(),
        }
        for k in range(len(samples))
    ]
    device_id = f"pivot-{uuid.uuid4().hex[:12]}"
    with connect(server.url.replace("http://", "ws://") + "/ws/phone") as ws:
        ws.send(json.dumps({"type": "hello", "protocol": 1, "device_id": device_id}))
        token: str = receive_until(ws, "welcome")["device_token"]
        start = {"type": "trial_start", "kind": "lever_arm", "phone_width_m": PHONE_WIDTH_M}
        ws.send(json.dumps(start))
        receive_until(ws, "trial_started")
        for seq, first in enumerate(range(0, len(rows), 60)):
            ws.send(json.dumps({"type": "batch", "seq": seq, "samples": rows[first : first + 60]}))
        ws.send(json.dumps({"type": "trial_stop"}))
        stopped = receive_until(ws, "trial_stopped")
    assert stopped["calibration_error"] is None, stopped
    x, y, z = stopped["calibration"]["lever_arm"]["offset_m"]
    tx, ty, tz = (float(v) for v in turns.lever_arm)
    return device_id, token, (float(x), float(y), float(z)), (tx, ty, tz)


# -- the pages -----------------------------------------------------------------------------------

Shown = dict[str, Any]  # a page's window.__phonepose, or one frame of it


def state(page: Page) -> Shown:
    found: Shown = page.evaluate("() => JSON.parse(JSON.stringify(window.__phonepose))")
    return found


def vector(values: list[float]) -> Vector:
    return (float(values[0]), float(values[1]), float(values[2]))


def quaternion(values: list[float]) -> Quaternion:
    return (float(values[0]), float(values[1]), float(values[2]), float(values[3]))


def centre_from_pivot(shown: Shown) -> Vector:
    """Scene units: the drawn body's centre less the model's position."""
    return sub(vector(shown["modelBodyCentre"]), vector(shown["modelPosition"]))


def check_drawn(shown: Shown, point: str) -> None:
    """The model is drawn about `point`: for the bottom edge's middle, the body's centre is the
    model's position plus its rotation applied to (0, height/2, 0), the height the body was
    drawn at; for the accelerometer, the body is centred on the position."""
    assert shown["trackedPoint"] == point, shown["trackedPoint"]
    offset: Vector = (0.0, 0.0, 0.0)
    if point == "bottom_edge_middle":
        up: Vector = (0.0, shown["modelSize"][1] / 2, 0.0)
        offset = rotate(quaternion(shown["modelQuaternion"]), up)
    error = norm(sub(centre_from_pivot(shown), offset))
    assert error < GEOMETRY_TOLERANCE, (shown["modelBodyCentre"], shown["modelPosition"], offset)


def heading(v: Vector) -> float:
    """deg in [0, 360), the direction of v's horizontal part, counter-clockwise from x."""
    return math.degrees(math.atan2(v[1], v[0])) % 360.0


def drawn_angle(shown: Shown, q: Quaternion) -> float:
    """deg between the drawn model's orientation and q."""
    return math.degrees(angle_between(quaternion(shown["modelQuaternion"]), q))


def caught_up(viewer: Page, phone_id: str, expected: Quaternion) -> bool:
    """The viewer shows this phone, drawn at its latest pose, and that pose is near expected."""
    shown = state(viewer)
    if shown["selected"] != phone_id or shown["pose"] is None:
        return False
    latest = quaternion(shown["pose"]["q"])
    return (
        drawn_angle(shown, latest) < ANGLE_DRAWN_DEG
        and math.degrees(angle_between(latest, expected)) < ANGLE_LIVE_DEG
    )


def new_frames(page: Page, wait: Callable[[Callable[[], bool], str], None], count: int = 3) -> None:
    """Wait for `count` frames drawn after now (one shows a change made before the call; a
    few more let the camera settle for a screenshot)."""
    frames = state(page)["framesRendered"]
    wait(lambda: state(page)["framesRendered"] >= frames + count, "new frames")


# Installed in the viewer before the turn: every frame's drawn model, kept in the page, so that
# reading the viewer never holds up the readings pushed to the phones (a page.evaluate waits for
# a busy page; a stall mid-turn holds a reading that the phone's server then integrates).
RECORD_FRAMES = """() => {
  const frames = [];
  window.__pivotFrames = frames;
  const keep = () => {
    const s = window.__phonepose;
    frames.push(JSON.parse(JSON.stringify({
      selected: s.selected, trackedPoint: s.trackedPoint, displayTime: s.displayTime,
      modelPosition: s.modelPosition, modelQuaternion: s.modelQuaternion,
      modelBodyCentre: s.modelBodyCentre, modelSize: s.modelSize,
    })));
    if (window.__pivotFrames === frames) requestAnimationFrame(keep);
  };
  requestAnimationFrame(keep);
}"""
RECORDED_FRAMES = "() => { const f = window.__pivotFrames; window.__pivotFrames = null; return f; }"


def check_turn_about_pivot(track: list[Shown], tolerance: float) -> None:
    """The fitted phone through the turn: drawn about its bottom edge's middle, that point
    staying within `tolerance` (m) of where it was, the body's centre half a drawn height from
    it and going round it, from +y (90°, flat) to −x (180°, turned)."""
    pivot = vector(track[0]["modelPosition"])
    half = track[0]["modelSize"][1] / 2
    headings = []
    for shown in track:
        check_drawn(shown, "bottom_edge_middle")
        moved = norm(sub(vector(shown["modelPosition"]), pivot))
        assert moved < tolerance, (moved, shown["modelPosition"], pivot)
        out = centre_from_pivot(shown)
        assert abs(norm(out) - half) < GEOMETRY_TOLERANCE, (out, half)
        headings.append(heading(out))
    assert abs(headings[0] - 90.0) < ANGLE_LIVE_DEG, headings
    assert abs(headings[-1] - 180.0) < ANGLE_LIVE_DEG, headings
    assert all(b >= a - 1.0 for a, b in itertools.pairwise(headings)), headings
    # A quarter turn about the pivot moves the centre by half · √2.
    swept = norm(sub(vector(track[-1]["modelBodyCentre"]), vector(track[0]["modelBodyCentre"])))
    assert swept > half, swept
    moved = max(norm(sub(vector(shown["modelPosition"]), pivot)) for shown in track)
    print(f"the pivot moved ≤ {moved:.4f} m, the body's centre {swept:.3f}; headings (deg)")
    print(f"  {[round(h, 1) for h in headings[:: max(1, len(headings) // 12)]]}")


def stopped(page: Page) -> bool:
    shown = state(page)
    return not shown["recording"] and shown["samplesAcked"] == shown["samplesSent"]


def open_trial(
    context: BrowserContext, server: Server, console_errors: ConsoleErrors, trial_id: str, name: str
) -> Page:
    page = context.new_page()
    console_errors.watch(page, f"{name} trial")
    page.goto(f"{server.url}/trial/?id={trial_id}")
    return page


def check_replay(page: Page, point: str, live: list[Shown], turned: int, name: str) -> None:
    """The trial page replays the run about its point: scrubbed to the times of the live
    frames `live`, it draws the model as check_drawn asks; for a fit, the turn (live[: turned
    + 1]) goes about the bottom edge's middle. A screenshot from above at the turned pose."""
    wait_for(lambda: state(page)["runPoints"] > 0, TIMEOUT * 3, f"the {name} run")
    said = page.locator('[data-testid=run-figures] dd[data-field="Positions of"]')
    expect(said).to_contain_text(
        "bottom edge (lever-arm fit)" if point == "bottom_edge_middle" else "no lever-arm fit"
    )
    t0 = state(page)["t0"]

    def scrub(t: float) -> Shown:
        page.get_by_test_id("replay-scrub").fill(str(t - t0))
        new_frames(page, lambda condition, what: wait_for(condition, TIMEOUT, what), 1)
        shown = state(page)
        assert shown["replayTime"] == pytest.approx(t - t0, abs=0.02)
        return shown

    replayed = [scrub(frame["displayTime"]) for frame in live]
    for shown in replayed:
        check_drawn(shown, point)
    if point == "bottom_edge_middle":
        print("replay:")
        check_turn_about_pivot(replayed[: turned + 1], PIVOT_TOLERANCE)
    scrub(live[turned]["displayTime"])
    page.get_by_test_id("camera-top").click()
    new_frames(page, lambda condition, what: wait_for(condition, TIMEOUT, what))
    save_screenshot(page, f"viewer-pivot-trial-{name}.png")
    page.close()


def test_the_model_turns_about_the_tracked_point_live_and_in_the_replay(
    server: Server, browser: Browser, console_errors: ConsoleErrors
) -> None:
    began = time.monotonic()
    device_id, token, arm, simulated = fitted_device(server)
    print(f"fitted lever arm {arm} m (simulated {simulated}) in {time.monotonic() - began:.1f} s")
    assert norm(sub(arm, simulated)) < 0.006, arm  # tests/server/test_live.py bounds the fit
    phone_size: ViewportSize = {"width": 360, "height": 640}
    contexts = {
        "viewer": browser.new_context(viewport=VIEWPORT),
        "fit": browser.new_context(viewport=phone_size),
        "none": browser.new_context(viewport=phone_size),
    }
    # The fitted device's identity, as its own page would have kept it after the wizard.
    identity = json.dumps({"device_id": device_id, "token": token})
    contexts["fit"].add_init_script(
        f"localStorage.setItem('phonepose.device_id', {json.dumps(device_id)});"
        f"localStorage.setItem('phonepose.device_token', {json.dumps(identity)});"
    )
    points = {"fit": "bottom_edge_middle", "none": "accelerometer"}
    try:
        viewer = contexts["viewer"].new_page()
        console_errors.watch(viewer, "viewer")
        viewer.goto(server.url + "/")
        wait_for(lambda: state(viewer)["pairCode"] is not None, TIMEOUT, "the viewer welcome")
        phones: dict[str, Page] = {}
        sensors: dict[str, VirtualSensors] = {}
        arms: dict[str, Vector] = {"fit": arm, "none": (0.0, 0.0, 0.0)}
        for name in ("fit", "none"):
            page = contexts[name].new_page()
            console_errors.watch(page, f"{name} phone")
            sensors[name] = VirtualSensors(contexts[name], page)
            sensors[name].enable(flat(arms[name])(0.0))
            page.goto(server.url + "/phone/")
            page.get_by_test_id("trial-start").click()
            phones[name] = page
        ids = {
            name: page.evaluate("() => window.__phonepose.deviceId")
            for name, page in phones.items()
        }
        assert ids["fit"] == device_id
        motion = Phones(sensors, arms)

        def choose(name: str, q: Quaternion) -> Shown:
            """The viewer's state with this phone chosen and drawn at its latest pose (near q)."""
            viewer.locator(f'[data-testid=phone-item][data-phone-id="{ids[name]}"]').click()
            motion.hold_until(q, lambda: caught_up(viewer, ids[name], q), f"{name} drawn")
            shown = state(viewer)
            check_drawn(shown, points[name])
            return shown

        print(f"{time.monotonic() - began:5.1f} s: pages open")
        motion.run(FLAT_S, flat)
        before = {name: choose(name, FLAT) for name in ("none", "fit")}
        # The turn about z, the fitted phone chosen: the viewer keeps every frame it draws.
        viewer.evaluate(RECORD_FRAMES)
        motion.run(TURN_S, turn)
        motion.hold_until(TURNED, lambda: caught_up(viewer, ids["fit"], TURNED), "fit turned")
        during: list[Shown] = viewer.evaluate(RECORDED_FRAMES)
        assert len(during) > 10 and all(f["selected"] == ids["fit"] for f in during)
        after = {name: choose(name, TURNED) for name in ("fit", "none")}
        save_screenshot(viewer, "viewer-pivot-accelerometer-turned.png")  # both: none chosen
        choose("fit", TURNED)
        save_screenshot(viewer, "viewer-pivot-fit-turned.png")

        print(f"{time.monotonic() - began:5.1f} s: turned, screenshots")
        # With a fit: the pivot stays, the body's centre goes round it.
        fit_track = [before["fit"], *during, after["fit"]]
        print(f"live: {len(during)} frames of the turn")
        check_turn_about_pivot(fit_track, PIVOT_TOLERANCE)
        # Without a fit: centred on its position (the sensor's) throughout.
        for shown in (before["none"], after["none"]):
            check_drawn(shown, "accelerometer")

        # The tilt: the body's centre is still the pose's rotation of (0, height/2, 0) from p;
        # upright, the fitted phone's body stands above its bottom edge.
        motion.run(TILT_S, tilt)
        upright = {name: choose(name, UPRIGHT) for name in ("none", "fit")}
        rise = upright["fit"]["modelBodyCentre"][2] - upright["fit"]["modelPosition"][2]
        half = upright["fit"]["modelSize"][1] / 2
        assert rise > half * math.cos(math.radians(ANGLE_LIVE_DEG)), rise

        print(f"{time.monotonic() - began:5.1f} s: tilted")
        # The trials end, the phone without a fit first: once its page is gone the viewer no
        # longer draws it, and the fitted phone is seen alone.
        trial_ids = {name: state(page)["trialId"] for name, page in phones.items()}
        phones["none"].get_by_test_id("trial-stop").click()
        motion.hold_until(UPRIGHT, lambda: stopped(phones["none"]), "the trial stopped")
        phones["none"].close()
        del motion.sensors["none"]
        motion.hold_until(
            UPRIGHT,
            lambda: all(p["phone_id"] != ids["none"] for p in state(viewer)["phones"]),
            "the viewer to drop the closed phone",
        )
        new_frames(viewer, lambda condition, what: motion.hold_until(UPRIGHT, condition, what))
        save_screenshot(viewer, "viewer-pivot-fit-upright.png")
        phones["fit"].get_by_test_id("trial-stop").click()
        motion.hold_until(UPRIGHT, lambda: stopped(phones["fit"]), "the trial stopped")

        print(f"{time.monotonic() - began:5.1f} s: trials stopped")
        # The trial pages (both loading at once, the live pages closed): frames of the turn
        # spread evenly, then the turned and upright poses.
        viewer.close()
        phones["fit"].close()
        replays = {
            name: open_trial(contexts["viewer"], server, console_errors, trial_ids[name], name)
            for name in ("fit", "none")
        }
        picked = [
            during[k * (len(during) - 1) // (REPLAY_CHECKS - 1)] for k in range(REPLAY_CHECKS)
        ]
        fit_frames = [before["fit"], *picked, after["fit"], upright["fit"]]
        check_replay(replays["fit"], points["fit"], fit_frames, REPLAY_CHECKS + 1, "fit")
        none_frames = [before["none"], after["none"], upright["none"]]
        check_replay(replays["none"], points["none"], none_frames, 1, "none")
        print(f"test took {time.monotonic() - began:.1f} s")
    finally:
        for context in contexts.values():
            context.close()
