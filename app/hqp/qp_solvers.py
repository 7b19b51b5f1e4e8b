"""The QP of one level and its solvers, as the cascade calls them: the level's matrices
(compiled), DAQP with its answer checked, and the primal active-set method from the
level's known feasible point (the fallback
chain that uses them is :meth:`app.hqp.level_chain.LevelQpChain.solve`)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.hqp import active_set, daqp_c, dense
from app.hqp.dense import INACTIVE_HALF, normal_equations, weighted_rows
from app.tasks.base import INACTIVE_BOUND

INF_HALF = 0.5 * INACTIVE_BOUND


DAQP_ITER_LIMIT = 1000
"""DAQP's iteration cap (its default, 10000, is a 10x longer worst case)."""


DAQP_FEAS_TOL = 1e-6
"""Largest constraint violation of a DAQP answer taken as a success, scaled by
``1 + |x|`` [rad/s or the rows' units]: far above its primal tolerance (1e-9),
far below a wrong answer (:func:`daqp_solve`)."""


ACTIVE_SET_ITER = 200
"""Iteration cap of the primal active-set fallback (one null-space solve each)."""


def feasible_point(up: np.ndarray, n: int, m: int) -> np.ndarray:
    """The level's known feasible point ``x0 = [z = 0, w = max(0, C_own dq - d_own)]``:
    it keeps the higher levels' solution (own rows ``n:n+m`` read
    ``C_own N z - w <= up``, so ``w >= -up`` at ``z = 0``)."""
    x0 = np.zeros(n + m)
    if m:
        x0[n:n + m] = np.maximum(0.0, -np.minimum(up[n:n + m], INF_HALF))
    return x0


def primal_active_set(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                       up: np.ndarray, x0: np.ndarray, max_iter: int = ACTIVE_SET_ITER
                       ) -> tuple[np.ndarray, bool, int]:
    """``min 1/2 x'Hx + g'x s.t. lo <= Cx <= up`` by a primal active-set method from
    the feasible point ``x0`` (Nocedal and Wright, Algorithm 16.3).

    Dual methods (DAQP) and proxsuite have to find feasibility themselves and have
    called such levels infeasible (two upper bounds of 1e-8 on nearly opposite
    rows, with flat directions of the objective where only the damping acts).  A
    primal method starts from a point known to be feasible and every iterate stays
    feasible, so it cannot report infeasibility; the objective decreases at every
    step.  Compiled: :func:`app.hqp.active_set.primal_active_set`.

    Returns:
        ``(x, converged, iterations)``; ``x`` is feasible and no worse than ``x0``
        even when the iteration cap is hit.
    """
    fin_up, fin_lo = up < INF_HALF, lo > -INF_HALF
    A = np.ascontiguousarray(np.vstack([C[fin_up], -C[fin_lo]]))  # one-sided: A x <= b
    b = np.concatenate([up[fin_up], -lo[fin_lo]])
    try:
        return active_set.primal_active_set(np.ascontiguousarray(H), np.ascontiguousarray(g),
                                            A, b, x0, max_iter)
    except np.linalg.LinAlgError:  # a singular reduced Hessian (absurd weights)
        return x0, False, 0


def daqp_status(prefix: str, solved: str, x: np.ndarray | None, ok: bool) -> str:
    """A DAQP attempt's status: ``solved``, ``<prefix>_WRONG`` (it claimed success with
    an infeasible point, see :func:`daqp_solve`) or ``<prefix>_REFUSED``."""
    if ok:
        return solved
    return f"{prefix}_WRONG" if x is not None else f"{prefix}_REFUSED"


