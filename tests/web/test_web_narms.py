"""The live scene with any number of arms: a real server and a protocol client.

The app starts on the two-arm ``teleop`` scene and switches, through the panel's
picker, to ``three_arms`` and back: scene names, panel, per-client tool buttons and
plots must follow the scene's arms each time.  Timeouts are bail-outs, never
performance assertions.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from app.colours import arm_colour
from app.devtools.wire_client import WireClient
from app.runtime.control_loop import PLOT_COLUMNS
from app.scenario.loader import RESERVED_ARM_NAMES
from app.web import LiveApp
from tests.support import connect_client, running_app
from tests.support import poll as poll_until

BAIL_OUT_S = 90.0
RCM_TOL_M = 1e-4
poll = functools.partial(poll_until, timeout_s=BAIL_OUT_S)


def _gui(client: WireClient, kind: str) -> list[dict[str, Any]]:
    return [m for m in client.gui_values() if m.get("type") == kind]


def _labels(client: WireClient) -> set[str]:
    return {str(m.get("props", {}).get("label")) for m in client.gui_values()}


def _markdown(client: WireClient) -> str:
    return " ".join(str(m.get("props", {}).get("_markdown", "")) for m in
                    _gui(client, "GuiMarkdownMessage"))


def _plot_series(client: WireClient) -> dict[str, list[str]]:
    """Series labels of each uPlot chart, by title (the x axis left out)."""
    return {str(m["props"]["title"]).split(":")[0]: [str(s.get("label"))
                                                     for s in m["props"]["series"][1:]]
            for m in _gui(client, "GuiUplotMessage")}


def _drawn_at(app: LiveApp, i: int, node: str, frame: int | None = None
              ) -> Callable[[WireClient], bool]:
    """Whether the client's world pose of ``node`` is arm ``i``'s tool tip (or its
    ``frame``) as the control loop has it now, within 2 mm and 0.02 in rotation."""
    loop = app.loop
    assert loop is not None

    def drawn(c: WireClient) -> bool:
        arm, state = loop.snapshot.scene.arms[i], loop.snapshot.arms[i]
        if frame is None:
            M = state.T_world_tip
        else:
            data = arm.model.createData()
            pin.framesForwardKinematics(arm.model, data, state.q)
            M = data.oMf[frame]
        T = c.world_pose(node)
        return (float(np.linalg.norm(T.translation - M.translation)) < 2e-3
                and float(np.abs(T.rotation - M.rotation).max()) < 0.02)

    return drawn


def _check_scene(app: LiveApp, client: WireClient, arms: list[str]) -> None:
    """Every arm's nodes, panel entries, tool buttons and plot series are there, and
    nothing of another arm."""
    assert app.loop is not None and app.view is not None
    snap = app.loop.snapshot
    assert [a.name for a in snap.scene.arms] == arms and len(snap.arms) == len(arms)
    n_links = {a.name: a.n_arm + 1 for a in snap.scene.arms}

    assert poll(lambda: app.view is not None and app.view.epoch == snap.epoch)

    def scene_ready(c: WireClient) -> bool:
        tops = {n.split("/")[1] for n in c.nodes if n.startswith("/")} - RESERVED_ARM_NAMES
        return tops == set(arms) and all(
            f"/{a}/target" in c.nodes and f"/{a}/tool_tip" in c.positions
            and len([n for n in c.names("/visual") if n.startswith(f"/{a}/")]) == n_links[a]
            for a in arms)

    assert client.wait_for(scene_ready, BAIL_OUT_S), sorted(client.nodes)
    tops = {n.split("/")[1] for n in client.nodes if n.startswith("/")}
    assert set(arms) <= tops and tops - set(arms) <= RESERVED_ARM_NAMES, tops
    for a in arms:
        mine = [n for n in client.nodes if n.startswith(f"/{a}/")]
        assert [n for n in mine if n.endswith("tool_tip")] == [f"/{a}/tool_tip"]
        assert f"/{a}/target/accent" in client.nodes and f"/{a}/tool_tip/accent" in client.nodes
        # The drawn tool tip is where the controller reports it (within a frame's lag),
        # and the nested nodes above the last link's mesh compose to pinocchio's
        # placement of that link's frame (the meshes hang at their frames).
        assert client.wait_for(_drawn_at(app, arms.index(a), f"/{a}/tool_tip"), BAIL_OUT_S), a
        arm = snap.scene.arms[arms.index(a)]
        link = arm.model.frames[arm.link_frames[-1]].name
        (visual,) = [n for n in mine if n.endswith(f"/{link}/visual")]
        assert client.wait_for(_drawn_at(app, arms.index(a), visual.removesuffix("/visual"),
                                         arm.link_frames[-1]), BAIL_OUT_S), (a, link)
    colours = [f"{a} ({arm_colour(i).name})" for i, a in enumerate(arms)]
    assert client.wait_for(lambda c: all(x in _markdown(c) for x in colours)
                           and "operator" in _markdown(c), BAIL_OUT_S), _markdown(client)
    assert client.wait_for(
        lambda c: {f"{a} grasp [rad]" for a in arms} | {f"Take over {a}" for a in arms}
        | {f"Release {a}" for a in arms} <= _labels(c), BAIL_OUT_S), _labels(client)
    gone = {"left", "right", "front", "back"} - set(arms)
    assert client.wait_for(lambda c: not any(
        lab.startswith(("Take over ", "Release ")) and lab.split()[-1] in gone
        or lab.endswith(" grasp [rad]") and lab.split()[0] in gone for lab in _labels(c)),
        BAIL_OUT_S), _labels(client)
    assert not [n for n in client.nodes if n.split("/")[1] in gone]
    assert client.wait_for(lambda c: len(_gui(c, "GuiUplotMessage")) == 5, BAIL_OUT_S)
    series = _plot_series(client)
    assert series.pop("Step time [ms]") == ["step", "qp"]
    assert series == {title: arms for title in ("EE position error [mm]", "RCM error [\u00b5m]",
                                                "beta", "Min distance [mm]")}
    # The plot history has every arm's columns, with samples of the running scene.
    window = app.loop.history.window()
    assert set(window) == set(PLOT_COLUMNS)
    assert poll(lambda: app.loop is not None and app.loop.history.window()["t_s"].size > 3)
    window = app.loop.history.window()
    for i in range(len(arms)):
        rcm = window[f"rcm_um_{i}"]
        assert rcm.size and float(rcm.max()) < RCM_TOL_M * 1e6
    # ... and the charts the client received carry one series per arm.
    assert client.wait_for(lambda c: all(
        len(m["props"]["data"]) == 1 + len(arms) for m in _gui(c, "GuiUplotMessage")
        if str(m["props"]["title"]).startswith("RCM error [\u00b5m]")) and any(
        len(m["props"]["data"][0]) > 3 for m in _gui(c, "GuiUplotMessage")), BAIL_OUT_S)
    for a in snap.arms:
        assert a.rcm_error_m < RCM_TOL_M


def test_three_arm_scene_switch_and_back() -> None:
    with running_app("teleop") as app:
        assert app.loop is not None
        loop = app.loop
        client = connect_client(app, ("/left/target", "/right/target"), BAIL_OUT_S)
        try:
            _check_scene(app, client, ["left", "right"])
            client.set_gui("Scenario", "Three arms")
            assert poll(lambda: loop.snapshot.epoch == 1 and not loop.snapshot.loading)
            _check_scene(app, client, ["left", "right", "front"])
            # The third tool is teleoperable like the others: drag its target.
            p0 = client.world_pose("/front/tool_tip").translation.copy()
            T = client.world_pose("/front/target")
            q = pin.Quaternion(T.rotation)
            goal = T.translation + [0.004, 0.0, 0.0]
            client.drag("/front/target", goal, [q.w, q.x, q.y, q.z], steps=4)
            assert client.wait_for(lambda c: float(np.linalg.norm(
                c.world_pose("/front/tool_tip").translation - goal)) < 1e-3, BAIL_OUT_S)
            assert float(np.linalg.norm(p0 - goal)) > 3e-3
            assert app.roles.holders()[2] is not None  # the dragging client holds "front"
            client.set_gui("Scenario", "Teleoperation")
            assert poll(lambda: loop.snapshot.epoch == 2 and not loop.snapshot.loading)
            _check_scene(app, client, ["left", "right"])
            assert client.non_finite == []
        finally:
            client.close()
