"""Every task Jacobian against central finite differences.

Each check perturbs the nine driven joints (``q[:9]``; ``q[9]`` is the grasp) one
at a time by ``+-H`` and refreshes the kinematics with :meth:`ArmState.update`.

Tolerance.  Central differences have a truncation error ``O(H^2 |f'''|)`` ~ 1e-12
and a rounding error ``O(eps |f| / H)`` ~ 1e-16 * 1 / 1e-6 = 1e-10 for the O(1)
quantities involved (lengths < 1.5 m, angles < pi), so the finite-difference
Jacobian is good to ~1e-9 relative to its largest entry (measured: 1e-10 .. 1e-8).
We accept ``max|J - J_fd| <= 1e-5 max|J|``: four orders of margin over the noise,
yet any wrong sign, factor, frame or transposed block (all O(1) relative errors)
fails by five orders.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial

import numpy as np
import pinocchio as pin
import pytest

from app.geometry.pairs import place_capsules
from app.model.collision import CapsuleShape, tool_capsules
from app.model.robot import ArmModel, build_arm_model
from app.model.state import ArmState
from app.scenario import load_scenario
from app.scenario.obstacles import SphereShape
from app.scenario.scene import Scene, build_scene
from app.tasks import (
    CollisionPair,
    PoseTask,
    manipulability,
    manipulability_gradient,
    rcm_error_m,
    rcm_residual,
    rcm_rows,
)
from tests.support import PANDA_DRIVEN, random_configuration, scenario_path

H = 1e-6
"""Finite-difference step [rad]."""
RTOL = 1e-5
"""Accepted error relative to the largest Jacobian entry (see the module docstring)."""
N_CONFIGS = 12
SEED = 20240611


def fd_jacobian(state: ArmState, q: np.ndarray, f: Callable[[], np.ndarray]) -> np.ndarray:
    """Central differences of ``f()`` (evaluated on ``state``) w.r.t. ``q[:9]``.

    ``state`` is left updated at ``q`` on return.
    """
    cols = []
    for i in range(PANDA_DRIVEN):
        qp, qm = q.copy(), q.copy()
        qp[i] += H
        qm[i] -= H
        state.update(qp)
        fp = np.atleast_1d(np.asarray(f(), dtype=float)).copy()
        state.update(qm)
        fm = np.atleast_1d(np.asarray(f(), dtype=float)).copy()
        cols.append((fp - fm) / (2.0 * H))
    state.update(q)
    return np.column_stack(cols)


def assert_jacobian_close(J: np.ndarray, J_fd: np.ndarray, what: str) -> None:
    """``max|J - J_fd| <= RTOL * max|J|`` (shapes must match)."""
    J = np.atleast_2d(J)
    J_fd = np.atleast_2d(J_fd)
    assert J.shape == J_fd.shape, f"{what}: shape {J.shape} vs finite differences {J_fd.shape}"
    scale = float(np.max(np.abs(J)))
    assert scale > 1e-9, f"{what}: analytic Jacobian is zero"
    err = float(np.max(np.abs(J - J_fd)))
    assert err <= RTOL * scale, f"{what}: max error {err:.3e} vs scale {scale:.3e}"


def _unit_normal_to(s: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A random unit vector normal to the unit vector ``s``."""
    v = np.cross(s, rng.normal(size=3))
    return v / np.linalg.norm(v)


@pytest.fixture(scope="module")
def configs(left_arm: ArmModel) -> list[np.ndarray]:
    """``N_CONFIGS`` seeded configurations uniformly inside the (shrunk) joint limits."""
    rng = np.random.default_rng(SEED)
    return [random_configuration(left_arm, rng) for _ in range(N_CONFIGS)]


@pytest.fixture(scope="module")
def state(left_arm: ArmModel) -> ArmState:
    return ArmState(left_arm)


CONFIG_IDS = list(range(N_CONFIGS))


