"""The Tools tab's typed target: the fields follow the target whoever moved it, and
typing one field moves the target in that field only.

A target dragged away with the gizmo while the fields still showed the old target
used to jump back there when one field was typed (y = 5 sent the tool ~20 mm).
Here the gizmo is dragged with a real mouse in Debian's Chromium, the fields are
read from the page and one is typed with the keyboard; the protocol test does the
same over the wire, with a second page's drag and a scripted field edit.
Timeouts are bail-outs.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from app.web.scene_targets import TARGET_GIZMO_SCALE_M
from tests.support import connect_client, running_app
from tests.support import poll as poll_until
from tests.web.test_web_browser import require_chromium
from tests.web.test_web_first_minute import arrow_point, browser_page, drag, pixel

BAIL_OUT_S = 90.0
FIELD_MM = 0.01
"""The position fields' resolution [mm]."""


def _fields(page: Any, label: str) -> Any:
    return page.locator(f"xpath=//label[text()='{label}']"
                        f"/ancestor::div[count(.//input)=3][1]").locator("input")


def _values(page: Any, label: str) -> np.ndarray:
    inputs = _fields(page, label)
    return np.array([float(inputs.nth(k).input_value()) for k in range(3)])


def _angle_deg(R0: np.ndarray, R1: np.ndarray) -> float:
    return float(np.degrees(np.linalg.norm(pin.log3(R0.T @ R1))))


@pytest.mark.browser
def test_dragged_target_shows_in_the_fields_and_typing_y_moves_only_y() -> None:
    require_chromium()
    with running_app("teleop") as app, browser_page(app) as page:
        loop = app.loop
        assert loop is not None
        page.get_by_role("tab", name="Tools").click()
        _fields(page, "Position [mm]").first.wait_for(timeout=BAIL_OUT_S * 1e3)
        T0 = loop.snapshot.arms[0].T_world_target
        assert np.allclose(_values(page, "Position [mm]"), T0.translation * 1e3, atol=FIELD_MM)
        # Drag the left target's x arrow with the mouse.
        start = pixel(page, app, arrow_point(T0.translation, T0.rotation, 0,
                                             TARGET_GIZMO_SCALE_M))
        drag(page, start, (-60.0, 0.0))
        assert poll_until(lambda: np.linalg.norm(loop.snapshot.arms[0].T_world_target
                                                 .translation - T0.translation) > 3e-3,
                          BAIL_OUT_S), "the drag did not move the left target"
        time.sleep(0.5)  # the drag's last updates
        T1 = loop.snapshot.arms[0].T_world_target
        # The fields follow the dragged target (they kept the old one before).
        assert poll_until(lambda: np.allclose(_values(page, "Position [mm]"),
                                              T1.translation * 1e3, atol=FIELD_MM + 1e-9),
                          BAIL_OUT_S), (_values(page, "Position [mm]"), T1.translation * 1e3)
        page.screenshot(path="/tmp/hqp_target_fields.png")
        # Type y = 5 mm and press Enter: only y changes.
        y = _fields(page, "Position [mm]").nth(1)
        y.click()
        y.press("Control+a")
        y.type("5", delay=60)
        y.press("Enter")
        assert poll_until(lambda: abs(loop.snapshot.arms[0].T_world_target.translation[1]
                                      - 5e-3) < 1e-6, BAIL_OUT_S), \
            loop.snapshot.arms[0].T_world_target.translation
        T2 = loop.snapshot.arms[0].T_world_target
        assert abs(T2.translation[0] - T1.translation[0]) < 1e-6, (T1.translation, T2.translation)
        assert abs(T2.translation[2] - T1.translation[2]) < 1e-6, (T1.translation, T2.translation)
        assert _angle_deg(T1.rotation, T2.rotation) < 1e-6
        # ... and the tip goes there, the other tool's target unmoved.
        assert poll_until(lambda: np.linalg.norm(loop.snapshot.arms[0].T_world_tip.translation
                                                 - T2.translation) < 1e-3, BAIL_OUT_S)


def test_a_stale_vector_never_moves_the_fields_that_were_not_typed() -> None:
    """Over the wire: page B drags the left target; page A's fields (and B's) show the
    dragged target; B, the tool's holder, types only yaw, then only y, from what
    its fields show.  Each time only the typed components change."""
    with running_app("teleop") as app:
        loop = app.loop
        assert loop is not None
        a = connect_client(app, ["/left/target"], BAIL_OUT_S)
        b = connect_client(app, ["/left/target"], BAIL_OUT_S)
        try:
            T0 = loop.snapshot.arms[0].T_world_target
            p1 = T0.translation + np.array([0.006, 0.0, 0.004])
            wxyz = pin.Quaternion(T0.rotation).coeffs()[[3, 0, 1, 2]]
            b.drag("/left/target", p1, wxyz, steps=5)
            assert poll_until(lambda: np.linalg.norm(loop.snapshot.arms[0].T_world_target
                                                     .translation - p1) < 1e-6, BAIL_OUT_S)

            def shown(c: Any, label: str) -> np.ndarray:
                # The vector fields' creation props merged with their updates (an entry
                # of a component removed meanwhile may carry no value: skipped).
                with c._lock:
                    msgs = [m for m in c.gui.values()
                            if m.get("props", {}).get("label") == label
                            and "value" in m["props"]]
                return np.array(msgs[-1]["props"]["value"], float)

            # A's fields follow B's drag.
            assert a.wait_for(lambda c: np.allclose(shown(c, "Position [mm]"), p1 * 1e3,
                                                    atol=FIELD_MM), BAIL_OUT_S), \
                shown(a, "Position [mm]")
            assert b.wait_for(lambda c: np.allclose(shown(c, "Position [mm]"), p1 * 1e3,
                                                    atol=FIELD_MM), BAIL_OUT_S)
            # B types yaw only (from what its fields show).
            rpy = shown(b, "Rotation rpy [deg]")
            rpy[2] += 10.0
            b.set_gui("Rotation rpy [deg]", tuple(float(v) for v in rpy))
            b.submit_form_of("Rotation rpy [deg]")
            assert poll_until(lambda: _angle_deg(T0.rotation,
                                                 loop.snapshot.arms[0].T_world_target.rotation)
                              > 5.0, BAIL_OUT_S)
            T2 = loop.snapshot.arms[0].T_world_target
            assert np.linalg.norm(T2.translation - p1) < 1e-9
            assert _angle_deg(T0.rotation, T2.rotation) == pytest.approx(10.0, abs=0.2)
            # B types y only.
            pos = shown(b, "Position [mm]")
            pos[1] = 5.0
            b.set_gui("Position [mm]", tuple(float(v) for v in pos))
            b.submit_form_of("Position [mm]")
            assert poll_until(lambda: abs(loop.snapshot.arms[0].T_world_target.translation[1]
                                          - 5e-3) < 1e-9, BAIL_OUT_S)
            T3 = loop.snapshot.arms[0].T_world_target
            assert np.allclose(T3.translation[[0, 2]], p1[[0, 2]], atol=1e-9)
            assert _angle_deg(T2.rotation, T3.rotation) < 1e-6
        finally:
            a.close()
            b.close()
