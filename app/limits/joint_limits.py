"""Joint position and velocity limits as bounds on the joint velocity (paper eq. 16-18).

The paper's bounds ``max(dt (q^- - q), -dq_max)`` mix units (rad s vs rad/s).
With explicit Euler integration ``q+ = q + dq dt``, the position limit holds
after the step iff ``dq >= (q^- - q) / dt``; we scale that by a gain
``0 < k <= 1`` (the fraction of the remaining range that may be used in one
step) so the joints slow down smoothly on approach::

    lower = max(k (q^- - q) / dt, -dq_max)
    upper = min(k (q^+ - q) / dt, +dq_max)

Eq. 17 relaxes these with slack ``w`` and minimises ``|w|^2``.  The rows are the
identity, so that QP separates per joint and its solution is closed form: the
slack is zero whenever ``lower <= upper`` (always true inside the limits, since
then ``lower <= 0 <= upper``), and otherwise both bounds meet at their midpoint,
which is exactly the minimiser of ``w+^2 + w-^2``.  We therefore solve the top
level analytically and hand every QP level the relaxed box as hard bounds --
the higher level's optimal slack kept, as eq. 4 asks.

One departure from eq. 17: the velocity limit is never relaxed, only the
position limit.  Far outside its range (the position bound asks more than
``v_max``) the paper's midpoint lies beyond ``v_max`` and grows without bound
with the distance: a joint state 1000 rad off gave 2.5e5 rad/s.  The midpoint is
therefore clamped into ``[-v_max, v_max]``: such a joint returns towards its
range at its velocity limit, and no state, however corrupted, asks more.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_ULP_MARGIN = 4.0 * float(np.finfo(np.float64).eps)
"""Relative rounding margin of the position bounds (a few ulps, see below)."""


def joint_velocity_bounds(q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray,
                          v_max: np.ndarray, dt_s: float, gain: float = 1.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Relaxed (slack-optimal) joint velocity bounds [rad/s].

    The arrays broadcast against each other like numpy operands (e.g. ``q`` of
    shape (m, n) against limits of shape (n,)); the result has the broadcast shape.

    Args:
        q: joint positions [rad].
        q_lower, q_upper: position limits [rad].
        v_max: velocity limits [rad/s] (positive).
        dt_s: control period [s].
        gain: fraction of the remaining range usable per step, in (0, 1].
    """
    if same_1d(q, q_lower, q_upper, v_max):  # the controller's case: no copies
        return _joint_velocity_bounds(q, q_lower, q_upper, v_max, float(dt_s), float(gain))
    (q, q_lower, q_upper, v_max), shape = broadcast_flat(q, q_lower, q_upper, v_max)
    lower, upper = _joint_velocity_bounds(q, q_lower, q_upper, v_max, float(dt_s), float(gain))
    return lower.reshape(shape), upper.reshape(shape)


