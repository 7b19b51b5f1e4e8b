"""Remote centre of motion (RCM): keep the shaft line through the trocar point.

Derivation (paper Sec. II-C-1, rederived).  Let ``p_a`` be the shaft origin,
``s`` the unit shaft axis (both from the shaft frame), ``p_t`` the trocar.  The
nearest shaft point is ``p_rcm = p_a + s s^T (p_t - p_a)`` and the RCM error
vector ``e = p_t - p_rcm`` is normal to ``s``.

*Distance form (1 row, the paper's).*  ``delta = |e|``.  The nearest point slides
along ``s`` as the shaft moves, but ``e`` is normal to ``s``, so only the
velocity of the *body-fixed* shaft point currently at ``p_rcm`` matters::

    d delta / dq = -e_hat^T J_p(p_rcm)        (1 x n)

With ``s`` of unit length there is one projector ``I - s s^T``, not two: the
public implementation that divides by ``|s|^2`` twice gets a wrongly scaled
Jacobian whenever ``s`` is not normalised (see DESIGN.md); ours is checked
against finite differences in ``tests/test_jacobians.py``.

*Vector form (2 rows).*  The trocar expressed in the shaft frame,
``p_loc = R^T (p_t - p_a)``, has ``(x, y) = 0`` exactly when the RCM holds, and
``|(x, y)| = delta``.  With the shaft frame's body twist ``(v_b, w_b)``::

    d p_loc / dt = -v_b - w_b x p_loc  ->  J = -J_v + [p_loc]_x J_w  (rows x, y)

The distance form leaves the direction normal to both ``e`` and ``s``
unconstrained, so lower levels can push the shaft sideways through the trocar
by one control step before it is corrected; the vector form constrains both
lateral directions and is smooth at ``delta = 0`` where ``e_hat`` is undefined.
We use the vector form by default (measured: see the README); the 1-row form is
kept, tested and selectable with ``tasks.rcm_rows = 1``.
"""

from __future__ import annotations

import numpy as np

from app.model.state import ArmState, skew
from app.tasks.base import TaskRows, vec_norm


class RcmTask:
    """RCM task of one arm.

    Args:
        trocar_m: trocar point in the world [m].
        gain_per_s: convergence rate of the RCM error [1/s].
        rows: 1 (distance form) or 2 (vector form).
        max_rate_m_s: cap on the corrective rate ``|gain * error|`` [m/s]; only a
            far-off start (the initial IK) ever reaches it.
    """

    def __init__(self, trocar_m: np.ndarray, gain_per_s: float, rows: int = 2,
                 max_rate_m_s: float = 0.05) -> None:
        if rows not in (1, 2):
            raise ValueError("rows must be 1 or 2")
        self.trocar_m = np.asarray(trocar_m, dtype=float)
        self.gain_per_s = float(gain_per_s)
        self.rows = rows
        self.max_rate_m_s = float(max_rate_m_s)

    def error_vector(self, state: ArmState) -> np.ndarray:
        """``e = p_t - p_rcm`` in the world [m] (normal to the shaft)."""
        s = state.shaft_axis
        r = self.trocar_m - state.shaft_origin
        return r - s * float(s @ r)

    def distance(self, state: ArmState) -> float:
        """RCM error: distance from the trocar to the shaft line [m]."""
        return vec_norm(self.error_vector(state))

    def local_offset(self, state: ArmState) -> np.ndarray:
        """Trocar in the shaft frame, (x, y) components [m]."""
        T = state.T_world_shaft
        return (T.rotation.T @ (self.trocar_m - T.translation))[:2]

    def error(self, state: ArmState) -> np.ndarray:
        """Residual driven to zero: ``[delta]`` (1 row) or ``[x, y]`` (2 rows) [m]."""
        if self.rows == 1:
            return np.array([self.distance(state)])
        return self.local_offset(state)

    def jacobian(self, state: ArmState) -> np.ndarray:
        """``d error / dq`` over the arm's driven joints, (rows x 9)."""
        T = state.T_world_shaft
        if self.rows == 1:
            e = self.error_vector(state)
            norm = vec_norm(e)
            if norm < 1e-12:
                return np.zeros((1, state.J_shaft_lwa.shape[1]))
            p_rcm = self.trocar_m - e
            J_p = state.point_jacobian(state.J_shaft_lwa, T.translation, p_rcm)
            return -(e / norm)[None, :] @ J_p
        # Body-frame Jacobian of the shaft frame from the world-aligned one.
        R = T.rotation
        J_v = R.T @ state.J_shaft_lwa[:3]
        J_w = R.T @ state.J_shaft_lwa[3:]
        p_loc = R.T @ (self.trocar_m - T.translation)
        return (-J_v + skew(p_loc) @ J_w)[:2]

    def rows_for(self, state: ArmState) -> tuple[np.ndarray, np.ndarray]:
        """Jacobian and target rate ``-gain * error`` (capped) [m/s]."""
        rate = -self.gain_per_s * self.error(state)
        norm = vec_norm(rate)
        if norm > self.max_rate_m_s:
            rate *= self.max_rate_m_s / norm
        return self.jacobian(state), rate


def rcm_rows(task: RcmTask, state: ArmState, weight: float) -> TaskRows:
    """The RCM task as weighted rows over the arm's own columns."""
    J, target = task.rows_for(state)
    return TaskRows(J, target, np.full(len(target), weight))
