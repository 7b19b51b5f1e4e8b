"""The cycle's rows in one compiled call: tip-pose rows, manipulability, transition
gains and every built-in task's and limit's rows.

:meth:`app.control.hierarchy.Hierarchy.assemble` lets each task fill its rows from
Python: about ten compiled calls a cycle, each with its own dispatch (2-3 us), plus
the per-arm loops of the configuration's updates.  :class:`CompiledAssembly` does the
same work in one call of :func:`_assemble`, which calls the very kernels the tasks'
:meth:`~app.tasks.base.Task.fill` methods call (each formula is written once, in its
task's module) in the order :class:`~app.control.hierarchy.Hierarchy` fills them.

Which tasks it fills is a *plan*, one row per task or limit, read from the hierarchy
(:func:`plan_of`): the built-in tasks and limits have a code (:data:`KINDS`); any other
(a task of a user's own hierarchy, a subclass of a built-in one) keeps its Python
:meth:`~app.tasks.base.Task.fill`, run after the kernel in hierarchy order.
The rows are bit-identical to :meth:`Hierarchy.assemble`'s
(``tests/core/test_assembly.py``).

Inputs and outputs are the configuration's own arrays
(:class:`~app.control.configuration.Configuration`): the kernel writes the pose rows,
errors, manipulability, gains and the level rows in place, so every Python reader
(reports, the field-of-view task, the tests) sees this cycle's values.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from numba import njit

from app.control.array_table import ArrayTable, b1, b2, f1, f2, f3, f4, i1, i2
from app.control.configuration import _transition_gains_into
from app.limits.insertion import INFLUENCE_M, InsertionLimits, _insertion_level
from app.limits.velocity_damper import VelocityDamper, _damper_rows
from app.model.kinematics import SHAFT, TIP
from app.tasks.avoidance import MAX_SEPARATION_M_S, CollisionAvoidance, _avoidance_rows
from app.tasks.base import INACTIVE_BOUND, Limit, Task
from app.tasks.field_of_view import FieldOfView, fov_level
from app.tasks.hold import Hold
from app.tasks.manipulability import (
    Manipulability,
    _manipulability_gradients,
    _manipulability_rows,
)
from app.tasks.orientation import Orientation
from app.tasks.pose import pose_rows_6d, split_pose_rows
from app.tasks.posture import JointCentering, _centering_rows
from app.tasks.rcm import Rcm, _rcm_level
from app.tasks.tracking import Tracking, Weighting, tracked_rows

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.hierarchy import Hierarchy
    from app.control.settings import Settings

RCM, TRACKED, COLLISION, MANIPULABILITY, CENTERING, DAMPER, INSERTION, FIELD_OF_VIEW = range(8)
"""Codes of the built-in tasks and limits in a plan (:func:`plan_of`)."""
KINDS: dict[type, int] = {Rcm: RCM, Tracking: TRACKED, Hold: TRACKED, Orientation: TRACKED,
                          CollisionAvoidance: COLLISION, Manipulability: MANIPULABILITY,
                          JointCentering: CENTERING, VelocityDamper: DAMPER,
                          InsertionLimits: INSERTION, FieldOfView: FIELD_OF_VIEW}
"""Task and limit classes the kernel fills (exact classes: a subclass of one of them
may fill differently, so it keeps its own Python fill)."""

# Scalars of the plan's settings vector (:meth:`CompiledAssembly.configure`).
(_RCM_RATE, _MAX_LINEAR, _MAX_ANGULAR, _TRACKING_RATE, _COLLISION_RATE, _COLLISION_WEIGHT,
 _MANIP_GAIN, _MANIP_WEIGHT, _CENTERING_RATE, _CENTERING_WEIGHT, _DAMPER_XI,
 _SIGMA_MIN, _SIGMA_MAX, _INSERTION_RATE, _N_SCALARS) = range(15)
(_POSITION_FIRST, _AVOID, _MANIP_ON, _DAMPER_ON, _INSERTION_ON, _N_FLAGS) = range(6)


def _code(item: Task | Limit) -> tuple[int, int, int, int] | None:
    """``(kind, a, b, c)`` of a task or limit the kernel fills, else None.

    ``TRACKED``: ``a, b`` the first pose row and the row count, ``c`` the weighting;
    ``RCM``: ``a`` the rows per arm."""
    cls = type(item)
    if cls is Hold or cls is Tracking:
        assert isinstance(item, Tracking)
        return (TRACKED, 0, -1, int(item.weighting))  # rows: 3 or 6, set by plan_of
    if cls is Orientation:
        return (TRACKED, 3, 3, int(Weighting.FULL))
    if cls is Rcm:
        assert isinstance(item, Rcm)
        return (RCM, item.rows, 0, 0)
    kind = KINDS.get(cls)
    return None if kind is None else (kind, 0, 0, 0)


def plan_of(hierarchy: Hierarchy, cfg: Configuration
            ) -> tuple[np.ndarray, list[tuple[Task | Limit, tuple[np.ndarray, ...]]]]:
    """The kernel's plan for ``hierarchy``, and the tasks and limits it leaves to Python.

    Returns:
        ``plan`` (T, 7) int64 rows ``(kind, first row, rows, a, b, c, is_limit)`` in the
        stacked objective rows (tasks) or inequality rows (limits), and the others
        with their row views, in hierarchy order.
    """
    rows: list[list[int]] = []
    python: list[tuple[Task | Limit, tuple[np.ndarray, ...]]] = []
    pose_rows = 3 if cfg.position_first else 6
    st = hierarchy.stacked
    for item, views, is_limit in hierarchy.fills():
        code = _code(item)
        if code is None:
            python.append((item, views))
            continue
        kind, a, b, c = code
        if kind == TRACKED and b < 0:
            b = pose_rows
        base = st.C if is_limit else st.J
        first = _row_offset(views[0], base)
        rows.append([kind, first, views[0].shape[0], a, b, c, int(is_limit)])
    return np.array(rows, dtype=np.int64).reshape(-1, 7), python


def _row_offset(view: np.ndarray, base: np.ndarray) -> int:
    """The first row of ``view`` (a row slice of ``base``) in ``base``."""
    if view.shape[0] == 0:
        return 0
    offset = (view.__array_interface__["data"][0] - base.__array_interface__["data"][0])
    return int(offset // base.strides[0])


class CompiledAssembly:
    """:meth:`Hierarchy.assemble` and the configuration's pose, manipulability and gain
    updates in one compiled call (module docstring).

    Args:
        hierarchy: the controller's hierarchy (its stacked rows are written).
        cfg: the controller's configuration (read and written in place).
        centering: the hierarchy's joint-centering task, if any (its middle and
            half ranges are the kernel's).
    """

    def __init__(self, hierarchy: Hierarchy, cfg: Configuration) -> None:
        self.hierarchy = hierarchy
        self.plan, self.python = plan_of(hierarchy, cfg)
        centering = next((t for t in hierarchy.tasks() if type(t) is JointCentering), None)
        self._middle = centering.middle if centering is not None else np.zeros(cfg.n)
        self._half = centering.half if centering is not None else np.ones(cfg.n)
        k = cfg.n_arms
        self.scalars = np.zeros(_N_SCALARS)
        self.flags = np.zeros(_N_FLAGS, dtype=np.int64)
        self.R_des = np.tile(np.eye(3), (k, 1, 1))
        self.p_des = np.zeros((k, 3))
        self.twist = np.zeros((k, 6))
        self.e_pose = np.zeros((k, 6))
        rcm = next((t for t in hierarchy.tasks() if type(t) is Rcm), None)
        if rcm is not None and rcm.error_m.shape != (k,):
            rcm.error_m = np.zeros(k)
        self._rcm_error = rcm.error_m if rcm is not None else np.zeros(k)
        self._position_first = cfg.position_first
        fov = next((t for t in hierarchy.tasks() if type(t) is FieldOfView), None)
        self.fov = fov
        empty_i, empty_f = np.zeros(0, np.int64), np.zeros(0)
        self._table: ArrayTable | None = None
        self._table_settings: Settings | None = None
        """The table of :func:`_assemble`'s arrays and the settings it was built for."""
        self._fov_arrays = ((fov.cam_arm, fov.follow, fov.n_follow, fov.R_tip_camera,
                             fov.params, fov.angles, fov.distance_m) if fov is not None else
                            (empty_i, np.zeros((0, 1), np.int64), empty_i,
                             np.zeros((0, 3, 3)), np.zeros((0, 6)), np.zeros((0, 1)), empty_f))

    def configure(self, settings: Settings, max_linear_m_s: float,
                  max_angular_rad_s: float) -> None:
        """Take the settings' rates, gains and switches (after every change)."""
        t, s = settings.tasks, self.scalars
        s[_RCM_RATE] = settings.rcm_rate_per_s
        s[_MAX_LINEAR] = max_linear_m_s
        s[_MAX_ANGULAR] = max_angular_rad_s
        s[_TRACKING_RATE] = settings.tracking_rate_per_s
        s[_COLLISION_RATE] = settings.collision_rate_per_s
        s[_COLLISION_WEIGHT] = t.collision_weight
        s[_MANIP_GAIN] = t.manipulability_gain_per_s
        s[_MANIP_WEIGHT] = t.manipulability_weight
        s[_CENTERING_RATE] = settings.centering_rate_per_s
        s[_CENTERING_WEIGHT] = t.joint_centering_weight
        s[_DAMPER_XI] = settings.damper_xi_m_s
        s[_SIGMA_MIN] = t.shaft_trocar_min_m
        s[_SIGMA_MAX] = t.shaft_trocar_max_m
        s[_INSERTION_RATE] = settings.insertion_rate_per_s
        if self.fov is not None:
            self.fov.configure(settings.dt_s)
        f = self.flags
        f[_POSITION_FIRST] = self._position_first
        f[_AVOID] = t.collision_avoidance
        f[_MANIP_ON] = t.manipulability
        f[_DAMPER_ON] = t.collision_damper
        f[_INSERTION_ON] = t.insertion_limits

    def run(self, cfg: Configuration, settings: Settings) -> None:
        """This cycle's rows (kinematics and pairs current, targets set with
        :meth:`Configuration.set_targets`)."""
        batch = cfg.pair_batch
        self.rows(cfg, settings, batch.J, batch.distance_m, batch.d_dot_ext)
        self.after(cfg, settings)

    def rows(self, cfg: Configuration, settings: Settings, J_pairs: np.ndarray,
             distance_m: np.ndarray, d_dot_ext: np.ndarray) -> None:
        """:func:`_assemble` with this cycle's pair rows, distances [m] and external
        distance rates [m/s] (:meth:`run` without its Python part, :meth:`after`)."""
        table = self._table
        if table is None or settings is not self._table_settings:  # new settings' arrays
            table = self._table = ArrayTable((*self.head(cfg), *self.tail(cfg, settings)),
                                             ASSEMBLE_KINDS, "assemble")
            self._table_settings = settings
        _assemble(table.rows, J_pairs, distance_m, d_dot_ext)

    def after(self, cfg: Configuration, settings: Settings) -> None:
        """What follows :func:`_assemble` in Python: the field of view's reports and the
        fills of the tasks the plan does not know (:attr:`python`)."""
        if self.fov is not None:
            self.fov.collect_reports()
        for item, views in self.python:
            item.fill(cfg, settings, *views)

    def head(self, cfg: Configuration) -> tuple[Any, ...]:
        """:func:`_assemble`'s arguments before the pairs' rows (the plan, the
        kinematics, the targets)."""
        kin = cfg.kinematics
        return (self.plan, self.scalars, self.flags, kin.R, kin.p, kin.J_lwa, kin.J_tip_local,
                kin.J_tip_world, cfg.columns.col0, cfg.columns.ncol, cfg.trocars_m, cfg.tracked,
                cfg.q_driven, self._middle, self._half, cfg.R_des, cfg.p_des, cfg.twist_des)

    def tail(self, cfg: Configuration, settings: Settings) -> tuple[Any, ...]:
        """:func:`_assemble`'s arguments after the pairs' rows (the settings' pair
        arrays, the outputs, the field of view's and the stacked level rows)."""
        st = self.hierarchy.stacked
        return (settings.pair_on, cfg.member, settings.safety_m, settings.activation_m,
                settings.influence_m, cfg.J_pose, cfg.rate_pose, self.e_pose,
                cfg.ee_pos_error_m, cfg.ee_rot_error_rad, cfg.manipulability, cfg.manip_grad,
                cfg.betas, cfg.beta_arm, cfg.min_distance_m, cfg.min_margin_m,
                self._rcm_error, *self._fov_arrays, st.J, st.target, st.weight, st.C, st.d)


