"""Cases II and III on geometry comparable with the paper's (``*_comparable.toml``).

The desired path (Case II) or held pose (Case III) must stay outside the safety
distance, beta must rise close to 1 as in the paper's figures, and the tool must
then stay as close to its path as the paper's tables report (0.33 / 0.49 mm),
with the RCM within 1 um.  The report puts both geometries beside the paper.
"""

from __future__ import annotations

from typing import Any

import pytest

from app.scenario import load_scenario
from app.sim.metrics import compute_metrics
from app.sim.report import PAPER, _obstacle_case
from app.sim.runner import run_scenario
from tests.support import scenario_path

CASES = {"case2": "case2_comparable", "case3": "case3_comparable"}


@pytest.fixture(scope="module", params=sorted(CASES))
def comparable(request: pytest.FixtureRequest) -> tuple[str, dict[str, Any]]:
    key = request.param
    return key, compute_metrics(run_scenario(load_scenario(scenario_path(CASES[key]))))


def test_desired_path_stays_outside_the_safety_distance(
        comparable: tuple[str, dict[str, Any]]) -> None:
    """The geometry claim of the scenario files: following the path exactly
    (no avoidance, no damper) never comes inside the safety distance."""
    key, _ = comparable
    free = compute_metrics(run_scenario(load_scenario(
        scenario_path(CASES[key]),
        ["tasks.collision_avoidance=false", "tasks.collision_damper=false"])))
    assert free["collisions"] == 0
    assert free["safety_distance_m"] < free["left"]["min_distance_m"] < 0.006


def test_comparable_variant_meets_the_papers_figures(
        comparable: tuple[str, dict[str, Any]]) -> None:
    key, m = comparable
    a = m["left"]
    assert a["beta_max"] >= 0.95
    assert a["ee_pos_error_m"]["max"] * 1e3 <= PAPER[key]["ee_max_mm"]
    assert a["rcm_error_m"]["max"] <= 1e-6
    assert m["collisions"] == 0 and m["failed_solves"] == 0


def test_report_puts_the_variant_beside_the_paper(
        comparable: tuple[str, dict[str, Any]]) -> None:
    key, m = comparable
    text = "\n".join(_obstacle_case({f"{key}_comparable": m}, key, "title"))
    assert "ours, comparable geometry" in text and "collision_weight is 0.01" in text
    assert f"| {PAPER[key]['ee_max_mm']} |" in text
