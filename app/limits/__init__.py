"""Inequalities of the hierarchy: joint limits (box) and the collision velocity damper."""

from app.limits.joint_limits import joint_velocity_bounds
from app.limits.velocity_damper import damper_bound, damper_bounds

__all__ = ["damper_bound", "damper_bounds", "joint_velocity_bounds"]
