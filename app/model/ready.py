"""The default ready posture of an arm URDF without ``ready_rad``: the tool pointing down.

The ready posture seeds the search for the start (the shaft through the trocar, the tip
on the target, :func:`app.scenario.scene.find_initial_configuration`), which follows
the hierarchy from it to the nearest solution.  From the middle of every joint's range
the tool may point anywhere, even up, and the search then ends on the flipped branch
(the tool coming up through the trocar from inside the body, its insertion out of
range).  The built-in arms' ready postures point the flange at the floor; so does this
one, found by a damped least-squares search on the arm alone:

- the tool base's z axis along the base's -z, first of all;
- below that, the tool base at ``(0.5, 0, 0.2)`` times the arm's reach from its first
  joint (in the base frame: ahead of the arm, a little above its shoulder), or as near
  it as the search gets;
- with a roll to keep (an explicit ``mount_frame``), the tool's x axis along the base's
  +x as well (the start targets' x axis, :func:`app.scenario.trajectory.auto_rotation`)
  when the joints allow it;
- every joint inside its range, as far from its bounds as the search finds (from the
  middle of the ranges and from a few fixed pseudo-random postures).

Without a posture found, the middle of the ranges is kept (the search's seed, nothing
more).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pinocchio as pin

GOAL = (0.5, 0.0, 0.2)
"""The tool base's goal point from the first joint, in multiples of the reach."""
SEEDS = 6
"""Pseudo-random seed postures beside the middle of the ranges."""
ITERATIONS = 300
POSITION_TOL_M = 1e-4
"""The tool base this near its goal point counts as there [m] (a seed, nothing more)."""
STALL = 40
"""A search that has not halved its error in this many iterations stops."""
TOL = 1e-6
"""Converged: the axis within this [rad] (and the position within this [m])."""
SPAN_RAD = math.pi
"""Seeds of joints with wider ranges are drawn within the middle +- this [rad]."""


