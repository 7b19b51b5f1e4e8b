"""Compiled (numba) building blocks of the HQP cascade.

The cascade of :mod:`app.hqp.solver` spends most cycles in small dense linear
algebra on 18 x 18 matrices, where numpy's per-call overhead (~1-3 us) costs
more than the arithmetic.  These kernels do the same work in one call per run of
levels:

* :func:`run_levels` runs consecutive levels that need no iterative QP -- the
  exact unconstrained shortcut (the level's QP is convex, so a feasible
  unconstrained minimiser is its solution) and the trivial-level skip -- and
  stops at the first level whose minimiser violates a constraint;
* :func:`keep_bounds` turns a level's own inequality rows into the kept bounds
  of the levels below (higher priority's optimal slack kept, paper eq. 4);
* :func:`app.hqp.projector.project_out` removes a level's row space from the
  null-space projector.

* :func:`start_cascade` packs a cycle's stacked rows and runs the first levels in
  the same call.

The Python side (:class:`~app.hqp.solver.HierarchicalQP`) calls the level QP
solver (DAQP by default, then :func:`app.hqp.active_set.primal_active_set`) for a
level :func:`run_levels` stopped at, then continues with these kernels, so the
cascade has one implementation whichever path a level takes.  The checks and small
solves they share are in :mod:`app.hqp.dense`.

Layout: all levels' weighted objective rows are stacked in ``A`` (row ``i`` is
``sqrt(w_i) J_i``, target ``r_i = sqrt(w_i) b_i``); level ``p`` owns rows
``obj_off[p]:obj_off[p + 1]``.  Inequality rows ``C x <= d`` are stacked the same
way with ``in_off``; ``u`` holds the kept bounds of levels already solved.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.hqp.active_set import primal_active_set
from app.hqp.dense import (
    INACTIVE_HALF,
    STEP_LEAVES_BOX,
    STEP_OK,
    box_fraction,
    check_step,
    cholesky_solve,
    clip,
    feasible,
    normal_equations,
    pack_objective,
    qp_is_finite,
    step_fraction,
    weighted_rows,
)
from app.hqp.projector import project_out
from app.hqp.qp_solvers import ATTEMPT_SOLVED, DaqpCalls, daqp_attempt, daqp_solve, level_qp

STATUS_SKIPPED = 0
STATUS_UNCONSTRAINED = 1
STATUS_NEEDS_QP = 2
STATUS_SCALED = 3
"""The unconstrained minimiser left the box; its largest feasible fraction was taken
(a level with ``scaled`` set, see :func:`run_levels`)."""
STATUS_DAQP = 4
"""Solved by DAQP's first attempt inside :func:`qp_levels`."""

RUN_DONE = 0
""":func:`qp_levels` ran the cascade to its end."""
RUN_HAND_BACK = 1
"""DAQP's first attempt did not solve the level (or its problem is not finite): the
caller solves it with the whole fallback chain."""
RUN_REFUSED = 2
"""The level's answer was refused (:func:`finish_level`'s code says why)."""


@njit(cache=True)
def keep_bounds(C: np.ndarray, d: np.ndarray, dq: np.ndarray, u: np.ndarray, r0: int,
                r1: int, keep_tol: float, inactive: float) -> None:
    """Kept bounds of rows ``r0:r1`` after their level: ``max(d, C dq) + keep_tol``.

    The kept slack is the violation the level actually left, ``max(0, C dq - d)``;
    inactive rows stay inactive.
    """
    n = dq.shape[0]
    for i in range(r0, r1):
        if d[i] < INACTIVE_HALF:
            s = 0.0
            for j in range(n):
                s += C[i, j] * dq[j]
            u[i] = max(d[i], s) + keep_tol
        else:
            u[i] = inactive


