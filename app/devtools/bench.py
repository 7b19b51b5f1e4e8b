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
     (ours calls DAQP's C entry point cold from a kernel, :mod:`app.hqp.daqp_c`), with
     and without the shortcut.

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

Phases are the controller's own ``StepResult.phases_us`` (what each holds:
:meth:`HqpController.step`) plus ``integration``; ``qp_levels`` are the
levels' ``LevelReport.solve_time_us`` and ``hqp_solve_ms`` times
``HierarchicalQP.solve`` alone.  ``cycle_cpu_ms`` is the thread CPU time of the
same cycle: on a shared machine, wall-clock p99/max include preemption that the
CPU time does not.  The garbage collector stays enabled, and the heap is frozen
once the scene is built and warmed up, as the live loop does
(:func:`app.devtools.bench_env.frozen_heap`).  The problems the bench captures for the
baselines are its own objects, not the controller's: they are frozen too, every
:data:`FREEZE_EVERY` cycles between two timed ones, so that a full collection does
not scan thousands of cycles' captures inside a timed cycle (it made the worst
cycle 84-300 ms).

OSQP 1.0 prints "Polishing not needed ..." on the C ``stdout`` even when not
verbose; the measurement loops therefore run with file descriptor 1 redirected to
``/dev/null`` (flushed and restored before anything is printed).
"""

from __future__ import annotations

import contextlib
import gc
import sys
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

from app.devtools.bench_contenders import (
    _CaptureSolve,
    _make_contenders,
    _solve_contender,
)
from app.devtools.bench_env import _c_stdout_silenced, _machine, _versions, frozen_heap, rss_mb
from app.devtools.bench_result import TimedCycles, _summary, bench_result
from app.hqp import LevelProblem
from app.scenario import load_scenario
from app.scenario.scene import Scene, build_scene
from app.tasks.base import INACTIVE_BOUND

MEMORY_EARLY_CYCLES = 1000
"""Cycle after which the reference resident memory is read."""

MEMORY_LIMIT_MB = 5.0
"""Allowed growth of the resident memory between the two readings [MB]."""

FREEZE_EVERY = 500
"""The bench's captures are frozen out of the collector's way every this many timed
cycles (see the module docstring)."""
BASELINE_WARMUP_CYCLES = 50
"""Untimed cycles the baselines solve before timing starts (fills their warm starts)."""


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
        with _c_stdout_silenced(), contextlib.ExitStack() as timing:
            k_start, q = _warm_up(scene, q, scenario.steps, capture, history)
            # The baselines replay the last warm-up cycles, untimed, to fill their warm starts.
            for args in history:
                for c in contenders:
                    _solve_contender(c, *args)
            history.clear()
            timing.enter_context(frozen_heap())  # as the live loop runs once it is built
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
                if j % FREEZE_EVERY == FREEZE_EVERY - 1:
                    gc.freeze()  # the captures so far (module docstring)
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

    timed = TimedCycles(k_start, samples, cpu_us, level_us, level_qp, active_pairs,
                        damper_rows, ours_dq, failed, first_failure)
    out = bench_result(scenario_path, scenario, ctl, timed, contenders, missing, bench_wall_s)
    out["memory"] = _memory_run(scene, memory_cycles) if memory_cycles > 0 else None
    out["versions"] = _versions()
    out["machine"] = _machine()
    if not quiet:
        print(_summary(out))
    return out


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

