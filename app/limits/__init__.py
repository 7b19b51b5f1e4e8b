"""Inequalities of the hierarchy: joint limits (box) and the collision velocity damper."""

from app.limits.insertion import InsertionLimits
from app.limits.joint_limits import JointLimits, joint_velocity_bounds
from app.limits.velocity_damper import VelocityDamper, damper_bound

__all__ = ["InsertionLimits", "JointLimits", "VelocityDamper", "damper_bound",
           "joint_velocity_bounds"]
