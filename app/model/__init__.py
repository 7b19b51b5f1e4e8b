"""Robot models: pinocchio kinematics of an arm (Panda, UR5, xArm7 or one from a URDF) with
a 3-DOF surgical tool."""

from app.model.robot import ArmModel, ToolGeometry, build_arm_model, panda_description_dir

__all__ = ["ArmModel", "ToolGeometry", "build_arm_model", "panda_description_dir"]
