"""Promises off the designed path: what a careless user or a hostile file does.

Each class of input gets its own check, with the real model, real solver calls and
real coal queries: other control periods, the hard safety layer on its own,
values beyond any physical range, solver calls that could spin, start poses
outside the insertion range, a tool trapped in an obstacle, an orientation the
wrist cannot reach, and the live contact status.
"""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import tomllib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.control.controller import HqpController, ObstacleSample
from app.errors import ScenarioError
from app.limits.insertion import trocar_arc_length
from app.runtime.control_loop import ControlLoop, load_scene
from app.runtime.inputs import InputSlot, LiveSettings
from app.scenario import load_scenario, parse_scenario
from app.scenario.obstacles import SphereShape
from app.scenario.scene import build_scene
from app.scenario.trajectory import TargetSample
from app.sim.metrics import compute_metrics
from app.sim.runner import run_scenario
from app.tasks.base import MAX_RATE_PER_STEP, discrete_rate_per_s
from app.tasks.rcm import rcm_error_m
from app.web.status import compose_status
from tests.support import ROOT, scenario_path

RCM_TOL_M = 1e-4


def _metrics(name_or_path: str | Path, *overrides: str) -> dict:
    path = scenario_path(name_or_path) if isinstance(name_or_path, str) else name_or_path
    return compute_metrics(run_scenario(load_scenario(path, list(overrides))))


# ------------------------------------------------------------ period-aware gains
@given(gain=st.floats(0.0, 1e4), dt=st.floats(1e-4, 0.02))
def test_discrete_rate_is_stable_and_unchanged_when_slow(gain: float, dt: float) -> None:
    """The rate never removes more than half the error per step, and is the gain
    itself whenever that already holds."""
    rate = discrete_rate_per_s(gain, dt)
    assert 0.0 <= rate <= gain
    assert rate * dt <= MAX_RATE_PER_STEP * (1 + 1e-12)
    if gain * dt <= MAX_RATE_PER_STEP:
        assert rate == gain


@pytest.mark.parametrize("dt_s", [0.0002, 0.005, 0.01, 0.02])
def test_case1_path_holds_rcm_at_any_period(dt_s: float) -> None:
    """The Case I path at periods from 0.2 to 20 ms: RCM within 0.1 mm (it went
    unstable at 10 ms with the gains taken as given) and the tip on its path."""
    m = _metrics("case1_tracking", f"scenario.dt_s={dt_s}",
                 f"scenario.duration_s={min(2.0, 4000 * dt_s)}")
    assert m["failed_solves"] == 0
    for arm in m["arm_names"]:
        assert m[arm]["rcm_error_m"]["max"] <= RCM_TOL_M
        assert m[arm]["ee_pos_error_m"]["max"] <= 1e-3
        assert m[arm]["joint_limit_violations"] == 0


@pytest.mark.parametrize("dt_s", [0.0002, 0.002, 0.01, 0.02])
def test_fast_sphere_through_both_tools_at_any_period(tmp_path: Path, dt_s: float) -> None:
    """A 0.5 m/s sphere sweeping through both tools, looped, at periods from 0.2 to
    20 ms: the RCM within 0.1 mm (the per-step joint cap bounds the Euler step's
    second-order error), no step below the safety distance, no failed solve."""
    text = scenario_path("teleop").read_text().replace("duration_s = 3600.0", "duration_s = 2.0")
    text = text.replace('kind = "teleop"', 'kind = "fixed"')
    text = text.replace("dt_s = 0.001", f"dt_s = {dt_s}")
    text = text.replace('centre_m = [0.0, 0.04, -0.09]\nradius_m = 0.01\nmotion = "static"',
                        'centre_m = [0.0, 0.1, -0.085]\nradius_m = 0.01\nmotion = "linear"\n'
                        'end_m = [0.0, -0.1, -0.085]\nspeed_m_s = 0.5\nloop = true')
    path = tmp_path / "fast.toml"
    path.write_text(text)
    m = _metrics(path)
    assert m["collisions"] == 0 and m["failed_solves"] == 0
    assert m["min_distance_m"] < 0.03  # the sphere really came through
    for arm in m["arm_names"]:
        assert m[arm]["rcm_error_m"]["max"] <= RCM_TOL_M
        assert m[arm]["joint_limit_violations"] == 0


