"""The null-space projector's update, compiled (numba): a level's row space removed
from ``N`` (paper eq. 5-7: lower levels move only where the higher levels' task rows
do not)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from app.hqp.dense import gram_upper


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
    # Each basis vector's nonzero columns (a one-arm row's basis vector is zero in the
    # other arms' columns): products with its exact zeros are skipped, and so is a
    # projection whose coefficient is exactly zero (disjoint supports).  Neither
    # changes a bit of the result: only terms that are exactly zero are left out.
    X_nz = np.empty((min(m, n), n), np.int64)
    X_cnt = np.zeros(min(m, n), np.int64)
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
                for t in range(X_cnt[b]):
                    j = X_nz[b, t]
                    c += X[b, j] * R[best, j]
                if c != 0.0:
                    for t in range(X_cnt[b]):
                        j = X_nz[b, t]
                        R[best, j] -= c * X[b, j]
        s = 0.0
        for j in range(n):
            s += R[best, j] * R[best, j]
        if not s > tol[best]:
            continue
        inv = 1.0 / math.sqrt(s)
        cnt = 0
        for j in range(n):
            x = R[best, j] * inv
            X[rank, j] = x
            if x != 0.0:
                X_nz[rank, cnt] = j
                cnt += 1
        X_cnt[rank] = cnt
        # Remove the new direction from the remaining rows; update their norms.
        for a in range(m):
            if used[a]:
                continue
            c = 0.0
            for t in range(cnt):
                j = X_nz[rank, t]
                c += X[rank, j] * R[a, j]
            if c == 0.0:
                continue
            for t in range(cnt):
                j = X_nz[rank, t]
                R[a, j] -= c * X[rank, j]
            s = 0.0
            for j in range(n):
                s += R[a, j] * R[a, j]
            norms[a] = s
        rank += 1
    # N -= X^T X (a one-arm level's basis has the other arms' columns zero).
    S = np.empty((n, n))
    gram_upper(X, np.arange(rank), S)
    for i in range(n):
        N[i, i] -= S[i, i]
        for k in range(i + 1, n):
            N[i, k] -= S[i, k]
            N[k, i] -= S[i, k]
    return rank
