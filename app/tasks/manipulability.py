"""Manipulability ``m(q) = sqrt(det(J J^T))`` of the tool tip and its analytic gradient.

``J`` is the 6x9 tip Jacobian over the driven joints.  ``det(J J^T)`` does not
depend on the frame ``J`` is expressed in (the SE(3) adjoint has determinant 1),
so we use the spatial (``WORLD``) Jacobian ``S``, whose columns are the joint
screw axes.  For a serial chain the derivative of a screw axis is a Lie bracket::

    dS_j/dq_i = [S_i, S_j] = (w_i x v_j + v_i x w_j,  w_i x w_j)   for i < j, else 0

and ``dm/dq_i = m tr(J^+ dJ/dq_i)`` (Yoshikawa).  This costs one 9x9 bracket
table instead of 2n forward kinematics; ``tests/test_jacobians.py`` checks it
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
    n = S.shape[1]
    JJt = S @ S.T
    det = float(np.linalg.det(JJt))
    if det <= 0.0:
        return 0.0, np.zeros(n)
    m = float(np.sqrt(det))
    J_pinv = S.T @ np.linalg.inv(JJt)  # n x 6
    v, w = S[:3].T, S[3:].T  # n x 3 each
    # dS[i, :, j] = [S_i, S_j] for j > i.
    lin = np.cross(w[:, None, :], v[None, :, :]) + np.cross(v[:, None, :], w[None, :, :])
    ang = np.cross(w[:, None, :], w[None, :, :])
    mask = np.triu(np.ones((n, n)), k=1)[:, :, None]
    dS = np.concatenate([lin * mask, ang * mask], axis=2)  # (i, j, 6)
    grad = m * np.einsum("jk,ijk->i", J_pinv, dS)
    return m, grad
