"""Headless runs: the metrics contract of docs/design.md and the ``run`` command line.

``metrics.json`` must hold, per arm (keyed by arm name), ``ee_pos_error_m
{mean,std,max,final}``, ``ee_rot_error_rad {mean,max}``, ``rcm_error_m
{mean,std,max}``, ``manipulability {mean,std}``, ``min_distance_m`` and
``joint_limit_violations``; globally ``steps``, ``dt``, ``safety_distance_m``,
``solve_time_ms {median,p99,max}``, ``collisions`` and ``failed_solves``.
``python -m app run`` exits 0 on success and 2 with one line naming the file
for a bad scenario file.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from app.scenario import load_scenario
from app.sim.metrics import compute_metrics
from app.sim.runner import run_scenario
from tests.support import ROOT, scenario_path

STEPS = 300

PER_ARM_STATS: dict[str, tuple[str, ...]] = {
    "ee_pos_error_m": ("mean", "std", "max", "final"),
    "ee_rot_error_rad": ("mean", "max"),
    "rcm_error_m": ("mean", "std", "max"),
    "manipulability": ("mean", "std"),
}
PNGS = ("errors.png", "manipulability.png", "path.png", "transition.png")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _is_number(x: object) -> bool:
    """A real number (``bool`` excluded) that is finite."""
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _is_count(x: object) -> bool:
    """A non-negative ``int`` (``bool`` excluded)."""
    return type(x) is int and x >= 0


@pytest.fixture(scope="module", params=["case2_static_obstacle", "case4_two_tools"])
def run_metrics(request: pytest.FixtureRequest) -> dict[str, Any]:
    """Metrics of a 300-step headless run, after a JSON round trip (as written)."""
    scenario = load_scenario(scenario_path(request.param))
    metrics = compute_metrics(run_scenario(scenario, steps=STEPS))
    return json.loads(json.dumps(metrics))


def test_metrics_global_keys(run_metrics: dict[str, Any]) -> None:
    """Global keys exist with the right types and sensible values."""
    m = run_metrics
    assert type(m["steps"]) is int and m["steps"] == STEPS
    assert _is_number(m["dt"]) and m["dt"] == pytest.approx(0.001)
    assert _is_number(m["safety_distance_m"]) and m["safety_distance_m"] > 0.0
    times = m["solve_time_ms"]
    assert set(times) >= {"median", "p99", "max"}
    assert all(_is_number(times[k]) and times[k] > 0.0 for k in ("median", "p99", "max"))
    assert times["median"] <= times["p99"] <= times["max"]
    assert _is_count(m["collisions"]) and m["collisions"] <= STEPS
    assert _is_count(m["failed_solves"]) and m["failed_solves"] == 0


def test_metrics_per_arm_keys(run_metrics: dict[str, Any]) -> None:
    """Per-arm keys (``left`` and ``right``) exist with the right types and values."""
    for arm in ("left", "right"):
        a = run_metrics[arm]
        for key, stats in PER_ARM_STATS.items():
            assert isinstance(a[key], dict), f"{arm}.{key}"
            for s in stats:
                assert _is_number(a[key][s]), f"{arm}.{key}.{s} = {a[key][s]!r}"
                assert a[key][s] >= 0.0, f"{arm}.{key}.{s} = {a[key][s]!r}"
            if "max" in stats and "mean" in stats:
                assert a[key]["mean"] <= a[key]["max"] * (1 + 1e-12), f"{arm}.{key}"
        assert a["ee_pos_error_m"]["final"] <= a["ee_pos_error_m"]["max"]
        assert _is_number(a["min_distance_m"]) and a["min_distance_m"] > 0.0, arm
        assert _is_count(a["joint_limit_violations"]) and a["joint_limit_violations"] == 0


def test_metrics_values_sensible(run_metrics: dict[str, Any]) -> None:
    """Sanity of the numbers: the shaft holds the trocar (< 0.1 mm), the tip tracks
    its target (< 1 mm), the manipulability is positive, and the arms' minimum
    distances bound the global one."""
    for arm in ("left", "right"):
        a = run_metrics[arm]
        assert a["rcm_error_m"]["max"] < 1e-4
        assert a["ee_pos_error_m"]["max"] < 1e-3
        assert a["ee_rot_error_rad"]["max"] < 0.05
        assert a["manipulability"]["mean"] > 0.0
    if run_metrics.get("min_distance_m") is not None:
        assert run_metrics["min_distance_m"] == pytest.approx(
            min(run_metrics[a]["min_distance_m"] for a in ("left", "right")))


# ------------------------------------------------------------------ command line
def run_cli(*args: str | Path, timeout: float = 120) -> subprocess.CompletedProcess[str]:
    """``python -m app ARGS`` from the repository root."""
    return subprocess.run([sys.executable, "-m", "app", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[subprocess.CompletedProcess[str],
                                                               Path]:
    """``run case2 --quiet`` for 0.2 s of simulated time."""
    out = tmp_path_factory.mktemp("run")
    res = run_cli("run", scenario_path("case2_static_obstacle"), "--out", out, "--quiet",
                  "--set", "scenario.duration_s=0.2")
    return res, out


def test_cli_run_writes_metrics_and_plots(
        cli_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """``run`` exits 0 and writes ``metrics.json`` and the four PNG plots."""
    res, out = cli_run
    assert res.returncode == 0, res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["steps"] == 200
    assert metrics["tasks"]["manipulability"] is True
    for name in PNGS:
        data = (out / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 1000, name


def test_cli_run_quiet_has_no_traceback(
        cli_run: tuple[subprocess.CompletedProcess[str], Path]) -> None:
    """A successful quiet run prints no traceback and no ``error:`` line."""
    res, _ = cli_run
    assert "Traceback" not in res.stderr
    assert "error:" not in res.stderr


def test_cli_set_manipulability_off(tmp_path: Path) -> None:
    """``--set tasks.manipulability=false`` shows up in ``metrics.json["tasks"]``."""
    res = run_cli("run", scenario_path("case2_static_obstacle"), "--out", tmp_path, "--quiet",
                  "--no-plots", "--set", "scenario.duration_s=0.05",
                  "--set", "tasks.manipulability=false")
    assert res.returncode == 0, res.stderr
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["tasks"]["manipulability"] is False


GOOD = """\
[scenario]
name = "bad-file test"
dt_s = 0.001
duration_s = 0.01

