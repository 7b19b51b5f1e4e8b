"""A real browser (Debian's chromium, driven by Playwright) loads the live app.

Without ``/usr/bin/chromium`` the test skips, except in CI (``CI=true``) where
it fails: CI must install chromium (``apt-get install -y chromium``).
"""

from __future__ import annotations

import io
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from app.web import LiveApp
from tests.support import running_app

CHROMIUM = Path("/usr/bin/chromium")
TIMEOUT_MS = 90_000  # bail-out for a software-rendered first frame on a busy machine

pytestmark = pytest.mark.browser


def require_chromium() -> None:
    if CHROMIUM.exists():
        return
    reason = f"Debian chromium not found at {CHROMIUM} (apt-get install -y chromium)"
    if os.environ.get("CI") == "true":
        pytest.fail(reason + "; CI must provide it")
    pytest.skip(reason)


@pytest.fixture
def live_app() -> Iterator[LiveApp]:
    with running_app() as app:
        yield app


def test_page_shows_canvas_and_panel(live_app: LiveApp) -> None:
    require_chromium()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=str(CHROMIUM), headless=True,
            args=["--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                  "--enable-unsafe-swiftshader", "--disable-dev-shm-usage"])
        try:
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            errors: list[str] = []
            page.on("pageerror", lambda exc: errors.append(str(exc)))
            page.goto(live_app.url, timeout=TIMEOUT_MS)
            canvas = page.locator("canvas").first
            canvas.wait_for(state="visible", timeout=TIMEOUT_MS)
            box = canvas.bounding_box()
            assert box is not None and box["width"] > 300 and box["height"] > 300
            for text in ("HQP surgical teleoperation", "Control loop", "Manipulability",
                         "Collision avoidance", "left grasp [rad]"):
                page.get_by_text(text).first.wait_for(timeout=TIMEOUT_MS)
            page.locator("#hqp-status").wait_for(timeout=TIMEOUT_MS)
            assert live_app.publisher is not None
            deadline = time.monotonic() + TIMEOUT_MS / 1000
            while live_app.publisher.stats().clients < 1 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert live_app.publisher.stats().clients >= 1
            # Something was drawn: the canvas is not one flat colour.
            from PIL import Image

            png = page.screenshot(clip=box, timeout=TIMEOUT_MS, animations="allow")
            shot = Image.open(io.BytesIO(png)).convert("L")
            assert float(np.asarray(shot, float).std()) > 5.0
            assert errors == []
        finally:
            browser.close()
