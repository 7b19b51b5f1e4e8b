"""The controller's rows in two compiled calls around coal.

:meth:`HqpController.step <app.control.controller.HqpController.step>` used to call
the kernels of its parts one by one from Python: the kinematics, the tool frames,
the capsule placements, the pairs' plan and closed forms, the pairs' commit and rows,
the level rows and the joint-velocity box, each with its own dispatch and the Python
around it.  Here they are two calls:

- :func:`front`: every arm's kinematics (:func:`app.model.kinematics._forward`), the
  tool links and shaft frames, the capsules' placements, and the pairs that need
  measuring this cycle, measured in closed form where they have one
  (:func:`app.geometry.coherence._measure_needed`).  Coal then measures the rest
  (boxes, meshes, touching axes) from Python.
- :func:`back`: the measured pairs committed and every pair's row
  (:func:`app.geometry.coherence._commit_and_rows`), the level rows
  (:func:`app.control.assembly._assemble`) and the joint-velocity box
  (:func:`app.limits.joint_limits.joint_velocity_bounds_into`).

The cascade stays a call of its own (:meth:`app.hqp.solver.HierarchicalQP.solve`):
the benchmark times it apart and hands its problems to the other solvers.  Both
calls run the very kernels the parts' own Python methods run, in the same order, so
the joint velocities are the same to the last bit (``tests/core/test_compiled_cycle.py``).

The arguments are the parts' own arrays, gathered once into a table of addresses
(:class:`CompiledCycle`, :mod:`app.control.array_table`; the second call's again after
every change of settings): a call unboxes each array argument (~0.07 us an array
here), and the two calls' 53 and 66 arrays cost ~9 us a cycle as arguments, ~0.5 us
as two tables.  :func:`front_from_table` and :func:`back_from_table` read the tables'
rows (:data:`FRONT_KINDS`, :data:`BACK_KINDS`) and call :func:`front` and
:func:`back`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.control.array_table import ArrayTable, b1, b2, f1, f2, f3, f4, i1, i2
from app.control.assembly import _assemble
from app.control.configuration import _tool_frames
from app.geometry.capsules import _capsule_placements
from app.geometry.coherence import COHERENCE_SLACK_M, _commit_and_rows, _measure_needed
from app.limits.joint_limits import joint_velocity_bounds_into
from app.model.kinematics import _forward

if TYPE_CHECKING:
    from app.control.assembly import CompiledAssembly
    from app.control.configuration import Configuration
    from app.control.settings import Settings
    from app.limits.joint_limits import JointLimits


@njit(cache=True)
def front(q: np.ndarray, n_joints: np.ndarray, n_driven: np.ndarray, parent: np.ndarray,
          joint_kind: np.ndarray, iq: np.ndarray, axis: np.ndarray, R_place: np.ndarray,
          p_place: np.ndarray, frame_joint: np.ndarray, R_frame: np.ndarray,
          p_frame: np.ndarray, Rj: np.ndarray, pj: np.ndarray, wj: np.ndarray,
          R: np.ndarray, p: np.ndarray, J_lwa: np.ndarray, J_tip_local: np.ndarray,
          J_tip_world: np.ndarray, col0: np.ndarray, ncol: np.ndarray, R_links: np.ndarray,
          o_links: np.ndarray, R_shaft: np.ndarray, p_shaft: np.ndarray,
          J_shaft: np.ndarray, q_driven: np.ndarray, capsule_link: np.ndarray,
          z_mid_m: np.ndarray, R_capsules: np.ndarray, centre_capsules: np.ndarray,
          table: np.ndarray, link: np.ndarray, z: np.ndarray, centres: np.ndarray,
          rotations: np.ndarray, reach_m: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray,
          ref_R: np.ndarray, d_ref: np.ndarray, far_m: np.ndarray, slack_m: float,
          ends: np.ndarray, distance: np.ndarray, need: np.ndarray, idx: np.ndarray,
          pair_kind: np.ndarray, capsule_radius_m: np.ndarray,
          obstacle_radius_m: np.ndarray, obstacle_half_m: np.ndarray, p_a: np.ndarray,
          p_b: np.ndarray, normal: np.ndarray, rest: np.ndarray) -> tuple[int, int]:
    """Kinematics, tool frames, capsule placements and the pairs' plan (module
    docstring).  Returns how many pairs were measured and how many of them are left
    to coal (:func:`app.geometry.coherence._measure_needed`)."""
    _forward(q, n_joints, n_driven, parent, joint_kind, iq, axis, R_place, p_place,
             frame_joint, R_frame, p_frame, Rj, pj, wj, R, p, J_lwa, J_tip_local,
             J_tip_world)
    _tool_frames(R, p, J_lwa, q, col0, ncol, R_links, o_links, R_shaft, p_shaft, J_shaft,
                 q_driven)
    _capsule_placements(R_links, o_links, capsule_link, z_mid_m, R_capsules, centre_capsules)
    return _measure_needed(table, link, z, R_links, o_links, centres, rotations, reach_m,
                           ref_a, ref_b, ref_R, d_ref, far_m, slack_m, ends, distance, need,
                           idx, pair_kind, capsule_radius_m, obstacle_radius_m,
                           obstacle_half_m, p_a, p_b, normal, rest)


@njit(cache=True)
def back(n_idx: int, gain: float, distance: np.ndarray, idx: np.ndarray,
         table: np.ndarray, ends: np.ndarray, centres: np.ndarray, rotations: np.ndarray,
         ref_a: np.ndarray, ref_b: np.ndarray, ref_R: np.ndarray, d_ref: np.ndarray,
         cp_a: np.ndarray, cp_b: np.ndarray, normal: np.ndarray, rows: np.ndarray,
         motion: np.ndarray, n_total: int,
         plan: np.ndarray, scalars: np.ndarray, flags: np.ndarray, R: np.ndarray,
         p: np.ndarray, J_lwa: np.ndarray, J_tip_local: np.ndarray, J_tip_world: np.ndarray,
         col0: np.ndarray, ncol: np.ndarray, trocars: np.ndarray, tracked: np.ndarray,
         q_driven: np.ndarray, middle: np.ndarray, half: np.ndarray, R_des: np.ndarray,
         p_des: np.ndarray, twist: np.ndarray, o_links: np.ndarray,
         pair_on: np.ndarray, member: np.ndarray, safety_m: np.ndarray,
         activation_m: np.ndarray, influence_m: np.ndarray, J_pose: np.ndarray,
         rate_pose: np.ndarray, e_pose: np.ndarray, ee_pos_error_m: np.ndarray,
         ee_rot_error_rad: np.ndarray, manip: np.ndarray, manip_grad: np.ndarray,
         betas: np.ndarray, beta_arm: np.ndarray, min_dist_m: np.ndarray,
         min_margin_m: np.ndarray, rcm_error_m: np.ndarray, cam_arm: np.ndarray,
         follow: np.ndarray, n_follow: np.ndarray, R_tip_camera: np.ndarray,
         fov_params: np.ndarray, fov_angles: np.ndarray, fov_distance_m: np.ndarray,
         J: np.ndarray, b: np.ndarray, w: np.ndarray, C_rows: np.ndarray, d_rows: np.ndarray,
         q_lower: np.ndarray, q_upper: np.ndarray, v_max: np.ndarray, dt_s: float,
         lower: np.ndarray, upper: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The measured pairs committed and every pair's row, the level rows and the
    joint-velocity box [rad/s] (module docstring).  Returns the pairs' witness points
    [m], rows and external distance rates [m/s] (:class:`app.geometry.pairs.PairBatch`)."""
    p_a, p_b, J_pairs, d_dot_ext = _commit_and_rows(
        idx[:n_idx], table, ends, centres, rotations, ref_a, ref_b, ref_R, d_ref, distance,
        cp_a, cp_b, normal, J_lwa, o_links, rows, motion, col0, ncol, n_total)
    _assemble(plan, scalars, flags, R, p, J_lwa, J_tip_local, J_tip_world, col0, ncol,
              trocars, tracked, q_driven, middle, half, R_des, p_des, twist, J_pairs,
              distance, d_dot_ext, pair_on, member, safety_m, activation_m, influence_m,
              J_pose, rate_pose, e_pose, ee_pos_error_m, ee_rot_error_rad, manip,
              manip_grad, betas, beta_arm, min_dist_m, min_margin_m, rcm_error_m, cam_arm,
              follow, n_follow, R_tip_camera, fov_params, fov_angles, fov_distance_m, J, b,
              w, C_rows, d_rows)
    joint_velocity_bounds_into(q_driven, q_lower, q_upper, v_max, dt_s, gain, lower, upper)
    return p_a, p_b, J_pairs, d_dot_ext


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
"""The readers of :func:`front_from_table`'s rows (:mod:`app.control.array_table`)."""


