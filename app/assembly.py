"""The rows of every level of the two-arm hierarchy, filled in one compiled call.

:meth:`app.controller.HqpController.step` evaluates what needs pinocchio and
coal (kinematics, the pose logarithm, distances) and the manipulability
gradient, then calls :func:`assemble_levels` to place every task's rows in the
stacked joint-velocity columns (arm ``i`` owns columns ``9 i : 9 i + 9``).  The
formulas live with their tasks (:func:`app.tasks.rcm.rcm_rows_into`,
:func:`app.limits.insertion.insertion_rows_into`,
:func:`app.limits.velocity_damper.damper_bounds`'s kernel); this module only wires them.

Levels (see :mod:`app.controller`): ``J1 dq = b1`` (RCM), ``C dq <= d`` (dampers,
then two insertion rows per arm), ``W3 (J3 dq - b3)`` (tracking with weight
``1 - beta_arm``, then one collision row per pair with weight ``w_c beta``),
``Wh (Jh dq - bh)`` (the same tracking rows at weight 1 where level 3 gave them
weight 0, i.e. ``beta_arm = 1``: the hold), ``Jo dq = bo``
(orientation, position-first tracking only), ``W4 (J4 dq - b4)`` (manipulability).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from app.limits.insertion import insertion_rows_into
from app.limits.velocity_damper import _damper_bounds
from app.tasks.collision import beta_transition
from app.tasks.rcm import rcm_rows_into

N_DRIVEN = 9
MAX_SEPARATION_M_S = 2.0
"""No collision row asks a pair to separate faster than this [m/s] (twice the fastest
accepted obstacle speed): a deep penetration must not turn into an astronomically
large rate (a 1e100 m sphere gave bounds of -1e101 and round-off broke the RCM)."""


@njit(cache=True)
def assemble_levels(R_shaft: np.ndarray, p_shaft: np.ndarray, J_shaft: np.ndarray,
                    trocars: np.ndarray, rcm_gain_per_s: float, rcm_max_rate_m_s: float,
                    rcm_rows: int, insertion_on: bool, sigma_min_m: float, sigma_max_m: float,
                    insertion_gain_per_s: float, insertion_influence_m: float,
                    J_pose: np.ndarray, rate_pose: np.ndarray, track_rows: int,
                    manip_grad: np.ndarray,
                    manip: np.ndarray, manip_on: bool, manip_gain_per_s: float,
                    manip_weight: float, dist_m: np.ndarray, d_dot_ext: np.ndarray,
                    J_pairs: np.ndarray, member: np.ndarray, pair_on: np.ndarray, avoid: bool,
                    damper_on: bool,
                    activation_m: float, safety_m: float, damper_influence_m: float,
                    damper_xi_m_s: float, collision_gain_per_s: float, collision_weight: float,
                    inactive: float):  # type: ignore[no-untyped-def]
    """Every level's rows for ``k`` arms and ``P`` collision pairs.

    Args (per arm ``i``, stacked on axis 0):
        R_shaft, p_shaft, J_shaft: shaft frame rotation (k,3,3), origin (k,3) [m],
            world-aligned Jacobian (k,6,9).
        trocars: (k,3) [m].
        J_pose, rate_pose: pose task rows (k,6,9) and target rates (k,6): the 6D
            logarithm rows, or world position rows then orientation rows.
        track_rows: how many of each arm's pose rows the tracking level takes: 6 (the
            6D task), or 3 (position first; the remaining rows ``3:6`` form the
            orientation level).
        manip_grad, manip: manipulability gradient (k,9) and value (k,).
        dist_m, d_dot_ext, J_pairs: per pair distance [m], rate from obstacle
            motion [m/s], Jacobian row (P, 9k).
        member: (k,P) pair ``p`` involves arm ``i``.
        pair_on: (P,) pair ``p`` gets collision rows (a pair switched off, e.g. a
            tool-tool pair with ``tool_tool = false``, is still measured).
        Gains, switches and distances as in :mod:`app.scenario.spec`.

    Returns:
        ``(J1, b1, C, d, J3, b3, w3, Jh, bh, wh, Jo, bo, J4, b4, w4, betas, beta_arm,
        min_dist_m, rcm_error_m)``.
    """
    k = trocars.shape[0]
    P = dist_m.shape[0]
    nd = N_DRIVEN
    n = nd * k
    r = rcm_rows
    # Transition gains (the paper's smooth priority with a fixed ramp), per pair and arm.
    betas = np.zeros(P)
    if avoid:
        for p in range(P):
            if pair_on[p]:
                betas[p] = beta_transition(dist_m[p], safety_m, activation_m)
    beta_arm = np.zeros(k)
    min_dist = np.full(k, np.inf)
    for i in range(k):
        for p in range(P):
            if member[i, p]:
                beta_arm[i] = max(beta_arm[i], betas[p])
                min_dist[i] = min(min_dist[i], dist_m[p])
    # Level 1: RCM.
    J1 = np.zeros((r * k, n))
    b1 = np.zeros(r * k)
    rcm_error = np.zeros(k)
    for i in range(k):
        rcm_error[i] = rcm_rows_into(R_shaft[i], p_shaft[i], J_shaft[i], trocars[i],
                                     rcm_gain_per_s, rcm_max_rate_m_s, r,
                                     J1[r * i:r * (i + 1), nd * i:nd * (i + 1)],
                                     b1[r * i:r * (i + 1)])
    # Level 2: velocity dampers (-J dq <= bound), then the insertion limits.  The
    # dampers are the hard safety layer: on whenever collision_damper is, whatever
    # the soft avoidance switch says.
    C = np.zeros((P + 2 * k, n))
    d = np.full(P + 2 * k, inactive)
    if damper_on and P:
        d[:P] = _damper_bounds(dist_m, d_dot_ext, safety_m, damper_influence_m, damper_xi_m_s)
        C[:P] = -J_pairs
        for p in range(P):
            if not pair_on[p]:
                d[p] = inactive
            elif d[p] < -MAX_SEPARATION_M_S:
                d[p] = -MAX_SEPARATION_M_S
    if insertion_on:
        for i in range(k):
            insertion_rows_into(R_shaft[i, :, 2], p_shaft[i], J_shaft[i], trocars[i],
                                sigma_min_m, sigma_max_m, insertion_gain_per_s,
                                insertion_influence_m, inactive,
                                C[P + 2 * i:P + 2 * i + 2, nd * i:nd * (i + 1)],
                                d[P + 2 * i:P + 2 * i + 2])
    # Level 3: tracking (weight 1 - beta_arm) blended with collision avoidance (beta).
    t = track_rows
    m3 = t * k + P
    J3 = np.zeros((m3, n))
    b3 = np.zeros(m3)
    w3 = np.zeros(m3)
    Jh = np.zeros((t * k, n))
    bh = np.zeros(t * k)
    wh = np.zeros(t * k)
    for i in range(k):
        J3[t * i:t * i + t, nd * i:nd * (i + 1)] = J_pose[i, :t]
        b3[t * i:t * i + t] = rate_pose[i, :t]
        w3[t * i:t * i + t] = 1.0 - beta_arm[i]
        Jh[t * i:t * i + t, nd * i:nd * (i + 1)] = J_pose[i, :t]
        bh[t * i:t * i + t] = rate_pose[i, :t]
        wh[t * i:t * i + t] = 1.0 if beta_arm[i] >= 1.0 else 0.0
    base = t * k
    for p in range(P):
        J3[base + p] = J_pairs[p]
        b3[base + p] = min(max(collision_gain_per_s * (activation_m - dist_m[p]) - d_dot_ext[p],
                               -MAX_SEPARATION_M_S), MAX_SEPARATION_M_S)
        w3[base + p] = collision_weight * betas[p]
    # Orientation rows (position-first tracking), below the hold.
    o = 6 - t
    Jo = np.zeros((o * k, n))
    bo = np.zeros(o * k)
    for i in range(k):
        Jo[o * i:o * i + o, nd * i:nd * (i + 1)] = J_pose[i, 3:3 + o]
        bo[o * i:o * i + o] = rate_pose[i, 3:3 + o]
    # Level 4: manipulability.
    J4 = np.zeros((k, n))
    b4 = np.zeros(k)
    w4 = np.zeros(k)
    if manip_on:
        for i in range(k):
            J4[i, nd * i:nd * (i + 1)] = manip_grad[i]
            b4[i] = manip_gain_per_s * manip[i]
            w4[i] = manip_weight
    return (J1, b1, C, d, J3, b3, w3, Jh, bh, wh, Jo, bo, J4, b4, w4, betas, beta_arm,
            min_dist, rcm_error)
