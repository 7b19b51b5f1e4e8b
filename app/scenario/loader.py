"""Read a TOML scenario file into the frozen dataclasses of :mod:`app.scenario.spec`.

Validation is table driven: each TOML table has a dict of *rules* (key -> converter).
A converter takes the raw value and its dotted path and returns the typed value, or
raises with a message naming that path.  Keys absent from the file are left out, so
the defaults come from the dataclasses.  Every error surfaces as one
:class:`~app.errors.ScenarioError` line ``<file>: <dotted.field>: <problem>, got <value>``.

``--set dotted.key=value`` overrides are applied onto the raw TOML dict before
validation, so they are checked exactly like the file itself.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import functools
import math
import operator
import re
import sys
from collections.abc import Callable, Collection, Iterable, Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any, NoReturn

from app.errors import ModelError, ScenarioError
from app.scenario import meshfile, ranges
from app.scenario.spec import (
    ArmSpec,
    CameraTarget,
    CircleTarget,
    CollisionSpec,
    FixedTarget,
    ObstacleSpec,
    Scenario,
    TaskSpec,
    TeleopTarget,
    Vec3,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 fallback declared in pyproject.toml
    import tomli as tomllib

__all__ = [
    "apply_overrides",
    "load_scenario",
    "parse_overrides",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_warnings",
]

Rule = Callable[[object, str], Any]
"""Converter of one raw TOML value, given its dotted path."""

Override = tuple[list[str], object]
"""A parsed ``--set``: the key path and the value."""

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")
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
_NOTHING = object()


class _Invalid(Exception):
    """Internal: a field is invalid; the message still lacks the file name."""


# --------------------------------------------------------------------------- helpers


def _show(value: object, limit: int = 80) -> str:
    """Return ``repr(value)``, shortened to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _fail(where: str, what: str, value: object = _NOTHING) -> NoReturn:
    """Raise the internal error for the field at dotted path ``where``."""
    got = "" if value is _NOTHING else f", got {_show(value)}"
    raise _Invalid(f"{where or '(top level)'}: {what}{got}")


def _join(where: str, key: str) -> str:
    """Return the dotted path of ``key`` inside the table at ``where``."""
    return f"{where}.{key}" if where else key


def _error(message: str) -> ScenarioError:
    """Build the public error, with line breaks collapsed so that it is one line."""
    return ScenarioError(" ".join(message.splitlines()))


def _table(
    value: object, where: str, allowed: Collection[str] | None = None, context: str = ""
) -> dict[str, Any]:
    """Check that ``value`` is a table whose keys are all in ``allowed``.

    Args:
        value: the raw value.
        where: its dotted path.
        allowed: permitted keys; ``None`` accepts any key.
        context: appended to "unknown key", e.g. ``" for kind 'fixed'"``.

    Returns:
        The table itself.
    """
    if not isinstance(value, dict):
        _fail(where, "must be a table", value)
    if allowed is None:
        return value
    for key, item in value.items():
        if key not in allowed:
            what = "unknown table" if isinstance(item, dict) else "unknown key"
            close = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.75)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            _fail(_join(where, key), what + context + hint, item)
    return value


def _read(
    value: object,
    where: str,
    rules: Mapping[str, Rule],
    required: Iterable[str] = (),
    context: str = "",
) -> dict[str, Any]:
    """Validate a table against ``rules`` and convert the keys it contains.

    Args:
        value: the raw table.
        where: its dotted path.
        rules: converter of each permitted key.
        required: keys that must be present.
        context: see :func:`_table`.

    Returns:
        Converted values of the keys present, ready for ``Dataclass(**result)``.
    """
    table = _table(value, where, rules, context)
    for key in required:
        if key not in table:
            _fail(_join(where, key), "required key is missing")
    return {key: rules[key](item, _join(where, key)) for key, item in table.items()}


