"""Hold: the tracked tip rows again, at weight 1 for an arm an obstacle holds.

When an obstacle holds a tool (``beta_arm = 1``) the tracking level gives its
rows weight ``1 - beta = 0``, and without this level the levels below moved the
trapped tool freely: the manipulability gradient drove it 18 cm deeper, to its
insertion limit.  Here the same rows come back at weight 1 (0 for every other
arm), one level below the blended tracking, so the tip stays on its target in
whatever freedom the avoidance leaves.
"""

from __future__ import annotations

import numpy as np

from app.tasks.base import Task
from app.tasks.tracking import pose_rows_per_arm, pose_value, tracked_rows


class Hold(Task):
    """The tracked rows of every arm, weight 1 where ``beta_arm >= 1``, else 0."""

    name = "hold"

    def n_rows(self, cfg) -> int:  # type: ignore[no-untyped-def]
        return pose_rows_per_arm(cfg) * cfg.n_arms

    def fill(self, cfg, settings, J: np.ndarray, b: np.ndarray,  # type: ignore[no-untyped-def]
             w: np.ndarray) -> None:
        tracked_rows(cfg.J_pose, cfg.rate_pose, 0, pose_rows_per_arm(cfg), cfg.columns.col0,
                     cfg.columns.ncol, cfg.beta_arm, cfg.tracked, 1, J, b, w)

    def value(self, cfg, settings) -> np.ndarray:  # type: ignore[no-untyped-def]
        return pose_value(cfg, 0, pose_rows_per_arm(cfg))
