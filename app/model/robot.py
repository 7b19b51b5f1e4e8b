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

Frames are expressed in the world: the arm base placement ``T_world_base`` is
folded into the model's first joint placement, so ``data.oMf`` is ``T_world_frame``.
"""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model import urdf as urdf_files
from app.resources import assets_dir

TOOL_URDF_NAME = "surgical_tool.urdf"
"""The instrument's URDF, a package data file (:func:`app.resources.assets_dir`)."""

TOOL_JOINTS = 3
"""Tool joints appended after the arm's: pitch, yaw (driven) and grasp (set by the user)."""


@dataclass(frozen=True)
class RobotKind:
    """An arm model of example-robot-data that can carry the surgical tool.

    Attributes:
        name: the scenario's ``arms.<name>.robot`` value (a scenario's own URDF: its path).
        urdf: URDF path below example-robot-data's ``robots`` folder, or an absolute
            path (a scenario's own URDF).
        flange_frame: frame the tool is mounted on (its z axis points out of the flange).
        ready_rad: nominal posture with the flange pointing down, the seed of the
            initial IK [rad].
        drop_joints: joints removed from the URDF model (e.g. the Panda's fingers).
        drop_links: links whose visuals are not drawn (the Panda's hand: the tool
            replaces it).
        xml: the checked URDF text of a scenario's own URDF (:mod:`app.model.urdf`);
            empty for the built-in arms (read from ``urdf``).
        package_dirs: folders that resolve the URDF's ``package://`` meshes (absolute;
            the built-in arms use example-robot-data's ``share`` folder).
        mount_xyz_m, mount_rpy_rad: the tool's placement on the flange frame.
        continuous: driven joints that are continuous in the URDF, bounded to +-pi.
    """

    name: str
    urdf: str
    flange_frame: str
    ready_rad: tuple[float, ...]
    drop_joints: tuple[str, ...] = ()
    drop_links: tuple[str, ...] = ()
    xml: str = ""
    package_dirs: tuple[str, ...] = ()
    mount_xyz_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    mount_rpy_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)
    continuous: tuple[str, ...] = ()

    @property
    def mount(self) -> pin.SE3:
        """The tool base's placement in the flange frame."""
        return pin.SE3(pin.rpy.rpyToMatrix(*map(float, self.mount_rpy_rad)),
                       np.asarray(self.mount_xyz_m, float))


