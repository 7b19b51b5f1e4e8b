"""Read a TOML scenario file into the frozen dataclasses of :mod:`app.scenario.spec`.

Validation is table driven (:mod:`app.scenario.rules`): each TOML table has a dict
of *rules* (key -> converter); the arms (:mod:`app.scenario.arms_table`), their
targets (:mod:`app.scenario.targets_table`) and the obstacles
(:mod:`app.scenario.obstacles_table`) have modules of their own, the top tables
(``scenario``, ``tasks``, ``collision``) are read here.  Every error surfaces as one
:class:`~app.errors.ScenarioError` line ``<file>: <dotted.field>: <problem>, got <value>``.

``--set dotted.key=value`` overrides (:mod:`app.scenario.overrides`) are applied onto
the raw TOML dict before validation, so they are checked exactly like the file itself.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping
from dataclasses import fields, is_dataclass
from pathlib import Path
from typing import Any

from app.errors import ScenarioError
from app.scenario import ranges
from app.scenario.arms_table import (
    ARM_NAME,
    MAX_ARMS,
    MIN_ARM_JOINTS,
    MOUNT_M,
    RESERVED_ARM_NAMES,
    check_arm_name,
    check_cameras,
    check_reach,
    read_arm,
)
from app.scenario.obstacles_table import MOTIONS, SHAPES, read_obstacle
from app.scenario.overrides import Override, apply_overrides, parse_overrides
from app.scenario.rules import (
    NAME,
    Invalid,
    Rule,
    as_table,
    boolean,
    fail,
    named,
    number_in,
    one_line,
    one_of,
    read_table,
    string,
)
from app.scenario.spec import CollisionSpec, ObstacleSpec, Scenario, TaskSpec

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 fallback declared in pyproject.toml
    import tomli as tomllib

__all__ = [
    "ARM_NAME",
    "MAX_ARMS",
    "MIN_ARM_JOINTS",
    "MOUNT_M",
    "NAME",
    "RESERVED_ARM_NAMES",
    "Override",
    "Rule",
    "ScenarioError",
    "apply_overrides",
    "load_scenario",
    "parse_overrides",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_warnings",
]

# --------------------------------------------------------------------------- top tables

SCENARIO_RULES: dict[str, Rule] = {
    "name": string,
    "description": string,
    "dt_s": number_in(ge=ranges.DT_S[0], le=ranges.DT_S[1], unit="s"),
    "duration_s": number_in(gt=0, le=ranges.DURATION_S, unit="s"),
}

rate = number_in(ge=0, le=ranges.RATE_PER_S, unit="1/s")
TASK_RULES: dict[str, Rule] = {
    **{f.name: boolean for f in fields(TaskSpec) if isinstance(f.default, bool)},
    "rcm_rows": one_of(1, 2),
    "tracking": one_of("position_first", "6d"),
    "rcm_gain_per_s": number_in(gt=0, le=ranges.RATE_PER_S, unit="1/s"),
    "tracking_gain_per_s": rate,
    "insertion_gain_per_s": rate,
    "tracking_max_linear_m_s": number_in(gt=0, le=ranges.LINEAR_SPEED_M_S, unit="m/s"),
    "tracking_max_angular_rad_s": number_in(gt=0, le=ranges.ANGULAR_SPEED_RAD_S, unit="rad/s"),
    "collision_gain_per_s": number_in(ge=0, le=ranges.COLLISION_GAIN_PER_S, unit="1/s"),
    "collision_weight": number_in(ge=0, le=ranges.WEIGHT_MAX),
    "manipulability_gain_per_s": number_in(ge=0, le=ranges.MANIPULABILITY_GAIN_PER_S, unit="1/s"),
    "manipulability_weight": number_in(ge=0, le=ranges.MANIPULABILITY_WEIGHT_MAX),
    "joint_centering_gain_per_s": number_in(ge=0, le=ranges.MANIPULABILITY_GAIN_PER_S, unit="1/s"),
    "joint_centering_weight": number_in(ge=0, le=ranges.MANIPULABILITY_WEIGHT_MAX),
    "damping": number_in(ge=ranges.DAMPING[0], le=ranges.DAMPING[1]),
    "joint_limit_gain": number_in(gt=0, le=1),
    "shaft_trocar_min_m": number_in(ge=0, le=0.28, unit="m"),
    "shaft_trocar_max_m": number_in(ge=0, le=0.28, unit="m"),
}

COLLISION_RULES: dict[str, Rule] = {
    "activation_distance_m": number_in(gt=0, le=ranges.ACTIVATION_M, unit="m"),
    "safety_distance_m": number_in(ge=0, le=ranges.SAFETY_M, unit="m"),
    "damper_influence_distance_m": number_in(gt=0, le=ranges.INFLUENCE_M, unit="m"),
    "damper_xi_m_s": number_in(gt=0, le=ranges.LINEAR_SPEED_M_S, unit="m/s"),
    "tool_tool": boolean,
}

def read_collision(value: object, dt_s: float) -> CollisionSpec:
    """Read ``[collision]`` and check the cross-field rules (:func:`ranges.collision_problem`)."""
    spec = CollisionSpec(**read_table(value, "collision", COLLISION_RULES))
    problem = ranges.collision_problem(spec.activation_distance_m, spec.safety_distance_m,
                                       spec.damper_influence_distance_m, spec.damper_xi_m_s,
                                       dt_s)
    if problem is not None:
        key, requirement, got = problem
        fail(f"collision.{key}", requirement, got)
    return spec


def _scenario(raw: object, source: Path | None) -> Scenario:
    """Validate the whole raw document (raises :class:`Invalid`)."""
    top = as_table(raw, "", ("scenario", "tasks", "collision", "arms", "obstacles"))
    for key in ("scenario", "arms"):
        if key not in top:
            fail(key, "required table is missing")
    head = read_table(top["scenario"], "scenario", SCENARIO_RULES, ("name", "dt_s", "duration_s"))
    if head["duration_s"] < head["dt_s"]:
        fail("scenario.duration_s", f"must be >= dt_s ({head['dt_s']!r})", head["duration_s"])
    tasks = TaskSpec(**read_table(top.get("tasks", {}), "tasks", TASK_RULES))
    if not tasks.shaft_trocar_min_m < tasks.shaft_trocar_max_m:
        fail("tasks.shaft_trocar_min_m", f"must be < shaft_trocar_max_m "
             f"({tasks.shaft_trocar_max_m!r})", tasks.shaft_trocar_min_m)
    collision = read_collision(top.get("collision", {}), head["dt_s"])
    names = list(as_table(top["arms"], "arms"))
    if not 1 <= len(names) <= MAX_ARMS:
        fail("arms", f"must define 1 to {MAX_ARMS} arms", names)
    scenario_dir = None if source is None else source.parent
    arms = check_cameras(named(top["arms"], "arms",
                               lambda name, raw, where: read_arm(name, raw, where, scenario_dir),
                               check_arm_name))
    check_reach(arms, tasks)
    obstacles = named(top.get("obstacles", {}), "obstacles",
                      lambda name, raw, where: read_obstacle(name, raw, where, scenario_dir))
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
    except Invalid as exc:
        label = "<scenario>" if source is None else str(source)
        raise one_line(f"{label}: {exc}") from None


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
        raise one_line(f"{label}: cannot read file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise one_line(f"{label}: not UTF-8 text ({exc.reason} at byte {exc.start})") from None
    except tomllib.TOMLDecodeError as exc:
        raise one_line(f"{label}: TOML syntax error: {exc}") from None
    try:
        document = apply_overrides(raw, parsed)
    except ScenarioError as exc:
        raise one_line(f"{label}: {exc}") from None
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
    allowed = {**MOTIONS[obstacle.motion][0], **SHAPES[obstacle.shape][0]}
    return {key: value for key, value in _plain(obstacle).items()
            if key in allowed and key != "centre_m"}
