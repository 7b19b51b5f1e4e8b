"""Prioritised cascade of QPs, one QP per level (paper eq. 4-7).

Level ``p`` solves, over ``x = [z, w]`` (``z`` in joint-velocity space, ``w``
slack of the level's own inequalities)::

    min  |W^1/2 (J (N z + dq*) - b)|^2 + K_d |z|^2 + K_w |w|^2
    s.t. lower <= N z + dq* <= upper                 (joint limits, slack-optimal box)
         C_p (N z + dq*) - w <= d_p                  (own inequalities, relaxed)
         C_k (N z + dq*)     <= d_k + w_k*   k < p   (higher levels' optimal slack kept)

then ``dq* <- dq* + N z`` and ``N <- N - V V^T`` where the columns of ``V`` are an
orthonormal basis of the row space of ``W^1/2 J N`` (pivoted Gram-Schmidt,
:func:`app.hqp.projector.project_out`): lower levels
move only where this level's task rows do not, so they can never change a
higher level's task velocity.  ``N`` is an orthogonal projector throughout.

Sizes are fixed per level (inactive rows have zero weight or an infinite
bound).  A level that needs an iterative solve goes to DAQP (dual active set,
exact) by default, then to a primal active-set method from the level's known
feasible point if DAQP refuses it (:meth:`app.hqp.level_chain.LevelQpChain.solve`
lists the whole chain), or to a warm-started proxsuite dense solver first
(``backend="proxsuite"``); why in this order is in docs/design.md.

Shortcut (exact): a level's QP is convex, so if the minimiser of its objective
without constraints (one 9n x 9n linear solve, ``w = 0``) satisfies every
constraint, it *is* the QP's solution.  Most cycles no limit or damper row is
active and the cascade then needs no iterative solve at all; the QP solver runs
only when a constraint would be violated (``unconstrained_first=False`` always
calls it, e.g. to benchmark it).  The shortcut, the trivial-level skip,
the kept bounds and the projector are compiled with numba
(:mod:`app.hqp.kernels`): numpy's per-call overhead on these 18 x 18 problems
cost ~5x the arithmetic.
"""

from __future__ import annotations

import time

import numpy as np

from app.errors import SolverError
from app.hqp import dense, kernels, qp_solvers
from app.hqp.gc_clock import COLLECTOR
from app.hqp.level_chain import LevelQpChain
from app.hqp.levels import (
    HqpResult,
    LevelProblem,
    LevelReport,
    LevelReports,
    LevelSpec,
    StackedRows,
)
from app.tasks.base import INACTIVE_BOUND

_FEAS_TOL = 1e-8
_ACCEPT_TOL = 1e-4
"""How far a level's answer may miss the box, the kept inequalities and the hard
levels' rows before it is refused (:func:`app.hqp.dense.check_step`),
in rad/s or the rows' units, scaled by ``1 + |step|``.  Far above the solvers' own
tolerances (the relaxed DAQP attempt may miss by
:data:`app.hqp.level_chain.RELAXED_MARGIN`; at 1e-6 a 20-minute soak refused 3 098
such answers), far below what it is there to catch (a 1e100 weight's iterate outside
the box by 3 rad/s)."""


CYCLE_TIME_BUDGET_S = 0.1
"""Default CPU-time budget of one cycle's iterative QPs [s] (the calling thread's CPU
time, so preemption on a loaded machine does not count).  100 ms: the whole fallback
chain of one degenerate level (DAQP, 200 active-set iterations, DAQP proximal and
relaxed) took over 50 ms of CPU on a slow day of our machine (a closed-loop test
lost a cycle to a 50 ms budget).  ``python -m app sweep``
sets it to infinity in its workers, so that a seed reproduces its row exactly even
where a run on a slower machine would spend its budget (:mod:`app.sim.sweep`).
The garbage collector's pauses are not counted (:class:`app.hqp.gc_clock.CollectorClock`)."""