[arms.left]
base_position_m = [-0.65, 0.0, -0.4]
base_rpy_rad = [0.0, 0.0, 0.0]
trocar_m = [-0.05, 0.0, 0.0]

[arms.left.target]
kind = "fixed"
position_m = [-0.01, 0.0, -0.08]

[obstacles.ball]
centre_m = [0.03, 0.03, -0.08]
radius_m = RADIUS
motion = "static"
"""

BAD_FILES: dict[str, str | None] = {
    "syntax": GOOD.replace("RADIUS", "0.01").replace("dt_s = 0.001", "dt_s = = 0.001"),
    "unknown-table": GOOD.replace("RADIUS", "0.01") + "\n[bogus]\nx = 1\n",
    "negative-radius": GOOD.replace("RADIUS", "-0.01"),
    "string-for-number": GOOD.replace("RADIUS", '"big"'),
    "missing-file": None,
}
FIELD_NAMED = {"unknown-table": "bogus", "negative-radius": "obstacles.ball.radius_m",
               "string-for-number": "obstacles.ball.radius_m"}
"""For field errors the line must also name the dotted field (docs/design.md)."""


def test_good_template_runs(tmp_path: Path) -> None:
    """The template the bad files are made from is itself valid (exit 0)."""
    path = tmp_path / "good.toml"
    path.write_text(GOOD.replace("RADIUS", "0.01"))
    res = run_cli("run", path, "--out", tmp_path / "out", "--quiet", "--no-plots")
    assert res.returncode == 0, res.stderr


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_cli_bad_scenario_file(tmp_path: Path, case: str) -> None:
    """A bad scenario file: exit code 2, exactly one non-empty stderr line that
    names the file (and the field, for field errors), no traceback, no output."""
    path = tmp_path / f"{case}.toml"
    text = BAD_FILES[case]
    if text is not None:
        path.write_text(text)
    out = tmp_path / "out"
    res = run_cli("run", path, "--out", out, "--quiet")
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert str(path) in lines[0] or path.name in lines[0], lines[0]
    if case in FIELD_NAMED:
        assert FIELD_NAMED[case] in lines[0], lines[0]
    assert "Traceback" not in res.stderr
    assert not (out / "metrics.json").exists()


def test_cli_bad_override(tmp_path: Path) -> None:
    """A bad ``--set`` value (``tasks.rcm_rows=3``) is bad input too: exit 2, one
    line naming the field, no traceback."""
    res = run_cli("run", scenario_path("case2_static_obstacle"), "--out", tmp_path, "--quiet",
                  "--set", "tasks.rcm_rows=3")
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "rcm_rows" in lines[0], res.stderr
    assert "Traceback" not in res.stderr