@njit(cache=True)
def finish_level(p: int, z: np.ndarray, N: np.ndarray, AN: np.ndarray, dq: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray, C: np.ndarray, d: np.ndarray,
                 u: np.ndarray, in_off: np.ndarray, A: np.ndarray, obj_off: np.ndarray,
                 active_row: np.ndarray, a_hard: int, accept_tol: float, keep_tol: float,
                 pivot_tol: float, inactive: float, project: bool
                 ) -> tuple[int, float, bool]:
    """Take level ``p``'s QP answer ``z``: the step ``N z`` if :func:`check_step`
    accepts it, else, if only the box stops it, its largest part in the box
    (``alpha`` < 1) if that part is accepted; then :func:`keep_bounds` of its rows and,
    with ``project``, :func:`project_out` of its active objective rows.

    ``dq``, ``u`` and ``N`` are updated only when the step is taken.  Returns
    ``(code, alpha, projected)``: ``code`` is ``STEP_OK`` or why the step was refused
    (the first check's reason).
    """
    n = dq.shape[0]
    step = np.empty(n)
    for j in range(n):
        s = 0.0
        for k in range(n):
            s += N[j, k] * z[k]
        step[j] = s
    i0, i1 = in_off[p], in_off[p + 1]
    code = check_step(dq, step, lower, upper, C, u, i0, A, a_hard, accept_tol)
    alpha = 1.0
    if code == STEP_LEAVES_BOX:
        alpha = box_fraction(dq, step, lower, upper)
        if alpha > 0.0:
            for j in range(n):
                step[j] *= alpha
            if check_step(dq, step, lower, upper, C, u, i0, A, a_hard,
                          accept_tol) == STEP_OK:
                code = STEP_OK
    if code != STEP_OK:
        return code, alpha, False
    for j in range(n):
        dq[j] += step[j]
    keep_bounds(C, d, dq, u, i0, i1, keep_tol, inactive)
    if not project:
        return code, alpha, False
    a0, a1 = obj_off[p], obj_off[p + 1]
    rows = np.empty(a1 - a0, np.int64)
    k = 0
    for i in range(a0, a1):
        if active_row[i]:
            rows[k] = i - a0
            k += 1
    if k == 0:
        return code, alpha, False
    project_out(N, AN, A[a0:a1], rows[:k], pivot_tol)
    return code, alpha, True


