"""Manipulability ``m(q) = sqrt(det(J J^T))`` of the tool tip and its analytic gradient.

``J`` is the 6x9 tip Jacobian over the driven joints.  ``det(J J^T)`` does not
depend on the frame ``J`` is expressed in (the SE(3) adjoint has determinant 1),
so we use the spatial (``WORLD``) Jacobian ``S``, whose columns are the joint
screw axes.  For a serial chain the derivative of a screw axis is a Lie bracket::

    dS_j/dq_i = [S_i, S_j] = (w_i x v_j + v_i x w_j,  w_i x w_j)   for i < j, else 0

and ``dm/dq_i = m tr(J^+ dJ/dq_i)`` (Yoshikawa).  This costs a few 3xn
products instead of 2n forward kinematics; ``tests/core/test_jacobians.py`` checks it
against central finite differences.

Numerics: ``J J^T`` is symmetric positive semi-definite, and positive definite
exactly when ``J`` has full row rank.  Its Cholesky factor ``L`` (``L L^T = J J^T``)
gives both ``det(J J^T) = prod(diag L)^2`` and ``(J J^T)^-1 J`` by two triangular
solves; a non-positive pivot means a singularity (``m = 0``).  The loops are
compiled with numba (``@njit``, machine code cached in ``__pycache__``).

Paper note: eq. (14) as printed, ``dt^2/2 q^T g g^T q + m dt g^T q``, *decreases*
``m`` (the linear term's sign is wrong); its eq. (15), ``||dt g^T q - m||^2``,
expands with the right sign and is what we implement, with the target rate
``gain * m`` [1/s] instead of ``m / dt`` so the push is tunable.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.tasks.base import Task

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


def manipulability(J: np.ndarray) -> float:
    """Yoshikawa manipulability ``sqrt(det(J J^T))`` (0 at a singularity).

    Args:
        J: (r, n) Jacobian (usually 6x9; any frame, any layout).
    """
    return float(_manipulability(np.ascontiguousarray(J, dtype=np.float64)))


def manipulability_gradient(S: np.ndarray) -> tuple[float, np.ndarray]:
    """Manipulability and its gradient w.r.t. the driven joints.

    Args:
        S: 6xn spatial Jacobian of the tip (pinocchio ``WORLD``), rows (v, w).

    Returns:
        ``(m, grad)`` with ``grad[i] = dm/dq_i``.
    """
    m, grad = manipulability_gradients(S[None])
    return float(m[0]), grad[0]


def manipulability_gradients(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`manipulability_gradient` for a stack of arms, ``S`` of shape (k, 6, n).

    With ``P = J^+`` (rows ``p_j = (p_vj, p_wj)``) and the bracket above,
    ``tr(J^+ dJ/dq_i) = sum_{j>i} p_j . [S_i, S_j]``; by the cyclic triple
    product this is ``w_i . sum_{j>i} A_j + v_i . sum_{j>i} B_j`` with
    ``A_j = v_j x p_vj + w_j x p_wj`` and ``B_j = w_j x p_vj``, so the whole
    gradient costs two suffix sums (O(n), no n x n x 6 tensor), accumulated
    from the last joint backwards, per arm.

    ``S`` is passed to the compiled kernel as a C-contiguous float64 array
    (copied only if it is not one already, e.g. a slice of a pinocchio Jacobian).

    Returns:
        ``(m, grad)`` of shapes (k,) and (k, n); an arm at a singularity gets 0, 0.
    """
    S = np.ascontiguousarray(S, dtype=np.float64)
    if S.ndim != 3 or S.shape[1] != 6:
        raise ValueError(f"S must have shape (k, 6, n), got {S.shape}")
    return _manipulability_gradients(S)


@njit(cache=True, error_model="numpy")
def _gram_cholesky(J: np.ndarray, L: np.ndarray) -> float:
    """Cholesky factor ``L`` of ``J J^T`` (written into the lower triangle of ``L``).

    Returns ``det(J J^T) = prod(diag L)^2``, or 0.0 as soon as a pivot is not
    positive (``J J^T`` not positive definite: ``J`` is rank deficient).  A NaN
    in ``J`` gives a NaN determinant, which callers treat like 0.
    """
    r, n = J.shape
    diag_prod = 1.0
    for i in range(r):
        for j in range(i + 1):
            s = 0.0
            for c in range(n):
                s += J[i, c] * J[j, c]
            for c in range(j):
                s -= L[i, c] * L[j, c]
            if i == j:
                if s <= 0.0:
                    return 0.0
                L[i, i] = math.sqrt(s)
                diag_prod *= L[i, i]
            else:
                L[i, j] = s / L[j, j]
    return diag_prod * diag_prod


