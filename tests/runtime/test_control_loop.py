"""The control loop's logic, stepped synchronously with ``run_cycles`` (no viser, no clock)."""

from __future__ import annotations

import gc
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from app.runtime.control_loop import OBSTACLE_FOLLOW_SPEED_M_S, ControlLoop, load_scene
from app.runtime.inputs import InputSlot, LiveSettings, LoadScenario, PoseInput
from app.runtime.snapshot import Snapshot
from app.web.status import ReachMonitor, compose_status
from tests.support import PANDA_DRIVEN, PANDA_GRASP, scenario_path

RCM_TOL_M = 1e-4


@pytest.fixture
def loop() -> ControlLoop:
    """A fresh loop on the default teleoperation scene."""
    return ControlLoop(load_scene(scenario_path("teleop"), ()), InputSlot())


def pose_of(T: pin.SE3, offset_m: np.ndarray) -> PoseInput:
    q = pin.Quaternion(T.rotation)
    return PoseInput(T.translation + offset_m, np.array([q.w, q.x, q.y, q.z]))


def run_until(loop: ControlLoop, done: object, max_cycles: int,
              check: object = None) -> tuple[Snapshot, int]:
    """Step one cycle at a time until ``done(snap)``; ``check(snap)`` after every cycle."""
    snap = loop.snapshot
    for k in range(max_cycles):
        snap = loop.run_cycles(1)
        if check is not None:
            check(snap)  # type: ignore[operator]
        if done(snap):  # type: ignore[operator]
            return snap, k + 1
    return snap, max_cycles


def rcm_ok(snap: Snapshot) -> None:
    for a in snap.arms:
        assert a.rcm_error_m < RCM_TOL_M


def test_initial_snapshot_is_complete(loop: ControlLoop) -> None:
    snap = loop.snapshot
    assert snap.ok and snap.playing and snap.cycle == 0 and snap.epoch == 0
    assert [a.user_target for a in snap.arms] == [False, False]
    assert len(snap.pairs) == len(snap.betas) == loop.snapshot.scene.controller.n_pairs
    for a in snap.arms:
        assert a.ee_pos_error_m < 1e-6 and a.rcm_error_m < 1e-6
        assert np.all(np.isfinite(a.q))


def test_target_drag_moves_tip_and_keeps_rcm(loop: ControlLoop) -> None:
    T0 = loop.snapshot.arms[0].T_world_target
    pose = pose_of(T0, np.array([0.01, 0.0, 0.0]))
    loop.slot.set_target(0, pose)

    def arrived(s: Snapshot) -> bool:
        return bool(np.linalg.norm(s.arms[0].T_world_tip.translation - pose.position_m) < 1e-3)

    snap, cycles = run_until(loop, arrived, 4000, rcm_ok)
    assert arrived(snap), f"tip still {snap.arms[0].ee_pos_error_m * 1e3:.2f} mm away"
    assert snap.arms[0].user_target and not snap.arms[1].user_target
    assert np.allclose(snap.arms[0].T_world_target.translation, pose.position_m)
    assert snap.sim_time_s == pytest.approx((snap.cycle - 1) * 0.001)


def test_grasp_opens_jaws_without_moving_the_tip(loop: ControlLoop) -> None:
    tip0 = loop.snapshot.arms[1].T_world_tip.translation.copy()
    loop.slot.set_grasp(1, 0.4)
    snap = loop.run_cycles(2)
    assert snap.arms[1].q[PANDA_GRASP] == pytest.approx(0.4)
    assert np.allclose(snap.arms[1].T_world_tip.translation, tip0, atol=1e-6)
    loop.slot.set_grasp(1, 5.0)
    snap = loop.run_cycles(1)
    arm = snap.scene.arms[1]
    assert snap.arms[1].q[PANDA_GRASP] == pytest.approx(arm.q_upper[PANDA_GRASP])


def test_obstacle_drag_changes_collision_rows(loop: ControlLoop) -> None:
    snap0 = loop.snapshot
    labels = [p.label for p in snap0.scene.controller.pairs]
    jaw = labels.index("left.jaw|ball")
    d0 = snap0.pairs[jaw].distance_m
    start = snap0.obstacle_centres_m[0].copy()
    goal = snap0.arms[0].T_world_tip.translation + np.array([0.0, 0.018, 0.0])
    loop.slot.set_obstacle(0, goal)
    prev = start
    step_max = OBSTACLE_FOLLOW_SPEED_M_S * 0.001 + 1e-12
    for _ in range(400):
        snap = loop.run_cycles(1)
        c = snap.obstacle_centres_m[0]
        assert np.linalg.norm(c - prev) <= step_max  # continuous, bounded-speed motion
        prev = c
        rcm_ok(snap)
    assert snap.obstacle_user == (True,)
    assert np.allclose(snap.obstacle_centres_m[0], goal)
    assert snap.pairs[jaw].distance_m < d0 - 0.01
    assert snap.betas[jaw] > 0.0 and snap.betas[jaw] > snap0.betas[jaw]
    assert snap.arms[0].min_distance_m > snap.scene.scenario.collision.safety_distance_m * 0.5


def test_pause_play_reset(loop: ControlLoop) -> None:
    loop.run_cycles(10)
    loop.slot.command("pause")
    snap = loop.run_cycles(5)
    assert not snap.playing and snap.cycle == 10
    loop.slot.set_target(0, pose_of(snap.arms[0].T_world_target, np.array([0.0, 0.005, 0.0])))
    loop.slot.command("play")
    snap = loop.run_cycles(50)
    assert snap.playing and snap.cycle == 60 and snap.arms[0].user_target
    loop.slot.command("reset", clear_inputs=True)
    snap = loop.run_cycles(1)
    assert snap.resets == 1 and snap.cycle == 1 and snap.sim_time_s == 0.0
    assert not snap.arms[0].user_target
    assert np.allclose(snap.arms[0].q, snap.scene.q0[0])


