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

The position-first rows run in one compiled kernel (:func:`split_pose_rows`, with
``log3`` and ``Jlog3`` as pinocchio defines them, tested against it): from
Python they cost ~40 us an arm, a quarter of a teleoperation cycle.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pinocchio as pin
from numba import njit

from app.model.state import ArmState

_TAYLOR_3 = float(np.finfo(float).eps ** 0.25)
"""Below this angle [rad] ``log3`` / ``Jlog3`` use their Taylor expansions
(pinocchio's ``TaylorSeriesExpansion::precision<3>``)."""
_NEAR_PI = math.pi - 1e-2
"""Above this angle [rad] ``log3`` reads the axis from the diagonal (as pinocchio)."""


@njit(cache=True)
def cap_rates(corr: np.ndarray, max_linear_m_s: float, max_angular_rad_s: float) -> None:
    """Scale ``corr[:3]`` and ``corr[3:]`` (in place) so that neither norm exceeds
    its cap [m/s, rad/s]."""
    lin = math.sqrt(corr[0] ** 2 + corr[1] ** 2 + corr[2] ** 2)
    if lin > max_linear_m_s:
        for k in range(3):
            corr[k] *= max_linear_m_s / lin
    ang = math.sqrt(corr[3] ** 2 + corr[4] ** 2 + corr[5] ** 2)
    if ang > max_angular_rad_s:
        for k in range(3, 6):
            corr[k] *= max_angular_rad_s / ang


@njit(cache=True)
def log3(M: np.ndarray, out: np.ndarray) -> float:
    """``out = log3(M)`` (rotation vector [rad]) for a rotation matrix ``M``; returns the
    angle [rad].

    Away from pi: ``theta / (2 sin theta)`` times the skew part (its Taylor value
    1/2 at small angles).  Near pi the skew part vanishes, so the axis is read
    from the largest diagonal entry and the symmetric part (the relative signs of
    its components), the quaternion extraction pinocchio also uses there; only
    the overall sign comes from the skew part, and at exactly pi both signs are
    the same rotation.
    """
    tr = M[0, 0] + M[1, 1] + M[2, 2]
    if tr >= 3.0:
        theta = 0.0
    elif tr <= -1.0:
        theta = math.pi
    else:
        theta = math.acos(0.5 * (tr - 1.0))
    if theta < _NEAR_PI:
        f = 0.5 * (theta / math.sin(theta) if theta > _TAYLOR_3 else 1.0)
        out[0] = f * (M[2, 1] - M[1, 2])
        out[1] = f * (M[0, 2] - M[2, 0])
        out[2] = f * (M[1, 0] - M[0, 1])
        return theta
    i0 = 0
    for k in (1, 2):
        if M[k, k] > M[i0, i0]:
            i0 = k
    i1, i2 = (i0 + 1) % 3, (i0 + 2) % 3
    s = math.sqrt(max(2.0 * M[i0, i0] - tr + 1.0, 0.0) + 1e-300)
    if M[i2, i1] < M[i1, i2]:
        s = -s
    axis = np.empty(3)
    axis[i0] = 0.5 * s
    axis[i1] = (M[i1, i0] + M[i0, i1]) / (2.0 * s)
    axis[i2] = (M[i2, i0] + M[i0, i2]) / (2.0 * s)
    w = (M[i2, i1] - M[i1, i2]) / (2.0 * s)
    norm = math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
    theta = 2.0 * math.atan2(norm, w)
    for k in range(3):
        out[k] = theta * axis[k] / norm
    return theta


@njit(cache=True)
def jlog3(theta: float, w: np.ndarray, out: np.ndarray) -> None:
    """``out = Jlog3`` at the rotation vector ``w`` of angle ``theta`` [rad]:
    ``alpha w w^T + diag I + skew(w) / 2``."""
    if theta < _TAYLOR_3:
        alpha = 1.0 / 12.0 + theta * theta / 720.0
        diag = 0.5 * (2.0 - theta * theta / 6.0)
    else:
        st_1mct = math.sin(theta) / (1.0 - math.cos(theta))
        alpha = 1.0 / (theta * theta) - st_1mct / (2.0 * theta)
        diag = 0.5 * theta * st_1mct
    for i in range(3):
        for j in range(3):
            out[i, j] = alpha * w[i] * w[j]
        out[i, i] += diag
    _add_half_skew(out, w)


@njit(cache=True)
def _add_half_skew(M: np.ndarray, v: np.ndarray) -> None:
    """``M += [v / 2]x`` (pinocchio's ``addSkew(0.5 v, M)``) for a 3 x 3 ``M``."""
    M[0, 1] -= 0.5 * v[2]
    M[1, 0] += 0.5 * v[2]
    M[0, 2] += 0.5 * v[1]
    M[2, 0] -= 0.5 * v[1]
    M[1, 2] -= 0.5 * v[0]
    M[2, 1] += 0.5 * v[0]


