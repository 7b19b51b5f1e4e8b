"""Who may move the robot: the policy (:mod:`app.web.access`) and the same rules over the wire.

Wire tests use the project's own protocol client against a real server: a raw
client that skips the panel must not get round the rules.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pinocchio as pin
import pytest

from app.devtools.wire_client import WireClient
from app.web import LiveApp
from app.web.access import (
    CODE_ATTEMPTS,
    CODE_WINDOW_S,
    OperatorRoles,
    access_code_for,
    is_loopback,
)
from tests.support import connect_client, poll, running_app

BAIL_OUT_S = 60.0
NAMES = ("/left/target", "/right/target", "/left/tool_tip", "/right/tool_tip")


class Clock:
    """A settable monotonic clock [s]."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


# ------------------------------------------------------------------ the policy
def test_first_mover_holds_until_idle_release_or_disconnect() -> None:
    clock = Clock()
    roles = OperatorRoles(["left", "right"], clock=clock, idle_timeout_s=10.0)
    assert roles.may_move_tool(0, 1)            # client 1 takes the free left tool
    assert not roles.may_move_tool(0, 2)        # client 2 is ignored ...
    assert roles.ignored == [1, 0]              # ... and counted
    assert roles.may_move_tool(1, 2)            # the free right tool is client 2's
    clock.t = 9.0
    assert roles.may_move_tool(0, 1)            # activity restarts the idle clock
    clock.t = 18.5
    assert not roles.may_move_tool(0, 2)        # 9.5 s idle: still held
    clock.t = 19.5
    assert roles.may_move_tool(0, 2)            # 10.5 s idle: free, client 2 takes it
    assert roles.holders() == [2, None]         # (right: idle since t = 0, free again)
    assert roles.may_move_tool(1, 2)
    roles.disconnect(2)
    assert roles.holders() == [None, None]
    assert roles.may_move_tool(1, 1)
    assert not roles.release(1, 2) and roles.release(1, 1)
    assert roles.holders() == [None, None]


def test_take_over_is_explicit_and_the_holder_is_told() -> None:
    roles = OperatorRoles(["left", "right"])
    assert roles.may_move_tool(0, 1)
    ok, _ = roles.take_over(0, 2)
    assert ok and roles.holders()[0] == 2
    assert "left taken over by client 2 from client 1" in roles.notices[-1]
    assert not roles.may_move_tool(0, 1)
    assert roles.take_over(5, 2) == (False, "no such tool in this scene")
    roles.reset(["left"])                       # a scenario switch frees every tool
    assert roles.holders() == [None]


def test_access_code_gates_everything_and_is_rate_limited() -> None:
    clock = Clock()
    roles = OperatorRoles(["left", "right"], access_code="123456", clock=clock)
    assert not roles.may_move_tool(0, 1) and not roles.may_move_shared(1)
    assert not roles.take_over(0, 1)[0]
    for _ in range(CODE_ATTEMPTS):
        ok, message = roles.enter_code(1, "000000")
        assert not ok and "wrong" in message
    ok, message = roles.enter_code(1, "123456")   # locked out, even with the right code
    assert not ok and "too many" in message
    assert roles.wrong_codes == CODE_ATTEMPTS
    clock.t = CODE_WINDOW_S + 1.0
    assert roles.enter_code(1, " 123456 ")[0]     # the window passed; whitespace ignored
    assert roles.may_move_tool(0, 1) and roles.may_move_shared(1)
    assert not roles.may_move_shared(2) and not roles.may_move_shared(None)
    roles.disconnect(1)
    assert not roles.authorized(1)                # a new connection enters it again


@pytest.mark.parametrize(("host", "loop"), [
    ("127.0.0.1", True), ("127.1.2.3", True), ("::1", True), ("localhost", True),
    ("0.0.0.0", False), ("::", False), ("example.org", False)])
def test_loopback_binds_need_no_code(host: str, loop: bool) -> None:
    assert is_loopback(host) is loop
    code = access_code_for(host, None)
    assert (code is None) is loop
    if code is not None:
        assert len(code.replace("-", "")) == 8  # tests/web/test_access_guessing.py: its alphabet
    assert access_code_for(host, "s3cret") == "s3cret"  # the environment wins


# ------------------------------------------------------------------ over the wire
@pytest.fixture
def app() -> Iterator[LiveApp]:
    with running_app() as live:
        yield live


