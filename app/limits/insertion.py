"""Insertion limits: the trocar must stay on the shaft, between the flange and the wrist.

The RCM task keeps the shaft *line* through the trocar, but a line is infinite:
without a bound the tool could slide in until the flange enters the body, or
out until the wrist leaves it.  With the shaft origin ``p_a`` (at the flange),
unit axis ``s`` and trocar ``p_t``, the trocar sits at arc length
``sigma = s^T (p_t - p_a)`` along the shaft [m].  Differentiating with
``s_dot = w x s``::

    sigma_dot = -s^T v_a + (s x r)^T w,  r = p_t - p_a
              = J_sigma dq,  J_sigma = -s^T J_v + (s x r)^T J_w   (world-aligned)

and the bounds ``sigma_min <= sigma <= sigma_max`` become damper-style rows
(the remaining margin may shrink at rate ``gain`` [1/s])::

    -J_sigma dq <= gain (sigma - sigma_min)      J_sigma dq <= gain (sigma_max - sigma)

active only within ``influence_m`` of a bound (inactive rows are infinite).
``sigma_min`` bounds how deep the tool goes (the flange approaches the trocar),
``sigma_max`` how far it retracts (the wrist approaches the trocar).
They join the ``safety`` level, with slack, below the RCM.
"""

from __future__ import annotations

import numpy as np

from app.model.state import ArmState
from app.tasks.base import INACTIVE_BOUND


def trocar_arc_length(state: ArmState, trocar_m: np.ndarray) -> float:
    """Position of the trocar along the shaft, from the tool base [m]."""
    return float(state.shaft_axis @ (trocar_m - state.shaft_origin))


def trocar_arc_jacobian(state: ArmState, trocar_m: np.ndarray) -> np.ndarray:
    """``d sigma / dq`` over the arm's driven joints (9,)."""
    s = state.shaft_axis
    r = trocar_m - state.shaft_origin
    J = state.J_shaft_lwa
    return -s @ J[:3] + np.cross(s, r) @ J[3:]


def insertion_rows(state: ArmState, trocar_m: np.ndarray, sigma_min_m: float,
                   sigma_max_m: float, gain_per_s: float, influence_m: float = 0.02
                   ) -> tuple[np.ndarray, np.ndarray] | None:
    """Two inequality rows ``C dq <= d`` (lower bound first) over the arm's 9 joints.

    Returns ``None`` when the trocar is farther than ``influence_m`` from both
    bounds (both rows inactive), without computing the Jacobian.
    """
    sigma = trocar_arc_length(state, trocar_m)
    near_min = sigma - sigma_min_m < influence_m
    near_max = sigma_max_m - sigma < influence_m
    if not (near_min or near_max):
        return None
    J = trocar_arc_jacobian(state, trocar_m)
    C = np.empty((2, J.size))
    C[0] = -J
    C[1] = J
    d = np.array([gain_per_s * (sigma - sigma_min_m) if near_min else INACTIVE_BOUND,
                  gain_per_s * (sigma_max_m - sigma) if near_max else INACTIVE_BOUND])
    return C, d
