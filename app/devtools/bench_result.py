"""The result of :func:`app.devtools.bench.run_bench`: its timings turned into the JSON
object (times in ms, joint-velocity differences in rad/s; the entries are described in
:mod:`app.devtools.bench`) and the human-readable summary."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.control.controller import HqpController
from app.devtools.bench_contenders import _OSQP, _OSQP_DEF, _PROX, _Contender
from app.scenario import Scenario

_PHASES = ("kinematics", "distances", "assembly", "qp", "integration")


def _stats_ms(values_us: np.ndarray | list[float]) -> dict[str, float] | None:
    """Median, p99 and max [ms] of microsecond samples (None when there are none)."""
    a = np.asarray(values_us, float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return None
    return {"median": float(np.median(a)) / 1e3, "p99": float(np.percentile(a, 99)) / 1e3,
            "max": float(a.max()) / 1e3, "mean": float(a.mean()) / 1e3}


def _diff_stats(a: list[np.ndarray], b: list[np.ndarray], tol: float = 1e-6
                ) -> dict[str, float | int] | None:
    """Per-cycle ``max |a - b|`` [rad/s] summarised (cycles where either is missing skipped)."""
    d = np.array([float(np.max(np.abs(x - y))) for x, y in zip(a, b, strict=True)
                  if x.size and y.size])
    if d.size == 0:
        return None
    return {"max": float(d.max()), "p99": float(np.percentile(d, 99)),
            "median": float(np.median(d)), "cycles_above_1e-6": int(np.sum(d > tol)),
            "cycles": int(d.size)}


@dataclass
class TimedCycles:
    """What the bench's timed loop measured of our cycle, one row per timed cycle."""

    start: int
    """The closed loop's first timed cycle (after the warm-up)."""
    samples: np.ndarray
    """Cycle, hqp solve, kinematics, distances, assembly, qp, integration [us]."""
    cpu_us: np.ndarray
    """The cycle's thread CPU time [us]."""
    level_us: np.ndarray
    """Per level: its solve time [us]."""
    level_qp: np.ndarray
    """Per level: whether it called a QP solver."""
    active_pairs: np.ndarray
    """Pairs within the activation distance."""
    damper_rows: np.ndarray
    """Velocity-damper rows in force (bound below the inactive one)."""
    dq: list[np.ndarray]
    """Our joint velocities [rad/s] (empty where the solve failed)."""
    failed: int
    """Cycles whose solve failed."""
    first_failure: str
    """The first failed solve's message ("" when none failed)."""


