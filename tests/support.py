"""Helpers shared by the test modules (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.model.robot import ArmModel

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

JOINT_MARGIN_RAD = 0.05
"""Random configurations stay this far inside the joint limits [rad]."""


def scenario_path(name: str) -> Path:
    """Path of a shipped scenario file, e.g. ``scenario_path("case4_two_tools")``."""
    return SCENARIOS / f"{name}.toml"


def random_configuration(arm: ArmModel, rng: np.random.Generator,
                         margin: float = JOINT_MARGIN_RAD) -> np.ndarray:
    """Uniform random ``q`` inside every joint's limits shrunk by ``margin`` [rad].

    The grasp (``q[9]``) is drawn inside its own range too; it moves no tracked frame.
    """
    return rng.uniform(arm.q_lower + margin, arm.q_upper - margin)
