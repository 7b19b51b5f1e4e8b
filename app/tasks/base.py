"""The task and limit interfaces of the hierarchy, and the row containers they share."""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings

MAX_RATE_PER_STEP = 0.5
"""Largest fraction of an error a task may remove in one control period."""


def discrete_rate_per_s(gain_per_s: float, dt_s: float) -> float:
    """A task rate that the explicit Euler loop can follow at period ``dt_s``.

    A task row asks its error ``e`` to change at ``-k e``; one step then gives
    ``e+ = (1 - k dt) e``, which overshoots for ``k dt > 1`` and diverges for
    ``k dt > 2`` (the RCM at 200/s went unstable at a 10 ms period: 0.27 mm, and
    5.5 mm at 100 ms).  The rate is therefore capped at :data:`MAX_RATE_PER_STEP`
    ``/ dt``: ``e+ >= e / 2``, monotone and stable at any period.  Below the cap
    the gain is used as given, so at the paper's 1 ms period (cap 500/s) every
    default gain is unchanged.  (The exact discretisation ``(1 - exp(-k dt)) / dt``
    would also be stable, but changes every gain at every period, 9 % at 1 ms for
    200/s.)

    Args:
        gain_per_s: continuous-time rate ``k`` [1/s] (>= 0).
        dt_s: control period [s] (> 0).

    Returns:
        The rate used in the rows [1/s].
    """
    return min(gain_per_s, MAX_RATE_PER_STEP / dt_s)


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


class Task(ABC):
    """An objective of the hierarchy: weighted least-squares rows ``w_i (J_i dq - b_i)^2``.

    A task declares how many rows it has (:meth:`n_rows`, from the arms and pairs
    of the :class:`~app.control.configuration.Configuration`; fixed for the controller's
    life) and fills them each cycle (:meth:`fill`) from the configuration and the
    controller's settings.  Its rows are views into its level's matrices, which the
    level zeroes once: a task writes every entry it may ever write, each cycle.
    :meth:`value` is the task quantity ``s(q)`` whose Jacobian the rows carry
    (``J = ds/dq``); ``tests/core/test_task_jacobians.py`` checks every task's rows
    against finite differences of it.
    """

    name = "task"

    @abstractmethod
    def n_rows(self, cfg: Configuration) -> int:
        """Rows of this task for the configuration's arms and pairs."""

    @abstractmethod
    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        """Write this cycle's rows: ``J`` (m, n), target rates ``b`` (m,), weights ``w`` (m,)."""

    @abstractmethod
    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """The task quantity ``s`` at the configuration's state (``J = ds/dq``)."""


class Limit(ABC):
    """An inequality of the hierarchy: rows ``C dq <= d`` (relaxed with slack in its level).

    Same contract as :class:`Task`; :meth:`value` is ``s(q)`` with ``C = ds/dq``.
    Inactive rows carry ``d =`` :data:`INACTIVE_BOUND`.
    """

    name = "limit"

    @abstractmethod
    def n_rows(self, cfg: Configuration) -> int:
        """Rows of this limit for the configuration's arms and pairs."""

    @abstractmethod
    def fill(self, cfg: Configuration, settings: Settings, C: np.ndarray,
             d: np.ndarray) -> None:
        """Write this cycle's rows: ``C`` (m, n) and bounds ``d`` (m,)."""

    @abstractmethod
    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """The limited quantity ``s`` at the configuration's state (``C = ds/dq``)."""
