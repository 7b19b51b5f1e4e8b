"""Velocity damper: a hard-safety inequality on each collision distance.

For a pair at distance ``d`` inside the influence distance ``d_i`` the distance
may shrink no faster than it approaches the safety distance ``d_s``
(Faverjon-Tournassoud damper)::

    d_dot >= -xi (d - d_s) / (d_i - d_s)         [m/s]

With ``d_dot = J dq + d_dot_ext`` (``d_dot_ext`` from obstacle motion) this is
the row ``-J dq <= xi (d - d_s) / (d_i - d_s) + d_dot_ext``.  Below ``d_s`` the
right-hand side turns negative and the row asks the pair to separate.  In
discrete time ``d`` then converges to ``d_s`` from above at the rate
``xi / (d_i - d_s)`` [1/s], which must stay below ``1 / dt``.
"""

from __future__ import annotations

import numpy as np

from app.tasks.base import INACTIVE_BOUND


def damper_bounds(distance_m: np.ndarray, d_dot_ext: np.ndarray, safety_m: float,
                  influence_m: float, xi_m_s: float) -> np.ndarray:
    """:func:`damper_bound` for arrays of pairs (one row each)."""
    active = xi_m_s * (distance_m - safety_m) / (influence_m - safety_m) + d_dot_ext
    return np.where(distance_m < influence_m, active, INACTIVE_BOUND)


def damper_bound(distance_m: float, d_dot_ext: float, safety_m: float, influence_m: float,
                 xi_m_s: float) -> float:
    """Right-hand side of ``-J dq <= bound``; :data:`INACTIVE_BOUND` outside ``d_i``."""
    if distance_m >= influence_m:
        return INACTIVE_BOUND
    return xi_m_s * (distance_m - safety_m) / (influence_m - safety_m) + d_dot_ext