# ----------------------------------------------------------------------------- RCM
@pytest.mark.parametrize("offset_m", [0.003, 0.08], ids=["near-line", "far-from-line"])
@pytest.mark.parametrize("rows", [1, 2], ids=["distance", "vector"])
@pytest.mark.parametrize("k", CONFIG_IDS)
def test_rcm_jacobian(state: ArmState, configs: list[np.ndarray], k: int, rows: int,
                      offset_m: float) -> None:
    """RCM task: ``d error / dq == jacobian`` for the 1-row and 2-row forms.

    The trocar is put ``offset_m`` off the shaft line (3 mm: near, 8 cm: far), at a
    random depth along the shaft, so the error is non-zero and ``e_hat`` defined.
    """
    q = configs[k]
    rng = np.random.default_rng(SEED + 100 * k + rows)
    state.update(q)
    s, o = state.shaft_axis, state.shaft_origin
    trocar = o + rng.uniform(0.1, 0.3) * s + offset_m * _unit_normal_to(s, rng)
    assert rcm_error_m(state, trocar) == pytest.approx(offset_m, rel=1e-9)
    J, _ = rcm_rows(state, trocar, rows, gain_per_s=10.0)
    assert J.shape == (rows, PANDA_DRIVEN)
    J_fd = fd_jacobian(state, q, lambda: rcm_residual(state, trocar, rows))
    assert_jacobian_close(J, J_fd, f"RCM rows={rows} offset={offset_m}")


def test_rcm_vector_form_norm_is_distance(state: ArmState, configs: list[np.ndarray]) -> None:
    """The 2-row residual's norm equals the 1-row distance (both measure the same RCM error)."""
    rng = np.random.default_rng(SEED + 7)
    for q in configs:
        state.update(q)
        s, o = state.shaft_axis, state.shaft_origin
        trocar = o + 0.2 * s + 0.01 * _unit_normal_to(s, rng)
        one = rcm_residual(state, trocar, rows=1)
        two = rcm_residual(state, trocar, rows=2)
        assert float(np.linalg.norm(two)) == pytest.approx(float(one[0]), rel=1e-9)


# ---------------------------------------------------------------------------- pose
@pytest.mark.parametrize(("lin_m", "ang_rad"), [(1e-4, 1e-3), (0.01, 0.1), (0.05, 0.8)],
                         ids=["near", "far", "very-far"])
@pytest.mark.parametrize("k", CONFIG_IDS)
def test_pose_jacobian(state: ArmState, configs: list[np.ndarray], k: int, lin_m: float,
                       ang_rad: float) -> None:
    """Pose task: ``d error / dq == -jacobian`` (error = log6(X_act^-1 X_des)).

    Targets are the current tip pose moved by a body twist of the given linear and
    angular size (``Jlog6`` is then far from its singularity at pi).
    """
    q = configs[k]
    rng = np.random.default_rng(SEED + 1000 + k)
    state.update(q)
    v = rng.normal(size=3)
    w = rng.normal(size=3)
    xi = np.concatenate([lin_m * v / np.linalg.norm(v), ang_rad * w / np.linalg.norm(w)])
    T_target = state.T_world_tip * pin.exp6(xi)
    # The residual is exactly the body twist that was applied.
    np.testing.assert_allclose(PoseTask.error(state, T_target), xi, atol=1e-12)
    J = PoseTask.jacobian(state, T_target)
    assert J.shape == (6, PANDA_DRIVEN)
    J_fd = fd_jacobian(state, q, lambda: PoseTask.error(state, T_target))
    assert_jacobian_close(-J, J_fd, f"pose lin={lin_m} ang={ang_rad}")


# ------------------------------------------------------------------- manipulability
@pytest.mark.parametrize("k", CONFIG_IDS)
def test_manipulability_gradient(state: ArmState, configs: list[np.ndarray], k: int) -> None:
    """``manipulability_gradient(J_tip_world)`` matches finite differences of ``m(q)``."""
    q = configs[k]
    state.update(q)
    m, grad = manipulability_gradient(state.J_tip_world)
    assert m == pytest.approx(manipulability(state.J_tip_world), rel=1e-12)
    assert m > 1e-6, "random configuration is singular; pick another seed"
    g_fd = fd_jacobian(state, q, lambda: manipulability(state.J_tip_world))
    assert_jacobian_close(grad[None, :], g_fd, "manipulability gradient")


