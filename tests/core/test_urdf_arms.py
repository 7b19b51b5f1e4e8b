"""Any serial arm from a URDF: the built-in xArm7, a scenario's own arm URDF
(``arms.<name>.urdf``) and tool URDF (``tool_urdf``), and every broken file as a
one-line exit-2 error.

The 7-DOF arm that is not shipped anywhere is generated here: random link offsets and
random joint axes (:func:`chain_urdf`), written to ``tmp_path`` and loaded through a
scenario file like a user's.  Everything is real: pinocchio models, the solver, the
scenario loader and the command line; nothing is mocked.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import main
from app.errors import ScenarioError
from app.model.robot import (
    ArmModel,
    RobotKind,
    build_arm_model,
    robots_dir,
    urdf_robot_kind,
)
from app.model.state import ArmState
from app.model.urdf import read_arm
from app.scenario import load_scenario, parse_scenario, scenario_to_dict, scenario_warnings
from app.scenario.scene import build_arms, build_scene, find_initial_configuration
from app.sim.metrics import compute_metrics
from app.sim.runner import run_scenario
from app.tasks import PoseTask, rcm_residual, rcm_rows
from app.web import meshes
from tests.support import scenario_path

H = 1e-6
"""Finite-difference step [rad] (tests/core/test_jacobians.py: its error analysis)."""
RTOL = 1e-5
FIXTURE = [HealthCheck.function_scoped_fixture]
"""tmp_path is shared by a property's examples: each writes its own file names."""
RCM_MAX_M = 1e-4
"""The brief: RCM error at most 0.1 mm during a closed loop."""


# ------------------------------------------------------------ generated arms


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def chain_urdf(rng: np.random.Generator, n: int = 7, *, mesh: str | None = None,
               continuous: tuple[int, ...] = (), prismatic: tuple[int, ...] = (),
               mimic: int | None = None, extra: str = "") -> str:
    """A serial arm of ``n`` revolute joints: link offsets of 0.10-0.22 m in random
    directions, random unit axes, limits +-2.8 rad, 2-3 rad/s; links ``link0`` (the
    root) .. ``link<n>`` and a fixed ``flange`` on the last (random orientation).

    ``mesh``: every link's visual is that mesh file, its collision a cylinder;
    ``continuous``: those joints (1-based) are continuous; ``mimic``: that joint
    mimics the one before it; ``prismatic``: those joints slide along their axis
    (+-0.1 m, 0.2-0.3 m/s); ``extra``: XML appended inside ``<robot>``.
    """
    parts = ['<?xml version="1.0"?>', '<robot name="generated">']
    for i in range(n + 1):
        visual = ""
        if mesh is not None:
            visual = (f'<visual><geometry><mesh filename="{mesh}"/></geometry></visual>'
                      '<collision><geometry><cylinder radius="0.04" length="0.1"/>'
                      '</geometry></collision>')
        parts.append(f'<link name="link{i}">{visual}</link>')
    for i in range(1, n + 1):
        offset = rng.uniform(0.10, 0.22) * _unit(rng) if i > 1 else np.array([0, 0, 0.15])
        axis = _unit(rng)
        kind = ("continuous" if i in continuous else "prismatic" if i in prismatic
                else "revolute")
        limit = (f'<limit effort="10" velocity="{rng.uniform(2.0, 3.0):.3f}"/>'
                 if kind == "continuous" else
                 f'<limit lower="-0.1" upper="0.1" effort="10" '
                 f'velocity="{rng.uniform(0.2, 0.3):.3f}"/>' if kind == "prismatic" else
                 f'<limit lower="-2.8" upper="2.8" effort="10" '
                 f'velocity="{rng.uniform(2.0, 3.0):.3f}"/>')
        mim = f'<mimic joint="j{i - 1}" multiplier="1"/>' if mimic == i else ""
        parts.append(
            f'<joint name="j{i}" type="{kind}"><parent link="link{i - 1}"/>'
            f'<child link="link{i}"/><origin xyz="{offset[0]:.5f} {offset[1]:.5f} '
            f'{offset[2]:.5f}" rpy="0 0 0"/><axis xyz="{axis[0]:.5f} {axis[1]:.5f} '
            f'{axis[2]:.5f}"/>{limit}{mim}</joint>')
    rpy = rng.uniform(-math.pi, math.pi, size=3)
    parts.append('<link name="flange"/>')
    parts.append(f'<joint name="flange_joint" type="fixed"><parent link="link{n}"/>'
                 f'<child link="flange"/><origin xyz="0 0 0.05" '
                 f'rpy="{rpy[0]:.5f} {rpy[1]:.5f} {rpy[2]:.5f}"/></joint>')
    parts.append(extra)
    parts.append("</robot>")
    return "\n".join(parts)


def _well_conditioned(arm: ArmModel, trocar: np.ndarray) -> float:
    """Smallest singular value of the RCM (2 rows) and tip pose (6 rows) Jacobian at the
    arm's ready posture, normalised by the largest."""
    state = ArmState(arm)
    state.update(arm.neutral())
    J = np.vstack([rcm_rows(state, trocar, rows=2)[0],
                   PoseTask.jacobian(state, state.T_world_tip)])
    s = np.linalg.svd(J, compute_uv=False)
    return float(s[-1] / s[0])


def generated_arm(tmp_path: Path, seed: int, **kwargs: object) -> tuple[Path, dict]:
    """A well-conditioned generated 7-DOF arm written to ``tmp_path`` and the
    ``[arms.gen]`` table of a scenario that runs a 10 mm circle under its trocar.

    The ready posture is random; the trocar sits 0.18 m down the straight tool's shaft
    at that posture and the circle lies around the tip, normal to the shaft, so the
    start is in reach whatever the chain (with prismatic joints, the tip keeps its
    orientation at the ready posture).  Chains whose RCM + pose Jacobian is near
    singular there are skipped (the next seed is tried).
    """
    rng = np.random.default_rng(seed)
    for _ in range(50):
        path = tmp_path / f"arm_{seed}.urdf"
        path.write_text(chain_urdf(rng, **kwargs))  # type: ignore[arg-type]
        ready = tuple(float(x) * (0.05 / 1.2 if k + 1 in kwargs.get("prismatic", ()) else 1.0)
                      for k, x in enumerate(rng.uniform(-1.2, 1.2, size=7)))
        kind = urdf_robot_kind(path, "flange", ready_rad=ready)
        arm = build_arm_model("gen", pin.SE3.Identity(), kind)
        state = ArmState(arm)
        state.update(arm.neutral())
        s, o = state.shaft_axis, state.shaft_origin
        trocar = o + 0.18 * s
        if _well_conditioned(arm, trocar) > 0.02:
            tip = state.T_world_tip.translation
            table = {"urdf": path.name, "mount_frame": "flange", "ready_rad": list(ready),
                     "base_position_m": [0.0, 0.0, 0.0], "trocar_m": trocar.tolist(),
                     "target": {"kind": "circle", "centre_m": tip.tolist(),
                                "radius_m": 0.01, "period_s": 2.0, "normal": s.tolist()}}
            if kwargs.get("prismatic"):  # less roll to spare: the ready tip's orientation
                table["target"]["rpy_rad"] = pin.rpy.matrixToRpy(
                    state.T_world_tip.rotation).tolist()
            return path, table
    raise AssertionError(f"seed {seed}: no well-conditioned chain in 50 draws")


