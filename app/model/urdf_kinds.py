"""The arm and tool kinds of a scenario's own URDF files (``arms.<name>.urdf``,
``tool_urdf``), read and checked once per file content (:mod:`app.model.urdf`), and the
arms' URDF texts with their meshes found (:func:`visual_urdf`)."""

from __future__ import annotations

import functools
import hashlib
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model import urdf as urdf_files
from app.model.assembly import _arm_tool_model, arm_alone, body_frame
from app.model.kinds import RobotKind, ToolGeometry, ToolKind, robot_urdf, robots_dir
from app.model.ready import roll_to_base_x, tool_down_posture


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
        mount_frame: the link the tool is mounted on, the tool's shaft along its z axis
            (default: :func:`app.model.mount.default_mount`, its flange turned so the
            shaft runs along the arm's approach and, at the ready posture, the flange's
            x axis along the base's x).
        mount_xyz_m, mount_rpy_rad: the tool's placement on that link (without
            ``mount_frame``: on that flange).
        ready_rad: the start search's seed posture, one angle per driven joint
            (default: :func:`app.model.ready.tool_down_posture`, the tool pointing
            down ahead of the arm; the middle of every joint's range when none is
            found).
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


MIN_ARM_JOINTS = 6
"""Driven joints an arm needs before its tool (the RCM and the tip's 6D pose)."""


@functools.lru_cache(maxsize=64)
def _urdf_robot_kind(path: Path, digest: str, mount_frame: str | None,
                     mount_xyz_m: tuple[float, ...], mount_rpy_rad: tuple[float, ...],
                     ready_rad: tuple[float, ...] | None,
                     package_dirs: tuple[str, ...]) -> RobotKind:
    arm = urdf_files.read_arm(path, mount_frame)
    default = arm.default
    if default is not None and len(arm.driven) < MIN_ARM_JOINTS:
        raise ModelError(f"the chain to {arm.mount_frame!r} has {len(arm.driven)} driven "
                         f"joints; an arm needs at least {MIN_ARM_JOINTS} (the RCM and the "
                         f"tip's 6D pose): {default.reason}; set mount_frame to a link of a "
                         f"chain with more driven joints (e.g. "
                         f"{', '.join(default.candidates[:6])}), if the file has one")
    ready = _check_ready(str(path), arm.middle_rad if ready_rad is None else ready_rad,
                         arm.lower_rad, arm.upper_rad, arm.driven)
    user = pin.SE3(pin.rpy.rpyToMatrix(*mount_rpy_rad), np.asarray(mount_xyz_m, float))
    kind = RobotKind(str(path), str(path), arm.mount_frame, ready, drop_joints=arm.dropped,
                     xml=arm.xml, package_dirs=package_dirs, continuous=arm.continuous)
    model = arm_alone(kind)
    frame = body_frame(model, arm.mount_frame, str(path))
    R = default.R if default is not None else np.eye(3)
    if ready_rad is None:
        found = tool_down_posture(model, frame, pin.SE3(R, np.zeros(3)) * user,
                                  model.lowerPositionLimit, model.upperPositionLimit,
                                  keep_roll=default is None)
        if found is not None:
            ready = tuple(float(x) for x in found)
    if default is not None:
        R = roll_to_base_x(model, frame, R, np.asarray(ready, float))
    mount = pin.SE3(R, np.zeros(3)) * user
    xyz = tuple(float(x) for x in mount.translation)
    rpy = tuple(float(x) for x in pin.rpy.matrixToRpy(mount.rotation))
    kind = replace(kind, ready_rad=ready, mount_xyz_m=(xyz[0], xyz[1], xyz[2]),
                   mount_rpy_rad=(rpy[0], rpy[1], rpy[2]),
                   mount_reason=default.reason if default is not None else "",
                   mount_candidates=default.candidates if default is not None else ())
    _arm_tool_model(kind)  # pinocchio's own checks, once
    return kind


def urdf_tool_kind(path: Path, pitch_joint: str | None = None, yaw_joint: str | None = None,
                   grasp_joint: str | None = None, tip_frame: str | None = None,
                   radius_m: float = ToolGeometry.shaft_radius_m,
                   package_dirs: Sequence[Path] = ()) -> ToolKind:
    """The tool of a scenario's own URDF (``arms.<name>.tool_urdf``), in the app's tool
    layout (:func:`app.model.urdf.read_tool`); its capsules have radius ``radius_m``,
    its visual meshes are found in ``package_dirs`` (then its folder).

    Raises:
        ModelError: one line naming the fault.
    """
    path = Path(path).resolve()
    return _urdf_tool_kind(path, _digest(path), pitch_joint, yaw_joint, grasp_joint,
                           tip_frame, float(radius_m),
                           tuple(str(Path(d).resolve()) for d in package_dirs))


@functools.lru_cache(maxsize=64)
def _urdf_tool_kind(path: Path, digest: str, pitch: str | None, yaw: str | None,
                    grasp: str | None, tip: str | None, radius_m: float,
                    package_dirs: tuple[str, ...] = ()) -> ToolKind:
    tool = urdf_files.read_tool(path, pitch, yaw, grasp, tip, [Path(d) for d in package_dirs])
    geometry = ToolGeometry(shaft_length_m=tool.shaft_length_m, shaft_radius_m=radius_m,
                            wrist_length_m=tool.wrist_length_m,
                            jaw_length_m=tool.jaw_length_m, jaw_radius_m=radius_m)
    return ToolKind(str(path), str(path), geometry, xml=tool.xml, straight=not tool.wrist,
                    visuals=tool.visuals)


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



__all__ = ["arm_urdf_text", "missing_meshes", "urdf_robot_kind", "urdf_tool_kind",
           "visual_urdf"]
