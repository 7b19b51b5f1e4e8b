"""The target gizmos' frame: world, camera or tool (issue 26), in a real Chromium.

With the mouse: the Tools tab's "Gizmo frame" set to world, a drag on an arrow of the
left target's gizmo moves the target along that world axis; the View tab's
Endoscope view makes it the camera frame (the dropdown says so) and a drag on an
arrow moves the target along the endoscope camera's axis; back in the tool frame a
drag moves it along the target's own axis.  The target's orientation stays as it was
under a translation drag in every frame.  Timeouts are bail-outs.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from app.scenario.viewing import endoscope_camera
from app.web.panel_common import rotation_of_wxyz
from app.web.scene_targets import TARGET_GIZMO_SCALE_M
from tests.support import poll as poll_until
from tests.support import running_app
from tests.web.test_web_browser import TIMEOUT_MS, require_chromium
from tests.web.test_web_first_minute import arrow_point, browser_page, browser_view, drag, pixel
from tests.web.test_web_handles import _endoscope_view, _tab

BAIL_OUT_S = 90.0
MOVED_M = 2e-3
ALIGNED = 0.95
"""|cos| between the target's motion and the axis dragged, at least."""


def _choose_frame(page: Any, frame: str) -> None:
    _tab(page, "Tools")
    page.get_by_label("Gizmo frame").first.click(timeout=TIMEOUT_MS)
    page.get_by_role("option", name=frame, exact=True).first.click(timeout=TIMEOUT_MS)
    _tab(page, "Control")


CLEAR_PX = 200.0
"""A grab point at least this far from another target's gizmo centre [px] (its rings
reach ~120 px from it in the default view)."""


def _drag_an_arrow(page: Any, app: Any, arm: int) -> tuple[np.ndarray, np.ndarray]:
    """Drag an arrow of ``arm``'s gizmo that lies across the view, 40 px along it; the
    axis (world) and the target's motion [m]."""
    loop = app.loop
    name = f"/{loop.snapshot.scene.arms[arm].name}/target"
    p0, wxyz = app.view._valid[name]
    R = rotation_of_wxyz(wxyz)
    # The page draws the gizmo so before it is grabbed (a software-drawn page is late).
    js = ("(n) => { const o = window.__viserMutable.nodeRefFromName[n]; if (!o) { return null; }"
          " const q = o.quaternion; return [q.w, q.x, q.y, q.z]; }")
    assert poll_until(lambda: (lambda q: q is not None and min(
        float(np.abs(np.array(q) - wxyz).max()), float(np.abs(np.array(q) + wxyz).max()))
        < 1e-4)(page.evaluate(js, name)), BAIL_OUT_S), "the page draws the gizmo elsewhere"
    page.wait_for_timeout(800)
    T0 = loop.snapshot.arms[arm].T_world_target
    view, _, _ = browser_view(app)
    sight = view.look_at_m - view.position_m
    sight /= np.linalg.norm(sight)
    # Of the arrows lying across the view, one whose grab point is clear of the other
    # targets' gizmos (an arrow can reach into another gizmo's rings, which then take
    # the click: a turn of the other target, no motion of this one).
    others = [np.array(pixel(page, app, app.view._valid[f"/{a.name}/target"][0]))
              for i, a in enumerate(loop.snapshot.scene.arms) if i != arm
              and f"/{a.name}/target" in app.view._valid]

    def clearance(j: int) -> float:
        grab = np.array(pixel(page, app, arrow_point(p0, R, j, TARGET_GIZMO_SCALE_M)))
        return min((float(np.linalg.norm(grab - o)) for o in others), default=np.inf)

    order = sorted(range(3), key=lambda j: abs(float(R[:, j] @ sight)))
    k = next((j for j in order if abs(float(R[:, j] @ sight)) < 0.8
              and clearance(j) > CLEAR_PX), order[0])
    start = pixel(page, app, arrow_point(p0, R, k, TARGET_GIZMO_SCALE_M))
    d = np.array(pixel(page, app, p0 + TARGET_GIZMO_SCALE_M * R[:, k])) - np.array(
        pixel(page, app, p0))
    d = 40.0 * d / max(float(np.linalg.norm(d)), 1e-9)
    page.screenshot(path=f"/tmp/hqp_gizmo_drag_{k}.png")
    drag(page, start, (float(d[0]), float(d[1])))
    assert poll_until(lambda: float(np.linalg.norm(
        loop.snapshot.arms[arm].T_world_target.translation - T0.translation)) > MOVED_M,
        15.0), f"the target did not move (drag at {start} along axis {k})"
    T1 = loop.snapshot.arms[arm].T_world_target
    assert np.allclose(T1.rotation, T0.rotation, atol=1e-6), "a translation drag turned it"
    return R[:, k], T1.translation - T0.translation


def _along(axis: np.ndarray, motion: np.ndarray) -> float:
    return abs(float(axis @ motion)) / float(np.linalg.norm(motion))


@pytest.mark.browser
def test_a_drag_moves_the_target_along_the_chosen_frames_axis() -> None:
    require_chromium()
    with running_app("teleop") as app, browser_page(app) as page:
        loop = app.loop
        assert loop is not None and app.view is not None
        # World frame: the gizmo is drawn with the world's axes, a drag moves along one.
        _choose_frame(page, "world")
        assert poll_until(lambda: app.view.gizmo_frame == "world", BAIL_OUT_S)  # type: ignore[union-attr]
        axis, motion = _drag_an_arrow(page, app, 0)
        assert np.allclose(np.abs(axis), np.round(np.abs(axis)), atol=1e-9), axis
        assert _along(axis, motion) > ALIGNED, (axis, motion)
        # The Endoscope view chooses the camera frame.
        _endoscope_view(page, app)
        assert poll_until(lambda: app.view.gizmo_frame == "camera", BAIL_OUT_S)  # type: ignore[union-attr]
        _tab(page, "Tools")
        assert page.get_by_label("Gizmo frame").first.input_value() == "camera"
        _tab(page, "Control")
        page.screenshot(path="/tmp/hqp_gizmo_camera_frame.png")
        T_cam, _ = endoscope_camera(loop.snapshot.scene, loop.snapshot)
        axis, motion = _drag_an_arrow(page, app, 0)
        assert min(float(np.linalg.norm(axis - s * T_cam.rotation[:, j]))
                   for j in range(3) for s in (1, -1)) < 1e-6, "not the camera's axes"
        assert _along(axis, motion) > ALIGNED, (axis, motion)
        # Tool frame: along the target's own axis.
        _choose_frame(page, "tool")
        assert poll_until(lambda: app.view.gizmo_frame == "tool", BAIL_OUT_S)  # type: ignore[union-attr]
        R_target = loop.snapshot.arms[0].T_world_target.rotation
        axis, motion = _drag_an_arrow(page, app, 0)
        assert min(float(np.linalg.norm(axis - R_target[:, j])) for j in range(3)) < 1e-6
        assert _along(axis, motion) > ALIGNED, (axis, motion)