def write_scenario(folder: Path, arms: dict[str, dict], *, duration_s: float = 2.0,
                   tasks: str = "") -> Path:
    """A scenario file in ``folder`` with the given arm tables (TOML written by hand)."""
    lines = ["[scenario]", 'name = "urdf arms"', "dt_s = 0.001", f"duration_s = {duration_s}",
             "[tasks]", "manipulability = true", tasks]
    for name, table in arms.items():
        lines.append(f"[arms.{name}]")
        target = table.get("target")
        for key, value in table.items():
            if key != "target":
                lines.append(f"{key} = {_toml(value)}")
        if target is not None:
            lines.append(f"[arms.{name}.target]")
            lines += [f"{k} = {_toml(v)}" for k, v in target.items()]
    path = folder / "scenario.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _toml(value: object) -> str:
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    return repr(float(value)) if isinstance(value, float) else str(value)


XARM_LEFT = {"robot": "xarm7", "base_position_m": [-0.5, 0.0, -0.25],
             "trocar_m": [-0.05, 0.0, 0.0],
             "target": {"kind": "fixed", "position_m": [-0.01, 0.0, -0.08]}}


# ------------------------------------------------------------ the built-in xArm7


def test_xarm7_ready_posture_points_the_flange_down() -> None:
    """The ready posture puts link_eef 0.40 m ahead of and above the base, z at the
    floor (the initial IK's seed: a flange that points up would have to turn over)."""
    arm = build_arm_model("x", pin.SE3.Identity(), "xarm7")
    assert (arm.n_arm, arm.n_driven, arm.nq) == (7, 9, 10)
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, arm.neutral())
    T = data.oMf[arm.model.getFrameId("link_eef")]
    np.testing.assert_allclose(T.rotation[:, 2], [0.0, 0.0, -1.0], atol=1e-4)
    np.testing.assert_allclose(T.translation, [0.40, 0.0, 0.40], atol=2e-4)
    # The tool hangs on that flange: its shaft points down too.
    np.testing.assert_allclose(data.oMf[arm.shaft_frame].rotation[:, 2], [0, 0, -1], atol=1e-4)
    # Limits and speeds come from the URDF.
    np.testing.assert_allclose(arm.v_max[:7], 3.14)
    assert arm.q_lower[1] == pytest.approx(-2.059) and arm.q_upper[3] == pytest.approx(3.927)
    assert all(arm.q_lower[k] < arm.neutral()[k] < arm.q_upper[k] for k in range(7))


def test_xarm7_links_have_their_meshes() -> None:
    arm = build_arm_model("x", pin.SE3.Identity(), "xarm7")
    links = meshes.arm_link_meshes(arm)
    assert [m.frame for m in links] == ["link_base"] + [f"link{i}" for i in range(1, 8)]
    assert all(m.glb[:4] == b"glTF" and m.vertices > 1000 for m in links)


def _fd_columns(state: ArmState, q: np.ndarray, f) -> np.ndarray:  # type: ignore[no-untyped-def]
    cols = []
    for i in range(state.arm.n_driven):
        qp, qm = q.copy(), q.copy()
        qp[i] += H
        qm[i] -= H
        state.update(qp)
        fp = np.atleast_1d(f()).copy()
        state.update(qm)
        fm = np.atleast_1d(f()).copy()
        cols.append((fp - fm) / (2 * H))
    state.update(q)
    return np.column_stack(cols)


def _close(J: np.ndarray, J_fd: np.ndarray, what: str) -> None:
    assert J.shape == J_fd.shape, what
    scale = float(np.max(np.abs(J)))
    assert scale > 1e-9, what
    err = float(np.max(np.abs(J - J_fd)))
    assert err <= RTOL * scale, f"{what}: max error {err:.3e} vs scale {scale:.3e}"


def check_jacobians(arm: ArmModel, rng: np.random.Generator, configs: int = 4) -> None:
    """The tip pose, RCM (both forms) and tool-frame point Jacobians of ``arm`` against
    central finite differences at random configurations inside the limits."""
    state = ArmState(arm)
    lo = np.maximum(arm.q_lower, -3.0) + 0.05
    hi = np.minimum(arm.q_upper, 3.0) - 0.05
    for _ in range(configs):
        q = rng.uniform(lo, np.maximum(hi, lo))
        state.update(q)
        s, o = state.shaft_axis, state.shaft_origin
        normal = np.cross(s, _unit(rng))
        trocar = o + 0.2 * s + 0.01 * normal / np.linalg.norm(normal)
        for rows in (1, 2):
            _close(rcm_rows(state, trocar, rows, gain_per_s=10.0)[0],
                   _fd_columns(state, q, lambda r=rows, t=trocar: rcm_residual(state, t, r)),
                   f"{arm.name} RCM rows={rows}")
        T_target = state.T_world_tip * pin.exp6(np.r_[0.01 * _unit(rng), 0.1 * _unit(rng)])
        _close(-PoseTask.jacobian(state, T_target),
               _fd_columns(state, q, lambda T=T_target: PoseTask.error(state, T)),
               f"{arm.name} pose")
        for name in ("shaft", "wrist", "jaw"):
            J_frame = getattr(state, f"J_{name}_lwa")
            T = getattr(state, f"T_world_{name}")
            p_local = rng.uniform(-0.05, 0.05, size=3)
            point = T.act(p_local)
            _close(state.point_jacobian(J_frame, T.translation, point),
                   _fd_columns(state, q, lambda n=name, p=p_local:
                               getattr(state, f"T_world_{n}").act(p)),
                   f"{arm.name} {name} point")


def test_xarm7_jacobians_match_finite_differences() -> None:
    base = pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.7), np.array([-0.5, 0.1, -0.25]))
    check_jacobians(build_arm_model("x", base, "xarm7"), np.random.default_rng(7), configs=8)


@settings(max_examples=10, deadline=None, suppress_health_check=FIXTURE)
@given(seed=st.integers(0, 2**32 - 1))
def test_generated_chain_jacobians_match_finite_differences(tmp_path: Path, seed: int) -> None:
    """Any chain of random link offsets and random axes: its model, read from the URDF
    through the app's checks, has the Jacobians of its own kinematics."""
    rng = np.random.default_rng(seed)
    path = tmp_path / f"chain_{seed}.urdf"
    path.write_text(chain_urdf(rng, continuous=(7,)))
    kind = urdf_robot_kind(path, "flange", mount_xyz_m=(0.0, 0.01, 0.02),
                           mount_rpy_rad=(0.0, 0.1, 0.0))
    arm = build_arm_model("g", pin.SE3(np.eye(3), rng.uniform(-0.5, 0.5, size=3)), kind)
    assert (arm.n_arm, arm.n_driven) == (7, 9)
    # The continuous joint is bounded to +-pi; the others keep the URDF's +-2.8.
    assert (arm.q_lower[6], arm.q_upper[6]) == (-math.pi, math.pi)
    np.testing.assert_allclose(arm.q_upper[:6], 2.8)
    check_jacobians(arm, rng, configs=2)


