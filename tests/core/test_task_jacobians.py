"""Every task's and limit's rows against finite differences of its own quantity.

Generic over the hierarchy: for every task and limit object of the controller's
levels (:meth:`app.control.hierarchy.Hierarchy.tasks`), the rows it fills must be the
Jacobian of the quantity its :meth:`value` returns, ``J = ds/dq``, column by column
over every arm's driven joints (central differences).  Run on arms of different
models and joint counts (Panda 7 + 2, UR5 6 + 2), both tracking modes, with every
task switched on (joint centering included) and obstacles and tools close
enough that every collision pair has a well-defined normal.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from app.control.controller import HqpController
from app.control.settings import (
    CameraConfig,
    CollisionConfig,
    ObstacleSample,
    TargetSample,
    TaskConfig,
)
from app.model.robot import build_arm_model
from app.scenario.obstacles import SphereShape
from app.scenario.trajectory import rotation_from_rpy

STEP_RAD = 1e-6


def _scene(robots: tuple[str, ...], tracking: str, seed: int,  # type: ignore[no-untyped-def]
           camera: bool = False):
    """Arms on a circle around the origin, tools pointing at it, trocars on the shafts,
    one sphere near each jaw; random joints near each robot's ready posture.  With
    ``camera`` the last arm carries a 30 deg laparoscope following the others."""
    rng = np.random.default_rng(seed)
    k = len(robots)
    arms = []
    for i, robot in enumerate(robots):
        yaw = 2.0 * np.pi * i / k
        base = pin.SE3(rotation_from_rpy((0.0, 0.0, yaw + np.pi)),
                       np.array([0.55 * np.cos(yaw), 0.55 * np.sin(yaw), -0.45]))
        scope = camera and i == k - 1
        arms.append(build_arm_model(f"arm{i}", base, robot,
                                    "laparoscope" if scope else "instrument",
                                    0.5236 if scope else 0.0))
    q = []
    for a in arms:
        qi = a.neutral()
        qi[:a.n_driven] += rng.uniform(-0.2, 0.2, a.n_driven)
        q.append(np.clip(qi, a.q_lower + 0.05, a.q_upper - 0.05))
    tasks = TaskConfig(tracking=tracking, joint_centering=True, manipulability=True,
                       collision_avoidance=True, collision_damper=True, insertion_limits=True)
    # Distances as large as the tools' spread so that every pair is active.
    collision = CollisionConfig(activation_distance_m=5.0, safety_distance_m=0.001,
                                damper_influence_distance_m=5.0, damper_xi_m_s=0.05)
    probe = HqpController(arms, [np.zeros(3)] * k, [], tasks, collision, 0.001)
    probe.update_kinematics(q)
    trocars = [st.T_world_shaft.act(np.array([0.0, 0.0, 0.15 + 0.01 * i]))
               + rng.normal(0.0, 0.002, 3) for i, st in enumerate(probe.states)]
    spheres = [st.T_world_jaw.translation + rng.normal(0.0, 0.02, 3) + [0.0, 0.0, 0.03]
               for st in probe.states]
    cameras = ([CameraConfig(k - 1, tuple(range(k - 1)), dead_zone_rad=0.0, margin_rad=0.5)]
               if camera else None)
    ctl = HqpController(arms, trocars, [SphereShape(0.01) for _ in spheres], tasks, collision,
                        0.001, [f"ball{i}" for i in range(k)], cameras=cameras)
    obstacles = [ObstacleSample(c, rng.normal(0.0, 0.05, 3), None, rng.normal(0.0, 0.5, 3))
                 for c in spheres]
    targets = [TargetSample(st.T_world_tip * pin.exp6(rng.normal(0.0, 0.05, 6)), np.zeros(6))
               for st in probe.states]
    return ctl, q, targets, obstacles


def _update(ctl: HqpController, q, targets, obstacles) -> None:  # type: ignore[no-untyped-def]
    ctl.config.update(q, targets, obstacles)
    ctl.assembly.run(ctl.config, ctl.settings)


@pytest.mark.parametrize(("robots", "camera"), [
    (("panda",), False), (("panda", "panda"), False), (("panda", "ur5", "panda"), False),
    (("ur5", "ur5", "panda", "ur5"), False), (("panda", "panda", "ur5"), True)])
@pytest.mark.parametrize("tracking", ["position_first", "6d"])
@pytest.mark.parametrize("seed", [0, 1])
def test_every_task_row_is_the_jacobian_of_its_value(robots: tuple[str, ...], camera: bool,
                                                     tracking: str, seed: int) -> None:
    """A task whose rows act on some arms only (``columns``, the camera's field of
    view) is compared on those columns, and its other columns must be zero."""
    ctl, q, targets, obstacles = _scene(robots, tracking, seed, camera)
    _update(ctl, q, targets, obstacles)
    names = [t.name for t in ctl.hierarchy.tasks()]
    assert {"rcm", "tracking", "collision", "hold", "manipulability", "joint_centering",
            "velocity_damper", "insertion"} <= set(names)
    assert ("orientation" in names) == (tracking == "position_first")
    assert ("field_of_view" in names) == camera
    cols = ctl.columns
    assert cols.n == sum(a.n_driven for a in ctl.arms)
    checked = 0
    for task in ctl.hierarchy.tasks():
        J = ctl.hierarchy.rows_of(task.name)[0].copy()
        fd = np.zeros_like(J)
        for i, arm in enumerate(ctl.arms):
            for j in range(arm.n_driven):
                values = []
                for sign in (1.0, -1.0):
                    qp = [x.copy() for x in q]
                    qp[i][j] += sign * STEP_RAD
                    _update(ctl, qp, targets, obstacles)
                    values.append(task.value(ctl.config, ctl.settings))
                fd[:, int(cols.col0[i]) + j] = (values[0] - values[1]) / (2.0 * STEP_RAD)
        _update(ctl, q, targets, obstacles)
        scale = max(1.0, float(np.abs(J).max(initial=0.0)))
        own = getattr(task, "columns", None)
        if own is not None:
            cols_own = own(ctl.config)
            others = np.setdiff1d(np.arange(cols.n), cols_own)
            assert np.all(J[:, others] == 0.0), task.name
            J, fd = J[:, cols_own], fd[:, cols_own]
        np.testing.assert_allclose(J, fd, atol=2e-5 * scale, rtol=0,
                                   err_msg=f"{task.name} rows vs finite differences")
        checked += J.shape[0]
    assert checked == sum(s.n_objective + s.n_inequality for s in ctl.specs)


def test_obstacle_motion_term_is_the_witness_point_velocity() -> None:
    """``d_dot_ext = n . (v + w x (p_b - c))``: the distance's rate when the obstacle
    moves rigidly (translation and rotation about its centre) with the arms still."""
    ctl, q, targets, obstacles = _scene(("panda", "ur5"), "6d", 3)
    _update(ctl, q, targets, obstacles)
    batch = ctl.config.batch
    assert batch is not None
    h = 1e-6
    # Move each obstacle's surface: a sphere turned about its centre is the same set, so
    # the rotation enters through the witness point only -- compare with the formula.
    for k, ob in enumerate(obstacles):
        rows = [p for p, pair in enumerate(ctl.pairs) if pair.obstacle_index == k]
        moved = [dataclasses.replace(o) for o in obstacles]
        moved[k] = ObstacleSample(ob.centre_m + h * ob.velocity_m_s, ob.velocity_m_s)
        ctl.config.update_pairs(moved)
        d_plus = ctl.config.batch.distance_m[rows].copy()
        moved[k] = ObstacleSample(ob.centre_m - h * ob.velocity_m_s, ob.velocity_m_s)
        ctl.config.update_pairs(moved)
        d_minus = ctl.config.batch.distance_m[rows].copy()
        ctl.config.update_pairs(obstacles)
        n = batch.p_b[rows] - batch.p_a[rows]
        n /= np.linalg.norm(n, axis=1)[:, None]
        w = ob.angular_velocity_rad_s
        r = batch.p_b[rows] - ob.centre_m
        spin = np.einsum("ij,ij->i", n, np.cross(w, r))
        np.testing.assert_allclose(batch.d_dot_ext[rows] - spin, (d_plus - d_minus) / (2 * h),
                                   atol=1e-6)
        # For a sphere the witness point's spin is tangential: no distance change.
        np.testing.assert_allclose(spin, 0.0, atol=1e-9)


def test_joint_centering_moves_joints_towards_the_middle_only_in_free_directions() -> None:
    """With only the posture task below the hierarchy's tasks, the joints approach the
    middle of their ranges while the RCM and the tip stay where they are."""
    ctl, q, targets, obstacles = _scene(("panda", "ur5"), "position_first", 4)
    far = [ObstacleSample(np.full(3, 10.0), np.zeros(3)) for _ in obstacles]
    tasks = dataclasses.replace(ctl.tasks, manipulability=False,
                                joint_centering_weight=1e-2, joint_centering_gain_per_s=5.0)
    trocars = [t.copy() for t in ctl.config.trocars_m]
    ctl = HqpController(ctl.arms, trocars, [SphereShape(0.01)] * len(far), tasks,
                        CollisionConfig(), 0.001)
    ctl.update_kinematics(q)
    # Start with the trocar on the shaft and the targets at the tips.
    tips = [TargetSample(st.T_world_tip.copy(), np.zeros(6)) for st in ctl.states]
    for i, st in enumerate(ctl.states):
        ctl.config.trocars_m[i] = st.T_world_shaft.act(np.array([0.0, 0.0, 0.15]))
    middle = np.concatenate([0.5 * (a.q_lower + a.q_upper)[:a.n_driven] for a in ctl.arms])
    half = np.concatenate([0.5 * (a.q_upper - a.q_lower)[:a.n_driven] for a in ctl.arms])

    def offset(qs: list[np.ndarray]) -> float:
        qd = np.concatenate([x[:a.n_driven] for x, a in zip(qs, ctl.arms, strict=True)])
        return float(np.linalg.norm((qd - middle) / half))

    start = offset(q)
    for _ in range(2000):
        res = ctl.step(q, tips, far)
        assert res.ok, res.message
        q = ctl.integrate(q, res.dq)
    res = ctl.step(q, tips, far)
    assert offset(q) < start - 1e-3
    for a in res.arms:
        assert a.rcm_error_m < 1e-5 and a.ee_pos_error_m < 1e-5
