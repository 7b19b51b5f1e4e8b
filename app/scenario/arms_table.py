"""The ``[arms.<name>]`` tables: names, arm models (built in or from a URDF), tools,
start joints and grasp, and the checks across arms (reach, cameras)."""

from __future__ import annotations

import dataclasses
import functools
import math
import re
from pathlib import Path
from typing import Any, NoReturn

from app.errors import ModelError
from app.scenario import ranges
from app.scenario.rules import (
    Rule,
    angles,
    as_table,
    dotted,
    fail,
    number,
    number_in,
    numbers,
    one_of,
    point,
    read_table,
    string,
    vec3,
)
from app.scenario.spec import ArmSpec, CameraTarget, TaskSpec
from app.scenario.targets_table import target_rule

ARM_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,31}")
"""An arm's name is a path component of the live scene (``/<name>/...``): a letter,
then up to 31 letters, digits, ``_`` or ``-``."""
RESERVED_ARM_NAMES = frozenset({"floor", "body", "obstacles", "obstacle_spheres", "collision",
                                "WorldAxes", "camera", "endoscope", "scenario", "source",
                                "steps", "dt", "tasks"})
"""Top-level scene nodes that are not arms (the scene-name contract, docs/design.md;
``WorldAxes`` is viser's own), and top-level keys of ``metrics.json`` beside the
arms' (``camera``, ``obstacles``, ``steps``...)."""
MAX_ARMS = 4
"""Arms a scenario may define (at least 1)."""


@functools.cache
def robot_joints(robot: object, tool: object = None) -> tuple[int, int, float, float]:
    """``(arm joints, all joints, grasp lower [rad], grasp upper [rad])`` of an arm model
    (a name or a :class:`~app.model.robot.RobotKind`) with ``tool`` (default: the
    instrument, whose grasp range holds for the shipped tools)."""
    import pinocchio as pin

    from app.model.robot import build_arm_model

    arm = build_arm_model("probe", pin.SE3.Identity(), robot,  # type: ignore[arg-type]
                          tool if tool is not None else "instrument")  # type: ignore[arg-type]
    g = arm.grasp_index
    return arm.n_arm, arm.nq, float(arm.q_lower[g]), float(arm.q_upper[g])


def joints_rule(n_arm: int, n_all: int) -> Rule:
    """Rule for the start joints of a model with ``n_arm`` arm joints: those (the tool
    joints set to 0) or all its ``n_all`` joints (arm, tool pitch, yaw and grasp), e.g.
    7 or 10 for the Panda."""

    def read(value: object, where: str) -> tuple[float, ...]:
        q = numbers(value, where, (n_arm, n_all))
        for i, angle in enumerate(q):
            if abs(angle) > ranges.ANGLE_RAD:
                fail(f"{where}[{i}]", f"must be within [{-ranges.ANGLE_RAD:.4g}, "
                     f"{ranges.ANGLE_RAD:.4g}] [rad]", angle)
        return q + (0.0,) * (n_all - len(q))

    return read


def check_arm_name(name: str, where: str) -> None:
    """An arm name is a scene path component (:data:`ARM_NAME`) and no reserved node."""
    if not ARM_NAME.fullmatch(name):
        fail(where, "arm name must be a letter followed by at most 31 letters, digits, "
             "'_' or '-' (it is the arm's scene path /<name>/)", name)
    if name in RESERVED_ARM_NAMES:
        fail(where, "arm name must not be one of the scene's own nodes or metrics keys ("
             + ", ".join(sorted(RESERVED_ARM_NAMES)) + ")", name)


def angle_list(value: object, where: str) -> tuple[float, ...]:
    """Rule for a non-empty array of angles within ``+-ANGLE_RAD`` [rad]."""
    q = numbers(value, where, range(1, 65))
    for i, angle in enumerate(q):
        if abs(angle) > ranges.ANGLE_RAD:
            fail(f"{where}[{i}]", f"must be within [{-ranges.ANGLE_RAD:.4g}, "
                 f"{ranges.ANGLE_RAD:.4g}] [rad]", angle)
    return q


def strings(value: object, where: str) -> tuple[str, ...]:
    """Rule for an array of strings."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        fail(where, "must be an array of folder names (strings)", value)
    return tuple(value)


URDF_KEYS = ("mount_frame", "mount_xyz_m", "mount_rpy_rad", "ready_rad", "package_dirs")
"""Keys of an arm that only a URDF arm (``urdf``) takes."""
TOOL_URDF_KEYS = ("tool_pitch_joint", "tool_yaw_joint", "tool_grasp_joint", "tool_tip_frame",
                  "tool_radius_m")
"""Keys of an arm that only a tool URDF (``tool_urdf``) takes."""
MOUNT_M = 1.0
"""A tool's mount offset on its flange: every component within +-1 m."""
MIN_ARM_JOINTS = 6
"""Driven joints an arm needs before its tool: the RCM (2 rows) and the tip's 6D pose
(6 rows) over them and the tool's 2 wrist joints."""

