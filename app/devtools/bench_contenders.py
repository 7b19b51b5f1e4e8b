"""The baselines of :mod:`app.devtools.bench`: the capture of the problems our cascade is
given, the cascades that solve them again (CasADi + OSQP, proxsuite, DAQP) and their
timing of one cycle's cascade."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.control.controller import HqpController
from app.errors import SolverError
from app.hqp import HierarchicalQP, HqpResult, LevelProblem, StackedRows
from app.tasks.base import InequalityRows, TaskRows

_OSQP = "casadi_osqp"
_OSQP_DEF = "casadi_osqp_defaults"
_PROX = "proxsuite_only"
_PROX_SC = "proxsuite_shortcut"
_DAQP_SC = "daqp_shortcut"
_DAQP_ALL = "daqp_every_level"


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
