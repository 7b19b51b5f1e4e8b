"""Kinematic state of one arm: refreshed once per cycle by :meth:`ArmState.update`.

Everything a task needs is computed here, once: frame placements ``T_world_*``,
the tool-tip Jacobian in the tip frame (``LOCAL``), and world-aligned Jacobians
of the tool links for point Jacobians (witness points, RCM point).
All Jacobians are restricted to the arm's driven joints
(:attr:`~app.model.robot.ArmModel.n_driven`).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from app.model.robot import ArmModel

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
_LOCAL = pin.ReferenceFrame.LOCAL
_WORLD = pin.ReferenceFrame.WORLD


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


class ArmState:
    """Kinematics of one arm at configuration ``q`` (world frame, SI units).

    Attributes set by :meth:`update`:
        q: joint positions [rad] (``nq`` entries, a copy).
        T_world_tip, T_world_shaft, T_world_wrist, T_world_jaw: frame placements.
        J_tip_local: 6 x n_driven tip Jacobian in the tip frame, rows (v, omega)
            [m/s, rad/s per rad/s].
        J_tip_world: 6 x n_driven spatial (``WORLD``) Jacobian: its columns are the
            joint screw axes.
        J_shaft_lwa, J_wrist_lwa, J_jaw_lwa: 6 x n_driven world-aligned Jacobians at
            those frame origins.
    """

    def __init__(self, arm: ArmModel) -> None:
        self.arm = arm
        self.data = arm.model.createData()
        self.q = arm.neutral()
        self.update(self.q)

    def update(self, q: np.ndarray) -> None:
        """Recompute placements and Jacobians at ``q`` [rad]."""
        model, data, arm = self.arm.model, self.data, self.arm
        self.q = np.array(q, dtype=float)
        pin.computeJointJacobians(model, data, self.q)
        pin.updateFramePlacements(model, data)
        self.T_world_tip = data.oMf[arm.tip_frame]
        self.T_world_shaft = data.oMf[arm.shaft_frame]
        self.T_world_wrist = data.oMf[arm.wrist_frame]
        self.T_world_jaw = data.oMf[arm.jaw_frame]
        n = arm.n_driven
        self.J_tip_local = pin.getFrameJacobian(model, data, arm.tip_frame, _LOCAL)[:, :n]
        self.J_tip_world = pin.getFrameJacobian(model, data, arm.tip_frame, _WORLD)[:, :n]
        self.J_shaft_lwa = pin.getFrameJacobian(model, data, arm.shaft_frame, _LWA)[:, :n]
        self.J_wrist_lwa = pin.getFrameJacobian(model, data, arm.wrist_frame, _LWA)[:, :n]
        self.J_jaw_lwa = pin.getFrameJacobian(model, data, arm.jaw_frame, _LWA)[:, :n]

    def point_jacobian(self, J_frame_lwa: np.ndarray, origin: np.ndarray,
                       point: np.ndarray) -> np.ndarray:
        """3 x n_driven Jacobian of a point rigidly attached to a frame.

        Args:
            J_frame_lwa: 6 x n_driven world-aligned Jacobian of the frame (origin ``origin``).
            origin: frame origin in the world [m].
            point: the body-fixed point, in the world [m].

        Returns:
            ``J`` with ``v_point = J @ dq`` [m/s]: ``v_o + omega x (p - o)``.
        """
        return J_frame_lwa[:3] - skew(point - origin) @ J_frame_lwa[3:]

    @property
    def shaft_axis(self) -> np.ndarray:
        """Unit shaft direction in the world (tool_base z axis)."""
        return self.T_world_shaft.rotation[:, 2]

    @property
    def shaft_origin(self) -> np.ndarray:
        """Shaft start (tool base, at the flange) in the world [m]."""
        return self.T_world_shaft.translation