@njit(cache=True)
def front_from_table(t: np.ndarray, far_m: np.ndarray, slack_m: float,
                     distance: np.ndarray) -> tuple[int, int]:
    """:func:`front` on the arrays of table ``t`` (:data:`FRONT_KINDS`)."""
    motion = f2(t, 35)
    return front(f2(t, 0), i1(t, 1), i1(t, 2), i2(t, 3), i2(t, 4), i2(t, 5), f3(t, 6),
                 f4(t, 7), f3(t, 8), i2(t, 9), f4(t, 10), f3(t, 11), f4(t, 12), f3(t, 13),
                 f3(t, 14), f4(t, 15), f3(t, 16), f4(t, 17), f3(t, 18), f3(t, 19),
                 i1(t, 20), i1(t, 21), f3(t, 22), f2(t, 23), f3(t, 24), f2(t, 25),
                 f3(t, 26), f1(t, 27), i1(t, 28), f1(t, 29), f3(t, 30), f2(t, 31),
                 i2(t, 32), i1(t, 33), f2(t, 34), motion[:, 6:9], f3(t, 36), f1(t, 37),
                 f3(t, 38), f3(t, 39), f3(t, 40), f1(t, 41), far_m, slack_m, f3(t, 42),
                 distance, b1(t, 43), i1(t, 44), i1(t, 45), f1(t, 46), f1(t, 47),
                 f1(t, 48), f2(t, 49), f2(t, 50), f2(t, 51), i1(t, 52))


