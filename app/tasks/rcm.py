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
Jacobian whenever ``s`` is not normalised (see docs/design.md); ours is checked
against finite differences in ``tests/core/test_jacobians.py``.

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

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.model.state import ArmState
from app.tasks.base import Task, vec_norm

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


@njit(cache=True)
def rcm_rows_into(R: np.ndarray, p: np.ndarray, J_lwa: np.ndarray, trocar: np.ndarray,
                  gain_per_s: float, max_rate_m_s: float, rows: int, J_out: np.ndarray,
                  rate_out: np.ndarray) -> float:
    """RCM rows of one arm, written into ``J_out`` (rows x n) and ``rate_out`` (rows,).

    Args:
        R, p: shaft frame rotation and origin in the world.
        J_lwa: 6 x n world-aligned Jacobian of the shaft frame.
        trocar: trocar point [m].
        gain_per_s, max_rate_m_s: convergence rate [1/s] and cap on the corrective
            rate [m/s]; rows: 1 (distance form) or 2 (vector form).

    Returns:
        The RCM error ``delta`` [m] (trocar to shaft line).
    """
    n = J_lwa.shape[1]
    r0, r1, r2 = trocar[0] - p[0], trocar[1] - p[1], trocar[2] - p[2]
    # Trocar in the shaft frame; (x, y) is the error, z the arc length along the shaft.
    x = R[0, 0] * r0 + R[1, 0] * r1 + R[2, 0] * r2
    y = R[0, 1] * r0 + R[1, 1] * r1 + R[2, 1] * r2
    z = R[0, 2] * r0 + R[1, 2] * r1 + R[2, 2] * r2
    delta = math.hypot(x, y)
    if rows == 2:
        # J = (-J_v + [p_loc]x J_w)[:2] with the body Jacobian (R^T J_lwa).
        for j in range(n):
            bv0 = R[0, 0] * J_lwa[0, j] + R[1, 0] * J_lwa[1, j] + R[2, 0] * J_lwa[2, j]
            bv1 = R[0, 1] * J_lwa[0, j] + R[1, 1] * J_lwa[1, j] + R[2, 1] * J_lwa[2, j]
            bw0 = R[0, 0] * J_lwa[3, j] + R[1, 0] * J_lwa[4, j] + R[2, 0] * J_lwa[5, j]
            bw1 = R[0, 1] * J_lwa[3, j] + R[1, 1] * J_lwa[4, j] + R[2, 1] * J_lwa[5, j]
            bw2 = R[0, 2] * J_lwa[3, j] + R[1, 2] * J_lwa[4, j] + R[2, 2] * J_lwa[5, j]
            J_out[0, j] = -bv0 - z * bw1 + y * bw2
            J_out[1, j] = -bv1 + z * bw0 - x * bw2
        rate_out[0] = -gain_per_s * x
        rate_out[1] = -gain_per_s * y
        norm = math.hypot(rate_out[0], rate_out[1])
        if norm > max_rate_m_s:
            rate_out[0] *= max_rate_m_s / norm
            rate_out[1] *= max_rate_m_s / norm
        return delta
    # Distance form: J = -e_hat^T J_p(p_rcm) = -e_hat^T J_v + (e_hat x o)^T J_w with
    # e = p_t - p_rcm (world) and o = p_rcm - p the lever arm from the frame origin.
    s0, s1, s2 = R[0, 2], R[1, 2], R[2, 2]
    e0, e1, e2 = r0 - s0 * z, r1 - s1 * z, r2 - s2 * z
    if delta < 1e-12:
        for j in range(n):
            J_out[0, j] = 0.0
    else:
        h0, h1, h2 = e0 / delta, e1 / delta, e2 / delta
        o0, o1, o2 = r0 - e0, r1 - e1, r2 - e2
        c0, c1, c2 = h1 * o2 - h2 * o1, h2 * o0 - h0 * o2, h0 * o1 - h1 * o0
        for j in range(n):
            J_out[0, j] = (-(h0 * J_lwa[0, j] + h1 * J_lwa[1, j] + h2 * J_lwa[2, j])
                           + c0 * J_lwa[3, j] + c1 * J_lwa[4, j] + c2 * J_lwa[5, j])
    rate_out[0] = -gain_per_s * delta
    if abs(rate_out[0]) > max_rate_m_s:
        rate_out[0] = -max_rate_m_s
    return delta


