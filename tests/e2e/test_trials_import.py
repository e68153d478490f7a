"""The trials page's import: an app's export dropped on the page becomes a trial and the page
says what it found (app, device, sensors, length); a pair of phyphox exports dropped together
imports as one; an export without gravity is refused with the server's sentence."""

from __future__ import annotations

import base64
import sys
from pathlib import Path

import pytest
from playwright.sync_api import BrowserContext, Page, expect

from .support import ConsoleErrors, Server, get_json, save_screenshot

# The exports are written by the server tests' fixture module, from the simulator.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "server"))
from exports import (
    phyphox_raw_acceleration,
    phyphox_raw_rotation,
    sensor_logger,
    source,
)

pytestmark = pytest.mark.browser

IMPORT_TIMEOUT_MS = 30_000  # ms, the import of a small export on 2 shared cores


def _drop(page: Page, files: dict[str, bytes]) -> None:
    """Drop files on the drop zone as a user's drag from the desktop would."""
    encoded = {name: base64.b64encode(data).decode("ascii") for name, data in files.items()}
    transfer = page.evaluate_handle(
        """(files) => {
            const transfer = new DataTransfer();
            for (const [name, text] of Object.entries(files)) {
                const bytes = Uint8Array.from(atob(text), (c) => c.charCodeAt(0));
                transfer.items.add(new File([bytes], name, { type: "application/zip" }));
            }
            return transfer;
        }""",
        encoded,
    )
    zone = page.get_by_test_id("import-drop")
    zone.dispatch_event("dragenter", {"dataTransfer": transfer})
    zone.dispatch_event("drop", {"dataTransfer": transfer})


def _result(page: Page, state: str) -> str:
    result = page.get_by_test_id("import-result")
    expect(result).to_have_attribute("data-state", state, timeout=IMPORT_TIMEOUT_MS)
    return result.inner_text()


def test_dropping_exports_imports_them_and_says_what_was_found(
    server: Server, context: BrowserContext, console_errors: ConsoleErrors
) -> None:
    poses = source("four-pose", seed=12)
    page = context.new_page()
    console_errors.watch(page, "trials")
    console_errors.allowed.append(lambda text: "status of 422" in text)  # the refusal below
    page.goto(server.url + "/trials/")

    _drop(page, {"2026-01-01_00-00-00.zip": sensor_logger(poses, platform="ios")})
    text = _result(page, "done")
    assert "Sensor Logger 1.40.1 on iPhone 13" in text, text
    assert "accelerometer, gyroscope, orientation" in text and "20.5 s" in text, text
    link = page.get_by_test_id("import-link")
    expect(link).to_have_text("2026-01-01_00-00-00")
    trial_id = (link.get_attribute("href") or "").split("id=")[-1]
    meta = get_json(f"{server.url}/api/trials/{trial_id}")
    assert meta["source"]["format"] == "sensor-logger" and meta["label"] == "iPhone 13"
    expect(page.locator(f'[data-trial-id="{trial_id}"]')).to_have_count(1)  # listed at once
    save_screenshot(page, "trials-import.png")

    # phyphox: one sensor per built-in experiment, both dropped together.
    _drop(
        page,
        {
            "Acceleration with g 2026-01-01 00-00-00.zip": phyphox_raw_acceleration(poses),
            "Gyroscope 2026-01-01 00-00-00.zip": phyphox_raw_rotation(poses),
        },
    )
    text = _result(page, "done")
    assert "phyphox 1.1.11 (1011101) on google Pixel 7: accelerometer, gyroscope" in text, text

    _drop(page, {"no-gravity.zip": sensor_logger(poses, total=False, gravity=False)})
    text = _result(page, "refused")
    assert "Accelerometer.csv alone has no gravity" in text, text
