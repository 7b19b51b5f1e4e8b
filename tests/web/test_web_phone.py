"""The status line on a phone (390 x 844, touch): readable, and over no control.

viser opens the panel as a sheet over the lower part of a portrait page.  In a real
Chromium with a phone viewport: the status line's text is not cut (its lines fit its
box at a readable size), and when the sheet is scrolled with the wheel (its content
moves under the sticky status line) no control of the panel lies under the status
line: a click at any point of the status line lands on the status line or on
nothing of the panel's controls.  Timeouts are bail-outs.
"""

from __future__ import annotations

import time
from typing import Any

import pytest

from tests.support import poll as poll_until
from tests.support import running_app
from tests.web.test_web_browser import require_chromium
from tests.web.test_web_first_minute import browser_page

BAIL_OUT_S = 90.0
PHONE = (390, 844)
MIN_FONT_PX = 12.0
"""The smallest text a phone user reads without zooming [px]."""

STATUS_JS = """() => {
  const e = document.getElementById("hqp-status");
  if (!e) { return null; }
  const r = e.getBoundingClientRect(), cs = getComputedStyle(e);
  return {x: r.x, y: r.y, width: r.width, height: r.height,
          font: parseFloat(cs.fontSize), scroll: e.scrollHeight, client: e.clientHeight,
          text: e.textContent};
}"""
CONTROLS_UNDER_JS = """([x0, y0, x1, y1]) => {
  // Every point of the status line's box, 6 px apart: what a tap there hits.
  const hits = [];
  for (let x = x0 + 2; x < x1 - 1; x += 6) {
    for (let y = y0 + 2; y < y1 - 1; y += 6) {
      const e = document.elementFromPoint(x, y);
      if (!e || e.closest("#hqp-status")) { continue; }
      const c = e.closest("button, input, select, textarea, [role=tab], label");
      if (c) { hits.push([x, y, c.tagName + ":" + (c.textContent || "").slice(0, 20)]); }
    }
  }
  return hits;
}"""


def _status(page: Any) -> dict[str, Any]:
    box: dict[str, Any] | None = None

    def read() -> bool:
        nonlocal box
        box = page.evaluate(STATUS_JS)
        return box is not None and box["height"] > 0

    assert poll_until(read, BAIL_OUT_S), "no status line"
    assert box is not None
    return box


@pytest.mark.browser
def test_status_line_on_a_phone_is_readable_and_covers_no_control() -> None:
    require_chromium()
    with running_app("teleop") as app, browser_page(app, PHONE) as page:
        s = _status(page)
        page.screenshot(path="/tmp/hqp_phone_status.png")
        assert s["font"] >= MIN_FONT_PX, f"status text {s['font']} px"
        assert s["x"] >= 0 and s["x"] + s["width"] <= PHONE[0] + 1, s
        assert s["scroll"] <= s["client"] + 1, f"the status text is cut: {s}"
        # Scroll the sheet with the wheel over its controls, a turn at a time; the
        # status line stays in view and no control slides under it.
        tab = page.get_by_role("tab", name="Control").first.bounding_box()
        assert tab is not None
        page.mouse.move(tab["x"] + tab["width"] / 2, tab["y"] + tab["height"] + 60)
        for k in range(8):
            page.mouse.wheel(0, 120)
            time.sleep(0.3)
            s = _status(page)
            assert s["y"] >= 0 and s["y"] + s["height"] <= PHONE[1], f"turn {k}: {s}"
            hits = page.evaluate(CONTROLS_UNDER_JS, [s["x"], s["y"], s["x"] + s["width"],
                                                     s["y"] + s["height"]])
            assert not hits, f"turn {k}: controls under the status line: {hits[:5]}"
        page.screenshot(path="/tmp/hqp_phone_scrolled.png")