# ------------------------------------------------------------ hard safety layer
def test_damper_keeps_safety_distance_with_avoidance_off() -> None:
    """The velocity damper is the hard layer: with the soft avoidance off, the
    Case II sphere still never comes inside the safety distance."""
    m = _metrics("case2_static_obstacle", "tasks.collision_avoidance=false",
                 "scenario.duration_s=5.5")
    assert m["collisions"] == 0
    assert m["min_distance_m"] >= m["safety_distance_m"] - 1e-6
    assert m["failed_solves"] == 0


def test_contact_is_reported_with_everything_off() -> None:
    """Damper and avoidance off: the sphere crosses the path and every step below
    the safety distance is counted."""
    m = _metrics("case2_static_obstacle", "tasks.collision_avoidance=false",
                 "tasks.collision_damper=false", "scenario.duration_s=5.5")
    assert m["collisions"] > 0 and m["min_distance_m"] < m["safety_distance_m"]


def test_tool_tool_contact_is_measured_when_its_rows_are_off() -> None:
    """``collision.tool_tool = false`` removes the tool-tool rows, not the
    measurement: the Case IV tools meet and the contact is counted."""
    m = _metrics("case4_two_tools", "collision.tool_tool=false", "tasks.collision_damper=false")
    assert m["collisions"] > 0
    scene = build_scene(load_scenario(scenario_path("case4_two_tools"),
                                      ["collision.tool_tool=false"]))
    assert any(p.is_tool_tool for p in scene.controller.pairs)


# ------------------------------------------------------------ physical ranges
BASE = tomllib.loads(scenario_path("case2_static_obstacle").read_text())


def _numeric_paths(d: dict, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out: list[tuple[str, ...]] = []
    for k, v in d.items():
        number = isinstance(v, (int, float)) and not isinstance(v, bool)
        numbers = isinstance(v, list) and v and all(isinstance(x, (int, float)) for x in v)
        if isinstance(v, dict):
            out.extend(_numeric_paths(v, prefix + (k,)))
        elif number or numbers:
            out.append(prefix + (k,))
    return out


NUMERIC = _numeric_paths(BASE)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(path=st.sampled_from(NUMERIC),
       exponent=st.integers(4, 308), sign=st.sampled_from([1.0, -1.0]))
def test_absurd_magnitudes_are_refused_with_one_line(path: tuple[str, ...], exponent: int,
                                                     sign: float) -> None:
    """Any numeric field set to +-1e4 .. +-1e308 is refused naming that field, with
    no numpy warning on the way."""
    raw = tomllib.loads(scenario_path("case2_static_obstacle").read_text())
    node = raw
    for key in path[:-1]:
        node = node[key]
    old = node[path[-1]]
    value = sign * 10.0 ** exponent
    node[path[-1]] = [value] * len(old) if isinstance(old, list) else value
    dotted = ".".join(path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        try:
            parse_scenario(raw, "hostile.toml")
        except ScenarioError as exc:
            text = str(exc)
            assert "\n" not in text and text.startswith(f"hostile.toml: {dotted}")
            return
    pytest.fail(f"{dotted} = {value!r} was accepted")


@pytest.mark.parametrize("override", [
    "tasks.manipulability_weight=1e100", "obstacles.ball.radius_m=1e100",
    "obstacles.ball.radius_m=1e300", "obstacles.ball.centre_m=[1e300,0,0]",
    "collision.activation_distance_m=1e100", "collision.activation_distance_m=1000",
    "arms.left.trocar_m=[1e300,0,0]", "scenario.dt_s=0.1",
])
def test_cli_refuses_hostile_values_fast_and_quietly(override: str, tmp_path: Path) -> None:
    """The issue's hostile overrides: exit 2 with one line on stderr, within seconds."""
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "app", "run",
                          str(scenario_path("case2_static_obstacle")),
                          "--out", str(tmp_path), "--quiet", "--set", override],
                         cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "numba" not in ln]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    assert override.split("=")[0] in lines[0]
    assert time.monotonic() - t0 < 30


# ------------------------------------------------------------ nothing can hang
def _direct_controller(**changes: object) -> tuple[HqpController, list[np.ndarray], list]:
    """The Case II controller built from records that skip the loader's ranges."""
    sc = load_scenario(scenario_path("case2_static_obstacle"))
    scene = build_scene(sc)
    tasks = dataclasses.replace(sc.tasks, **{k: v for k, v in changes.items()
                                             if hasattr(sc.tasks, k)})
    col = dataclasses.replace(sc.collision, **{k: v for k, v in changes.items()
                                               if hasattr(sc.collision, k)})
    radius = float(changes.get("radius_m", sc.obstacles[0].radius_m))  # type: ignore[arg-type]
    ctl = HqpController(scene.arms, [np.asarray(a.trocar_m) for a in sc.arms],
                        [SphereShape(radius)], tasks, col, sc.dt_s, ["ball"])
    return ctl, scene.q0, scene.trajectories


