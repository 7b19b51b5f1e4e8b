"""One run of a sweep, in the calling process (a Dask worker's): its scenario run by
:func:`app.sim.runner.run_scenario` with no wall-clock budget on a cycle's QPs (a
load-dependent limit would make a seed's outcome depend on the machine's load), its
metrics flattened into the run's row.

A run *fails* when it has a failed solve, a step below the safety distance, a joint-limit
violation, an RCM error above :data:`RCM_FAIL_M`, or when its scene cannot be built (an
unreachable random target).
"""

from __future__ import annotations

import math
import time
from typing import Any

from app.errors import HqpError

RCM_FAIL_M = 1e-4
"""A run whose RCM error exceeds this fails [m] (the live invariant's bound)."""


def _flatten(prefix: str, obj: Any, out: dict[str, Any]) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(obj, list):
        out[prefix] = " | ".join(map(str, obj))
    else:
        out[prefix] = obj


def run_one(base: str, overrides: list[str]) -> dict[str, Any]:
    """One run in the calling process: metrics flattened (``left.rcm_error_m.max``),
    ``ok``, ``failure``, ``cpu_s`` (this process's CPU time of the run) and ``wall_s``."""
    from app.hqp import solver
    from app.scenario import load_scenario
    from app.sim.metrics import compute_metrics
    from app.sim.runner import run_scenario

    # No wall-clock limit on a cycle here: under load it would decide the outcome, and a
    # seed must give its row again (solver.CYCLE_TIME_BUDGET_S).
    solver.CYCLE_TIME_BUDGET_S = math.inf
    wall, cpu = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {}
    try:
        metrics = compute_metrics(run_scenario(load_scenario(base, overrides)))
        _flatten("", metrics, row)
        reasons = []
        if metrics["failed_solves"]:
            reasons.append(f"{metrics['failed_solves']} failed solves")
        if metrics["collisions"]:
            reasons.append(f"{metrics['collisions']} steps below the safety distance")
        for arm in metrics["arm_names"]:
            if metrics[arm]["joint_limit_violations"]:
                reasons.append(f"{arm}: joint limits")
            if metrics[arm]["rcm_error_m"]["max"] > RCM_FAIL_M:
                reasons.append(f"{arm}: RCM error {metrics[arm]['rcm_error_m']['max']:.3g} m")
        row["failure"] = "; ".join(reasons)
    except HqpError as exc:
        row["failure"] = f"error: {exc}"
    except Exception as exc:  # a bug must cost its run only, with its seed in the summary
        row["failure"] = f"raised {type(exc).__name__}: {exc}".splitlines()[0]
    row["ok"] = not row["failure"]
    row["cpu_s"] = time.process_time() - cpu
    row["wall_s"] = time.perf_counter() - wall
    return row


def _warm() -> float:
    """Load the kernels in a worker (numba's disk cache) before the timed runs [s]."""
    t0 = time.perf_counter()
    from app.resources import builtin_scenario
    from app.scenario import load_scenario
    from app.scenario.scene import build_scene

    build_scene(load_scenario(builtin_scenario("bench_worst_case")))
    return time.perf_counter() - t0

