"""Compiled kinematics (app.model.kinematics) against pinocchio, the reference."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from app.errors import ModelError
from app.model.kinematics import FRAMES, ChainTables, StackedKinematics
from app.model.robot import ROBOTS, TOOLS, build_arm_model
from app.model.state import ArmState

TOL = 1e-12
_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def _frames(arm) -> tuple[int, int, int, int]:  # type: ignore[no-untyped-def]
    return (arm.shaft_frame, arm.wrist_frame, arm.jaw_frame, arm.tip_frame)


def _random_arm(rng: np.random.Generator, robot: str, tool: str):  # type: ignore[no-untyped-def]
    base = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-np.pi, np.pi, 3)), rng.uniform(-1, 1, 3))
    return build_arm_model(f"arm_{robot}_{tool}", base, robot, tool)


def _check(sk: StackedKinematics, arms: list, qs: list[np.ndarray]) -> float:
    worst = 0.0
    for i, (arm, q) in enumerate(zip(arms, qs, strict=True)):
        data = arm.model.createData()
        pin.computeJointJacobians(arm.model, data, q)
        pin.updateFramePlacements(arm.model, data)
        n = arm.n_driven
        for f, fid in enumerate(_frames(arm)):
            M = data.oMf[fid]
            J = pin.getFrameJacobian(arm.model, data, fid, _LWA)[:, :n]
            worst = max(worst, float(np.abs(M.rotation - sk.R[i, f]).max()),
                        float(np.abs(M.translation - sk.p[i, f]).max()),
                        float(np.abs(J - sk.J_lwa[i, f, :, :n]).max()),
                        float(np.abs(sk.J_lwa[i, f, :, n:]).max(initial=0.0)))
        for frame, got in ((pin.ReferenceFrame.LOCAL, sk.J_tip_local[i]),
                           (pin.ReferenceFrame.WORLD, sk.J_tip_world[i])):
            J = pin.getFrameJacobian(arm.model, data, arm.tip_frame, frame)[:, :n]
            worst = max(worst, float(np.abs(J - got[:, :n]).max()))
    return worst


@pytest.mark.parametrize("robot", sorted(ROBOTS))
@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_matches_pinocchio_at_random_configurations(robot: str, tool: str) -> None:
    rng = np.random.default_rng(hash((robot, tool)) % 2**32)
    arms = [_random_arm(rng, robot, tool), _random_arm(rng, robot, tool)]
    sk = StackedKinematics([ChainTables.of(a.model, _frames(a), a.n_driven) for a in arms])
    for _ in range(100):
        q = np.zeros((len(arms), sk.nq_max))
        qs = []
        for i, a in enumerate(arms):
            lo = np.maximum(a.q_lower, -2 * np.pi)
            hi = np.minimum(a.q_upper, 2 * np.pi)
            qi = rng.uniform(lo - 0.5, hi + 0.5)  # beyond the limits too: any q
            q[i, :a.nq] = qi
            qs.append(qi)
        sk.update(q)
        assert _check(sk, arms, qs) <= TOL


def test_mixed_arms_stack_with_padding() -> None:
    """A Panda (9 driven joints) beside a UR5 (8): the narrower arm's last column is 0."""
    rng = np.random.default_rng(7)
    arms = [_random_arm(rng, "panda", "instrument"), _random_arm(rng, "ur5", "laparoscope"),
            _random_arm(rng, "ur5", "instrument")]
    sk = StackedKinematics([ChainTables.of(a.model, _frames(a), a.n_driven) for a in arms])
    assert sk.width == max(a.n_driven for a in arms)
    for _ in range(50):
        q = np.zeros((3, sk.nq_max))
        qs = [rng.uniform(a.q_lower, a.q_upper) for a in arms]
        for i, qi in enumerate(qs):
            q[i, :len(qi)] = qi
        sk.update(q)
        assert _check(sk, arms, qs) <= TOL


