"""The endoscope's picture in the canvas' corner (issue 26), in a real Chromium.

Off until the View tab's switch is clicked with the mouse; then, in anatomy (an arm
holds the endoscope), the page shows a live picture in its lower-left corner, over the
canvas, while the user orbits the room view with the mouse: the picture keeps coming
and the page shows it.  Timeouts are bail-outs.
"""

from __future__ import annotations

import base64
import io
import time
from typing import Any

import numpy as np
import pytest

from tests.support import poll as poll_until
from tests.support import running_app
from tests.web.test_web_browser import TIMEOUT_MS, require_chromium
from tests.web.test_web_first_minute import browser_page, drag
from tests.web.test_web_handles import _tab

BAIL_OUT_S = 90.0

PIP_JS = """() => {
  const e = document.getElementById("hqp-pip");
  if (!e) { return null; }
  const img = e.querySelector("img"), r = e.getBoundingClientRect();
  return {state: e.getAttribute("data-state"), x: r.x, y: r.y, width: r.width,
          height: r.height, src: img ? img.getAttribute("src") : "",
          loaded: !!(img && img.complete && img.naturalWidth > 0)};
}"""


def _pip(page: Any) -> dict[str, Any] | None:
    return page.evaluate(PIP_JS)


def _image(src: str) -> np.ndarray:
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(base64.b64decode(src.split(",", 1)[1]))).convert("RGB"))


@pytest.mark.browser
def test_anatomy_shows_the_endoscope_picture_in_a_corner_while_orbiting() -> None:
    require_chromium()
    with running_app("anatomy") as app, browser_page(app) as page:
        assert (_pip(page) or {}).get("state") in (None, "off"), _pip(page)
        _tab(page, "View")
        page.get_by_text("Endoscope picture", exact=True).first.click(timeout=TIMEOUT_MS)
        _tab(page, "Control")
        assert poll_until(lambda: (_pip(page) or {}).get("state") == "on"
                          and bool((_pip(page) or {}).get("loaded")), BAIL_OUT_S), _pip(page)
        p = _pip(page)
        assert p is not None
        canvas = page.locator("canvas").first.bounding_box()
        assert canvas is not None
        # In the canvas' lower-left corner, whole, over the canvas.
        assert canvas["x"] <= p["x"] < canvas["x"] + 0.3 * canvas["width"], (p, canvas)
        assert p["y"] + p["height"] <= canvas["y"] + canvas["height"] + 1, (p, canvas)
        assert p["y"] > canvas["y"] + 0.5 * canvas["height"], (p, canvas)
        assert p["width"] >= 150 and p["height"] >= 100, p
        img = _image(p["src"])
        assert img.std() > 10.0, "the picture is blank"
        # Orbit the room view with the mouse: a new picture comes after the orbit, and
        # the page shows it in its corner.
        cid = next(iter(app.server.get_clients()))  # type: ignore[union-attr]
        assert app.pip is not None
        before = app.pip.frames.get(cid, 0)
        drag(page, (canvas["x"] + 0.6 * canvas["width"], canvas["y"] + 0.3 * canvas["height"]),
             (120.0, 30.0))
        assert poll_until(lambda: app.pip.frames.get(cid, 0) >= before + 1, BAIL_OUT_S)  # type: ignore[union-attr]
        time.sleep(1.0)
        page.screenshot(path="/tmp/hqp_pip_anatomy.png")
        from PIL import Image

        shot = np.asarray(Image.open("/tmp/hqp_pip_anatomy.png").convert("RGB"))
        p = _pip(page)
        assert p is not None
        x0, y0 = int(p["x"]) + 4, int(p["y"]) + 22
        corner = shot[y0:y0 + 100, x0:x0 + 150].astype(float)
        pic = _image(p["src"])[:100, :150].astype(float)
        assert np.abs(corner - pic).mean() < 40.0, "the page does not show the picture"


@pytest.mark.browser
def test_teleop_picture_too_once_switched_on_in_the_view_tab() -> None:
    require_chromium()
    with running_app("teleop") as app, browser_page(app) as page:
        time.sleep(2.0)
        assert (_pip(page) or {}).get("state") in (None, "off"), _pip(page)
        _tab(page, "View")
        page.get_by_text("Endoscope picture", exact=True).first.click(timeout=TIMEOUT_MS)
        assert poll_until(lambda: (_pip(page) or {}).get("state") == "on"
                          and bool((_pip(page) or {}).get("loaded")), BAIL_OUT_S), _pip(page)
        page.screenshot(path="/tmp/hqp_pip_teleop.png")
        assert _image(str((_pip(page) or {})["src"])).std() > 10.0
