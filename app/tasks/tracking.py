"""Tip tracking at the blended level: weight ``1 - beta_arm`` per arm.

The rows are each arm's tip-pose rows (:class:`app.tasks.pose.PoseTask`, built
by the compiled assembly, :mod:`app.control.assembly`): the tip *position* (3
rows, ``tasks.tracking = "position_first"``) or the paper's 6D pose (6 rows,
``"6d"``).  Their weight ``1 - beta_arm`` (``beta_arm`` the largest transition
gain of the arm's collision pairs) hands the arm over to collision avoidance as
an obstacle approaches: the paper's smooth priority transition.
"""

from __future__ import annotations

from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin
from numba import njit

from app.tasks.base import Task

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


class Weighting(IntEnum):
    """How :func:`tracked_rows` weights each arm's rows (times ``tracked[i]``)."""

    BLENDED = 0
    """``1 - beta_arm``: the paper's smooth hand-over to collision avoidance."""
    HELD = 1
    """1 for an arm an obstacle holds (``beta_arm >= 1``), else 0 (:mod:`app.tasks.hold`)."""
    FULL = 2
    """1 for every arm (:mod:`app.tasks.orientation`)."""


_BLENDED = int(Weighting.BLENDED)
_HELD = int(Weighting.HELD)


def pose_rows_per_arm(cfg: Configuration) -> int:
    """Tracked rows per arm: 3 (position first) or 6 (6D)."""
    return 3 if cfg.position_first else 6


def pose_value(cfg: Configuration, first: int, rows: int) -> np.ndarray:
    """The quantity whose Jacobian the pose rows ``first : first + rows`` carry, per arm:
    the tip position in the world [m] (position-first rows 0-2), ``-log3(R^T R_des)``
    (position-first rows 3-5) or ``-log6(X^-1 X_des)`` (6D) [m, rad]
    (:mod:`app.tasks.pose`: ``de/dq = -J``)."""
    out = []
    for st, tg in zip(cfg.states, cfg.targets, strict=True):
        if cfg.position_first:
            s = np.concatenate([st.T_world_tip.translation,
                                -pin.log3(st.T_world_tip.rotation.T @ tg.T_world_target.rotation)])
        else:
            s = -pin.log6(st.T_world_tip.actInv(tg.T_world_target)).vector
        out.append(s[first:first + rows])
    return np.concatenate(out)


@njit(cache=True)
def tracked_rows(J_pose: np.ndarray, rate_pose: np.ndarray, first: int, rows: int,
                 col0: np.ndarray, ncol: np.ndarray, beta_arm: np.ndarray, tracked: np.ndarray,
                 weighting: int, J: np.ndarray, b: np.ndarray, w: np.ndarray) -> None:
    """Pose rows ``first : first + rows`` of every arm into its rows and columns, weighted
    as ``weighting`` (a :class:`Weighting`) says, times ``tracked[i]`` (0 for an arm that
    another task drives)."""
    for i in range(J_pose.shape[0]):
        c0 = col0[i]
        if weighting == _BLENDED:
            wi = 1.0 - beta_arm[i]
        elif weighting == _HELD:
            wi = 1.0 if beta_arm[i] >= 1.0 else 0.0
        else:
            wi = 1.0
        wi *= tracked[i]
        for r in range(rows):
            for j in range(ncol[i]):
                J[rows * i + r, c0 + j] = J_pose[i, first + r, j]
            b[rows * i + r] = rate_pose[i, first + r]
            w[rows * i + r] = wi


class Tracking(Task):
    """Every arm's tracked tip rows, weight ``1 - beta_arm``."""

    name = "tracking"
    weighting = Weighting.BLENDED
    """How :func:`tracked_rows` weights the rows."""

    def n_rows(self, cfg: Configuration) -> int:
        return pose_rows_per_arm(cfg) * cfg.n_arms

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        tracked_rows(cfg.J_pose, cfg.rate_pose, 0, pose_rows_per_arm(cfg), cfg.columns.col0,
                     cfg.columns.ncol, cfg.beta_arm, cfg.tracked, int(self.weighting), J, b, w)

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        return pose_value(cfg, 0, pose_rows_per_arm(cfg))