ROBOTS: dict[str, RobotKind] = {
    # Franka's "ready" posture.
    "panda": RobotKind("panda", "panda_description/urdf/panda.urdf", "panda_link8",
                       (0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785),
                       ("panda_finger_joint1", "panda_finger_joint2"),
                       ("panda_hand", "panda_leftfinger", "panda_rightfinger")),
    # Elbow up, wrist down: the flange 0.43 m above the base, pointing at the floor.
    "ur5": RobotKind("ur5", "ur_description/urdf/ur5_robot.urdf", "tool0",
                     (0.0, -1.571, 1.571, -1.571, -1.571, 0.0)),
    # Elbow up, wrist down: the flange (link_eef, on link7) 0.40 m ahead of and 0.40 m
    # above the base, its z axis at the floor (found with pinocchio, checked in
    # tests/test_urdf_arms.py); joints 3, 5 and 7 at 0.
    "xarm7": RobotKind("xarm7", "xarm_description/urdf/xarm7.urdf", "link_eef",
                       (0.0, -0.2470, 0.0, 0.9095, 0.0, 1.1565, 0.0)),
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
    xml: str = ""
    """A scenario's tool URDF in the app's tool layout (:func:`urdf_tool_kind`); empty
    for the shipped tools (``urdf`` in the package's assets)."""
    straight: bool = False
    """A tool URDF without pitch and yaw joints (locked in the model): the tip's
    orientation follows the shaft, so only the RCM and the tip's position are held
    (``tasks.tracking = "position_first"``)."""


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
    """The URDF of an arm model (a scenario's own: its absolute path).

    Raises:
        ModelError: the file is not installed.
    """
    path = Path(kind.urdf) if Path(kind.urdf).is_absolute() else robots_dir() / kind.urdf
    if not path.is_file():  # pragma: no cover - install problem
        raise ModelError(f"{kind.name} URDF not found: {path}")
    return path


def panda_description_dir() -> Path:
    """Folder of the Panda description installed by the ``example-robot-data`` wheel."""
    return robot_urdf(ROBOTS["panda"]).parent.parent


_BASE_MODEL_CACHE: dict[tuple[RobotKind, ToolKind], pin.Model] = {}


def robot_kind(name: str | RobotKind) -> RobotKind:
    """The :class:`RobotKind` called ``name`` (a kind is returned as it is).

    Raises:
        ModelError: no such arm model (the message lists the known ones).
    """
    if isinstance(name, RobotKind):
        return name
    try:
        return ROBOTS[name]
    except KeyError:
        raise ModelError(f"unknown robot {name!r}; known: {', '.join(sorted(ROBOTS))}") from None


def _check_ready(name: str, ready: Sequence[float], lower: Sequence[float],
                 upper: Sequence[float], driven: Sequence[str]) -> tuple[float, ...]:
    if len(ready) != len(driven):
        raise ModelError(f"ready_rad has {len(ready)} angles, the chain has {len(driven)} "
                         f"driven joints ({', '.join(driven)})")
    for k, (q, lo, hi) in enumerate(zip(ready, lower, upper, strict=True)):
        if not lo <= q <= hi:
            raise ModelError(f"ready_rad[{k}] = {q:g} is outside joint {driven[k]!r}'s range "
                             f"[{lo:g}, {hi:g}]")
    return tuple(float(q) for q in ready)


def urdf_robot_kind(path: Path, mount_frame: str | None = None,
                    mount_xyz_m: Sequence[float] = (0.0, 0.0, 0.0),
                    mount_rpy_rad: Sequence[float] = (0.0, 0.0, 0.0),
                    ready_rad: Sequence[float] | None = None,
                    package_dirs: Sequence[Path] = ()) -> RobotKind:
    """The arm model of a scenario's own URDF (``arms.<name>.urdf``).

    Args:
        path: the URDF file (absolute).
        mount_frame: the link the tool is mounted on (default: the last link of the
            longest chain, :func:`app.model.urdf.read_arm`).
        mount_xyz_m, mount_rpy_rad: the tool's placement on that link.
        ready_rad: the IK's seed posture, one angle per driven joint (default: the
            middle of every joint's range).
        package_dirs: folders that resolve ``package://`` meshes (absolute).

    Raises:
        ModelError: one line naming the fault (:mod:`app.model.urdf`).
    """
    path = Path(path).resolve()
    return _urdf_robot_kind(path, _digest(path), mount_frame, tuple(map(float, mount_xyz_m)),
                            tuple(map(float, mount_rpy_rad)),
                            None if ready_rad is None else tuple(map(float, ready_rad)),
                            tuple(str(Path(d).resolve()) for d in package_dirs))


def _digest(path: Path) -> str:
    """The file's content hash (the model caches' key: an edited file is read again);
    empty when the file cannot be read (the reader then says why)."""
    try:
        return hashlib.sha256(path.read_bytes()).hexdigest()
    except OSError:
        return ""


@functools.lru_cache(maxsize=64)
def _urdf_robot_kind(path: Path, digest: str, mount_frame: str | None,
                     mount_xyz_m: tuple[float, ...], mount_rpy_rad: tuple[float, ...],
                     ready_rad: tuple[float, ...] | None,
                     package_dirs: tuple[str, ...]) -> RobotKind:
    arm = urdf_files.read_arm(path, mount_frame)
    ready = _check_ready(str(path), arm.middle_rad if ready_rad is None else ready_rad,
                         arm.lower_rad, arm.upper_rad, arm.driven)
    kind = RobotKind(str(path), str(path), arm.mount_frame, ready, drop_joints=arm.dropped,
                     xml=arm.xml, package_dirs=package_dirs,
                     mount_xyz_m=(mount_xyz_m[0], mount_xyz_m[1], mount_xyz_m[2]),
                     mount_rpy_rad=(mount_rpy_rad[0], mount_rpy_rad[1], mount_rpy_rad[2]),
                     continuous=arm.continuous)
    _arm_tool_model(kind)  # pinocchio's own checks, once
    return kind


def urdf_tool_kind(path: Path, pitch_joint: str | None = None, yaw_joint: str | None = None,
                   grasp_joint: str | None = None, tip_frame: str | None = None,
                   radius_m: float = ToolGeometry.shaft_radius_m) -> ToolKind:
    """The tool of a scenario's own URDF (``arms.<name>.tool_urdf``), in the app's tool
    layout (:func:`app.model.urdf.read_tool`); its capsules have radius ``radius_m``.

    Raises:
        ModelError: one line naming the fault.
    """
    path = Path(path).resolve()
    return _urdf_tool_kind(path, _digest(path), pitch_joint, yaw_joint, grasp_joint,
                           tip_frame, float(radius_m))


@functools.lru_cache(maxsize=64)
def _urdf_tool_kind(path: Path, digest: str, pitch: str | None, yaw: str | None,
                    grasp: str | None, tip: str | None, radius_m: float) -> ToolKind:
    tool = urdf_files.read_tool(path, pitch, yaw, grasp, tip)
    geometry = ToolGeometry(shaft_length_m=tool.shaft_length_m, shaft_radius_m=radius_m,
                            wrist_length_m=tool.wrist_length_m,
                            jaw_length_m=tool.jaw_length_m, jaw_radius_m=radius_m)
    return ToolKind(str(path), str(path), geometry, xml=tool.xml, straight=not tool.wrist)


def arm_urdf_text(kind: RobotKind) -> str:
    """The URDF text of an arm model (a scenario's: as checked, continuous joints bounded)."""
    if kind.xml:
        return kind.xml
    path = robot_urdf(kind)
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:  # pragma: no cover - install problem
        raise ModelError(f"{path}: cannot read the URDF: {exc}") from exc


@functools.lru_cache(maxsize=64)
def visual_urdf(kind: RobotKind) -> tuple[str, tuple[str, ...]]:
    """The arm's URDF text with every mesh reference an absolute path, and the mesh
    references that were not found (their links drawn as the collision shape, or not
    at all: :func:`app.model.urdf.resolve_visuals`)."""
    dirs = ([Path(d) for d in kind.package_dirs] if kind.package_dirs
            else [robots_dir().parent.parent])
    return urdf_files.resolve_visuals(arm_urdf_text(kind), robot_urdf(kind).parent, dirs)


def missing_meshes(kind: RobotKind) -> tuple[str, ...]:
    """Visual mesh references of the arm's URDF that are not found."""
    return visual_urdf(kind)[1]


def _tool_model(tool: ToolKind) -> pin.Model:
    if tool.xml:
        return urdf_files.build_model(tool.xml)
    tool_urdf = assets_dir() / tool.urdf
    if not tool_urdf.is_file():
        raise ModelError(f"tool URDF not found: {tool_urdf}")
    return pin.buildModelFromUrdf(str(tool_urdf))


def _arm_tool_model(kind: RobotKind, tool: ToolKind | None = None) -> pin.Model:
    """The arm without its hand, the tool appended at the flange (base at origin)."""
    tool = tool or TOOLS["instrument"]
    key = (kind, tool)
    if key in _BASE_MODEL_CACHE:
        return _BASE_MODEL_CACHE[key]
    arm = (urdf_files.build_model(kind.xml) if kind.xml
           else pin.buildModelFromUrdf(str(robot_urdf(kind))))
    if kind.drop_joints:
        drop = [arm.getJointId(n) for n in kind.drop_joints]
        arm = pin.buildReducedModel(arm, drop, pin.neutral(arm))
    if len(kind.ready_rad) != arm.nq:
        raise ModelError(f"{kind.name}: ready posture has {len(kind.ready_rad)} joints, "
                         f"the model {arm.nq}")
    flange = body_frame(arm, kind.flange_frame, kind.name)
    tool_model = _tool_model(tool)
    clash = ({f.name for f in arm.frames} & {f.name for f in tool_model.frames}) - {"universe"}
    if clash:
        raise ModelError(f"the arm URDF's link or joint {sorted(clash)[0]!r} has the name of a "
                         f"frame of the tool ({', '.join(f.name for f in tool_model.frames[1:])}"
                         f"): rename it")
    try:
        model = pin.appendModel(arm, tool_model, flange, kind.mount)
    except (ValueError, RuntimeError) as exc:  # pragma: no cover - checked above
        raise ModelError(" ".join(f"cannot mount the tool on {kind.flange_frame!r}: "
                                  f"{exc}".split())) from None
    if model.nq != arm.nq + TOOL_JOINTS or model.nv != model.nq:
        raise ModelError(f"{kind.name}: expected {arm.nq + TOOL_JOINTS} revolute joints in "
                         f"the arm+tool model, got nq={model.nq}, nv={model.nv}")
    _BASE_MODEL_CACHE[key] = model
    return model


def body_frame(model: pin.Model, name: str, owner: str = "the model") -> int:
    """The id of the BODY frame (a URDF link) called ``name``: a link may share its name
    with a joint (a JOINT or FIXED_JOINT frame), which a lookup by name alone cannot
    tell apart.

    Raises:
        ModelError: the model has no such link.
    """
    if not model.existFrame(name, pin.FrameType.BODY):
        raise ModelError(f"{owner}: no link {name!r} in the model")
    return int(model.getFrameId(name, pin.FrameType.BODY))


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