@settings(max_examples=5, deadline=None, suppress_health_check=FIXTURE)
@given(seed=st.integers(0, 2**32 - 1))
def test_a_chain_with_prismatic_joints_has_the_jacobians_of_its_kinematics(
        tmp_path: Path, seed: int) -> None:
    """Prismatic joints in the chain (joints 3 and 6 slide): the same Jacobian checks;
    their ranges and speeds [m, m/s] are the URDF's."""
    rng = np.random.default_rng(seed)
    path = tmp_path / f"slide_{seed}.urdf"
    path.write_text(chain_urdf(rng, prismatic=(3, 6)))
    kind = urdf_robot_kind(path, "flange")
    arm = build_arm_model("p", pin.SE3(np.eye(3), rng.uniform(-0.5, 0.5, size=3)), kind)
    assert (arm.n_arm, arm.n_driven) == (7, 9)
    names = [str(arm.model.names[j]) for j in range(1, arm.model.njoints)]
    assert [arm.model.joints[arm.model.getJointId(n)].shortname() for n in ("j3", "j6")
            if n in names] == ["JointModelPrismaticUnaligned"] * 2
    np.testing.assert_allclose(arm.q_upper[[2, 5]], 0.1)
    assert all(0.2 <= v <= 0.3 for v in arm.v_max[[2, 5]])
    check_jacobians(arm, rng, configs=2)


def test_mount_placement_moves_the_tool_base(tmp_path: Path) -> None:
    """``mount_xyz_m`` / ``mount_rpy_rad`` place the tool base in the mount frame."""
    path = tmp_path / "arm.urdf"
    path.write_text(chain_urdf(np.random.default_rng(9)))
    mount = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.1), np.array([0.01, -0.02, 0.03]))
    for M in (pin.SE3.Identity(), mount):
        kind = urdf_robot_kind(path, "link6", mount_xyz_m=M.translation,
                               mount_rpy_rad=pin.rpy.matrixToRpy(M.rotation))
        arm = build_arm_model("m", pin.SE3.Identity(), kind)
        assert arm.n_arm == 6
        data = arm.model.createData()
        pin.framesForwardKinematics(arm.model, data, arm.neutral())
        flange = data.oMf[arm.model.getFrameId("link6")]
        np.testing.assert_allclose(data.oMf[arm.shaft_frame].homogeneous,
                                   (flange * M).homogeneous, atol=1e-12)


# ------------------------------------------------------------ scenario files


def test_urdf_arm_scenario_round_trips_and_builds(tmp_path: Path) -> None:
    _, table = generated_arm(tmp_path, 3)
    path = write_scenario(tmp_path, {"gen": table})
    scenario = load_scenario(path)
    spec = scenario.arms[0]
    assert spec.robot is None and spec.urdf == table["urdf"]
    assert spec.urdf_path == (tmp_path / table["urdf"]).resolve()
    assert parse_scenario(scenario_to_dict(scenario), path) == scenario
    assert "urdf_path" not in scenario_to_dict(scenario)["arms"]["gen"]
    (arm,) = build_arms(scenario)
    assert (arm.n_arm, arm.n_driven) == (7, 9)
    np.testing.assert_allclose(arm.neutral()[:7], table["ready_rad"])
    # 7 arm joints, or all 10 with pitch, yaw and grasp: the seed's lengths come from the URDF.
    ok = load_scenario(path, ["arms.gen.initial_joints_rad=[0, 0, 0, 0, 0, 0, 0]"])
    assert ok.arms[0].initial_joints_rad == (0.0,) * 10
    with pytest.raises(ScenarioError, match=r"initial_joints_rad: must have 7 or 10 numbers"):
        load_scenario(path, ["arms.gen.initial_joints_rad=[0, 0, 0, 0, 0, 0]"])


def _tool_at_ready(kind: RobotKind) -> ArmState:
    arm = build_arm_model("r", pin.SE3.Identity(), kind)
    state = ArmState(arm)
    state.update(arm.neutral())
    return state


def test_default_ready_posture_points_the_tool_down_inside_the_ranges(tmp_path: Path) -> None:
    """Without ready_rad the seed of the start search has the tool pointing down ahead of
    the arm, its x axis along the base's x (the start targets' roll), every joint in
    its range; a chain that cannot point the tool down keeps the middle of the ranges."""
    path = tmp_path / "arm.urdf"
    text = chain_urdf(np.random.default_rng(1))
    for lower, upper in ((-2.8, 2.8), (-1.0, 2.0)):
        path.write_text(text.replace('lower="-2.8" upper="2.8"',
                                     f'lower="{lower}" upper="{upper}"'))
        kind = urdf_robot_kind(path)
        assert kind.flange_frame == "flange" and len(kind.ready_rad) == 7
        assert all(lower <= q <= upper for q in kind.ready_rad)
        state = _tool_at_ready(kind)
        np.testing.assert_allclose(state.shaft_axis, [0.0, 0.0, -1.0], atol=1e-5)
        np.testing.assert_allclose(state.T_world_shaft.rotation[:, 0], [1.0, 0.0, 0.0],
                                   atol=1e-5)
        assert state.shaft_origin[0] > 0.1  # ahead of the arm
    path.write_text(text.replace('lower="-2.8" upper="2.8"', 'lower="0.1" upper="0.2"'))
    assert urdf_robot_kind(path).ready_rad == pytest.approx((0.15,) * 7)


def test_an_explicit_mount_frame_keeps_its_z_axis_and_rolls_to_the_base_x(
        tmp_path: Path) -> None:
    """With mount_frame the shaft runs along that link's z axis (the ready posture
    points it down and turns its x axis towards the base's x)."""
    path = tmp_path / "arm.urdf"
    path.write_text(chain_urdf(np.random.default_rng(1)))
    kind = urdf_robot_kind(path, "flange")
    assert kind.mount_rpy_rad == (0.0, 0.0, 0.0) and kind.mount_reason == ""
    state = _tool_at_ready(kind)
    np.testing.assert_allclose(state.shaft_axis, [0.0, 0.0, -1.0], atol=1e-5)
    assert state.T_world_shaft.rotation[0, 0] > 0.95  # as near the base's x as it gets


def wrist_urdf(axis6: str, hung: str, j6_xyz: str | None = None) -> str:
    """A generated 6-joint chain whose last joint turns about ``axis6`` (placed at
    ``j6_xyz`` in link5 when given), with ``hung`` (links and joints on link6) instead
    of the flange."""
    text = chain_urdf(np.random.default_rng(5), n=6)
    text = re.sub(r'(<joint name="j6".*?<axis xyz=")[^"]*', rf"\g<1>{axis6}", text, flags=re.S)
    if j6_xyz is not None:
        text = re.sub(r'(<joint name="j6".*?<origin xyz=")[^"]*', rf"\g<1>{j6_xyz}", text,
                      flags=re.S)
    text = re.sub(r'<link name="flange"/>\s*<joint name="flange_joint".*?</joint>', "", text,
                  flags=re.S)
    return text.replace("</robot>", hung + "</robot>")


def _fixed(name: str, child: str, xyz: str, rpy: str = "0 0 0", parent: str = "link6") -> str:
    return (f'<link name="{child}"/><joint name="{name}" type="fixed"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz}" rpy="{rpy}"/></joint>')


MOUNT_RULES = [
    # (id, last joint axis, what hangs on link6, j6 origin, frame, the shaft in link6)
    ("roll-wrist", "0 0 1", _fixed("fj", "flange", "0 0 0.08", "0 1.5707963267948966 0"),
     None, "flange", [0, 0, 1]),
    ("roll-wrist-backwards", "0 0 1", _fixed("fj", "flange", "0 0 -0.08"), None, "flange",
     [0, 0, -1]),
    ("pitch-wrist", "0 1 0", _fixed("fj", "tool_flange", "0 0 -0.06"), None, "tool_flange",
     [0, 0, -1]),
    ("nothing-hung", "0 0 1", "", "0 0 0.1", "link6", [0, 0, 1]),
    ("joint-in-front", "0 0 1", "", "0 0 -0.1", "link6", [0, 0, -1]),
    ("gripper", "1 0 0", _fixed("stator", "gripper_stator", "0.05 0 0") +
     '<link name="mover"/><joint name="grip" type="revolute"><parent link="gripper_stator"/>'
     '<child link="mover"/><axis xyz="0 1 0"/><limit lower="-1" upper="0" effort="1" velocity="1"/>'
     '</joint>', None, "link6", [1, 0, 0]),
    ("two-flanges", "0 1 0", _fixed("ee", "ee_link", "0 0.08 0", "0 0 1.5707963267948966") +
     _fixed("t0", "tool0", "0 0.08 0", "-1.5707963267948966 0 0"), None, "tool0", [0, 1, 0]),
]


