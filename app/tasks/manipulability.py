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

    With ``P = J^+`` (rows ``p_j = (p_vj, p_wj)``) and the bracket above,
    ``tr(J^+ dJ/dq_i) = sum_{j>i} p_j . [S_i, S_j]``; by the cyclic triple
    product this is ``w_i . sum_{j>i} A_j + v_i . sum_{j>i} B_j`` with
    ``A_j = v_j x p_vj + w_j x p_wj`` and ``B_j = w_j x p_vj``, so the whole
    gradient costs two suffix sums (O(n), no n x n x 6 tensor).

    Args:
        S: 6xn spatial Jacobian of the tip (pinocchio ``WORLD``), rows (v, w).

    Returns:
        ``(m, grad)`` with ``grad[i] = dm/dq_i``.
    """
    JJt = S @ S.T
    det = float(np.linalg.det(JJt))
    if det <= 0.0:
        return 0.0, np.zeros(S.shape[1])
    m = float(np.sqrt(det))
    P = np.linalg.solve(JJt, S)  # (J J^T)^-1 J = (J^+)^T, 6 x n
    v, w = S[:3], S[3:]
    pv, pw = P[:3], P[3:]
    A = _cross_cols(v, pv) + _cross_cols(w, pw)
    B = _cross_cols(w, pv)
    # Suffix sums over j > i.
    SA = np.cumsum(A[:, ::-1], axis=1)[:, ::-1]
    SB = np.cumsum(B[:, ::-1], axis=1)[:, ::-1]
    SA = np.concatenate([SA[:, 1:], np.zeros((3, 1))], axis=1)
    SB = np.concatenate([SB[:, 1:], np.zeros((3, 1))], axis=1)
    grad = m * (np.sum(w * SA, axis=0) + np.sum(v * SB, axis=0))
    return m, grad


def _cross_cols(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Column-wise cross product of two 3xn arrays."""
    return np.array([a[1] * b[2] - a[2] * b[1],
                     a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])
