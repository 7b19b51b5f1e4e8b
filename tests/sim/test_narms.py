"""Any number of arms (1-4) and any arm model, headless: the scenario layer, the runner,
the metrics and the figures with 3 and 4 Panda arms, and a UR5 arm as far as the
controller already supports it (its end-to-end run waits for the N-arm controller)."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from app.model.robot import build_arm_model
from app.scenario import load_scenario, parse_scenario, scenario_to_dict
from app.scenario.scene import build_arms, build_scene
from app.scenario.spec import Scenario
from app.sim.metrics import compute_metrics
from app.sim.runner import run_scenario
from app.web import meshes
from tests.support import PANDA_DRIVEN, PANDA_GRASP, ROOT, scenario_path

STEPS = 300
RCM_MAX_M = 10e-6
"""The brief for three_arms: RCM error at most 10 um per arm."""


def _with_arm(scenario: Scenario, name: str, table: dict[str, Any]) -> Scenario:
    """``scenario`` with one more arm (a table in the file layout)."""
    document = scenario_to_dict(scenario)
    document["arms"][name] = table
    return parse_scenario(document, scenario.source)


BACK_PANDA: dict[str, Any] = {
    "base_position_m": [0.0, 0.65, -0.4], "base_rpy_rad": [0.0, 0.0, -math.pi / 2],
    "trocar_m": [0.0, 0.06, 0.0],
    "target": {"kind": "fixed", "position_m": [0.0, 0.045, -0.075]},
}
"""A fourth Panda, facing the front one (three_arms.toml) from behind."""

UR5_FRONT: dict[str, Any] = {
    "robot": "ur5", "base_position_m": [0.0, -0.5, -0.25], "base_rpy_rad": [0.0, 0.0, 0.0],
    "trocar_m": [0.0, -0.06, 0.0],
    "target": {"kind": "fixed", "position_m": [0.0, -0.045, -0.075]},
}
"""The front arm of three_arms.toml as a UR5 (elbow up, wrist down at its ready posture)."""


def _check_arms(metrics: dict[str, Any], names: list[str]) -> None:
    assert metrics["arm_names"] == names
    assert metrics["failed_solves"] == 0 and metrics["collisions"] == 0
    for name in names:
        a = metrics[name]
        assert a["rcm_error_m"]["max"] <= RCM_MAX_M, name
        assert a["ee_pos_error_m"]["max"] < 1e-3, name
        assert a["joint_limit_violations"] == 0, name
        assert a["manipulability"]["mean"] > 0.0, name


def test_three_arms_scenario_runs_from_the_command_line(tmp_path: Path) -> None:
    """The shipped three_arms.toml, whole, through ``python -m app run``."""
    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "app", "run", "three_arms", "--out", str(out),
                          "--quiet"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 10_000
    _check_arms(metrics, ["left", "right", "front"])
    assert {p.name for p in out.glob("*.png")} == {"errors.png", "manipulability.png",
                                                    "path.png", "transition.png"}


def test_four_panda_arms_run_headless(tmp_path: Path) -> None:
    scenario = _with_arm(load_scenario(scenario_path("three_arms")), "back", BACK_PANDA)
    assert [a.name for a in scenario.arms] == ["left", "right", "front", "back"]
    log = run_scenario(scenario, steps=STEPS)
    assert log.tip_m.shape == (STEPS, 4, 3) and log.rcm_error_m.shape == (STEPS, 4)
    metrics = json.loads(json.dumps(compute_metrics(log)))
    _check_arms(metrics, ["left", "right", "front", "back"])
    # Every pair is measured: four tools have 6 tool-tool distances, all far apart here.
    assert all(metrics[n]["min_distance_m"] > 0.03 for n in metrics["arm_names"])
    from app.sim.plots import write_plots

    paths = write_plots(log, tmp_path / "plots")
    assert all(p.stat().st_size > 10_000 for p in paths)


def test_ur5_arm_loads_and_builds_its_model_and_meshes() -> None:
    """Scenario, ArmSpec, model and scene meshes of a UR5 arm (none needs the controller)."""
    scenario = _with_arm(load_scenario(scenario_path("three_arms")), "ur", UR5_FRONT)
    spec = scenario.arms[-1]
    assert (spec.name, spec.robot) == ("ur", "ur5")
    arms = build_arms(scenario)
    assert [a.robot.name for a in arms] == ["panda", "panda", "panda", "ur5"]
    ur = arms[-1]
    assert (ur.n_arm, ur.n_driven, ur.grasp_index, ur.nq) == (6, 8, 8, 9)
    panda = build_arm_model("p", pin.SE3.Identity())
    assert (panda.n_driven, panda.grasp_index) == (PANDA_DRIVEN, PANDA_GRASP)
    np.testing.assert_allclose(ur.T_world_base.translation, UR5_FRONT["base_position_m"])
    links = meshes.arm_link_meshes(ur)
    assert [m.frame for m in links] == ["base_link", "shoulder_link", "upper_arm_link",
                                        "forearm_link", "wrist_1_link", "wrist_2_link",
                                        "wrist_3_link"]
    assert all(m.glb[:4] == b"glTF" and m.vertices > 500 for m in links)
    # Seeds of the right length: the UR5's 6 arm joints, then pitch, yaw and grasp.
    q = load_scenario(scenario_path("three_arms"), [
        'arms.front.robot="ur5"', "arms.front.initial_joints_rad=[0, -1.5, 1.5, -1.5, -1.5, 0]",
    ]).arms[2].initial_joints_rad
    assert q == (0.0, -1.5, 1.5, -1.5, -1.5, 0.0, 0.0, 0.0, 0.0)


def test_ur5_arm_runs_beside_pandas_end_to_end() -> None:
    document = scenario_to_dict(load_scenario(scenario_path("three_arms")))
    del document["arms"]["front"]
    document["arms"]["ur"] = {**UR5_FRONT, "grasp_rad": 0.3}
    scenario = parse_scenario(document, scenario_path("three_arms"))
    scene = build_scene(scenario)
    assert [len(q) for q in scene.q0] == [10, 10, 9]
    ctl, q = scene.controller, [qi.copy() for qi in scene.q0]
    for k in range(50):
        t = k * scenario.dt_s
        res = ctl.step(q, [tr.sample(t) for tr in scene.trajectories], [])
        assert res.ok, res.message
        # One velocity per driven joint (arm + tool pitch and yaw), never the grasp.
        assert [len(d) for d in res.dq] == [a.n_driven for a in scene.arms]
        q = ctl.integrate(q, res.dq)
    assert [qi[a.grasp_index] for qi, a in zip(q, scene.arms, strict=True)] == [0.0, 0.0, 0.3]
    metrics = compute_metrics(run_scenario(scenario, steps=STEPS))
    _check_arms(metrics, ["left", "right", "ur"])