BACK_KINDS = (
    "i1", "i2", "f3", "f2", "f3", "f3", "f3", "f3", "f1",  # 0-8 measured, pairs, refs
    "f2", "f2", "f2", "i2",                                # 9-12 witnesses, row layout
    "i2", "f1", "i1", "f4", "f3", "f4", "f3", "f3",        # 13-20 plan, kinematics
    "i1", "i1", "f2", "f1", "f1", "f1", "f1",              # 21-27 columns, trocars, joints
    "f3", "f2", "f2", "f2",                                # 28-31 targets, links
    "b1", "b2", "f1", "f1", "f1",                          # 32-36 the settings' pairs
    "f3", "f2", "f2", "f1", "f1", "f1", "f2",              # 37-43 pose rows, manipulability
    "f1", "f1", "f1", "f1", "f1",                          # 44-48 gains, distances, RCM
    "i1", "i2", "i1", "f3", "f2", "f2", "f1",              # 49-55 field of view
    "f2", "f1", "f1", "f2", "f1",                          # 56-60 stacked level rows
    "f1", "f1", "f1", "f1", "f1",                          # 61-65 limits, the box
)
"""The readers of :func:`back_from_table`'s rows (:mod:`app.control.array_table`)."""


@njit(cache=True)
def back_from_table(t: np.ndarray, n_idx: int, gain: float, distance: np.ndarray,
                    n_total: int, dt_s: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`back` on the arrays of table ``t`` (:data:`BACK_KINDS`)."""
    motion = f2(t, 3)
    return back(n_idx, gain, distance, i1(t, 0), i2(t, 1), f3(t, 2), motion[:, 6:9],
                f3(t, 4), f3(t, 5), f3(t, 6), f3(t, 7), f1(t, 8), f2(t, 9), f2(t, 10),
                f2(t, 11), i2(t, 12), motion, n_total,
                i2(t, 13), f1(t, 14), i1(t, 15), f4(t, 16), f3(t, 17), f4(t, 18), f3(t, 19),
                f3(t, 20), i1(t, 21), i1(t, 22), f2(t, 23), f1(t, 24), f1(t, 25), f1(t, 26),
                f1(t, 27), f3(t, 28), f2(t, 29), f2(t, 30), f2(t, 31),
                b1(t, 32), b2(t, 33), f1(t, 34), f1(t, 35), f1(t, 36),
                f3(t, 37), f2(t, 38), f2(t, 39), f1(t, 40), f1(t, 41), f1(t, 42), f2(t, 43),
                f1(t, 44), f1(t, 45), f1(t, 46), f1(t, 47), f1(t, 48),
                i1(t, 49), i2(t, 50), i1(t, 51), f3(t, 52), f2(t, 53), f2(t, 54), f1(t, 55),
                f2(t, 56), f1(t, 57), f1(t, 58), f2(t, 59), f1(t, 60),
                f1(t, 61), f1(t, 62), f1(t, 63), dt_s, f1(t, 64), f1(t, 65))


class CompiledCycle:
    """The arguments of :func:`front` and :func:`back`, gathered from the controller's
    parts (their arrays live as long as the parts do).

    Args:
        cfg: the configuration (kinematics, capsules, pairs, targets).
        assembly: the compiled assembly (plan, level rows).
        limits: the joint limits (the box).
    """

    def __init__(self, cfg: Configuration, assembly: CompiledAssembly,
                 limits: JointLimits) -> None:
        self.cfg = cfg
        self.assembly = assembly
        kin = cfg.kinematics
        coh = cfg.coherence.arrays()
        motion, rotations, rows = cfg.pair_arrays()
        self.n_pairs = cfg.n_pairs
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
        """:func:`front`'s arrays (:func:`front_from_table`)."""
        self._commit = (coh["idx"], coh["table"], coh["ends"], motion, rotations,
                        coh["ref_a"], coh["ref_b"], coh["ref_R"], coh["d_ref"], coh["p_a"],
                        coh["p_b"], coh["normal"], rows)
        self._limits = (limits.q_lower, limits.q_upper, limits.v_max)
        self.dt_s = limits.dt_s
        self.back_table: ArrayTable | None = None
        """:func:`back`'s arrays (:func:`back_from_table`; :meth:`configure` builds it)."""

    def configure(self, settings: Settings) -> None:
        """Take the settings' arrays (after every change of settings)."""
        cfg, assembly = self.cfg, self.assembly
        self.back_table = ArrayTable(
            (*self._commit, *assembly.head(cfg), cfg.o_links, *assembly.tail(cfg, settings),
             *self._limits, self.lower, self.upper), BACK_KINDS, "back")

    def front(self, far_m: np.ndarray, distance: np.ndarray) -> tuple[int, int]:
        """:func:`front` at the loaded joints (:meth:`Configuration.load_joints`) and
        placed obstacles; ``far_m``: the pairs' far distances [m]; ``distance``: the
        cycle's pair distances [m] (written)."""
        return front_from_table(self.front_table.rows, far_m, COHERENCE_SLACK_M, distance)

    def back(self, n_idx: int, gain: float, distance: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`back` after coal measured the rest of the ``n_idx`` pairs; ``gain``: the
        joint-limit gain of the box.  Then the box is :attr:`lower`, :attr:`upper`."""
        table = self.back_table
        if table is None:
            raise RuntimeError("CompiledCycle.back before configure")
        return back_from_table(table.rows, n_idx, gain, distance, self.cfg.n, self.dt_s)
