"""A primal active-set QP solver, compiled (numba): the last fallback of a level's QP
(:meth:`app.hqp.level_chain.LevelQpChain.solve`), started from the level's known
feasible point."""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True)
def primal_active_set(H: np.ndarray, g: np.ndarray, A: np.ndarray, b: np.ndarray,
                      x0: np.ndarray, max_iter: int) -> tuple[np.ndarray, bool, int]:
    """``min 1/2 x'Hx + g'x s.t. A x <= b`` by a primal active-set method from the
    feasible point ``x0`` (Nocedal and Wright, Algorithm 16.3).

    Every iterate stays feasible and the objective never increases, so the method
    cannot report infeasibility (see :func:`app.hqp.qp_solvers.primal_active_set`).
    The equality-constrained step of the working set is solved in its null space
    (SVD), because the KKT matrix is ill-conditioned against flat directions of
    curvature ~1e-6; the multipliers come from the same SVD (a second
    decomposition, ``lstsq``'s, cost ~12 % of a solve).  A step below 1e-9 [rad/s]
    counts as zero (round-off of those flat directions is ~1e-10).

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
        rank = 0
        if k > 0:
            U, sv, Vt = np.linalg.svd(A[work[:k]])
            for v in sv:
                if v > 1e-12 * max(1.0, sv[0]):
                    rank += 1
            Z = Vt[rank:].T.copy()
        else:
            U, sv, Vt = np.zeros((0, 0)), np.zeros(0), np.zeros((0, n))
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
            # The multipliers of A_w' lam = -grad, least squares from the same SVD
            # (A_w = U S V'): lam = U_r S_r^-1 V_r' (-grad) over its rank.
            lam = np.zeros(k)
            for r in range(rank):
                c = 0.0
                for j in range(n):
                    c -= Vt[r, j] * grad[j]
                c /= sv[r]
                for i in range(k):
                    lam[i] += U[i, r] * c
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