def rcm_error_vector(state: ArmState, trocar_m: np.ndarray) -> np.ndarray:
    """``e = p_t - p_rcm`` in the world [m] (normal to the shaft)."""
    s = state.shaft_axis
    r = np.asarray(trocar_m, dtype=float) - state.shaft_origin
    return r - s * float(s @ r)


def rcm_error_m(state: ArmState, trocar_m: np.ndarray) -> float:
    """RCM error: distance from the trocar to the shaft line [m]."""
    return vec_norm(rcm_error_vector(state, trocar_m))


def rcm_residual(state: ArmState, trocar_m: np.ndarray, rows: int = 2) -> np.ndarray:
    """The residual the RCM rows drive to zero: ``[delta]`` (1 row) or the trocar's
    ``(x, y)`` in the shaft frame (2 rows) [m]."""
    if rows == 1:
        return np.array([rcm_error_m(state, trocar_m)])
    T = state.T_world_shaft
    return (T.rotation.T @ (np.asarray(trocar_m, dtype=float) - T.translation))[:2]


def rcm_rows(state: ArmState, trocar_m: np.ndarray, rows: int = 2, gain_per_s: float = 1.0,
             max_rate_m_s: float = math.inf) -> tuple[np.ndarray, np.ndarray]:
    """One arm's RCM rows over its driven joints, ``d residual / dq`` (rows x n_driven),
    and their target rate ``-gain * residual`` (capped at ``max_rate_m_s``) [m/s]: the
    rows :class:`Rcm` writes for that arm (:func:`rcm_rows_into`), as new arrays."""
    if rows not in (1, 2):
        raise ValueError("rows must be 1 or 2")
    J = np.empty((rows, state.J_shaft_lwa.shape[1]))
    rate = np.empty(rows)
    T = state.T_world_shaft
    rcm_rows_into(T.rotation, T.translation, state.J_shaft_lwa,
                  np.asarray(trocar_m, dtype=float), gain_per_s, max_rate_m_s, rows, J, rate)
    return J, rate


@njit(cache=True)
def _rcm_level(R: np.ndarray, p: np.ndarray, J_shaft: np.ndarray, trocars: np.ndarray,
               col0: np.ndarray, ncol: np.ndarray, gain_per_s: float, max_rate_m_s: float,
               rows: int, J: np.ndarray, b: np.ndarray, error_m: np.ndarray) -> None:
    """:func:`rcm_rows_into` for every arm, in its rows and columns of ``J`` and ``b``."""
    for i in range(trocars.shape[0]):
        c0, nc = col0[i], ncol[i]
        error_m[i] = rcm_rows_into(R[i], p[i], J_shaft[i, :, :nc], trocars[i], gain_per_s,
                                   max_rate_m_s, rows, J[rows * i:rows * (i + 1), c0:c0 + nc],
                                   b[rows * i:rows * (i + 1)])


class Rcm(Task):
    """The RCM of every arm: ``rows`` (1 or 2) rows per arm at unit weight.

    :attr:`error_m` holds each arm's RCM error [m] after :meth:`fill`.
    """

    name = "rcm"

    def __init__(self, rows: int = 2) -> None:
        if rows not in (1, 2):
            raise ValueError("rows must be 1 or 2")
        self.rows = rows
        self.error_m = np.zeros(0)

    def n_rows(self, cfg: Configuration) -> int:
        return self.rows * cfg.n_arms

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        if self.error_m.shape != (cfg.n_arms,):
            self.error_m = np.zeros(cfg.n_arms)
        _rcm_level(cfg.R_shaft, cfg.p_shaft_m, cfg.J_shaft, cfg.trocars_m, cfg.columns.col0,
                   cfg.columns.ncol, settings.rcm_rate_per_s,
                   settings.tasks.tracking_max_linear_m_s, self.rows, J, b, self.error_m)
        w[:] = 1.0

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Per arm the trocar's (x, y) in the shaft frame (2 rows) or its distance to
        the shaft line (1 row) [m]."""
        return np.concatenate([rcm_residual(st, trocar, self.rows)
                               for st, trocar in zip(cfg.states, cfg.trocars_m, strict=True)])