@pytest.mark.parametrize("changes", [
    {"manipulability_weight": 1e100}, {"radius_m": 1e100}, {"radius_m": 1e300},
    {"activation_distance_m": 1e100}, {"collision_weight": 1e200},
])
def test_solver_is_bounded_on_values_the_loader_refuses(changes: dict) -> None:
    """Past the loader's ranges the cascade still returns within 1 s per cycle,
    with finite joint velocities, and a failure below the safety level keeps
    the RCM (the higher levels' solution, not a wild motion)."""
    ctl, q, trajectories = _direct_controller(**changes)
    obstacles = [ObstacleSample(np.array([-0.03427, 0.01763, -0.08]), np.zeros(3))]
    for k in range(5):
        targets = [tr.sample(k * ctl.dt_s) for tr in trajectories]
        t0 = time.monotonic()
        res = ctl.step(q, targets, obstacles)
        assert time.monotonic() - t0 < 1.0
        assert all(np.all(np.isfinite(d)) for d in res.dq)
        q = ctl.integrate(q, res.dq)
        ctl.update_kinematics(q)
        for trocar, st_ in zip(ctl.config.trocars_m, ctl.states, strict=True):
            assert rcm_error_m(st_, trocar) < RCM_TOL_M


@pytest.mark.parametrize("offset_rad", [0.5, 1e3, -1e3, 1e300])
def test_a_joint_state_far_outside_its_limits_moves_within_the_velocity_limits(
        offset_rad: float) -> None:
    """A corrupted or hostile joint state far outside the limits: every joint velocity
    stays within its limit (eq. 17's midpoint rule asked 2.5e5 rad/s at 1000 rad off)."""
    ctl, q, trajectories = _direct_controller()
    bad = [qi.copy() for qi in q]
    bad[0][1] += offset_rad
    obstacles = [ObstacleSample(np.array([-0.03427, 0.01763, -0.08]), np.zeros(3))]
    res = ctl.step(bad, [tr.sample(0.0) for tr in trajectories], obstacles)
    dq = np.concatenate(res.dq)
    assert np.all(np.isfinite(dq))
    assert np.all(np.abs(dq) <= ctl.joint_limits.v_max * (1 + 1e-12)), \
        (np.abs(dq) / ctl.joint_limits.v_max).max()


_GOOD = (np.array([-0.03427, 0.01763, -0.08]), np.zeros(3), None, None)


@pytest.mark.parametrize(("field", "value"), [
    (0, np.array([np.nan, 0.0, -0.08])), (0, np.array([0.0, np.inf, -0.08])),
    (1, np.array([0.0, -np.inf, 0.0])), (2, np.full((3, 3), np.nan)),
    (3, np.array([0.0, 0.0, np.nan]))])
def test_an_obstacle_sample_that_is_not_finite_is_refused_by_name(field: int,
                                                                 value: np.ndarray) -> None:
    """A library caller's obstacle at NaN or infinity: the pairs' plan would keep their
    last distances (a NaN never compares as moved), so the step refuses it, naming
    the obstacle; the next finite sample steps as before."""
    ctl, q, trajectories = _direct_controller()
    targets = [tr.sample(0.0) for tr in trajectories]
    fields = list(_GOOD)
    fields[field] = value
    with pytest.raises(ValueError, match=r"obstacles\[0\] \(.+\): not finite"):
        ctl.step(q, targets, [ObstacleSample(*fields)])
    res = ctl.step(q, targets, [ObstacleSample(*_GOOD)])
    assert res.ok and all(np.isfinite(d).all() for d in res.dq)


# ------------------------------------------------------------ insertion range at start
def _with_left_target(tmp_path: Path, position: str) -> Path:
    text = scenario_path("teleop").read_text().replace(
        "position_m = [-0.025, 0.0, -0.08]", f"position_m = {position}")
    path = tmp_path / "start.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize(("position", "words"), [
    ("[-0.025, 0.0, 0.06]", "too shallow"), ("[-0.025, 0.0, -0.33]", "too deep")])
def test_start_outside_insertion_range_is_bad_input(tmp_path: Path, position: str,
                                                    words: str) -> None:
    path = _with_left_target(tmp_path, position)
    with pytest.raises(ScenarioError) as info:
        build_scene(load_scenario(path))
    text = str(info.value)
    assert "\n" not in text and "arms.left.target" in text and words in text


