"""The controller's default hierarchy as data: its levels, their tasks and limits, for
a task configuration (the priorities are those of :mod:`app.control.controller`'s
docstring)."""

from __future__ import annotations

from app.control.hierarchy import Level
from app.control.settings import CameraConfig, TaskConfig
from app.limits.insertion import InsertionLimits
from app.limits.velocity_damper import VelocityDamper
from app.tasks.avoidance import CollisionAvoidance
from app.tasks.field_of_view import FieldOfView
from app.tasks.hold import Hold
from app.tasks.manipulability import Manipulability
from app.tasks.orientation import Orientation
from app.tasks.posture import JointCentering
from app.tasks.rcm import Rcm
from app.tasks.tracking import Tracking


def default_levels(tasks: TaskConfig, cameras: list[CameraConfig] | None = None
                   ) -> list[Level]:
    """The hierarchy of :mod:`app.control.controller`'s docstring for the configuration
    ``tasks``.

    ``tasks.rcm_rows``, ``tasks.tracking`` and ``tasks.joint_centering`` shape it;
    every other switch and gain is read each cycle
    (:meth:`app.control.controller.HqpController.configure`).
    Camera arms (``cameras``) get the field-of-view task at the tracking level
    instead of tracking a target.
    """
    damping = tasks.damping
    levels = [
        Level("rcm", [Rcm(tasks.rcm_rows)], damping=damping),
        # Safety rows: one damper per pair, then two insertion limits per arm.  The
        # level exists whatever is switched on, so that switches never change sizes.
        Level("safety", limits=[VelocityDamper(), InsertionLimits()], damping=damping,
              slack_weight=1.0),
        Level("tracking", [Tracking(), CollisionAvoidance()]
              + ([FieldOfView(cameras)] if cameras else []), damping=damping),
        Level("hold", [Hold()], damping=damping),
    ]
    if tasks.tracking == "position_first":
        levels.append(Level("orientation", [Orientation()], damping=damping))
    last: list = [Manipulability()]
    if tasks.joint_centering:
        last.append(JointCentering())
    # The lowest level regularises (its target rate is rarely reachable): when its step
    # leaves the box it is scaled into it, not solved by a QP (LevelSpec.scaled).  As a
    # QP it pushed joints onto their velocity limits, so that the next cycles' task
    # levels needed QPs too (8 000 cycles of the soak's random drags, run headless:
    # 1.39 QP calls a cycle with the QP, 0.95 with scaling).
    levels.append(Level("manipulability", last, damping=max(damping, 1e-4),
                        scaled=not tasks.manipulability_qp))
    return levels