class HierarchicalQP:
    """A cascade of level QPs with fixed sizes (the solver objects are kept across cycles).

    Args:
        n: number of joint velocities (all arms stacked).
        specs: levels from the highest priority to the lowest.
        eps_abs: proxsuite's absolute tolerance (DAQP is exact).  The levels' Hessians have
            eigenvalues down to the damping (1e-6), so a residual ``eps`` leaves an
            error of ~``eps / 1e-6`` in the flat directions: 1e-12 keeps joint
            velocities within ~1e-6 rad/s of an exact active-set solution (DAQP).
        max_iter: iteration budget of one level; exceeding it is a failure.
        max_iter_in: proxsuite's inner iterations per outer one.
        hard_levels: the first ``hard_levels`` levels must be solved: their failure
            raises :class:`SolverError` (the caller holds still).  A later level's
            failure, or a time budget exhausted before it, ends the cascade with the
            solution of the levels above it and ``HqpResult.failure`` set.
        warm_up: compile (or load) every kernel the cascade may call now
            (:func:`app.hqp.kernels.warm_up`); a caller that does it later says False.
        time_budget_s: CPU time of the calling thread [s] after which no further
            iterative level QP is started in a cycle (a QP call itself is bounded by
            its iterations).  It is read before each compiled run of QP levels
            (:func:`app.hqp.kernels.qp_levels`, at most one DAQP call of
            :data:`~app.hqp.qp_solvers.DAQP_ITER_LIMIT` iterations a level, no clock
            inside) and before each level the fallback chain solves, which is where
            the long calls are (the chain of one degenerate level took over 50 ms).
            CPU time, not wall time: a thread preempted on a loaded
            machine has not computed for long, and a headless run must not depend on
            the machine's load (wall-time budgets made ``failed_solves`` vary with it).
            ``None``: :data:`CYCLE_TIME_BUDGET_S` at construction.
        backend: level-QP solver for levels the shortcut cannot serve.  ``"daqp"``
            (default): DAQP, a dual active-set method (exact), then the fallbacks of
            :meth:`_solve_qp`.  ``"proxsuite"``: proxsuite dense, warm-started, first.
            The measurements behind the default are in docs/design.md.
    """

    def __init__(self, n: int, specs: list[LevelSpec], eps_abs: float = 1e-12,
                 max_iter: int = 200, max_iter_in: int = 20,
                 unconstrained_first: bool = True, skip_trivial: bool = True,
                 backend: str = "daqp", hard_levels: int | None = None,
                 time_budget_s: float | None = None, warm_up: bool = True) -> None:
        if backend not in ("daqp", "proxsuite"):
            raise ValueError(f"backend must be 'daqp' or 'proxsuite', got {backend!r}")
        self.hard_levels = len(specs) if hard_levels is None else int(hard_levels)
        self.time_budget_s = float(CYCLE_TIME_BUDGET_S if time_budget_s is None
                                   else time_budget_s)
        self.qp_backend = backend
        self.n = n
        self.unconstrained_first = unconstrained_first
        self.skip_trivial = skip_trivial
        # Kept inequality rows are relaxed by this much [units of the row, m/s for
        # the damper] so the solver tolerance cannot make them infeasible below.
        self.keep_tol = 1e-7
        # Squared residual row norms below this times the row's own squared norm count
        # as dependent in the projector (app.hqp.projector.project_out).
        self.pivot_tol = 1e-10
        self.specs = list(specs)
        self._chain = LevelQpChain(n, self.specs, backend, eps_abs, max_iter, max_iter_in)
        # Stacked rows of all levels (see app.hqp.kernels), filled each cycle.
        self._obj_off = np.concatenate([[0], np.cumsum([s.n_objective for s in self.specs])]
                                       ).astype(np.int64)
        self._in_off = np.concatenate([[0], np.cumsum([s.n_inequality for s in self.specs])]
                                      ).astype(np.int64)
        n_obj, n_ineq = int(self._obj_off[-1]), int(self._in_off[-1])
        self._A = np.zeros((n_obj, n))
        self._r = np.zeros(n_obj)
        self._active = np.zeros(n_obj, dtype=np.bool_)
        self._C = np.zeros((n_ineq, n))
        self._d = np.full(n_ineq, INACTIVE_BOUND)
        self._u = np.full(n_ineq, INACTIVE_BOUND)
        self._damping = np.array([s.damping for s in self.specs], dtype=float)
        self._scaled = np.array([s.scaled for s in self.specs], dtype=np.bool_)
        self._status = np.zeros(len(self.specs), dtype=np.int64)
        self._slack_weight = np.array([s.slack_weight for s in self.specs], dtype=float)
        self._iterations = np.zeros(len(self.specs), dtype=np.int64)
        self._alpha = np.ones(len(self.specs))
        """DAQP's iterations and the step's fraction of the levels :func:`kernels.qp_levels`
        solved (their reports read them)."""
        self._daqp_in_run = (backend == "daqp"
                             and type(self)._solve_qp is HierarchicalQP._solve_qp)
        """Whether DAQP's first attempt solves the levels that need a QP inside
        :func:`kernels.qp_levels`; without it (the proxsuite backend, a subclass with its
        own level solver such as the benchmark's baselines) every such level is handed
        back to :meth:`_solve_qp`."""
        self._no_z = np.zeros(n)
        self._no_AN = np.zeros((1, n))
        """:func:`kernels.qp_levels`' answer arguments when no level's answer is given."""
        self._N = np.eye(n)
        self._names = tuple(spec.name for spec in self.specs)
        self._stacked_checked: StackedRows | None = None
        """The last stacked rows whose shapes were checked (:meth:`_check_stacked`)."""
        self._empty1 = np.zeros(0)
        self._empty2 = np.zeros((0, n))
        """Placeholders of the stacked rows when the problems are packed level by level."""
        if warm_up:
            kernels.warm_up(n)

    def reset(self) -> None:
        """Forget warm starts (after a jump of the state, e.g. a scenario reset)."""
        self._chain.reset()

    def _check_level_count(self, problems: list[LevelProblem]) -> None:
        if len(problems) != len(self.specs):
            raise ValueError(f"{len(problems)} level problems for {len(self.specs)} levels")

    def _pack(self, problems: list[LevelProblem]) -> None:
        """Copy the levels' rows into the stacked arrays the kernels read."""
        self._check_level_count(problems)
        A, r, act, C, d = self._A, self._r, self._active, self._C, self._d
        n = self.n
        for p, (spec, prob) in enumerate(zip(self.specs, problems, strict=True)):
            a0, a1 = self._obj_off[p], self._obj_off[p + 1]
            obj = prob.objective
            if obj.J.shape != (a1 - a0, n):
                raise ValueError(f"level {spec.name!r}: objective rows of shape {obj.J.shape}, "
                                 f"expected {(a1 - a0, n)}")
            if a1 > a0:
                dense.pack_objective(obj.J, obj.target, obj.weight, A, r, act, a0)
            i0, i1 = self._in_off[p], self._in_off[p + 1]
            ineq = prob.inequality
            rows = 0 if ineq is None else ineq.d.size
            if rows not in (0, i1 - i0):
                raise ValueError(f"level {spec.name!r}: {rows} inequality rows, "
                                 f"expected {i1 - i0}")
            if i1 > i0:
                if ineq is None or rows == 0:
                    d[i0:i1] = INACTIVE_BOUND
                else:
                    C[i0:i1] = ineq.C
                    d[i0:i1] = ineq.d

    def _check_stacked(self, problems: list[LevelProblem], stacked: StackedRows) -> None:
        """Refuse stacked rows that do not have the solver's sizes (they are packed
        by :func:`app.hqp.kernels.start_cascade`; ``problems`` must be views of
        ``stacked``)."""
        self._check_level_count(problems)
        if stacked.J.shape != self._A.shape or stacked.C.shape != self._C.shape:
            raise ValueError(f"stacked rows of shapes {stacked.J.shape} and {stacked.C.shape},"
                             f" expected {self._A.shape} and {self._C.shape}")

    def solve(self, lower: np.ndarray, upper: np.ndarray,
              problems: list[LevelProblem], stacked: StackedRows | None = None) -> HqpResult:
        """Run the cascade.

        Consecutive levels that need no iterative QP run in one compiled call
        (:func:`app.hqp.kernels.run_levels`); from a level whose unconstrained
        minimiser violates a constraint on, the rest of the cascade runs in one
        compiled call too (:func:`app.hqp.kernels.qp_levels`) while DAQP's first
        attempt solves each QP level; a level it does not solve is solved here by
        the fallback chain (:meth:`_solve_qp`) and the cascade continues after it.
        The time of a compiled run is shared equally by the levels it covered
        (their individual times are not measured).

        Args:
            lower, upper: joint velocity bounds [rad/s] (``lower <= upper``).
            problems: one per level, in priority order.
            stacked: the same rows stacked (:class:`StackedRows`; the problems are
                views of it): packed inside the first compiled call instead of level
                by level (~30 us a cycle in the live scene).

        Raises:
            SolverError: a level did not converge or returned non-finite values, or the
                joint velocity is not finite.
            ValueError: a level's rows do not have the sizes of its spec.
        """
        # The budget is CPU time (a cycle preempted under load is not cut short) from
        # the first level that needs an iterative QP, read only once the wall clock,
        # which CPU time never exceeds, has passed it: ``thread_time`` is a system
        # call, 2-7 us here, ``perf_counter`` is not.  The garbage collector's pauses
        # in this thread are left out of both.
        if stacked is not None:
            if stacked is not self._stacked_checked:  # frozen: its arrays stay its own
                self._check_stacked(problems, stacked)
                self._stacked_checked = stacked
            else:
                self._check_level_count(problems)
            J, target, weight, C_rows, d_rows = (stacked.J, stacked.target, stacked.weight,
                                                 stacked.C, stacked.d)
        else:
            self._pack(problems)
            J, C_rows = self._empty2, self._empty2
            target, weight, d_rows = self._empty1, self._empty1, self._empty1
        lower = np.ascontiguousarray(lower, dtype=float)
        upper = np.ascontiguousarray(upper, dtype=float)
        dq = np.empty(self.n)
        N = self._N
        status = self._status
        n_levels = len(self.specs)
        reports = LevelReports(self._names, status, self._iterations, self._alpha)
        t0 = time.perf_counter()
        stop, identity, finite = kernels.start_cascade(
            stacked is not None, J, target, weight, C_rows, d_rows, self._A, self._r,
            self._active, self._obj_off, self._C, self._d, self._in_off, self._u,
            self._damping, lower, upper, dq, N, self.skip_trivial, self.unconstrained_first,
            self.keep_tol, _FEAS_TOL, self.pivot_tol, INACTIVE_BOUND, status, self._scaled)
        reports.add_run(0, stop, time.perf_counter() - t0)
        if stop >= n_levels:
            if not finite:
                raise SolverError("cascade", _NON_FINITE)
            return HqpResult(dq, reports.done())
        c_start, w_start = time.thread_time(), time.perf_counter()
        gc_start = COLLECTOR.total_s
        z, AN, report = self._no_z, self._no_AN, None
        while True:
            try:
                self._check_budget(stop, c_start, w_start, gc_start)
                p0, t0 = stop, time.perf_counter()
                stop, identity, outcome, code = self._qp_levels(stop, report is not None, z,
                                                                AN, lower, upper, dq, N,
                                                                identity)
                elapsed_s = time.perf_counter() - t0
                if report is not None:  # level p0 was solved by the chain
                    if outcome == kernels.RUN_REFUSED and stop == p0:
                        return self._refuse(p0, code, report, reports, dq, lower, upper)
                    alpha = float(self._alpha[p0])
                    if alpha < 1.0:
                        # Part of the step stays in the box (dq is in it): the largest
                        # such part keeps the rest.  The level's objective is convex and
                        # z = 0 is no better, so the part is no worse than stopping; the
                        # levels above are kept exactly as by the whole step.
                        report.status += f"->SCALED({alpha:.3g})"
                    reports.add(report)
                    p0 += 1
                reports.add_run(p0, stop, elapsed_s)
                z, AN, report = self._no_z, self._no_AN, None
                if outcome == kernels.RUN_DONE:
                    break
                if outcome == kernels.RUN_REFUSED:  # a level DAQP solved in the run
                    return self._refuse(stop, code, LevelReport(
                        self.specs[stop].name, "DAQP_SOLVED", int(self._iterations[stop]),
                        0.0), reports, dq, lower, upper)
                self._check_budget(stop, c_start, w_start, gc_start)  # handed back
                z, AN, report = self._solve_level(stop, N, identity, dq, lower, upper)
            except SolverError as exc:
                if stop < self.hard_levels:
                    raise
                reports.add(LevelReport(self.specs[stop].name, "FAILED", 0, 0.0))
                _clip_finite(dq, lower, upper)
                return HqpResult(dq, reports.done(), f"{exc}; kept the levels above it")
        # Solver tolerances may leave dq a hair outside the box: never let it through.
        _clip_finite(dq, lower, upper)
        return HqpResult(dq, reports.done())

    def _check_budget(self, p: int, c_start: float, w_start: float, gc_start: float) -> None:
        """Raise if the cycle's CPU-time budget is spent before level ``p``'s QP (the
        garbage collector's pauses left out; see :meth:`solve`)."""
        paused_s = COLLECTOR.total_s - gc_start
        if (time.perf_counter() - w_start - paused_s > self.time_budget_s
                and time.thread_time() - c_start - paused_s > self.time_budget_s):
            raise SolverError(self.specs[p].name, f"cycle time budget of "
                              f"{self.time_budget_s * 1e3:g} ms exhausted before it")

    def _qp_levels(self, p: int, solved: bool, z: np.ndarray, AN: np.ndarray,
                   lower: np.ndarray, upper: np.ndarray, dq: np.ndarray, N: np.ndarray,
                   identity: bool) -> tuple[int, bool, int, int]:
        """The compiled rest of the cascade from level ``p``, with its answer ``z`` when
        ``solved`` (:func:`app.hqp.kernels.qp_levels`)."""
        calls = self._chain.daqp
        w = calls.work
        return kernels.qp_levels(
            p, solved, z, AN, self._daqp_in_run, self._A, self._r, self._active,
            self._obj_off, self._C, self._d, self._in_off,
            self._u, self._damping, self._slack_weight, lower, upper, dq, N, identity,
            self.skip_trivial, self.unconstrained_first, self.keep_tol, _FEAS_TOL,
            self.pivot_tol, _ACCEPT_TOL, INACTIVE_BOUND, self.hard_levels, self._status,
            self._scaled, self._iterations, self._alpha, calls.lower, calls.upper, w.x, w.lam,
            w.sense, w.problem, w.result, calls.settings(qp_solvers.DAQP_AUTO_PROX),
            qp_solvers.DAQP_FEAS_TOL)

    def _refuse(self, p: int, code: int, report: LevelReport, reports: LevelReports,
                dq: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> HqpResult:
        """Level ``p``'s answer refused by :func:`app.hqp.kernels.finish_level` (``code``).

        A fallback's answer on an ill-conditioned level (absurd weights) that leaves
        the box (also in its largest part inside it) or moves a higher level's rows:
        clipping it would break the RCM, so it is refused like a failed solve.

        Raises:
            SolverError: ``p`` is a hard level.
        """
        why = _STEP_WHY[code]
        report.status += "->REFUSED"
        reports.add(report)
        if p < self.hard_levels:
            raise SolverError(self.specs[p].name, why)
        _clip_finite(dq, lower, upper)
        return HqpResult(dq, reports.done(), f"{self.specs[p].name}: {why}; kept "
                                             f"the levels above it")

    def _solve_level(self, p: int, N: np.ndarray, identity: bool, dq: np.ndarray,
                     lower: np.ndarray, upper: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, LevelReport]:
        """Level ``p`` by an iterative QP; returns ``z``, ``A N`` and the report."""
        spec = self.specs[p]
        n = self.n
        a0, a1 = self._obj_off[p], self._obj_off[p + 1]
        i0, i1 = self._in_off[p], self._in_off[p + 1]
        t0 = time.perf_counter()
        # z = 0 (keep the higher levels' solution) must stay feasible: dq is in the box
        # up to the solver tolerance, which the box's relaxation absorbs.  A margin of
        # _FEAS_TOL keeps the feasible set full-dimensional around z = 0: with rows of
        # a rank-deficient N tight at exactly 0, both proxsuite and DAQP have been seen
        # to declare such feasible levels infeasible.  The final clip removes it.
        H, g, C, lo, up, AN = qp_solvers.level_qp(
            self._A, self._r, a0, a1, self._active, N, identity, dq, lower, upper, self._C, self._d,
            self._u, i0, i1, spec.damping, spec.slack_weight, _FEAS_TOL, INACTIVE_BOUND)
        x, name, iterations = self._solve_qp(p, H, g, C, lo, up)
        elapsed_us = (time.perf_counter() - t0) * 1e6
        report = LevelReport(spec.name, name, iterations, elapsed_us)
        return x[:n].copy(), AN, report

    def _solve_qp(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray, str, int]:
        """Solve level ``p``'s QP ``min 1/2 x'Hx + g'x s.t. lo <= C x <= up``: returns
        ``(x, status, iterations)``.  The backend hook (the benchmark's baselines
        override it); here the fallback chain
        (:meth:`app.hqp.level_chain.LevelQpChain.solve`).
        """
        return self._chain.solve(p, H, g, C, lo, up)


def _clip_finite(dq: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> None:
    """Clip ``dq`` into the box; a non-finite entry (which the clip keeps) raises."""
    np.clip(dq, lower, upper, out=dq)
    if not np.isfinite(dq).all():
        raise SolverError("cascade", _NON_FINITE)


_NON_FINITE = "non-finite joint velocity"
_LEAVES_BOX = "its solution leaves the joint-velocity box"
_STEP_WHY = {dense.STEP_OK: "", dense.STEP_LEAVES_BOX: _LEAVES_BOX,
             dense.STEP_BREAKS_KEPT_ROW: "its solution breaks a higher level's inequality",
             dense.STEP_MOVES_HARD_TASK: "its solution moves a hard level's task"}


