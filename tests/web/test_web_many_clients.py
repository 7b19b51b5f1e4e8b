"""Ten clients connected at once, two of them dragging: the loop keeps cycling and
every client sees both tools move.  Pages that reload in a loop beside watchers and
draggers: every reload receives the scene, every drag lands, and viser's buffers hold
one message per node property however many frames go by.

The control rate is measured and printed (with one idle client, then with ten
clients and two dragging, in the same run) but not asserted: the timeouts here
are bail-outs for a broken app, never performance assertions.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from app.devtools.wire_client import WireClient
from app.runtime.invariants import RCM_LIMIT_M
from app.web import LiveApp
from tests.support import connect_client, poll, running_app

BAIL_OUT_S = 60.0
N_CLIENTS = 10
DRAG_HZ = 30.0
DRAG_S = 3.0
MEASURE_S = 2.0
ARRIVED_M = 1e-3
NAMES = ("/left/target", "/right/target", "/left/tool_tip", "/right/tool_tip")


@pytest.fixture
def app() -> Iterator[LiveApp]:
    with running_app() as live:
        yield live


def connect(app: LiveApp) -> WireClient:
    return connect_client(app, NAMES, BAIL_OUT_S)


def loop_rate(app: LiveApp, seconds: float) -> tuple[float, int]:
    """Cycles per second over ``seconds`` by the loop's own clock stamps, and cycles run."""
    assert app.loop is not None
    s0 = app.loop.snapshot.stats.invariants
    time.sleep(seconds)
    s1 = app.loop.snapshot.stats.invariants
    return (s1.cycles - s0.cycles) / max(s1.wall_s - s0.wall_s, 1e-9), s1.cycles - s0.cycles


def paced_drag(client: WireClient, name: str, goal: np.ndarray, wxyz: np.ndarray) -> None:
    """Drag ``name`` to ``goal`` over :data:`DRAG_S` at :data:`DRAG_HZ`, like a browser."""
    start = client.world_pose(name).translation.copy()
    steps = round(DRAG_S * DRAG_HZ)
    client.drag_start(name)
    t0 = time.monotonic()
    for k in range(1, steps + 1):
        client.drag_update(name, start + (goal - start) * (k / steps), wxyz)
        time.sleep(max(0.0, t0 + k / DRAG_HZ - time.monotonic()))
    client.drag_end(name)


def test_ten_clients_two_dragging(app: LiveApp) -> None:
    assert app.loop is not None and app.publisher is not None
    loop, publisher = app.loop, app.publisher
    first = connect(app)
    idle_hz, idle_cycles = loop_rate(app, MEASURE_S)
    clients = [first] + [connect(app) for _ in range(N_CLIENTS - 1)]
    try:
        starts = {arm: [c.world_pose(f"/{arm}/tool_tip").translation.copy() for c in clients]
                  for arm in ("left", "right")}
        goals = {}
        threads = []
        for client, arm, offset in ((clients[0], "left", (0.006, 0.004, -0.003)),
                                    (clients[1], "right", (-0.006, -0.004, 0.003))):
            name = f"/{arm}/target"
            goals[arm] = client.world_pose(name).translation + np.array(offset)
            threads.append(threading.Thread(
                target=paced_drag, args=(client, name, goals[arm], client.orientations[name])))
        s0 = loop.snapshot.stats.invariants
        for t in threads:
            t.start()
        time.sleep(0.5)
        loaded_hz, loaded_cycles = loop_rate(app, MEASURE_S)
        for t in threads:
            t.join(BAIL_OUT_S)
        clients_seen = publisher.stats().clients
        # Every client, dragging or not, sees both tips arrive at their targets.
        for k, client in enumerate(clients):
            for arm, goal in goals.items():
                tip = f"/{arm}/tool_tip"
                assert client.wait_for(
                    lambda c, tip=tip, goal=goal: bool(
                        np.linalg.norm(c.world_pose(tip).translation - goal) < ARRIVED_M),
                    BAIL_OUT_S), f"client {k} does not see the {arm} tip at its target"
                moved = np.linalg.norm(client.world_pose(tip).translation - starts[arm][k])
                assert moved > 5e-3, f"client {k} saw the {arm} tip move {moved * 1e3:.1f} mm"
            assert client.non_finite == [] and not client.closed
        s1 = loop.snapshot.stats.invariants
        assert idle_cycles > 0 and loaded_cycles > 0 and s1.cycles > s0.cycles  # it kept cycling
        assert loop.running and s1.ok, s1.first_violation
        assert s1.max_rcm_error_m < RCM_LIMIT_M
        print(f"\ncontrol loop: {idle_hz:.0f} Hz with 1 idle client, {loaded_hz:.0f} Hz with "
              f"{N_CLIENTS} clients ({clients_seen} counted by the server), 2 dragging at "
              f"{DRAG_HZ:.0f} Hz: ratio {loaded_hz / idle_hz:.2f} "
              f"(target {loop.snapshot.stats.target_hz:.0f} Hz); publisher "
              f"{publisher.stats().rate_hz:.0f} Hz")
        assert clients_seen == N_CLIENTS
    finally:
        for c in clients:
            c.close()


RELOADERS = 3
RELOADS_EACH = 3
WATCHERS = 4


def test_reloading_pages_get_the_scene_while_others_drag(app: LiveApp) -> None:
    assert app.loop is not None and app.publisher is not None and app.buffers is not None
    loop, publisher, buffers = app.loop, app.publisher, app.buffers
    clients = [connect(app) for _ in range(2 + WATCHERS)]
    reloaded: list[int] = []
    failures: list[str] = []
    try:
        goals: dict[int, np.ndarray] = {}
        drags = []
        for k, (arm, offset) in enumerate((("left", (0.005, -0.004, 0.003)),
                                           ("right", (-0.005, 0.004, -0.003)))):
            name = f"/{arm}/target"
            goals[k] = clients[k].world_pose(name).translation + np.array(offset)
            drags.append(threading.Thread(target=paced_drag, args=(
                clients[k], name, goals[k], clients[k].orientations[name])))

        def reload_loop() -> None:
            for _ in range(RELOADS_EACH):
                try:
                    page = connect(app)
                except AssertionError as exc:
                    failures.append(str(exc))
                    continue
                reloaded.append(len(page.non_finite))
                page.close()

        reloaders = [threading.Thread(target=reload_loop) for _ in range(RELOADERS)]
        for t in drags + reloaders:
            t.start()
        for t in drags + reloaders:
            t.join(4 * BAIL_OUT_S)
        assert failures == [] and reloaded == [0] * (RELOADERS * RELOADS_EACH)
        # Every drag of a free tool lands: the loop's target is the drag's last pose.
        for k, goal in goals.items():
            assert poll(lambda k=k, goal=goal: bool(np.linalg.norm(
                loop.snapshot.arms[k].T_world_target.translation - goal) < 1e-6),
                BAIL_OUT_S), f"the drag of arm {k} did not land"
        # However many frames go by, the broadcast buffer keeps one message per node
        # property, and the pages' own buffers are drained.
        before = buffers.queued()
        frames = publisher.frames
        assert poll(lambda: publisher.frames >= frames + 60, BAIL_OUT_S)
        after = buffers.queued()
        assert after[0] <= before[0] + 5, (before, after)
        assert poll(lambda: buffers.queued()[1] <= 10 * len(clients), BAIL_OUT_S), \
            buffers.queued()
        for c in clients:
            assert c.non_finite == [] and not c.closed
        assert publisher.errors == 0 and loop.running
        assert loop.snapshot.stats.invariants.ok
    finally:
        for c in clients:
            c.close()
