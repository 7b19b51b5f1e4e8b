"""The arm and tool models an arm may carry: the built-in ones by name (:data:`ROBOTS`,
:data:`TOOLS`) and the kinds a scenario's own URDF makes (:mod:`app.model.urdf_kinds`).
"""

from __future__ import annotations

from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model.urdf_tool import ToolVisual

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

    mount_reason: str = ""
    """Without ``mount_frame``: how the mount was chosen (:mod:`app.model.mount`), for
    the messages that refuse it; empty otherwise."""
    mount_candidates: tuple[str, ...] = ()
    """Without ``mount_frame``: links that could be named as ``mount_frame`` instead."""

    def mount_advice(self, arm: str) -> str:
        """For a refused start of arm ``arm``: which mount was chosen, why, and what to
        set instead; empty when the scenario named ``mount_frame``."""
        if not self.mount_reason:
            return ""
        names = ", ".join(self.mount_candidates[:6])
        return (f"{self.mount_reason}: set arms.{arm}.mount_frame (one of {names}; the "
                f"tool's shaft runs along its z axis) and mount_rpy_rad")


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
    # tests/core/test_urdf_arms.py); joints 3, 5 and 7 at 0.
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
    visuals: tuple[ToolVisual, ...] = ()
    """A scenario's tool URDF: its visual meshes on the tool frames (for a viewer to
    draw instead of the capsules); empty for the shipped tools."""


TOOLS: dict[str, ToolKind] = {
    "instrument": ToolKind("instrument", TOOL_URDF_NAME, ToolGeometry()),
    # A rigid 10 mm scope: its wrist joints are locked (assets/laparoscope.urdf).
    "laparoscope": ToolKind("laparoscope", "laparoscope.urdf",
                            ToolGeometry(shaft_length_m=0.296, shaft_radius_m=0.005,
                                         wrist_length_m=0.002, jaw_length_m=0.002,
                                         jaw_radius_m=0.005), camera=True),
}
"""The tools a scenario may name (``arms.<name>.tool``; default ``"instrument"``)."""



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



__all__ = ["DEFAULT_ROBOT", "ROBOTS", "TOOLS", "TOOL_JOINTS", "TOOL_URDF_NAME", "RobotKind",
           "ToolGeometry", "ToolKind", "panda_description_dir", "robot_kind", "robot_urdf",
           "robots_dir"]