ARM: dict[str, Rule] = {
    "robot": string,
    "tool": one_of("instrument", "laparoscope"),
    "view_angle_rad": number_in(ge=0, le=math.pi / 3, unit="rad"),
    "base_position_m": point,
    "base_rpy_rad": angles,
    "trocar_m": point,
    "initial_joints_rad": number,  # replaced per robot (joints_rule)
    "grasp_rad": number,  # replaced per robot: the model's grasp range
    "target": target_rule,
    "urdf": string,
    "mount_frame": string,
    "mount_xyz_m": vec3(bound=MOUNT_M),
    "mount_rpy_rad": angles,
    "ready_rad": angle_list,
    "package_dirs": strings,
    "tool_urdf": string,
    "tool_pitch_joint": string,
    "tool_yaw_joint": string,
    "tool_grasp_joint": string,
    "tool_tip_frame": string,
    "tool_radius_m": number_in(gt=0, le=0.05, unit="m"),
}


def robot_name(table: dict[str, Any], where: str) -> str:
    """The arm model an ``[arms.<name>]`` table names (default ``"panda"``), checked
    against :data:`app.model.robot.ROBOTS`."""
    from app.model.robot import DEFAULT_ROBOT, ROBOTS

    robot = one_of(*sorted(ROBOTS))(table.get("robot", DEFAULT_ROBOT), dotted(where, "robot"))
    return str(robot)


def check_exclusive(table: dict[str, Any], where: str) -> None:
    """``urdf`` or ``robot``, ``tool_urdf`` or ``tool``; the URDF keys only with theirs."""
    for own, other, keys in (("urdf", "robot", URDF_KEYS), ("tool_urdf", "tool", TOOL_URDF_KEYS)):
        if own in table and other in table:
            fail(dotted(where, other), f"give {other} or {own}, not both", table[other])
        for key in keys:
            if key in table and own not in table:
                fail(dotted(where, key), f"needs {own} (it describes that URDF)", table[key])


def existing_path(value: object, where: str, folder: Path | None, kind: str = "file") -> Path:
    """Where a path of the scenario file is: relative to its folder (without a file:
    to the working directory); it must exist."""
    text = string(value, where)
    path = Path(text)
    if not path.is_absolute():
        path = (folder if folder is not None else Path.cwd()) / path
    ok = path.is_dir() if kind == "folder" else path.is_file()
    if not ok:
        base = f" (relative paths are relative to {folder})" if folder is not None else ""
        fail(where, f"no such {kind}{base}", text)
    return path.resolve()


def model_error(where: str, exc: ModelError, table: dict[str, Any], default: str) -> NoReturn:
    """A model error as the one-line scenario error of the key it is about (the key its
    message starts with, when the table has it; else ``default``)."""
    message = str(exc)
    first = message.split(" ", 1)[0].split("[", 1)[0]
    key = first if first in table else default
    fail(dotted(where, key), message, table.get(key))


def urdf_models(table: dict[str, Any], where: str, folder: Path | None) -> dict[str, Any]:
    """Read the URDF keys of an arm, build its models (checked) and return the spec
    fields they give (paths included) beside the kinds (``_robot_kind``, ``_tool_kind``)."""
    from app.model.robot import ToolGeometry, urdf_robot_kind, urdf_tool_kind

    out: dict[str, Any] = {}
    if "urdf" in table:
        path = existing_path(table["urdf"], dotted(where, "urdf"), folder)
        dirs = tuple(existing_path(d, f"{dotted(where, 'package_dirs')}[{i}]", folder, "folder")
                     for i, d in enumerate(strings(table.get("package_dirs", []),
                                                   dotted(where, "package_dirs"))))
        got = {key: ARM[key](table[key], dotted(where, key)) for key in URDF_KEYS
               if key in table}
        try:
            kind = urdf_robot_kind(path, got.get("mount_frame"),
                                   got.get("mount_xyz_m", (0.0, 0.0, 0.0)),
                                   got.get("mount_rpy_rad", (0.0, 0.0, 0.0)),
                                   got.get("ready_rad"), dirs)
        except ModelError as exc:
            model_error(where, exc, table, "urdf")
        n = len(kind.ready_rad)
        if n < MIN_ARM_JOINTS:
            fail(dotted(where, "urdf"), f"the chain to {kind.flange_frame!r} has {n} driven "
                 f"joints; an arm needs at least {MIN_ARM_JOINTS} (the RCM and the tip's 6D "
                 f"pose: 8 rows over its joints and the tool's 2 wrist joints)", table["urdf"])
        out.update(urdf_path=path, package_paths=dirs or None, _robot_kind=kind)
    if "tool_urdf" in table:
        path = existing_path(table["tool_urdf"], dotted(where, "tool_urdf"), folder)
        got = {key: ARM[key](table[key], dotted(where, key)) for key in TOOL_URDF_KEYS
               if key in table}
        try:
            tool = urdf_tool_kind(path, got.get("tool_pitch_joint"), got.get("tool_yaw_joint"),
                                  got.get("tool_grasp_joint"), got.get("tool_tip_frame"),
                                  got.get("tool_radius_m", ToolGeometry.shaft_radius_m))
        except ModelError as exc:
            model_error(where, exc, table, "tool_urdf")
        out.update(tool_urdf_path=path, _tool_kind=tool)
    else:
        out["_tool_kind"] = None
    return out