@njit(cache=True, error_model="numpy")
def _manipulability(J: np.ndarray) -> float:
    """``sqrt(det(J J^T))`` of one (r, n) Jacobian, 0 when not positive."""
    r = J.shape[0]
    det = _gram_cholesky(J, np.empty((r, r)))
    return math.sqrt(det) if det > 0.0 else 0.0


@njit(cache=True, error_model="numpy")
def _manipulability_gradients(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Kernel of :func:`manipulability_gradients` (``S``: C-contiguous (k, 6, n))."""
    k, _, n = S.shape
    m = np.zeros(k)
    grad = np.zeros((k, n))
    L = np.empty((6, 6))
    P = np.empty((6, n))  # (J J^T)^-1 J = (J^+)^T
    y = np.empty(6)
    for a in range(k):
        Sa = S[a]
        det = _gram_cholesky(Sa, L)
        if not det > 0.0:
            continue  # singular (or NaN): m = 0, grad = 0
        ma = math.sqrt(det)
        m[a] = ma
        # P[:, c] = (L L^T)^-1 S[:, c]: forward then backward substitution.
        for c in range(n):
            for i in range(6):
                s = Sa[i, c]
                for t in range(i):
                    s -= L[i, t] * y[t]
                y[i] = s / L[i, i]
            for i in range(5, -1, -1):
                s = y[i]
                for t in range(i + 1, 6):
                    s -= L[t, i] * P[t, c]
                P[i, c] = s / L[i, i]
        # Suffix sums SA = sum_{j>i} A_j, SB = sum_{j>i} B_j, from the last joint back.
        sa0 = sa1 = sa2 = 0.0
        sb0 = sb1 = sb2 = 0.0
        for i in range(n - 1, -1, -1):
            v0, v1, v2 = Sa[0, i], Sa[1, i], Sa[2, i]
            w0, w1, w2 = Sa[3, i], Sa[4, i], Sa[5, i]
            grad[a, i] = ma * (w0 * sa0 + w1 * sa1 + w2 * sa2 + v0 * sb0 + v1 * sb1 + v2 * sb2)
            pv0, pv1, pv2 = P[0, i], P[1, i], P[2, i]
            pw0, pw1, pw2 = P[3, i], P[4, i], P[5, i]
            # A_i = v_i x pv_i + w_i x pw_i,  B_i = w_i x pv_i
            sa0 += (v1 * pv2 - v2 * pv1) + (w1 * pw2 - w2 * pw1)
            sa1 += (v2 * pv0 - v0 * pv2) + (w2 * pw0 - w0 * pw2)
            sa2 += (v0 * pv1 - v1 * pv0) + (w0 * pw1 - w1 * pw0)
            sb0 += w1 * pv2 - w2 * pv1
            sb1 += w2 * pv0 - w0 * pv2
            sb2 += w0 * pv1 - w1 * pv0
    return m, grad


@njit(cache=True)
def _manipulability_rows(grad: np.ndarray, m: np.ndarray, col0: np.ndarray, ncol: np.ndarray,
                         on: bool, gain_per_s: float, weight: float, tracked: np.ndarray,
                         J: np.ndarray, b: np.ndarray, w: np.ndarray) -> None:
    """Row ``i``: arm ``i``'s gradient in its columns, target ``gain m``, weight (0 when
    off, and for an arm another task drives: a camera must stay calm, not drift along
    the gradient)."""
    for i in range(m.shape[0]):
        on_i = on and tracked[i] > 0.0
        c0 = col0[i]
        for j in range(ncol[i]):
            J[i, c0 + j] = grad[i, j] if on_i else 0.0
        b[i] = gain_per_s * m[i] if on_i else 0.0
        w[i] = weight if on_i else 0.0


class Manipulability(Task):
    """One row per arm: ``grad m . dq = gain * m`` at weight ``tasks.manipulability_weight``
    (all zero when ``tasks.manipulability`` is off)."""

    name = "manipulability"

    def n_rows(self, cfg: Configuration) -> int:
        return cfg.n_arms

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        tasks = settings.tasks
        _manipulability_rows(cfg.manip_grad, cfg.manipulability, cfg.columns.col0,
                             cfg.columns.ncol, tasks.manipulability,
                             tasks.manipulability_gain_per_s, tasks.manipulability_weight,
                             cfg.tracked, J, b, w)

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Every arm's manipulability (unitless); 0 for an arm without the row (a camera)."""
        return cfg.manipulability * (cfg.tracked > 0.0)