def _errors(model: pin.Model, data: pin.Data, frame: int, M: pin.SE3, q: np.ndarray,
            goal: np.ndarray, roll: bool
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The tool base ``oMf[frame] * M`` at ``q``: its axis error (the whole rotation's
    with ``roll``) and Jacobian, then its position error and Jacobian (world frame)."""
    pin.framesForwardKinematics(model, data, q)
    T = data.oMf[frame] * M
    J6 = pin.computeFrameJacobian(model, data, q, frame, pin.LOCAL_WORLD_ALIGNED)
    # The tool base moves with the frame: v_tool = v + w x (p_tool - p_frame).
    r = T.translation - data.oMf[frame].translation
    J_lin = J6[:3] - pin.skew(r) @ J6[3:]
    z = T.rotation[:, 2]
    if roll:  # x along the base's x, z down
        e_rot, J_rot = pin.log3(np.diag([1.0, -1.0, -1.0]) @ T.rotation.T), J6[3:]
    else:  # the turn about the tool's own axis is free
        e_rot = _turn(z, np.array([0.0, 0.0, -1.0]))
        J_rot = (np.eye(3) - np.outer(z, z)) @ J6[3:]
    return e_rot, J_rot, goal - T.translation, J_lin


def _turn(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation vector of the least turn from unit vector ``a`` to ``b`` (a half
    turn about an axis normal to ``a`` when they are opposite)."""
    axis = np.cross(a, b)
    sin, cos = float(np.linalg.norm(axis)), float(a @ b)
    if sin < 1e-9:
        if cos > 0.0:
            return np.zeros(3)
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return math.pi * axis / np.linalg.norm(axis)
    return math.atan2(sin, cos) * axis / sin


def _dls(J: np.ndarray, e: np.ndarray) -> np.ndarray:
    damping = 1e-8 + 1e-2 * min(1.0, float(e @ e))
    return J.T @ np.linalg.solve(J @ J.T + damping * np.eye(J.shape[0]), e)


def _clipped(dq: np.ndarray, largest: float = 0.3) -> np.ndarray:
    step = float(np.max(np.abs(dq)))
    return dq * (largest / step) if step > largest else dq


def _null(J: np.ndarray) -> np.ndarray:
    return np.eye(J.shape[1]) - np.linalg.pinv(J, rcond=1e-6) @ J


def _solve(model: pin.Model, data: pin.Data, frame: int, M: pin.SE3, q: np.ndarray,
           goal: np.ndarray, lower: np.ndarray, upper: np.ndarray, roll: bool
           ) -> tuple[np.ndarray, float, float]:
    """Damped least squares from ``q`` within the ranges, three levels: the axis (or
    the rotation), the position below it, the middle of the ranges below both.

    Returns:
        ``(q, axis residual [rad], position residual [m])``.
    """
    middle = 0.5 * (lower + upper)
    best: tuple[float, float, np.ndarray] = (math.inf, math.inf, q)
    for phase in ("axis", "position"):  # the axis first, then the position below it
        history: list[float] = []
        for _ in range(ITERATIONS):
            e1, J1, e2, J2 = _errors(model, data, frame, M, q, goal, roll)
            axis, position = float(np.max(np.abs(e1))), float(np.max(np.abs(e2)))
            if axis < TOL and position < best[1] or best[0] >= TOL and axis < best[0]:
                best = (axis, position, q)
            history.append(axis if phase == "axis" else position)
            if axis < TOL and (phase == "axis" or position < TOL):
                break
            if len(history) > STALL and history[-1] > 0.5 * history[-1 - STALL]:
                break  # stuck (at a limit, out of reach)
            dq = _clipped(_dls(J1, e1))
            N1 = _null(J1)
            if phase == "position":
                dq += _clipped(N1 @ _dls(J2 @ N1, e2 - J2 @ dq), 0.05)
                N1 = N1 @ _null(J2 @ N1)
            dq += _clipped(0.05 * N1 @ (middle - q))
            q = np.clip(q + dq, lower, upper)
        if phase == "axis" and axis >= TOL:
            break
    return best[2], best[0], best[1]


def reach_m(model: pin.Model, frame: int, M: pin.SE3) -> tuple[np.ndarray, float]:
    """The first joint's position (base frame) and the chain's length from it to the
    tool base (joint to joint, then the frame and the mount offsets) [m]."""
    f = model.frames[frame]
    j = int(f.parentJoint)
    reach = float(np.linalg.norm(f.placement.translation)) + float(np.linalg.norm(
        M.translation))
    while j > 0 and model.parents[j] > 0:
        reach += float(np.linalg.norm(model.jointPlacements[j].translation))
        j = int(model.parents[j])
    first = np.asarray(model.jointPlacements[j].translation, float) if j > 0 else np.zeros(3)
    return first, reach


def tool_down_posture(model: pin.Model, frame: int, M: pin.SE3, lower: Sequence[float],
                      upper: Sequence[float], keep_roll: bool) -> np.ndarray | None:
    """A posture with the tool base ``oMf[frame] * M`` pointing down (module docstring),
    or ``None`` when the search finds none.

    Args:
        model: the arm alone (``nq`` = its driven joints), base frame at the origin.
        keep_roll: the tool's x axis along the base's +x as well, when possible.
    """
    lo, hi = np.asarray(lower, float), np.asarray(upper, float)
    middle = 0.5 * (lo + hi)
    rng = np.random.default_rng(0)
    seeds = [middle] + [rng.uniform(np.maximum(lo, middle - SPAN_RAD),
                                    np.minimum(hi, middle + SPAN_RAD))
                        for _ in range(SEEDS)]
    data = model.createData()
    first, reach = reach_m(model, frame, M)
    goal = first + reach * np.asarray(GOAL, float)
    span = np.maximum(hi - lo, 1e-9)
    there: list[tuple[float, np.ndarray]] = []
    nearest: list[tuple[float, np.ndarray]] = []
    for seed in seeds:
        q, axis, position = _solve(model, data, frame, M, seed.copy(), goal, lo, hi, False)
        if axis < TOL:
            (there if position < POSITION_TOL_M else nearest).append((position, q))
    if there:
        best = max((q for _, q in there),
                   key=lambda q: float(np.min(np.minimum(q - lo, hi - q) / span)))
    elif nearest:
        best = min(nearest, key=lambda item: item[0])[1]
    else:
        return None
    return _rolled(model, data, frame, M, best, goal, lo, hi) if keep_roll else best


def _rolled(model: pin.Model, data: pin.Data, frame: int, M: pin.SE3, q: np.ndarray,
            goal: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``q`` turned so the tool's x axis runs along the base's x too, if the joints
    allow it with the tool base as near the goal; else ``q``."""
    _, _, before = _errors(model, data, frame, M, q, goal, False)[:3]
    rolled, axis, position = _solve(model, data, frame, M, q.copy(), goal, lo, hi, True)
    if axis < TOL and position <= float(np.max(np.abs(before))) + POSITION_TOL_M:
        return rolled
    return q


def roll_to_base_x(model: pin.Model, frame: int, R: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``R`` (the flange in the frame's link) turned about its z axis so that at ``q`` its
    x axis lies along the base's +x made normal to its z (the y axis when z is along x)."""
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    F = data.oMf[frame].rotation @ R
    x, y, z = F[:, 0], F[:, 1], F[:, 2]
    ref = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    want = ref - z * float(ref @ z)
    phi = math.atan2(float(want @ y), float(want @ x))
    return R @ pin.rpy.rpyToMatrix(0.0, 0.0, phi)


__all__ = ["reach_m", "roll_to_base_x", "tool_down_posture"]
