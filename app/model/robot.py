"""Pinocchio model of one surgical manipulator: an arm from example-robot-data + 3-DOF tool.

The arm model is chosen by name (:data:`ROBOTS`: ``"panda"``, the Franka Panda
7-DOF without its hand, or ``"ur5"``, the Universal Robots UR5 6-DOF); the
surgical tool (``assets/surgical_tool.urdf``) is appended at the arm's flange.

Joint order in ``q`` (``nq = n_arm + 3`` entries, radians): the arm joints, then
the tool ``pitch``, ``yaw`` and ``grasp``.  The controller drives the first
``n_driven = n_arm + 2`` (:attr:`ArmModel.n_driven`); grasp
(:attr:`ArmModel.grasp_index`) is set by the user and never moves the tool-tip
frame.  Joint counts, limits, frames and meshes all come from the model.

Frames are expressed in the world: the arm base placement ``T_world_base`` is
folded into the model's first joint placement, so ``data.oMf`` is ``T_world_frame``.
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.resources import assets_dir

TOOL_URDF_NAME = "surgical_tool.urdf"
"""The instrument's URDF, a package data file (:func:`app.resources.assets_dir`)."""

TOOL_JOINTS = 3
"""Tool joints appended after the arm's: pitch, yaw (driven) and grasp (set by the user)."""


@dataclass(frozen=True)
class RobotKind:
    """An arm model of example-robot-data that can carry the surgical tool.

    Attributes:
        name: the scenario's ``arms.<name>.robot`` value.
        urdf: URDF path below example-robot-data's ``robots`` folder.
        flange_frame: frame the tool is mounted on (its z axis points out of the flange).
        ready_rad: nominal posture with the flange pointing down, the seed of the
            initial IK [rad].
        drop_joints: joints removed from the URDF model (e.g. the Panda's fingers).
        drop_links: links whose visuals are not drawn (the Panda's hand: the tool
            replaces it).
    """

    name: str
    urdf: str
    flange_frame: str
    ready_rad: tuple[float, ...]
    drop_joints: tuple[str, ...] = ()
    drop_links: tuple[str, ...] = ()


ROBOTS: dict[str, RobotKind] = {
    # Franka's "ready" posture.
    "panda": RobotKind("panda", "panda_description/urdf/panda.urdf", "panda_link8",
                       (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
                       ("panda_finger_joint1", "panda_finger_joint2"),
                       ("panda_hand", "panda_leftfinger", "panda_rightfinger")),
    # Elbow up, wrist down: the flange 0.43 m above the base, pointing at the floor.
    "ur5": RobotKind("ur5", "ur_description/urdf/ur5_robot.urdf", "tool0",
                     (0.0, -1.571, 1.571, -1.571, -1.571, 0.0)),
}
"""The arm models a scenario may name (``arms.<name>.robot``)."""
DEFAULT_ROBOT = "panda"


@dataclass(frozen=True)
class ToolGeometry:
    """Collision capsules of the tool, matching ``assets/surgical_tool.urdf`` [m]."""

    shaft_length_m: float = 0.28
    shaft_radius_m: float = 0.0025
    wrist_length_m: float = 0.0115
    jaw_length_m: float = 0.015
    jaw_radius_m: float = 0.0025


@dataclass(frozen=True)
class ToolKind:
    """A tool an arm can carry.

    Attributes:
        name: the scenario's ``arms.<name>.tool`` value.
        urdf: its URDF in the package's assets.
        geometry: its collision capsules (matching the URDF).
        camera: it carries a camera at its tip (a laparoscope).
    """

    name: str
    urdf: str
    geometry: ToolGeometry
    camera: bool = False


TOOLS: dict[str, ToolKind] = {
    "instrument": ToolKind("instrument", TOOL_URDF_NAME, ToolGeometry()),
    # A rigid 10 mm scope: its wrist joints are locked (assets/laparoscope.urdf).
    "laparoscope": ToolKind("laparoscope", "laparoscope.urdf",
                            ToolGeometry(shaft_length_m=0.296, shaft_radius_m=0.005,
                                         wrist_length_m=0.002, jaw_length_m=0.002,
                                         jaw_radius_m=0.005), camera=True),
}
"""The tools a scenario may name (``arms.<name>.tool``; default ``"instrument"``)."""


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


def robots_dir() -> Path:
    """The ``robots`` folder installed by the ``example-robot-data`` wheel."""
    try:
        dist = metadata.distribution("example-robot-data")
    except metadata.PackageNotFoundError as exc:  # pragma: no cover - install problem
        raise ModelError(
            "example-robot-data is not installed (pip install example-robot-data)") from exc
    return Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))


def robot_urdf(kind: RobotKind) -> Path:
    """The URDF of an arm model.

    Raises:
        ModelError: the file is not installed.
    """
    path = robots_dir() / kind.urdf
    if not path.is_file():  # pragma: no cover - install problem
        raise ModelError(f"{kind.name} URDF not found: {path}")
    return path


def panda_description_dir() -> Path:
    """Folder of the Panda description installed by the ``example-robot-data`` wheel."""
    return robot_urdf(ROBOTS["panda"]).parent.parent


_BASE_MODEL_CACHE: dict[str, pin.Model] = {}