def test_arm_state_reads_the_compiled_kinematics() -> None:
    rng = np.random.default_rng(3)
    arm = _random_arm(rng, "panda", "instrument")
    st = ArmState(arm)
    for _ in range(20):
        q = rng.uniform(arm.q_lower, arm.q_upper)
        st.update(q)
        data = arm.model.createData()
        pin.computeJointJacobians(arm.model, data, q)
        pin.updateFramePlacements(arm.model, data)
        for name, fid in zip(FRAMES, _frames(arm), strict=True):
            T = getattr(st, f"T_world_{name}")
            assert np.abs(T.homogeneous - data.oMf[fid].homogeneous).max() <= TOL
        n = arm.n_driven
        for attr, fid, frame in (("J_tip_local", arm.tip_frame, pin.ReferenceFrame.LOCAL),
                                 ("J_tip_world", arm.tip_frame, pin.ReferenceFrame.WORLD),
                                 ("J_shaft_lwa", arm.shaft_frame, _LWA),
                                 ("J_wrist_lwa", arm.wrist_frame, _LWA),
                                 ("J_jaw_lwa", arm.jaw_frame, _LWA)):
            J = pin.getFrameJacobian(arm.model, data, fid, frame)[:, :n]
            assert getattr(st, attr).shape == (6, n)
            assert np.abs(getattr(st, attr) - J).max() <= TOL


def test_jacobian_against_finite_differences_of_prismatic_and_unaligned_joints() -> None:
    """A chain the shipped arms do not have (unaligned revolute, prismatic joints),
    against pinocchio and against finite differences of the compiled placements."""
    model = pin.Model()
    rng = np.random.default_rng(11)
    parent = 0
    joints = [pin.JointModelRevoluteUnaligned(*(v := rng.normal(size=3)) / np.linalg.norm(v)),
              pin.JointModelPX(), pin.JointModelRZ(),
              pin.JointModelPrismaticUnaligned(*(u := rng.normal(size=3)) / np.linalg.norm(u)),
              pin.JointModelRY()]
    for k, jm in enumerate(joints):
        place = pin.SE3(pin.rpy.rpyToMatrix(*rng.uniform(-1, 1, 3)), rng.uniform(-0.3, 0.3, 3))
        parent = model.addJoint(parent, jm, place, f"j{k}")
    frames = tuple(model.addFrame(pin.Frame(
        f"f{k}", parent, 0, pin.SE3(np.eye(3), rng.uniform(-0.1, 0.1, 3)), pin.FrameType.OP_FRAME))
        for k in range(4))
    sk = StackedKinematics([ChainTables.of(model, frames, model.nv)])
    data = model.createData()
    for _ in range(20):
        q = rng.uniform(-2, 2, model.nq)
        sk.update(q[None, :])
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        for f, fid in enumerate(frames):
            assert np.abs(data.oMf[fid].translation - sk.p[0, f]).max() <= TOL
            J = pin.getFrameJacobian(model, data, fid, _LWA)
            assert np.abs(J - sk.J_lwa[0, f]).max() <= TOL
        p0 = sk.p[0, 3].copy()
        J_lin = sk.J_lwa[0, 3, :3].copy()
        h = 1e-6
        for c in range(model.nv):
            qp = q.copy()
            qp[c] += h
            sk.update(qp[None, :])
            fd = (sk.p[0, 3] - p0) / h
            assert np.abs(fd - J_lin[:, c]).max() < 1e-5


@pytest.mark.parametrize("joint", [pin.JointModelSpherical(), pin.JointModelFreeFlyer(),
                                   pin.JointModelRUBZ(), pin.JointModelPlanar()])
def test_unsupported_joint_is_a_model_error(joint: object) -> None:
    model = pin.Model()
    j = model.addJoint(0, joint, pin.SE3.Identity(), "odd")
    fid = model.addFrame(pin.Frame("f", j, 0, pin.SE3.Identity(), pin.FrameType.OP_FRAME))
    with pytest.raises(ModelError, match="odd|nq"):
        ChainTables.of(model, (fid, fid, fid, fid), model.nv, "left")