@njit(cache=True)
def split_pose_rows(R: np.ndarray, p: np.ndarray, R_des: np.ndarray, p_des: np.ndarray,
                    J_local: np.ndarray, twist_body: np.ndarray, gain_per_s: float,
                    max_linear_m_s: float, max_angular_rad_s: float, J: np.ndarray,
                    rate: np.ndarray, e: np.ndarray) -> None:
    """The position-first rows (module docstring) into ``J`` (6 x n), ``rate`` (6,) and
    ``e`` (6,): ``R``, ``p`` the tip's world pose, ``R_des``, ``p_des`` the target's,
    ``J_local`` the tip's LOCAL Jacobian, ``twist_body`` the target's body twist."""
    M = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            M[i, j] = R[0, i] * R_des[0, j] + R[1, i] * R_des[1, j] + R[2, i] * R_des[2, j]
    w = np.empty(3)
    theta = log3(M, w)
    Jlog = np.empty((3, 3))
    jlog3(theta, w, Jlog)
    for k in range(3):
        e[k] = p_des[k] - p[k]
        e[3 + k] = w[k]
    # G = Jlog M^T: the orientation rows are G J_w.
    G = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            G[i, j] = Jlog[i, 0] * M[j, 0] + Jlog[i, 1] * M[j, 1] + Jlog[i, 2] * M[j, 2]
    for c in range(J_local.shape[1]):
        for i in range(3):
            J[i, c] = R[i, 0] * J_local[0, c] + R[i, 1] * J_local[1, c] + R[i, 2] * J_local[2, c]
            J[3 + i, c] = (G[i, 0] * J_local[3, c] + G[i, 1] * J_local[4, c]
                           + G[i, 2] * J_local[5, c])
    for k in range(6):
        rate[k] = gain_per_s * e[k]
    cap_rates(rate, max_linear_m_s, max_angular_rad_s)
    for i in range(3):
        rate[i] += R_des[i, 0] * twist_body[0] + R_des[i, 1] * twist_body[1] \
            + R_des[i, 2] * twist_body[2]
        rate[3 + i] += Jlog[i, 0] * twist_body[3] + Jlog[i, 1] * twist_body[4] \
            + Jlog[i, 2] * twist_body[5]


_SERIES_6 = 0.02
"""Below this angle [rad] (and above :data:`_TAYLOR_3`) ``Jlog6``'s ``beta`` and
``beta' / theta`` come from their series: the closed forms cancel (``-2 / theta^4``
against a term as large), and pinocchio, which switches to its Taylor values only at
:data:`_TAYLOR_3`, loses up to ~1e-7 there (angles of 1e-4 to 3e-3 rad)."""


