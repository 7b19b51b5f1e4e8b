"""The hierarchy of tasks and limits wired into the HQP cascade, for any number of arms.

The levels are data (:func:`app.control.default_hierarchy.default_levels`,
:class:`app.control.hierarchy.Level`): each a
list of task and limit objects (:mod:`app.tasks`, :mod:`app.limits`) whose row
counts fix the QP sizes.  Default priority levels (highest first), over the
stacked driven joints of all arms (arm ``i`` owns its own ``n_driven`` columns,
:class:`app.control.configuration.ArmColumns`):

0. joint position/velocity limits -- solved in closed form (see
   :mod:`app.limits.joint_limits`) and imposed as hard bounds on every level;
1. ``rcm``: the RCM task of every arm;
2. ``safety``: one velocity-damper inequality per collision pair (if
   ``tasks.collision_damper``, independently of the soft avoidance switch: it is
   the hard safety layer) and two insertion limits per arm (the trocar stays
   on the shaft, :mod:`app.limits.insertion`), relaxed with slack; the optimal
   slack is kept below;
3. ``tracking``: tip tracking of every arm, weight ``1 - beta_arm``, blended
   with one collision-avoidance row per pair, weight ``beta_pair`` (the paper's
   smooth priority transition).  The tracked rows are the tip *position*
   (``tasks.tracking = "position_first"``, default) or the paper's 6D pose
   (``"6d"``);
4. ``hold``: the same tracking rows again, at weight 1 for an arm that an
   obstacle holds (``beta_arm = 1``, where the paper's weight ``1 - beta`` is 0)
   and 0 otherwise: it keeps that tip on its target in whatever freedom the
   avoidance leaves.  Without it the levels below moved a tool trapped in a
   sphere freely: the manipulability gradient drove it 18 cm deeper, to its
   insertion limit;
5. ``orientation`` (position-first only): the tip orientation, below its position;
6. ``manipulability``: one manipulability-gradient row per arm, and the
   joint-centering posture task when ``tasks.joint_centering`` is on; this
   level's damping is the final regularisation.

Every rate (RCM, tracking, insertion, collision, damper) is capped at half the
error per control period (:func:`app.tasks.base.discrete_rate_per_s`), so the
loops stay stable at any control period.

:class:`HqpController` owns the kinematic states, the collision shapes and the
QP objects; :meth:`HqpController.step` is one control cycle.  It never returns a
non-finite velocity.  When a level fails (or the cycle's solver time budget runs
out) below ``safety``, the solution of the levels above it is kept: it already
satisfies the RCM, the joint limits, the dampers and the insertion limits, and
the lower levels only add objectives.  When ``rcm`` or ``safety`` itself fails
the arms hold still (``dq = 0``).  Either way ``ok`` is False and the message
names the level.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from app.control.assembly import CompiledAssembly
from app.control.compiled_cycle import CompiledCycle
from app.control.configuration import Configuration
from app.control.default_hierarchy import default_levels
from app.control.hierarchy import Hierarchy, Level
from app.control.settings import (
    CameraConfig,
    CollisionConfig,
    ObstacleSample,
    Settings,
    TargetSample,
    TaskConfig,
)
from app.errors import SolverError
from app.geometry.pairs import PairBatch, PairResult
from app.hqp import HierarchicalQP, LevelReport
from app.hqp.kernels import warm_up as warm_up_kernels
from app.limits.insertion import (
    INFLUENCE_M,
    LINEAR_MARGIN_M,
    insertion_screen,
    insertion_step_fraction,
)
from app.limits.joint_limits import JointLimits
from app.model.collision import CAPSULES
from app.model.robot import ArmModel
from app.model.state import ArmState, euler_step
from app.tasks.field_of_view import CameraReport, FieldOfView
from app.tasks.rcm import Rcm, rcm_error_m

__all__ = ["MAX_STEP_RAD", "ArmReport", "HqpController", "ObstacleSample", "StepResult",
           "TargetSample", "default_levels"]

MAX_STEP_RAD = 0.005
"""Largest joint motion in one control period [rad] (a velocity cap of 0.005/dt)."""
HARD_LEVELS = 2
"""The first levels (``rcm``, ``safety``) must be solved, else the arms hold still."""


@dataclass
class ArmReport:
    """Per-arm quantities at the *input* state of a cycle.

    Attributes:
        ee_pos_error_m: |p_des - p_tip| [m].
        ee_rot_error_rad: angle of R_tip^T R_des [rad].
        rcm_error_m: distance from the trocar to the shaft line [m].
        manipulability: sqrt(det(J J^T)) of the 6 x n_driven tip Jacobian.
        beta: transition gain of this arm (max over its pairs).
        min_distance_m: smallest distance of this tool to an obstacle or another tool [m].
        min_margin_m: smallest distance above the pair's own safety distance [m]
            (negative: a contact).
        insertion_m: the trocar's arc length along the shaft from the tool base
            (:func:`app.limits.insertion.trocar_arc_length`) [m]; the insertion
            limits keep it within ``[tasks.shaft_trocar_min_m, shaft_trocar_max_m]``.
    """

    ee_pos_error_m: float
    ee_rot_error_rad: float
    rcm_error_m: float
    manipulability: float
    beta: float
    min_distance_m: float
    min_margin_m: float = float("inf")
    insertion_m: float = float("nan")


@dataclass
class StepResult:
    """One control cycle: joint velocities per arm [rad/s] and diagnostics."""

    dq: list[np.ndarray]
    arms: list[ArmReport]
    batch: PairBatch
    betas: np.ndarray
    ok: bool
    message: str
    levels: Sequence[LevelReport] = field(default_factory=list)
    phases_us: dict[str, float] = field(default_factory=dict)
    contacts: list[str] = field(default_factory=list)
    """Labels of pairs closer than the safety distance at the input state."""
    cameras: list[CameraReport] = field(default_factory=list)
    """Every camera arm's view of the tips it follows (:mod:`app.tasks.field_of_view`)."""

    @property
    def pairs(self) -> list[PairResult]:
        """Every collision pair's distance, witness points and Jacobian row."""
        return self.batch.results()