def _float(
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    unit: str = "",
) -> Rule:
    """Rule for a finite number (int or float, not bool) within optional bounds.

    ``unit`` (e.g. ``"m"``) is named in the message of an out-of-range value.
    """
    checks = [
        (test, f"{symbol} {bound!r}", bound)
        for test, symbol, bound in (
            (operator.gt, ">", gt),
            (operator.ge, ">=", ge),
            (operator.lt, "<", lt),
            (operator.le, "<=", le),
        )
        if bound is not None
    ]

    def read(value: object, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            _fail(where, "must be a number", value)
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            _fail(where, "must be finite", value)
        if not all(test(number, bound) for test, _, bound in checks):
            suffix = f" [{unit}]" if unit else ""
            _fail(where, "must be " + " and ".join(text for _, text, _ in checks) + suffix,
                  value)
        return number

    return read


_number = _float()


def _bool(value: object, where: str) -> bool:
    """Rule for a TOML boolean (``true``/``false``; numbers are rejected)."""
    if not isinstance(value, bool):
        _fail(where, "must be a boolean (true or false)", value)
    return value


def _str(value: object, where: str) -> str:
    """Rule for a string."""
    if not isinstance(value, str):
        _fail(where, "must be a string", value)
    return value


def _one_of(*options: object) -> Rule:
    """Rule for a value equal to, and of the same type as, one of ``options``."""

    def read(value: object, where: str) -> Any:
        if not any(type(value) is type(opt) and value == opt for opt in options):
            _fail(where, "must be one of " + ", ".join(map(repr, options)), value)
        return value

    return read


def _numbers(value: object, where: str, lengths: Collection[int]) -> tuple[float, ...]:
    """Convert an array of finite numbers whose length is one of ``lengths``."""
    if not isinstance(value, (list, tuple)):
        _fail(where, "must be an array of numbers", value)
    if len(value) not in lengths:
        counts = " or ".join(map(str, lengths))
        _fail(where, f"must have {counts} numbers, not {len(value)}", value)
    return tuple(_number(item, f"{where}[{i}]") for i, item in enumerate(value))


def _vec3(*, nonzero: bool = False, bound: float = ranges.WORKSPACE_M, unit: str = "m") -> Rule:
    """Rule for ``[x, y, z]`` with every component within ``+-bound``; ``nonzero``
    rejects vectors of norm below 1e-6 (directions)."""

    def read(value: object, where: str) -> Vec3:
        x, y, z = _numbers(value, where, (3,))
        if max(abs(x), abs(y), abs(z)) > bound:
            _fail(where, f"must have every component within [{-bound:g}, {bound:g}] [{unit}]",
                  value)
        if nonzero and math.sqrt(x * x + y * y + z * z) < 1e-6:
            _fail(where, "must have a nonzero norm", value)
        return (x, y, z)

    return read


_point = _vec3()
_angles = _vec3(bound=ranges.ANGLE_RAD, unit="rad")
_direction = _vec3(nonzero=True, bound=1e3, unit="")


@functools.cache
def _robot_joints(robot: object, tool: object = None) -> tuple[int, int, float, float]:
    """``(arm joints, all joints, grasp lower [rad], grasp upper [rad])`` of an arm model
    (a name or a :class:`~app.model.robot.RobotKind`) with ``tool`` (default: the
    instrument, whose grasp range holds for the shipped tools)."""
    import pinocchio as pin

    from app.model.robot import build_arm_model

    arm = build_arm_model("probe", pin.SE3.Identity(), robot,  # type: ignore[arg-type]
                          tool if tool is not None else "instrument")  # type: ignore[arg-type]
    g = arm.grasp_index
    return arm.n_arm, arm.nq, float(arm.q_lower[g]), float(arm.q_upper[g])


def _joints(n_arm: int, n_all: int) -> Rule:
    """Rule for the start joints of a model with ``n_arm`` arm joints: those (the tool
    joints set to 0) or all its ``n_all`` joints (arm, tool pitch, yaw and grasp), e.g.
    7 or 10 for the Panda."""

    def read(value: object, where: str) -> tuple[float, ...]:
        q = _numbers(value, where, (n_arm, n_all))
        for i, angle in enumerate(q):
            if abs(angle) > ranges.ANGLE_RAD:
                _fail(f"{where}[{i}]", f"must be within [{-ranges.ANGLE_RAD:.4g}, "
                      f"{ranges.ANGLE_RAD:.4g}] [rad]", angle)
        return q + (0.0,) * (n_all - len(q))

    return read


def _waypoints(value: object, where: str) -> tuple[Vec3, ...]:
    """Rule for a non-empty array of points."""
    if not isinstance(value, (list, tuple)) or not value:
        _fail(where, "must be a non-empty array of [x, y, z] points", value)
    return tuple(_point(item, f"{where}[{i}]") for i, item in enumerate(value))


def _choose(
    table: dict[str, Any], where: str, key: str, options: Collection[str], default: str = ""
) -> str:
    """Read the selector ``key`` (``kind``, ``motion``) that picks a table's rules."""
    if key not in table and not default:
        _fail(_join(where, key), "required key is missing")
    return _one_of(*options)(table.get(key, default), _join(where, key))


def _named(value: object, where: str, read: Callable[[str, object, str], Any],
           check: Callable[[str, str], None] | None = None) -> tuple[Any, ...]:
    """Read a table of named sub-tables (arms, obstacles) with ``read(name, raw, path)``;
    ``check(name, path)`` replaces the default name rule (:data:`NAME`)."""
    items = []
    for name, raw in _table(value, where).items():
        path = _join(where, name)
        if check is not None:
            check(name, path)
        elif not NAME.fullmatch(name):
            _fail(path, f"name must match {NAME.pattern}", name)
        items.append(read(name, raw, path))
    return tuple(items)


def _arm_name(name: str, where: str) -> None:
    """An arm name is a scene path component (:data:`ARM_NAME`) and no reserved node."""
    if not ARM_NAME.fullmatch(name):
        _fail(where, "arm name must be a letter followed by at most 31 letters, digits, "
              "'_' or '-' (it is the arm's scene path /<name>/)", name)
    if name in RESERVED_ARM_NAMES:
        _fail(where, "arm name must not be one of the scene's own nodes or metrics keys ("
              + ", ".join(sorted(RESERVED_ARM_NAMES)) + ")", name)


# --------------------------------------------------------------------------- rules

_SCENARIO: dict[str, Rule] = {
    "name": _str,
    "description": _str,
    "dt_s": _float(ge=ranges.DT_S[0], le=ranges.DT_S[1], unit="s"),
    "duration_s": _float(gt=0, le=ranges.DURATION_S, unit="s"),
}

_rate = _float(ge=0, le=ranges.RATE_PER_S, unit="1/s")
_TASKS: dict[str, Rule] = {
    **{f.name: _bool for f in fields(TaskSpec) if isinstance(f.default, bool)},
    "rcm_rows": _one_of(1, 2),
    "tracking": _one_of("position_first", "6d"),
    "rcm_gain_per_s": _float(gt=0, le=ranges.RATE_PER_S, unit="1/s"),
    "tracking_gain_per_s": _rate,
    "insertion_gain_per_s": _rate,
    "tracking_max_linear_m_s": _float(gt=0, le=ranges.LINEAR_SPEED_M_S, unit="m/s"),
    "tracking_max_angular_rad_s": _float(gt=0, le=ranges.ANGULAR_SPEED_RAD_S, unit="rad/s"),
    "collision_gain_per_s": _float(ge=0, le=ranges.COLLISION_GAIN_PER_S, unit="1/s"),
    "collision_weight": _float(ge=0, le=ranges.WEIGHT_MAX),
    "manipulability_gain_per_s": _float(ge=0, le=ranges.MANIPULABILITY_GAIN_PER_S, unit="1/s"),
    "manipulability_weight": _float(ge=0, le=ranges.MANIPULABILITY_WEIGHT_MAX),
    "joint_centering_gain_per_s": _float(ge=0, le=ranges.MANIPULABILITY_GAIN_PER_S, unit="1/s"),
    "joint_centering_weight": _float(ge=0, le=ranges.MANIPULABILITY_WEIGHT_MAX),
    "damping": _float(ge=ranges.DAMPING[0], le=ranges.DAMPING[1]),
    "joint_limit_gain": _float(gt=0, le=1),
    "shaft_trocar_min_m": _float(ge=0, le=0.28, unit="m"),
    "shaft_trocar_max_m": _float(ge=0, le=0.28, unit="m"),
}

_COLLISION: dict[str, Rule] = {
    "activation_distance_m": _float(gt=0, le=ranges.ACTIVATION_M, unit="m"),
    "safety_distance_m": _float(ge=0, le=ranges.SAFETY_M, unit="m"),
    "damper_influence_distance_m": _float(gt=0, le=ranges.INFLUENCE_M, unit="m"),
    "damper_xi_m_s": _float(gt=0, le=ranges.LINEAR_SPEED_M_S, unit="m/s"),
    "tool_tool": _bool,
}

_POSE: dict[str, Rule] = {"kind": _str, "position_m": _point, "rpy_rad": _angles}
_CIRCLE: dict[str, Rule] = {
    "kind": _str,
    "centre_m": _point,
    "radius_m": _float(gt=0, le=ranges.RADIUS_M, unit="m"),
    "period_s": _float(gt=0, le=ranges.PERIOD_S, unit="s"),
    "normal": _direction,
    "phase_rad": _float(ge=-ranges.ANGLE_RAD, le=ranges.ANGLE_RAD, unit="rad"),
    "direction": _one_of(1, -1),
    "rpy_rad": _angles,
    "orientation_amplitude_rad": _float(ge=0, lt=math.pi / 2, unit="rad"),
    "orientation_axis": _direction,
}
def _band(value: object, where: str) -> tuple[float, float]:
    """Rule for a working-distance band ``[min, max]`` [m], 0 < min < max <= 0.5 m."""
    band = _numbers(value, where, (2,))
    if not 0.0 < band[0] < band[1] <= ranges.RADIUS_M:
        _fail(where, f"must be [min, max] with 0 < min < max <= {ranges.RADIUS_M:g} [m]", value)
    return (band[0], band[1])


def _names(value: object, where: str) -> tuple[str, ...]:
    """Rule for a list of arm names (checked against the arms once all are read)."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        _fail(where, "must be a list of arm names", value)
    return tuple(value)


_CAMERA: dict[str, Rule] = {
    **_POSE,
    "follow": _names,
    "distance_m": _band,
    "dead_zone_rad": _float(ge=0, le=1.0, unit="rad"),
    "fov_rad": _float(gt=0.1, lt=math.pi * 0.9, unit="rad"),
    "margin_rad": _float(ge=0, le=0.5, unit="rad"),
    "gain_per_s": _float(gt=0, le=ranges.MANIPULABILITY_GAIN_PER_S, unit="1/s"),
}
_TARGETS: dict[str, tuple[type, dict[str, Rule], tuple[str, ...]]] = {
    "camera": (CameraTarget, _CAMERA, ("position_m",)),
    "fixed": (FixedTarget, _POSE, ("position_m",)),
    "teleop": (TeleopTarget, _POSE, ("position_m",)),
    "circle": (CircleTarget, _CIRCLE, ("centre_m", "radius_m", "period_s")),
}

_radius = _float(gt=0, le=ranges.RADIUS_M, unit="m")


def _size(value: object, where: str) -> Vec3:
    """Rule for a box's full edge lengths ``[x, y, z]``, each in (0, SIZE_M]."""
    size = _numbers(value, where, (3,))
    if not all(0.0 < s <= ranges.SIZE_M for s in size):
        _fail(where, f"must have every edge > 0 and <= {ranges.SIZE_M:g} [m]", value)
    return (size[0], size[1], size[2])


_SHAPES: dict[str, tuple[dict[str, Rule], tuple[str, ...]]] = {
    "sphere": ({"radius_m": _radius}, ("radius_m",)),
    "capsule": ({"radius_m": _radius,
                 "length_m": _float(gt=0, le=ranges.SIZE_M, unit="m")}, ("radius_m", "length_m")),
    "box": ({"size_m": _size}, ("size_m",)),
    "mesh": ({"file": _str, "scale": _float(gt=0, le=ranges.MESH_SCALE)}, ("file",)),
}
_SHAPE_KEYS = {key for rules, _ in _SHAPES.values() for key in rules}
_STATIC: dict[str, Rule] = {
    "shape": _str,
    "safety_distance_m": _float(ge=0, le=ranges.SAFETY_M, unit="m"),
    "position_m": _point,
    "centre_m": _point,
    "rpy_rad": _angles,
    "motion": _str,
}
_MOVING: dict[str, Rule] = {
    "speed_m_s": _float(gt=0, le=ranges.LINEAR_SPEED_M_S, unit="m/s"),
    "start_time_s": _float(ge=0, le=ranges.DURATION_S, unit="s"),
    "loop": _bool,
}
_MOTIONS: dict[str, tuple[dict[str, Rule], tuple[str, ...]]] = {
    "static": (_STATIC, ()),
    "linear": ({**_STATIC, "end_m": _point, **_MOVING}, ("end_m", "speed_m_s")),
    "waypoints": ({**_STATIC, "waypoints_m": _waypoints, **_MOVING}, ("waypoints_m", "speed_m_s")),
}


def _target(value: object, where: str) -> Any:
    """Rule for an arm's ``target`` table; its ``kind`` selects the permitted keys."""
    table = _table(value, where)
    kind = _choose(table, where, "kind", _TARGETS)
    cls, rules, required = _TARGETS[kind]
    target = cls(**_read(table, where, rules, required, f" for kind {kind!r}"))
    if isinstance(target, CircleTarget):
        _check_circle_speed(target, where)
    return target


def _check_circle_speed(target: CircleTarget, where: str) -> None:
    """A scripted path no faster than :data:`ranges.LINEAR_SPEED_M_S` (tip) and
    :data:`ranges.ANGULAR_SPEED_RAD_S` (orientation oscillation)."""
    omega = 2.0 * math.pi / target.period_s  # [rad/s]
    shortest = 2.0 * math.pi * max(target.radius_m / ranges.LINEAR_SPEED_M_S,
                                   target.orientation_amplitude_rad / ranges.ANGULAR_SPEED_RAD_S)
    if target.radius_m * omega > ranges.LINEAR_SPEED_M_S or (
            target.orientation_amplitude_rad * omega > ranges.ANGULAR_SPEED_RAD_S):
        _fail(_join(where, "period_s"),
              f"must be >= {shortest:.4g} s for this radius_m and orientation_amplitude_rad "
              f"(tip speed <= {ranges.LINEAR_SPEED_M_S:g} m/s, angular speed <= "
              f"{ranges.ANGULAR_SPEED_RAD_S:g} rad/s)", target.period_s)


def _angles_list(value: object, where: str) -> tuple[float, ...]:
    """Rule for a non-empty array of angles within ``+-ANGLE_RAD`` [rad]."""
    q = _numbers(value, where, range(1, 65))
    for i, angle in enumerate(q):
        if abs(angle) > ranges.ANGLE_RAD:
            _fail(f"{where}[{i}]", f"must be within [{-ranges.ANGLE_RAD:.4g}, "
                  f"{ranges.ANGLE_RAD:.4g}] [rad]", angle)
    return q


def _strings(value: object, where: str) -> tuple[str, ...]:
    """Rule for an array of strings."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        _fail(where, "must be an array of folder names (strings)", value)
    return tuple(value)


_URDF_KEYS = ("mount_frame", "mount_xyz_m", "mount_rpy_rad", "ready_rad", "package_dirs")
"""Keys of an arm that only a URDF arm (``urdf``) takes."""
_TOOL_URDF_KEYS = ("tool_pitch_joint", "tool_yaw_joint", "tool_grasp_joint", "tool_tip_frame",
                   "tool_radius_m")
"""Keys of an arm that only a tool URDF (``tool_urdf``) takes."""
MOUNT_M = 1.0
"""A tool's mount offset on its flange: every component within +-1 m."""
MIN_ARM_JOINTS = 6
"""Driven joints an arm needs before its tool: the RCM (2 rows) and the tip's 6D pose
(6 rows) over them and the tool's 2 wrist joints."""

_ARM: dict[str, Rule] = {
    "robot": _str,
    "tool": _one_of("instrument", "laparoscope"),
    "view_angle_rad": _float(ge=0, le=math.pi / 3, unit="rad"),
    "base_position_m": _point,
    "base_rpy_rad": _angles,
    "trocar_m": _point,
    "initial_joints_rad": _number,  # replaced per robot (_joints)
    "grasp_rad": _number,  # replaced per robot: the model's grasp range
    "target": _target,
    "urdf": _str,
    "mount_frame": _str,
    "mount_xyz_m": _vec3(bound=MOUNT_M),
    "mount_rpy_rad": _angles,
    "ready_rad": _angles_list,
    "package_dirs": _strings,
    "tool_urdf": _str,
    "tool_pitch_joint": _str,
    "tool_yaw_joint": _str,
    "tool_grasp_joint": _str,
    "tool_tip_frame": _str,
    "tool_radius_m": _float(gt=0, le=0.05, unit="m"),
}


def _robot(table: dict[str, Any], where: str) -> str:
    """The arm model an ``[arms.<name>]`` table names (default ``"panda"``), checked
    against :data:`app.model.robot.ROBOTS`."""
    from app.model.robot import DEFAULT_ROBOT, ROBOTS

    robot = _one_of(*sorted(ROBOTS))(table.get("robot", DEFAULT_ROBOT), _join(where, "robot"))
    return str(robot)


def _exclusive(table: dict[str, Any], where: str) -> None:
    """``urdf`` or ``robot``, ``tool_urdf`` or ``tool``; the URDF keys only with theirs."""
    for own, other, keys in (("urdf", "robot", _URDF_KEYS), ("tool_urdf", "tool", _TOOL_URDF_KEYS)):
        if own in table and other in table:
            _fail(_join(where, other), f"give {other} or {own}, not both", table[other])
        for key in keys:
            if key in table and own not in table:
                _fail(_join(where, key), f"needs {own} (it describes that URDF)", table[key])


def _file(value: object, where: str, folder: Path | None, kind: str = "file") -> Path:
    """Where a path of the scenario file is: relative to its folder (without a file:
    to the working directory); it must exist."""
    text = _str(value, where)
    path = Path(text)
    if not path.is_absolute():
        path = (folder if folder is not None else Path.cwd()) / path
    ok = path.is_dir() if kind == "folder" else path.is_file()
    if not ok:
        base = f" (relative paths are relative to {folder})" if folder is not None else ""
        _fail(where, f"no such {kind}{base}", text)
    return path.resolve()


def _model_error(where: str, exc: ModelError, table: dict[str, Any], default: str) -> NoReturn:
    """A model error as the one-line scenario error of the key it is about (the key its
    message starts with, when the table has it; else ``default``)."""
    message = str(exc)
    first = message.split(" ", 1)[0].split("[", 1)[0]
    key = first if first in table else default
    _fail(_join(where, key), message, table.get(key))


def _urdf_models(table: dict[str, Any], where: str, folder: Path | None) -> dict[str, Any]:
    """Read the URDF keys of an arm, build its models (checked) and return the spec
    fields they give (paths included) beside the kinds (``_robot_kind``, ``_tool_kind``)."""
    from app.model.robot import ToolGeometry, urdf_robot_kind, urdf_tool_kind

    out: dict[str, Any] = {}
    if "urdf" in table:
        path = _file(table["urdf"], _join(where, "urdf"), folder)
        dirs = tuple(_file(d, f"{_join(where, 'package_dirs')}[{i}]", folder, "folder")
                     for i, d in enumerate(_strings(table.get("package_dirs", []),
                                                    _join(where, "package_dirs"))))
        got = {key: _ARM[key](table[key], _join(where, key)) for key in _URDF_KEYS
               if key in table}
        try:
            kind = urdf_robot_kind(path, got.get("mount_frame"),
                                   got.get("mount_xyz_m", (0.0, 0.0, 0.0)),
                                   got.get("mount_rpy_rad", (0.0, 0.0, 0.0)),
                                   got.get("ready_rad"), dirs)
        except ModelError as exc:
            _model_error(where, exc, table, "urdf")
        n = len(kind.ready_rad)
        if n < MIN_ARM_JOINTS:
            _fail(_join(where, "urdf"), f"the chain to {kind.flange_frame!r} has {n} driven "
                  f"joints; an arm needs at least {MIN_ARM_JOINTS} (the RCM and the tip's 6D "
                  f"pose: 8 rows over its joints and the tool's 2 wrist joints)", table["urdf"])
        out.update(urdf_path=path, package_paths=dirs or None, _robot_kind=kind)
    if "tool_urdf" in table:
        path = _file(table["tool_urdf"], _join(where, "tool_urdf"), folder)
        got = {key: _ARM[key](table[key], _join(where, key)) for key in _TOOL_URDF_KEYS
               if key in table}
        try:
            tool = urdf_tool_kind(path, got.get("tool_pitch_joint"), got.get("tool_yaw_joint"),
                                  got.get("tool_grasp_joint"), got.get("tool_tip_frame"),
                                  got.get("tool_radius_m", ToolGeometry.shaft_radius_m))
        except ModelError as exc:
            _model_error(where, exc, table, "tool_urdf")
        out.update(tool_urdf_path=path, _tool_kind=tool)
    else:
        out["_tool_kind"] = None
    return out


def _arm(name: str, value: object, where: str, folder: Path | None = None) -> ArmSpec:
    """Read one ``[arms.<name>]`` table; its ``robot`` (or ``urdf``) and tool set the
    joint counts and the grasp range."""
    table = _table(value, where, _ARM)
    _exclusive(table, where)
    found = _urdf_models(table, where, folder)
    kind = found.pop("_robot_kind", None)
    tool = found.pop("_tool_kind")
    robot = kind if kind is not None else _robot(table, where)
    try:
        n_arm, n_all, grasp_lo, grasp_hi = _robot_joints(robot, tool)
    except ModelError as exc:
        _model_error(where, exc, table, "urdf" if kind is not None else "robot")
    rules = {**_ARM, "robot": lambda value, where: robot,
             "initial_joints_rad": _joints(n_arm, n_all),
             "grasp_rad": _float(ge=grasp_lo, le=grasp_hi, unit="rad")}
    spec = _read(table, where, rules, ("base_position_m", "trocar_m", "target"))
    spec.setdefault("base_rpy_rad", (0.0, 0.0, 0.0))
    if kind is None:
        spec.setdefault("robot", robot)
    else:
        spec["robot"] = None
    if "tool_urdf" in table:
        spec["tool"] = None
    spec.update(found)
    if isinstance(spec["target"], CameraTarget) and spec.get("tool") != "laparoscope":
        _fail(_join(where, "target.kind"), "'camera' needs tool = \"laparoscope\"", "camera")
    return ArmSpec(name=name, **spec)


def _check_reach(arms: tuple[ArmSpec, ...], tasks: TaskSpec) -> None:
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
            _fail(_join(where, "trocar_m"), f"out of the arm's reach: {distance:.3f} m from "
                  f"its first joint at ({', '.join(f'{x:.3f}' for x in shoulder)}) m, the arm "
                  f"reaches at most {reach:.3f} m + {tool_m:.3f} m of tool "
                  f"({distance - reach - tool_m:.3f} m too far)", spec.trocar_m)
        if tool.straight and tasks.tracking != "position_first":
            _fail(_join(where, "tool_urdf"), f"a straight tool (no pitch and yaw joints) "
                  f"cannot track a 6D pose: its orientation follows the shaft; set "
                  f"tasks.tracking = \"position_first\" (tasks.tracking is "
                  f"{tasks.tracking!r})", spec.tool_urdf)
        if (spec.tool_urdf is not None and tasks.insertion_limits
                and g.shaft_length_m <= tasks.shaft_trocar_max_m):
            _fail(_join(where, "tool_urdf"), f"the tool's shaft is {g.shaft_length_m:.3f} m, "
                  f"not longer than tasks.shaft_trocar_max_m ({tasks.shaft_trocar_max_m:g} m, "
                  f"the shallowest insertion): set that below the shaft's length",
                  spec.tool_urdf)


def _check_cameras(arms: tuple[ArmSpec, ...]) -> tuple[ArmSpec, ...]:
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
                    _fail(where, f"must name other arms of this scenario ({', '.join(names)})",
                          list(target.follow))
            if not follow:
                _fail(where, "a camera needs at least one other arm to follow", [])
            arm = dataclasses.replace(arm, target=dataclasses.replace(target, follow=follow))
        out.append(arm)
    return tuple(out)


def _obstacle(name: str, value: object, where: str, scenario_dir: Path | None = None
              ) -> ObstacleSpec:
    """Read one ``[obstacles.<name>]`` table; its ``shape`` and ``motion`` select the
    permitted keys.  A mesh ``file`` is found and checked here (:mod:`app.scenario.meshfile`)."""
    table = _table(value, where)
    shape = _choose(table, where, "shape", _SHAPES, default="sphere")
    motion = _choose(table, where, "motion", _MOTIONS, default="static")
    shape_rules, shape_required = _SHAPES[shape]
    for key, item in table.items():
        if key in _SHAPE_KEYS and key not in shape_rules:
            _fail(_join(where, key), f"unknown key for shape {shape!r}", item)
    if "position_m" in table and "centre_m" in table:
        _fail(_join(where, "centre_m"), "give position_m or its synonym centre_m, not both",
              table["centre_m"])
    if "position_m" not in table and "centre_m" not in table:
        _fail(_join(where, "position_m"), "required key is missing (centre_m is accepted as "
              "its synonym)")
    rules, required = _MOTIONS[motion]
    spec = _read(table, where, {**rules, **shape_rules}, (*shape_required, *required),
                 f" for motion {motion!r}")
    if "centre_m" in spec:
        spec["position_m"] = spec.pop("centre_m")
    if shape == "mesh":
        spec["mesh_path"] = _mesh_path(spec["file"], spec.get("scale", 1.0), where, scenario_dir)
    return ObstacleSpec(name=name, **spec)


def _mesh_path(file: str, scale: float, where: str, scenario_dir: Path | None) -> Path:
    """Where a mesh obstacle's ``file`` is, after checking that the mesh is usable."""
    from app.resources import assets_dir

    path = meshfile.resolve_mesh_path(file, scenario_dir)
    if path is None:
        folders = ([str(scenario_dir)] if scenario_dir is not None else []) + [str(assets_dir())]
        _fail(_join(where, "file"), "no such file (relative paths are looked up in "
              + " then ".join(folders) + ")", file)
    try:
        meshfile.read_mesh(path, scale)
    except meshfile.MeshFileError as exc:
        key = exc.key
        _fail(_join(where, key), f"{path}: {exc}", file if key == "file" else scale)
    return path


def _collision(value: object, dt_s: float) -> CollisionSpec:
    """Read ``[collision]`` and check the cross-field rules (:func:`ranges.collision_problem`)."""
    spec = CollisionSpec(**_read(value, "collision", _COLLISION))
    problem = ranges.collision_problem(spec.activation_distance_m, spec.safety_distance_m,
                                       spec.damper_influence_distance_m, spec.damper_xi_m_s,
                                       dt_s)
    if problem is not None:
        key, requirement, got = problem
        _fail(f"collision.{key}", requirement, got)
    return spec


def _scenario(raw: object, source: Path | None) -> Scenario:
    """Validate the whole raw document (raises :class:`_Invalid`)."""
    top = _table(raw, "", ("scenario", "tasks", "collision", "arms", "obstacles"))
    for key in ("scenario", "arms"):
        if key not in top:
            _fail(key, "required table is missing")
    head = _read(top["scenario"], "scenario", _SCENARIO, ("name", "dt_s", "duration_s"))
    if head["duration_s"] < head["dt_s"]:
        _fail("scenario.duration_s", f"must be >= dt_s ({head['dt_s']!r})", head["duration_s"])
    tasks = TaskSpec(**_read(top.get("tasks", {}), "tasks", _TASKS))
    if not tasks.shaft_trocar_min_m < tasks.shaft_trocar_max_m:
        _fail("tasks.shaft_trocar_min_m", f"must be < shaft_trocar_max_m "
              f"({tasks.shaft_trocar_max_m!r})", tasks.shaft_trocar_min_m)
    collision = _collision(top.get("collision", {}), head["dt_s"])
    names = list(_table(top["arms"], "arms"))
    if not 1 <= len(names) <= MAX_ARMS:
        _fail("arms", f"must define 1 to {MAX_ARMS} arms", names)
    scenario_dir = None if source is None else source.parent
    arms = _check_cameras(_named(top["arms"], "arms",
                                 lambda name, raw, where: _arm(name, raw, where, scenario_dir),
                                 _arm_name))
    _check_reach(arms, tasks)
    obstacles = _named(top.get("obstacles", {}), "obstacles",
                       lambda name, raw, where: _obstacle(name, raw, where, scenario_dir))
    return Scenario(arms=arms, obstacles=obstacles, tasks=tasks, collision=collision,
                    source=source, **head)


# --------------------------------------------------------------------------- public API


def parse_scenario(raw: Mapping[str, Any], source: str | Path | None = None) -> Scenario:
    """Validate an already parsed TOML document (same layout as a scenario file).

    Args:
        raw: the document, e.g. from ``tomllib.load`` or :func:`scenario_to_dict`.
        source: file it came from; used in messages and stored as ``Scenario.source``.

    Returns:
        The validated scenario.

    Raises:
        ScenarioError: one line ``<source>: <dotted.field>: <problem>, got <value>``.
    """
    path = None if source is None else Path(source)
    try:
        return _scenario(raw, path)
    except _Invalid as exc:
        label = "<scenario>" if source is None else str(source)
        raise _error(f"{label}: {exc}") from None


def parse_overrides(items: Iterable[str] | None) -> list[Override]:
    """Parse ``--set`` strings ``dotted.key=value``.

    The value is read as a TOML value (``false``, ``0.02``, ``[0, 0, 1]``, ``"circle"``);
    if that fails it is kept as a bare string (so ``scenario.name=Case I`` works).

    Args:
        items: the override strings (``None`` means none).

    Returns:
        ``(key_path, value)`` pairs, in order.

    Raises:
        ScenarioError: an item has no ``=`` or an empty key part.
    """
    parsed: list[Override] = []
    for item in items or ():
        key, sep, text = item.partition("=")
        path = [part.strip() for part in key.split(".")]
        if not sep or not all(path):
            raise _error(f"--set: expected dotted.key=value, got {item!r}")
        parsed.append((path, _override_value(text.strip())))
    return parsed


def _override_value(text: str) -> object:
    """Read ``text`` as one TOML value, or return it unchanged if it is not one."""
    try:
        document = tomllib.loads(f"value = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return document["value"] if len(document) == 1 else text


def apply_overrides(raw: Mapping[str, Any], parsed: Iterable[Override]) -> dict[str, Any]:
    """Return a deep copy of ``raw`` with the overrides set (missing tables are created).

    Args:
        raw: the TOML document.
        parsed: output of :func:`parse_overrides`.

    Returns:
        The modified copy; ``raw`` is untouched.

    Raises:
        ScenarioError: an override descends into a value that is not a table.
    """
    document = copy.deepcopy(dict(raw))
    for path, value in parsed:
        node = document
        for depth, key in enumerate(path[:-1], start=1):
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                where = ".".join(path[:depth])
                raise _error(f"--set {'.'.join(path)}: {where} is not a table, got {_show(node)}")
        node[path[-1]] = copy.deepcopy(value)
    return document


def load_scenario(path: str | Path, overrides: list[str] | None = None) -> Scenario:
    """Read, override and validate a TOML scenario file.

    Args:
        path: the ``.toml`` file.
        overrides: ``--set`` strings ``dotted.key=value``, applied before validation.

    Returns:
        The validated scenario, with ``source`` set to ``path``.

    Raises:
        ScenarioError: unreadable file, TOML syntax error, bad override or invalid field;
            the message is one line starting with the file name.
    """
    parsed = parse_overrides(overrides)
    label = str(path)
    try:
        raw = tomllib.loads(Path(path).read_bytes().decode("utf-8"))
    except OSError as exc:
        raise _error(f"{label}: cannot read file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise _error(f"{label}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise _error(f"{label}: TOML syntax error: {exc}") from None
    try:
        document = apply_overrides(raw, parsed)
    except ScenarioError as exc:
        raise _error(f"{label}: {exc}") from None
    return parse_scenario(document, path)


def scenario_warnings(scenario: Scenario) -> list[str]:
    """Valid but risky choices, one line each (the CLI prints them to stderr).

    The paper's 1-row RCM (``tasks.rcm_rows = 1``) leaves the direction normal to
    the error and the shaft free: under fast avoidance (a sphere at 0.5 m/s
    through both tools) its error reached 0.5 mm, against 7 um for the 2-row form.
    """
    label = scenario.source or scenario.name
    out = []
    if scenario.tasks.rcm_rows == 1:
        out.append(f"{label}: tasks.rcm_rows = 1 (the paper's distance form) does not hold the "
                   f"RCM within 0.1 mm under fast avoidance (0.5 mm measured); 2 does")
    if not scenario.tasks.collision_damper:
        out.append(f"{label}: tasks.collision_damper = false: no hard safety layer, "
                   f"the safety distance is not enforced")
    from app.model.robot import missing_meshes
    from app.scenario.arm_models import robot_of

    for arm in scenario.arms:
        if arm.urdf_path is None:
            continue
        missing = missing_meshes(robot_of(arm))
        if missing:
            out.append(f"{label}: arms.{arm.name}.urdf: {len(missing)} visual mesh"
                       f"{'es' if len(missing) > 1 else ''} not found, those links are "
                       f"drawn as their collision shapes or not at all: "
                       + ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else ""))
    return out


def _plain(obj: object) -> Any:
    """Dataclasses to dicts (``None`` fields dropped), tuples to lists."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(v) for f in fields(obj) if (v := getattr(obj, f.name)) is not None}
    if isinstance(obj, tuple):
        return [_plain(item) for item in obj]
    return obj


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """Return a TOML-ready dict in the scenario file layout (inverse of :func:`parse_scenario`).

    ``None`` fields are omitted and each obstacle only carries the keys of its shape and motion, so
    ``parse_scenario(scenario_to_dict(s), s.source) == s``.

    Args:
        scenario: a validated scenario.

    Returns:
        Nested dicts of str, bool, int, float and lists.
    """
    arms = {}
    for arm in scenario.arms:
        spec = _plain(arm)
        for derived in ("name", "urdf_path", "package_paths", "tool_urdf_path"):
            spec.pop(derived, None)
        target = spec.pop("target")
        arms[arm.name] = {**spec, "target": {"kind": target.pop("kind"), **target}}
    document: dict[str, Any] = {
        "scenario": {
            "name": scenario.name,
            "description": scenario.description,
            "dt_s": scenario.dt_s,
            "duration_s": scenario.duration_s,
        },
        "tasks": _plain(scenario.tasks),
        "collision": _plain(scenario.collision),
        "arms": arms,
    }
    if scenario.obstacles:
        document["obstacles"] = {obstacle.name: _obstacle_dict(obstacle)
                                 for obstacle in scenario.obstacles}
    return document


def _obstacle_dict(obstacle: ObstacleSpec) -> dict[str, Any]:
    """An obstacle's table: the keys of its shape and motion (``position_m``, not the
    synonym; ``mesh_path`` is found again from ``file``)."""
    allowed = {**_MOTIONS[obstacle.motion][0], **_SHAPES[obstacle.shape][0]}
    return {key: value for key, value in _plain(obstacle).items()
            if key in allowed and key != "centre_m"}
