"""End to end, a real recording through the phone page: its accelerometer and gyroscope samples are
set on CDP virtual sensors in real time (sample and hold at the recording's own 60 Hz pace), so the
page sees what a phone in Chromium would give (Chromium's own event clock and rounding), records a
trial, and the trial's result is checked against the recording's motion capture.

The recording: an excerpt of BROAD trial 14 (slow hand-held translations with rests), from the
BROAD benchmark by Daniel Laidig, Marco Caruso, Andrea Cereatti and Thomas Seel, "BROAD—A
Benchmark for Robust Inertial Orientation Estimation", Data 6(7), 2021,
https://github.com/dlaidig/broad, licensed CC BY 4.0 (https://creativecommons.org/licenses/by/4.0/).
Cut and resampled to 60 Hz: ``tests/data/README.md`` says how.

The excerpt: a rest of 3 s, one slow move of about 18 s (up, down and sideways by up to 0.65 m,
8.4 m of path), and a rest of 2.7 s; the device ends where it started (it is put back on its
holder), so the true displacement between the rests is a few millimetres.

Frames: the tracker reports positions in its start frame (z up, x along the horizontal projection
of the device's x axis at the first sample). The truth is in the motion capture's world frame
(z up); it is turned into the same start frame with the truth's first orientation. Vertical figures
need no heading at all.

The recording has no OS orientation and no gravity-free acceleration, so only the accelerometer and
the gyroscope are driven: the page's orientation events carry nulls, as on a phone without them.
"""

from __future__ import annotations

import csv
import itertools
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import Browser, BrowserContext, Page, expect

from .support import (
    REPOSITORY,
    ConsoleErrors,
    MotionState,
    Server,
    Vector,
    VirtualSensors,
    save_screenshot,
    wait_for,
)

pytestmark = pytest.mark.browser

EXCERPT = REPOSITORY / "tests" / "data" / "broad_14_excerpt.csv"
DRIVEN_SENSORS = ("accelerometer", "gyroscope")  # what the recording has
ACK_TIMEOUT = 10.0  # s for the first acknowledgements (the first sample is held meanwhile)
STOP_TIMEOUT = 20.0  # s for every batch acknowledged and the result
RUN_TIMEOUT = 30.0  # s for the trial's stored run

# What the issue asks of any motion, here a real one: the endpoint at most standing still's (0
# here: the device is put back where it started) plus 30 cm; the move between the rests either
# measured with a σ its error is within 3 of, or refused with a sentence (an 18 s slow move is
# more than browser-grade sensors can measure: the default tracker holds it, with σ the hand's
# reach); every σ finite and positive; and the positions within a hand's reach of where the
# device went, never the kilometres the unbounded tracker reported. A tracker that runs away
# fails the endpoint and the reach; one that reports no move or no σ fails the σ checks.
ENDPOINT_SLACK_M = 0.3  # m, beyond standing still's endpoint error
SIGMAS = 3.0  # the measured move's error within this many of its σ
REACH_M = 0.5  # m, the default tracker's prior on a hand's displacement (core.bounds)


# -- the excerpt -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    t: float  # s since the excerpt's first sample
    accelerometer: Vector  # m/s², device frame, including gravity
    gyroscope: Vector  # rad/s, device frame
    position: Vector  # m, motion capture world frame (z up), origin at the first sample
    orientation: tuple[float, float, float, float]  # [w, x, y, z], device → world


def read_excerpt(path: Path) -> list[Row]:
    with path.open(encoding="utf-8", newline="") as source:
        rows = []
        for record in csv.DictReader(source):
            v = {name: float(text) for name, text in record.items()}
            rows.append(
                Row(
                    t=v["t"],
                    accelerometer=(v["ax"], v["ay"], v["az"]),
                    gyroscope=(v["wx"], v["wy"], v["wz"]),
                    position=(v["px"], v["py"], v["pz"]),
                    orientation=(v["qw"], v["qx"], v["qy"], v["qz"]),
                )
            )
    return rows


def motion(row: Row) -> MotionState:
    # Only the accelerometer and gyroscope are driven; orientation is required by the type only.
    return MotionState(
        orientation=(1.0, 0.0, 0.0, 0.0), gyroscope=row.gyroscope, accelerometer=row.accelerometer
    )


def start_frame_heading(orientation: tuple[float, float, float, float]) -> float:
    """rad, the world heading of the device's x axis (its horizontal projection)."""
    w, x, y, z = orientation
    # First column of the rotation matrix: the device x axis in the world frame.
    x_east = 1 - 2 * (y * y + z * z)
    x_north = 2 * (x * y + w * z)
    x_up = 2 * (x * z - w * y)
    assert abs(x_up) < 0.5, "the device's x axis is near vertical: the start frame uses y"
    return math.atan2(x_north, x_east)


def to_start_frame(vector: Vector, heading: float) -> Vector:
    """A world vector (z up) in the start frame: turned by −heading about z."""
    c, s = math.cos(heading), math.sin(heading)
    return (c * vector[0] + s * vector[1], -s * vector[0] + c * vector[1], vector[2])


@dataclass(frozen=True)
class TrueMotion:
    displacement: Vector  # m, start frame, first to last sample
    path_length: float  # m, over the 60 Hz samples
    peak_height: float  # m, highest point above the start


