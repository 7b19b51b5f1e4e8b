"""Pinocchio model of one surgical manipulator: a serial arm + a 3-DOF tool.

The arm model is chosen by name (:data:`ROBOTS`: ``"panda"``, the Franka Panda
7-DOF without its hand, ``"ur5"``, the Universal Robots UR5 6-DOF, or ``"xarm7"``,
the UFACTORY xArm7 7-DOF, all from example-robot-data) or read from a scenario's own
URDF (:func:`urdf_robot_kind`, checked by :mod:`app.model.urdf`); the surgical tool
(``assets/surgical_tool.urdf``, or a tool URDF of the scenario, :func:`urdf_tool_kind`)
is appended at the arm's flange (its mount frame), at the mount placement.

Joint order in ``q`` (``nq = n_arm + 3`` entries, radians): the arm joints, then
the tool ``pitch``, ``yaw`` and ``grasp``.  The controller drives the first
``n_driven = n_arm + 2`` (:attr:`ArmModel.n_driven`); grasp
(:attr:`ArmModel.grasp_index`) is set by the user and never moves the tool-tip
frame.  Joint counts, limits, frames and meshes all come from the model.

The kinds (:mod:`app.model.kinds`), a scenario's own URDF kinds
(:mod:`app.model.urdf_kinds`) and the arm+tool model (:mod:`app.model.assembly`) live in
modules of their own; their names are importable from here.

Frames are expressed in the world: the arm base placement ``T_world_base`` is
folded into the model's first joint placement, so ``data.oMf`` is ``T_world_frame``.
"""

from __future__ import annotations

from dataclasses import dataclass
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model import urdf as urdf_files
from app.model.assembly import _arm_tool_model, arm_alone, body_frame
from app.model.kinds import (
    DEFAULT_ROBOT,
    ROBOTS,
    TOOL_JOINTS,
    TOOL_URDF_NAME,
    TOOLS,
    RobotKind,
    ToolGeometry,
    ToolKind,
    panda_description_dir,
    robot_kind,
    robot_urdf,
    robots_dir,
)
from app.model.urdf_kinds import (
    arm_urdf_text,
    missing_meshes,
    urdf_robot_kind,
    urdf_tool_kind,
    visual_urdf,
)


@dataclass
class ArmModel:
    """A pinocchio model of one arm+tool with its frame ids and limits.

    Attributes:
        name: arm name (``left`` / ``right``), used for scene paths and metrics.
        robot: the arm model's kind (:data:`ROBOTS`).
        model: pinocchio model, base placement included (world frame).
        T_world_base: placement of the arm base in the world.
        tip_frame: frame id of the jaw tip (tracked pose).
        shaft_frame: frame id of the tool base (shaft starts here, axis = local z).
        wrist_frame: frame id of the pitch-joint link (shaft end).
        jaw_frame: frame id of the jaw link (yaw axis origin, jaw along local z).
        link_frames: frame ids of the arm's links that carry visual meshes.
        q_lower, q_upper: joint position limits [rad], length ``model.nq``.
        v_max: joint velocity limits [rad/s], length ``model.nv``.
        geometry: tool capsule dimensions.
        tool: the tool it carries (:data:`TOOLS`).
        T_tip_camera: for a laparoscope, the camera frame in the tip frame (the
            viewing angle about the tip's x axis; optical axis +z), else ``None``.
    """

    name: str
    robot: RobotKind
    model: pin.Model
    T_world_base: pin.SE3
    tip_frame: int
    shaft_frame: int
    wrist_frame: int
    jaw_frame: int
    link_frames: list[int]
    q_lower: np.ndarray
    q_upper: np.ndarray
    v_max: np.ndarray
    geometry: ToolGeometry
    tool: ToolKind = TOOLS["instrument"]
    T_tip_camera: pin.SE3 | None = None

    @property
    def camera_frame(self) -> int | None:
        """Frame the camera hangs on (the tip), ``None`` without a camera; the camera
        pose is ``T_world_tip * T_tip_camera``."""
        return self.tip_frame if self.T_tip_camera is not None else None

    @property
    def nq(self) -> int:
        """Joints in ``q``: the arm's, then pitch, yaw and grasp."""
        return int(self.model.nq)

    @property
    def n_arm(self) -> int:
        """Joints of the arm itself (7 for the Panda, 6 for the UR5)."""
        return self.nq - TOOL_JOINTS

    @property
    def n_driven(self) -> int:
        """Joints the controller drives: the arm's, then tool pitch and yaw."""
        return self.nq - 1

    def driven_joint_label(self, k: int) -> str:
        """A name a user knows for driven joint ``k`` (0-based): ``joint 1`` .. ``joint
        n_arm`` of the arm, then ``wrist pitch`` and ``wrist yaw`` of the tool."""
        if 0 <= k < self.n_arm:
            return f"joint {k + 1}"
        return {self.n_arm: "wrist pitch", self.n_arm + 1: "wrist yaw"}.get(k, f"joint {k + 1}")

    @property
    def grasp_index(self) -> int:
        """Index of the grasp (jaw half-opening) in ``q``."""
        return self.nq - 1

    def neutral(self) -> np.ndarray:
        """Nominal configuration: the robot's ready posture, tool straight, jaws closed [rad]."""
        q = np.zeros(self.nq)
        q[:self.n_arm] = self.robot.ready_rad
        return q