@njit(cache=True)
def run_levels(p0: int, A: np.ndarray, r: np.ndarray, active_row: np.ndarray,
               obj_off: np.ndarray, C: np.ndarray, d: np.ndarray, in_off: np.ndarray,
               u: np.ndarray, damping: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               dq: np.ndarray, N: np.ndarray, identity: bool, skip_trivial: bool,
               unconstrained_first: bool, keep_tol: float, feas_tol: float, pivot_tol: float,
               inactive: float, status: np.ndarray, scaled: np.ndarray) -> tuple[int, bool]:
    """Run levels ``p0, p0+1, ...`` while none needs an iterative QP.

    For each level: skip it if it has no objective and ``dq`` satisfies its rows
    (``z = 0, w = 0`` is then optimal); otherwise solve the unconstrained
    minimiser ``(AN^T AN + K_d I) z = AN^T r0`` and accept it if ``dq + N z`` is
    feasible.  A level with ``scaled[p]`` set and no active own rows takes, when the
    minimiser is not feasible, its largest fraction that is (:func:`app.hqp.dense.step_fraction`;
    ``status`` 3) instead of asking for a QP.  Then keep its rows' bounds and project
    its active objective rows (``active_row``: weight > 0) out of ``N`` (not after
    the last level).

    ``dq``, ``N``, ``u`` and ``status`` are updated in place.  Returns the index
    of the first level that needs a QP (``status`` 2; the caller solves it and
    finishes it with :func:`keep_bounds` and :func:`project_out`) or the number
    of levels, and whether ``N`` is still the identity.
    """
    n_levels = obj_off.shape[0] - 1
    n = dq.shape[0]
    m_max = 0
    for p in range(n_levels):
        m_max = max(m_max, obj_off[p + 1] - obj_off[p])
    AN = np.empty((max(m_max, 1), n))
    G = np.empty((n, n))
    rhs = np.empty(n)
    z = np.empty(n)
    x = np.empty(n)
    for p in range(p0, n_levels):
        a0, a1 = obj_off[p], obj_off[p + 1]
        i0, i1 = in_off[p], in_off[p + 1]
        m = a1 - a0
        has_objective = False
        for i in range(a0, a1):
            if active_row[i]:
                has_objective = True
        own_active = False
        for i in range(i0, i1):
            if d[i] < INACTIVE_HALF:
                own_active = True
        if skip_trivial and not has_objective and (
                not own_active or feasible(dq, lower, upper, C, d, u, i0, i1, feas_tol)):
            status[p] = STATUS_SKIPPED
        else:
            if not unconstrained_first:
                status[p] = STATUS_NEEDS_QP
                return p, identity
            weighted_rows(A, N, identity, a0, a1, active_row, AN)
            normal_equations(A, r, a0, a1, active_row, AN, dq, damping[p], G, rhs)
            if not cholesky_solve(G, rhs, z):
                status[p] = STATUS_NEEDS_QP
                return p, identity
            for j in range(n):
                s = dq[j]
                for k in range(n):
                    s += N[j, k] * z[k]
                x[j] = s
            if feasible(x, lower, upper, C, d, u, i0, i1, feas_tol):
                status[p] = STATUS_UNCONSTRAINED
                for j in range(n):
                    dq[j] = x[j]
            elif scaled[p] and not own_active:
                alpha = step_fraction(dq, x, lower, upper, C, u, i0)
                status[p] = STATUS_SCALED
                for j in range(n):
                    dq[j] += alpha * (x[j] - dq[j])
            else:
                status[p] = STATUS_NEEDS_QP
                return p, identity
        keep_bounds(C, d, dq, u, i0, i1, keep_tol, inactive)
        if p < n_levels - 1 and m > 0:
            rows = np.empty(m, np.int64)
            k = 0
            for i in range(a0, a1):
                if active_row[i]:
                    rows[k] = i - a0
                    k += 1
            if k > 0:  # only levels that were solved have active rows: AN is current
                project_out(N, AN, A[a0:a1], rows[:k], pivot_tol)
                identity = False
    return n_levels, identity


@njit(cache=True)
def start_cascade(pack: bool, J: np.ndarray, target: np.ndarray, weight: np.ndarray,
                  C_rows: np.ndarray, d_rows: np.ndarray, A: np.ndarray, r: np.ndarray,
                  active_row: np.ndarray, obj_off: np.ndarray, C: np.ndarray, d: np.ndarray,
                  in_off: np.ndarray, u: np.ndarray, damping: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, dq: np.ndarray, N: np.ndarray, skip_trivial: bool,
                  unconstrained_first: bool, keep_tol: float, feas_tol: float,
                  pivot_tol: float, inactive: float, status: np.ndarray,
                  scaled: np.ndarray) -> tuple[int, bool, bool]:
    """The start of a cascade in one call: with ``pack``, the stacked rows ``J``,
    ``target``, ``weight`` (:func:`pack_objective`) and ``C_rows``, ``d_rows`` into the
    solver's arrays; ``dq`` at the point of the box nearest to zero (zero inside the
    limits: "keep the higher levels' solution", ``z = 0``, is then feasible for
    every level, also when a joint outside its position limit makes the box exclude
    zero); ``N`` the identity; then :func:`run_levels` from level 0.  When no level
    needs a QP, ``dq`` is clipped into the box (solver tolerances may leave it a
    hair outside).  Returns what :func:`run_levels` returns and whether ``dq`` is
    finite (only checked when no level needs a QP; True otherwise)."""
    if pack:
        if A.shape[0]:
            pack_objective(J, target, weight, A, r, active_row, np.int64(0))  # type: ignore[arg-type]
        for i in range(C.shape[0]):
            d[i] = d_rows[i]
            for j in range(C.shape[1]):
                C[i, j] = C_rows[i, j]
    n = dq.shape[0]
    for j in range(n):
        dq[j] = clip(0.0, lower[j], upper[j])
        for k in range(n):
            N[j, k] = 0.0
        N[j, j] = 1.0
    # np.int64, np.bool_: a constant argument would be typed as a literal and compile
    # a second run_levels (and weighted_rows) beside the one the solver calls (~2 s).
    stop, identity = run_levels(
        np.int64(0), A, r, active_row, obj_off, C, d, in_off, u,  # type: ignore[arg-type]
        damping, lower, upper, dq, N, np.bool_(True), skip_trivial,  # type: ignore[arg-type]
        unconstrained_first, keep_tol, feas_tol, pivot_tol, inactive, status, scaled)
    finite = True
    if stop >= obj_off.shape[0] - 1:
        for j in range(n):
            v = clip(dq[j], lower[j], upper[j])
            dq[j] = v
            if not math.isfinite(v):
                finite = False
    return stop, identity, finite


