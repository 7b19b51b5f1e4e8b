"""Scenario files: the typed description of an experiment and its TOML loader."""

from app.scenario.loader import (
    apply_overrides,
    load_scenario,
    parse_overrides,
    parse_scenario,
    scenario_to_dict,
    scenario_warnings,
)
from app.scenario.spec import (
    ArmSpec,
    CircleTarget,
    CollisionSpec,
    FixedTarget,
    ObstacleSpec,
    Scenario,
    Target,
    TaskSpec,
    TeleopTarget,
    Vec3,
)

__all__ = [
    "ArmSpec",
    "CircleTarget",
    "CollisionSpec",
    "FixedTarget",
    "ObstacleSpec",
    "Scenario",
    "Target",
    "TaskSpec",
    "TeleopTarget",
    "Vec3",
    "apply_overrides",
    "load_scenario",
    "parse_overrides",
    "parse_scenario",
    "scenario_to_dict",
    "scenario_warnings",
]