def arm_reach_m(kind: RobotKind) -> float:
    """An upper bound of the distance from the arm's first joint to the tool base [m]:
    the lengths of the chain's links (joint to joint, then to the flange and the mount)."""
    model = _arm_tool_model(kind)
    flange = model.frames[body_frame(model, kind.flange_frame, kind.name)]
    j = int(flange.parentJoint)
    reach = float(np.linalg.norm(flange.placement.translation)) + float(
        np.linalg.norm(kind.mount_xyz_m))
    while j > 0 and model.parents[j] > 0:
        reach += float(np.linalg.norm(model.jointPlacements[j].translation))
        j = int(model.parents[j])
    return reach


def first_joint_position(arm: ArmModel) -> np.ndarray:
    """Where the arm's first joint is in the world (its shoulder) [m]."""
    model = arm.model
    flange = model.frames[body_frame(model, arm.robot.flange_frame, arm.robot.name)]
    j = int(flange.parentJoint)
    while j > 0 and model.parents[j] > 0:
        j = int(model.parents[j])
    return np.asarray(model.jointPlacements[j].translation, float).copy() if j > 0 else (
        np.asarray(arm.T_world_base.translation, float).copy())


def link_frame_names(kind: RobotKind) -> list[str]:
    """Names of the arm's frames that carry visual meshes in its URDF (base first).

    Read from the URDF's ``<link><visual>`` elements (a scenario's URDF: those whose
    mesh is found or replaced, :func:`visual_urdf`), not from a pinocchio VISUAL
    geometry model: building that loads every mesh file (~0.8 s per robot, paid at
    every start of the app and of its control process).

    Raises:
        ModelError: the URDF cannot be parsed.
    """
    model = _arm_tool_model(kind)
    try:
        with_visual = urdf_files.visual_links(visual_urdf(kind)[0])
    except ElementTree.ParseError as exc:
        raise ModelError(f"{kind.urdf}: cannot read the URDF: {exc}") from exc
    frames = [f.name for f in model.frames]  # pinocchio's tree order, base first
    return [name for name in dict.fromkeys(frames)
            if name in with_visual and name not in kind.drop_links]


def build_arm_model(name: str, T_world_base: pin.SE3, robot: str | RobotKind = DEFAULT_ROBOT,
                    tool: str | ToolKind = "instrument",
                    view_angle_rad: float = 0.0) -> ArmModel:
    """Build the arm+tool model of arm ``name`` with its base at ``T_world_base``.

    Args:
        robot: the arm model (:data:`ROBOTS`, or a kind of :func:`urdf_robot_kind`).
        tool: the tool it carries (:data:`TOOLS`, or a kind of :func:`urdf_tool_kind`).
        view_angle_rad: a laparoscope's viewing angle (0 straight, 30 deg oblique),
            the camera's optical axis turned by it about the tip's x axis.
    """
    kind = robot_kind(robot)
    if isinstance(tool, ToolKind):
        tool_kind = tool
    elif tool in TOOLS:
        tool_kind = TOOLS[tool]
    else:
        raise ModelError(f"unknown tool {tool!r}; known: {', '.join(sorted(TOOLS))}")
    model = _arm_tool_model(kind, tool_kind).copy()
    model.name = name
    # Fold the base placement into every placement attached to the universe.
    for j in range(1, model.njoints):
        if model.parents[j] == 0:
            model.jointPlacements[j] = T_world_base * model.jointPlacements[j]
    for f in model.frames:
        if f.parentJoint == 0:
            f.placement = T_world_base * f.placement
    link_frames = [body_frame(model, n, kind.name) for n in _link_names(kind)]
    return ArmModel(
        name=name,
        robot=kind,
        model=model,
        T_world_base=T_world_base,
        tip_frame=body_frame(model, "tool_tip", kind.name),
        shaft_frame=body_frame(model, "tool_base", kind.name),
        wrist_frame=body_frame(model, "tool_wrist", kind.name),
        jaw_frame=body_frame(model, "tool_jaw", kind.name),
        link_frames=link_frames,
        q_lower=model.lowerPositionLimit.copy(),
        q_upper=model.upperPositionLimit.copy(),
        v_max=model.velocityLimit.copy(),
        geometry=tool_kind.geometry,
        tool=tool_kind,
        T_tip_camera=(pin.SE3(pin.rpy.rpyToMatrix(float(view_angle_rad), 0.0, 0.0), np.zeros(3))
                      if tool_kind.camera else None),
    )


_LINK_NAMES: dict[RobotKind, list[str]] = {}


def _link_names(kind: RobotKind) -> list[str]:
    if kind not in _LINK_NAMES:
        _LINK_NAMES[kind] = link_frame_names(kind)
    return _LINK_NAMES[kind]


__all__ = ["DEFAULT_ROBOT", "ROBOTS", "TOOLS", "TOOL_JOINTS", "TOOL_URDF_NAME", "ArmModel",
           "RobotKind", "ToolGeometry", "ToolKind", "arm_alone", "arm_reach_m",
           "arm_urdf_text", "body_frame", "build_arm_model", "first_joint_position",
           "link_frame_names", "missing_meshes", "panda_description_dir", "robot_kind",
           "robot_urdf", "robots_dir", "urdf_robot_kind", "urdf_tool_kind", "visual_urdf"]
