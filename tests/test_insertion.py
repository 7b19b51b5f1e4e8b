"""Insertion limits: the trocar stays on the shaft between the flange and the wrist."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from app.limits.insertion import insertion_rows, trocar_arc_jacobian, trocar_arc_length
from app.model.state import ArmState
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from app.scenario.trajectory import TargetSample
from tests.support import PANDA_DRIVEN, random_configuration, scenario_path


def test_arc_length_jacobian_matches_finite_differences() -> None:
    """``d sigma / dq`` against central differences at seeded random configurations."""
    scene = build_scene(load_scenario(scenario_path("case1_tracking")))
    arm = scene.arms[0]
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    state = ArmState(arm)
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(10):
        q = random_configuration(arm, rng)
        state.update(q)
        J = trocar_arc_jacobian(state, trocar)
        fd = np.zeros(PANDA_DRIVEN)
        for j in range(PANDA_DRIVEN):
            dq = np.zeros(arm.nq)
            dq[j] = h
            state.update(q + dq)
            plus = trocar_arc_length(state, trocar)
            state.update(q - dq)
            minus = trocar_arc_length(state, trocar)
            fd[j] = (plus - minus) / (2 * h)
        state.update(q)
        np.testing.assert_allclose(J, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))


def test_rows_inactive_in_the_middle_and_active_near_a_bound() -> None:
    """Far from both bounds the rows are infinite; near the upper one only it binds."""
    scene = build_scene(load_scenario(scenario_path("case1_tracking")))
    st = scene.controller.states[0]
    st.update(scene.q0[0])
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    sigma = trocar_arc_length(st, trocar)
    assert 0.05 < sigma < 0.25
    assert insertion_rows(st, trocar, 0.03, 0.27, 20.0) is None
    rows = insertion_rows(st, trocar, 0.03, sigma + 0.01, 20.0)
    assert rows is not None
    C, d = rows
    assert d[0] > 1e19 and abs(d[1] - 20.0 * 0.01) < 1e-12
    np.testing.assert_array_equal(C[0], -C[1])


def test_deep_target_cannot_push_the_flange_into_the_body() -> None:
    """A target 0.3 m deeper than the start: the tool follows until the trocar is
    ``shaft_trocar_min_m`` from the tool base (deepest insertion) and stops there."""
    scene = build_scene(load_scenario(scenario_path("teleop")))
    ctl = scene.controller
    q = [qi.copy() for qi in scene.q0]
    T0 = [tr.sample(0.0).T_world_target for tr in scene.trajectories]
    deep = pin.SE3(T0[0].rotation, T0[0].translation + 0.3 * T0[0].rotation[:, 2])
    targets = [TargetSample(deep, np.zeros(6)), TargetSample(T0[1], np.zeros(6))]
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    obstacles = scene.obstacle_samples(0.0)
    sigma_min = scene.scenario.tasks.shaft_trocar_min_m
    sigmas = []
    for _ in range(4000):
        res = ctl.step(q, targets, obstacles)
        assert res.ok, res.message
        q = ctl.integrate(q, res.dq)
        ctl.update_kinematics(q)
        sigmas.append(trocar_arc_length(ctl.states[0], trocar))
        assert res.arms[0].rcm_error_m < 1e-4
    assert min(sigmas) >= sigma_min - 1e-4
    assert sigmas[-1] < sigma_min + 5e-3  # it did go as deep as allowed