def bench_result(scenario_path: str | Path, scenario: Scenario, ctl: HqpController,
                 timed: TimedCycles, contenders: list[_Contender], missing: dict[str, str],
                 bench_wall_s: float) -> dict[str, Any]:
    """The JSON object of a bench run up to ``bench_wall_s`` (the memory, versions and
    machine follow it)."""
    k_start, samples, cpu_us = timed.start, timed.samples, timed.cpu_us
    level_us, level_qp = timed.level_us, timed.level_qp
    active_pairs, damper_rows, ours_dq = timed.active_pairs, timed.damper_rows, timed.dq
    failed, first_failure = timed.failed, timed.first_failure
    cycles, dt = len(samples), scenario.dt_s
    level_names = [s.name for s in ctl.specs]
    cycle = samples[:, 0]
    phases = {name: float(np.median(samples[:, 2 + i])) / 1e3 for i, name in enumerate(_PHASES)}
    phases["other"] = float(np.median(cycle - samples[:, 2:].sum(axis=1))) / 1e3
    phases_p99 = {name: float(np.percentile(samples[:, 2 + i], 99)) / 1e3
                  for i, name in enumerate(_PHASES)}
    levels = {name: {"median_ms": float(np.median(level_us[:, i])) / 1e3,
                     "p99_ms": float(np.percentile(level_us[:, i], 99)) / 1e3,
                     "max_ms": float(level_us[:, i].max()) / 1e3,
                     "qp_fraction": float(level_qp[:, i].mean())}
              for i, name in enumerate(level_names)}
    qp_cycles = level_qp.any(axis=1)
    by_name = {c.name: c for c in contenders}
    osqp = by_name.get(_OSQP)
    ours_cycle = _stats_ms(cycle)
    assert ours_cycle is not None
    out: dict[str, Any] = {
        "scenario": str(scenario_path),
        "scenario_name": scenario.name,
        "cycles": cycles,
        "dt_s": dt,
        "timed_window_s": [k_start * dt, (k_start + cycles) * dt],
        "warmup_cycles": k_start,
        "cycle_ms": ours_cycle,
        "cycle_cpu_ms": _stats_ms(cpu_us),
        "phases_ms": {**phases, "qp_levels": {n: v["median_ms"] for n, v in levels.items()}},
        "phases_p99_ms": phases_p99,
        "qp_levels": levels,
        "hqp_solve_ms": _stats_ms(samples[:, 1]),
        "hqp_solve_ms_on_qp_cycles": _stats_ms(samples[qp_cycles, 1]),
        "failed_solves": failed,
        "workload": {
            "n_joints": ctl.n, "n_pairs": ctl.n_pairs,
            "level_sizes": {s.name: {"objective_rows": s.n_objective,
                                     "inequality_rows": s.n_inequality} for s in ctl.specs},
            "active_pairs_mean": float(active_pairs.mean()),
            "active_pairs_max": int(active_pairs.max()),
            "damper_rows_active_mean": float(damper_rows.mean()),
            "damper_rows_active_max": int(damper_rows.max()),
            "cycles_with_a_qp_call": float(level_qp.any(axis=1).mean()),
        },
    }
    if first_failure:
        out["first_failure"] = first_failure
    if osqp is not None:
        base = _stats_ms(osqp.cycle_us)
        out["baseline_casadi_osqp_cycle_ms"] = base
        out["baseline_casadi_osqp_qp_ms"] = _stats_ms(osqp.qp_us)
        out["baseline_casadi_osqp_qp_ms_on_qp_cycles"] = _stats_ms(
            np.asarray(osqp.qp_us)[qp_cycles])
        out["speedup_vs_casadi_osqp"] = (base["median"] / ours_cycle["median"]
                                         if base is not None else None)
        out["speedup_vs_casadi_osqp_p99"] = (base["p99"] / ours_cycle["p99"]
                                             if base is not None else None)
        out["baseline_casadi_osqp_cycle_cpu_ms"] = _stats_ms(osqp.cycle_cpu_us)
        out["speedup_vs_casadi_osqp_cpu"] = _ratio(_stats_ms(osqp.cycle_cpu_us),
                                                   out["cycle_cpu_ms"])
        diff = _diff_stats(ours_dq, osqp.dq)
        out["max_dq_difference"] = diff["max"] if diff is not None else None
        out["baseline_casadi_osqp_failures"] = osqp.failures
        out["baseline_casadi_osqp_levels_ms"] = {
            n: float(np.median(v)) / 1e3 for n, v in osqp.level_us.items()}
        if osqp.first_failure:
            out["baseline_casadi_osqp_first_failure"] = osqp.first_failure
        out["baseline_casadi_osqp_settings"] = {
            "plugin": "casadi.conic('osqp'), one per level, created once",
            "warm_start": "x0, lam_x0, lam_a0 from the level's previous solution",
            "every_level_by_osqp": True,
            **{k: v for k, v in osqp.solver.osqp_settings.items() if k != "verbose"},
        }
    else:
        out["baseline_casadi_osqp_cycle_ms"] = None
        out["baseline_casadi_osqp_qp_ms"] = None
        out["speedup_vs_casadi_osqp"] = None
        out["max_dq_difference"] = None
        out["baseline_casadi_osqp_reason"] = missing.get(_OSQP, "baselines disabled")
    prox_only = by_name.get(_PROX)
    out["proxsuite_only_cycle_ms"] = _stats_ms(prox_only.cycle_us) if prox_only else None
    comparisons: dict[str, Any] = {}
    for c in contenders:
        if c.name == _OSQP:
            continue
        comparisons[c.name] = {
            "cycle_ms": _stats_ms(c.cycle_us), "qp_ms": _stats_ms(c.qp_us),
            "cycle_cpu_ms": _stats_ms(c.cycle_cpu_us),
            "speedup_of_ours_cpu": _ratio(_stats_ms(c.cycle_cpu_us), out["cycle_cpu_ms"]),
            "qp_ms_on_qp_cycles": _stats_ms(np.asarray(c.qp_us)[qp_cycles]),
            "failures": c.failures, "first_failure": c.first_failure or None,
            "speedup_of_ours": (_ratio(_stats_ms(c.cycle_us), ours_cycle)),
        }
    out["alternatives"] = comparisons
    osqp_def = comparisons.get(_OSQP_DEF)
    out["speedup_vs_casadi_osqp_defaults"] = osqp_def["speedup_of_ours"] if osqp_def else None
    out["speedup_vs_casadi_osqp_defaults_cpu"] = (osqp_def["speedup_of_ours_cpu"]
                                                  if osqp_def else None)
    if "daqp" in missing:
        out["alternatives"]["daqp"] = {"reason": missing["daqp"]}
    dq_diff: dict[str, Any] = {}
    for c in contenders:
        dq_diff[f"ours_vs_{c.name}"] = _diff_stats(ours_dq, c.dq)
    if osqp is not None:
        for c in contenders:
            if c.name.startswith("daqp"):
                dq_diff[f"{_OSQP}_vs_{c.name}"] = _diff_stats(osqp.dq, c.dq)
    out["dq_difference_rad_s"] = dq_diff
    out["bench_wall_s"] = bench_wall_s
    return out