@pytest.mark.parametrize(("axis", "hung", "j6_xyz", "frame", "shaft"),
                         [pytest.param(*case[1:], id=case[0]) for case in MOUNT_RULES])
def test_default_mount_frame_and_shaft_direction(tmp_path: Path, axis: str, hung: str,
                                                 j6_xyz: str | None, frame: str,
                                                 shaft: list[float]) -> None:
    """Without mount_frame: the link hung on the last driven joint farthest along the
    approach (a gripper left out; on a tie the one whose z runs along it), the shaft
    along the joint's axis away from the arm, or towards the links hung on it when
    they lie off the axis."""
    path = tmp_path / "arm.urdf"
    path.write_text(wrist_urdf(axis, hung, j6_xyz))
    kind = urdf_robot_kind(path)
    assert kind.flange_frame == frame and len(kind.ready_rad) == 6
    assert frame in kind.mount_reason and "j6" in kind.mount_reason
    arm = build_arm_model("w", pin.SE3.Identity(), kind)
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, arm.neutral())
    link6 = data.oMf[arm.model.getFrameId("link6", pin.FrameType.BODY)]
    np.testing.assert_allclose(link6.rotation.T @ data.oMf[arm.shaft_frame].rotation[:, 2],
                               shaft, atol=1e-9)
    # The ready posture points that shaft down.
    np.testing.assert_allclose(data.oMf[arm.shaft_frame].rotation[:, 2], [0, 0, -1], atol=1e-5)
    if frame == "tool0":
        assert kind.mount_rpy_rad[:2] == pytest.approx((0.0, 0.0), abs=1e-12)


def test_a_default_mount_with_too_few_joints_says_why_and_what_to_set(tmp_path: Path) -> None:
    path = _bad_arm(tmp_path, chain_urdf(np.random.default_rng(0), n=5))
    message = _one_line_error(path)
    assert message.startswith(
        f"{path}: arms.a.urdf: the chain to 'flange' has 5 driven joints; an arm needs at "
        f"least 6 (the RCM and the tip's 6D pose): the default mount_frame 'flange' (hung on "
        f"the last driven joint 'j5' of the chain with the most driven joints"), message
    assert "set mount_frame to a link of a chain with more driven joints (e.g. link4, " \
        "link5, flange)" in message, message


def test_a_gripper_branch_is_locked_and_dropped(tmp_path: Path) -> None:
    """Moving joints off the chain to the mount frame (fingers, one a mimic) are not
    driven; the arm keeps its 7."""
    fingers = ('<link name="finger_a"/><link name="finger_b"/>'
               '<joint name="fa" type="prismatic"><parent link="link7"/><child link="finger_a"/>'
               '<axis xyz="0 1 0"/><limit lower="0" upper="0.04" effort="1" velocity="0.2"/>'
               '</joint><joint name="fb" type="prismatic"><parent link="link7"/>'
               '<child link="finger_b"/><axis xyz="0 -1 0"/><limit lower="0" upper="0.04" '
               'effort="1" velocity="0.2"/><mimic joint="fa"/></joint>')
    path = tmp_path / "arm.urdf"
    path.write_text(chain_urdf(np.random.default_rng(2), extra=fingers))
    kind = urdf_robot_kind(path, "flange")
    assert set(kind.drop_joints) == {"fa", "fb"}
    arm = build_arm_model("g", pin.SE3.Identity(), kind)
    assert (arm.n_arm, arm.n_driven) == (7, 9)


def test_missing_meshes_warn_once_and_links_draw_their_collision_shapes(tmp_path: Path) -> None:
    _, table = generated_arm(tmp_path, 5, mesh="package://gen_arm/meshes/link.stl")
    path = write_scenario(tmp_path, {"gen": table})
    scenario = load_scenario(path)
    lines = [w for w in scenario_warnings(scenario) if "mesh" in w]
    assert lines == [f"{path}: arms.gen.urdf: 1 visual mesh not found, those links are drawn "
                     f"as their collision shapes or not at all: "
                     f"package://gen_arm/meshes/link.stl"]
    (arm,) = build_arms(scenario)
    links = meshes.arm_link_meshes(arm)
    assert [m.frame for m in links] == [f"link{i}" for i in range(8)]
    assert all(m.glb[:4] == b"glTF" for m in links)


def test_package_dirs_resolve_package_meshes(tmp_path: Path) -> None:
    """A ``package://`` mesh found below a ``package_dirs`` folder is drawn, no warning."""
    folder = tmp_path / "pkgs" / "gen_arm" / "meshes"
    folder.mkdir(parents=True)
    import trimesh

    trimesh.creation.box(extents=(0.05, 0.05, 0.1)).export(folder / "link.stl")
    _, table = generated_arm(tmp_path, 5, mesh="package://gen_arm/meshes/link.stl")
    path = write_scenario(tmp_path, {"gen": {**table, "package_dirs": ["pkgs"]}})
    scenario = load_scenario(path)
    assert not [w for w in scenario_warnings(scenario) if "mesh" in w]
    (arm,) = build_arms(scenario)
    links = meshes.arm_link_meshes(arm)
    assert len(links) == 8 and all(m.vertices == 8 for m in links)  # the box, 8 vertices


def test_a_link_and_a_joint_may_share_a_name(tmp_path: Path) -> None:
    """Unitree z1's fixed joint ``gripperStator`` leads to the link ``gripperStator``:
    frames are looked up as links (BODY frames), the joint is renamed in the model."""
    text = (chain_urdf(np.random.default_rng(1))
            .replace('joint name="flange_joint"', 'joint name="flange"')
            .replace('joint name="j3"', 'joint name="link3"'))
    path = tmp_path / "arm.urdf"
    path.write_text(text)
    kind = urdf_robot_kind(path)
    assert kind.flange_frame == "flange"
    arm = build_arm_model("s", pin.SE3.Identity(), kind)
    assert arm.n_arm == 7
    model = arm.model
    tool_base = model.frames[arm.shaft_frame]
    assert model.frames[tool_base.parentFrame].name == "flange"
    assert model.frames[tool_base.parentFrame].type == pin.FrameType.BODY
    assert "link3_joint" in list(model.names)


def test_an_arm_link_named_like_a_tool_frame_is_one_line(tmp_path: Path) -> None:
    path = _bad_arm(tmp_path, _RNG_TEXT.replace('"flange"', '"tool_tip"'),
                    mount_frame="tool_tip")
    assert _one_line_error(path).startswith(
        f"{path}: arms.a.urdf: the arm URDF's link or joint 'tool_tip' has the name of a "
        f"frame of the tool (tool_base, ")