@njit(cache=True)
def pose_rows_6d(R: np.ndarray, p: np.ndarray, R_des: np.ndarray, p_des: np.ndarray,
                 J_local: np.ndarray, twist_body: np.ndarray, gain_per_s: float,
                 max_linear_m_s: float, max_angular_rad_s: float, J: np.ndarray,
                 rate: np.ndarray, e: np.ndarray) -> None:
    """The 6D rows (module docstring) into ``J`` (6 x n), ``rate`` (6,) and ``e`` (6,):
    ``e = log6(M)`` with ``M = X^-1 X_des``, ``J = Jlog6(M) Ad(M^-1) J_local``, ``rate``
    ``= K e`` (capped, :func:`cap_rates`) ``+ Jlog6(M) twist_body``.  ``log6`` and
    ``Jlog6`` are pinocchio's formulas (its Taylor values below :data:`_TAYLOR_3`)."""
    Rm = np.empty((3, 3))  # M = X^-1 X_des: R^T R_des, R^T (p_des - p)
    pm = np.empty(3)
    for i in range(3):
        for j in range(3):
            Rm[i, j] = R[0, i] * R_des[0, j] + R[1, i] * R_des[1, j] + R[2, i] * R_des[2, j]
        pm[i] = (R[0, i] * (p_des[0] - p[0]) + R[1, i] * (p_des[1] - p[1])
                 + R[2, i] * (p_des[2] - p[2]))
    w = np.empty(3)
    t = log3(Rm, w)
    t2 = t * t
    if t < _TAYLOR_3:
        alpha = 1.0 - t2 / 12.0 - t2 * t2 / 720.0
        beta = 1.0 / 12.0 + t2 / 720.0
        beta_dot = 1.0 / 360.0
    else:
        st, ct = math.sin(t), math.cos(t)
        alpha = t * st / (2.0 * (1.0 - ct))
        if t < _SERIES_6:
            t4 = t2 * t2
            beta = 1.0 / 12.0 + t2 / 720.0 + t4 / 30240.0 + t4 * t2 / 1209600.0
            beta_dot = 1.0 / 360.0 + t2 / 7560.0 + t4 / 201600.0 + t4 * t2 / 7983360.0
        else:
            inv_2_2ct = 1.0 / (2.0 * (1.0 - ct))
            beta = 1.0 / t2 - st / t * inv_2_2ct
            beta_dot = -2.0 / (t2 * t2) + (1.0 + st / t) / t2 * inv_2_2ct
    wp = w[0] * pm[0] + w[1] * pm[1] + w[2] * pm[2]
    e[0] = alpha * pm[0] - 0.5 * (w[1] * pm[2] - w[2] * pm[1]) + (beta * wp) * w[0]
    e[1] = alpha * pm[1] - 0.5 * (w[2] * pm[0] - w[0] * pm[2]) + (beta * wp) * w[1]
    e[2] = alpha * pm[2] - 0.5 * (w[0] * pm[1] - w[1] * pm[0]) + (beta * wp) * w[2]
    for k in range(3):
        e[3 + k] = w[k]
    A = np.empty((3, 3))  # Jlog6 = [[A, C A], [0, A]], A = Jlog3
    jlog3(t, w, A)
    C = np.empty((3, 3))
    for i in range(3):
        v3 = (beta_dot * wp) * w[i] - (t2 * beta_dot + 2.0 * beta) * pm[i]
        for j in range(3):
            C[i, j] = v3 * w[j] + beta * w[i] * pm[j]
        C[i, i] += wp * beta
    _add_half_skew(C, pm)
    L = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            L[i, j] = A[i, j]
            L[3 + i, 3 + j] = A[i, j]
            L[i, 3 + j] = C[i, 0] * A[0, j] + C[i, 1] * A[1, j] + C[i, 2] * A[2, j]
    # Ad(M^-1) = [[Rm^T, -Rm^T [pm]x], [0, Rm^T]]  (M^-1 = (Rm^T, -Rm^T pm))
    Ad = np.zeros((6, 6))
    for i in range(3):
        for j in range(3):
            Ad[i, j] = Rm[j, i]
            Ad[3 + i, 3 + j] = Rm[j, i]
    S = np.array([[0.0, -pm[2], pm[1]], [pm[2], 0.0, -pm[0]], [-pm[1], pm[0], 0.0]])
    for i in range(3):
        for j in range(3):
            Ad[i, 3 + j] = -(Rm[0, i] * S[0, j] + Rm[1, i] * S[1, j] + Rm[2, i] * S[2, j])
    G = np.empty((6, 6))  # Jlog6 Ad(M^-1)
    for i in range(6):
        for j in range(6):
            s = 0.0
            for k in range(6):
                s += L[i, k] * Ad[k, j]
            G[i, j] = s
    for c in range(J_local.shape[1]):
        for i in range(6):
            s = 0.0
            for k in range(6):
                s += G[i, k] * J_local[k, c]
            J[i, c] = s
    for k in range(6):
        rate[k] = gain_per_s * e[k]
    cap_rates(rate, max_linear_m_s, max_angular_rad_s)
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += L[i, k] * twist_body[k]
        rate[i] += s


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
        self._twist = np.zeros(6)
        """The target twist handed to the compiled rows (see :meth:`split_rows_and_error`)."""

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
        cap_rates(corr, self.max_linear_m_s, self.max_angular_rad_s)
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
        return self._rows(pose_rows_6d, state, T_world_target, twist_target_body)

    def _rows(self, kernel: Callable[..., None], state: ArmState, T_world_target: pin.SE3,
              twist_target_body: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``kernel``'s rows (:func:`pose_rows_6d` or :func:`split_pose_rows`) as new arrays."""
        T, T_des = state.T_world_tip, T_world_target
        J = np.empty((6, state.J_tip_local.shape[1]))
        rate, e = np.empty(6), np.empty(6)
        # The twist goes through a writable buffer of our own: numba compiles one
        # version of a kernel per argument type, and a read-only array (the live
        # loop's zero twist of a dragged target) is another type.  That version was
        # compiled at the first drag, in the control cycle: a 1.34 s step after each
        # new install, however warm ``python -m app compile`` had made the cache.
        twist = self._twist
        if twist_target_body is None:
            twist[:] = 0.0
        else:
            twist[:] = twist_target_body
        kernel(T.rotation, T.translation, T_des.rotation, T_des.translation, state.J_tip_local,
               twist, self.gain_per_s, self.max_linear_m_s, self.max_angular_rad_s, J, rate, e)
        return J, rate, e

    def split_rows_and_error(self, state: ArmState, T_world_target: pin.SE3,
                             twist_target_body: np.ndarray | None = None
                             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position rows (world, 3) then orientation rows (3), their rates and the error.

        Returns:
            ``J`` (6 x 9), rates (6,) [m/s, rad/s] and ``e = (p_des - p, log3(R^T R_des))``
            [m, rad] (module docstring); the corrective parts are capped as in
            :meth:`rows_and_error`.
        """
        return self._rows(split_pose_rows, state, T_world_target, twist_target_body)
