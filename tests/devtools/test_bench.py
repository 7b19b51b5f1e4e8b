"""Tests of the benchmark (app/devtools/bench.py) and the reference cascades
(app/devtools/casadi_baseline.py).

No wall-clock assertions: only that the numbers exist, are finite, and that the
baselines return the same joint velocities as our cascade.
"""

from __future__ import annotations

import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from app.devtools.bench import run_bench
from app.hqp import HierarchicalQP, LevelProblem, LevelSpec
from app.tasks.base import INACTIVE_BOUND, InequalityRows, TaskRows

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "scenarios" / "bench_worst_case.toml"
HAS_CASADI = importlib.util.find_spec("casadi") is not None
HAS_DAQP = importlib.util.find_spec("daqp") is not None
DQ_TOL = 1e-6  # rad/s


def _finite_stats(s: Any) -> None:
    assert isinstance(s, dict)
    for key in ("median", "p99", "max"):
        assert math.isfinite(s[key]) and s[key] >= 0.0, key
    assert s["median"] <= s["p99"] <= s["max"]


@pytest.fixture(scope="module")
def short_bench() -> dict[str, Any]:
    return run_bench(SCENARIO, 50, quiet=True)


def test_short_bench_reports_required_keys(short_bench: dict[str, Any]) -> None:
    r = short_bench
    for key in ("cycle_ms", "phases_ms", "baseline_casadi_osqp_cycle_ms",
                "speedup_vs_casadi_osqp", "max_dq_difference", "cycles", "versions"):
        assert key in r, key
    assert r["cycles"] == 50
    _finite_stats(r["cycle_ms"])
    for phase in ("kinematics", "distances", "assembly", "qp", "integration"):
        assert math.isfinite(r["phases_ms"][phase]) and r["phases_ms"][phase] >= 0.0
    assert set(r["phases_ms"]["qp_levels"]) == {"rcm", "safety", "tracking", "hold",
                                               "manipulability"}  # 6D tracking: no orientation
    assert all(math.isfinite(v) for v in r["phases_ms"]["qp_levels"].values())
    assert r["failed_solves"] == 0
    # The worst case: timing starts once the tools are within the activation distance.
    assert r["warmup_cycles"] > 0 and r["workload"]["active_pairs_max"] >= 1
    for pkg in ("python", "numpy", "pinocchio", "proxsuite", "coal"):
        assert r["versions"][pkg]
    json.dumps(r, allow_nan=False)  # one valid JSON object


@pytest.mark.skipif(not HAS_CASADI, reason="casadi not installed (pip install '.[bench]')")
def test_short_bench_baseline_agrees(short_bench: dict[str, Any]) -> None:
    r = short_bench
    _finite_stats(r["baseline_casadi_osqp_cycle_ms"])
    assert r["baseline_casadi_osqp_failures"] == 0
    assert math.isfinite(r["speedup_vs_casadi_osqp"]) and r["speedup_vs_casadi_osqp"] > 0.0
    assert 0.0 <= r["max_dq_difference"] < DQ_TOL
    assert r["versions"]["casadi"]
    # CPU time beside wall time for every contender, and OSQP at its own defaults.
    _finite_stats(r["cycle_cpu_ms"])
    _finite_stats(r["baseline_casadi_osqp_cycle_cpu_ms"])
    assert r["speedup_vs_casadi_osqp_cpu"] > 0.0
    assert r["speedup_vs_casadi_osqp_defaults"] > 0.0
    assert r["speedup_vs_casadi_osqp_defaults_cpu"] > 0.0
    for alt in r["alternatives"].values():
        if "cycle_ms" in alt:
            _finite_stats(alt["cycle_cpu_ms"])
    # At its defaults OSQP is visibly less exact than at matched tolerances.
    loose = r["dq_difference_rad_s"]["ours_vs_casadi_osqp_defaults"]["max"]
    assert loose > r["max_dq_difference"]


def test_bench_without_casadi(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "casadi", None)  # import casadi -> ImportError
    r = run_bench(SCENARIO, 5, quiet=True)
    assert r["baseline_casadi_osqp_cycle_ms"] is None
    assert r["speedup_vs_casadi_osqp"] is None and r["max_dq_difference"] is None
    assert "casadi" in r["baseline_casadi_osqp_reason"]
    _finite_stats(r["cycle_ms"])


def test_memory_option_reports_rss() -> None:
    r = run_bench(SCENARIO, 5, quiet=True, memory_cycles=1100, baselines=False)
    m = r["memory"]
    assert m["cycles"] == 1100 and m["early_cycles"] == 1000
    assert math.isfinite(m["rss_mb_after_1000"]) and math.isfinite(m["rss_mb_after_n"])
    assert m["failed_solves"] == 0
    assert r["baseline_casadi_osqp_cycle_ms"] is None


