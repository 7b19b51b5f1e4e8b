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
"""

from __future__ import annotations

import numpy as np


def joint_velocity_bounds(q: np.ndarray, q_lower: np.ndarray, q_upper: np.ndarray,
                          v_max: np.ndarray, dt_s: float, gain: float = 1.0
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Relaxed (slack-optimal) joint velocity bounds [rad/s].

    Args:
        q: joint positions [rad].
        q_lower, q_upper: position limits [rad].
        v_max: velocity limits [rad/s] (positive).
        dt_s: control period [s].
        gain: fraction of the remaining range usable per step, in (0, 1].
    """
    # A few ulps of margin so that q + dq dt, rounded, cannot land beyond a limit
    # even with gain = 1; never past zero, so a joint inside its limits keeps
    # lower <= 0 <= upper (zero velocity is always allowed).
    ulp = 4.0 * np.finfo(float).eps * (np.abs(q) + np.maximum(np.abs(q_lower), np.abs(q_upper)))
    to_lower = gain * (q_lower - q) / dt_s
    to_upper = gain * (q_upper - q) / dt_s
    to_lower = np.where(to_lower < 0.0, np.minimum(to_lower + ulp / dt_s, 0.0), to_lower)
    to_upper = np.where(to_upper > 0.0, np.maximum(to_upper - ulp / dt_s, 0.0), to_upper)
    lower = np.maximum(to_lower, -v_max)
    upper = np.minimum(to_upper, v_max)
    bad = lower > upper
    if np.any(bad):
        mid = 0.5 * (lower + upper)
        lower = np.where(bad, mid, lower)
        upper = np.where(bad, mid, upper)
    return lower, upper
