"""Tip orientation below its position (``tasks.tracking = "position_first"`` only).

In one 6D task an orientation beyond the wrist's range costs tip position (240 mm
for a 146 deg twist); as its own level below the position the orientation error
is minimised in whatever freedom the position leaves (:mod:`app.tasks.pose`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from app.tasks.base import Task
from app.tasks.tracking import Weighting, pose_value, tracked_rows

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings


class Orientation(Task):
    """Every arm's three orientation rows (rows 3-5 of the position-first pose rows)."""

    name = "orientation"

    def n_rows(self, cfg: Configuration) -> int:
        if not cfg.position_first:
            raise ValueError("the orientation task needs position-first tracking")
        return 3 * cfg.n_arms

    def fill(self, cfg: Configuration, settings: Settings, J: np.ndarray, b: np.ndarray,
             w: np.ndarray) -> None:
        tracked_rows(cfg.J_pose, cfg.rate_pose, 3, 3, cfg.columns.col0, cfg.columns.ncol,
                     cfg.beta_arm, cfg.tracked, int(Weighting.FULL), J, b, w)

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        return pose_value(cfg, 3, 3)