def test_live_settings_rebuild_the_controller(loop: ControlLoop) -> None:
    snap = loop.run_cycles(1)
    assert np.all(snap.betas == 0.0)  # nearest pair (jaw-ball) ~36 mm, outside 30 mm
    loop.slot.set_settings(LiveSettings(True, True, 0.06, 0.005))
    snap = loop.run_cycles(2)
    assert snap.betas.max() > 0.0  # inside a 60 mm activation distance
    loop.slot.set_settings(LiveSettings(False, False, 0.03, 0.005))
    snap = loop.run_cycles(2)
    assert snap.settings == LiveSettings(False, False, 0.03, 0.005)
    assert np.all(snap.betas == 0.0)
    loop.slot.set_settings(LiveSettings(True, True, 0.02, 0.005))
    snap = loop.run_cycles(2)
    assert np.all(snap.betas == 0.0)  # ~36 mm is outside a 20 mm activation distance
    loop.slot.set_settings(LiveSettings(True, True, 0.06, 0.03))
    snap = loop.run_cycles(2)
    assert snap.betas.max() > 0.5  # (60 - 36) / (60 - 30) = 0.8
    rcm_ok(snap)


def test_switch_scenario_plays_scripted_obstacle(loop: ControlLoop) -> None:
    loop.slot.command(LoadScenario(scenario_path("case3_dynamic_obstacle")), clear_inputs=True)
    snap = loop.run_cycles(1)
    assert snap.epoch == 1 and snap.scene.scenario.name.startswith("Case III")
    c0 = snap.obstacle_centres_m[0].copy()
    snap = loop.run_cycles(500)
    moved = np.linalg.norm(snap.obstacle_centres_m[0] - c0)
    assert moved == pytest.approx(0.02 * 0.5, rel=0.02)  # 2 cm/s for 0.5 s
    assert snap.obstacle_user == (False,)


def test_bad_scenario_keeps_running_scene(loop: ControlLoop, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario]\nname = 'x'\ndt_s = -1\n")
    loop.slot.command(LoadScenario(bad))
    snap = loop.run_cycles(3)
    assert snap.epoch == 0 and "bad.toml" in snap.notice and snap.ok
    assert compose_status(snap, [False, False], "").text == snap.notice


def test_unreachable_target_is_followed_within_rcm_and_limits(loop: ControlLoop) -> None:
    T0 = loop.snapshot.arms[0].T_world_target
    # The jaw turned back towards the trocar: beyond the wrist's +-80 deg.
    flipped = pin.SE3(T0.rotation @ pin.exp3(np.array([np.pi, 0.0, 0.0])), T0.translation)
    goal = pose_of(flipped, np.zeros(3))
    loop.slot.set_target(0, goal)
    monitor = ReachMonitor()
    arm = loop.snapshot.scene.arms[0]

    def limits_ok(s: Snapshot) -> None:
        rcm_ok(s)
        q = s.arms[0].q[:PANDA_DRIVEN]
        assert np.all(q >= arm.q_lower[:PANDA_DRIVEN] - 1e-6)
        assert np.all(q <= arm.q_upper[:PANDA_DRIVEN] + 1e-6)

    def flagged(s: Snapshot) -> bool:
        return monitor.update(s)[0]

    snap, _ = run_until(loop, flagged, 15000, limits_ok)
    assert flagged(snap)
    a = snap.arms[0]
    assert a.ee_pos_error_m > 1e-3 or a.ee_rot_error_rad > 1e-2
    status = compose_status(snap, monitor.update(snap), "")
    assert status.level == "warning" and "left target unreachable" in status.text
    assert np.allclose(snap.arms[0].T_world_target.translation, goal.position_m)


def test_slowest_step_is_traced(loop: ControlLoop) -> None:
    """The statistics name the window's slowest step with its CPU time and solves, and
    that step is the one behind ``step_ms_max``."""
    loop.run_cycles(200)
    stats = loop._compute_stats()
    trace = stats.slowest_step
    assert trace.startswith("cycle ") and "ms CPU" in trace and "QP solves" in trace
    wall_ms = float(trace.split(": ")[1].split(" ms wall")[0])
    assert wall_ms == pytest.approx(stats.step_ms_max, abs=1e-3)


def test_a_collection_inside_the_slowest_step_is_told(loop: ControlLoop) -> None:
    """A garbage collection inside a step (the collector's clock of the control thread)
    is told in the trace of the slowest step, with its share of the wall time."""
    loop.run_cycles(200)
    controller = loop.driver.controller
    step = controller.step

    def step_with_a_collection(*args: object) -> object:
        junk = [[k] for k in range(200_000)]  # something to scan
        gc.collect()
        del junk
        return step(*args)  # type: ignore[arg-type]

    controller.step = step_with_a_collection  # type: ignore[method-assign]
    try:
        loop.run_cycles(1)
    finally:
        del controller.step
    trace = loop._compute_stats().slowest_step
    wall_ms = float(trace.split(": ")[1].split(" ms wall")[0])
    gc_ms = float(trace.split(" ms wall (")[1].split(" ms of it the garbage collector's)")[0])
    assert 0.0 < gc_ms <= wall_ms, trace
