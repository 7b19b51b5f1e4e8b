"""The surgical scene: organs with their own safety distances and the endoscope holder.

Headless runs of ``scenarios/anatomy_camera.toml`` against the issue's thresholds,
the field-of-view behaviours one at a time (a calm camera while the tips are in view,
following when one leaves, zooming out to fit), per-obstacle safety distances in the
damper, and the loader's rules for cameras and laparoscopes.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from app.scenario import load_scenario, parse_scenario, scenario_to_dict
from app.scenario.scene import build_scene
from app.scenario.spec import CameraTarget
from app.sim.metrics import compute_metrics
from app.sim.runner import run_scenario
from tests.support import ROOT, scenario_path


@pytest.fixture(scope="module")
def camera_metrics() -> dict:
    return compute_metrics(run_scenario(load_scenario(scenario_path("anatomy_camera"))))


def test_anatomy_camera_meets_the_issue_thresholds(camera_metrics: dict) -> None:
    m = camera_metrics
    assert m["arm_names"] == ["left", "right", "scope"]
    for arm in m["arm_names"]:
        assert m[arm]["rcm_error_m"]["max"] <= 10e-6, arm
        assert m[arm]["joint_limit_violations"] == 0
    assert m["failed_solves"] == 0 and m["collisions"] == 0
    for name, organ in m["obstacles"].items():
        assert organ["steps_below_safety"] == 0, name
        assert organ["min_distance_m"] > organ["safety_distance_m"], name
    assert m["obstacles"]["vessel"]["safety_distance_m"] == 0.008
    cam = m["camera"]
    assert cam["arm"] == "scope" and cam["follows"] == ["left", "right"]
    assert cam["tips_in_view_fraction"] >= 0.99
    assert cam["longest_out_of_view_s"] <= 1.0
    assert cam["max_tip_angle_deg"] <= np.degrees(0.5 * cam["fov_rad"]) + 1.0
    # The instruments still track: the organs are avoided, not hit.
    for arm in ("left", "right"):
        assert m[arm]["ee_pos_error_m"]["max"] < 2e-3


def test_cli_writes_camera_and_organ_metrics(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "app", "run", "anatomy_camera", "--out",
                           str(out), "--set", "scenario.duration_s=1.0"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert set(m["obstacles"]) == {"liver", "bowel1", "bowel2", "bowel3", "vessel"}
    assert {"tips_in_view_fraction", "max_tip_angle_deg"} <= set(m["camera"])


def _camera_scene(**target_changes: object):  # type: ignore[no-untyped-def]
    sc = load_scenario(scenario_path("anatomy_camera"))
    doc = scenario_to_dict(sc)
    doc["arms"]["left"]["target"] = {"kind": "fixed", "position_m": [-0.015, 0.0, -0.085]}
    doc["arms"]["right"]["target"] = {"kind": "fixed", "position_m": [0.02, 0.0, -0.08]}
    doc["arms"]["scope"]["target"].update(target_changes)
    return build_scene(parse_scenario(doc, scenario_path("anatomy_camera")))


def _run(scene, steps: int, targets=None):  # type: ignore[no-untyped-def]
    ctl, q = scene.controller, [x.copy() for x in scene.q0]
    reports, dq_scope = [], []
    for k in range(steps):
        t = k * scene.scenario.dt_s
        tg = targets(k) if targets is not None else [tr.sample(t) for tr in scene.trajectories]
        res = ctl.step(q, tg, scene.obstacle_samples(t))
        assert res.ok, res.message
        reports.append(res.cameras[0])
        dq_scope.append(np.abs(res.dq[2]).max())
        q = ctl.integrate(q, res.dq)
    return reports, np.array(dq_scope), q


def test_camera_stays_calm_while_the_tips_are_in_view() -> None:
    """Still tips inside the dead zone and the distance band: the camera does not move."""
    scene = _camera_scene(dead_zone_rad=0.6)
    reports, dq_scope, _ = _run(scene, 2500)
    assert all(r.in_view for r in reports)
    assert dq_scope[2000:].max() < 1e-3  # [rad/s]: settled and calm


def test_camera_follows_a_tip_that_leaves_the_view() -> None:
    """A tip jumps far to the right: the camera turns until both tips are in view."""
    scene = _camera_scene()
    base = [tr.sample(0.0) for tr in scene.trajectories]
    far = dataclasses.replace(base[1], T_world_target=pin.SE3(base[1].T_world_target.rotation,
                                                              np.array([0.07, 0.02, -0.07])))
    reports, dq_scope, _ = _run(scene, 3000, lambda k: [base[0], far if k > 100 else base[1],
                                                        base[2]])
    worst = np.array([r.tip_angles_rad.max() for r in reports])
    usable = 0.5 * 1.2217304763960306 - 0.15  # half the field of view minus the margin
    assert worst[0] < usable - 0.1  # it starts well inside ...
    assert dq_scope[:100].max() < 1e-6  # ... with a calm camera;
    assert dq_scope[100:].max() > 1e-2  # the tip leaves: the camera moves ...
    assert all(r.in_view for r in reports)  # ... and never loses it,
    assert abs(worst[-1] - usable) < 0.02  # holding it at the edge of the usable view
    assert dq_scope[-100:].max() < 1e-6  # then calm again


def test_camera_zooms_out_to_fit_spread_tips() -> None:
    """Tips moving apart beyond what a close lens can see: the camera backs off (the
    band's lower end rises to fit them) until both are within the usable angle."""
    scene = _camera_scene(distance_m=[0.04, 0.12], position_m=[0.0, -0.045, -0.05])
    base = [tr.sample(0.0) for tr in scene.trajectories]
    wide = [dataclasses.replace(base[i], T_world_target=pin.SE3(
        base[i].T_world_target.rotation, np.array([x, 0.0, -0.08]))) for i, x in
        ((0, -0.04), (1, 0.045))] + [base[2]]
    reports, _, _ = _run(scene, 3000, lambda k: wide)
    assert reports[-1].distance_m > reports[0].distance_m + 0.02
    assert max(r.tip_angles_rad.max() for r in reports[:600]) > reports[-1].tip_angles_rad.max()
    assert reports[-1].in_view


def test_an_obstacle_keeps_its_own_safety_distance() -> None:
    """A sphere with a 12 mm safety distance on the left tool's path: the tool stays
    12 mm away (the scenario's 5 mm apply to the others), and is reported below it."""
    sc = load_scenario(scenario_path("case2_static_obstacle"))
    strict = dataclasses.replace(sc.obstacles[0], safety_distance_m=0.012)
    scene = build_scene(dataclasses.replace(sc, obstacles=(strict,)))
    ctl, q = scene.controller, [x.copy() for x in scene.q0]
    dmin = np.inf
    for k in range(sc.steps):
        t = k * sc.dt_s
        res = ctl.step(q, [tr.sample(t) for tr in scene.trajectories], scene.obstacle_samples(t))
        ball = [p.distance_m for p, pair in zip(res.pairs, ctl.pairs, strict=True)
                if pair.obstacle_index == 0]
        dmin = min(dmin, min(ball))
        q = ctl.integrate(q, res.dq)
    assert 0.012 - 2e-4 < dmin < 0.02


@pytest.mark.parametrize("change, problem", [
    ({"tool": "instrument"}, "target.kind: 'camera' needs tool = \"laparoscope\""),
    ({"target": {"kind": "camera", "position_m": [0.0, -0.07, -0.035], "follow": ["nobody"]}},
     "target.follow: must name other arms of this scenario"),
    ({"target": {"kind": "camera", "position_m": [0.0, -0.07, -0.035], "follow": ["scope"]}},
     "target.follow: must name other arms of this scenario"),
    ({"target": {"kind": "camera", "position_m": [0.0, -0.07, -0.035],
                 "distance_m": [0.1, 0.05]}}, "target.distance_m: must be [min, max]"),
    ({"view_angle_rad": 2.0}, "view_angle_rad: must be"),
    ({"tool": "endoscope"}, "tool: must be one of"),
])
def test_camera_and_laparoscope_rules(tmp_path: Path, change: dict, problem: str) -> None:
    doc = scenario_to_dict(load_scenario(scenario_path("anatomy_camera")))
    doc["arms"]["scope"].update(change)
    path = tmp_path / "bad.toml"
    from app.scenario.loader import ScenarioError

    with pytest.raises(ScenarioError) as info:
        parse_scenario(doc, path)
    message = str(info.value)
    assert "arms.scope." in message and problem in message and "\n" not in message


def test_camera_target_defaults_follow_every_other_arm() -> None:
    doc = scenario_to_dict(load_scenario(scenario_path("anatomy_camera")))
    doc["arms"]["scope"]["target"].pop("follow")
    sc = parse_scenario(doc, scenario_path("anatomy_camera"))
    target = sc.arms[2].target
    assert isinstance(target, CameraTarget) and target.follow == ("left", "right")


def test_live_anatomy_scene_builds_with_the_camera_arm() -> None:
    scene = build_scene(load_scenario(scenario_path("anatomy")))
    assert [a.tool.name for a in scene.arms] == ["instrument", "instrument", "laparoscope"]
    assert scene.arms[2].camera_frame is not None
    assert scene.controller.cameras[0].follow == (0, 1)


def test_live_loop_publishes_the_camera_view() -> None:
    """The live loop's snapshot carries the endoscope holder's view (the panel's
    camera row: tips in view, the angle to each tip, the working distance)."""
    from app.runtime.control_loop import ControlLoop, load_scene
    from app.runtime.inputs import InputSlot

    loop = ControlLoop(load_scene(scenario_path("anatomy"), ()), InputSlot())
    snap = loop.run_cycles(20)
    assert len(snap.cameras) == 1
    cam = snap.cameras[0]
    assert snap.scene.arms[cam.arm].name == "scope" and cam.in_view
    assert len(cam.tip_angles_rad) == 2 and 0.03 < cam.distance_m < 0.15