@pytest.mark.parametrize("k", CONFIG_IDS)
def test_manipulability_frame_invariant(state: ArmState, configs: list[np.ndarray],
                                        k: int) -> None:
    """``sqrt(det(J J^T))`` is the same for the LOCAL and the WORLD tip Jacobian.

    The two differ by an SE(3) adjoint (determinant 1), so they agree to rounding
    (relative 1e-12, a few hundred ulps of a 6x6 determinant).
    """
    state.update(configs[k])
    m_local = manipulability(state.J_tip_local)
    m_world = manipulability(state.J_tip_world)
    assert m_local == pytest.approx(m_world, rel=1e-12)
    assert manipulability_gradient(state.J_tip_world)[0] == pytest.approx(m_local, rel=1e-12)


def test_manipulability_zero_at_rank_deficiency() -> None:
    """A rank-deficient Jacobian has m = 0 and a zero gradient (no NaN)."""
    S = np.zeros((6, PANDA_DRIVEN))
    S[3, :] = 1.0  # every joint about the same axis: rank 1
    assert manipulability(S) == 0.0
    m, g = manipulability_gradient(S)
    assert m == 0.0
    assert np.all(g == 0.0)


# ---------------------------------------------------------------- point Jacobian
@pytest.mark.parametrize("frame", ["shaft", "wrist", "jaw"])
@pytest.mark.parametrize("k", CONFIG_IDS)
def test_point_jacobian(state: ArmState, configs: list[np.ndarray], k: int, frame: str) -> None:
    """``ArmState.point_jacobian`` matches finite differences of a body-fixed point."""
    q = configs[k]
    rng = np.random.default_rng(SEED + 2000 + k)
    p_local = rng.uniform(-0.1, 0.1, size=3)

    def placement() -> pin.SE3:
        return {"shaft": state.T_world_shaft, "wrist": state.T_world_wrist,
                "jaw": state.T_world_jaw}[frame]

    def jacobian_lwa() -> np.ndarray:
        return {"shaft": state.J_shaft_lwa, "wrist": state.J_wrist_lwa,
                "jaw": state.J_jaw_lwa}[frame]

    state.update(q)
    T = placement()
    J = state.point_jacobian(jacobian_lwa(), T.translation, T.act(p_local))
    assert J.shape == (3, PANDA_DRIVEN)
    J_fd = fd_jacobian(state, q, lambda: placement().act(p_local))
    assert_jacobian_close(J, J_fd, f"point on {frame}")


# ------------------------------------------------------------ collision: sphere
def _distance_after_placing(state: ArmState, capsules: list[CapsuleShape],
                            pair: CollisionPair) -> float:
    place_capsules(state, capsules)
    return pair.query().distance_m


