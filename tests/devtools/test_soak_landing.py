"""The soak's land check against the real app and real protocol clients.

Two users grabbing the same free tool at once is a contest that the app settles by
its operator rules (the first message it receives takes the tool), whatever order
the users started in: the loser's drag is counted as contested, the winner's must
land.  A drag of a free tool that no other user contests must land, and one that
does not is reported.  No wall-clock speed is asserted: the waits are bail-outs.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest

from app.devtools.soak_landing import LAND_WITHIN_S, LandCheck
from app.devtools.soak_users import server_client_id
from app.devtools.wire_client import WireClient
from app.web import LiveApp
from tests.support import connect_client, poll, running_app

BAIL_OUT_S = 60.0
NAMES = ("/left/target", "/right/target", "/left/tool_tip", "/right/tool_tip")


@pytest.fixture(scope="module")
def app() -> Iterator[LiveApp]:
    with running_app() as live:
        yield live


def connected(app: LiveApp) -> tuple[WireClient, int]:
    """A client that has the scene and its panel (which names its id)."""
    client = connect_client(app, NAMES, BAIL_OUT_S,
                            ready=lambda c: server_client_id(c) is not None)
    cid = server_client_id(client)
    assert cid is not None
    return client, cid


def poses(client: WireClient, name: str, offset_m: tuple[float, float, float],
          steps: int = 5) -> list[np.ndarray]:
    """Positions from the gizmo's pose to ``offset_m`` from it [m]."""
    p0 = client.world_pose(name).translation.copy()
    return [p0 + np.asarray(offset_m) * (k / steps) for k in range(1, steps + 1)]


def test_a_contested_tool_goes_to_one_user_and_the_winners_drag_lands(app: LiveApp) -> None:
    (a, id_a), (b, id_b) = connected(app), connected(app)
    try:
        assert app.roles.holders()[0] is None
        check = LandCheck(app)
        name = "/left/target"
        wxyz = a.orientations[name]
        # b starts first, but a's first message reaches the app first: a takes the tool.
        assert check.claim(0, 1, id_b) and check.claim(0, 0, id_a)
        path_a = poses(a, name, (0.004, -0.003, 0.002))
        path_b = poses(b, name, (-0.004, 0.003, -0.002))
        a.drag_start(name)
        a.drag_update(name, path_a[0], wxyz)
        assert poll(lambda: app.roles.holders()[0] == id_a, BAIL_OUT_S)
        b.drag_start(name)
        for p in path_b:
            b.drag_update(name, p, wxyz)
        b.drag_end(name)
        for p in path_a[1:]:
            a.drag_update(name, p, wxyz)
        a.drag_end(name)
        check.release(0, 1, path_b[-1])  # b's drag lost the tool by the rules
        assert (check.contested, check.started) == (1, 0)
        check.release(0, 0, path_a[-1])  # a's must land
        assert (check.started, check.landed, check.missed) == (1, 1, [])
        assert 0.0 <= check.latency_max_s <= LAND_WITHIN_S
        assert app.roles.holders()[0] == id_a
    finally:
        a.close()
        b.close()


def test_an_uncontested_drag_that_does_not_land_is_reported(app: LiveApp) -> None:
    (a, id_a), (b, id_b) = connected(app), connected(app)
    try:
        check = LandCheck(app, late_s=0.5)
        name = "/right/target"
        assert app.roles.holders()[1] is None
        wxyz = a.orientations[name]
        path = poses(a, name, (0.003, 0.003, -0.003))
        assert check.claim(1, 0, id_a)
        a.drag_start(name)
        for p in path:
            a.drag_update(name, p, wxyz)
        a.drag_end(name)
        check.release(1, 0, path[-1])
        assert (check.started, check.landed) == (1, 1)
        # b claims a drag of the tool a now holds: not a drag of a free tool
        assert not check.claim(1, 1, id_b)
        check.release(1, 1, path[-1] + 0.01)
        assert (check.started, check.contested) == (1, 0)
        # a says its drag ended somewhere it never sent: nobody contests it, so it
        # must be reported, not excused
        assert check.claim(1, 0, id_a)
        check.release(1, 0, path[-1] + np.array([0.0, 0.0, 0.01]))
        assert (check.started, check.landed, check.contested) == (2, 1, 0)
        assert len(check.missed) == 1
        miss = check.missed[0]
        assert "arm 1: target 10.00 mm" in miss and "the page's target 10.00 mm" in miss
        assert f"dragged by client {id_a}" in miss and "not within 0.5 s more" in miss
    finally:
        a.close()
        b.close()