GRIPPER = ('<link name="gripper_stator"/><link name="gripper_mover"/><link name="finger_tip"/>'
           '<joint name="stator_joint" type="fixed"><parent link="flange"/>'
           '<child link="gripper_stator"/></joint>'
           '<joint name="grip" type="revolute"><parent link="gripper_stator"/>'
           '<child link="gripper_mover"/><axis xyz="0 1 0"/>'
           '<limit lower="-1" upper="0" effort="1" velocity="2"/></joint>'
           '<joint name="tip_joint" type="fixed"><parent link="link7"/>'
           '<child link="finger_tip"/></joint>')


def test_default_mount_is_the_link_the_gripper_hangs_on(tmp_path: Path) -> None:
    """A gripper's moving joint does not lengthen the chain and a finger is no mount
    (z1's ``gripperMover`` was the default, its jaw a driven joint)."""
    path = tmp_path / "arm.urdf"
    path.write_text(chain_urdf(np.random.default_rng(1), extra=GRIPPER))
    kind = urdf_robot_kind(path)
    assert kind.flange_frame == "flange"
    assert kind.drop_joints == ("grip",) and len(kind.ready_rad) == 7


Z1 = "z1_description/urdf/z1.urdf"
KINOVA = "kinova_description/robots/kinova.urdf"
KINOVA_MOUNT = {"mount_frame": "j2s6s200_link_6", "mount_rpy_rad": [math.pi, 0.0, 0.0]}
"""The Kinova's hand points along link_6's -z (its ``end_effector`` frame's z is across
the hand)."""


def erd_arm(urdf: str, base: list[float], **keys: object) -> dict:
    """An ``[arms.left]`` table of an example-robot-data arm URDF: a 10 mm circle under
    the trocar (the brief's scenario)."""
    return {"urdf": str(robots_dir() / urdf), "base_position_m": base,
            "trocar_m": [-0.05, 0.0, 0.0], **keys,
            "target": {"kind": "circle", "centre_m": [-0.01, 0.0, -0.08], "radius_m": 0.01,
                       "period_s": 2.0, "normal": [0.0, 0.0, 1.0]}}


def test_z1_and_kinova_default_mounts() -> None:
    """z1: its gripper is locked, the tool mounts on link06; the Kinova's fingers are
    fixed, the tool mounts on its end_effector frame."""
    z1 = urdf_robot_kind(robots_dir() / Z1)
    assert (z1.flange_frame, z1.drop_joints, len(z1.ready_rad)) == ("link06",
                                                                   ("jointGripper",), 6)
    kinova = urdf_robot_kind(robots_dir() / KINOVA)
    assert (kinova.flange_frame, len(kinova.ready_rad)) == ("j2s6s200_end_effector", 6)
    assert kinova.continuous == ("j2s6s200_joint_1", "j2s6s200_joint_4", "j2s6s200_joint_6")


def test_a_start_blocked_by_a_joint_limit_names_the_joint_and_by_how_much(
        tmp_path: Path) -> None:
    """z1 with the tool along its flange axis but not turned, from the middle of its
    joint ranges: the tip's roll needs joint 6 at pi, 0.349 rad beyond its 2.793."""
    middle = read_arm(robots_dir() / Z1, "link06").middle_rad
    path = write_scenario(tmp_path, {"left": erd_arm(Z1, [-0.5, 0.0, -0.25],
                                                     mount_frame="link06",
                                                     mount_rpy_rad=[0.0, math.pi / 2, 0.0],
                                                     ready_rad=list(middle))},
                          tasks="collision_avoidance = true")
    with pytest.raises(ScenarioError) as info:
        build_scene(load_scenario(path))
    message = str(info.value)
    assert "\n" not in message
    assert re.fullmatch(
        rf"{re.escape(str(path))}: arms\.left: no initial configuration with the shaft through "
        r"the trocar and the tip on the target \(RCM error \S+ m, tip error \S+ m, tip "
        r"orientation error 0\.3\d* rad\); joint 6 \(joint6\) at its upper limit 2\.793: "
        r"the start needs 3\.142, 0\.349 beyond it; move the base, trocar or target closer, "
        r"got trocar_m=\(-0\.05, 0\.0, 0\.0\)", message), message


def test_the_default_ready_posture_starts_inside_the_insertion_range(tmp_path: Path) -> None:
    """z1 without mount keys: from the tool-down ready posture the start search ends
    with the trocar on the shaft inside [shaft_trocar_min_m, shaft_trocar_max_m]; with
    the former defaults (the tool along link06's z, the middle of the joint ranges as
    the seed) it ended on the flipped branch (the tool coming up through the trocar),
    which is refused in one line."""
    from app.limits.insertion import trocar_arc_length

    path = write_scenario(tmp_path, {"left": erd_arm(Z1, [-0.5, 0.0, -0.25])},
                          tasks="collision_avoidance = true")
    scenario = load_scenario(path)
    scene = build_scene(scenario)
    state = ArmState(scene.arms[0])
    state.update(scene.q0[0])
    sigma = trocar_arc_length(state, np.array([-0.05, 0.0, 0.0]))
    tasks = scenario.tasks
    assert tasks.shaft_trocar_min_m <= sigma <= tasks.shaft_trocar_max_m
    assert state.shaft_axis[2] < -0.5  # down through the trocar
    middle = read_arm(robots_dir() / Z1, None).middle_rad
    with pytest.raises(ScenarioError) as info:
        build_scene(load_scenario(path, [f"arms.left.ready_rad={list(middle)}",
                                         'arms.left.mount_frame="link06"']))
    message = str(info.value)
    assert "\n" not in message and message.startswith(
        f"{path}: arms.left.target: the start target needs the trocar "), message
    assert "outside the insertion range [0.03, 0.27] m" in message, message


def test_continuous_joints_turn_past_pi_in_the_start_search(tmp_path: Path) -> None:
    """A start with the continuous joint 7 at 3.5 rad (= -2.78), the seed at 2.9: the
    search turns it through pi (its +-pi bound stopped it there before) and wraps it."""
    _, table = generated_arm(tmp_path, 3, continuous=(7,))
    path = write_scenario(tmp_path, {"gen": table})
    scenario = load_scenario(path)
    (arm,) = build_arms(scenario)
    q_goal = arm.neutral()
    q_goal[6] = 3.5
    state = ArmState(arm)
    state.update(q_goal)
    trocar = state.shaft_origin + 0.18 * state.shaft_axis
    seed = q_goal.copy()
    seed[6] = 2.9
    (q,) = find_initial_configuration([arm], [trocar], [state.T_world_tip.copy()], [seed],
                                      scenario)
    assert -math.pi <= q[6] < -2.5  # turned past pi from 2.9, wrapped


def test_example_robot_data_package_meshes_resolve_from_its_share_folder(
        tmp_path: Path) -> None:
    """``package://example-robot-data/robots/...`` meshes: package_dirs is the folder
    that holds the ``example-robot-data`` folder."""
    share = robots_dir().parent.parent
    assert (share / "example-robot-data").is_dir()
    table = erd_arm("ur_description/urdf/ur10_robot.urdf", [-0.7, 0.0, -0.3],
                    mount_frame="tool0", package_dirs=[str(share)])
    scenario = load_scenario(write_scenario(tmp_path, {"left": table}))
    assert not [w for w in scenario_warnings(scenario) if "mesh" in w]
    (arm,) = build_arms(scenario)
    assert len(meshes.arm_link_meshes(arm)) == 7