class DaqpCalls:
    """What a cascade's DAQP attempts need: the C call's arrays for its largest level
    (``n_var`` variables, ``n_in`` rows) and the settings buffers of the plain and the
    proximal attempt (:mod:`app.hqp.daqp_c`)."""

    def __init__(self, n_var: int, n_in: int) -> None:
        daqp_c.check_layout_once()
        self.work = daqp_c.Workspace(n_var, n_in)
        self.lower = np.zeros(max(n_in, 1))
        self.upper = np.zeros(max(n_in, 1))
        self._settings: dict[float, np.ndarray] = {}

    def fit(self, n_var: int, n_in: int) -> None:
        """Grow the arrays to hold a problem of this size (a level larger than the
        cascade's, e.g. a caller's own QP)."""
        w = self.work
        if w.x.shape[0] < n_var or w.lam.shape[0] < n_in:
            self.work = daqp_c.Workspace(max(n_var, w.x.shape[0]), max(n_in, w.lam.shape[0]))
            self.lower = np.zeros(self.work.lam.shape[0])
            self.upper = np.zeros(self.work.lam.shape[0])

    def settings(self, eps_prox: float) -> np.ndarray:
        """The settings buffer of an attempt with this ``eps_prox`` (made once)."""
        buf = self._settings.get(eps_prox)
        if buf is None:
            buf = self._settings[eps_prox] = daqp_c.settings(DAQP_PRIMAL_TOL, DAQP_ITER_LIMIT,
                                                             eps_prox)
        return buf


DAQP_PRIMAL_TOL = 1e-9
"""DAQP's primal tolerance (its default, 1e-6, is far above the cascade's 1e-8 margins)."""
DAQP_AUTO_PROX = -1e-6
"""``eps_prox`` that leaves the choice of proximal iterations to DAQP (its default)."""


def daqp_solve(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                up: np.ndarray, calls: DaqpCalls, eps_prox: float = DAQP_AUTO_PROX
                ) -> tuple[np.ndarray | None, bool, int]:
    """Solve ``min 1/2 x'Hx + g'x s.t. lo <= Cx <= up`` with DAQP;
    ``(x, success, iterations)``; ``x`` is ``None`` when DAQP refused.

    ``eps_prox > 0`` runs DAQP's proximal-point iterations (they converge to the
    same minimiser); the default is DAQP's own automatic choice.  Iterations are
    capped at :data:`DAQP_ITER_LIMIT`.  DAQP is called through its C entry point
    (:func:`daqp_attempt`), on ``calls``' arrays.

    DAQP's answer is checked, not trusted: with the automatic choice it has
    reported success on an ill-conditioned level (Hessian condition 4e6, the
    joint box on a rank-8 projector) with a point 2.6 rad/s outside the box and
    an objective of 31 where the minimum is -1.28 (found in a soak of the
    teleop scene; the proximal run and the active-set method solve it).  A
    point that misses a constraint by more than :data:`DAQP_FEAS_TOL` (scaled
    by ``1 + |x|``) is not a success (``x`` is returned, ``success`` False).
    """
    n, m = H.shape[0], C.shape[0]
    calls.fit(n, m)
    w = calls.work
    # The C call reads the arrays' memory as C-ordered float64 (no copy when they are).
    H, g, C = (np.ascontiguousarray(a, dtype=np.float64) for a in (H, g, C))
    code, iterations = daqp_attempt(H, g, C, lo, up, calls.lower[:m], calls.upper[:m],
                                    w.x[:n], w.lam[:m], w.sense[:m], w.problem, w.result,
                                    calls.settings(eps_prox), DAQP_FEAS_TOL)
    if code == ATTEMPT_REFUSED:
        return None, False, iterations
    return w.x[:n].copy(), code == ATTEMPT_SOLVED, iterations


ATTEMPT_REFUSED = 0
"""DAQP gave no answer (exit flag < 1) or a non-finite one."""
ATTEMPT_SOLVED = 1
ATTEMPT_WRONG = 2
"""DAQP claimed success with a point that misses a constraint (:func:`daqp_solve`)."""


@njit(cache=True)
def daqp_attempt(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                 up: np.ndarray, lo_d: np.ndarray, up_d: np.ndarray, x: np.ndarray,
                 lam: np.ndarray, sense: np.ndarray, problem: np.ndarray,
                 result: np.ndarray, settings_buf: np.ndarray, feas_tol: float
                 ) -> tuple[int, int]:
    """One DAQP attempt and its check (:func:`daqp_solve`): ``(code, iterations)``,
    ``code`` one of ``ATTEMPT_*``; the answer in ``x``.  ``lo_d``, ``up_d``: scratch for
    the bounds in DAQP's terms (inactive ones at its infinity, 1e30)."""
    dense.solver_bounds_into(lo, up, 1e30, lo_d, up_d)
    exitflag, iterations = daqp_c.quadprog(H, g, C, up_d, lo_d, x, lam, sense, problem,
                                           result, settings_buf)
    return judge_answer(exitflag, C, lo, up, x, feas_tol), iterations


