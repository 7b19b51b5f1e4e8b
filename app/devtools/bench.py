"""``python -m app bench``: time the two-arm control cycle against the paper's baseline.

What is measured, per cycle of the closed loop (one process, one run):

1. **Ours**: :meth:`HqpController.step` (kinematics, distances, task assembly,
   the QP cascade) plus :meth:`HqpController.integrate`, timed as a whole and per
   phase.  The controller's ``hqp.solve`` is wrapped to capture the
   ``(lower, upper, problems)`` it is given and to time the cascade alone.
2. **Baselines**, on exactly those captured problems, replayed in order after our
   timed loop (so each side is timed in its own steady state; interleaving the
   baselines between our cycles made ours ~2x slower through cache pollution):

   - ``casadi_osqp``: the paper's set-up (:class:`CasadiOsqpCascade`), every level
     solved by OSQP through CasADi, warm-started, at tolerances tight enough to
     match our exact solutions (matched accuracy); ``casadi_osqp_defaults``: the
     same at OSQP's own defaults (eps 1e-3, no polishing), faster and less exact;
   - ``proxsuite_only``: our :class:`HierarchicalQP` with the proxsuite backend and
     without the unconstrained shortcut (proxsuite on every non-trivial level), to
     show what the shortcut buys; ``proxsuite_shortcut``: with the shortcut (the
     default before DAQP became the level solver);
   - ``daqp_shortcut`` / ``daqp_every_level``: :class:`DaqpCascade`, a subclass of
     :class:`HierarchicalQP` that keeps one warm-started ``daqp.Model`` per level
     (ours calls the stateless ``daqp.solve``), with and without the shortcut.

   A baseline's *cycle* is our cycle with our cascade time replaced by its cascade
   time (the non-QP phases are shared, measured once), in wall time and in CPU time
   (``time.thread_time``): on a shared machine load inflates wall times and so the
   speedups, CPU times much less.  Joint velocities are compared
   before times: ``max_dq_difference`` is ``max |dq_ours - dq_osqp|`` over the timed
   cycles [rad/s].

The closed loop is driven by our controller only.  Timing starts at the first
cycle in which a tool-tool pair is within the activation distance (any pair if
the scenario has no tool-tool pair) and runs ``cycles`` cycles; trajectories are
periodic and are sampled past the scenario's duration when needed.

Memory (``memory_cycles > 0``): the same controller is restarted from its
initial configuration and stepped ``memory_cycles`` times without the capture or
the baselines; the resident set size (``VmRSS`` of ``/proc/self/status``) after
1 000 cycles and after the last one is reported.

Phases are the controller's own ``StepResult.phases_us`` (its ``qp`` phase also
holds the joint-velocity bounds) plus ``integration``; ``qp_levels`` are the
levels' ``LevelReport.solve_time_us`` and ``hqp_solve_ms`` times
``HierarchicalQP.solve`` alone.  ``cycle_cpu_ms`` is the thread CPU time of the
same cycle: on a shared machine, wall-clock p99/max include preemption that the
CPU time does not.  The garbage collector stays enabled (as in the live app).

OSQP 1.0 prints "Polishing not needed ..." on the C ``stdout`` even when not
verbose; the measurement loops therefore run with file descriptor 1 redirected to
``/dev/null`` (flushed and restored before anything is printed).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import importlib.metadata
import os
import platform
import sys
import time
from collections import deque
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.control.controller import HqpController
from app.errors import SolverError
from app.hqp import HierarchicalQP, HqpResult, LevelProblem, StackedRows
from app.scenario import load_scenario
from app.scenario.scene import Scene, build_scene
from app.tasks.base import INACTIVE_BOUND, InequalityRows, TaskRows

MEMORY_EARLY_CYCLES = 1000
"""Cycle after which the reference resident memory is read."""

MEMORY_LIMIT_MB = 5.0
"""Allowed growth of the resident memory between the two readings [MB]."""

BASELINE_WARMUP_CYCLES = 50
"""Untimed cycles the baselines solve before timing starts (fills their warm starts)."""

_OSQP = "casadi_osqp"
_OSQP_DEF = "casadi_osqp_defaults"
_PROX = "proxsuite_only"
_PROX_SC = "proxsuite_shortcut"
_DAQP_SC = "daqp_shortcut"
_DAQP_ALL = "daqp_every_level"

_PHASES = ("kinematics", "distances", "assembly", "qp", "integration")


# --------------------------------------------------------------------- helpers
def _copy_problem(p: LevelProblem) -> LevelProblem:
    ineq = p.inequality
    return LevelProblem(TaskRows(p.objective.J.copy(), p.objective.target.copy(),
                                 p.objective.weight.copy()),
                        None if ineq is None else InequalityRows(ineq.C.copy(), ineq.d.copy()))


class _CaptureSolve:
    """Stands in for ``controller.hqp.solve``: records its inputs, result and time."""

    def __init__(self, solve: Any) -> None:
        self._solve = solve
        self.args: tuple[np.ndarray, np.ndarray, list[LevelProblem]] | None = None
        self.result: HqpResult | None = None
        self.solve_us = 0.0
        self.solve_cpu_us = 0.0
        self.copy_us = 0.0
        self.copy_cpu_us = 0.0

    def __call__(self, lower: np.ndarray, upper: np.ndarray,
                 problems: list[LevelProblem], stacked: StackedRows | None = None
                 ) -> HqpResult:
        self.result = None
        c0 = time.thread_time()
        t0 = time.perf_counter()
        try:
            result = self._solve(lower, upper, problems, stacked)
        finally:
            self.solve_us = (time.perf_counter() - t0) * 1e6
            self.solve_cpu_us = (time.thread_time() - c0) * 1e6
            # The controller refills its row buffers every cycle: keep copies (their
            # time is taken out of the cycle's, :attr:`copy_us`).
            t1 = time.perf_counter()
            c1 = time.thread_time()
            self.args = (lower.copy(), upper.copy(), [_copy_problem(p) for p in problems])
            self.copy_us = (time.perf_counter() - t1) * 1e6
            self.copy_cpu_us = (time.thread_time() - c1) * 1e6
        self.result = result
        return result


@dataclass
class _Contender:
    """A cascade solving the captured problems, and what it measured."""

    name: str
    solver: Any
    qp_us: list[float] = field(default_factory=list)
    cycle_us: list[float] = field(default_factory=list)
    cycle_cpu_us: list[float] = field(default_factory=list)
    """Our cycle's CPU time outside the QP cascade plus this contender's QP CPU time."""
    level_us: dict[str, list[float]] = field(default_factory=dict)
    dq: list[np.ndarray] = field(default_factory=list)
    failures: int = 0
    first_failure: str = ""


def rss_mb() -> float:
    """Resident set size of this process [MB] (``VmRSS``; NaN where unavailable)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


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


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """Send file descriptor 1 to ``/dev/null`` (C-level prints of OSQP), then restore it."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield  # no real stdout (e.g. captured by pytest): nothing to protect
        return
    sys.stdout.flush()
    libc = _libc()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        if libc is not None:
            libc.fflush(None)
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def _libc() -> Any:
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


def _versions() -> dict[str, str | None]:
    """Versions of Python and of the numerical packages (None: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for key, dist in (("numpy", "numpy"), ("pinocchio", "pin"), ("proxsuite", "proxsuite"),
                      ("coal", "coal"), ("casadi", "casadi"), ("viser", "viser"),
                      ("daqp", "daqp")):
        try:
            out[key] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[key] = None
    if out["pinocchio"] is None:
        try:
            import pinocchio

            out["pinocchio"] = str(pinocchio.__version__)
        except ImportError:
            pass
    return out


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = []
    return {"cpu": cpu, "logical_cpus": os.cpu_count(), "load_average": load,
            "platform": platform.platform()}


def _make_contenders(ctl: HqpController) -> tuple[list[_Contender], dict[str, str]]:
    """The baselines that can be built here, and why the others could not."""
    contenders: list[_Contender] = []
    missing: dict[str, str] = {}
    try:
        from app.devtools.casadi_baseline import CasadiOsqpCascade

        contenders.append(_Contender(_OSQP, CasadiOsqpCascade(ctl.n, ctl.specs)))
        # OSQP at its own defaults (eps 1e-3, no polishing, 4000 iterations): faster,
        # but its joint velocities are ~1e-3 off (reported beside the times).
        contenders.append(_Contender(_OSQP_DEF, CasadiOsqpCascade(
            ctl.n, ctl.specs, eps_abs=1e-3, eps_rel=1e-3, max_iter=4000,
            osqp_options={"polishing": False, "eps_prim_inf": 1e-4, "eps_dual_inf": 1e-4})))
    except ImportError as exc:
        missing[_OSQP] = f"casadi not importable ({exc}); pip install '.[bench]'"
    except RuntimeError as exc:  # casadi present but without its OSQP plugin
        missing[_OSQP] = f"casadi OSQP plugin unavailable ({exc})"
    contenders.append(_Contender(_PROX, HierarchicalQP(ctl.n, ctl.specs, backend="proxsuite",
                                                       unconstrained_first=False)))
    contenders.append(_Contender(_PROX_SC, HierarchicalQP(ctl.n, ctl.specs,
                                                          backend="proxsuite")))
    try:
        from app.devtools.casadi_baseline import DaqpCascade

        contenders.append(_Contender(_DAQP_SC, DaqpCascade(ctl.n, ctl.specs,
                                                           unconstrained_first=True)))
        contenders.append(_Contender(_DAQP_ALL, DaqpCascade(ctl.n, ctl.specs,
                                                            unconstrained_first=False)))
    except ImportError as exc:
        missing["daqp"] = f"daqp not importable ({exc})"
    return contenders, missing


def _solve_contender(c: _Contender, lower: np.ndarray, upper: np.ndarray,
                     problems: list[LevelProblem]) -> tuple[float, float, HqpResult | None]:
    """One cascade: its wall and CPU time [us] and result (``None`` if it failed)."""
    c0 = time.thread_time()
    t0 = time.perf_counter()
    try:
        result = c.solver.solve(lower, upper, problems)
    except SolverError as exc:
        if not c.first_failure:
            c.first_failure = str(exc)
        c.failures += 1
        return float("nan"), float("nan"), None
    elapsed = (time.perf_counter() - t0) * 1e6
    cpu = (time.thread_time() - c0) * 1e6
    if not np.all(np.isfinite(result.dq)):
        c.failures += 1
        c.first_failure = c.first_failure or "non-finite joint velocity"
        return float("nan"), float("nan"), None
    return elapsed, cpu, result


def _warm_up(scene: Scene, q: list[np.ndarray], max_cycles: int, capture: _CaptureSolve,
             history: deque[tuple[np.ndarray, np.ndarray, list[LevelProblem]]]
             ) -> tuple[int, list[np.ndarray]]:
    """Step the closed loop until a tool-tool pair (else any pair) is within activation.

    The problems of the last cycles are kept in ``history`` (bounded deque).

    Returns:
        The index of the first cycle to time (the one after the first cycle with
        an active pair) and the joint positions [rad] at it.
    """
    ctl = scene.controller
    sc = scene.scenario
    if not ctl.pairs:
        return 0, q
    watch = [i for i, p in enumerate(ctl.pairs) if p.is_tool_tool] or list(range(ctl.n_pairs))
    act = sc.collision.activation_distance_m
    for k in range(max_cycles):
        t = k * sc.dt_s
        res = ctl.step(q, [tr.sample(t) for tr in scene.trajectories], scene.obstacle_samples(t))
        if capture.args is not None:
            history.append(capture.args)
        q = ctl.integrate(q, res.dq)
        if any(res.pairs[i].distance_m < act for i in watch):
            return k + 1, q
    return max_cycles, q


# ------------------------------------------------------------------ the bench
def run_bench(scenario_path: str | Path, cycles: int, overrides: list[str] | None = None,
              quiet: bool = False, memory_cycles: int = 0,
              baselines: bool = True) -> dict[str, Any]:
    """Time ``cycles`` control cycles of the worst case and the baselines on the same problems.

    Args:
        scenario_path: scenario file (two arms with every task active).
        cycles: number of timed cycles (>= 1).
        overrides: ``--set`` strings applied to the scenario.
        quiet: no progress on stderr and no summary on stdout.
        memory_cycles: if > 0, also run this many untimed cycles and report the
            resident memory after 1 000 of them and after the last (0: skip).
        baselines: solve the captured problems with the baselines (casadi/OSQP,
            proxsuite-only, DAQP); ``False`` times our cycle only.

    Returns:
        A JSON-serialisable dict; times in ms, joint-velocity differences in rad/s,
        memory in MB (see the module docstring for what each entry measures).
    """
    if cycles < 1:
        raise ValueError("cycles must be >= 1")
    scenario = load_scenario(scenario_path, overrides)
    scene = build_scene(scenario)
    ctl = scene.controller
    dt = scenario.dt_s
    level_names = [s.name for s in ctl.specs]
    contenders, missing = _make_contenders(ctl) if baselines else ([], {})
    capture = _CaptureSolve(ctl.hqp.solve)
    setattr(ctl.hqp, "solve", capture)  # noqa: B010 -- instance attribute shadows the method
    progress = not quiet and sys.stderr.isatty()

    q = [qi.copy() for qi in scene.q0]
    act = scenario.collision.activation_distance_m
    samples = np.zeros((cycles, 7))  # cycle, hqp solve, kin, dist, asm, qp, integration [us]
    level_us = np.zeros((cycles, len(level_names)))
    level_qp = np.zeros((cycles, len(level_names)), bool)
    active_pairs = np.zeros(cycles, int)
    damper_rows = np.zeros(cycles, int)
    cpu_us = np.zeros(cycles)
    failed = 0
    first_failure = ""
    ours_dq: list[np.ndarray] = []
    history: deque[tuple[np.ndarray, np.ndarray, list[LevelProblem]]] = deque(
        maxlen=BASELINE_WARMUP_CYCLES)
    replay: list[tuple[tuple[np.ndarray, np.ndarray, list[LevelProblem]], float, float]] = []
    t_wall0 = time.perf_counter()
    try:
        with _c_stdout_silenced():
            k_start, q = _warm_up(scene, q, scenario.steps, capture, history)
            # The baselines replay the last warm-up cycles, untimed, to fill their warm starts.
            for args in history:
                for c in contenders:
                    _solve_contender(c, *args)
            history.clear()
            for j in range(cycles):
                k = k_start + j
                t = k * dt
                targets = [tr.sample(t) for tr in scene.trajectories]
                obstacles = scene.obstacle_samples(t)
                c0 = time.thread_time()
                t0 = time.perf_counter()
                res = ctl.step(q, targets, obstacles)
                t1 = time.perf_counter()
                q_next = ctl.integrate(q, res.dq)
                t2 = time.perf_counter()
                cpu_us[j] = (time.thread_time() - c0) * 1e6 - capture.copy_cpu_us
                ph = res.phases_us
                cycle_us = (t2 - t0) * 1e6 - capture.copy_us
                samples[j] = (cycle_us, capture.solve_us, ph.get("kinematics", np.nan),
                              ph.get("distances", np.nan), ph.get("assembly", np.nan),
                              ph.get("qp", np.nan), (t2 - t1) * 1e6)
                for i, rep in enumerate(res.levels):
                    level_us[j, i] = rep.solve_time_us
                    level_qp[j, i] = rep.qp and not rep.skipped
                active_pairs[j] = sum(p.distance_m < act for p in res.pairs)
                if capture.args is not None and len(capture.args[2]) > 1:
                    ineq = capture.args[2][1].inequality
                    if ineq is not None:
                        damper_rows[j] = int(np.sum(ineq.d < 0.5 * INACTIVE_BOUND))
                if not res.ok or capture.result is None:
                    failed += 1
                    first_failure = first_failure or res.message
                    ours_dq.append(np.zeros(0))
                else:
                    ours_dq.append(capture.result.dq.copy())
                if capture.args is not None and contenders:
                    replay.append((capture.args, cycle_us - capture.solve_us,
                                   cpu_us[j] - capture.solve_cpu_us))
                q = q_next
                if progress and j % 500 == 0:
                    sys.stderr.write(f"\rbench {j}/{cycles} cycles")
                    sys.stderr.flush()
            # The baselines run after our timed loop, on the problems it captured, so
            # neither side's timings include the other's cache and branch-predictor
            # footprint (interleaved, our cycle measured ~2x slower).
            for args, non_qp_us, non_qp_cpu_us in replay:
                for c in contenders:
                    qp_us, qp_cpu_us, result = _solve_contender(c, *args)
                    c.qp_us.append(qp_us)
                    c.cycle_us.append(non_qp_us + qp_us)
                    c.cycle_cpu_us.append(non_qp_cpu_us + qp_cpu_us)
                    c.dq.append(result.dq.copy() if result is not None else np.zeros(0))
                    if result is not None:
                        for rep in result.levels:
                            c.level_us.setdefault(rep.name, []).append(rep.solve_time_us)
            replay.clear()
    finally:
        delattr(ctl.hqp, "solve")
    if progress:
        sys.stderr.write(f"\rbench {cycles}/{cycles} cycles\n")
    bench_wall_s = time.perf_counter() - t_wall0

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
    out["memory"] = _memory_run(scene, memory_cycles) if memory_cycles > 0 else None
    out["versions"] = _versions()
    out["machine"] = _machine()
    if not quiet:
        print(_summary(out))
    return out


def _ratio(num: dict[str, float] | None, den: dict[str, float]) -> float | None:
    return num["median"] / den["median"] if num is not None else None


def _memory_run(scene: Scene, n_cycles: int) -> dict[str, Any]:
    """Restart the closed loop and read the resident memory after 1 000 and ``n_cycles`` cycles."""
    ctl = scene.controller
    sc = scene.scenario
    ctl.hqp.reset()
    q = [qi.copy() for qi in scene.q0]
    early = min(MEMORY_EARLY_CYCLES, n_cycles)
    rss_early = float("nan")
    failed = 0
    t0 = time.perf_counter()
    with _c_stdout_silenced():
        for k in range(n_cycles):
            t = k * sc.dt_s
            res = ctl.step(q, [tr.sample(t) for tr in scene.trajectories],
                           scene.obstacle_samples(t))
            failed += not res.ok
            q = ctl.integrate(q, res.dq)
            if k + 1 == early:
                gc.collect()
                rss_early = rss_mb()
    gc.collect()
    rss_end = rss_mb()
    growth = rss_end - rss_early
    return {"cycles": n_cycles, "early_cycles": early, "rss_mb_after_1000": rss_early,
            "rss_mb_after_n": rss_end, "growth_mb": growth, "limit_mb": MEMORY_LIMIT_MB,
            "ok": bool(growth <= MEMORY_LIMIT_MB), "failed_solves": failed,
            "wall_s": time.perf_counter() - t0}


def _fmt(s: dict[str, float] | None) -> str:
    if s is None:
        return "n/a"
    return f"median {s['median']:.3f}  p99 {s['p99']:.3f}  max {s['max']:.3f} ms"


def _summary(r: dict[str, Any]) -> str:
    """Human-readable report of :func:`run_bench`'s result."""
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