def test_plots_of_a_single_arm_without_obstacles_do_not_warn(tmp_path: Path) -> None:
    """No collision pair: every min distance is inf (nanmax of an all-NaN slice warned)."""
    import warnings

    from app.sim.plots import write_plots

    path = write_scenario(tmp_path, {"left": XARM_LEFT}, duration_s=0.02)
    log = run_scenario(load_scenario(path))
    assert np.isinf(log.min_distance_m).all()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        paths = write_plots(log, tmp_path / "plots")
    assert all(p.stat().st_size > 0 for p in paths)


# ------------------------------------------------------------ tool URDFs


TOOL_WRIST = """<?xml version="1.0"?>
<robot name="my_tool">
  <link name="mount"/><link name="tube"/><link name="knuckle"/><link name="finger"/>
  <link name="jaw_a"/><link name="tip"/>
  <joint name="tube_joint" type="fixed"><parent link="mount"/><child link="tube"/>
    <origin xyz="0 0 0.05"/></joint>
  <joint name="bend" type="revolute"><parent link="tube"/><child link="knuckle"/>
    <origin xyz="0 0 {shaft}"/><axis xyz="1 0 0"/>
    <limit lower="-1.0" upper="1.0" velocity="2.0" effort="1"/></joint>
  <joint name="turn" type="revolute"><parent link="knuckle"/><child link="finger"/>
    <origin xyz="0 0 0.01"/><axis xyz="0 1 0"/>
    <limit lower="-1.2" upper="1.2" velocity="2.5" effort="1"/></joint>
  <joint name="open" type="revolute"><parent link="finger"/><child link="jaw_a"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="0.5" velocity="1.0" effort="1"/></joint>
  <joint name="tip_joint" type="fixed"><parent link="finger"/><child link="tip"/>
    <origin xyz="0 0 0.02"/></joint>
</robot>
"""

TOOL_STRAIGHT = """<?xml version="1.0"?>
<robot name="rod">
  <link name="mount"/><link name="tip"/>
  <joint name="tip_joint" type="fixed"><parent link="mount"/><child link="tip"/>
    <origin xyz="0 0 0.32"/></joint>
</robot>
"""

TOOL_KEYS = {"tool_pitch_joint": "bend", "tool_yaw_joint": "turn", "tool_grasp_joint": "open",
             "tool_tip_frame": "tip"}


def test_tool_urdf_with_named_joints_builds_the_tool_layout(tmp_path: Path) -> None:
    (tmp_path / "tool.urdf").write_text(TOOL_WRIST.format(shaft=0.25))
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "tool.urdf",
                                              "tool_radius_m": 0.003, **TOOL_KEYS}})
    scenario = load_scenario(path)
    assert scenario.arms[0].tool is None
    assert parse_scenario(scenario_to_dict(scenario), path) == scenario
    (arm,) = build_arms(scenario)
    g = arm.geometry
    # The shaft from the mount to the pitch axis (0.05 + 0.25), wrist 10 mm, jaw 20 mm.
    assert (g.shaft_length_m, g.wrist_length_m, g.jaw_length_m) == pytest.approx(
        (0.30, 0.01, 0.02))
    assert g.shaft_radius_m == 0.003
    n = arm.n_arm
    np.testing.assert_allclose(arm.q_lower[n:], [-1.0, -1.2, 0.0])
    np.testing.assert_allclose(arm.q_upper[n:], [1.0, 1.2, 0.5])
    np.testing.assert_allclose(arm.v_max[n:], [2.0, 2.5, 1.0])
    # The grasp range is the tool's: 0.6 (the instrument's upper bound) is refused.
    with pytest.raises(ScenarioError, match=r"arms\.left\.grasp_rad: must be >= 0.0 and <= 0.5"):
        load_scenario(path, ["arms.left.grasp_rad=0.6"])
    check_jacobians(arm, np.random.default_rng(11), configs=2)


def test_tool_urdf_visual_meshes_are_placed_on_the_tool_frames(tmp_path: Path) -> None:
    """A tool URDF's visual meshes, for a viewer: each on the app frame its link moves
    with, placed in it as at every joint's 0, the file found (or None)."""
    import trimesh

    (tmp_path / "meshes").mkdir()
    trimesh.creation.box(extents=(0.01, 0.01, 0.2)).export(tmp_path / "meshes" / "tube.stl")
    visual = ('<visual><origin xyz="0 0 0.1" rpy="0 0 0.5"/><geometry>'
              '<mesh filename="{}" scale="0.001 0.001 0.001"/></geometry></visual>')
    text = TOOL_WRIST.format(shaft=0.25)
    for link, mesh in (("tube", "meshes/tube.stl"), ("knuckle", "package://t/knuckle.stl"),
                       ("jaw_a", "meshes/tube.stl")):
        text = text.replace(f'<link name="{link}"/>',
                            f'<link name="{link}">{visual.format(mesh)}</link>')
    (tmp_path / "tool.urdf").write_text(text)
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "tool.urdf",
                                              **TOOL_KEYS}})
    (arm,) = build_arms(load_scenario(path))
    tube, knuckle, jaw = arm.tool.visuals
    found = str((tmp_path / "meshes" / "tube.stl").resolve())
    assert (tube.frame, tube.link, tube.path) == ("tool_base", "tube", found)
    assert (knuckle.frame, knuckle.path, knuckle.filename) == ("tool_wrist", None,
                                                                "package://t/knuckle.stl")
    assert (jaw.frame, jaw.path) == ("tool_jaw_a", found)
    # tube hangs 0.05 m along the mount's z; the visual 0.1 m further, turned 0.5 rad.
    np.testing.assert_allclose(tube.xyz_m, [0.0, 0.0, 0.15], atol=1e-12)
    np.testing.assert_allclose(tube.rpy_rad, [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(knuckle.xyz_m, [0.0, 0.0, 0.1], atol=1e-12)
    assert tube.scale == (0.001, 0.001, 0.001)


def test_straight_tool_has_its_wrist_locked(tmp_path: Path) -> None:
    (tmp_path / "rod.urdf").write_text(TOOL_STRAIGHT)
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "rod.urdf"}})
    (arm,) = build_arms(load_scenario(path))
    n = arm.n_arm
    assert arm.n_driven == n + 2
    np.testing.assert_array_equal(arm.v_max[n:], 0.0)
    g = arm.geometry
    assert g.shaft_length_m + g.wrist_length_m + g.jaw_length_m == pytest.approx(0.32)
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, arm.neutral())
    tip_in_base = data.oMf[arm.shaft_frame].actInv(data.oMf[arm.tip_frame].translation)
    np.testing.assert_allclose(tip_in_base, [0.0, 0.0, 0.32], atol=1e-12)


def test_straight_tool_refuses_6d_tracking(tmp_path: Path) -> None:
    (tmp_path / "rod.urdf").write_text(TOOL_STRAIGHT)
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "rod.urdf"}})
    assert _one_line_error(path, ['tasks.tracking="6d"']) == (
        f"{path}: arms.left.tool_urdf: a straight tool (no pitch and yaw joints) cannot track "
        f"a 6D pose: its orientation follows the shaft; set tasks.tracking = "
        f"\"position_first\" (tasks.tracking is '6d'), got 'rod.urdf'")


# ------------------------------------------------------------ broken files: one line, exit 2


def _one_line_error(path: Path, overrides: list[str] | None = None) -> str:
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides)
    message = str(info.value)
    assert "\n" not in message
    return message


def _bad_arm(tmp_path: Path, urdf_text: str, **keys: object) -> Path:
    (tmp_path / "bad.urdf").write_text(urdf_text)
    table = {"urdf": "bad.urdf", "base_position_m": [0.0, 0.0, 0.0],
             "trocar_m": [0.3, 0.0, 0.3],
             "target": {"kind": "fixed", "position_m": [0.3, 0.0, 0.2]}, **keys}
    return write_scenario(tmp_path, {"a": table})