ASSEMBLE_KINDS = (
    "i2", "f1", "i1", "f4", "f3", "f4", "f3", "f3",      # 0-7 plan, kinematics
    "i1", "i1", "f2", "f1", "f1", "f1", "f1",            # 8-14 columns, trocars, joints
    "f3", "f2", "f2",                                    # 15-17 targets
    "b1", "b2", "f1", "f1", "f1",                        # 18-22 the settings' pair arrays
    "f3", "f2", "f2", "f1", "f1", "f1", "f2",            # 23-29 pose rows, manipulability
    "f1", "f1", "f1", "f1", "f1",                        # 30-34 gains, distances, RCM
    "i1", "i2", "i1", "f3", "f2", "f2", "f1",            # 35-41 field of view
    "f2", "f1", "f1", "f2", "f1",                        # 42-46 stacked level rows
)
"""The readers of :func:`_assemble`'s table rows (:mod:`app.control.array_table`):
:meth:`CompiledAssembly.head`'s arrays, then :meth:`CompiledAssembly.tail`'s."""


@njit(cache=True)
def _assemble(tbl: np.ndarray, J_pairs: np.ndarray, dist_m: np.ndarray,
              d_dot_ext: np.ndarray) -> None:
    """The work of :meth:`CompiledAssembly.run` (module docstring) on the arrays of
    table ``tbl`` (:data:`ASSEMBLE_KINDS`) and this cycle's pairs: their rows, distances
    [m] and external distance rates [m/s]."""
    plan, scalars, flags, R, p = i2(tbl, 0), f1(tbl, 1), i1(tbl, 2), f4(tbl, 3), f3(tbl, 4)
    J_lwa, J_tip_local, J_tip_world = f4(tbl, 5), f3(tbl, 6), f3(tbl, 7)
    col0, ncol, trocars = i1(tbl, 8), i1(tbl, 9), f2(tbl, 10)
    tracked, q_driven = f1(tbl, 11), f1(tbl, 12)
    middle, half, R_des = f1(tbl, 13), f1(tbl, 14), f3(tbl, 15)
    p_des, twist = f2(tbl, 16), f2(tbl, 17)
    pair_on, member, safety_m, activation_m = b1(tbl, 18), b2(tbl, 19), f1(tbl, 20), f1(tbl, 21)
    influence_m, J_pose, rate_pose, e_pose = f1(tbl, 22), f3(tbl, 23), f2(tbl, 24), f2(tbl, 25)
    ee_pos_error_m, ee_rot_error_rad, manip = f1(tbl, 26), f1(tbl, 27), f1(tbl, 28)
    manip_grad, betas, beta_arm, min_dist_m = f2(tbl, 29), f1(tbl, 30), f1(tbl, 31), f1(tbl, 32)
    min_margin_m, rcm_error_m, cam_arm, follow = f1(tbl, 33), f1(tbl, 34), i1(tbl, 35), i2(tbl, 36)
    n_follow, R_tip_camera, fov_params = i1(tbl, 37), f3(tbl, 38), f2(tbl, 39)
    fov_angles, fov_distance_m = f2(tbl, 40), f1(tbl, 41)
    J, b, w, C, d = f2(tbl, 42), f1(tbl, 43), f1(tbl, 44), f2(tbl, 45), f1(tbl, 46)
    k = R.shape[0]
    # Tip-pose rows and errors [m, rad].
    for i in range(k):
        nc = ncol[i]
        if flags[_POSITION_FIRST]:
            split_pose_rows(R[i, TIP], p[i, TIP], R_des[i], p_des[i], J_tip_local[i, :, :nc],
                            twist[i], scalars[_TRACKING_RATE], scalars[_MAX_LINEAR],
                            scalars[_MAX_ANGULAR], J_pose[i, :, :nc], rate_pose[i], e_pose[i])
        else:
            pose_rows_6d(R[i, TIP], p[i, TIP], R_des[i], p_des[i], J_tip_local[i, :, :nc],
                         twist[i], scalars[_TRACKING_RATE], scalars[_MAX_LINEAR],
                         scalars[_MAX_ANGULAR], J_pose[i, :, :nc], rate_pose[i], e_pose[i])
        d0 = p_des[i, 0] - p[i, TIP, 0]
        d1 = p_des[i, 1] - p[i, TIP, 1]
        d2 = p_des[i, 2] - p[i, TIP, 2]
        ee_pos_error_m[i] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        e = e_pose[i]
        ee_rot_error_rad[i] = math.sqrt(e[3] * e[3] + e[4] * e[4] + e[5] * e[5])
    # Manipulability and its gradient.
    m, grad = _manipulability_gradients(J_tip_world)
    manip[:] = m
    manip_grad[:] = grad
    # Transition gains, each arm's smallest distance and margin [m].
    _transition_gains_into(dist_m, pair_on, member, flags[_AVOID] != 0, safety_m,
                           activation_m, betas, beta_arm, min_dist_m, min_margin_m)
    P = dist_m.shape[0]
    R_shaft = R[:, SHAFT]
    p_shaft = p[:, SHAFT]
    J_shaft = J_lwa[:, SHAFT]
    for t in range(plan.shape[0]):
        kind, r0, nr = plan[t, 0], plan[t, 1], plan[t, 2]
        r1 = r0 + nr
        if kind == RCM:
            _rcm_level(R_shaft, p_shaft, J_shaft, trocars, col0, ncol, scalars[_RCM_RATE],
                       scalars[_MAX_LINEAR], plan[t, 3], J[r0:r1], b[r0:r1], rcm_error_m)
            w[r0:r1] = 1.0
        elif kind == TRACKED:
            tracked_rows(J_pose, rate_pose, plan[t, 3], plan[t, 4], col0, ncol, beta_arm,
                         tracked, plan[t, 5], J[r0:r1], b[r0:r1], w[r0:r1])
        elif kind == COLLISION:
            if P:
                _avoidance_rows(J_pairs, dist_m, d_dot_ext, betas, activation_m,
                                scalars[_COLLISION_RATE], scalars[_COLLISION_WEIGHT],
                                J[r0:r1], b[r0:r1], w[r0:r1])
        elif kind == MANIPULABILITY:
            _manipulability_rows(manip_grad, manip, col0, ncol, flags[_MANIP_ON] != 0,
                                 scalars[_MANIP_GAIN], scalars[_MANIP_WEIGHT], tracked,
                                 J[r0:r1], b[r0:r1], w[r0:r1])
        elif kind == CENTERING:
            _centering_rows(q_driven, middle, half, scalars[_CENTERING_RATE],
                            scalars[_CENTERING_WEIGHT], J[r0:r1], b[r0:r1], w[r0:r1])
        elif kind == DAMPER:
            if P:
                _damper_rows(J_pairs, dist_m, d_dot_ext, pair_on, flags[_DAMPER_ON] != 0,
                             safety_m, influence_m, scalars[_DAMPER_XI], MAX_SEPARATION_M_S,
                             C[r0:r1], d[r0:r1])
        elif kind == INSERTION:
            _insertion_level(R_shaft, p_shaft, J_shaft, trocars, col0, ncol,
                             flags[_INSERTION_ON] != 0, scalars[_SIGMA_MIN],
                             scalars[_SIGMA_MAX], scalars[_INSERTION_RATE], INFLUENCE_M,
                             INACTIVE_BOUND, C[r0:r1], d[r0:r1])
        elif kind == FIELD_OF_VIEW:
            fov_level(R, p, J_tip_local, col0, ncol, beta_arm, cam_arm, follow, n_follow,
                      R_tip_camera, fov_params, J[r0:r1], b[r0:r1], w[r0:r1], fov_angles,
                      fov_distance_m)
