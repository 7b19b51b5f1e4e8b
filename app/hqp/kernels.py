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
* :func:`project_out` removes a level's row space from the null-space projector.

The Python side (:class:`~app.hqp.solver.HierarchicalQP`) calls the level QP
solver (DAQP by default, then :func:`primal_active_set`) for a level :func:`run_levels`
stopped at, then continues with these kernels, so the
cascade has one implementation whichever path a level takes.

Layout: all levels' weighted objective rows are stacked in ``A`` (row ``i`` is
``sqrt(w_i) J_i``, target ``r_i = sqrt(w_i) b_i``); level ``p`` owns rows
``obj_off[p]:obj_off[p + 1]``.  Inequality rows ``C x <= d`` are stacked the same
way with ``in_off``; ``u`` holds the kept bounds of levels already solved.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

INACTIVE_HALF = 0.5e20
"""Bounds at or beyond this are infinite (half of ``INACTIVE_BOUND``)."""

STATUS_SKIPPED = 0
STATUS_UNCONSTRAINED = 1
STATUS_NEEDS_QP = 2
STATUS_SCALED = 3
"""The unconstrained minimiser left the box; its largest feasible fraction was taken
(a level with ``scaled`` set, see :func:`run_levels`)."""


@njit(cache=True)
def cholesky_solve(G: np.ndarray, rhs: np.ndarray, out: np.ndarray) -> bool:
    """Solve ``G x = rhs`` for symmetric positive definite ``G`` (overwritten by its factor).

    Returns False (``out`` undefined) if a pivot is not positive or not finite.
    """
    n = G.shape[0]
    for j in range(n):
        s = G[j, j]
        for k in range(j):
            s -= G[j, k] * G[j, k]
        if not s > 0.0 or not math.isfinite(s):
            return False
        ljj = math.sqrt(s)
        G[j, j] = ljj
        for i in range(j + 1, n):
            t = G[i, j]
            for k in range(j):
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
def _max_excess(C: np.ndarray, bound: np.ndarray, x: np.ndarray, r0: int, r1: int) -> float:
    """``max_i (C_i x - bound_i)`` over rows ``r0:r1`` (NaN propagates as +inf)."""
    worst = -np.inf
    n = x.shape[0]
    for i in range(r0, r1):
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
    return not (own0 > 0 and not _max_excess(C, u, x, 0, own0) <= tol)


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
    if i0 > 0 and _max_excess(C, u, new, 0, i0) > tol:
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
def solver_bounds(lo: np.ndarray, up: np.ndarray, infinite: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """``lo`` and ``up`` with the bounds beyond :data:`INACTIVE_HALF` set to
    ``-infinite`` / ``+infinite`` (a QP solver's own infinity)."""
    lo_s = lo.copy()
    up_s = up.copy()
    for i in range(lo.shape[0]):
        if lo[i] < -INACTIVE_HALF:
            lo_s[i] = -infinite
        if up[i] > INACTIVE_HALF:
            up_s[i] = infinite
    return lo_s, up_s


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
def project_out(N: np.ndarray, AN: np.ndarray, A_ref: np.ndarray, rows: np.ndarray,
                pivot_tol: float) -> int:
    """``N <- N - X^T X`` with ``X`` an orthonormal basis of the span of ``AN[rows]``.

    Pivoted Gram-Schmidt (the row-space form of a pivoted Cholesky of the Gram
    matrix ``AN AN^T``, LAPACK ``dpstrf``): at each step the remaining row with the
    largest residual, relative to its own norm before any projection (``A_ref``,
    the level's rows before ``N`` was applied; ``AN`` itself on the first level),
    is normalised and projected out of the others (twice, for orthogonality to
    round-off).  A row whose squared residual is at most ``pivot_tol`` times its
    own squared norm counts as dependent (already in the span taken, by this or
    a higher level): letting it through would amplify round-off until ``N`` is no
    longer a projector.

    The test is per row, so a row's weight (its scale) never decides whether it
    is independent.  With a test against the level's largest row, a collision row
    of weight 4e-5 beside tracking rows of weight 0.1 counted as dependent and a
    lower level moved along it (a level-3 residual changed by 2.5e-6).
    Returns the rank.
    """
    m = rows.shape[0]
    n = AN.shape[1]
    if m == 0:
        return 0
    R = np.empty((m, n))
    norms = np.empty(m)
    tol = np.empty(m)
    for a in range(m):
        s = 0.0
        ref = 0.0
        for j in range(n):
            v = AN[rows[a], j]
            R[a, j] = v
            s += v * v
            w = A_ref[rows[a], j]
            ref += w * w
        norms[a] = s
        tol[a] = pivot_tol * ref
    X = np.empty((min(m, n), n))
    used = np.zeros(m, np.bool_)
    rank = 0
    while rank < min(m, n):
        best, best_ratio = -1, 1.0
        for a in range(m):
            if not used[a] and norms[a] > tol[a] and norms[a] > best_ratio * tol[a]:
                best, best_ratio = a, norms[a] / tol[a]
        if best < 0:
            break
        used[best] = True
        # Re-orthogonalise the pivot against the basis so far, then normalise.
        for _ in range(2):
            for b in range(rank):
                c = 0.0
                for j in range(n):
                    c += X[b, j] * R[best, j]
                for j in range(n):
                    R[best, j] -= c * X[b, j]
        s = 0.0
        for j in range(n):
            s += R[best, j] * R[best, j]
        if not s > tol[best]:
            continue
        inv = 1.0 / math.sqrt(s)
        for j in range(n):
            X[rank, j] = R[best, j] * inv
        # Remove the new direction from the remaining rows; update their norms.
        for a in range(m):
            if used[a]:
                continue
            c = 0.0
            for j in range(n):
                c += X[rank, j] * R[a, j]
            s = 0.0
            for j in range(n):
                R[a, j] -= c * X[rank, j]
                s += R[a, j] * R[a, j]
            norms[a] = s
        rank += 1
    for i in range(n):
        for k in range(i, n):
            s = 0.0
            for b in range(rank):
                s += X[b, i] * X[b, k]
            N[i, k] -= s
            if k != i:
                N[k, i] -= s
    return rank


@njit(cache=True)
def _weighted_rows(A: np.ndarray, N: np.ndarray, identity: bool, r0: int, r1: int,
                   AN: np.ndarray) -> None:
    """``AN[:r1-r0] = A[r0:r1] @ N`` (or a copy when ``N`` is the identity)."""
    n = N.shape[0]
    for i in range(r0, r1):
        if identity:
            for j in range(n):
                AN[i - r0, j] = A[i, j]
        else:
            for j in range(n):
                s = 0.0
                for k in range(n):
                    s += A[i, k] * N[k, j]
                AN[i - r0, j] = s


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
def _step_fraction(dq: np.ndarray, x: np.ndarray, lower: np.ndarray, upper: np.ndarray,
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
    minimiser is not feasible, its largest fraction that is (:func:`_step_fraction`;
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
            _weighted_rows(A, N, identity, a0, a1, AN)
            normal_equations(A, r, a0, a1, AN, dq, damping[p], G, rhs)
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
                alpha = _step_fraction(dq, x, lower, upper, C, u, i0)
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
def clip(x: float, lo: float, up: float) -> float:
    """``numpy.clip`` of one value: NaN if any of the three is NaN."""
    if x != x or lo != lo or up != up:
        return math.nan
    return min(max(x, lo), up)


@njit(cache=True)
def start_cascade(pack: bool, J: np.ndarray, target: np.ndarray, weight: np.ndarray,
                  C_rows: np.ndarray, d_rows: np.ndarray, A: np.ndarray, r: np.ndarray,
                  active_row: np.ndarray, obj_off: np.ndarray, C: np.ndarray, d: np.ndarray,
                  in_off: np.ndarray, u: np.ndarray, damping: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, dq: np.ndarray, N: np.ndarray, skip_trivial: bool,
                  unconstrained_first: bool, keep_tol: float, feas_tol: float,
                  pivot_tol: float, inactive: float, status: np.ndarray,
                  scaled: np.ndarray) -> tuple[int, bool]:
    """The start of a cascade in one call: with ``pack``, the stacked rows ``J``,
    ``target``, ``weight`` (:func:`pack_objective`) and ``C_rows``, ``d_rows`` into the
    solver's arrays; ``dq`` at the point of the box nearest to zero (zero inside the
    limits: "keep the higher levels' solution", ``z = 0``, is then feasible for
    every level, also when a joint outside its position limit makes the box exclude
    zero); ``N`` the identity; then :func:`run_levels` from level 0.  When no level
    needs a QP, ``dq`` is clipped into the box (solver tolerances may leave it a
    hair outside).  Returns what :func:`run_levels` returns."""
    if pack:
        if A.shape[0]:
            pack_objective(J, target, weight, A, r, active_row, 0)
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
    stop, identity = run_levels(0, A, r, active_row, obj_off, C, d, in_off, u, damping,
                                lower, upper, dq, N, True, skip_trivial,
                                unconstrained_first, keep_tol, feas_tol, pivot_tol,
                                inactive, status, scaled)
    if stop >= obj_off.shape[0] - 1:
        for j in range(n):
            dq[j] = clip(dq[j], lower[j], upper[j])
    return stop, identity


@njit(cache=True)
def normal_equations(A: np.ndarray, r: np.ndarray, a0: int, a1: int, AN: np.ndarray,
                     dq: np.ndarray, damping: float, G: np.ndarray, rhs: np.ndarray) -> None:
    """A level's normal equations in ``z``: ``G = AN^T AN + K_d I`` and
    ``rhs = AN^T (r - A dq)`` (the residual of its rows ``a0:a1`` at the current ``dq``),
    written into ``G`` (n x n, may be a view) and ``rhs`` (n,)."""
    n = dq.shape[0]
    m = a1 - a0
    for j in range(n):
        rhs[j] = 0.0
    for i in range(m):
        s = r[a0 + i]
        for k in range(n):
            s -= A[a0 + i, k] * dq[k]
        for j in range(n):
            rhs[j] += AN[i, j] * s
    for j in range(n):
        for k in range(j, n):
            s = 0.0
            for i in range(m):
                s += AN[i, j] * AN[i, k]
            G[j, k] = s
            G[k, j] = s
        G[j, j] += damping


@njit(cache=True)
def level_qp(A: np.ndarray, r: np.ndarray, a0: int, a1: int, N: np.ndarray, identity: bool,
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
    _weighted_rows(A, N, identity, a0, a1, AN)
    H = np.zeros((n_var, n_var))
    g = np.zeros(n_var)
    rhs = np.empty(n)
    normal_equations(A, r, a0, a1, AN, dq, damping, H[:n, :n], rhs)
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
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += C_all[src, k] * N[k, j]
            C[row, j] = s
        if q < m:
            C[row, n + q] = -1.0
            up[row] = d_all[src] - cdq if d_all[src] < INACTIVE_HALF else inactive
        else:
            up[row] = max(u_all[src] - cdq, feas_tol) if u_all[src] < INACTIVE_HALF else inactive
    return H, g, C, lo, up, AN


@njit(cache=True)
def primal_active_set(H: np.ndarray, g: np.ndarray, A: np.ndarray, b: np.ndarray,
                      x0: np.ndarray, max_iter: int) -> tuple[np.ndarray, bool, int]:
    """``min 1/2 x'Hx + g'x s.t. A x <= b`` by a primal active-set method from the
    feasible point ``x0`` (Nocedal and Wright, Algorithm 16.3).

    Every iterate stays feasible and the objective never increases, so the method
    cannot report infeasibility (see :func:`app.hqp.solver._primal_active_set`).
    The equality-constrained step of the working set is solved in its null space
    (SVD), because the KKT matrix is ill-conditioned against flat directions of
    curvature ~1e-6.  A step below 1e-9 [rad/s] counts as zero (round-off of
    those flat directions is ~1e-10).

    Returns:
        ``(x, converged, iterations)``.
    """
    n = H.shape[0]
    rows = A.shape[0]
    x = x0.copy()
    work = np.empty(n, np.int64)
    k = 0
    in_work = np.zeros(rows, np.bool_)
    for it in range(1, max_iter + 1):
        grad = H @ x + g
        if k > 0:
            Aw = A[work[:k]]
            _, sv, Vt = np.linalg.svd(Aw)
            rank = 0
            for v in sv:
                if v > 1e-12 * max(1.0, sv[0]):
                    rank += 1
            Z = Vt[rank:].T.copy()
        else:
            Aw = A[:0]
            Z = np.eye(n)
        nz = Z.shape[1]
        step = np.zeros(n)
        if nz > 0:
            Hz = Z.T @ H @ Z
            step = -(Z @ np.linalg.solve(Hz, Z.T @ grad))
        largest = 0.0
        for j in range(n):
            if not math.isfinite(step[j]):
                return x, False, it
            largest = max(largest, abs(step[j]))
        if largest <= 1e-9:
            if k == 0:
                return x, True, it
            lam = np.linalg.lstsq(Aw.T.copy(), -grad)[0]
            worst, scale = 0, 1.0
            for j in range(k):
                scale = max(scale, abs(lam[j]))
                if lam[j] < lam[worst]:
                    worst = j
            if lam[worst] >= -1e-9 * scale:
                return x, True, it
            in_work[work[worst]] = False
            for j in range(worst, k - 1):
                work[j] = work[j + 1]
            k -= 1
            continue
        alpha, block = 1.0, -1
        for i in range(rows):
            if in_work[i]:
                continue
            ap = 0.0
            ax = 0.0
            for j in range(n):
                ap += A[i, j] * step[j]
                ax += A[i, j] * x[j]
            if ap > 1e-12:
                ratio = max(b[i] - ax, 0.0) / ap
                if ratio < alpha:
                    alpha, block = ratio, i
        for j in range(n):
            x[j] += alpha * step[j]
        if block >= 0 and k < n:
            work[k] = block
            in_work[block] = True
            k += 1
    return x, False, max_iter


def warm_up(n: int) -> None:
    """Compile (or load from the cache) the kernels the Python side calls directly,
    with the argument types it uses, so no compilation ever happens mid-control."""
    N = np.eye(n)
    AN = np.ones((2, n))
    project_out(N, AN, AN, np.flatnonzero(np.ones(2, dtype=np.bool_)), 1e-10)
    project_out(N, AN, np.ones((4, n))[1:3], np.flatnonzero(np.ones(2, dtype=np.bool_)), 1e-10)
    C = np.ones((1, n))
    d = np.zeros(1)
    u = np.zeros(1)
    off = np.zeros(2, dtype=np.int64)
    keep_bounds(C, d, np.zeros(n), u, off[0], off[1], 1e-7, 1e20)
    keep_bounds(C, d, np.zeros(n), u, 0, 1, 1e-7, 1e20)
    level_qp(np.ones((2, n)), np.ones(2), 0, 2, N, False, np.zeros(n), -np.ones(n),
             np.ones(n), np.ones((2, n)), np.zeros(2), np.zeros(2), 1, 2, 1e-6, 1.0, 1e-8, 1e20)
    level_qp(np.ones((2, n)), np.ones(2), 0, 2, N, True, np.zeros(n), -np.ones(n),
             np.ones(n), np.ones((2, n)), np.zeros(2), np.zeros(2), 0, 0, 1e-6, 1.0, 1e-8, 1e20)
    step = np.zeros(n)
    check_step(np.zeros(n), step, -np.ones(n), np.ones(n), C, u, 1, np.ones((2, n)), 2, 1e-4)
    two = np.array([0, 2], dtype=np.int64)
    finish_level(0, np.zeros(n), N.copy(), AN.copy(), np.zeros(n), -np.ones(n), np.ones(n),
                 np.ones((2, n)), np.zeros(2), np.zeros(2), two, np.ones((2, n)), two,
                 np.ones(2, dtype=np.bool_), 2, 1e-4, 1e-7, 1e-10, 1e20, True)
    Hq = np.eye(n)
    qp_is_finite(Hq, np.zeros(n), np.ones((2, n)), -np.ones(2), np.ones(2))
    row_violation(np.ones((2, n)), -np.ones(2), np.ones(2), step)
    max_abs(step)
    solver_bounds(-np.ones(2), np.ones(2), 1e30)
    # The run of levels without an iterative QP, as HierarchicalQP.solve calls it.
    offsets = np.array([0, 2], dtype=np.int64)
    run_levels(0, np.ones((2, n)), np.ones(2), np.ones(2, dtype=np.bool_), offsets,
               np.ones((2, n)), np.ones(2), offsets, np.full(2, 1e20), np.full(1, 1e-6),
               -np.ones(n), np.ones(n), np.zeros(n), np.eye(n), True, True, True, 1e-7, 1e-7,
               1e-10, 1e20, np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_))
    # The fallback solver: a box in one coordinate, so the working set is used too.
    H = np.eye(n)
    A = np.zeros((2, n))
    A[0, 0], A[1, 0] = 1.0, -1.0
    primal_active_set(H, -np.ones(n), A, np.full(2, 0.5), np.zeros(n), 20)