def _ratio(num: dict[str, float] | None, den: dict[str, float]) -> float | None:
    return num["median"] / den["median"] if num is not None else None


def _fmt(s: dict[str, float] | None) -> str:
    if s is None:
        return "n/a"
    return f"median {s['median']:.3f}  p99 {s['p99']:.3f}  max {s['max']:.3f} ms"


def _summary(r: dict[str, Any]) -> str:
    """Human-readable report of :func:`app.devtools.bench.run_bench`'s result."""
    t0, t1 = r["timed_window_s"]
    w = r["workload"]
    lines = [
        f"{r['scenario_name']}: {r['cycles']} cycles, t = {t0:.3f} .. {t1:.3f} s "
        f"(pairs active: mean {w['active_pairs_mean']:.1f}, max {w['active_pairs_max']} of "
        f"{w['n_pairs']}; cycles with a QP call {100 * w['cycles_with_a_qp_call']:.1f} %)",
        f"  ours (full cycle, both arms)   {_fmt(r['cycle_ms'])}",
    ]
    ph = r["phases_ms"]
    lines.append("  phases (median ms): " + ", ".join(
        f"{k} {ph[k]:.3f}" for k in (*_PHASES, "other")))
    lines.append("  QP levels (median ms, QP-call share): " + ", ".join(
        f"{n} {v['median_ms']:.3f} ({100 * v['qp_fraction']:.0f} %)"
        for n, v in r["qp_levels"].items()))
    if r["baseline_casadi_osqp_cycle_ms"] is not None:
        lines.append(f"  casadi+OSQP baseline cycle     {_fmt(r['baseline_casadi_osqp_cycle_ms'])}")
        lines.append(f"  speedup (median)               {r['speedup_vs_casadi_osqp']:.2f} x wall, "
                     f"{r['speedup_vs_casadi_osqp_cpu']:.2f} x CPU at matched accuracy; "
                     f"max |dq_ours - dq_osqp| = {r['max_dq_difference']:.3g} rad/s")
        if r.get("speedup_vs_casadi_osqp_defaults") is not None:
            diff = r["dq_difference_rad_s"].get(f"ours_vs_{_OSQP_DEF}") or {}
            lines.append(f"  speedup vs OSQP at its defaults "
                         f"{r['speedup_vs_casadi_osqp_defaults']:.2f} x wall, "
                         f"{r['speedup_vs_casadi_osqp_defaults_cpu']:.2f} x CPU; "
                         f"max |dq_ours - dq_osqp_defaults| = {diff.get('max', float('nan')):.3g}"
                         " rad/s")
    else:
        lines.append(f"  casadi+OSQP baseline: n/a ({r.get('baseline_casadi_osqp_reason')})")
    for name, a in r["alternatives"].items():
        if "cycle_ms" in a:
            lines.append(f"  {name:30s} {_fmt(a['cycle_ms'])}")
    if r["failed_solves"]:
        lines.append(f"  failed solves: {r['failed_solves']} ({r.get('first_failure', '')})")
    m = r["memory"]
    if m is not None:
        lines.append(f"  memory: RSS {m['rss_mb_after_1000']:.1f} MB after {m['early_cycles']} "
                     f"cycles, {m['rss_mb_after_n']:.1f} MB after {m['cycles']} "
                     f"({m['growth_mb']:+.2f} MB, limit {m['limit_mb']:.0f} MB: "
                     f"{'ok' if m['ok'] else 'EXCEEDED'})")
    return "\n".join(lines)