def test_cli_json_is_the_only_stdout() -> None:
    """OSQP's C-level prints must not leak into ``--json`` output."""
    out = subprocess.run([sys.executable, "-m", "app", "bench", "--json", "--cycles", "20"],
                         cwd=ROOT, capture_output=True, text=True, timeout=600, check=True)
    r = json.loads(out.stdout)
    assert r["cycles"] == 20


# ------------------------------------------------- the live cycle under drags
def test_drag_bench_is_deterministic_and_reports_the_drags() -> None:
    """``bench --drags``: the soak's drags clocked by cycles give the same QP calls and
    drags for a seed (whatever the machine), every figure is finite, nothing fails."""
    from app.devtools.drag_bench import run_drag_bench
    from app.resources import builtin_scenario

    path = builtin_scenario("teleop")
    a = run_drag_bench(path, 2500, seed=3, warmup=100)
    b = run_drag_bench(path, 2500, seed=3, warmup=100)
    other = run_drag_bench(path, 2500, seed=4, warmup=100)
    assert a["cycles"] == 2500
    assert a["failed_solves"] == 0
    assert sum(a["drags"].values()) >= 2 and a["updates"] > sum(a["drags"].values())
    assert all(math.isfinite(v) and v > 0 for v in a["cycle_ms"].values())
    assert math.isfinite(a["cpu_ms_per_cycle"]) and a["cpu_ms_per_cycle"] > 0
    assert set(a["qp_share_per_level"]) == {"rcm", "safety", "tracking", "hold",
                                            "orientation", "manipulability"}
    # The phases add up to the cycle (the rest, "other", is the loop's own work).
    phases = a["phases_ms_mean"]
    assert set(phases) == {"kinematics", "distances", "assembly", "qp", "other"}
    assert all(v > 0 for v in phases.values()), phases
    assert sum(phases.values()) == pytest.approx(a["cycle_ms"]["mean"], rel=1e-9)
    # A level that needed QP calls has a positive mean time per call; one that never
    # needed one reports 0.
    for name, share in a["qp_share_per_level"].items():
        per_call = a["qp_call_ms_mean_per_level"][name]
        assert (per_call > 0) if share > 0 else (per_call == 0), (name, share, per_call)
    for key in ("drags", "updates", "rejected_inputs", "qp_calls_per_cycle",
                "qp_share_per_level"):
        assert a[key] == b[key], key
    assert (other["drags"], other["updates"]) != (a["drags"], a["updates"])