def robot_kind(name: str) -> RobotKind:
    """The :class:`RobotKind` called ``name``.

    Raises:
        ModelError: no such arm model (the message lists the known ones).
    """
    try:
        return ROBOTS[name]
    except KeyError:
        raise ModelError(f"unknown robot {name!r}; known: {', '.join(sorted(ROBOTS))}") from None


def _arm_tool_model(kind: RobotKind, tool: ToolKind | None = None) -> pin.Model:
    """The arm without its hand, the tool appended at the flange (base at origin)."""
    tool = tool or TOOLS["instrument"]
    key = f"{kind.name}+{tool.name}"
    if key in _BASE_MODEL_CACHE:
        return _BASE_MODEL_CACHE[key]
    arm = pin.buildModelFromUrdf(str(robot_urdf(kind)))
    if kind.drop_joints:
        drop = [arm.getJointId(n) for n in kind.drop_joints]
        arm = pin.buildReducedModel(arm, drop, pin.neutral(arm))
    if len(kind.ready_rad) != arm.nq:
        raise ModelError(f"{kind.name}: ready posture has {len(kind.ready_rad)} joints, "
                         f"the model {arm.nq}")
    tool_urdf = assets_dir() / tool.urdf
    if not tool_urdf.is_file():
        raise ModelError(f"tool URDF not found: {tool_urdf}")
    tool_model = pin.buildModelFromUrdf(str(tool_urdf))
    flange = arm.getFrameId(kind.flange_frame)
    model = pin.appendModel(arm, tool_model, flange, pin.SE3.Identity())
    if model.nq != arm.nq + TOOL_JOINTS or model.nv != model.nq:
        raise ModelError(f"{kind.name}: expected {arm.nq + TOOL_JOINTS} revolute joints in "
                         f"the arm+tool model, got nq={model.nq}, nv={model.nv}")
    _BASE_MODEL_CACHE[key] = model
    return model


def link_frame_names(kind: RobotKind) -> list[str]:
    """Names of the arm's frames that carry visual meshes in its URDF (base first).

    Read from the URDF's ``<link><visual>`` elements, not from a pinocchio VISUAL
    geometry model: building that loads every mesh file (~0.8 s per robot, paid
    at every start of the app and of its control process).

    Raises:
        ModelError: the URDF cannot be parsed.
    """
    model = _arm_tool_model(kind)
    path = robot_urdf(kind)
    try:
        root = ElementTree.parse(path).getroot()
    except (OSError, ElementTree.ParseError) as exc:
        raise ModelError(f"{path}: cannot read the URDF: {exc}") from exc
    with_visual = {link.get("name") for link in root.iter("link")
                   if link.find("visual") is not None}
    frames = [f.name for f in model.frames]  # pinocchio's tree order, base first
    return [name for name in dict.fromkeys(frames)
            if name in with_visual and name not in kind.drop_links]


def build_arm_model(name: str, T_world_base: pin.SE3, robot: str = DEFAULT_ROBOT,
                    tool: str = "instrument", view_angle_rad: float = 0.0) -> ArmModel:
    """Build the arm+tool model of arm ``name`` with its base at ``T_world_base``.

    Args:
        robot: the arm model (:data:`ROBOTS`).
        tool: the tool it carries (:data:`TOOLS`).
        view_angle_rad: a laparoscope's viewing angle (0 straight, 30 deg oblique),
            the camera's optical axis turned by it about the tip's x axis.
    """
    kind = robot_kind(robot)
    if tool not in TOOLS:
        raise ModelError(f"unknown tool {tool!r}; known: {', '.join(sorted(TOOLS))}")
    tool_kind = TOOLS[tool]
    model = _arm_tool_model(kind, tool_kind).copy()
    model.name = name
    # Fold the base placement into every placement attached to the universe.
    for j in range(1, model.njoints):
        if model.parents[j] == 0:
            model.jointPlacements[j] = T_world_base * model.jointPlacements[j]
    for f in model.frames:
        if f.parentJoint == 0:
            f.placement = T_world_base * f.placement
    link_frames = [model.getFrameId(n) for n in _link_names(kind)]
    return ArmModel(
        name=name,
        robot=kind,
        model=model,
        T_world_base=T_world_base,
        tip_frame=model.getFrameId("tool_tip"),
        shaft_frame=model.getFrameId("tool_base"),
        wrist_frame=model.getFrameId("tool_wrist"),
        jaw_frame=model.getFrameId("tool_jaw"),
        link_frames=link_frames,
        q_lower=model.lowerPositionLimit.copy(),
        q_upper=model.upperPositionLimit.copy(),
        v_max=model.velocityLimit.copy(),
        geometry=tool_kind.geometry,
        tool=tool_kind,
        T_tip_camera=(pin.SE3(pin.rpy.rpyToMatrix(float(view_angle_rad), 0.0, 0.0), np.zeros(3))
                      if tool_kind.camera else None),
    )


_LINK_NAMES: dict[str, list[str]] = {}


def _link_names(kind: RobotKind) -> list[str]:
    if kind.name not in _LINK_NAMES:
        _LINK_NAMES[kind.name] = link_frame_names(kind)
    return _LINK_NAMES[kind.name]
