"""The ``target`` table of an arm: its ``kind`` (fixed, teleop, circle, camera) selects
the permitted keys; a circle is checked against the speed bounds."""

from __future__ import annotations

import math
from typing import Any

from app.scenario import ranges
from app.scenario.rules import (
    Rule,
    angles,
    as_table,
    choose,
    direction,
    dotted,
    fail,
    number_in,
    numbers,
    one_of,
    point,
    read_table,
    string,
)
from app.scenario.spec import CameraTarget, CircleTarget, FixedTarget, TeleopTarget

POSE: dict[str, Rule] = {"kind": string, "position_m": point, "rpy_rad": angles}
CIRCLE: dict[str, Rule] = {
    "kind": string,
    "centre_m": point,
    "radius_m": number_in(gt=0, le=ranges.RADIUS_M, unit="m"),
    "period_s": number_in(gt=0, le=ranges.PERIOD_S, unit="s"),
    "normal": direction,
    "phase_rad": number_in(ge=-ranges.ANGLE_RAD, le=ranges.ANGLE_RAD, unit="rad"),
    "direction": one_of(1, -1),
    "rpy_rad": angles,
    "orientation_amplitude_rad": number_in(ge=0, lt=math.pi / 2, unit="rad"),
    "orientation_axis": direction,
}
def band(value: object, where: str) -> tuple[float, float]:
    """Rule for a working-distance band ``[min, max]`` [m], 0 < min < max <= 0.5 m."""
    band = numbers(value, where, (2,))
    if not 0.0 < band[0] < band[1] <= ranges.RADIUS_M:
        fail(where, f"must be [min, max] with 0 < min < max <= {ranges.RADIUS_M:g} [m]", value)
    return (band[0], band[1])


def name_list(value: object, where: str) -> tuple[str, ...]:
    """Rule for a list of arm names (checked against the arms once all are read)."""
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        fail(where, "must be a list of arm names", value)
    return tuple(value)


CAMERA: dict[str, Rule] = {
    **POSE,
    "follow": name_list,
    "distance_m": band,
    "dead_zone_rad": number_in(ge=0, le=1.0, unit="rad"),
    "fov_rad": number_in(gt=0.1, lt=math.pi * 0.9, unit="rad"),
    "margin_rad": number_in(ge=0, le=0.5, unit="rad"),
    "gain_per_s": number_in(gt=0, le=ranges.MANIPULABILITY_GAIN_PER_S, unit="1/s"),
}
TARGETS: dict[str, tuple[type, dict[str, Rule], tuple[str, ...]]] = {
    "camera": (CameraTarget, CAMERA, ("position_m",)),
    "fixed": (FixedTarget, POSE, ("position_m",)),
    "teleop": (TeleopTarget, POSE, ("position_m",)),
    "circle": (CircleTarget, CIRCLE, ("centre_m", "radius_m", "period_s")),
}


def target_rule(value: object, where: str) -> Any:
    """Rule for an arm's ``target`` table; its ``kind`` selects the permitted keys."""
    table = as_table(value, where)
    kind = choose(table, where, "kind", TARGETS)
    cls, rules, required = TARGETS[kind]
    target = cls(**read_table(table, where, rules, required, f" for kind {kind!r}"))
    if isinstance(target, CircleTarget):
        check_circle_speed(target, where)
    return target


def check_circle_speed(target: CircleTarget, where: str) -> None:
    """A scripted path no faster than :data:`ranges.LINEAR_SPEED_M_S` (tip) and
    :data:`ranges.ANGULAR_SPEED_RAD_S` (orientation oscillation)."""
    omega = 2.0 * math.pi / target.period_s  # [rad/s]
    shortest = 2.0 * math.pi * max(target.radius_m / ranges.LINEAR_SPEED_M_S,
                                   target.orientation_amplitude_rad / ranges.ANGULAR_SPEED_RAD_S)
    if target.radius_m * omega > ranges.LINEAR_SPEED_M_S or (
            target.orientation_amplitude_rad * omega > ranges.ANGULAR_SPEED_RAD_S):
        fail(dotted(where, "period_s"),
             f"must be >= {shortest:.4g} s for this radius_m and orientation_amplitude_rad "
             f"(tip speed <= {ranges.LINEAR_SPEED_M_S:g} m/s, angular speed <= "
             f"{ranges.ANGULAR_SPEED_RAD_S:g} rad/s)", target.period_s)