@pytest.mark.parametrize("where", ["side", "end-cap"])
@pytest.mark.parametrize("capsule", ["shaft", "wrist", "jaw"])
@pytest.mark.parametrize("k", CONFIG_IDS)
def test_capsule_sphere_jacobian(state: ArmState, configs: list[np.ndarray], left_arm: ArmModel,
                                 k: int, capsule: str, where: str) -> None:
    """Capsule-sphere pair: ``d distance / dq == J`` and the obstacle-motion term.

    The sphere sits 5 mm from the capsule surface either beside its axis (witness
    point inside the cylinder part) or beyond its end (on the hemispherical cap),
    so the nearest points are unique.  ``d_dot_ext`` must equal the rate of the
    distance when only the sphere moves.
    """
    q = configs[k]
    rng = np.random.default_rng(SEED + 3000 + 10 * k + len(capsule) + len(where))
    state.update(q)
    capsules = [CapsuleShape(spec) for spec in tool_capsules(left_arm.geometry)]
    place_capsules(state, capsules)
    cap = next(c for c in capsules if c.spec.name == capsule)
    a, b = cap.segment()
    axis = (b - a) / np.linalg.norm(b - a)
    sphere_r = 0.01
    gap = 0.005
    clearance = cap.spec.radius_m + sphere_r + gap
    if where == "side":
        centre = a + rng.uniform(0.2, 0.8) * (b - a) + clearance * _unit_normal_to(axis, rng)
    else:
        direction = axis + 0.3 * _unit_normal_to(axis, rng)
        centre = b + clearance * direction / np.linalg.norm(direction)
    sphere = SphereShape(sphere_r)
    sphere.place(centre)
    pair = CollisionPair(f"left.{capsule}|ball", 0, cap, sphere=sphere, obstacle_index=0)
    v_obstacle = rng.normal(size=3)
    res = pair.evaluate([state], obstacle_velocity=v_obstacle)
    assert res.distance_m == pytest.approx(gap, abs=1e-9)
    assert res.J.shape == (PANDA_DRIVEN,)
    J_fd = fd_jacobian(state, q, partial(_distance_after_placing, state, capsules, pair))
    assert_jacobian_close(res.J[None, :], J_fd, f"{capsule}|sphere ({where})")
    # Obstacle motion: move the sphere along v_obstacle, joints fixed.
    place_capsules(state, capsules)
    sphere.place(centre + H * v_obstacle)
    d_plus = pair.query().distance_m
    sphere.place(centre - H * v_obstacle)
    d_minus = pair.query().distance_m
    sphere.place(centre)
    rate_fd = (d_plus - d_minus) / (2.0 * H)
    assert res.d_dot_ext == pytest.approx(rate_fd, rel=RTOL, abs=RTOL * np.linalg.norm(v_obstacle))


# ------------------------------------------------------------- collision: tool-tool
def _segments_angle_cos(ca: CapsuleShape, cb: CapsuleShape) -> float:
    a0, a1 = ca.segment()
    b0, b1 = cb.segment()
    da = (a1 - a0) / np.linalg.norm(a1 - a0)
    db = (b1 - b0) / np.linalg.norm(b1 - b0)
    return abs(float(da @ db))


def _tool_tool_cases(scene: Scene) -> list[tuple[ArmModel, np.ndarray, np.ndarray]]:
    """(right arm model, q_left, q_right) cases with both tools' capsules apart.

    Six cases near the case-4 start with the right base moved 4.5 cm towards the
    left one, so the jaws are ~5 mm apart and the shafts 2-3 cm (the distances an
    active pair has); six with both arms uniformly at random (tools far apart).
    """
    rng = np.random.default_rng(SEED + 4000)
    left, right = scene.arms
    Tb = right.T_world_base
    closer = build_arm_model(right.name, pin.SE3(Tb.rotation,
                                                 Tb.translation + np.array([-0.045, 0.005, 0.0])))
    out = []
    for _ in range(6):
        qa = scene.q0[0].copy()
        qb = scene.q0[1].copy()
        qa[:PANDA_DRIVEN] += rng.uniform(-0.01, 0.01, PANDA_DRIVEN)
        qb[:PANDA_DRIVEN] += rng.uniform(-0.01, 0.01, PANDA_DRIVEN)
        out.append((closer, qa, qb))
    for _ in range(6):
        out.append((right, random_configuration(left, rng), random_configuration(right, rng)))
    return out


@pytest.fixture(scope="module")
def tool_tool_cases(case4_scene: Scene) -> list[tuple[ArmModel, np.ndarray, np.ndarray]]:
    return _tool_tool_cases(case4_scene)