def _tip(client: WireClient, arm: str) -> np.ndarray:
    return client.world_pose(f"/{arm}/tool_tip").translation.copy()


def _drag_and_settle(app: LiveApp, client: WireClient, arm: str, offset: np.ndarray,
                     watcher: WireClient, expect_move: bool = False) -> np.ndarray:
    """Drag ``arm``'s target by ``offset`` from ``client``; wait until the loop settles;
    return the tip position ``watcher`` sees.

    With ``expect_move`` the wait for the motion to start lasts until the tip has
    moved 1 mm (at most the bail-out), not a fixed second: on a loaded machine the
    drag can take longer than that to reach the tip, and "settled" would then
    hold before the motion began."""
    name = f"/{arm}/target"
    T = client.world_pose(name)
    quat = pin.Quaternion(T.rotation)
    start = _tip(watcher, arm)
    client.drag(name, T.translation + offset, np.array([quat.w, quat.x, quat.y, quat.z]),
                steps=5)
    last = start

    def settled() -> bool:
        nonlocal last
        now = _tip(watcher, arm)
        done = bool(np.linalg.norm(now - last) < 2e-5)
        last = now
        return done

    if expect_move:
        poll(lambda: bool(np.linalg.norm(_tip(watcher, arm) - start) > 1e-3), BAIL_OUT_S)
    else:
        poll(lambda: False, 1.0)  # let a drag that would move the tip reach it
    poll(settled, BAIL_OUT_S, every=lambda: poll(lambda: False, 0.2))
    return _tip(watcher, arm)


def test_one_operator_per_tool_over_the_wire(app: LiveApp) -> None:
    a = connect_client(app, NAMES, BAIL_OUT_S)
    b = connect_client(app, NAMES, BAIL_OUT_S)
    try:
        start_left = _tip(a, "left")
        held = _drag_and_settle(app, a, "left", np.array([0.0, 0.01, 0.0]), a, True)
        assert np.linalg.norm(held - start_left) > 5e-3        # a moved the left tool
        # b's drag of the held left target changes nothing ...
        after = _drag_and_settle(app, b, "left", np.array([0.0, -0.02, 0.0]), a)
        assert np.linalg.norm(after - held) < 1e-4
        assert app.roles.ignored[0] > 0
        # ... while its drag of the free right target works.
        start_right = _tip(b, "right")
        moved = _drag_and_settle(app, b, "right", np.array([0.0, 0.01, 0.0]), b, True)
        assert np.linalg.norm(moved - start_right) > 5e-3
        # Once a disconnects, b can drag the left target.
        a.close()
        assert poll(lambda: app.roles.holders()[0] is None, BAIL_OUT_S)
        before = _tip(b, "left")
        freed = _drag_and_settle(app, b, "left", np.array([0.0, -0.01, 0.0]), b, True)
        assert np.linalg.norm(freed - before) > 5e-3
    finally:
        a.close()
        b.close()


def test_no_control_without_the_access_code() -> None:
    """With an access code (as on any non-loopback bind), a client that has not
    entered it moves nothing; after entering it in its panel, it can."""
    with running_app(access_code="424242") as live:
        c = connect_client(live, NAMES, BAIL_OUT_S,
                           ready=lambda cl: _has_label(cl, "Access code")
                           and _has_label(cl, "Enter code"))
        try:
            start = _tip(c, "left")
            tip = _drag_and_settle(live, c, "left", np.array([0.0, 0.01, 0.0]), c)
            assert np.linalg.norm(tip - start) < 1e-4 and live.roles.refused > 0
            c.set_gui("Access code", "000000")
            c.set_gui("Enter code", True)
            assert poll(lambda: live.roles.wrong_codes == 1, BAIL_OUT_S)
            c.set_gui("Access code", "424242")
            c.set_gui("Enter code", True)
            assert poll(lambda: any(live.roles.authorized(k) for k in range(64)), BAIL_OUT_S)
            tip2 = _drag_and_settle(live, c, "left", np.array([0.0, 0.01, 0.0]), c, True)
            assert np.linalg.norm(tip2 - start) > 5e-3
        finally:
            c.close()


def _has_label(client: WireClient, label: str) -> bool:
    return any(m.get("props", {}).get("label") == label for m in client.gui_values())