_RNG_TEXT = chain_urdf(np.random.default_rng(0))

BROKEN_ARMS = [
    # (id, URDF text, extra keys, field, text in the message)
    ("not-xml", "<robot name='x'><link name='a'></robot>", {}, "urdf",
     "the URDF does not parse: mismatched tag: line 1"),
    ("not-robot", "<sdf version='1.6'/>", {}, "urdf", "the URDF's root element is <sdf>"),
    ("no-link", "<robot name='x'/>", {}, "urdf", "the URDF has no <link>"),
    ("unknown-parent", _RNG_TEXT.replace('<parent link="link3"/>', '<parent link="nolink"/>'),
     {}, "urdf", "joint 'j4': its parent link 'nolink' is no <link> of the file"),
    ("two-roots", _RNG_TEXT.replace("</robot>", '<link name="loose"/></robot>'), {},
     "urdf", "the URDF must have one root link, it has 2 (link0, loose)"),
    ("no-mount-link", _RNG_TEXT, {"mount_frame": "tool0"}, "mount_frame",
     "mount_frame 'tool0' is no link of the URDF"),
    ("mount-too-early", _RNG_TEXT, {"mount_frame": "link5"}, "urdf",
     "the chain to 'link5' has 5 driven joints; an arm needs at least 6"),
    ("five-joints", chain_urdf(np.random.default_rng(0), n=5), {}, "urdf",
     "the chain to 'flange' has 5 driven joints; an arm needs at least 6"),
    ("mimic", chain_urdf(np.random.default_rng(0), mimic=4), {}, "urdf",
     "joint 'j4' on the chain to 'flange' is a mimic joint: mimic joints are not supported"),
    ("floating", _RNG_TEXT.replace('name="j2" type="revolute"', 'name="j2" type="floating"'),
     {}, "urdf", "joint 'j2' on the chain to 'flange' is floating"),
    ("no-limit", _RNG_TEXT.replace('<limit lower="-2.8" upper="2.8" effort="10" velocity',
                                   '<nolimit velocity', 1), {}, "urdf",
     "joint 'j1' (revolute) has no <limit>"),
    ("zero-velocity", re.sub(r'(name="j3".*?velocity=")[0-9.]+', r"\g<1>0", _RNG_TEXT,
                             flags=re.S), {}, "urdf",
     "joint 'j3': <limit velocity> must be > 0"),
    ("empty-range", _RNG_TEXT.replace('lower="-2.8" upper="2.8"', 'lower="1" upper="1"', 1), {},
     "urdf", "joint 'j1': <limit> lower 1 must be below upper 1"),
    ("ready-length", _RNG_TEXT, {"ready_rad": [0.0, 0.0]}, "ready_rad",
     "ready_rad has 2 angles, the chain has 7 driven joints"),
    ("ready-range", _RNG_TEXT, {"ready_rad": [0.0, 0.0, 3.0, 0, 0, 0, 0]}, "ready_rad",
     "ready_rad[2] = 3 is outside joint 'j3''s range [-2.8, 2.8]"),
    ("trocar-far", _RNG_TEXT, {"trocar_m": [2.9, 0.0, 0.0]}, "trocar_m",
     f"out of the arm's reach: {math.hypot(2.9, 0.15):.3f} m from its first joint at "
     f"(0.000, 0.000, 0.150) m, the arm reaches at most "),
]


@pytest.mark.parametrize(("text", "keys", "field", "expected"),
                         [pytest.param(*case[1:], id=case[0]) for case in BROKEN_ARMS])
def test_broken_arm_urdf_is_one_line_naming_arm_and_fault(tmp_path: Path, text: str,
                                                          keys: dict, field: str,
                                                          expected: str) -> None:
    path = _bad_arm(tmp_path, text, **keys)
    message = _one_line_error(path)
    assert message.startswith(f"{path}: arms.a.{field}: "), message
    assert expected in message, message


def test_trocar_out_of_reach_says_by_how_much(tmp_path: Path) -> None:
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "trocar_m": [1.5, 0.0, 0.0]}})
    message = _one_line_error(path)
    reach = 0.82  # the xArm7's chain (app.model.robot.arm_reach_m), 0.3065 m of tool
    shoulder = np.array([-0.5, 0.0, -0.25 + 0.267])
    distance = float(np.linalg.norm(np.array([1.5, 0.0, 0.0]) - shoulder))
    assert message.startswith(f"{path}: arms.left.trocar_m: out of the arm's reach: "
                              f"{distance:.3f} m from its first joint at (-0.500, 0.000, "
                              f"0.017) m, the arm reaches at most {reach:.3f} m + 0.307 m "
                              f"of tool ({distance - reach - 0.3065:.3f} m too far)")


def test_continuous_joints_are_bounded_to_pi(tmp_path: Path) -> None:
    path = tmp_path / "arm.urdf"
    path.write_text(chain_urdf(np.random.default_rng(4), continuous=(1, 7)))
    kind = urdf_robot_kind(path, "flange")
    assert kind.continuous == ("j1", "j7")
    arm = build_arm_model("c", pin.SE3.Identity(), kind)
    assert arm.model.nq == arm.model.nv == 10
    for k in (0, 6):
        assert (arm.q_lower[k], arm.q_upper[k]) == (-math.pi, math.pi)
        assert arm.v_max[k] > 0


def test_robot_and_urdf_exclude_each_other(tmp_path: Path) -> None:
    path = _bad_arm(tmp_path, _RNG_TEXT, robot="xarm7")
    assert _one_line_error(path) == (f"{path}: arms.a.robot: give robot or urdf, not both, "
                                     f"got 'xarm7'")
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "mount_frame": "link7"}})
    assert _one_line_error(path) == (f"{path}: arms.left.mount_frame: needs urdf (it describes "
                                     f"that URDF), got 'link7'")
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "t.urdf",
                                              "tool": "instrument"}})
    assert _one_line_error(path).startswith(f"{path}: arms.left.tool: give tool or tool_urdf")


def test_missing_urdf_file_and_package_folder(tmp_path: Path) -> None:
    path = _bad_arm(tmp_path, _RNG_TEXT, urdf="nowhere.urdf")
    assert _one_line_error(path) == (f"{path}: arms.a.urdf: no such file (relative paths are "
                                     f"relative to {tmp_path}), got 'nowhere.urdf'")
    path = _bad_arm(tmp_path, _RNG_TEXT, package_dirs=["pkgs"])
    assert _one_line_error(path).startswith(f"{path}: arms.a.package_dirs[0]: no such folder")


