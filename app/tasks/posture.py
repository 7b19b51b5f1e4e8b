"""Joint centering: a posture task that keeps every driven joint near the middle of its range.

For joint ``j`` with limits ``[q-, q+]``, middle ``c = (q- + q+) / 2`` and half
range ``h = (q+ - q-) / 2``, the normalised offset ``s_j = (q_j - c) / h`` is 0 at
the middle and +-1 at the limits.  Its row asks ``ds_j/dt = dq_j / h = -k s_j``
(exponential return at the rate ``k`` [1/s]) at weight
``tasks.joint_centering_weight``: joints with a wide range (the UR5's +-2 pi) are
centred gently, those with a narrow one more firmly, in the same units.  It sits
at the lowest level with the manipulability, where only the freedom every other
task leaves is used; ``tasks.joint_centering`` switches it on (off by default,
so the paper's hierarchy is unchanged).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.tasks.base import Task

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


@njit(cache=True)
def _centering_rows(q: np.ndarray, middle: np.ndarray, half: np.ndarray, gain_per_s: float,
                    weight: float, J: np.ndarray, b: np.ndarray, w: np.ndarray) -> None:
    for j in range(q.shape[0]):
        J[j, j] = 1.0 / half[j]
        b[j] = -gain_per_s * (q[j] - middle[j]) / half[j]
        w[j] = weight


class JointCentering(Task):
    """One row per driven joint of every arm (the stacked ``dq``'s order)."""

    name = "joint_centering"

    def __init__(self) -> None:
        self._middle = np.zeros(0)
        self._half = np.ones(0)

    def n_rows(self, cfg: Configuration) -> int:
        lower = np.concatenate([a.q_lower[:a.n_driven] for a in cfg.arms])
        upper = np.concatenate([a.q_upper[:a.n_driven] for a in cfg.arms])
        self._middle = 0.5 * (lower + upper)
        self._half = np.maximum(0.5 * (upper - lower), 1e-6)
        return cfg.n

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        _centering_rows(cfg.q_driven, self._middle, self._half, settings.centering_rate_per_s,
                        settings.tasks.joint_centering_weight, J, b, w)

    @property
    def middle(self) -> np.ndarray:
        """Middle of every driven joint's range [rad or m] (set by :meth:`n_rows`)."""
        return self._middle

    @property
    def half(self) -> np.ndarray:
        """Half of every driven joint's range [rad or m] (at least 1e-6)."""
        return self._half

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Normalised joint offsets from the middle of their ranges (unitless)."""
        return (cfg.q_driven - self._middle) / self._half
