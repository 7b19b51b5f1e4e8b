"""The controller's two compiled calls (:mod:`app.control.compiled_cycle`) give what the
parts' own Python methods give, bit for bit.

Two controllers of the same scene are fed the same inputs closed loop: one steps
(the two calls around coal), the other builds the cycle from its parts
(:meth:`Configuration.update_kinematics`, :meth:`~Configuration.update_pairs`,
:meth:`~Configuration.set_targets`, :meth:`CompiledAssembly.run`,
:meth:`JointLimits.bounds`, :meth:`HierarchicalQP.solve`).  Every cycle the level
rows, the pairs, the box, the per-arm outputs and the joint velocities must be
equal, in scenes with closed-form and coal pairs (meshes, boxes), a camera arm, three
arms and with every pair measured.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies

from app.control.controller import HqpController
from app.geometry.closest import PAIR_COAL
from app.model.state import euler_step
from app.scenario import load_scenario
from app.scenario.scene import Scene, build_scene
from tests.support import scenario_path

SCENES = [
    ("bench_worst_case", [], True),
    ("anatomy_camera", [], True),
    ("shapes_demo", [], True),
    ("three_arms", [], True),
    ("case3_dynamic_obstacle", ["tasks.tracking=6d"], False),
]
CYCLES = 400


def _outputs(ctl: HqpController) -> dict[str, np.ndarray]:
    cfg, st = ctl.config, ctl.hierarchy.stacked
    batch = cfg.pair_batch
    return {"J": st.J, "b": st.target, "w": st.weight, "C": st.C, "d": st.d,
            "distance": batch.distance_m, "p_a": batch.p_a, "p_b": batch.p_b,
            "J_pairs": batch.J, "d_dot_ext": batch.d_dot_ext, "betas": cfg.betas,
            "ee_pos": cfg.ee_pos_error_m, "ee_rot": cfg.ee_rot_error_rad,
            "manip": cfg.manipulability, "min_d": cfg.min_distance_m,
            "R_links": cfg.R_links, "o_links": cfg.o_links, "q_driven": cfg.q_driven,
            "J_shaft": cfg.J_shaft}


def _by_parts(ctl: HqpController, scene: Scene, q: list[np.ndarray], t: float
              ) -> tuple[dict[str, np.ndarray], np.ndarray, np.ndarray, np.ndarray]:
    cfg, settings = ctl.config, ctl.settings
    cfg.update_kinematics(q)
    cfg.update_pairs(scene.obstacle_samples(t), settings.far_m if ctl.coherent_pairs else None)
    cfg.set_targets([tr.sample(t) for tr in scene.trajectories])
    ctl.assembly.run(cfg, settings)
    lower, upper = ctl.joint_limits.bounds(cfg.q_driven, ctl.tasks.joint_limit_gain)
    dq = ctl.hqp.solve(lower, upper, ctl.hierarchy.problems, ctl.hierarchy.stacked).dq
    return {k: v.copy() for k, v in _outputs(ctl).items()}, lower, upper, dq


@pytest.mark.parametrize(("name", "overrides", "coherent"), SCENES,
                         ids=[s[0] for s in SCENES])
def test_the_two_calls_equal_the_parts(name: str, overrides: list[str], coherent: bool) -> None:
    scenario = load_scenario(scenario_path(name), overrides)
    fused, parts = build_scene(scenario), build_scene(scenario)
    fused.controller.coherent_pairs = parts.controller.coherent_pairs = coherent
    if name in ("anatomy_camera", "shapes_demo"):
        assert np.any(fused.controller.config.coherence.kind == PAIR_COAL), name
    q = [qi.copy() for qi in fused.q0]
    for k in range(CYCLES):
        t = k * scenario.dt_s
        want, lower, upper, dq_want = _by_parts(parts.controller, parts, q, t)
        res = fused.controller.step(q, [tr.sample(t) for tr in fused.trajectories],
                                    fused.obstacle_samples(t))
        got = _outputs(fused.controller)
        for key, value in want.items():
            assert np.array_equal(got[key], value, equal_nan=True), f"{name} cycle {k}: {key}"
        cycle = fused.controller._cycle
        assert np.array_equal(cycle.lower, lower) and np.array_equal(cycle.upper, upper)
        assert res.ok
        assert np.array_equal(np.concatenate(res.dq), dq_want), f"{name} cycle {k}: dq"
        q = fused.controller.integrate(q, res.dq)


def test_a_change_of_settings_reaches_the_compiled_calls() -> None:
    """The settings' arrays are gathered again after ``configure``: a wider safety
    distance changes the step at once (the same as a controller built with it)."""
    base = load_scenario(scenario_path("bench_worst_case"))
    wide = load_scenario(scenario_path("bench_worst_case"),
                         ["collision.safety_distance_m=0.012"])
    ctl, old, ref = build_scene(base).controller, build_scene(base), build_scene(wide)
    ctl.configure(collision=ref.controller.collision)
    q = [qi.copy() for qi in ref.q0]
    changed = 0
    for k in range(600):
        t = k * base.dt_s
        targets = [tr.sample(t) for tr in ref.trajectories]
        a = ctl.step(q, targets, ref.obstacle_samples(t))
        b = ref.controller.step(q, targets, ref.obstacle_samples(t))
        c = old.controller.step(q, targets, ref.obstacle_samples(t))
        assert np.array_equal(np.concatenate(a.dq), np.concatenate(b.dq)), k
        changed += not np.array_equal(np.concatenate(a.dq), np.concatenate(c.dq))
        q = ref.controller.integrate(q, b.dq)
    assert changed, "the wider safety distance changed nothing: the test sees no change"


@settings(max_examples=200, deadline=None)
@given(strategies.lists(strategies.tuples(strategies.floats(-10.0, 10.0),
                                         strategies.floats(-1e3, 1e3)), min_size=1, max_size=12),
       strategies.integers(0, 3), strategies.floats(1e-5, 0.1))
def test_the_euler_step_is_numpys_to_the_last_bit(
        joints: list[tuple[float, float]], grasp: int, dt_s: float) -> None:
    """:func:`euler_step` (the controller's ``integrate``) is ``q[:n] += dq * dt``
    exactly, the joints after the driven ones copied."""
    q = np.array([j[0] for j in joints] + [0.01 * k for k in range(grasp)])
    dq = np.array([j[1] for j in joints])
    want = q.copy()
    want[:len(dq)] += dq * dt_s
    got = euler_step(q, dq, dt_s)
    assert np.array_equal(got, want) and got is not q
    assert np.array_equal(q[len(dq):], got[len(dq):])


def test_integrate_refuses_a_velocity_longer_than_the_joints() -> None:
    ctl = build_scene(load_scenario(scenario_path("teleop"))).controller
    q = [a.neutral() for a in ctl.arms]
    with pytest.raises(ValueError, match="dq no longer than q"):
        ctl.integrate(q, [np.zeros(len(qi) + 1) for qi in q])
    with pytest.raises(ValueError, match="one vector each"):
        ctl.integrate(q, [np.zeros((2, 2)) for _ in q])
