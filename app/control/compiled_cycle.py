"""The controller's cycle up to its rows in compiled calls around coal.

:meth:`HqpController.step <app.control.controller.HqpController.step>` used to call
the kernels of its parts one by one from Python: the kinematics, the tool frames,
the capsule placements, the pairs' plan and closed forms, the pairs' commit and rows
and the joint-velocity box, each with its own dispatch and the Python around it.
Here they are two calls:

- :func:`front`: every arm's kinematics (:func:`app.model.kinematics._forward`), the
  tool links and shaft frames, the capsules' placements, and the pairs that need
  measuring this cycle, measured in closed form where they have one
  (:func:`app.geometry.coherence._measure_needed`).  Coal then measures the rest
  (boxes, meshes, touching axes) from Python.
- :func:`back`: the measured pairs committed and every pair's row
  (:func:`app.geometry.coherence._commit_and_rows`) and the joint-velocity box
  (:func:`app.limits.joint_limits.joint_velocity_bounds_into`).

The level rows are the assembly's own call after them
(:meth:`app.control.assembly.CompiledAssembly.rows`), and the cascade's
(:meth:`app.hqp.solver.HierarchicalQP.solve`): the benchmark times the cascade apart
and gives its problems to the other solvers.

What a call costs to compile is part of the first start.  A kernel that calls
another links the callee's code into its own and compiles it again (with the
assembly in :func:`back` the first start took 65 s instead of 42 s).  So the parts
only these calls run in control (the tool frames, the capsule placements, the
pairs' plan and commit) are inlined into them (``inline="always"``: compiled once,
in the call); the kinematics (:func:`app.model.kinematics._forward`, which the
insertion probes also run on its own) and the box (its own error model) are called.
The parts' own Python methods (:meth:`Configuration.update_kinematics
<app.control.configuration.Configuration.update_kinematics>`, ``update_pairs``) run
the same kernels, in the same order, one by one: the joint velocities are the same
to the last bit (``tests/core/test_compiled_cycle.py``).

The arguments are the parts' own arrays, gathered once into tables of addresses
(:class:`CompiledCycle`, :mod:`app.control.array_table`): a call unboxes each array
argument (~0.07 us an array here), one table costs ~0.3 us whatever it holds; the
kernels read the tables' rows (:data:`FRONT_KINDS`, :data:`BACK_KINDS`).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.control.array_table import ArrayTable, b1, f1, f2, f3, f4, i1, i2
from app.control.configuration import _tool_frames
from app.geometry.capsules import _capsule_placements
from app.geometry.coherence import COHERENCE_SLACK_M, _commit_and_rows, _measure_needed
from app.limits.joint_limits import joint_velocity_bounds_into
from app.model.kinematics import _forward

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.limits.joint_limits import JointLimits


FRONT_KINDS = (
    "f2",                                                # 0 joint positions
    "i1", "i1", "i2", "i2", "i2", "f3", "f4", "f3",      # 1-8 chain tables
    "i2", "f4", "f3",                                    # 9-11 frame tables
    "f4", "f3", "f3",                                    # 12-14 scratch
    "f4", "f3", "f4", "f3", "f3",                        # 15-19 frames and Jacobians
    "i1", "i1", "f3", "f2", "f3", "f2", "f3", "f1",      # 20-27 tool frames
    "i1", "f1", "f3", "f2",                              # 28-31 capsule placements
    "i2", "i1", "f2", "f2", "f3", "f1",                  # 32-37 pairs, obstacles
    "f3", "f3", "f3", "f1", "f3",                        # 38-42 references, ends
    "b1", "i1", "i1", "f1", "f1", "f1",                  # 43-48 plan, sizes
    "f2", "f2", "f2", "i1",                              # 49-52 witnesses, rest
)
"""The readers of :func:`front`'s rows (:mod:`app.control.array_table`): the joint
positions, the kinematics' tables, scratch and outputs, the tool frames, the capsule
placements, the pairs' tables, references, plan and witness points."""


@njit(cache=True)
def front(t: np.ndarray, far_m: np.ndarray, slack_m: float, distance: np.ndarray,
          measure: bool) -> tuple[int, int]:
    """Kinematics, tool frames, capsule placements and (with ``measure``) the pairs' plan
    on the arrays of table ``t`` (:data:`FRONT_KINDS`; module docstring).  ``far_m``:
    each pair's far distance [m]; ``distance``: the cycle's pair distances [m]
    (written).  Returns how many pairs were measured and how many of them are left to
    coal (:func:`app.geometry.coherence._measure_needed`; none without ``measure``),
    or ``(-1, k)`` when obstacle ``k``'s centre, velocity, angular velocity or
    rotation is not finite (nothing measured)."""
    q, R, p, J_lwa = f2(t, 0), f4(t, 15), f3(t, 16), f4(t, 17)
    R_links, o_links = f3(t, 22), f2(t, 23)
    _forward(q, i1(t, 1), i1(t, 2), i2(t, 3), i2(t, 4), i2(t, 5), f3(t, 6), f4(t, 7),
             f3(t, 8), i2(t, 9), f4(t, 10), f3(t, 11), f4(t, 12), f3(t, 13), f3(t, 14), R, p,
             J_lwa, f3(t, 18), f3(t, 19))
    _tool_frames(R, p, J_lwa, q, i1(t, 20), i1(t, 21), R_links, o_links, f3(t, 24),
                 f2(t, 25), f3(t, 26), f1(t, 27))
    _capsule_placements(R_links, o_links, i1(t, 28), f1(t, 29), f3(t, 30), f2(t, 31))
    if not measure:
        return 0, 0
    motion, rotations = f2(t, 35), f3(t, 36)
    for k in range(motion.shape[0]):  # an obstacle at NaN would keep its pairs' last distance
        for i in range(9):
            if not math.isfinite(motion[k, i]):
                return -1, k
        for i in range(3):
            for j in range(3):
                if not math.isfinite(rotations[k, i, j]):
                    return -1, k
    return _measure_needed(i2(t, 32), i1(t, 33), f2(t, 34), R_links, o_links,
                           motion[:, 6:9], f3(t, 36), f1(t, 37), f3(t, 38), f3(t, 39),
                           f3(t, 40), f1(t, 41), far_m, slack_m, f3(t, 42), distance,
                           b1(t, 43), i1(t, 44), i1(t, 45), f1(t, 46), f1(t, 47), f1(t, 48),
                           f2(t, 49), f2(t, 50), f2(t, 51), i1(t, 52))


