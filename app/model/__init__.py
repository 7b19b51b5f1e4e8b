"""Robot models: pinocchio kinematics of an arm (Panda or UR5) with a 3-DOF surgical tool."""

from app.model.robot import ArmModel, ToolGeometry, build_arm_model, panda_description_dir

__all__ = ["ArmModel", "ToolGeometry", "build_arm_model", "panda_description_dir"]
