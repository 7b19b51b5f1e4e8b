"""Tasks of the hierarchy: each gives a residual, its Jacobian and least-squares rows.

A task's rows ask ``J @ dq ~= target`` for the stacked joint velocity ``dq`` of all
arms [rad/s]; ``target`` is a desired task-space rate (units per task).  Every task
is a :class:`~app.tasks.base.Task` subclass in a module of its own.
"""

from app.geometry.pairs import CollisionPair, beta_transition
from app.tasks.avoidance import CollisionAvoidance
from app.tasks.base import Limit, Task, TaskRows
from app.tasks.field_of_view import FieldOfView
from app.tasks.hold import Hold
from app.tasks.manipulability import Manipulability, manipulability, manipulability_gradient
from app.tasks.orientation import Orientation
from app.tasks.pose import PoseTask
from app.tasks.posture import JointCentering
from app.tasks.rcm import Rcm, rcm_error_m, rcm_residual, rcm_rows
from app.tasks.tracking import Tracking, Weighting

__all__ = [
    "CollisionAvoidance",
    "CollisionPair",
    "FieldOfView",
    "Hold",
    "JointCentering",
    "Limit",
    "Manipulability",
    "Orientation",
    "PoseTask",
    "Rcm",
    "Task",
    "TaskRows",
    "Tracking",
    "Weighting",
    "beta_transition",
    "manipulability",
    "manipulability_gradient",
    "rcm_error_m",
    "rcm_residual",
    "rcm_rows",
]
