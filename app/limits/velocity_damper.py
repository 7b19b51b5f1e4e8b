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

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.tasks.avoidance import MAX_SEPARATION_M_S
from app.tasks.base import INACTIVE_BOUND, Limit

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


def damper_bound(distance_m: float, d_dot_ext: float, safety_m: float, influence_m: float,
                 xi_m_s: float) -> float:
    """Right-hand side of ``-J dq <= bound``; :data:`INACTIVE_BOUND` outside ``d_i``."""
    if distance_m >= influence_m:
        return INACTIVE_BOUND
    return _active_bound(float(distance_m), float(d_dot_ext), float(safety_m),
                         float(influence_m), float(xi_m_s))


@njit(cache=True, error_model="numpy")
def _active_bound(distance_m: float, d_dot_ext: float, safety_m: float, influence_m: float,
                  xi_m_s: float) -> float:
    """The damper row's bound [m/s] inside the influence distance (module docstring)."""
    return xi_m_s * (distance_m - safety_m) / (influence_m - safety_m) + d_dot_ext


@njit(cache=True, error_model="numpy")
def _damper_rows(J_pairs: np.ndarray, dist_m: np.ndarray, d_dot_ext: np.ndarray,
                 pair_on: np.ndarray, on: bool, safety_m: np.ndarray, influence_m: np.ndarray,
                 xi_m_s: float, max_separation_m_s: float, C: np.ndarray,
                 d: np.ndarray) -> None:
    for p in range(dist_m.shape[0]):
        C[p] = -J_pairs[p]
        if not (on and pair_on[p]) or not dist_m[p] < influence_m[p]:
            d[p] = INACTIVE_BOUND
        else:
            d[p] = max(_active_bound(dist_m[p], d_dot_ext[p], safety_m[p], influence_m[p],
                                     xi_m_s), -max_separation_m_s)


class VelocityDamper(Limit):
    """One damper row per collision pair, ``-J dq <= bound`` (module docstring).

    The hard safety layer: on whenever ``tasks.collision_damper`` is, whatever the
    soft avoidance switch says.  The bound never asks a pair to separate faster
    than :data:`app.tasks.avoidance.MAX_SEPARATION_M_S`.
    """

    name = "velocity_damper"

    def n_rows(self, cfg: Configuration) -> int:
        return cfg.n_pairs

    def fill(self, cfg: Configuration, settings: Settings, C: np.ndarray,
             d: np.ndarray) -> None:
        if not cfg.n_pairs:
            return
        batch = cfg.pair_batch
        _damper_rows(batch.J, batch.distance_m, batch.d_dot_ext, settings.pair_on,
                     settings.tasks.collision_damper, settings.safety_m,
                     settings.influence_m, settings.damper_xi_m_s, MAX_SEPARATION_M_S, C, d)

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Minus every pair's distance [m] (the rows are ``-J``)."""
        return -cfg.pair_batch.distance_m
