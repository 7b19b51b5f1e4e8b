"""Compiled forward kinematics and frame Jacobians of every arm in one call.

The tables come from each arm's pinocchio model (the source of every model, see
:mod:`app.model.robot`): for every joint its parent, type, axis, placement in the
parent joint's frame and its index in ``q``; for the four tool frames the cycle reads
(shaft, wrist, jaw, tip: :data:`FRAMES`) the parent joint and the placement in it.
:func:`_forward` then does what ``pinocchio.computeJointJacobians`` +
``updateFramePlacements`` + ``getFrameJacobian`` do for those frames, in the same
order of operations, for all arms at once and without allocating.
``tests/core/test_kinematics.py`` holds it to pinocchio within 1e-12 for every arm model at
random configurations.

Supported joints: revolute and prismatic about a joint-frame axis (``RX``, ``RY``,
``RZ``, ``PX``, ``PY``, ``PZ`` and their unaligned forms).  Any other joint type
(free-flyer, spherical, planar, continuous ``RUB*``, mimic) is a
:class:`~app.errors.ModelError` naming the joint.

Conventions (as pinocchio's): ``J_lwa`` is the frame's Jacobian in the
``LOCAL_WORLD_ALIGNED`` frame (rows: linear velocity of the frame origin, then
angular velocity, both in world axes); ``J_local`` the same in the frame's own axes;
``J_world`` the spatial (``WORLD``) Jacobian, whose columns are the joint screws at the
world origin.  Only the driven columns (``n_driven``) are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

from app.errors import ModelError

FRAMES = ("shaft", "wrist", "jaw", "tip")
"""The tool frames computed each cycle, in this order (the first three carry the
collision capsules)."""
SHAFT, WRIST, JAW, TIP = range(4)

_REVOLUTE_X, _REVOLUTE_Y, _REVOLUTE_Z, _REVOLUTE_AXIS = 0, 1, 2, 3
_PRISMATIC_X, _PRISMATIC_Y, _PRISMATIC_Z, _PRISMATIC_AXIS = 4, 5, 6, 7
_JOINT_TYPES = {
    "JointModelRX": (_REVOLUTE_X, (1.0, 0.0, 0.0)),
    "JointModelRY": (_REVOLUTE_Y, (0.0, 1.0, 0.0)),
    "JointModelRZ": (_REVOLUTE_Z, (0.0, 0.0, 1.0)),
    "JointModelRevoluteUnaligned": (_REVOLUTE_AXIS, None),
    "JointModelPX": (_PRISMATIC_X, (1.0, 0.0, 0.0)),
    "JointModelPY": (_PRISMATIC_Y, (0.0, 1.0, 0.0)),
    "JointModelPZ": (_PRISMATIC_Z, (0.0, 0.0, 1.0)),
    "JointModelPrismaticUnaligned": (_PRISMATIC_AXIS, None),
}


@dataclass(frozen=True)
class ChainTables:
    """One arm's kinematic tables, read from its pinocchio model.

    Attributes:
        n_joints: joints including pinocchio's universe joint 0.
        parent, kind, iq: (n_joints,) parent joint, joint type code, index in ``q``.
        axis: (n_joints, 3) unit joint axis in the joint frame.
        R_place, p_place: (n_joints, 3, 3), (n_joints, 3) joint placement in the
            parent joint frame [m].
        frame_joint, R_frame, p_frame: the :data:`FRAMES`' parent joints and
            placements in them.
        n_driven: driven columns kept in the Jacobians.
    """

    n_joints: int
    parent: np.ndarray
    kind: np.ndarray
    iq: np.ndarray
    axis: np.ndarray
    R_place: np.ndarray
    p_place: np.ndarray
    frame_joint: np.ndarray
    R_frame: np.ndarray
    p_frame: np.ndarray
    n_driven: int

    @staticmethod
    def of(model: pin.Model, frame_ids: tuple[int, int, int, int], n_driven: int,
           label: str = "arm") -> ChainTables:
        """Tables of ``model`` for the frames ``frame_ids`` (shaft, wrist, jaw, tip)."""
        nj = int(model.njoints)
        parent = np.zeros(nj, np.int64)
        kind = np.zeros(nj, np.int64)
        iq = np.zeros(nj, np.int64)
        axis = np.zeros((nj, 3))
        R_place = np.tile(np.eye(3), (nj, 1, 1))
        p_place = np.zeros((nj, 3))
        if model.nq != model.nv:
            raise ModelError(f"{label}: nq {model.nq} != nv {model.nv}: only revolute and "
                             "prismatic joints are supported")
        for j in range(1, nj):
            jm = model.joints[j]
            name = jm.shortname()
            if name not in _JOINT_TYPES:
                raise ModelError(f"{label}: joint '{model.names[j]}' is a {name}; only "
                                 "revolute and prismatic joints are supported")
            code, aligned = _JOINT_TYPES[name]
            parent[j] = model.parents[j]
            kind[j] = code
            iq[j] = jm.idx_q
            axis[j] = (aligned if aligned is not None
                       else np.asarray(jm.extract().axis, float).ravel())
            R_place[j] = model.jointPlacements[j].rotation
            p_place[j] = model.jointPlacements[j].translation
        frames = [model.frames[f] for f in frame_ids]
        return ChainTables(
            nj, parent, kind, iq, axis, R_place, p_place,
            np.array([f.parentJoint for f in frames], np.int64),
            np.array([f.placement.rotation for f in frames]),
            np.array([f.placement.translation for f in frames]), int(n_driven))


class StackedKinematics:
    """The :data:`FRAMES` of ``k`` arms: placements and Jacobians, refreshed by one
    compiled call (:meth:`update`).

    Attributes (written by :meth:`update`, arm ``i`` first):
        R, p: (k, 4, 3, 3), (k, 4, 3) frame placements ``T_world_frame`` [m].
        J_lwa: (k, 4, 6, W) world-aligned frame Jacobians, zero beyond an arm's
            ``n_driven`` columns (``W`` the widest arm).
        J_tip_local, J_tip_world: (k, 6, W) the tip's ``LOCAL`` and ``WORLD`` Jacobians.
    """

    def __init__(self, tables: list[ChainTables]) -> None:
        k = len(tables)
        nj = max((t.n_joints for t in tables), default=1)
        self.width = max((t.n_driven for t in tables), default=0)
        self.n_joints = np.array([t.n_joints for t in tables], np.int64)
        self.n_driven = np.array([t.n_driven for t in tables], np.int64)
        self.parent = np.zeros((k, nj), np.int64)
        self.kind = np.zeros((k, nj), np.int64)
        self.iq = np.zeros((k, nj), np.int64)
        self.axis = np.zeros((k, nj, 3))
        self.R_place = np.tile(np.eye(3), (k, nj, 1, 1))
        self.p_place = np.zeros((k, nj, 3))
        self.frame_joint = np.zeros((k, 4), np.int64)
        self.R_frame = np.zeros((k, 4, 3, 3))
        self.p_frame = np.zeros((k, 4, 3))
        for i, t in enumerate(tables):
            n = t.n_joints
            self.parent[i, :n] = t.parent
            self.kind[i, :n] = t.kind
            self.iq[i, :n] = t.iq
            self.axis[i, :n] = t.axis
            self.R_place[i, :n] = t.R_place
            self.p_place[i, :n] = t.p_place
            self.frame_joint[i] = t.frame_joint
            self.R_frame[i] = t.R_frame
            self.p_frame[i] = t.p_frame
        self.nq_max = max((int(t.iq.max(initial=0)) + 1 for t in tables), default=1)
        self.q = np.zeros((k, self.nq_max))
        self.R = np.zeros((k, 4, 3, 3))
        self.p = np.zeros((k, 4, 3))
        self.J_lwa = np.zeros((k, 4, 6, self.width))
        self.J_tip_local = np.zeros((k, 6, self.width))
        self.J_tip_world = np.zeros((k, 6, self.width))
        self._Rj = np.zeros((k, nj, 3, 3))
        self._pj = np.zeros((k, nj, 3))
        self._wj = np.zeros((k, nj, 3))
        self._arrays = (self.n_joints, self.n_driven, self.parent, self.kind, self.iq,
                        self.axis, self.R_place, self.p_place, self.frame_joint, self.R_frame,
                        self.p_frame, self._Rj, self._pj, self._wj, self.R, self.p, self.J_lwa,
                        self.J_tip_local, self.J_tip_world)

    def update(self, q: np.ndarray) -> None:
        """Every frame and Jacobian at ``q`` ((k, nq_max) joint positions [rad or m])."""
        _forward(q, *self._arrays)

    def forward_arrays(self) -> tuple[np.ndarray, ...]:
        """:func:`_forward`'s arrays after the joint positions: the chain tables, the
        scratch and the outputs (kept for the stack's lifetime)."""
        return self._arrays


@njit(cache=True)
def _joint_motion(kind: int, a: np.ndarray, x: float, R: np.ndarray, t: np.ndarray) -> None:
    """The joint's own motion ``M(q)`` at coordinate ``x``: rotation ``R``, translation ``t``."""
    for r in range(3):
        t[r] = 0.0
        for c in range(3):
            R[r, c] = 1.0 if r == c else 0.0
    if kind <= _REVOLUTE_AXIS:
        c, s = np.cos(x), np.sin(x)
        if kind == _REVOLUTE_X:
            R[1, 1], R[1, 2], R[2, 1], R[2, 2] = c, -s, s, c
        elif kind == _REVOLUTE_Y:
            R[0, 0], R[0, 2], R[2, 0], R[2, 2] = c, s, -s, c
        elif kind == _REVOLUTE_Z:
            R[0, 0], R[0, 1], R[1, 0], R[1, 1] = c, -s, s, c
        else:  # R = c I + s [a]x + (1 - c) a a^T
            v = 1.0 - c
            R[0, 0] = c + v * a[0] * a[0]
            R[1, 1] = c + v * a[1] * a[1]
            R[2, 2] = c + v * a[2] * a[2]
            R[0, 1] = v * a[0] * a[1] - s * a[2]
            R[1, 0] = v * a[0] * a[1] + s * a[2]
            R[0, 2] = v * a[0] * a[2] + s * a[1]
            R[2, 0] = v * a[0] * a[2] - s * a[1]
            R[1, 2] = v * a[1] * a[2] - s * a[0]
            R[2, 1] = v * a[1] * a[2] + s * a[0]
    else:
        for r in range(3):
            t[r] = a[r] * x


@njit(cache=True)
def _forward(q: np.ndarray, n_joints: np.ndarray, n_driven: np.ndarray, parent: np.ndarray,
             kind: np.ndarray, iq: np.ndarray, axis: np.ndarray, R_place: np.ndarray,
             p_place: np.ndarray, frame_joint: np.ndarray, R_frame: np.ndarray,
             p_frame: np.ndarray, Rj: np.ndarray, pj: np.ndarray, wj: np.ndarray,
             R_out: np.ndarray, p_out: np.ndarray, J_lwa: np.ndarray, J_local: np.ndarray,
             J_world: np.ndarray) -> None:
    """Joint placements ``oMi = oMi[parent] * (placement * M(q))``, the frames'
    ``oMf = oMi[parent] * placement`` and their Jacobians, for every arm.

    Written with scalar indexing only (no array views: each view costs a reference
    count update, which made this kernel 3x slower)."""
    Rm = np.empty((3, 3))
    tm = np.empty(3)
    Rl = np.empty((3, 3))
    pl = np.empty(3)
    W = J_lwa.shape[3]
    for i in range(q.shape[0]):
        for r in range(3):
            pj[i, 0, r] = 0.0
            for c in range(3):
                Rj[i, 0, r, c] = 1.0 if r == c else 0.0
        for j in range(1, n_joints[i]):
            _joint_motion(kind[i, j], axis[i, j], q[i, iq[i, j]], Rm, tm)
            for r in range(3):  # liMi = placement * M(q)
                acc = p_place[i, j, r]
                for c in range(3):
                    acc += R_place[i, j, r, c] * tm[c]
                    Rl[r, c] = (R_place[i, j, r, 0] * Rm[0, c] + R_place[i, j, r, 1] * Rm[1, c]
                                + R_place[i, j, r, 2] * Rm[2, c])
                pl[r] = acc
            par = parent[i, j]
            for r in range(3):  # oMi = oMi[parent] * liMi
                acc = pj[i, par, r]
                for c in range(3):
                    acc += Rj[i, par, r, c] * pl[c]
                    Rj[i, j, r, c] = (Rj[i, par, r, 0] * Rl[0, c] + Rj[i, par, r, 1] * Rl[1, c]
                                      + Rj[i, par, r, 2] * Rl[2, c])
                pj[i, j, r] = acc
            for r in range(3):
                wj[i, j, r] = (Rj[i, j, r, 0] * axis[i, j, 0] + Rj[i, j, r, 1] * axis[i, j, 1]
                               + Rj[i, j, r, 2] * axis[i, j, 2])
        nd = n_driven[i]
        for f in range(R_out.shape[1]):
            fj = frame_joint[i, f]
            for r in range(3):  # oMf = oMi[parent] * placement
                acc = pj[i, fj, r]
                for c in range(3):
                    acc += Rj[i, fj, r, c] * p_frame[i, f, c]
                    R_out[i, f, r, c] = (Rj[i, fj, r, 0] * R_frame[i, f, 0, c]
                                         + Rj[i, fj, r, 1] * R_frame[i, f, 1, c]
                                         + Rj[i, fj, r, 2] * R_frame[i, f, 2, c])
                p_out[i, f, r] = acc
            tip = f == TIP
            for r in range(6):
                for c in range(W):
                    J_lwa[i, f, r, c] = 0.0
                    if tip:
                        J_world[i, r, c] = 0.0
            ox, oy, oz = p_out[i, f, 0], p_out[i, f, 1], p_out[i, f, 2]
            j = fj
            while j > 0:
                col = iq[i, j]
                if col < nd:
                    w0, w1, w2 = wj[i, j, 0], wj[i, j, 1], wj[i, j, 2]
                    if kind[i, j] <= _REVOLUTE_AXIS:
                        px, py, pz = pj[i, j, 0], pj[i, j, 1], pj[i, j, 2]
                        dx, dy, dz = ox - px, oy - py, oz - pz
                        J_lwa[i, f, 0, col] = w1 * dz - w2 * dy
                        J_lwa[i, f, 1, col] = w2 * dx - w0 * dz
                        J_lwa[i, f, 2, col] = w0 * dy - w1 * dx
                        J_lwa[i, f, 3, col] = w0
                        J_lwa[i, f, 4, col] = w1
                        J_lwa[i, f, 5, col] = w2
                        if tip:
                            J_world[i, 0, col] = py * w2 - pz * w1
                            J_world[i, 1, col] = pz * w0 - px * w2
                            J_world[i, 2, col] = px * w1 - py * w0
                            J_world[i, 3, col] = w0
                            J_world[i, 4, col] = w1
                            J_world[i, 5, col] = w2
                    else:
                        J_lwa[i, f, 0, col] = w0
                        J_lwa[i, f, 1, col] = w1
                        J_lwa[i, f, 2, col] = w2
                        if tip:
                            J_world[i, 0, col] = w0
                            J_world[i, 1, col] = w1
                            J_world[i, 2, col] = w2
                j = parent[i, j]
            if tip:
                for c in range(W):
                    for r in range(3):
                        J_local[i, r, c] = (R_out[i, f, 0, r] * J_lwa[i, f, 0, c]
                                            + R_out[i, f, 1, r] * J_lwa[i, f, 1, c]
                                            + R_out[i, f, 2, r] * J_lwa[i, f, 2, c])
                        J_local[i, 3 + r, c] = (R_out[i, f, 0, r] * J_lwa[i, f, 3, c]
                                                + R_out[i, f, 1, r] * J_lwa[i, f, 4, c]
                                                + R_out[i, f, 2, r] * J_lwa[i, f, 5, c])