@pytest.mark.parametrize("args", [["--cycles", "0"], ["--draggers", "0"]])
def test_drag_bench_refuses_empty_runs_with_one_line(args: list[str]) -> None:
    out = subprocess.run([sys.executable, "-m", "app", "bench", "--drags", *args],
                         cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: bench needs"), out.stderr


# ------------------------------------------------- reference cascades, small QPs
def _random_hierarchy(seed: int) -> tuple[int, list[LevelSpec], list[list[LevelProblem]],
                                          np.ndarray, np.ndarray]:
    """Three levels over 8 joints; the inequality level and the box bind in many cycles."""
    rng = np.random.default_rng(seed)
    n = 8
    specs = [LevelSpec("a", 2, damping=1e-3), LevelSpec("b", 0, 3, damping=1e-3),
             LevelSpec("c", 5, damping=1e-3)]
    lower, upper = -np.ones(n), np.ones(n)
    sequence = []
    C = rng.normal(size=(3, n))
    for _ in range(20):
        d = rng.uniform(-0.1, 0.1, 3)
        d[2] = INACTIVE_BOUND
        sequence.append([
            LevelProblem(TaskRows(rng.normal(size=(2, n)), 0.5 * rng.normal(size=2), np.ones(2))),
            LevelProblem(TaskRows(np.zeros((0, n)), np.zeros(0), np.zeros(0)),
                         InequalityRows(C + 0.05 * rng.normal(size=C.shape), d)),
            LevelProblem(TaskRows(rng.normal(size=(5, n)), 0.5 * rng.normal(size=5),
                                  rng.uniform(0.1, 1.0, 5))),
        ])
    return n, specs, sequence, lower, upper


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reference_cascades_match_hierarchical_qp(seed: int) -> None:
    """Same formulation: the reference cascades reproduce HierarchicalQP's joint velocity.

    HierarchicalQP runs with ``eps_abs = 1e-12`` here: at its default (1e-9) proxsuite
    stops up to ~eps / damping away from the optimum along the weakly curved
    directions (measured ~1e-6 rad/s on these problems, 2e-4 rad/s on the bench's
    worst case), which is a property of that tolerance, not of the formulation.
    """
    n, specs, sequence, lower, upper = _random_hierarchy(seed)
    ours = HierarchicalQP(n, specs, eps_abs=1e-12)
    others: dict[str, Any] = {
        "proxsuite_only": HierarchicalQP(n, specs, eps_abs=1e-12, backend="proxsuite",
                                         unconstrained_first=False),
        "proxsuite_shortcut": HierarchicalQP(n, specs, eps_abs=1e-12, backend="proxsuite"),
        "daqp_backend_every_level": HierarchicalQP(n, specs, unconstrained_first=False),
    }
    if HAS_CASADI:
        from app.devtools.casadi_baseline import CasadiOsqpCascade

        others["osqp"] = CasadiOsqpCascade(n, specs)
    if HAS_DAQP:
        from app.devtools.casadi_baseline import DaqpCascade

        others["daqp"] = DaqpCascade(n, specs)
        others["daqp_all"] = DaqpCascade(n, specs, unconstrained_first=False)
    n_qp = 0
    for problems in sequence:  # consecutive solves exercise the warm starts
        ref = ours.solve(lower, upper, problems)
        n_qp += sum(rep.qp and not rep.skipped for rep in ref.levels)
        assert np.all(ref.dq >= lower) and np.all(ref.dq <= upper)
        for name, solver in others.items():
            dq = solver.solve(lower, upper, problems).dq
            assert np.max(np.abs(dq - ref.dq)) < DQ_TOL, name
    assert n_qp > 0  # the draws do reach the constrained path


def test_kkt_check() -> None:
    from app.devtools.casadi_baseline import kkt_satisfied

    H, g = np.eye(2), np.array([-2.0, 0.0])
    C, lo, up = np.eye(2), np.array([-1.0, -1.0]), np.array([1.0, INACTIVE_BOUND])
    x = np.array([1.0, 0.0])  # the optimum: x0 on its upper bound with multiplier 1
    assert kkt_satisfied(H, g, C, lo, up, x, np.array([1.0, 0.0]), np.zeros(2))
    assert not kkt_satisfied(H, g, C, lo, up, x, np.array([-1.0, 0.0]), np.zeros(2))
    assert not kkt_satisfied(H, g, C, lo, up, np.array([0.5, 0.0]), np.zeros(2), np.zeros(2))


def test_scale_curves_cover_arms_and_pairs() -> None:
    """``bench --scale``: 1-4 arms (their tool-tool pairs) and 9-207 pairs, every point a
    real closed loop without a failed solve; the far-pair slope is a finite number."""
    from app.devtools.scale_bench import run_scale, scale_summary

    r = run_scale(cycles=30)
    assert [p["arms"] for p in r["arms"]] == [1, 2, 3, 4]
    assert [p["pairs"] for p in r["arms"]] == [0, 9, 27, 54]
    assert [p["pairs"] for p in r["pairs"]] == [9, 15, 33, 75, 141, 207]
    for p in r["arms"] + r["pairs"]:
        assert p["failed_solves"] == 0
        assert p["cycle_cpu_ms_median"] > 0.0 and p["cycle_ms_median"] <= p["cycle_ms_p99"]
    # The spheres sit beyond every far distance: each adds 6 far pairs.
    assert [p["far_pairs"] - p["spheres"] * 6 for p in r["pairs"]] == [r["pairs"][0][
        "far_pairs"]] * 6
    assert np.isfinite(r["us_per_far_pair"])
    assert "CPU cost of a far pair" in scale_summary(r)


@pytest.mark.parametrize("frozen_before", [False, True])
def test_the_benches_give_the_callers_heap_back(frozen_before: bool) -> None:
    """Both benches time their cycles with the heap frozen, as the live loop runs
    (:func:`frozen_heap`), and leave the caller's heap as they found it: a test
    process goes on collecting its garbage."""
    import gc

    from app.devtools.bench_env import frozen_heap
    from app.devtools.drag_bench import run_drag_bench
    from app.resources import builtin_scenario

    gc.unfreeze()
    if frozen_before:
        gc.freeze()
    try:
        young = [[k] for k in range(3)]  # tracked containers, in generation 0 now
        with frozen_heap():
            assert gc.get_freeze_count() > 0
            assert not any(any(x is y for y in gc.get_objects(0)) for x in young)
        assert (gc.get_freeze_count() > 0) == frozen_before
        run_bench(SCENARIO, 5, quiet=True, baselines=False)
        assert (gc.get_freeze_count() > 0) == frozen_before
        d = run_drag_bench(builtin_scenario("teleop"), 20, seed=1, warmup=5)
        assert d["cycles"] > 0
        assert (gc.get_freeze_count() > 0) == frozen_before
    finally:
        gc.unfreeze()
