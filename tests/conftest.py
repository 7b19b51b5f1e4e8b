"""Shared fixtures: the case-4 scenario, its scene (read-only) and its arm models.

Expensive objects (pinocchio models, the initial IK of a scene) are built once per
session.  Fixtures handed out here are treated as read-only by the tests; a test
that steps a controller builds its own scene.  Plain helpers are in ``support.py``.
"""

from __future__ import annotations

import pytest

from app.model.robot import ArmModel
from app.scenario import Scenario, load_scenario
from app.sim.setup import Scene, build_scene
from tests.support import scenario_path


@pytest.fixture(scope="session")
def case4_scenario() -> Scenario:
    """``scenarios/case4_two_tools.toml``: two arms, tools converging."""
    return load_scenario(scenario_path("case4_two_tools"))


@pytest.fixture(scope="session")
def case4_scene(case4_scenario: Scenario) -> Scene:
    """The case-4 scene with its initial configuration (do not step its controller)."""
    return build_scene(case4_scenario)


@pytest.fixture(scope="session")
def arms(case4_scene: Scene) -> list[ArmModel]:
    """The left and right arm models of case 4 (bases mirrored about the patient)."""
    return case4_scene.arms


@pytest.fixture(scope="session")
def left_arm(arms: list[ArmModel]) -> ArmModel:
    """The left arm model of case 4."""
    return arms[0]
