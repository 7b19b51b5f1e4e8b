"""Manipulability ``m(q) = sqrt(det(J J^T))`` of the tool tip and its analytic gradient.

``J`` is the 6x9 tip Jacobian over the driven joints.  ``det(J J^T)`` does not
depend on the frame ``J`` is expressed in (the SE(3) adjoint has determinant 1),
so we use the spatial (``WORLD``) Jacobian ``S``, whose columns are the joint
screw axes.  For a serial chain the derivative of a screw axis is a Lie bracket::

    dS_j/dq_i = [S_i, S_j] = (w_i x v_j + v_i x w_j,  w_i x w_j)   for i < j, else 0

and ``dm/dq_i = m tr(J^+ dJ/dq_i)`` (Yoshikawa).  This costs a few 3xn
products instead of 2n forward kinematics; ``tests/test_jacobians.py`` checks it
against central finite differences.

Paper note: eq. (14) as printed, ``dt^2/2 q^T g g^T q + m dt g^T q``, *decreases*
``m`` (the linear term's sign is wrong); its eq. (15), ``||dt g^T q - m||^2``,
expands with the right sign and is what we implement, with the target rate
``gain * m`` [1/s] instead of ``m / dt`` so the push is tunable.
"""

from __future__ import annotations

import numpy as np


def manipulability(J: np.ndarray) -> float:
    """Yoshikawa manipulability ``sqrt(det(J J^T))`` (0 at a singularity)."""
    det = float(np.linalg.det(J @ J.T))
    return float(np.sqrt(det)) if det > 0.0 else 0.0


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
    gradient costs two suffix sums (O(n), no n x n x 6 tensor), batched over arms.

    Returns:
        ``(m, grad)`` of shapes (k,) and (k, n); an arm at a singularity gets 0, 0.
    """
    k, _, n = S.shape
    JJt = S @ S.transpose(0, 2, 1)
    det = np.linalg.det(JJt)
    ok = det > 0.0
    m = np.sqrt(np.where(ok, det, 0.0))
    if not ok.all():
        JJt = np.where(ok[:, None, None], JJt, np.eye(6))
    P = np.linalg.solve(JJt, S)  # (J J^T)^-1 J = (J^+)^T, k x 6 x n
    v, w = S[:, :3], S[:, 3:]
    pv, pw = P[:, :3], P[:, 3:]
    c = _cross(np.concatenate([v, w, w]), np.concatenate([pv, pw, pv]))  # one call, 3k rows
    A = c[:k] + c[k:2 * k]
    B = c[2 * k:]
    # Suffix sums over j > i: total minus inclusive prefix sums.
    SA = A.sum(axis=2, keepdims=True) - np.cumsum(A, axis=2)
    SB = B.sum(axis=2, keepdims=True) - np.cumsum(B, axis=2)
    grad = m[:, None] * ((w * SA).sum(axis=1) + (v * SB).sum(axis=1))
    return m, np.where(ok[:, None], grad, 0.0)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product along axis 1 of two (k, 3, n) arrays."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)