BROKEN_TOOLS = [
    ("unknown-joint", TOOL_WRIST.format(shaft=0.25), {**TOOL_KEYS, "tool_yaw_joint": "spin"},
     "tool_yaw_joint", "tool_yaw_joint 'spin' is no joint of the tool URDF (its moving "
     "joints: bend, turn, open)"),
    ("unnamed-joint", TOOL_WRIST.format(shaft=0.25), {"tool_tip_frame": "tip"}, "tool_urdf",
     "tool joint 'bend' is not its pitch, yaw or grasp joint"),
    ("half-wrist", TOOL_WRIST.format(shaft=0.25),
     {"tool_pitch_joint": "bend", "tool_tip_frame": "tip"}, "tool_urdf",
     "a tool's wrist needs both tool_pitch_joint and tool_yaw_joint"),
    ("off-axis", TOOL_WRIST.format(shaft=0.25).replace('xyz="0 0 0.01"', 'xyz="0.003 0 0.01"'),
     TOOL_KEYS, "tool_urdf", "the yaw joint 'turn' must lie on the +z axis"),
    ("tip-on-grasp", TOOL_WRIST.format(shaft=0.25).replace(
        '<parent link="finger"/><child link="tip"/>', '<parent link="jaw_a"/><child link="tip"/>'),
     TOOL_KEYS, "tool_tip_frame", "tool_tip_frame 'tip' must be on the yaw joint's link"),
    ("short-shaft", TOOL_WRIST.format(shaft=0.15), TOOL_KEYS, "tool_urdf",
     "the tool's shaft is 0.200 m, not longer than tasks.shaft_trocar_max_m (0.27 m"),
    ("not-xml", "<robot>", TOOL_KEYS, "tool_urdf", "the URDF does not parse"),
]


@pytest.mark.parametrize(("text", "keys", "field", "expected"),
                         [pytest.param(*case[1:], id=case[0]) for case in BROKEN_TOOLS])
def test_broken_tool_urdf_is_one_line(tmp_path: Path, text: str, keys: dict, field: str,
                                      expected: str) -> None:
    (tmp_path / "tool.urdf").write_text(text)
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "tool.urdf", **keys}})
    message = _one_line_error(path)
    assert message.startswith(f"{path}: arms.left.{field}: "), message
    assert expected in message, message


@pytest.mark.parametrize("case", ["not-xml", "mimic", "five-joints", "trocar-far"])
def test_cli_exits_2_with_one_line(tmp_path: Path, capfd: pytest.CaptureFixture[str],
                                   case: str) -> None:
    """The command line: exit 2, one line on stderr (urdfdom prints nothing of its own)."""
    _, text, keys, field, expected = next(c for c in BROKEN_ARMS if c[0] == case)
    path = _bad_arm(tmp_path, text, **keys)
    assert main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    out, err = capfd.readouterr()
    assert out == ""
    assert err.count("\n") == 1 and err.startswith(f"error: {path}: arms.a.{field}: "), err
    assert expected in err


@settings(max_examples=25, deadline=None, suppress_health_check=FIXTURE)
@given(data=st.binary(max_size=400) | st.text(max_size=400).map(str.encode))
def test_any_bytes_as_a_urdf_are_one_line(tmp_path: Path, data: bytes) -> None:
    (tmp_path / "bad.urdf").write_bytes(data)
    path = _bad_arm(tmp_path, "", urdf="bad.urdf")
    (tmp_path / "bad.urdf").write_bytes(data)
    message = _one_line_error(path)
    assert message.startswith(f"{path}: arms.a.urdf: "), message


# ------------------------------------------------------------ closed loops (slow tier)


def _closed_loop(scenario_file: Path, overrides: list[str] | None = None) -> dict:
    scenario = load_scenario(scenario_file, overrides)
    log = run_scenario(scenario)
    metrics = compute_metrics(log)
    assert metrics["failed_solves"] == 0, log.messages
    for k, name in enumerate(metrics["arm_names"]):
        a = metrics[name]
        assert a["rcm_error_m"]["max"] <= RCM_MAX_M, name
        assert a["ee_pos_error_m"]["max"] < 1e-3, name
        assert a["joint_limit_violations"] == 0, name
        spec = scenario.arms[k]
        if spec.target.kind == "circle":
            # The tip went around the circle: its path spans the diameter.
            tips = log.tip_m[:, k]
            span = float(np.max(np.linalg.norm(tips - tips[0], axis=1)))
            assert span > 1.8 * spec.target.radius_m, (name, span)
    return metrics


def test_xarm7_scenario_circles_under_the_rcm() -> None:
    _closed_loop(scenario_path("xarm7"), ["scenario.duration_s=2.0",
                                          "arms.left.target.period_s=2.0",
                                          "arms.left.target.radius_m=0.01"])


@pytest.mark.parametrize("seed", [3, 8])
def test_generated_7dof_urdf_circles_under_the_rcm(tmp_path: Path, seed: int) -> None:
    _, table = generated_arm(tmp_path, seed)
    _closed_loop(write_scenario(tmp_path, {"gen": table}, duration_s=2.0))


def test_generated_urdf_with_prismatic_joints_circles_under_the_rcm(tmp_path: Path) -> None:
    """A chain whose joints 2 and 5 slide: the closed loop holds the RCM within 0.1 mm,
    no failed solve, no joint-limit violation."""
    _, table = generated_arm(tmp_path, 3, prismatic=(2, 5))
    metrics = _closed_loop(write_scenario(tmp_path, {"gen": table}, duration_s=2.0))
    assert metrics["gen"]["rcm_error_m"]["max"] <= RCM_MAX_M


def test_xarm7_with_a_tool_urdf_and_a_straight_tool_hold_the_rcm(tmp_path: Path) -> None:
    (tmp_path / "tool.urdf").write_text(TOOL_WRIST.format(shaft=0.25))
    (tmp_path / "rod.urdf").write_text(TOOL_STRAIGHT)
    circle = {"kind": "circle", "centre_m": [-0.01, 0.0, -0.08], "radius_m": 0.01,
              "period_s": 2.0}
    right = {"robot": "xarm7", "base_position_m": [0.5, 0.0, -0.25],
             "base_rpy_rad": [0.0, 0.0, math.pi], "trocar_m": [0.05, 0.0, 0.0],
             "tool_urdf": "rod.urdf",
             "target": {"kind": "circle", "centre_m": [0.04, 0.0, -0.1], "radius_m": 0.01,
                        "period_s": 2.0}}
    path = write_scenario(tmp_path, {"left": {**XARM_LEFT, "tool_urdf": "tool.urdf",
                                              **TOOL_KEYS, "target": circle},
                                     "right": right}, duration_s=2.0)
    scene = build_scene(load_scenario(path))
    assert [a.geometry.wrist_length_m for a in scene.arms] == pytest.approx([0.01, 0.002])
    _closed_loop(path)


ERD_ARMS = [
    # (id, URDF below example-robot-data's robots folder, base, keys): no mount keys but
    # for kinova-link6; RCM max measured with a 2 s, 10 mm circle (python -m app run)
    ("ur10", "ur_description/urdf/ur10_robot.urdf", [-0.7, 0.0, -0.3], {}),
    ("ur3", "ur_description/urdf/ur3_robot.urdf", [-0.35, 0.0, -0.2], {}),
    ("ur5-gripper", "ur_description/urdf/ur5_gripper.urdf", [-0.5, 0.0, -0.25], {}),
    ("panda", "panda_description/urdf/panda.urdf", [-0.5, 0.0, -0.25], {}),
    ("z1", Z1, [-0.5, 0.0, -0.25], {}),
    ("kinova", KINOVA, [-0.5, 0.0, -0.25], {}),
    ("kinova-link6", KINOVA, [-0.5, 0.0, -0.25], KINOVA_MOUNT),
]


@pytest.mark.slow
@pytest.mark.parametrize(("urdf", "base", "keys"),
                         [pytest.param(*case[1:], id=case[0]) for case in ERD_ARMS])
def test_example_robot_data_arm_urdfs_circle_under_the_rcm(tmp_path: Path, urdf: str,
                                                          base: list[float],
                                                          keys: dict) -> None:
    path = write_scenario(tmp_path, {"left": erd_arm(urdf, base, **keys)},
                          tasks="collision_avoidance = true")
    _closed_loop(path)
