"""The compiled assembly (:mod:`app.control.assembly`) writes exactly what the tasks'
own fills write, on pose rows, manipulability and gains from the per-arm kernels and
their Python wrappers, bit for bit, in every kind of scene.

Each scene runs closed loop for a while (so pairs come near, betas leave 0 and the
limits come into play) and at sampled cycles, and at random joint states around them,
the rows are built both ways from the same kinematics and pairs.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.control.assembly import CompiledAssembly, plan_of
from app.control.configuration import transition_gains
from app.control.controller import HqpController
from app.control.hierarchy import Hierarchy
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from app.tasks.field_of_view import FieldOfView
from app.tasks.hold import Hold
from app.tasks.manipulability import manipulability_gradients
from app.tasks.pose import PoseTask
from tests.support import scenario_path

SCENES = [
    ("bench_worst_case", []),
    ("case3_dynamic_obstacle", ["tasks.tracking=6d"]),
    ("mixed_arms", ["tasks.joint_centering=true"]),
    ("anatomy_camera", []),
    ("case4_two_tools", ["tasks.manipulability=false", "tasks.insertion_limits=false",
                         "tasks.collision_avoidance=false"]),
]


def _python_rows(ctl: HqpController) -> dict[str, np.ndarray]:
    """The rows and configuration outputs as the per-arm wrappers and the tasks' Python
    fills build them."""
    cfg, st, settings = ctl.config, ctl.hierarchy.stacked, ctl.settings
    t = ctl.tasks
    pose = PoseTask(settings.tracking_rate_per_s, t.tracking_max_linear_m_s,
                    t.tracking_max_angular_rad_s)
    rows = pose.split_rows_and_error if cfg.position_first else pose.rows_and_error
    S = np.zeros_like(cfg.manip_grad[:, None, :].repeat(6, axis=1))
    for i, (state, tg) in enumerate(zip(cfg.states, cfg.targets, strict=True)):
        nc = int(cfg.columns.ncol[i])
        cfg.J_pose[i, :, :nc], cfg.rate_pose[i], e = rows(state, tg.T_world_target,
                                                          tg.twist_body)
        cfg.ee_pos_error_m[i] = np.linalg.norm(tg.T_world_target.translation
                                               - state.T_world_tip.translation)
        cfg.ee_rot_error_rad[i] = np.linalg.norm(e[3:])
        S[i, :, :nc] = state.J_tip_world
    cfg.manipulability[:], cfg.manip_grad[:] = manipulability_gradients(S)
    cfg.betas[:], cfg.beta_arm[:], cfg.min_distance_m[:], cfg.min_margin_m[:] = \
        transition_gains(cfg.pair_batch.distance_m, settings.pair_on, cfg.member,
                         t.collision_avoidance, settings.safety_m, settings.activation_m)
    ctl.hierarchy.assemble(cfg, settings)
    return _outputs(ctl) | {"J": st.J.copy(), "b": st.target.copy(), "w": st.weight.copy(),
                            "C": st.C.copy(), "d": st.d.copy()}


def _compiled_rows(ctl: HqpController) -> dict[str, np.ndarray]:
    st = ctl.hierarchy.stacked
    for a in (st.J, st.target, st.weight, st.C, st.d):
        a[...] = np.nan  # every entry the Python side writes must be written again
    ctl.assembly.run(ctl.config, ctl.settings)
    return _outputs(ctl) | {"J": st.J.copy(), "b": st.target.copy(), "w": st.weight.copy(),
                            "C": st.C.copy(), "d": st.d.copy()}


def _outputs(ctl: HqpController) -> dict[str, np.ndarray]:
    cfg = ctl.config
    out = {name: np.array(getattr(cfg, name), copy=True) for name in (
        "J_pose", "rate_pose", "ee_pos_error_m", "ee_rot_error_rad", "manipulability",
        "manip_grad", "betas", "beta_arm", "min_distance_m", "min_margin_m")}
    rcm = ctl._rcm_task
    if rcm is not None:
        out["rcm_error_m"] = rcm.error_m.copy()
    fov = ctl._fov_task
    if fov is not None:
        out["fov_angles"] = fov.angles.copy()
        out["fov_distance_m"] = fov.distance_m.copy()
    return out


def _compare(ctl: HqpController, where: str) -> None:
    ref = _python_rows(ctl)
    got = _compiled_rows(ctl)
    # Entries neither side writes keep the level's zeros (NaN after the compiled run):
    # put the zeros back, in the comparison and in the controller's own rows.
    st = ctl.hierarchy.stacked
    for name, a in (("J", st.J), ("b", st.target), ("w", st.weight), ("C", st.C)):
        got[name][np.isnan(got[name])] = 0.0
        a[np.isnan(a)] = 0.0
    assert not np.isnan(st.d).any()
    for name, value in ref.items():
        if name in ("ee_pos_error_m", "ee_rot_error_rad"):
            # Reported errors, not rows: numpy's norm and the kernel's plain sum of
            # squares may differ in the last bit.
            np.testing.assert_allclose(got[name], value, rtol=4e-16, atol=0.0,
                                       err_msg=f"{name} at {where}")
        else:
            np.testing.assert_array_equal(got[name], value, err_msg=f"{name} at {where}")


@pytest.mark.parametrize(("name", "overrides"), SCENES, ids=[s[0] for s in SCENES])
def test_compiled_rows_are_the_tasks_rows_bit_for_bit(name: str, overrides: list[str]) -> None:
    scene = build_scene(load_scenario(scenario_path(name), overrides))
    ctl = scene.controller
    rng = np.random.default_rng(7)
    q = [qi.copy() for qi in scene.q0]
    compared = 0
    for k in range(600):
        t = k * ctl.dt_s
        targets = [tr.sample(t) for tr in scene.trajectories]
        obstacles = scene.obstacle_samples(t)
        res = ctl.step(q, targets, obstacles)
        if k % 100 == 0:
            _compare(ctl, f"{name} cycle {k}")
            # A random state around this one (limits and pairs somewhere else).
            q_random = [qi + np.concatenate([rng.normal(0.0, 0.2, len(d)),
                                             np.zeros(len(qi) - len(d))])
                        for qi, d in zip(q, res.dq, strict=True)]
            ctl.config.update_kinematics(q_random)
            ctl.config.update_pairs(obstacles)
            ctl.config.set_targets(targets)
            _compare(ctl, f"{name} random state near cycle {k}")
            compared += 2
        q = ctl.integrate(q, res.dq)
    assert compared == 12


def test_the_plan_leaves_unknown_tasks_to_python() -> None:
    """A subclass of a built-in task is filled by its own Python code; every built-in
    one, a camera's field of view included, by the kernel."""

    class MyHold(Hold):
        name = "my_hold"

    scene = build_scene(load_scenario(scenario_path("anatomy_camera")))
    ctl = scene.controller
    plan, python = plan_of(ctl.hierarchy, ctl.config)
    assert python == []
    assert len(plan) == len(ctl.hierarchy.fills())
    assert any(type(item) is FieldOfView for item, _, _ in ctl.hierarchy.fills())
    levels = ctl.hierarchy.levels
    levels[3].tasks = [MyHold()]
    hierarchy = Hierarchy(levels, ctl.config)
    plan, python = plan_of(hierarchy, ctl.config)
    assert [type(item).__name__ for item, _ in python] == ["MyHold"]
    CompiledAssembly(hierarchy, ctl.config)  # builds with a user's task in the plan
