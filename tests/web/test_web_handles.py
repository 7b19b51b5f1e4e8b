"""Every view lets you grab every visible handle, and the handles you do not use stay
out of the way (issue 26).

In a real Chromium (software WebGL) with real mouse input: in the anatomy scene's
*Endoscope* view with Active handle "all", a drag on each instrument's target gizmo
moves that target (the endoscope holder's own gizmo sat on the lens, in front of the
camera, and caught every click), and an orbit drag on empty canvas turns the camera.
Timeouts are bail-outs.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from app.web.panel_common import rotation_of_wxyz
from app.web.scene_targets import TARGET_GIZMO_SCALE_M
from tests.support import poll as poll_until
from tests.support import running_app
from tests.web.test_web_browser import TIMEOUT_MS, require_chromium
from tests.web.test_web_first_minute import arrow_point, browser_page, browser_view, drag, pixel

BAIL_OUT_S = 90.0
MOVED_M = 2e-3
"""A target moved when it is this far from where it was [m]."""


def _tab(page: Any, name: str) -> None:
    page.locator('[role="tab"]', has_text=name).first.click(force=True, timeout=TIMEOUT_MS)


def _endoscope_view(page: Any, app: Any) -> None:
    """Press View > Endoscope and wait until the page's camera is at the lens."""
    from app.scenario.viewing import endoscope_camera

    _tab(page, "View")
    page.get_by_role("button", name="Endoscope").click(timeout=TIMEOUT_MS)
    T, _ = endoscope_camera(app.loop.snapshot.scene, app.loop.snapshot)
    assert poll_until(lambda: np.allclose(browser_view(app)[0].position_m, T.translation,
                                          atol=1e-3), BAIL_OUT_S), "no endoscope view"
    _tab(page, "Control")
    time.sleep(2.0)  # a few software-drawn frames


@pytest.mark.browser
def test_endoscope_view_with_all_handles_lets_each_target_be_dragged() -> None:
    require_chromium()
    with running_app("anatomy") as app, browser_page(app) as page:
        loop = app.loop
        assert loop is not None
        names = [a.name for a in loop.snapshot.scene.arms]
        _endoscope_view(page, app)
        page.screenshot(path="/tmp/hqp_anatomy_endoscope.png")
        for arm in ("left", "right"):
            i = names.index(arm)
            p0 = loop.snapshot.arms[i].T_world_target.translation.copy()
            # The gizmo as drawn (the Endoscope view puts it in the camera's frame), and
            # its arrow most across the view (a drag along it moves the target).
            R = rotation_of_wxyz(app.view._valid[f"/{arm}/target"][1])
            view, _, _ = browser_view(app)
            sight = view.look_at_m - view.position_m
            sight /= np.linalg.norm(sight)
            axis = int(np.argmin([abs(float(R[:, k] @ sight)) for k in range(3)]))
            start = pixel(page, app, arrow_point(p0, R, axis, TARGET_GIZMO_SCALE_M))
            tip = pixel(page, app, p0 + TARGET_GIZMO_SCALE_M * R[:, axis])
            centre = pixel(page, app, p0)
            d = np.array(tip) - np.array(centre)
            d = 40.0 * d / max(float(np.linalg.norm(d)), 1e-9)
            drag(page, start, (float(d[0]), float(d[1])))
            assert poll_until(lambda i=i, p0=p0: float(np.linalg.norm(
                loop.snapshot.arms[i].T_world_target.translation - p0)) > MOVED_M, 10.0), \
                f"the {arm} target did not move in the endoscope view (drag at {start})"
        # An orbit drag on the canvas away from the targets turns the camera.
        before = browser_view(app)[0].position_m.copy()
        box = page.locator("canvas").first.bounding_box()
        drag(page, (box["x"] + 0.15 * box["width"], box["y"] + 0.8 * box["height"]), (60.0, 0.0))
        assert poll_until(lambda: float(np.linalg.norm(browser_view(app)[0].position_m - before))
                          > 1e-3, 10.0), "the orbit drag did not move the camera"
        page.screenshot(path="/tmp/hqp_anatomy_endoscope_after.png")
