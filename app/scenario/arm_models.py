"""The arm and tool models an ``[arms.<name>]`` table names: a built-in one by name, or
the scenario's own URDFs (``urdf``, ``tool_urdf``), read and checked once (cached)."""

from __future__ import annotations

from pathlib import Path

from app.model.robot import (
    ROBOTS,
    TOOLS,
    RobotKind,
    ToolGeometry,
    ToolKind,
    urdf_robot_kind,
    urdf_tool_kind,
)
from app.scenario.spec import ArmSpec


def robot_of(spec: ArmSpec) -> RobotKind:
    """The arm model of ``spec`` (built-in, or its ``urdf`` at ``urdf_path``).

    Raises:
        ModelError: the URDF is not usable (one line naming the fault).
    """
    if spec.urdf_path is None:
        return ROBOTS[spec.robot or "panda"]
    return urdf_robot_kind(Path(spec.urdf_path), spec.mount_frame,
                           spec.mount_xyz_m or (0.0, 0.0, 0.0),
                           spec.mount_rpy_rad or (0.0, 0.0, 0.0), spec.ready_rad,
                           spec.package_paths or ())


def tool_of(spec: ArmSpec) -> ToolKind:
    """The tool of ``spec`` (built-in, or its ``tool_urdf`` at ``tool_urdf_path``).

    Raises:
        ModelError: the tool URDF is not usable (one line naming the fault).
    """
    if spec.tool_urdf_path is None:
        return TOOLS[spec.tool or "instrument"]
    radius = ToolGeometry.shaft_radius_m if spec.tool_radius_m is None else spec.tool_radius_m
    return urdf_tool_kind(Path(spec.tool_urdf_path), spec.tool_pitch_joint,
                          spec.tool_yaw_joint, spec.tool_grasp_joint, spec.tool_tip_frame,
                          radius, spec.package_paths or ())