class HqpController:
    """Hierarchical controller of any number of surgical manipulators.

    Args:
        arms: arm models (their order fixes the column blocks of ``dq``).
        trocars_m: trocar point of each arm [m].
        obstacles: each obstacle's collision shape (an object with ``geometry``,
            ``transform`` and ``place(position_m, rotation)``, e.g.
            :class:`app.scenario.obstacles.SphereShape`; placed with ``rotation``
            ``None``, a shape takes its own fixed orientation, which the controller
            reads off ``transform`` once until a sample turns it).
        tasks, collision: the controller's configuration (:mod:`app.control.settings`).
        dt_s: control period [s].
        obstacle_names: labels of the obstacles (default ``obstacle<k>``).
        max_step_rad: largest joint motion per period [rad] (:data:`MAX_STEP_RAD`).
        levels: the hierarchy (default :func:`default_levels`); the first
            :data:`HARD_LEVELS` must be solved.
        cameras: endoscope-holder arms (:class:`app.control.settings.CameraConfig`).
    """

    def __init__(self, arms: list[ArmModel], trocars_m: list[np.ndarray], obstacles: list,
                 tasks: TaskConfig, collision: CollisionConfig, dt_s: float,
                 obstacle_names: list[str] | None = None,
                 max_step_rad: float = MAX_STEP_RAD, levels: list[Level] | None = None,
                 cameras: list[CameraConfig] | None = None) -> None:
        self.arms = arms
        self.dt_s = float(dt_s)
        self.tasks = tasks
        self.collision = collision
        self.n_arms = len(arms)
        shapes = list(obstacles)
        if any(not hasattr(o, "transform") for o in shapes):
            raise TypeError("obstacles: collision shapes with geometry, transform and place() "
                            "(e.g. app.scenario.obstacles.SphereShape(radius_m))")
        names = obstacle_names or [f"obstacle{i}" for i in range(len(shapes))]
        self.config = Configuration(arms, trocars_m, shapes, names, tasks.tracking)
        self.coherent_pairs = True
        """Far pairs measured only when they may have come closer, in :meth:`step`
        (:class:`~app.geometry.coherence.PairCoherence`; the same joint velocities)."""
        self._insertion_probes = [ArmState(a) for a in self.arms]
        """Scratch states of the exact insertion check (:meth:`_keep_insertion`)."""
        self._sigmas = np.zeros(self.n_arms)
        """Each trocar's arc length this cycle [m] (the screen writes it)."""
        self._insertion_check = np.zeros(self.n_arms, dtype=np.bool_)
        """Per arm: this cycle's step is checked on the exact kinematics."""
        self.insertion_scaled_steps = 0
        """Cycles whose step was scaled to keep an insertion bound (:meth:`_keep_insertion`)."""
        cfg = self.config
        self.n = cfg.n
        self.columns = cfg.columns
        self._blocks = [self.columns.block(i) for i in range(self.n_arms)]
        """Each arm's columns of the stacked step."""
        self.states = cfg.states
        self.capsules = cfg.capsules
        self.obstacles = shapes
        self.obstacle_names = list(names)
        """Each obstacle's label (the pairs' ``|name``)."""
        self.pairs = cfg.pairs
        self.n_pairs = cfg.n_pairs
        self.rcm_rows = tasks.rcm_rows
        self.tracking_mode = tasks.tracking
        self.joint_centering = tasks.joint_centering
        self.cameras = list(cameras or [])
        for cam in self.cameras:
            cfg.tracked[cam.arm] = 0.0
        self.hierarchy = Hierarchy(levels if levels is not None
                                   else default_levels(tasks, self.cameras), cfg)
        self.specs = self.hierarchy.specs
        self.assembly = CompiledAssembly(self.hierarchy, cfg)
        """The hierarchy's rows, the pose rows, manipulability and gains in one call."""
        # A joint moves at most MAX_STEP_RAD per period: the Euler step's second-order
        # error (the shaft turning about the trocar by w dt leaves the RCM by about
        # (w dt)^2 r / 2) then stays far below 0.1 mm at long periods.  At 1 ms the cap
        # (5 rad/s) is above every joint's own limit (at most 3.2 rad/s); at 20 ms it
        # is 0.25 rad/s.  Figures in README ("How it works").
        self.joint_limits = JointLimits(arms, self.dt_s, max_step_rad)
        # rcm and safety must be solved (else hold still); below them a failure keeps
        # the levels above (RCM, limits and dampers hold; see the module docstring).
        self.hqp = HierarchicalQP(self.n, self.specs, hard_levels=HARD_LEVELS, warm_up=False)
        self.capsule_names = CAPSULES
        self._rcm_task = next((t for t in self.hierarchy.tasks() if isinstance(t, Rcm)), None)
        self._fov_task = next((t for t in self.hierarchy.tasks()
                               if isinstance(t, FieldOfView)), None)
        self._cycle = CompiledCycle(cfg, self.joint_limits)
        """The first two of the cycle's compiled calls and their arguments."""
        self._apply_settings()
        self._warm_up()

    def _apply_settings(self) -> None:
        """Derive what the cycle reads from ``tasks`` and ``collision``: the discrete
        rates and which pairs have rows (:class:`app.control.settings.Settings`)."""
        self.settings = Settings.derive(self.tasks, self.collision, self.dt_s,
                                        self.config.is_tool_tool, self.config.own_safety_m)
        cfg = self.tasks
        self.assembly.configure(self.settings, cfg.tracking_max_linear_m_s,
                                cfg.tracking_max_angular_rad_s)

    def _warm_up(self) -> None:
        """One throw-away cycle at the neutral configuration, then the cascade's other
        kernels (the fallback solver's): every compiled kernel of the cycle is
        compiled (or loaded from numba's cache) here, never mid-control."""
        q = [a.neutral() for a in self.arms]
        self.config.load_joints(q)
        self._cycle.kinematics()  # the tips (not update_kinematics: see compiled_cycle)
        targets = [TargetSample(st.T_world_tip.copy(), np.zeros(6)) for st in self.states]
        far = [ObstacleSample(np.full(3, 1e3), np.zeros(3)) for _ in self.obstacles]
        self.integrate(q, self.step(q, targets, far).dq)
        self.hqp.reset()
        # The exact insertion check's probe (kinematics, arc length and its Jacobian on
        # a probe's strided arrays): bounds that the probe's state keeps, one probe.
        for i, probe in enumerate(self._insertion_probes):
            insertion_step_fraction(probe, q[i], np.zeros(int(self.columns.ncol[i])), self.dt_s,
                                    self.config.trocars_m[i], -1.0, 1e3, 2e3)
        # The cascade's kernels last (a throw-away cycle compiles the ones it takes):
        # a first start compiles them in a process of their own meanwhile
        # (app.runtime.first_start), so this finds them cached.
        warm_up_kernels(self.n)

    def configure(self, tasks: TaskConfig | None = None,
                  collision: CollisionConfig | None = None) -> None:
        """Change switches, gains and distances between cycles (sizes stay fixed).

        ``rcm_rows``, ``tracking`` and ``joint_centering`` cannot change after
        construction (they shape the hierarchy).
        """
        if tasks is not None:
            if (tasks.rcm_rows != self.rcm_rows or tasks.tracking != self.tracking_mode
                    or tasks.joint_centering != self.joint_centering):
                raise ValueError("rcm_rows, tracking and joint_centering are fixed when the "
                                 "controller is built")
            self.tasks = tasks
        if collision is not None:
            self.collision = collision
        self._apply_settings()

    # ------------------------------------------------------------------ helpers
    def update_kinematics(self, q: list[np.ndarray]) -> None:
        """Refresh every arm's kinematics and capsule placements at ``q`` [rad]."""
        self.config.update_kinematics(q)

    def evaluate_pair_batch(self, obstacles: list[ObstacleSample]) -> PairBatch:
        """Distances and Jacobian rows of every pair as arrays (kinematics must be current)."""
        return self.config.update_pairs(obstacles)

    def evaluate_pairs(self, obstacles: list[ObstacleSample]) -> list[PairResult]:
        """Distances and Jacobian rows of every pair, one result each."""
        return self.evaluate_pair_batch(obstacles).results()

    # --------------------------------------------------------------- the cycle
    def step(self, q: list[np.ndarray], targets: list[TargetSample],
             obstacles: list[ObstacleSample]) -> StepResult:
        """One control cycle at joint positions ``q`` (one vector per arm, all joints).

        Returns joint velocities of each arm's driven joints [rad/s]; all zeros when
        a hard level fails (``ok`` False, ``message`` says why).

        The rows are three compiled calls around coal (:mod:`app.control.compiled_cycle`,
        :class:`~app.control.assembly.CompiledAssembly`); the result's phases [us] are:
        ``kinematics``, the inputs and the first call (kinematics, the pairs' plan and
        closed forms); ``distances``, coal's pairs; ``assembly``, the pairs' rows, the
        box and the level rows; ``qp``, the cascade and the insertion check.

        Raises:
            ValueError: the inputs do not fit the controller (arms, obstacles or
                targets counted or shaped otherwise), or an obstacle's sample is not
                finite (its pairs would keep their last distances).
        """
        t0 = time.perf_counter()
        cfg, settings, cycle = self.config, self.settings, self._cycle
        cfg.load_joints(q)
        cfg.place_obstacles(obstacles)
        cfg.set_targets(targets)
        distance = np.empty(self.n_pairs)
        n_idx, m = cycle.front(cfg.far(settings.far_m if self.coherent_pairs else None),
                               distance)
        if n_idx < 0:
            ob = obstacles[m]
            raise ValueError(f"obstacles[{m}] ({self.obstacle_names[m]}): not finite "
                             f"(centre_m {np.asarray(ob.centre_m).tolist()}, velocity_m_s "
                             f"{np.asarray(ob.velocity_m_s).tolist()}, rotation and angular "
                             f"velocity finite or None)")
        t1 = time.perf_counter()
        coherence = cfg.coherence
        if m:
            coherence.measure_rest(distance, m)
        coherence.measured = n_idx
        t2 = time.perf_counter()
        p_a, p_b, J_pairs, d_dot_ext = cycle.back(n_idx, self.tasks.joint_limit_gain, distance)
        batch = cfg.batch = PairBatch(distance, p_a, p_b, J_pairs, d_dot_ext)
        self.assembly.rows(cfg, settings, J_pairs, distance, d_dot_ext)
        self.assembly.after(cfg, settings)
        problems = self.hierarchy.problems
        t3 = time.perf_counter()

        ok, message = True, ""
        levels: Sequence[LevelReport] = []
        try:
            result = self.hqp.solve(cycle.lower, cycle.upper, problems, self.hierarchy.stacked)
            dq_all = result.dq  # in the box and finite (the cascade raises otherwise)
            levels = result.levels
            if result.failure:
                ok, message = False, result.failure
        except SolverError as exc:
            ok, message = False, str(exc)
            dq_all = np.zeros(self.n)
        t = self.tasks
        sigmas = self._sigmas
        n_check = insertion_screen(
            cfg.R_shaft, cfg.p_shaft_m, cfg.J_shaft, cfg.trocars_m, cfg.columns.col0,
            cfg.columns.ncol, dq_all, self.dt_s, ok and t.insertion_limits,
            t.shaft_trocar_min_m, t.shaft_trocar_max_m, INFLUENCE_M, LINEAR_MARGIN_M, sigmas,
            self._insertion_check)
        if n_check:
            dq_all = self._keep_insertion(q, dq_all, batch, sigmas)
        t4 = time.perf_counter()

        rcm_error = (self._rcm_task.error_m if self._rcm_task is not None
                     else np.array([rcm_error_m(st, t) for st, t in zip(
                         self.states, self.config.trocars_m, strict=True)]))
        margins = cfg.min_margin_m.tolist()
        reports = [ArmReport(*values) for values in zip(
            cfg.ee_pos_error_m.tolist(), cfg.ee_rot_error_rad.tolist(), rcm_error.tolist(),
            cfg.manipulability.tolist(), cfg.beta_arm.tolist(), cfg.min_distance_m.tolist(),
            margins, sigmas.tolist(), strict=True)]
        phases = {  # docstring of step
            "kinematics": (t1 - t0) * 1e6,
            "distances": (t2 - t1) * 1e6,
            "assembly": (t3 - t2) * 1e6,
            "qp": (t4 - t3) * 1e6,
        }
        dist = batch.distance_m
        contacts = ([self.pairs[j].label for j in np.flatnonzero(dist < settings.safety_m)]
                    if self.n_pairs and any(m < 0.0 for m in margins) else [])
        return StepResult([dq_all[b].copy() for b in self._blocks], reports,
                          batch, cfg.betas.copy(), ok, message, levels, phases, contacts,
                          self._fov_task.reports if self._fov_task is not None else [])

    def _keep_insertion(self, q: list[np.ndarray], dq_all: np.ndarray, batch: PairBatch,
                        sigmas: np.ndarray) -> np.ndarray:
        """Scale the step so that no trocar passes an insertion bound on the exact
        kinematics (:func:`app.limits.insertion.insertion_step_fraction`); ``sigmas``:
        each trocar's arc length at ``q`` [m].

        Only the arms that :func:`~app.limits.insertion.insertion_screen` flagged
        (near a bound, by the linear prediction) are checked.  An arm's step is
        scaled alone unless it is near another arm (a tool-tool pair within its far
        distance), whose pair rows involve both steps: then the whole step is
        scaled, which keeps every inequality row with a non-negative bound
        (``a C dq <= C dq <= d``) and slows every task.
        """
        t = self.tasks
        lo, hi = t.shaft_trocar_min_m, t.shaft_trocar_max_m
        fractions = np.ones(self.n_arms)
        for i in np.flatnonzero(self._insertion_check).tolist():
            fractions[i] = insertion_step_fraction(
                self._insertion_probes[i], q[i], dq_all[self._blocks[i]], self.dt_s,
                self.config.trocars_m[i], float(sigmas[i]), lo, hi)
        if fractions.min() >= 1.0:
            return dq_all
        self.insertion_scaled_steps += 1
        out = dq_all.copy()
        near = batch.distance_m < self.settings.far_m if self.n_pairs else np.zeros(0, bool)
        for arm in (int(k) for k in np.flatnonzero(fractions < 1.0)):
            coupled = any(near[j] and p.arm_b is not None and arm in (p.arm_a, p.arm_b)
                          for j, p in enumerate(self.pairs))
            if coupled:
                return dq_all * float(fractions.min())
            out[self._blocks[arm]] *= fractions[arm]
        return out

    def integrate(self, q: list[np.ndarray], dq: list[np.ndarray]) -> list[np.ndarray]:
        """Explicit Euler step of the driven joints: ``q + dq dt`` (grasp unchanged;
        :func:`app.model.state.euler_step`)."""
        dt = self.dt_s
        out = []
        for qi, dqi in zip(q, dq, strict=True):
            qa = np.ascontiguousarray(qi, dtype=float)  # the kernel's one signature
            da = np.ascontiguousarray(dqi, dtype=float)
            if qa.ndim != 1 or da.ndim != 1 or da.shape[0] > qa.shape[0]:
                raise ValueError(f"integrate: q of shape {qa.shape} and dq of shape "
                                 f"{da.shape} (one vector each, dq no longer than q)")
            out.append(euler_step(qa, da, dt))
        return out