def read_arm(name: str, value: object, where: str, folder: Path | None = None) -> ArmSpec:
    """Read one ``[arms.<name>]`` table; its ``robot`` (or ``urdf``) and tool set the
    joint counts and the grasp range."""
    table = as_table(value, where, ARM)
    check_exclusive(table, where)
    found = urdf_models(table, where, folder)
    kind = found.pop("_robot_kind", None)
    tool = found.pop("_tool_kind")
    robot = kind if kind is not None else robot_name(table, where)
    try:
        n_arm, n_all, grasp_lo, grasp_hi = robot_joints(robot, tool)
    except ModelError as exc:
        model_error(where, exc, table, "urdf" if kind is not None else "robot")
    rules = {**ARM, "robot": lambda value, where: robot,
             "initial_joints_rad": joints_rule(n_arm, n_all),
             "grasp_rad": number_in(ge=grasp_lo, le=grasp_hi, unit="rad")}
    spec = read_table(table, where, rules, ("base_position_m", "trocar_m", "target"))
    spec.setdefault("base_rpy_rad", (0.0, 0.0, 0.0))
    if kind is None:
        spec.setdefault("robot", robot)
    else:
        spec["robot"] = None
    if "tool_urdf" in table:
        spec["tool"] = None
    spec.update(found)
    if isinstance(spec["target"], CameraTarget) and spec.get("tool") != "laparoscope":
        fail(dotted(where, "target.kind"), "'camera' needs tool = \"laparoscope\"", "camera")
    return ArmSpec(name=name, **spec)


def check_reach(arms: tuple[ArmSpec, ...], tasks: TaskSpec) -> None:
    """Every trocar within the arm's reach plus its tool's length from its first joint,
    and a tool URDF's shaft longer than the deepest insertion bound."""
    import numpy as np
    import pinocchio as pin

    from app.model.robot import arm_reach_m, build_arm_model, first_joint_position
    from app.scenario.arm_models import robot_of, tool_of
    from app.scenario.trajectory import rotation_from_rpy

    for spec in arms:
        where = f"arms.{spec.name}"
        kind, tool = robot_of(spec), tool_of(spec)
        T = pin.SE3(rotation_from_rpy(spec.base_rpy_rad), np.asarray(spec.base_position_m, float))
        arm = build_arm_model(spec.name, T, kind, tool)
        shoulder = first_joint_position(arm)
        g = arm.geometry
        tool_m = g.shaft_length_m + g.wrist_length_m + g.jaw_length_m
        reach = arm_reach_m(kind)
        distance = float(np.linalg.norm(np.asarray(spec.trocar_m, float) - shoulder))
        if distance > reach + tool_m:
            fail(dotted(where, "trocar_m"), f"out of the arm's reach: {distance:.3f} m from "
                 f"its first joint at ({', '.join(f'{x:.3f}' for x in shoulder)}) m, the arm "
                 f"reaches at most {reach:.3f} m + {tool_m:.3f} m of tool "
                 f"({distance - reach - tool_m:.3f} m too far)", spec.trocar_m)
        if tool.straight and tasks.tracking != "position_first":
            fail(dotted(where, "tool_urdf"), f"a straight tool (no pitch and yaw joints) "
                 f"cannot track a 6D pose: its orientation follows the shaft; set "
                 f"tasks.tracking = \"position_first\" (tasks.tracking is "
                 f"{tasks.tracking!r})", spec.tool_urdf)
        if (spec.tool_urdf is not None and tasks.insertion_limits
                and g.shaft_length_m <= tasks.shaft_trocar_max_m):
            fail(dotted(where, "tool_urdf"), f"the tool's shaft is {g.shaft_length_m:.3f} m, "
                 f"not longer than tasks.shaft_trocar_max_m ({tasks.shaft_trocar_max_m:g} m, "
                 f"the shallowest insertion): set that below the shaft's length",
                 spec.tool_urdf)


def check_cameras(arms: tuple[ArmSpec, ...]) -> tuple[ArmSpec, ...]:
    """Every camera arm follows other arms that exist (default: all the others)."""
    names = [a.name for a in arms]
    out = []
    for arm in arms:
        target = arm.target
        if isinstance(target, CameraTarget):
            where = f"arms.{arm.name}.target.follow"
            follow = target.follow or tuple(n for n in names if n != arm.name)
            for n in follow:
                if n not in names or n == arm.name:
                    fail(where, f"must name other arms of this scenario ({', '.join(names)})",
                         list(target.follow))
            if not follow:
                fail(where, "a camera needs at least one other arm to follow", [])
            arm = dataclasses.replace(arm, target=dataclasses.replace(target, follow=follow))
        out.append(arm)
    return tuple(out)
