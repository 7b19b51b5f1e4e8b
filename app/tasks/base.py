"""Small containers shared by tasks and limits."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def vec_norm(v: np.ndarray) -> float:
    """Euclidean norm of a short vector (``np.linalg.norm`` costs ~4 us a call)."""
    return math.sqrt(float(v @ v))


@dataclass
class TaskRows:
    """Least-squares rows ``sum_i weight_i * (J_i @ dq - target_i)**2``.

    Attributes:
        J: (m, n) Jacobian rows over the stacked joint velocities.
        target: (m,) desired task-space rates.
        weight: (m,) non-negative weights (0 makes a row inert).
    """

    J: np.ndarray
    target: np.ndarray
    weight: np.ndarray


@dataclass
class InequalityRows:
    """Inequality rows ``C @ dq <= d`` (a level may relax them with slack).

    Inactive rows carry ``d = +inf`` (:data:`INACTIVE_BOUND`) so problem sizes stay fixed.
    """

    C: np.ndarray
    d: np.ndarray


INACTIVE_BOUND = 1e20
"""Upper bound of an inactive inequality row: proxsuite treats it as infinite, and the
DAQP path maps bounds beyond half of it to DAQP's infinity (:mod:`app.hqp.solver`)."""
