"""Teleoperation numerics: motion scaling between the hand (a gizmo) and the tool target.

A surgeon's master console scales hand motion down (1:1 to 1:5) so a large, steady
hand motion makes a small tip motion, and a clutch decouples the two so the hand
can be repositioned.  Here the "hand" is the browser gizmo: each gizmo update moves
the target by the gizmo's motion since the previous update, divided by the scale,
translation and rotation alike (the rotation's angle is divided, its axis kept).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

Pose = tuple[np.ndarray, np.ndarray]
"""(position [m], unit quaternion w, x, y, z)."""


def _rot(wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in wxyz)
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


def _wxyz(R: np.ndarray) -> np.ndarray:
    q = pin.Quaternion(R)
    q.normalize()
    return np.array([q.w, q.x, q.y, q.z])


def scaled_target(target: Pose, hand_before: Pose, hand_after: Pose, scale: float) -> Pose:
    """The target after the hand moved from ``hand_before`` to ``hand_after``.

    Args:
        target: the target before the motion.
        hand_before: the gizmo's pose before the motion.
        hand_after: the gizmo's pose after it.
        scale: hand motion per target motion (>= 1; 1 moves them alike).

    Returns:
        The new target: position ``p_t + (p_after - p_before) / scale``; orientation
        turned by the hand's world-frame rotation ``R_after R_before^T`` with its
        angle divided by ``scale``.  With ``scale == 1`` and the target at the hand,
        the target lands exactly on ``hand_after``.
    """
    p_t, q_t = (np.asarray(v, float) for v in target)
    p_b, q_b = (np.asarray(v, float) for v in hand_before)
    p_a, q_a = (np.asarray(v, float) for v in hand_after)
    if scale == 1.0 and np.array_equal(p_t, p_b) and np.array_equal(q_t, q_b):
        return p_a.copy(), q_a.copy()
    position = p_t + (p_a - p_b) / scale
    delta = _rot(q_a) @ _rot(q_b).T
    turn = pin.exp3(pin.log3(delta) / scale)
    return position, _wxyz(turn @ _rot(q_t))