@njit(cache=True)
def judge_answer(exitflag: int, C: np.ndarray, lo: np.ndarray, up: np.ndarray,
                 x: np.ndarray, feas_tol: float) -> int:
    """What a DAQP answer ``x`` with this exit flag is worth (``ATTEMPT_*``): refused
    below exit flag 1 or when not finite, wrong when it misses a row of
    ``lo <= C x <= up`` by more than ``feas_tol * (1 + |x|)``."""
    if exitflag < 1:
        return ATTEMPT_REFUSED
    big = dense.max_abs(x)
    if not math.isfinite(big):
        return ATTEMPT_REFUSED
    if dense.row_violation(C, lo, up, x) <= feas_tol * (1.0 + big):
        return ATTEMPT_SOLVED
    return ATTEMPT_WRONG


@njit(cache=True)
def level_qp(A: np.ndarray, r: np.ndarray, a0: int, a1: int, active: np.ndarray,
             N: np.ndarray, identity: bool,
             dq: np.ndarray, lower: np.ndarray, upper: np.ndarray, C_all: np.ndarray,
             d_all: np.ndarray, u_all: np.ndarray, i0: int, i1: int, damping: float,
             slack_weight: float, feas_tol: float, inactive: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Level ``p``'s QP over ``x = [z, w]`` (see :mod:`app.hqp.solver`) as dense arrays.

    ``min 1/2 x'Hx + g'x s.t. lo <= C x <= up`` with rows: the joint box on
    ``N z`` (relaxed by ``feas_tol`` around ``z = 0``), the level's own rows
    ``C_p N z - w <= d_p - C_p dq`` and the higher levels' kept rows
    ``C_k N z <= max(u_k - C_k dq, feas_tol)``.  Infinite bounds are ``+-inactive``.

    Returns:
        ``(H, g, C, lo, up, AN)``.
    """
    n = dq.shape[0]
    m = i1 - i0
    mo = a1 - a0
    n_var = n + m
    n_in = n + m + i0
    AN = np.empty((mo, n))
    weighted_rows(A, N, identity, a0, a1, active, AN)
    H = np.zeros((n_var, n_var))
    g = np.zeros(n_var)
    rhs = np.empty(n)
    normal_equations(A, r, a0, a1, active, AN, dq, damping, H[:n, :n], rhs)
    for j in range(n):
        g[j] = -rhs[j]
    for j in range(n, n_var):
        H[j, j] = slack_weight
    C = np.zeros((n_in, n_var))
    lo = np.full(n_in, -inactive)
    up = np.full(n_in, inactive)
    for i in range(n):
        for j in range(n):
            C[i, j] = N[i, j]
        lo[i] = min(lower[i] - dq[i], -feas_tol)
        up[i] = max(upper[i] - dq[i], feas_tol)
    for q in range(m + i0):
        src = i0 + q if q < m else q - m  # own rows first, then the kept rows
        row = n + q
        cdq = 0.0
        for k in range(n):
            cdq += C_all[src, k] * dq[k]
        # C_src N as weighted_rows forms A N: a copy under the identity (+ 0.0 turns a
        # -0.0 into the product's +0.0), else the row's nonzero entries' multiples of
        # N's rows summed in the dot product's order (an exact zero adds nothing: the
        # other arms' columns of a one-arm row).  The same numbers, ~n^2 fewer products
        # a row where the arms are apart (~40 rows of a drag's QP levels).
        if identity:
            for j in range(n):
                C[row, j] = C_all[src, j] + 0.0
        else:
            for k in range(n):
                c = C_all[src, k]
                if c != 0.0:
                    for j in range(n):
                        C[row, j] += c * N[k, j]
        if q < m:
            C[row, n + q] = -1.0
            up[row] = d_all[src] - cdq if d_all[src] < INACTIVE_HALF else inactive
        else:
            up[row] = max(u_all[src] - cdq, feas_tol) if u_all[src] < INACTIVE_HALF else inactive
    return H, g, C, lo, up, AN
