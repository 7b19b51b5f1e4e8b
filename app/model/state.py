"""Kinematic state of one arm: refreshed once per cycle by :meth:`ArmState.update`.

Everything a task needs is computed here, once: frame placements ``T_world_*``,
the tool-tip Jacobian in the tip frame (``LOCAL``), and world-aligned Jacobians
of the tool links for point Jacobians (witness points, RCM point).
All Jacobians are restricted to the arm's driven joints
(:attr:`~app.model.robot.ArmModel.n_driven`).

The numbers come from the compiled kinematics (:mod:`app.model.kinematics`), which
pinocchio's model defines and tests check against pinocchio.  An arm state either
owns a one-arm stack (:meth:`ArmState.update` computes it) or is row ``row`` of a
stack shared by all arms that someone else updates once a cycle
(:class:`~app.control.configuration.Configuration`), after which :meth:`ArmState.read`
takes the row's joint positions.  The Jacobians are views into the stack: they hold this
cycle's values until the next update.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numba import njit

from app.model.kinematics import JAW, SHAFT, TIP, WRIST, ChainTables, StackedKinematics
from app.model.robot import ArmModel


@njit(cache=True)
def euler_step(q: np.ndarray, dq: np.ndarray, dt_s: float) -> np.ndarray:
    """``q + dq dt`` on the first ``len(dq)`` joints (the driven ones), the others
    copied [rad]: numpy's ``q[:n] += dq * dt`` to the last bit (the product rounded,
    then the sum), in one call instead of four."""
    out = q.copy()
    for i in range(dq.shape[0]):
        out[i] = q[i] + dq[i] * dt_s
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def chain_tables(arm: ArmModel) -> ChainTables:
    """The compiled kinematics' tables of ``arm`` (its shaft, wrist, jaw and tip frames)."""
    return ChainTables.of(arm.model, (arm.shaft_frame, arm.wrist_frame, arm.jaw_frame,
                                      arm.tip_frame), arm.n_driven, arm.name)


class ArmState:
    """Kinematics of one arm at configuration ``q`` (world frame, SI units).

    Args:
        arm: the arm model.
        stack, row: a stack of several arms' kinematics that is updated elsewhere, and
            this arm's row in it (default: a stack of its own, updated by :meth:`update`).

    Attributes set by :meth:`update` (or :meth:`read`):
        q: joint positions [rad] (``nq`` entries, a copy).
        T_world_tip, T_world_shaft, T_world_wrist, T_world_jaw: frame placements.
        J_tip_local: 6 x n_driven tip Jacobian in the tip frame, rows (v, omega)
            [m/s, rad/s per rad/s].
        J_tip_world: 6 x n_driven spatial (``WORLD``) Jacobian: its columns are the
            joint screw axes.
        J_shaft_lwa, J_wrist_lwa, J_jaw_lwa: 6 x n_driven world-aligned Jacobians at
            those frame origins.
    """

    def __init__(self, arm: ArmModel, stack: StackedKinematics | None = None,
                 row: int = 0) -> None:
        self.arm = arm
        self.stack = StackedKinematics([chain_tables(arm)]) if stack is None else stack
        self.row = row
        self._T: list[pin.SE3 | None] = [None] * 4
        self.q = arm.neutral()
        # Views of this arm's row of the stack (the stack's arrays are written in place).
        st, n = self.stack, arm.n_driven
        self.J_tip_local = st.J_tip_local[row, :, :n]
        self.J_tip_world = st.J_tip_world[row, :, :n]
        self.J_shaft_lwa = st.J_lwa[row, SHAFT, :, :n]
        self.J_wrist_lwa = st.J_lwa[row, WRIST, :, :n]
        self.J_jaw_lwa = st.J_lwa[row, JAW, :, :n]
        if stack is None:
            self.update(self.q)

    def update(self, q: np.ndarray) -> None:
        """Recompute placements and Jacobians at ``q`` [rad].

        In a shared stack this recomputes every arm of it (the others at the joint
        positions they were last computed at, so their values do not change)."""
        qa = np.array(q, dtype=float)
        if qa.shape != (self.arm.nq,):
            raise ValueError(f"q of {self.arm.name}: shape {qa.shape}, expected ({self.arm.nq},)")
        self.stack.q[self.row, :len(qa)] = qa
        self.stack.update(self.stack.q)
        self.read(qa)

    def read(self, q: np.ndarray) -> None:
        """Take this state's row of the (just updated) stack as computed at ``q``
        (its Jacobians are views of the row: they follow by themselves)."""
        self.q = q
        self._T = [None] * 4

    def _placement(self, f: int) -> pin.SE3:
        T = self._T[f]
        if T is None:
            T = self._T[f] = pin.SE3(self.stack.R[self.row, f].copy(),
                                     self.stack.p[self.row, f].copy())
        return T

    @property
    def T_world_tip(self) -> pin.SE3:
        return self._placement(TIP)

    @property
    def T_world_shaft(self) -> pin.SE3:
        return self._placement(SHAFT)

    @property
    def T_world_wrist(self) -> pin.SE3:
        return self._placement(WRIST)

    @property
    def T_world_jaw(self) -> pin.SE3:
        return self._placement(JAW)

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
        return self.stack.R[self.row, SHAFT, :, 2]

    @property
    def shaft_origin(self) -> np.ndarray:
        """Shaft start (tool base, at the flange) in the world [m]."""
        return self.stack.p[self.row, SHAFT]
