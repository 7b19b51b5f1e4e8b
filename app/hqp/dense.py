"""Small dense building blocks of the cascade, compiled (numba): a Cholesky solve, the
rows' packing, feasibility and step checks, the largest feasible step fraction.

They work on the cascade's stacked layout (:mod:`app.hqp.kernels`): objective rows
``A``, ``r``; inequality rows ``C x <= d`` with the kept bounds ``u`` of the levels
already solved; the joint-velocity box ``lower <= x <= upper``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

INACTIVE_HALF = 0.5e20
"""Bounds at or beyond this are infinite (half of ``INACTIVE_BOUND``)."""


@njit(cache=True)
def cholesky_solve(G: np.ndarray, rhs: np.ndarray, out: np.ndarray) -> bool:
    """Solve ``G x = rhs`` for symmetric positive definite ``G`` (overwritten by its factor).

    Returns False (``out`` undefined) if a pivot is not positive or not finite.

    The factor's exact zeros are skipped (``nz``: the columns ``k < j`` where row ``j``
    of the factor is not zero): the arms' blocks of ``G`` are uncoupled unless a
    tool-tool pair couples them, and their factor's coupling block is then exactly
    zero.  Every sum runs over the same terms in the same order as without the skip,
    less terms that are exactly zero, so the result is the same to the last bit.
    """
    n = G.shape[0]
    nz = np.empty(n, np.int64)
    for j in range(n):
        m = 0
        s = G[j, j]
        for k in range(j):
            g = G[j, k]
            if g != 0.0:
                s -= g * g
                nz[m] = k
                m += 1
        if not s > 0.0 or not math.isfinite(s):
            return False
        ljj = math.sqrt(s)
        G[j, j] = ljj
        for i in range(j + 1, n):
            t = G[i, j]
            for a in range(m):
                k = nz[a]
                t -= G[i, k] * G[j, k]
            G[i, j] = t / ljj
    for i in range(n):  # L y = rhs
        t = rhs[i]
        for k in range(i):
            t -= G[i, k] * out[k]
        out[i] = t / G[i, i]
    for i in range(n - 1, -1, -1):  # L^T x = y
        t = out[i]
        for k in range(i + 1, n):
            t -= G[k, i] * out[k]
        out[i] = t / G[i, i]
    return True


@njit(cache=True)
def pack_objective(J: np.ndarray, target: np.ndarray, weight: np.ndarray, A: np.ndarray,
                   r: np.ndarray, active: np.ndarray, r0: int) -> None:
    """Rows ``r0:`` of the stacked layout: ``A = sqrt(w) J``, ``r = sqrt(w) b``,
    ``active = w > 0`` (negative weights count as zero)."""
    for i in range(J.shape[0]):
        w = weight[i]
        sw = math.sqrt(w) if w > 0.0 else 0.0
        active[r0 + i] = sw > 0.0
        r[r0 + i] = sw * target[i]
        for j in range(J.shape[1]):
            A[r0 + i, j] = sw * J[i, j]


@njit(cache=True)
def _max_excess(C: np.ndarray, bound: np.ndarray, x: np.ndarray, r0: int | np.int64,
                r1: int) -> float:
    """``max_i (C_i x - bound_i)`` over rows ``r0:r1`` whose bound is finite (at or
    beyond ``INACTIVE_HALF`` a row binds nothing and is skipped; NaN propagates as
    +inf)."""
    worst = -np.inf
    n = x.shape[0]
    for i in range(r0, r1):
        if bound[i] >= INACTIVE_HALF:
            continue
        s = -bound[i]
        for j in range(n):
            s += C[i, j] * x[j]
        if not s <= worst:  # also catches NaN
            worst = s if s == s else np.inf
    return worst


@njit(cache=True)
def feasible(x: np.ndarray, lower: np.ndarray, upper: np.ndarray, C: np.ndarray,
             d: np.ndarray, u: np.ndarray, own0: int, own1: int, tol: float) -> bool:
    """Does ``x`` satisfy the box, own rows ``own0:own1`` (``<= d``, zero slack) and
    the kept rows ``0:own0`` (``<= u``), each to ``tol``?  NaN is infeasible."""
    for j in range(x.shape[0]):
        if not (x[j] - upper[j] <= tol and lower[j] - x[j] <= tol):
            return False
    if own1 > own0 and not _max_excess(C, d, x, own0, own1) <= tol:
        return False
    return not (own0 > 0 and not _max_excess(C, u, x, np.int64(0), own0) <= tol)


@njit(cache=True)
def max_abs(x: np.ndarray) -> float:
    """``max |x_i|`` (0 for an empty ``x``); ``inf`` if an entry is not finite."""
    big = 0.0
    for v in x:
        a = abs(v)
        if not a < np.inf:  # NaN or inf
            return np.inf
        if a > big:
            big = a
    return big


STEP_OK = 0


STEP_LEAVES_BOX = 1


STEP_BREAKS_KEPT_ROW = 2


STEP_MOVES_HARD_TASK = 3


@njit(cache=True)
def check_step(dq: np.ndarray, step: np.ndarray, lower: np.ndarray, upper: np.ndarray,
               C: np.ndarray, u: np.ndarray, i0: int, A: np.ndarray, a_hard: int,
               accept_tol: float) -> int:
    """Why a level's ``step`` must not be added to ``dq`` (``STEP_OK`` if it may): the
    new joint velocity leaves the box, breaks a kept row ``0:i0`` (``C x <= u``), or
    changes a hard task row ``0:a_hard`` of ``A``, by more than ``accept_tol`` scaled
    by ``1 + max|step|``.  NaN counts as leaving the box."""
    n = dq.shape[0]
    tol = accept_tol * (1.0 + max_abs(step))
    new = dq + step
    for j in range(n):
        if not (new[j] >= lower[j] - tol and new[j] <= upper[j] + tol):
            return STEP_LEAVES_BOX
    if i0 > 0 and _max_excess(C, u, new, np.int64(0), i0) > tol:
        return STEP_BREAKS_KEPT_ROW
    for i in range(a_hard):
        s = 0.0
        for j in range(n):
            s += A[i, j] * step[j]
        if abs(s) > tol:
            return STEP_MOVES_HARD_TASK
    return STEP_OK


@njit(cache=True)
def qp_is_finite(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                 up: np.ndarray) -> bool:
    """``H``, ``g`` and ``C`` finite and no bound NaN (bounds may be infinite)."""
    for v in H.ravel():
        if not math.isfinite(v):
            return False
    for v in g:
        if not math.isfinite(v):
            return False
    for v in C.ravel():
        if not math.isfinite(v):
            return False
    return not (np.isnan(lo).any() or np.isnan(up).any())


@njit(cache=True)
def row_violation(C: np.ndarray, lo: np.ndarray, up: np.ndarray, x: np.ndarray) -> float:
    """Largest violation of ``lo <= C x <= up`` (bounds at or beyond
    :data:`INACTIVE_HALF` are infinite); ``inf`` for a NaN row."""
    worst = 0.0
    n = x.shape[0]
    for i in range(C.shape[0]):
        s = 0.0
        for j in range(n):
            s += C[i, j] * x[j]
        if s != s:
            return np.inf
        if up[i] < INACTIVE_HALF and s - up[i] > worst:
            worst = s - up[i]
        if lo[i] > -INACTIVE_HALF and lo[i] - s > worst:
            worst = lo[i] - s
    return worst


@njit(cache=True)
def solver_bounds_into(lo: np.ndarray, up: np.ndarray, infinite: float, lo_s: np.ndarray,
                       up_s: np.ndarray) -> None:
    """``lo`` and ``up`` into ``lo_s``, ``up_s`` with the bounds beyond
    :data:`INACTIVE_HALF` set to ``-infinite`` / ``+infinite`` (a QP solver's own
    infinity)."""
    for i in range(lo.shape[0]):
        lo_s[i] = -infinite if lo[i] < -INACTIVE_HALF else lo[i]
        up_s[i] = infinite if up[i] > INACTIVE_HALF else up[i]


@njit(cache=True)
def box_fraction(dq: np.ndarray, step: np.ndarray, lower: np.ndarray, upper: np.ndarray
                  ) -> float:
    """Largest ``alpha`` in [0, 1] with ``lower <= dq + alpha step <= upper`` (``dq`` in
    the box up to round-off, which gives 0); 0 if it is not finite."""
    alpha = 1.0
    for j in range(dq.shape[0]):
        if step[j] > 0.0:
            alpha = min(alpha, max(upper[j] - dq[j], 0.0) / step[j])
        elif step[j] < 0.0:
            alpha = min(alpha, min(lower[j] - dq[j], 0.0) / step[j])
    return alpha if np.isfinite(alpha) and alpha > 0.0 else 0.0


@njit(cache=True)
def step_fraction(dq: np.ndarray, x: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                   C: np.ndarray, u: np.ndarray, i0: int) -> float:
    """Largest ``alpha`` in [0, 1] with ``dq + alpha (x - dq)`` in the box and on the
    kept rows ``0:i0`` (``C v <= u``); ``dq`` itself satisfies both (up to round-off,
    which gives 0)."""
    n = dq.shape[0]
    step = x - dq
    alpha = box_fraction(dq, step, lower, upper)
    for i in range(i0):
        if u[i] >= INACTIVE_HALF:
            continue
        cs = 0.0
        cd = 0.0
        for j in range(n):
            cs += C[i, j] * step[j]
            cd += C[i, j] * dq[j]
        if cs > 0.0:
            alpha = min(alpha, max(u[i] - cd, 0.0) / cs)
    return alpha if alpha > 0.0 else 0.0


@njit(cache=True)
def clip(x: float, lo: float, up: float) -> float:
    """``numpy.clip`` of one value: NaN if any of the three is NaN."""
    if x != x or lo != lo or up != up:
        return math.nan
    return min(max(x, lo), up)


@njit(cache=True)
def weighted_rows(A: np.ndarray, N: np.ndarray, identity: bool, r0: int, r1: int,
                  active: np.ndarray, AN: np.ndarray) -> None:
    """``AN[:r1-r0] = A[r0:r1] @ N`` (or a copy when ``N`` is the identity); rows that
    are not ``active`` (weight 0: their ``A`` row is zero) are written as zeros without
    the product (a far pair's rows cost nothing but the write).  A row's exact zeros
    (the other arms' columns of a one-arm task) add nothing to its products and are
    skipped; each entry sums the same nonzero terms in the same order."""
    n = N.shape[0]
    for i in range(r0, r1):
        for j in range(n):
            AN[i - r0, j] = 0.0
        if not active[i]:
            continue
        if identity:
            for j in range(n):
                AN[i - r0, j] = A[i, j]
            continue
        for k in range(n):
            a = A[i, k]
            if a != 0.0:
                for j in range(n):
                    AN[i - r0, j] += a * N[k, j]


@njit(cache=True)
def gram_upper(X: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """The upper triangle of ``sum_i X[i]^T X[i]`` over ``rows`` into ``out`` (n x n, the
    lower triangle left alone), summed row by row: each entry gets the same terms in
    the same order as a dot product of two columns, less the products with a row's
    exact zeros (the other arms' columns of a one-arm row), which are skipped."""
    n = out.shape[0]
    for j in range(n):
        for k in range(j, n):
            out[j, k] = 0.0
    for i in rows:
        for j in range(n):
            v = X[i, j]
            if v != 0.0:
                for k in range(j, n):
                    out[j, k] += v * X[i, k]


@njit(cache=True)
def normal_equations(A: np.ndarray, r: np.ndarray, a0: int, a1: int, active: np.ndarray,
                     AN: np.ndarray, dq: np.ndarray, damping: float, G: np.ndarray,
                     rhs: np.ndarray) -> None:
    """A level's normal equations in ``z``: ``G = AN^T AN + K_d I`` and
    ``rhs = AN^T (r - A dq)`` (the residual of its rows ``a0:a1`` at the current ``dq``),
    written into ``G`` (n x n, may be a view) and ``rhs`` (n,).  Rows that are not
    ``active`` (weight 0, zero rows of ``A`` and ``AN``) add nothing and are skipped."""
    n = dq.shape[0]
    m = a1 - a0
    rows = np.empty(m, np.int64)
    k_active = 0
    for i in range(m):
        if active[a0 + i]:
            rows[k_active] = i
            k_active += 1
    for j in range(n):
        rhs[j] = 0.0
    for i in rows[:k_active]:
        s = r[a0 + i]
        for k in range(n):
            s -= A[a0 + i, k] * dq[k]
        for j in range(n):
            rhs[j] += AN[i, j] * s
    gram_upper(AN, rows[:k_active], G)
    for j in range(n):
        for k in range(j + 1, n):
            G[k, j] = G[j, k]
        G[j, j] += damping
