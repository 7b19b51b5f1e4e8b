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

The arguments are the parts' own arrays, gathered once (:class:`CompiledCycle`; the
settings' arrays again after every change of settings).  A call unboxes each array
argument (~0.07 us an array here); flat arguments unbox faster than tuples of them
(~0.1 us an array).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, cast

import numpy as np
from numba import njit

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


_front = cast("Callable[..., tuple[int, int]]", front)
_back = cast("Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]", back)
""":func:`front` and :func:`back` for the type checker: called with their arguments
spread from tuples."""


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
        centres = motion[:, 6:9]
        self.front_head: tuple[Any, ...] = (
            kin.q, *kin.forward_arrays(), *cfg.frame_arrays(), *cfg.capsule_layout.arrays(),
            coh["table"], coh["link"], coh["z"], centres, rotations, coh["reach_m"],
            coh["ref_a"], coh["ref_b"], coh["ref_R"], coh["d_ref"])
        self.front_tail: tuple[Any, ...] = (COHERENCE_SLACK_M, coh["ends"])
        self.front_rest: tuple[Any, ...] = (
            coh["need"], coh["idx"], coh["kind"], coh["capsule_radius_m"],
            coh["obstacle_radius_m"], coh["obstacle_half_m"], coh["p_a"], coh["p_b"],
            coh["normal"], coh["rest"])
        self._commit: tuple[Any, ...] = (
            coh["idx"], coh["table"], coh["ends"], centres, rotations, coh["ref_a"],
            coh["ref_b"], coh["ref_R"], coh["d_ref"], coh["p_a"], coh["p_b"], coh["normal"],
            rows, motion, cfg.n)
        self._limits: tuple[Any, ...] = (limits.q_lower, limits.q_upper, limits.v_max,
                                         limits.dt_s)
        self.back_tail: tuple[Any, ...] = ()
        """:func:`back`'s arguments after the pairs' commit (:meth:`configure`)."""

    def configure(self, settings: Settings) -> None:
        """Take the settings' arrays (after every change of settings)."""
        cfg, assembly = self.cfg, self.assembly
        self.back_tail = (*assembly.head(cfg), cfg.o_links, *assembly.tail(cfg, settings),
                          *self._limits, self.lower, self.upper)

    def front(self, far_m: np.ndarray, distance: np.ndarray) -> tuple[int, int]:
        """:func:`front` at the loaded joints (:meth:`Configuration.load_joints`) and
        placed obstacles; ``far_m``: the pairs' far distances [m]; ``distance``: the
        cycle's pair distances [m] (written)."""
        return _front(*self.front_head, far_m, *self.front_tail, distance, *self.front_rest)

    def back(self, n_idx: int, gain: float, distance: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:func:`back` after coal measured the rest of the ``n_idx`` pairs; ``gain``: the
        joint-limit gain of the box.  Then the box is :attr:`lower`, :attr:`upper`."""
        return _back(n_idx, gain, distance, *self._commit, *self.back_tail)