BACK_KINDS = (
    "i1", "i2", "f3", "f2", "f3", "f3", "f3", "f3", "f1",  # 0-8 measured, pairs, refs
    "f2", "f2", "f2", "i2",                                # 9-12 witnesses, row layout
    "f4", "f2", "i1", "i1", "f1",                          # 13-17 links, columns, joints
    "f1", "f1", "f1", "f1", "f1",                          # 18-22 limits, the box
)
"""The readers of :func:`back`'s rows (:mod:`app.control.array_table`): the measured
pairs and their tables, the link Jacobians and origins, the columns, the driven
joints, the limits and the box."""


@njit(cache=True)
def back(t: np.ndarray, n_idx: int, gain: float, distance: np.ndarray, n_total: int,
         dt_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The measured pairs committed and every pair's row, and the joint-velocity box
    [rad/s], on the arrays of table ``t`` (:data:`BACK_KINDS`; module docstring);
    ``n_idx`` pairs measured, ``gain`` the joint-limit gain, ``n_total`` the stacked
    columns, ``dt_s`` the period [s].  Returns the pairs' witness points [m], rows and
    external distance rates [m/s] (:class:`app.geometry.pairs.PairBatch`)."""
    motion = f2(t, 3)
    p_a, p_b, J_pairs, d_dot_ext = _commit_and_rows(
        i1(t, 0)[:n_idx], i2(t, 1), f3(t, 2), motion[:, 6:9], f3(t, 4), f3(t, 5), f3(t, 6),
        f3(t, 7), f1(t, 8), distance, f2(t, 9), f2(t, 10), f2(t, 11), f4(t, 13), f2(t, 14),
        i2(t, 12), motion, i1(t, 15), i1(t, 16), n_total)
    joint_velocity_bounds_into(f1(t, 17), f1(t, 18), f1(t, 19), f1(t, 20), dt_s, gain,
                               f1(t, 21), f1(t, 22))
    return p_a, p_b, J_pairs, d_dot_ext


class CompiledCycle:
    """The arguments of :func:`front` and :func:`back`, gathered from the controller's
    parts (their arrays live as long as the parts do).

    Args:
        cfg: the configuration (kinematics, capsules, pairs).
        limits: the joint limits (the box).
    """

    def __init__(self, cfg: Configuration, limits: JointLimits) -> None:
        self.cfg = cfg
        kin = cfg.kinematics
        coh = cfg.coherence.arrays()
        motion, rotations, rows = cfg.pair_arrays()
        self.lower = np.zeros(cfg.n)
        self.upper = np.zeros(cfg.n)
        """The cycle's joint-velocity box [rad/s] (written by :func:`back`)."""
        self.front_table = ArrayTable(
            (kin.q, *kin.forward_arrays(), *cfg.frame_arrays(), *cfg.capsule_layout.arrays(),
             coh["table"], coh["link"], coh["z"], motion, rotations, coh["reach_m"],
             coh["ref_a"], coh["ref_b"], coh["ref_R"], coh["d_ref"], coh["ends"],
             coh["need"], coh["idx"], coh["kind"], coh["capsule_radius_m"],
             coh["obstacle_radius_m"], coh["obstacle_half_m"], coh["p_a"], coh["p_b"],
             coh["normal"], coh["rest"]), FRONT_KINDS, "front")
        """:func:`front`'s arrays."""
        cols = cfg.columns
        self.back_table = ArrayTable(
            (coh["idx"], coh["table"], coh["ends"], motion, rotations, coh["ref_a"],
             coh["ref_b"], coh["ref_R"], coh["d_ref"], coh["p_a"], coh["p_b"], coh["normal"],
             rows, kin.J_lwa, cfg.o_links, cols.col0, cols.ncol, cfg.q_driven, limits.q_lower,
             limits.q_upper, limits.v_max, self.lower, self.upper), BACK_KINDS, "back")
        """:func:`back`'s arrays."""
        self.dt_s = limits.dt_s
        self._no_pairs = np.zeros(0)

    def front(self, far_m: np.ndarray, distance: np.ndarray) -> tuple[int, int]:
        """:func:`front` at the loaded joints (:meth:`Configuration.load_joints`) and
        placed obstacles; ``far_m``: the pairs' far distances [m]; ``distance``: the
        cycle's pair distances [m] (written)."""
        return front(self.front_table.rows, far_m, COHERENCE_SLACK_M, distance, True)

    def kinematics(self) -> None:
        """:func:`front` without the pairs: the frames and Jacobians of every arm, the
        tool frames and the capsules' placements at the loaded joints."""
        front(self.front_table.rows, self._no_pairs, COHERENCE_SLACK_M, self._no_pairs, False)

    def back(self, n_idx: int, gain: float, distance: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`back` after coal measured the rest of the ``n_idx`` pairs; ``gain``: the
        joint-limit gain of the box.  Then the box is :attr:`lower`, :attr:`upper`."""
        return back(self.back_table.rows, n_idx, gain, distance, self.cfg.n, self.dt_s)