def _joint_velocity_bounds(q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray,
                           v_max: np.ndarray, dt_s: float, gain: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`joint_velocity_bounds_into` of equal-length 1-D arrays, into new arrays."""
    lower = np.empty(q.shape[0])
    upper = np.empty(q.shape[0])
    joint_velocity_bounds_into(q, q_lower, q_upper, v_max, dt_s, gain, lower, upper)
    return lower, upper


def same_1d(*operands: object) -> bool:
    """True if the operands are 1-D arrays of one shape (passed to a kernel as they are)."""
    first = operands[0]
    if type(first) is not np.ndarray or first.ndim != 1:
        return False
    for a in operands:  # noqa: SIM110 (a plain loop: half the cost of all() on a generator)
        if type(a) is not np.ndarray or a.shape != first.shape:
            return False
    return True


def broadcast_flat(*operands: object) -> tuple[list[np.ndarray], tuple[int, ...]]:
    """Operands broadcast (numpy rules) into C-contiguous float64 1-D copies, and the shape.

    The general path into an element-wise kernel over 1-D arrays (scalars, lists,
    (m, n) against (n,), ...); the result is reshaped to the broadcast shape.
    """
    arrays = [np.asarray(a, dtype=np.float64) for a in operands]
    shape = np.broadcast_shapes(*(a.shape for a in arrays))
    return [np.broadcast_to(a, shape).flatten() for a in arrays], shape


@njit(cache=True, error_model="numpy")
def _max(a: float, b: float) -> float:
    """``np.maximum`` of two floats (a NaN operand gives NaN)."""
    return a if a >= b or a != a else b


@njit(cache=True, error_model="numpy")
def _min(a: float, b: float) -> float:
    """``np.minimum`` of two floats (a NaN operand gives NaN)."""
    return a if a <= b or a != a else b


@njit(cache=True, error_model="numpy")
def joint_velocity_bounds_into(q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray,
                               v_max: np.ndarray, dt_s: float, gain: float,
                               lower: np.ndarray, upper: np.ndarray) -> None:
    """The kernel of :func:`joint_velocity_bounds`: equal-length 1-D arrays, the bounds
    written into ``lower`` and ``upper`` [rad/s] (the compiled cycle calls it)."""
    n = q.shape[0]
    for i in range(n):
        # A few ulps of margin so that q + dq dt, rounded, cannot land beyond a limit
        # even with gain = 1; never past zero, so a joint inside its limits keeps
        # lower <= 0 <= upper (zero velocity is always allowed).
        ulp = _ULP_MARGIN * (abs(q[i]) + _max(abs(q_lower[i]), abs(q_upper[i])))
        to_lower = gain * (q_lower[i] - q[i]) / dt_s
        to_upper = gain * (q_upper[i] - q[i]) / dt_s
        if to_lower < 0.0:
            to_lower = _min(to_lower + ulp / dt_s, 0.0)
        if to_upper > 0.0:
            to_upper = _max(to_upper - ulp / dt_s, 0.0)
        lo = _max(to_lower, -v_max[i])
        up = _min(to_upper, v_max[i])
        if lo > up:  # the slack-optimal relaxation: both bounds at the midpoint,
            # within the velocity limit (module docstring)
            lo = up = _min(_max(0.5 * (lo + up), -v_max[i]), v_max[i])
        lower[i] = lo
        upper[i] = up


class JointLimits:
    """Position and velocity limits of every arm's driven joints, as the box every level
    of the cascade keeps (level 0, closed form: module docstring).

    Args:
        arms: the arm models (limits from the model).
        max_step_rad: largest joint motion in one control period [rad]: the velocity
            limit is also capped at ``max_step_rad / dt``.
        dt_s: control period [s].
    """

    def __init__(self, arms: list, dt_s: float, max_step_rad: float) -> None:
        self.q_lower = np.concatenate([a.q_lower[:a.n_driven] for a in arms])
        self.q_upper = np.concatenate([a.q_upper[:a.n_driven] for a in arms])
        self.v_max = np.minimum(np.concatenate([a.v_max[:a.n_driven] for a in arms]),
                                max_step_rad / dt_s)
        self.dt_s = float(dt_s)

    def bounds(self, q_driven: np.ndarray, gain: float) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on the stacked driven-joint velocity at ``q_driven`` [rad/s]."""
        return _joint_velocity_bounds(q_driven, self.q_lower, self.q_upper, self.v_max,
                                      self.dt_s, float(gain))


@njit(cache=True)
def limit_excess(x: np.ndarray, mid: np.ndarray, half: np.ndarray) -> float:
    """``x <- |x - mid| - half`` in place, and its largest entry (NaN if any is NaN;
    ``-inf`` if ``x`` is empty): > 0 where ``x`` is outside ``mid -+ half``.  The invariant
    monitor's limit check (:mod:`app.runtime.invariants`): one call instead of four
    numpy ones (~3 us a cycle)."""
    out = -math.inf
    for i in range(x.shape[0]):
        v = abs(x[i] - mid[i]) - half[i]
        x[i] = v
        if v > out or v != v:
            out = v
    return out