@pytest.mark.parametrize("k", range(12))
def test_tool_tool_jacobian(arms: list[ArmModel],
                            tool_tool_cases: list[tuple[ArmModel, np.ndarray, np.ndarray]],
                            k: int) -> None:
    """Tool-tool capsule pairs: both arms' column blocks non-zero and equal to FD.

    All 3 x 3 capsule combinations of the left and right tools are checked; a
    combination whose axes are nearly parallel (|cos| > 0.98, nearest points not
    unique) or whose distance is below 1 mm is skipped, and at least one
    combination per configuration must be checked.
    """
    right, qa, qb = tool_tool_cases[k]
    st_a, st_b = ArmState(arms[0]), ArmState(right)
    st_a.update(qa)
    st_b.update(qb)
    caps_a = [CapsuleShape(s) for s in tool_capsules(arms[0].geometry)]
    caps_b = [CapsuleShape(s) for s in tool_capsules(right.geometry)]
    checked = 0
    for ca in caps_a:
        for cb in caps_b:
            place_capsules(st_a, caps_a)
            place_capsules(st_b, caps_b)
            pair = CollisionPair(f"left.{ca.spec.name}|right.{cb.spec.name}", 0, ca,
                                 arm_b=1, capsule_b=cb)
            res = pair.evaluate([st_a, st_b])
            if res.distance_m < 1e-3 or _segments_angle_cos(ca, cb) > 0.98:
                continue
            assert res.J.shape == (2 * PANDA_DRIVEN,)
            J_a, J_b = res.J[:PANDA_DRIVEN], res.J[PANDA_DRIVEN:]
            assert np.linalg.norm(J_a) > 1e-6 and np.linalg.norm(J_b) > 1e-6, pair.label
            # Witness points on the surfaces, |p_b - p_a| = distance.
            assert float(np.linalg.norm(res.p_b - res.p_a)) == pytest.approx(res.distance_m,
                                                                              rel=1e-6)
            J_a_fd = fd_jacobian(st_a, qa, partial(_distance_after_placing, st_a, caps_a, pair))
            place_capsules(st_a, caps_a)
            J_b_fd = fd_jacobian(st_b, qb, partial(_distance_after_placing, st_b, caps_b, pair))
            place_capsules(st_b, caps_b)
            assert_jacobian_close(J_a[None, :], J_a_fd, f"{pair.label}: left columns")
            assert_jacobian_close(J_b[None, :], J_b_fd, f"{pair.label}: right columns")
            checked += 1
    assert checked >= 1, "no capsule combination with unique nearest points"


# -------------------------------------------- collision rows as the controller builds them
@pytest.fixture(scope="module")
def case2_controller_scene() -> Scene:
    """A private case-2 scene (one ball, two tools): its controller is evaluated here."""
    return build_scene(load_scenario(scenario_path("case2_static_obstacle")))


@pytest.mark.parametrize("k", range(4))
def test_controller_pair_rows(case2_controller_scene: Scene, k: int) -> None:
    """``HqpController.evaluate_pairs`` (the batched path the control cycle uses):
    every pair's row over the 18 stacked joints matches finite differences of its
    distance, and ``d_dot_ext`` matches moving the obstacle.

    Configurations: the case-2 start perturbed by up to 0.02 rad per joint, with
    the ball 1 cm from where the jaw would be.
    """
    scene = case2_controller_scene
    ctl = scene.controller
    rng = np.random.default_rng(SEED + 5000 + k)
    q = [qi.copy() for qi in scene.q0]
    for qi in q:
        qi[:PANDA_DRIVEN] += rng.uniform(-0.02, 0.02, PANDA_DRIVEN)
    obstacles = scene.obstacle_samples(0.0)
    obstacles[0].velocity_m_s = rng.normal(size=3) * 0.02
    ctl.update_kinematics(q)
    jaw_tip = ctl.states[0].T_world_tip.translation
    obstacles[0].centre_m = jaw_tip + 0.0175 * _unit_normal_to(ctl.states[0].shaft_axis, rng)
    pairs = ctl.evaluate_pairs(obstacles)
    assert len(pairs) == ctl.n_pairs

    def distances(qs: list[np.ndarray]) -> np.ndarray:
        ctl.update_kinematics(qs)
        return np.array([p.distance_m for p in ctl.evaluate_pairs(obstacles)])

    J_fd = np.zeros((len(pairs), ctl.n))
    for arm in range(len(q)):
        for j in range(PANDA_DRIVEN):
            qp = [qi.copy() for qi in q]
            qm = [qi.copy() for qi in q]
            qp[arm][j] += H
            qm[arm][j] -= H
            J_fd[:, arm * PANDA_DRIVEN + j] = (distances(qp) - distances(qm)) / (2.0 * H)
    # Obstacle motion at fixed joints: distance rate along the ball's velocity.
    ctl.update_kinematics(q)
    v = obstacles[0].velocity_m_s
    centre = obstacles[0].centre_m.copy()
    obstacles[0].centre_m = centre + H * v
    d_plus = np.array([p.distance_m for p in ctl.evaluate_pairs(obstacles)])
    obstacles[0].centre_m = centre - H * v
    d_minus = np.array([p.distance_m for p in ctl.evaluate_pairs(obstacles)])
    obstacles[0].centre_m = centre
    rate_fd = (d_plus - d_minus) / (2.0 * H)
    ctl.config.place_capsules()  # their segments' directions are read below
    checked = 0
    for i, (pair, res) in enumerate(zip(ctl.pairs, pairs, strict=True)):
        assert res.d_dot_ext == pytest.approx(rate_fd[i], rel=RTOL, abs=RTOL * 0.02), pair.label
        if res.distance_m < 1e-3:
            continue
        if pair.capsule_b is not None and _segments_angle_cos(pair.capsule_a,
                                                              pair.capsule_b) > 0.98:
            continue
        assert_jacobian_close(res.J[None, :], J_fd[i:i + 1], pair.label)
        checked += 1
    assert checked >= len(pairs) - 2