@njit(cache=True)
def qp_levels(p: int, solved: bool, z_solved: np.ndarray, AN_solved: np.ndarray,
              use_daqp: bool, A: np.ndarray, r: np.ndarray, active_row: np.ndarray,
              obj_off: np.ndarray, C: np.ndarray, d: np.ndarray, in_off: np.ndarray,
              u: np.ndarray, damping: np.ndarray, slack_weight: np.ndarray,
              lower: np.ndarray, upper: np.ndarray, dq: np.ndarray, N: np.ndarray,
              identity: bool, skip_trivial: bool, unconstrained_first: bool,
              keep_tol: float, feas_tol: float, pivot_tol: float, accept_tol: float,
              inactive: float, hard_levels: int, status: np.ndarray, scaled: np.ndarray,
              iterations: np.ndarray, alpha: np.ndarray, lo_d: np.ndarray,
              up_d: np.ndarray, x: np.ndarray, lam: np.ndarray, sense: np.ndarray,
              problem: np.ndarray, result: np.ndarray, settings_buf: np.ndarray,
              daqp_feas_tol: float) -> tuple[int, bool, int, int]:
    """The cascade from level ``p`` (which needs an iterative QP) to its end, in one
    call: the cascade's loop, which :meth:`app.hqp.solver.HierarchicalQP.solve` calls
    again after each level it had to solve itself.

    Each level that needs a QP: its QP (:func:`app.hqp.qp_solvers.level_qp`) and, with
    ``use_daqp``, DAQP through its C entry point with its answer checked
    (:func:`app.hqp.qp_solvers.daqp_attempt`; ``status[p] = STATUS_DAQP`` and DAQP's
    iterations in ``iterations[p]``); the step taken or scaled by :func:`finish_level`
    (its fraction in ``alpha[p]``); then the levels after it by :func:`run_levels` up
    to the next one that needs a QP.  With ``solved``, level ``p``'s answer ``z_solved``
    (and its ``A N``) is given: the caller solved it (the fallback chain) and only its
    step is taken here.

    Bounded without a clock: at most one DAQP call (:data:`~app.hqp.qp_solvers.DAQP_ITER_LIMIT`
    iterations) per level.  Returns ``(stop, identity, outcome, code)``: ``outcome``
    ``RUN_DONE`` (``stop`` is the number of levels), ``RUN_HAND_BACK`` (level
    ``stop`` is left as it was for the caller to solve: not finite, DAQP refused it or
    was wrong, or ``use_daqp`` is off) or ``RUN_REFUSED`` (level ``stop``'s answer
    refused, ``code`` from :func:`finish_level`; nothing of it was taken).  The first
    ``hard_levels`` levels' task rows may not be moved by a lower level's step.
    """
    n_levels = obj_off.shape[0] - 1
    n = dq.shape[0]
    while True:
        if solved:
            z = z_solved
            AN = AN_solved
            solved = False
        else:
            if not use_daqp:
                return p, identity, RUN_HAND_BACK, 0
            a0, a1 = obj_off[p], obj_off[p + 1]
            i0, i1 = in_off[p], in_off[p + 1]
            H, g, Cq, lo, up, AN = level_qp(A, r, a0, a1, active_row, N, identity, dq, lower,
                                            upper, C, d, u, i0, i1, damping[p],
                                            slack_weight[p], feas_tol, inactive)
            if not qp_is_finite(H, g, Cq, lo, up):
                return p, identity, RUN_HAND_BACK, 0
            n_var, m = H.shape[0], Cq.shape[0]
            verdict, its = daqp_attempt(H, g, Cq, lo, up, lo_d[:m], up_d[:m], x[:n_var],
                                        lam[:m], sense[:m], problem, result, settings_buf,
                                        daqp_feas_tol)
            if verdict != ATTEMPT_SOLVED:
                return p, identity, RUN_HAND_BACK, 0
            z = x[:n].copy()
            status[p] = STATUS_DAQP
            iterations[p] = its
        a_hard = obj_off[min(p, hard_levels)]
        code, a, projected = finish_level(p, z, N, AN, dq, lower, upper, C, d, u, in_off, A,
                                          obj_off, active_row, a_hard, accept_tol, keep_tol,
                                          pivot_tol, inactive, p < n_levels - 1)
        alpha[p] = a
        if code != STEP_OK:
            return p, identity, RUN_REFUSED, code
        identity = identity and not projected
        if p + 1 >= n_levels:
            return n_levels, identity, RUN_DONE, 0
        p, identity = run_levels(p + 1, A, r, active_row, obj_off, C, d, in_off, u, damping,
                                 lower, upper, dq, N, identity, skip_trivial,
                                 unconstrained_first, keep_tol, feas_tol, pivot_tol, inactive,
                                 status, scaled)
        if p >= n_levels:
            return n_levels, identity, RUN_DONE, 0


