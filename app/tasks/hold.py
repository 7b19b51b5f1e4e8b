"""Hold: the tracked tip rows again, at weight 1 for an arm an obstacle holds.

When an obstacle holds a tool (``beta_arm = 1``) the tracking level gives its
rows weight ``1 - beta = 0``, and without this level the levels below moved the
trapped tool freely: the manipulability gradient drove it 18 cm deeper, to its
insertion limit.  Here the same rows come back at weight 1 (0 for every other
arm), one level below the blended tracking, so the tip stays on its target in
whatever freedom the avoidance leaves.
"""

from __future__ import annotations

from app.tasks.tracking import Tracking, Weighting


class Hold(Tracking):
    """The tracked rows of every arm, weight 1 where ``beta_arm >= 1``, else 0
    (the same rows and value as :class:`~app.tasks.tracking.Tracking`)."""

    name = "hold"
    weighting = Weighting.HELD
