"""Tools follow connections, not viser's page handshake: a raw client that never
sent a camera message (so viser never registered it) frees the tool it took when
its websocket closes; pages that never answer the server's questions hold no
worker thread, so a later page's drag still lands at once.

The bounds below are the behaviour asked for (a tool freed within about half a
second, a drag landing within a second) with room for a loaded machine; the
measured times are printed.
"""

from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest

from app.devtools.wire_client import WireClient
from tests.support import connect_client, poll, running_app
from tests.web.test_access import NAMES

BAIL_OUT_S = 60.0
FREED_WITHIN_S = 1.5
"""The requirement is 0.5 s; the margin is for a loaded machine."""
DRAG_WITHIN_S = 2.0
"""The requirement is 1 s; the margin is for a loaded machine."""


def _drag(client: WireClient, arm: str, offset: np.ndarray) -> np.ndarray:
    name = f"/{arm}/target"
    p = client.positions[name].copy()
    wxyz = client.orientations.get(name, np.array([1.0, 0.0, 0.0, 0.0]))
    client.drag(name, p + offset, wxyz, steps=3)
    return p + offset


def test_a_raw_client_frees_its_tool_when_its_connection_closes() -> None:
    with running_app() as app:
        raw = WireClient(app.url).connect(handshake=False)
        try:
            assert raw.wait_for(lambda c: "/left/target" in c.positions, BAIL_OUT_S)
            assert app.server is not None and app.server.get_clients() == {}
            _drag(raw, "left", np.array([0.0, 0.004, 0.0]))
            assert poll(lambda: app.roles.holders()[0] is not None, BAIL_OUT_S), \
                "the raw client's drag took no tool"
        finally:
            raw.close()
        t0 = time.monotonic()
        assert poll(lambda: app.roles.holders()[0] is None, FREED_WITHIN_S), \
            "the departed raw client still holds the left tool"
        print(f"tool freed {1e3 * (time.monotonic() - t0):.0f} ms after the close")
        # A page's drag of that tool now lands at once (not after the 10 s idle time).
        page = connect_client(app, NAMES, BAIL_OUT_S)
        try:
            loop = app.loop
            assert loop is not None
            goal = _drag(page, "left", np.array([0.0, -0.004, 0.0]))
            t1 = time.monotonic()
            assert poll(lambda: np.linalg.norm(loop.snapshot.arms[0].T_world_target.translation
                                               - goal) < 1e-6, DRAG_WITHIN_S)
            print(f"the next page's drag landed after {1e3 * (time.monotonic() - t1):.0f} ms")
        finally:
            page.close()


@pytest.mark.slow
def test_thirty_pages_that_never_answer_leave_the_next_drag_unblocked() -> None:
    """30 clients send their camera (viser registers them; the view asks each for its
    stored camera and renderer, which they never answer); a browser-like client's
    drag then lands within a second."""
    with running_app() as app:
        silent = [WireClient(app.url).connect() for _ in range(30)]
        try:
            assert app.server is not None
            assert poll(lambda: len(app.server.get_clients()) >= 30, BAIL_OUT_S)  # type: ignore[union-attr]
            page = connect_client(app, NAMES, BAIL_OUT_S)
            try:
                loop = app.loop
                assert loop is not None
                T = page.world_pose("/left/target")
                q = pin.Quaternion(T.rotation)
                goal = T.translation + np.array([0.0, 0.004, 0.0])
                t0 = time.monotonic()
                page.drag("/left/target", goal, np.array([q.w, q.x, q.y, q.z]), steps=3)
                assert poll(lambda: np.linalg.norm(
                    loop.snapshot.arms[0].T_world_target.translation - goal) < 1e-6,
                    DRAG_WITHIN_S), "the drag did not land"
                print(f"drag landed after {1e3 * (time.monotonic() - t0):.0f} ms "
                      f"with 30 silent pages")
            finally:
                page.close()
        finally:
            for c in silent:
                c.close()


def _own_line(client: WireClient) -> str:
    import re

    for m in client.gui_values():
        props = m.get("props", {})
        text = str(props.get("_markdown", props.get("content", "")))
        if re.search(r"You are \*\*client \d+\*\*", text):
            return text
    return ""


def test_the_own_line_follows_what_the_client_holds() -> None:
    """'released left' gives way to 'you hold left' as soon as a drag takes the tool
    again (it stayed until the next button press)."""
    with running_app() as app:
        page = connect_client(app, NAMES, BAIL_OUT_S)
        try:
            assert page.wait_for(lambda c: "you hold no tool" in _own_line(c), BAIL_OUT_S), \
                _own_line(page)
            _drag(page, "left", np.array([0.0, 0.003, 0.0]))
            assert page.wait_for(lambda c: "you hold left" in _own_line(c), BAIL_OUT_S), \
                _own_line(page)
            page.set_gui("Release left", True)
            assert page.wait_for(lambda c: "released left" in _own_line(c), BAIL_OUT_S), \
                _own_line(page)
            _drag(page, "left", np.array([0.0, -0.003, 0.0]))
            assert page.wait_for(lambda c: "you hold left" in _own_line(c), BAIL_OUT_S), \
                _own_line(page)
        finally:
            page.close()


def test_a_refused_drag_says_who_holds_the_tool() -> None:
    with running_app() as app:
        a = connect_client(app, NAMES, BAIL_OUT_S)
        b = connect_client(app, NAMES, BAIL_OUT_S)
        try:
            _drag(a, "left", np.array([0.0, 0.003, 0.0]))
            assert a.wait_for(lambda c: "you hold left" in _own_line(c), BAIL_OUT_S)
            holder = app.roles.holders()[0]
            _drag(b, "left", np.array([0.0, -0.003, 0.0]))
            assert b.wait_for(lambda c: f"left is held by client {holder}" in _own_line(c),
                              BAIL_OUT_S), _own_line(b)
        finally:
            a.close()
            b.close()
