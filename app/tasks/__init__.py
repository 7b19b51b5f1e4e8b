"""Tasks of the hierarchy: each gives a residual, its Jacobian and least-squares rows.

A task's rows ask ``J @ dq ~= target`` for the stacked joint velocity ``dq`` of all
arms [rad/s]; ``target`` is a desired task-space rate (units per task).
"""

from app.geometry.pairs import CollisionPair, beta_transition
from app.tasks.base import TaskRows
from app.tasks.manipulability import manipulability, manipulability_gradient
from app.tasks.pose import PoseTask
from app.tasks.rcm import RcmTask

__all__ = [
    "CollisionPair",
    "PoseTask",
    "RcmTask",
    "TaskRows",
    "beta_transition",
    "manipulability",
    "manipulability_gradient",
]