def warm_up(n: int) -> None:
    """Compile (or load from the cache) the kernels the Python side calls directly,
    with the argument types it uses, so no compilation ever happens mid-control (the
    kernels only they call are compiled inside them: :func:`run_levels`,
    :func:`finish_level` and the rest; :func:`start_cascade` by the controller's
    throw-away cycle)."""
    N = np.eye(n)
    on = np.ones(2, np.bool_)
    level_qp(np.ones((2, n)), np.ones(2), 0, 2, on, N, False, np.zeros(n), -np.ones(n),
             np.ones(n), np.ones((2, n)), np.zeros(2), np.zeros(2), 1, 2, 1e-6, 1.0, 1e-8, 1e20)
    Hq = np.eye(n)
    qp_is_finite(Hq, np.zeros(n), np.ones((2, n)), -np.ones(2), np.ones(2))
    # The fallback solver: a box in one coordinate, so the working set is used too.
    H = np.eye(n)
    A = np.zeros((2, n))
    A[0, 0], A[1, 0] = 1.0, -1.0
    primal_active_set(H, -np.ones(n), A, np.full(2, 0.5), np.zeros(n), 20)
    # DAQP through its C entry point, as the fallback chain calls it.
    daqp_solve(H, -np.ones(n), A, np.full(2, -0.5), np.full(2, 0.5), DaqpCalls(n, 2))
    # The compiled QP levels, as HierarchicalQP.solve calls them: one level whose row
    # dq = 0 violates (a QP), DAQP solves it.
    calls = DaqpCalls(n + 1, n + 1)
    w = calls.work
    one = np.array([0, 1], dtype=np.int64)
    qp_levels(0, False, np.zeros(n), np.zeros((1, n)), True, np.zeros((1, n)), np.zeros(1),
              np.zeros(1, dtype=np.bool_), one,
              np.ones((1, n)), np.full(1, -0.1), one, np.full(1, 1e20), np.full(1, 1e-6),
              np.ones(1), -np.ones(n), np.ones(n), np.zeros(n), np.eye(n), True, True, True,
              1e-7, 1e-8, 1e-10, 1e-4, 1e20, 1, np.zeros(1, dtype=np.int64),
              np.zeros(1, dtype=np.bool_), np.zeros(1, dtype=np.int64), np.ones(1),
              calls.lower, calls.upper, w.x, w.lam, w.sense, w.problem, w.result,
              calls.settings(-1e-6), 1e-6)
