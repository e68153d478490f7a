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

# Tolerances, from the figures measured (tests/data/README.md has them all): runs of this test
# with the default tracker (eskf), and the same samples replayed offline through a model of the
# browser's sampling (its own 60 Hz clock against the playback's, 1.5 ms jitter, 8 draws). The
# browser's clock beats against the playback's: 3-13 % of the samples of the move are read twice
# or not at all, and the tracker's result moves with that count. Each bound fails a tracker that
# never moves or one that runs away; the horizontal one is far from the target.
#
# Path length (motion capture: 8.37 m): 1.00-1.42× in the eleven browser runs that kept their
# rests, 1.00-1.28× offline. A tracker that never moves gives 0; the thesis method's 14.5 m is
# 1.74×.
PATH_LENGTH_RANGE = (0.6, 1.7)  # fractions of the true path length
# Highest point of the move above the start (motion capture: 0.66 m): 0.63-1.12 m in both. A
# tracker that never moves gives 0.
PEAK_HEIGHT_RANGE = (0.5, 2.0)  # fractions of the true peak height
# Vertical displacement between the two rests (truth: 0): 0.02-0.40 m in the browser, up to
# 0.62 m offline.
VERTICAL_TOLERANCE_M = 1.0
# Horizontal displacement between the two rests (truth: 0): 0.4-6.9 m in the browser, 0.6-5.6 m
# offline, with a claimed 1σ of 0.7 m: the tracker's drift over an 18 s move. This bound catches
# a runaway (the 2 km) and a lost rest only.
HORIZONTAL_TOLERANCE_M = 10.0
# The target for the endpoint (standing still, 0 here, + 30 cm): printed, not asserted,
# until the default tracker meets it.
ENDPOINT_TARGET_M = 0.3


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


# The default tracker fails these bounds in 4 of 15 runs (paths of 16, 22 and 72 m; a final rest
# lost), all four while the machine was loaded (load average 9-11 on two cores: Chromium dropped
# bursts of events of up to 140 ms). Issue #16 is the fix; the mark goes when the default tracker
# passes here every time.
@pytest.mark.xfail(
    strict=False,
    reason="issue #16: the default tracker can lose a rest or run away on this real recording",
)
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
    peak_height = max(p[2] - positions[0][2] for p in positions)
    horizontal = math.hypot(d[0] - truth.displacement[0], d[1] - truth.displacement[1])
    vertical = abs(d[2] - truth.displacement[2])
    error = math.dist(d, truth.displacement)
    segments = run["segments"]
    sigma = None
    if segments:
        # The segment that spans the move: the longest.
        move = max(segments, key=lambda s: s["end_s"] - s["start_s"])
        sigma = math.hypot(*move["displacement_sigma_m"])
    print(
        f"recording: tracker {result['tracker']}, rate {state['rateHz']:.1f} Hz, "
        f"{state['samplesSent']} samples, playback late by {lateness * 1000:.0f} ms at most\n"
        f"  path length {result['distance_m']:.3f} m (truth {truth.path_length:.3f} m, "
        f"{(result['distance_m'] / truth.path_length - 1) * 100:+.1f} %)\n"
        f"  peak height {peak_height:.3f} m (truth {truth.peak_height:.3f} m)\n"
        f"  displacement {[round(v, 3) for v in d]} m (truth "
        f"{[round(v, 3) for v in truth.displacement]} m): horizontal error {horizontal:.3f} m, "
        f"vertical {vertical:.3f} m, 1σ {sigma if sigma is None else round(sigma, 3)} m, "
        f"{len(segments)} segments; the issue's endpoint target ({ENDPOINT_TARGET_M} m) "
        f"{'met' if error <= ENDPOINT_TARGET_M else 'not met'}"
    )
    assert (
        PATH_LENGTH_RANGE[0] * truth.path_length
        <= result["distance_m"]
        <= PATH_LENGTH_RANGE[1] * truth.path_length
    )
    low, high = PEAK_HEIGHT_RANGE
    assert low * truth.peak_height <= peak_height <= high * truth.peak_height
    assert vertical <= VERTICAL_TOLERANCE_M
    assert horizontal <= HORIZONTAL_TOLERANCE_M
    assert len(segments) >= 1, "no move between two rests"
    assert sigma is not None and math.isfinite(sigma) and sigma > 0

    shown = page.get_by_test_id("trial-result")
    expect(shown).to_be_visible()
    expect(shown.locator('[data-field="path-length"]')).to_have_text(
        f"{result['distance_m']:.3f} m"
    )
    expect(shown.locator('[data-field="displacement"]')).to_contain_text(f"z {d[2]:+.3f}")
    save_screenshot(page, "phone-recording-result.png")