def test_start_inside_insertion_range() -> None:
    scene = build_scene(load_scenario(scenario_path("teleop")))
    ctl, tasks = scene.controller, scene.scenario.tasks
    ctl.update_kinematics(scene.q0)
    for st_, trocar in zip(ctl.states, ctl.config.trocars_m, strict=True):
        assert (tasks.shaft_trocar_min_m <= trocar_arc_length(st_, trocar)
                <= tasks.shaft_trocar_max_m)


# ------------------------------------------------------------ no drift in contact
def test_tool_trapped_in_sphere_does_not_drift(tmp_path: Path) -> None:
    """A sphere centred on the left trocar holds the tool (beta = 1, tracking weight
    0): the tip stays near its target and is not driven to an insertion limit;
    every step is reported as a contact."""
    text = scenario_path("teleop").read_text().replace("duration_s = 3600.0",
                                                       "duration_s = 2.0")
    text = text.replace("centre_m = [0.0, 0.04, -0.09]\nradius_m = 0.01",
                        "centre_m = [-0.05, 0.0, 0.0]\nradius_m = 0.02")
    path = tmp_path / "trapped.toml"
    path.write_text(text)
    sc = load_scenario(path)
    log = run_scenario(sc)
    m = compute_metrics(log)
    assert m["collisions"] == m["steps"]
    assert m["left"]["beta_max"] == 1.0
    assert m["left"]["ee_pos_error_m"]["max"] < 0.03
    assert m["left"]["rcm_error_m"]["max"] <= RCM_TOL_M
    assert m["failed_solves"] == 0


# ------------------------------------------------------------ position first
def _turned_target(mode: str, angle_rad: float) -> tuple[float, float, float]:
    """Hold the left tip's position, ask for an orientation turned by ``angle_rad``
    about the tip's x axis; returns (final position error [m], initial and final
    orientation error [rad]) after 2 s."""
    sc = load_scenario(scenario_path("teleop"), [f'tasks.tracking="{mode}"'])
    scene = build_scene(sc)
    ctl = scene.controller
    q = [qi.copy() for qi in scene.q0]
    ctl.update_kinematics(q)
    T0 = ctl.states[0].T_world_tip
    turned = pin.SE3(T0.rotation @ pin.exp3(np.array([angle_rad, 0.0, 0.0])),
                     T0.translation.copy())
    targets = [TargetSample(turned, np.zeros(6)),
               TargetSample(ctl.states[1].T_world_tip.copy(), np.zeros(6))]
    obstacles = scene.obstacle_samples(0.0)
    first = None
    for _ in range(2000):
        res = ctl.step(q, targets, obstacles)
        assert res.ok, res.message
        first = res.arms[0].ee_rot_error_rad if first is None else first
        q = ctl.integrate(q, res.dq)
    res = ctl.step(q, targets, obstacles)
    return res.arms[0].ee_pos_error_m, first, res.arms[0].ee_rot_error_rad


@pytest.mark.parametrize("angle_deg", [60.0, 146.0, 180.0])
def test_position_first_keeps_the_tip_where_the_hand_is(angle_deg: float) -> None:
    """Whatever orientation is asked, the reachable tip position is held within
    1 mm, and the orientation error is reduced after it."""
    pos, rot0, rot = _turned_target("position_first", math.radians(angle_deg))
    assert pos < 1e-3
    assert rot < rot0


def test_6d_task_trades_position_for_orientation() -> None:
    """The paper's 6D task, for contrast: the unreachable twist costs tip position."""
    pos, _, _ = _turned_target("6d", math.radians(146.0))
    assert pos > 5e-3


# ------------------------------------------------------------ live contact status
def test_live_contact_is_red_whatever_is_switched_off() -> None:
    """Avoidance and damper off, the sphere dragged onto the left tip: the status
    turns red naming the contact within 0.5 s of simulated time."""
    loop = ControlLoop(load_scene(scenario_path("teleop"), ()), InputSlot())
    loop.slot.set_settings(LiveSettings(True, False, 0.03, 0.005, collision_damper=False))
    snap = loop.run_cycles(1)
    tip = snap.arms[0].T_world_tip.translation.copy()
    loop.slot.set_obstacle(0, tip)
    for _ in range(500):
        snap = loop.run_cycles(1)
        status = compose_status(snap, [False, False], "")
        if status.level == "error":
            break
    assert status.level == "error" and "CONTACT" in status.text and "left" in status.text
    assert "damper off" in status.text
