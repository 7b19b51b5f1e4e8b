"""Collision avoidance rows, blended with tracking at the same level (paper eq. 13).

One row per collision pair: the distance rate ``d_dot = J dq + d_dot_ext``
(:mod:`app.geometry.pairs`) asked to be ``k (d_a - d)`` -- push the pair out
to the activation distance ``d_a`` at the rate ``k`` [1/s] -- with weight
``w_c beta`` (``beta`` the pair's transition gain, 0 beyond ``d_a``, 1 at the
safety distance).  The requested separation rate is clipped to
:data:`MAX_SEPARATION_M_S` either way.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.tasks.base import Task

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings

MAX_SEPARATION_M_S = 2.0
"""No collision row asks a pair to separate faster than this [m/s] (twice the fastest
accepted obstacle speed): a deep penetration must not turn into an astronomically
large rate (a 1e100 m sphere gave bounds of -1e101 and round-off broke the RCM)."""


@njit(cache=True)
def _avoidance_rows(J_pairs: np.ndarray, dist_m: np.ndarray, d_dot_ext: np.ndarray,
                    betas: np.ndarray, activation_m: np.ndarray, gain_per_s: float,
                    weight: float,
                    J: np.ndarray, b: np.ndarray, w: np.ndarray) -> None:
    for p in range(dist_m.shape[0]):
        J[p] = J_pairs[p]
        b[p] = min(max(gain_per_s * (activation_m[p] - dist_m[p]) - d_dot_ext[p],
                       -MAX_SEPARATION_M_S), MAX_SEPARATION_M_S)
        w[p] = weight * betas[p]


class CollisionAvoidance(Task):
    """One row per collision pair (arm-obstacle and tool-tool), weight ``w_c beta``."""

    name = "collision"

    def n_rows(self, cfg: Configuration) -> int:
        return cfg.n_pairs

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        batch = cfg.pair_batch
        if cfg.n_pairs:
            _avoidance_rows(batch.J, batch.distance_m, batch.d_dot_ext, cfg.betas,
                            settings.activation_m,
                            settings.collision_rate_per_s, settings.tasks.collision_weight,
                            J, b, w)

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Every pair's distance [m]."""
        return cfg.pair_batch.distance_m.copy()