def test_grasp_moves_no_tracked_frame(state: ArmState, configs: list[np.ndarray]) -> None:
    """The grasp (``q[9]``) is not a driven joint: it moves neither the tip, shaft,
    wrist nor jaw frame, so leaving it out of every Jacobian is exact."""
    for q in configs[:4]:
        state.update(q)
        before = [T.copy() for T in (state.T_world_tip, state.T_world_shaft,
                                     state.T_world_wrist, state.T_world_jaw)]
        q2 = q.copy()
        q2[9] = 0.6 - q[9]
        state.update(q2)
        after = (state.T_world_tip, state.T_world_shaft, state.T_world_wrist, state.T_world_jaw)
        for a, b in zip(before, after, strict=True):
            np.testing.assert_allclose(a.homogeneous, b.homogeneous, atol=1e-15)
    state.update(configs[0])


@pytest.mark.parametrize("k", CONFIG_IDS)
@pytest.mark.parametrize("ang_rad", [0.0, 5e-5, 5e-4, 2e-3, 0.05, 1.0, 3.0])
def test_compiled_6d_pose_rows(state: ArmState, configs: list[np.ndarray], k: int,
                               ang_rad: float) -> None:
    """The controller's 6D rows (one compiled kernel, ``PoseTask.rows_and_error``):
    ``-J`` against finite differences of the error they return, the error against
    pinocchio's log6, and the rows against pinocchio's ``Jlog6 Ad(M^-1) J`` (to 1e-9,
    to 1e-6 between 1e-4 and 3e-3 rad, where pinocchio's Jlog6 loses digits)."""
    q = configs[k]
    rng = np.random.default_rng(SEED + 2000 + k)
    state.update(q)
    w = rng.normal(size=3)
    xi = np.concatenate([0.01 * rng.normal(size=3), ang_rad * w / np.linalg.norm(w)])
    T_target = state.T_world_tip * pin.exp6(xi)
    nu = rng.normal(size=6) * 0.1
    task = PoseTask(50.0, max_linear_m_s=0.05, max_angular_rad_s=1.0)
    J, rate, e = task.rows_and_error(state, T_target, nu)
    M = state.T_world_tip.actInv(T_target)
    np.testing.assert_allclose(e, pin.log6(M).vector, atol=1e-12)
    Jlog = pin.Jlog6(M)
    tol = 1e-6 if 1e-4 < ang_rad < 3e-3 else 1e-9
    np.testing.assert_allclose(J, Jlog @ M.inverse().action @ state.J_tip_local, atol=tol)
    np.testing.assert_allclose(rate, task.correction(e) + Jlog @ nu, atol=tol)
    J_fd = fd_jacobian(state, q, lambda: task.rows_and_error(state, T_target)[2])
    assert_jacobian_close(-J, J_fd, f"compiled 6D rows ang={ang_rad}")
