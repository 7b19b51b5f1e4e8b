"""6D tool-tip pose tracking with the SE(3) logarithm.

The paper writes the residual in the world, ``log6(X_des X_act^-1)``.  We use the
equivalent body form, ``e = log6(X_act^-1 X_des)`` (the twist, in the tip frame,
that carries the actual pose onto the desired one), because its Jacobian is
exact with pinocchio's ``Jlog6``:  with ``M = X_act^-1 X_des`` and the tip body
Jacobian ``J`` (``LOCAL``), perturbing ``X_act <- X_act exp(J dq)`` gives
``M <- M exp(-Ad(M^-1) J dq)``, hence::

    d e / dq = -Jlog6(M) Ad(M^-1) J        =: -J_e

and for a target moving with body twist ``nu_des``, ``de/dt = Jlog6(M) nu_des - J_e dq``.
The rows ask ``J_e dq = K e + Jlog6(M) nu_des``: exponential convergence at rate
``K`` [1/s] plus a feed-forward of the target motion, so a moving target is
followed with an error of second order in the control period.

*Position first* (:meth:`PoseTask.split_rows_and_error`, the default for
teleoperation).  In one 6D task a target orientation beyond the wrist's range
costs tip position (the least-squares compromise pivots the shaft: 240 mm of tip
error for a 146 deg twist), whereas a surgeon expects the tip to stay where the
hand is.  So position and orientation become two tasks at two levels.  Position
in the world: ``e_p = p_des - p``, ``p_dot = R J_v dq`` (``J_v`` the linear rows of
the LOCAL Jacobian), rows ``R J_v dq = K e_p + R_des v_des``.  Orientation:
``e_r = log3(M_r)``, ``M_r = R^T R_des``; the tip turning by its body rate ``w``
perturbs ``M_r <- M_r exp(-M_r^T w dt)`` and the target by ``w_des`` gives
``M_r <- M_r exp(w_des dt)``, hence ``de_r/dt = Jlog3(M_r) (w_des - M_r^T w)`` and
the rows ``Jlog3 M_r^T J_w dq = K e_r + Jlog3 w_des``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from app.model.state import ArmState
from app.tasks.base import vec_norm


class PoseTask:
    """Tip pose task of one arm.

    Args:
        gain_per_s: convergence rate K [1/s].
        max_linear_m_s: cap on the corrective linear rate ``|K e_lin|`` [m/s]
            (the feed-forward is not capped), so a far target is approached at
            a bounded speed instead of saturating the joints.
        max_angular_rad_s: same cap for the angular part [rad/s].
    """

    def __init__(self, gain_per_s: float, max_linear_m_s: float = 0.05,
                 max_angular_rad_s: float = 1.0) -> None:
        self.gain_per_s = float(gain_per_s)
        self.max_linear_m_s = float(max_linear_m_s)
        self.max_angular_rad_s = float(max_angular_rad_s)

    @staticmethod
    def error(state: ArmState, T_world_target: pin.SE3) -> np.ndarray:
        """``log6(X_act^-1 X_des)`` as (v, w) in the tip frame [m, rad]."""
        return pin.log6(state.T_world_tip.actInv(T_world_target)).vector

    @staticmethod
    def jacobian(state: ArmState, T_world_target: pin.SE3) -> np.ndarray:
        """``J_e`` (6 x 9) with ``de/dq = -J_e``."""
        M = state.T_world_tip.actInv(T_world_target)
        return pin.Jlog6(M) @ M.inverse().action @ state.J_tip_local

    def correction(self, e: np.ndarray) -> np.ndarray:
        """The corrective rate ``K e`` [m/s, rad/s], its linear and angular parts each
        capped at ``max_linear_m_s`` / ``max_angular_rad_s`` (a new array)."""
        corr = self.gain_per_s * e
        lin = vec_norm(corr[:3])
        if lin > self.max_linear_m_s:
            corr[:3] *= self.max_linear_m_s / lin
        ang = vec_norm(corr[3:])
        if ang > self.max_angular_rad_s:
            corr[3:] *= self.max_angular_rad_s / ang
        return corr

    def rows_for(self, state: ArmState, T_world_target: pin.SE3,
                 twist_target_body: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Jacobian and target rate ``K e`` (capped) ``+ Jlog6(M) nu_des``."""
        J, corr, _ = self.rows_and_error(state, T_world_target, twist_target_body)
        return J, corr

    def rows_and_error(self, state: ArmState, T_world_target: pin.SE3,
                       twist_target_body: np.ndarray | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`rows_for` and the error ``e`` (its angular part is the rotation
        error ``log3(R_act^T R_des)`` [rad])."""
        M = state.T_world_tip.actInv(T_world_target)
        e = pin.log6(M).vector
        Jlog = pin.Jlog6(M)
        J = Jlog @ (M.inverse().action @ state.J_tip_local)
        corr = self.correction(e)
        if twist_target_body is not None:
            corr = corr + Jlog @ twist_target_body
        return J, corr, e

    def split_rows_and_error(self, state: ArmState, T_world_target: pin.SE3,
                             twist_target_body: np.ndarray | None = None
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position rows (world, 3) then orientation rows (3), their rates and the error.

        Returns:
            ``J`` (6 x 9), rates (6,) [m/s, rad/s] and ``e = (p_des - p, log3(R^T R_des))``
            [m, rad] (module docstring); the corrective parts are capped as in
            :meth:`rows_and_error`.
        """
        R = state.T_world_tip.rotation
        R_des = T_world_target.rotation
        M = R.T @ R_des
        e = np.empty(6)
        e[:3] = T_world_target.translation - state.T_world_tip.translation
        e[3:] = pin.log3(M)
        Jlog = pin.Jlog3(M)
        J = np.empty((6, state.J_tip_local.shape[1]))
        J[:3] = R @ state.J_tip_local[:3]
        J[3:] = Jlog @ (M.T @ state.J_tip_local[3:])
        corr = self.correction(e)
        if twist_target_body is not None:
            corr[:3] += R_des @ twist_target_body[:3]
            corr[3:] += Jlog @ twist_target_body[3:]
        return J, corr, e