def true_motion(rows: list[Row]) -> TrueMotion:
    heading = start_frame_heading(rows[0].orientation)
    positions = [to_start_frame(row.position, heading) for row in rows]
    return TrueMotion(
        displacement=positions[-1],
        path_length=sum(math.dist(a, b) for a, b in itertools.pairwise(positions)),
        peak_height=max(p[2] for p in positions),
    )


# -- the page ----------------------------------------------------------------------------------


def page_state(page: Page) -> dict[str, Any]:
    state: dict[str, Any] = page.evaluate("() => JSON.parse(JSON.stringify(window.__phonepose))")
    return state


def hold_until(sensors: VirtualSensors, row: Row, done: Any, timeout: float, what: str) -> None:
    """Keep one reading set (a rest) until done() holds; Chromium keeps firing events with it."""
    sensors.set(motion(row))
    wait_for(done, timeout, what)


def play(sensors: VirtualSensors, rows: list[Row]) -> float:
    """Sets each row at its own time on the wall clock (sample and hold); returns the largest
    lateness in s. A late step skips to the row that is due, so the motion keeps its pace."""
    began = time.monotonic()
    latest = 0.0
    index = 0
    while index < len(rows):
        now = time.monotonic() - began
        while index + 1 < len(rows) and rows[index + 1].t <= now:
            index += 1  # behind: the rows already due are skipped, the newest is set
        latest = max(latest, now - rows[index].t)
        sensors.set(motion(rows[index]))
        index += 1
        if index < len(rows):
            time.sleep(max(0.0, rows[index].t - (time.monotonic() - began)))
    return latest


@pytest.fixture
def phone_context(browser: Browser) -> Iterator[BrowserContext]:
    fresh = browser.new_context(viewport={"width": 360, "height": 640}, device_scale_factor=1)
    yield fresh
    fresh.close()


def test_recorded_move_between_rests_matches_motion_capture(
    server: Server, phone_context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    rows = read_excerpt(EXCERPT)
    truth = true_motion(rows)
    page = phone_context.new_page()
    console_errors.watch(page, "phone")
    sensors = VirtualSensors(phone_context, page, DRIVEN_SENSORS)
    sensors.enable(motion(rows[0]))
    page.goto(f"{server.url}/phone/")
    page.get_by_test_id("trial-name").fill("BROAD 14 excerpt")
    page.get_by_test_id("trial-start").click()
    hold_until(
        sensors, rows[0], lambda: page_state(page)["samplesAcked"] > 0, ACK_TIMEOUT, "first acks"
    )
    lateness = play(sensors, rows)

    def all_acked() -> bool:
        s = page_state(page)
        return not s["recording"] and s["samplesAcked"] == s["samplesSent"] and s["backlog"] == 0

    page.get_by_test_id("trial-stop").click()
    hold_until(sensors, rows[-1], all_acked, STOP_TIMEOUT, "every sample acknowledged")
    wait_for(lambda: page_state(page)["lastResult"] is not None, STOP_TIMEOUT, "the result")
    state = page_state(page)
    result = state["lastResult"]
    run = server.api(f"/api/trials/{state['trialId']}/runs/{result['tracker']}")
    d = result["displacement_m"]
    positions = run["trajectory"]["p"]
    farthest = max(math.dist(p, positions[0]) for p in positions)
    true_farthest = max(
        math.dist(to_start_frame(r.position, start_frame_heading(rows[0].orientation)), (0, 0, 0))
        for r in rows
    )
    error = math.dist(d, truth.displacement)
    segments = run["segments"]
    assert segments, "no move between two rests"
    move = max(segments, key=lambda s: s["end_s"] - s["start_s"])  # the one that spans the move
    sigma = math.hypot(*move["displacement_sigma_m"])
    print(
        f"recording: tracker {result['tracker']}, rate {state['rateHz']:.1f} Hz, "
        f"{state['samplesSent']} samples, playback late by {lateness * 1000:.0f} ms at most\n"
        f"  displacement {[round(v, 3) for v in d]} m (truth "
        f"{[round(v, 3) for v in truth.displacement]} m): error {error:.3f} m, move 1σ "
        f"{sigma:.3f} m, {len(segments)} segments, unresolved: {move.get('unresolved')}\n"
        f"  farthest from the start {farthest:.3f} m (truth {true_farthest:.3f} m); path "
        f"{result['distance_m']:.3f} m (truth {truth.path_length:.3f} m)"
    )
    assert error <= math.dist(truth.displacement, (0, 0, 0)) + ENDPOINT_SLACK_M
    assert all(math.isfinite(v) and v > 0 for s in segments for v in s["displacement_sigma_m"]), (
        "every σ finite and positive"
    )
    move_error = math.dist(move["displacement_m"], truth.displacement)
    assert move_error <= SIGMAS * sigma, "the move's error is within its stated uncertainty"
    assert farthest <= true_farthest + REACH_M
    shown = page.get_by_test_id("trial-result")
    expect(shown).to_be_visible()
    expect(shown.locator('[data-field="displacement"]')).to_contain_text(f"z {d[2]:+.3f}")
    save_screenshot(page, "phone-recording-result.png")
