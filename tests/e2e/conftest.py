"""Fixtures of the browser tests: the real ``phonepose serve`` (one per session, loopback only),
headless Chromium (one per session), a fresh context per test, and console-error collection.

Set ``PHONEPOSE_E2E_TRACKER=seed`` to run the tests against another default tracker.
"""

from __future__ import annotations

import os
from collections.abc import Iterator

import pytest
from playwright.sync_api import Browser, BrowserContext, ViewportSize, sync_playwright

from .support import CHROMIUM, CHROMIUM_ARGS, ConsoleErrors, Server, running_server

VIEWPORT: ViewportSize = {"width": 1100, "height": 700}  # px


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    tracker = os.environ.get("PHONEPOSE_E2E_TRACKER") or None
    with running_server(tmp_path_factory.mktemp("server"), tracker=tracker) as started:
        yield started


@pytest.fixture(scope="session")
def browser() -> Iterator[Browser]:
    with sync_playwright() as playwright:
        launched = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield launched
        launched.close()


@pytest.fixture
def context(browser: Browser) -> Iterator[BrowserContext]:
    fresh = browser.new_context(viewport=VIEWPORT)
    yield fresh
    fresh.close()


@pytest.fixture
def console_errors() -> Iterator[ConsoleErrors]:
    """Watch pages with ``console_errors.watch(page, name)``; the test fails on any error."""
    collected = ConsoleErrors()
    yield collected
    assert collected.unexpected() == [], "the pages logged errors"
