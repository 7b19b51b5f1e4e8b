"""The live app end to end: a real server on a free port and clients speaking viser's protocol.

Timeouts here are bail-outs for a broken app, never performance assertions.
"""

from __future__ import annotations

import functools
import http.client
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from app.devtools.wire_client import WireClient
from app.web import LiveApp
from tests.support import ROOT, connect_client, http_status, running_app, scenario_path
from tests.support import poll as poll_until

BAIL_OUT_S = 60.0
RCM_TOL_M = 1e-4


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def port_refuses(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
    except OSError:
        return True
    return False


def port_bindable(port: int) -> bool:
    """Whether a server could listen on ``port`` again (as viser does, with SO_REUSEADDR)."""
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
        except OSError:
            return False
    return True


poll = functools.partial(poll_until, timeout_s=BAIL_OUT_S)


@pytest.fixture(params=["process", pytest.param("thread", marks=pytest.mark.slow)])
def live_app(request: pytest.FixtureRequest) -> Iterator[LiveApp]:
    """The app with its control loop in a child process (default) or in a thread (the
    slow tier: the quick one runs the default)."""
    with running_app(control=request.param) as app:
        yield app


def connected(app: LiveApp) -> WireClient:
    return connect_client(app, ("/left/target", "/right/target", "/left/tool_tip",
                                "/right/tool_tip", "/obstacles/ball"), BAIL_OUT_S)


def rcm_ok(app: LiveApp) -> None:
    assert app.loop is not None
    for a in app.loop.snapshot.arms:
        assert a.rcm_error_m < RCM_TOL_M


def test_server_starts_on_free_port_and_frees_it() -> None:
    port = free_port()
    app = LiveApp(scenario_path("teleop"), port=port).start()
    try:
        assert app.port == port
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/")
        response = conn.getresponse()
        assert response.status == 200 and b"<html" in response.read().lower()
        conn.close()
        assert app.loop is not None and app.loop.running
    finally:
        app.stop()
    assert app.loop is not None and not app.loop.running  # the child process has exited
    assert not [t for t in threading.enumerate() if t.name.startswith("hqp-") and t.is_alive()]
    assert port_refuses(port) and port_bindable(port)


def test_client_drag_moves_tool_and_keeps_rcm(live_app: LiveApp) -> None:
    client = connected(live_app)
    try:
        T = client.world_pose("/left/target")
        goal = T.translation + np.array([0.01, 0.0, 0.0])
        wxyz = client.orientations["/left/target"]
        client.drag("/left/target", goal, wxyz, steps=5)

        def tip_error() -> float:
            return float(np.linalg.norm(client.world_pose("/left/tool_tip").translation - goal))

        assert poll(lambda: tip_error() < 1e-3, every=lambda: rcm_ok(live_app)), \
            f"tip still {tip_error() * 1e3:.2f} mm from the target"
        assert live_app.loop is not None
        snap = live_app.loop.snapshot
        assert snap.arms[0].user_target
        assert np.allclose(snap.arms[0].T_world_target.translation, goal)
        assert client.non_finite == []
    finally:
        client.close()


def test_obstacle_drag_changes_collision_rows(live_app: LiveApp) -> None:
    assert live_app.loop is not None
    client = connected(live_app)
    try:
        labels = [p.label for p in live_app.loop.snapshot.scene.controller.pairs]
        jaw = labels.index("left.jaw|ball")
        before = live_app.loop.snapshot
        d0, beta0 = before.pairs[jaw].distance_m, before.betas[jaw]
        tip = client.world_pose("/left/tool_tip").translation
        goal = tip + np.array([0.0, 0.018, 0.0])
        client.drag("/obstacles/ball", goal, np.array([1.0, 0.0, 0.0, 0.0]), steps=4)

        def rows_changed() -> bool:
            s = live_app.loop.snapshot  # type: ignore[union-attr]
            return bool(s.betas[jaw] > beta0 and s.pairs[jaw].distance_m < d0 - 0.01)

        assert poll(rows_changed, every=lambda: rcm_ok(live_app))
        sphere = "/obstacle_spheres/ball"
        assert client.wait_for(
            lambda c: np.linalg.norm(c.world_pose(sphere).translation - goal) < 1e-3, BAIL_OUT_S)

        def pair_drawn(c: WireClient) -> bool:
            pts = c.nodes.get("/collision/pairs", {}).get("props", {}).get("points")
            return pts is not None and len(pts) >= 6
        assert client.wait_for(pair_drawn, BAIL_OUT_S)
        assert client.non_finite == []
    finally:
        client.close()


def test_two_clients_drag_at_once_and_see_the_same_scene(live_app: LiveApp) -> None:
    a, b = connected(live_app), connected(live_app)
    try:
        goals = {}
        for client, arm, dx in ((a, "left", 0.008), (b, "right", -0.008)):
            T = client.world_pose(f"/{arm}/target")
            goals[arm] = T.translation + np.array([dx, 0.0, 0.004])
            client.drag(f"/{arm}/target", goals[arm], client.orientations[f"/{arm}/target"])
        for client in (a, b):
            for arm, goal in goals.items():
                assert client.wait_for(
                    lambda c, arm=arm, goal=goal: np.linalg.norm(
                        c.world_pose(f"/{arm}/tool_tip").translation - goal) < 1e-3,
                    BAIL_OUT_S), f"{arm} tip not at its target for a client"
        # Each sees the gizmo the other dragged where it was left.
        assert np.allclose(a.positions["/right/target"], goals["right"])
        assert np.allclose(b.positions["/left/target"], goals["left"])
        rcm_ok(live_app)
        assert live_app.publisher is not None
        assert poll(lambda: live_app.publisher.stats().clients == 2)  # type: ignore[union-attr]
        assert a.non_finite == [] and b.non_finite == []
    finally:
        a.close()
        b.close()


def test_panel_shows_rates_and_status(live_app: LiveApp) -> None:
    client = connected(live_app)
    try:
        def panel_text(c: WireClient) -> str:
            props = [m.get("props", {}) for m in c.gui_values()]
            return " ".join(str(p.get("content", p.get("_markdown", ""))) for p in props)

        assert client.wait_for(lambda c: "Control loop" in panel_text(c)
                               and "client(s)" in panel_text(c)
                               and "hqp-status" in panel_text(c), BAIL_OUT_S)
        labels = {m.get("props", {}).get("label") for m in client.gui_values()}
        assert {"Scenario", "Manipulability", "Collision avoidance", "Activation [mm]",
                "Safety [mm]", "left grasp [rad]", "right grasp [rad]"} <= labels
        plots = [m for m in client.gui_values() if m.get("type") == "GuiUplotMessage"]
        assert len(plots) == 5
    finally:
        client.close()


def test_panel_switches_scenario_pauses_and_toggles(live_app: LiveApp) -> None:
    assert live_app.loop is not None
    loop = live_app.loop
    client = connected(live_app)
    try:
        client.set_gui("Collision avoidance", False)
        assert poll(lambda: not loop.snapshot.settings.collision_avoidance
                    and float(loop.snapshot.betas.max()) == 0.0)
        client.set_gui("Scenario", "Case IV: collision avoidance between surgical tools")
        assert poll(lambda: loop.snapshot.epoch == 1 and not loop.snapshot.loading)
        assert loop.snapshot.settings.collision_avoidance  # the new scenario's own settings
        # The scripted path is drawn and the target gizmo follows the moving target.
        assert client.wait_for(lambda c: "/left/path" in c.nodes, BAIL_OUT_S)
        p0 = client.positions["/left/target"].copy()
        assert client.wait_for(
            lambda c: np.linalg.norm(c.positions["/left/target"] - p0) > 2e-3, BAIL_OUT_S)
        client.set_gui("Run", "Pause")
        assert poll(lambda: not loop.snapshot.playing)
        t = loop.snapshot.sim_time_s
        time.sleep(0.2)
        assert loop.snapshot.sim_time_s == t
        client.set_gui("Run", "Reset")
        client.set_gui("Run", "Play")
        assert poll(lambda: loop.snapshot.playing and loop.snapshot.resets == 1)
        rcm_ok(live_app)
        assert client.non_finite == []
    finally:
        client.close()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_signal_stops_the_cli_server_and_frees_the_port(sig: signal.Signals) -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app", "--port", str(port)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        assert poll(lambda: not port_refuses(port) or proc.poll() is not None)
        assert proc.poll() is None, proc.communicate()[0]
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=BAIL_OUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    assert "stopped" in out
    assert port_refuses(port) and port_bindable(port)


def test_a_control_process_that_dies_before_its_first_snapshot_fails_start_at_once(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A child that exits without a word (killed, crashed) must not leave start()
    waiting for the 60 s start timeout: it raises at once and says how it ended."""
    from app.errors import HqpError
    from app.runtime import control_process
    from app.runtime.control_loop import load_scene
    from app.runtime.inputs import InputSlot

    path = scenario_path("teleop")
    proc = control_process.ControlProcess(path, load_scene(path, ()), InputSlot())
    monkeypatch.setattr(control_process.sys, "executable", "/bin/false")
    t0 = time.monotonic()
    with pytest.raises(HqpError, match="exited with code 1"):
        proc.start()
    assert time.monotonic() - t0 < 0.5 * control_process.START_TIMEOUT_S
    assert not proc.running


def test_a_page_opened_while_the_app_starts_is_answered_then_gets_the_scene(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The port is bound before the meshes and the control process are ready: a page
    opened then gets HTTP 200 and the "starting" notice, and once start() returns,
    the scene, with the notice gone.  The start is held after binding by a gate on
    the mesh loading, so the test does not depend on how fast the machine is."""
    from app.web import meshes, server

    gate = threading.Event()
    load = meshes.check_meshes_available

    def held(arms: object) -> None:
        assert gate.wait(BAIL_OUT_S)
        load(arms)  # type: ignore[arg-type]

    monkeypatch.setattr(server.meshes, "check_meshes_available", held)
    port = free_port()
    app = LiveApp(scenario_path("teleop"), port=port)
    errors: list[BaseException] = []

    def run() -> None:
        try:
            app.start()
        except BaseException as exc:  # pragma: no cover - reported below
            errors.append(exc)

    starter = threading.Thread(target=run)
    starter.start()
    try:
        assert poll_until(lambda: http_status(port) == 200, BAIL_OUT_S)
        assert starter.is_alive(), "start() returned before the page was answered"
        with WireClient(f"http://127.0.0.1:{port}").connect() as client:
            def notice(c: WireClient) -> bool:
                return any(server.STARTING_NOTICE in str(m.get("props", {}))
                           for m in c.gui_values())

            assert client.wait_for(notice, BAIL_OUT_S), "no starting notice on the page"
            assert "/left/target" not in client.names()
            gate.set()
            starter.join(BAIL_OUT_S)
            assert not errors, errors
            assert client.wait_for(lambda c: "/left/target" in c.names()
                                   and "/left/tool_tip" in c.names(), BAIL_OUT_S)
            assert client.wait_for(lambda c: not notice(c), BAIL_OUT_S), \
                "the starting notice stayed after start()"
            assert client.non_finite == []
    finally:
        gate.set()
        starter.join(BAIL_OUT_S)
        app.stop()


def test_the_plot_window_after_a_scene_switch_is_never_the_previous_scenes() -> None:
    """The parent's copy of the child's plot window: a window tagged with an older
    scene (in flight across a switch) is dropped, and the switch empties it."""
    from app.runtime.control_loop import PLOT_COLUMNS
    from app.runtime.control_process import _History

    history = _History()
    old = {c: np.arange(5.0) for c in PLOT_COLUMNS}
    history.set(0, old)
    assert history.window() is old
    history.scene(1)
    assert all(v.size == 0 for v in history.window().values())
    history.set(0, old)  # sent before the switch, received after it
    assert all(v.size == 0 for v in history.window().values())
    new = {c: np.arange(3.0) for c in PLOT_COLUMNS}
    history.set(1, new)
    history.scene(1)  # more snapshots of the same scene keep it
    assert history.window() is new


def test_a_view_button_pressed_before_the_first_framing_is_not_undone() -> None:
    """A page's first framing waits for its stored view (up to 3 s; a wire client never
    answers).  A view button pressed meanwhile wins: the late first framing does not
    move the camera back (a browser run saw the Endoscope view replaced by it)."""
    from app.scenario.viewing import endoscope_camera

    with running_app("teleop") as app:
        client = WireClient(app.url).connect()
        try:
            assert client.wait_for(lambda c: any(
                m.get("props", {}).get("label") == "Camera" for m in c.gui.values()), 30.0)
            client.set_gui("Camera", "Endoscope")  # the view buttons are one group
            assert app.loop is not None
            T, fov = endoscope_camera(app.loop.snapshot.scene, app.loop.snapshot)

            def at_scope(c: WireClient) -> bool:
                p = c.camera.get("position")
                return p is not None and np.allclose(p, T.translation, atol=1e-4)

            assert client.wait_for(at_scope, 10.0), client.camera
            time.sleep(3.5)  # past the stored-view read of the first framing
            assert at_scope(client), (client.camera, T.translation)
            assert client.camera.get("fov") == pytest.approx(fov, abs=1e-6)
        finally:
            client.close()
