"""The two-arm hierarchy: tasks and limits wired into the HQP cascade.

Priority levels (highest first), over the stacked driven joints of all arms:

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
6. ``manipulability``: one manipulability-gradient row per arm; this level's
   damping is the final regularisation.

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
from dataclasses import dataclass, field

import numpy as np

from app.assembly import assemble_levels
from app.errors import SolverError
from app.hqp import HierarchicalQP, LevelProblem, LevelReport, LevelSpec
from app.limits import joint_velocity_bounds
from app.limits.insertion import INFLUENCE_M as INSERTION_INFLUENCE_M
from app.model.collision import CAPSULES, CapsuleShape, tool_capsules
from app.model.obstacles import ObstacleShape
from app.model.robot import N_CONTROLLED, ArmModel
from app.model.state import ArmState
from app.scenario.spec import CollisionSpec, TaskSpec
from app.scenario.trajectory import TargetSample
from app.tasks.base import (
    INACTIVE_BOUND,
    InequalityRows,
    TaskRows,
    discrete_rate_per_s,
    vec_norm,
)
from app.tasks.collision import (
    CollisionPair,
    PairBatch,
    PairIndex,
    PairResult,
    evaluate_pairs,
    place_capsules,
)
from app.tasks.manipulability import manipulability_gradients
from app.tasks.pose import PoseTask
from app.tasks.rcm import RcmTask

N = N_CONTROLLED
MAX_STEP_RAD = 0.005
"""Largest joint motion in one control period [rad] (a velocity cap of 0.005/dt)."""


@dataclass
class ObstacleSample:
    """An obstacle at one instant: its origin [m] and that point's velocity [m/s];
    optionally its orientation (3x3, world from obstacle; ``None``: the spec's
    ``rpy_rad``) and angular velocity [rad/s] (``None``: not turning)."""

    centre_m: np.ndarray
    velocity_m_s: np.ndarray
    rotation: np.ndarray | None = None
    angular_velocity_rad_s: np.ndarray | None = None


@dataclass
class ArmReport:
    """Per-arm quantities at the *input* state of a cycle.

    Attributes:
        ee_pos_error_m: |p_des - p_tip| [m].
        ee_rot_error_rad: angle of R_tip^T R_des [rad].
        rcm_error_m: distance from the trocar to the shaft line [m].
        manipulability: sqrt(det(J J^T)) of the 6x9 tip Jacobian.
        beta: transition gain of this arm (max over its pairs).
        min_distance_m: smallest distance of this tool to an obstacle or the other tool [m].
    """

    ee_pos_error_m: float
    ee_rot_error_rad: float
    rcm_error_m: float
    manipulability: float
    beta: float
    min_distance_m: float


@dataclass
class StepResult:
    """One control cycle: joint velocities per arm [rad/s] and diagnostics."""

    dq: list[np.ndarray]
    arms: list[ArmReport]
    batch: PairBatch
    betas: np.ndarray
    ok: bool
    message: str
    levels: list[LevelReport] = field(default_factory=list)
    phases_us: dict[str, float] = field(default_factory=dict)
    contacts: list[str] = field(default_factory=list)
    """Labels of pairs closer than the safety distance at the input state."""

    @property
    def pairs(self) -> list[PairResult]:
        """Every collision pair's distance, witness points and Jacobian row."""
        return self.batch.results()


class HqpController:
    """Hierarchical controller of one or two surgical manipulators.

    Args:
        arms: arm models (their order fixes the column blocks of ``dq``).
        trocars_m: trocar point of each arm [m].
        obstacles: the obstacles' shapes (:class:`~app.model.obstacles.ObstacleShape`).
        tasks, collision: gains and switches (see :mod:`app.scenario.spec`).
        dt_s: control period [s].
        max_step_rad: largest joint motion per period [rad] (:data:`MAX_STEP_RAD`).
    """

    def __init__(self, arms: list[ArmModel], trocars_m: list[np.ndarray],
                 obstacles: list[ObstacleShape], tasks: TaskSpec, collision: CollisionSpec,
                 dt_s: float, obstacle_names: list[str] | None = None,
                 max_step_rad: float = MAX_STEP_RAD) -> None:
        self.arms = arms
        self.dt_s = float(dt_s)
        self.tasks = tasks
        self.collision = collision
        self.n_arms = len(arms)
        self.n = N * self.n_arms
        self.states = [ArmState(a) for a in arms]
        self.rcm = [RcmTask(np.asarray(t, float), tasks.rcm_gain_per_s, tasks.rcm_rows,
                            tasks.tracking_max_linear_m_s)
                    for t in trocars_m]
        self.pose = PoseTask(tasks.tracking_gain_per_s, tasks.tracking_max_linear_m_s,
                             tasks.tracking_max_angular_rad_s)
        self.capsules = [[CapsuleShape(s) for s in tool_capsules(a.geometry)] for a in arms]
        self.obstacles = list(obstacles)
        names = obstacle_names or [f"obstacle{i}" for i in range(len(self.obstacles))]
        self.pairs: list[CollisionPair] = []
        for i, arm in enumerate(arms):
            for c in self.capsules[i]:
                for k, shape in enumerate(self.obstacles):
                    self.pairs.append(CollisionPair(f"{arm.name}.{c.spec.name}|{names[k]}", i, c,
                                                    obstacle=shape, obstacle_index=k))
        # Tool-tool pairs always exist and are always measured (a contact is reported
        # whatever is switched on); ``collision.tool_tool`` only switches their rows.
        for a in range(self.n_arms):
            for b in range(a + 1, self.n_arms):
                for ca in self.capsules[a]:
                    for cb in self.capsules[b]:
                        self.pairs.append(CollisionPair(
                            f"{arms[a].name}.{ca.spec.name}|{arms[b].name}.{cb.spec.name}",
                            a, ca, arm_b=b, capsule_b=cb))
        self.n_pairs = len(self.pairs)
        self._tool_tool = np.array([p.is_tool_tool for p in self.pairs], dtype=bool)
        self._pair_index = PairIndex(self.pairs)
        # _pair_member[i, k]: pair k involves arm i.
        self._pair_member = np.zeros((self.n_arms, self.n_pairs), dtype=bool)
        for k, p in enumerate(self.pairs):
            self._pair_member[p.arm_a, k] = True
            if p.arm_b is not None:
                self._pair_member[p.arm_b, k] = True
        self.rcm_rows = tasks.rcm_rows
        self.tracking_mode = tasks.tracking
        split = tasks.tracking == "position_first"
        self._track_rows = 3 if split else 6
        k = self.n_arms
        specs = [LevelSpec("rcm", self.rcm_rows * k, damping=tasks.damping)]
        # The safety level exists whenever there are pairs, so that switching the
        # damper on or off live (``configure``) never changes the QP sizes.
        # Safety rows: one damper per pair, then two insertion limits per arm.
        self.n_safety = self.n_pairs + 2 * k
        specs.append(LevelSpec("safety", 0, self.n_safety, damping=tasks.damping,
                               slack_weight=1.0))
        specs.append(LevelSpec("tracking", self._track_rows * k + self.n_pairs,
                               damping=tasks.damping))
        specs.append(LevelSpec("hold", self._track_rows * k, damping=tasks.damping))
        if split:
            specs.append(LevelSpec("orientation", 3 * k, damping=tasks.damping))
        specs.append(LevelSpec("manipulability", k, damping=max(tasks.damping, 1e-4)))
        self.specs = specs
        # rcm and safety must be solved (else hold still); below them a failure keeps
        # the levels above (RCM, limits and dampers hold; see the module docstring).
        self.hqp = HierarchicalQP(self.n, specs, hard_levels=2)
        self._q_lower = np.concatenate([a.q_lower[:N] for a in arms])
        self._q_upper = np.concatenate([a.q_upper[:N] for a in arms])
        # A joint moves at most MAX_STEP_RAD per period: the Euler step's second-order
        # error (the shaft turning about the trocar by w dt leaves the RCM by about
        # (w dt)^2 r / 2) then stays far below 0.1 mm at long periods.  At 1 ms the cap
        # (5 rad/s) is above every joint's own limit (at most 3 rad/s); at 20 ms it is
        # 0.25 rad/s.  Figures in README ("How it works").
        self._v_max = np.minimum(np.concatenate([a.v_max[:N] for a in arms]),
                                 max_step_rad / self.dt_s)
        self.capsule_names = CAPSULES
        self._trocars = np.array([task.trocar_m for task in self.rcm], dtype=float).reshape(-1, 3)
        self._ones_rcm = np.ones(self.rcm_rows * self.n_arms)
        self._ones_orientation = np.ones(3 * self.n_arms if split else 0)
        self._no_rows = TaskRows(np.zeros((0, self.n)), np.zeros(0), np.zeros(0))
        self._apply_settings()
        self._warm_up()

    def _apply_settings(self) -> None:
        """Derive what the cycle reads from ``tasks`` and ``collision``: the discrete
        rates (:func:`discrete_rate_per_s`) and which pairs have rows."""
        cfg, col, dt = self.tasks, self.collision, self.dt_s
        self._rcm_rate = discrete_rate_per_s(cfg.rcm_gain_per_s, dt)
        self._insertion_rate = discrete_rate_per_s(cfg.insertion_gain_per_s, dt)
        self._collision_rate = discrete_rate_per_s(cfg.collision_gain_per_s, dt)
        # The damper bound xi (d - d_s) / (d_i - d_s) is a rate xi / (d_i - d_s) times
        # the margin; discretise that rate and express it as xi again.
        gap = col.damper_influence_distance_m - col.safety_distance_m
        self._damper_xi = (discrete_rate_per_s(col.damper_xi_m_s / gap, dt) * gap
                           if gap > 0.0 else col.damper_xi_m_s)
        self.pose = PoseTask(discrete_rate_per_s(cfg.tracking_gain_per_s, dt),
                             cfg.tracking_max_linear_m_s, cfg.tracking_max_angular_rad_s)
        for task in self.rcm:
            task.gain_per_s = self._rcm_rate
            task.max_rate_m_s = cfg.tracking_max_linear_m_s
        self._pair_on = ~self._tool_tool | col.tool_tool

    def _warm_up(self) -> None:
        """One throw-away cycle at the neutral configuration: every compiled kernel of
        the cycle is compiled (or loaded from numba's cache) here, never mid-control."""
        q = [a.neutral() for a in self.arms]
        self.update_kinematics(q)
        targets = [TargetSample(st.T_world_tip.copy(), np.zeros(6)) for st in self.states]
        far = [ObstacleSample(np.full(3, 1e3), np.zeros(3)) for _ in self.obstacles]
        self.step(q, targets, far)
        self.hqp.reset()

    def configure(self, tasks: TaskSpec | None = None,
                  collision: CollisionSpec | None = None) -> None:
        """Change switches, gains and distances between cycles (sizes stay fixed).

        ``rcm_rows`` and ``tracking`` cannot change after construction (they set the
        QP sizes).
        """
        if tasks is not None:
            if tasks.rcm_rows != self.rcm_rows or tasks.tracking != self.tracking_mode:
                raise ValueError("rcm_rows and tracking are fixed when the controller is built")
            self.tasks = tasks
        if collision is not None:
            self.collision = collision
        self._apply_settings()

    # ------------------------------------------------------------------ helpers
    def _block(self, i: int) -> slice:
        return slice(N * i, N * (i + 1))

    def update_kinematics(self, q: list[np.ndarray]) -> None:
        """Refresh every arm's kinematics and capsule placements at ``q`` [rad]."""
        for st, qi, caps in zip(self.states, q, self.capsules, strict=True):
            st.update(qi)
            place_capsules(st, caps)

    def evaluate_pair_batch(self, obstacles: list[ObstacleSample]) -> PairBatch:
        """Distances and Jacobian rows of every pair as arrays (kinematics must be current)."""
        for shape, ob in zip(self.obstacles, obstacles, strict=True):
            shape.place(ob.centre_m, ob.rotation)
        return evaluate_pairs(self.pairs, self.states, [ob.velocity_m_s for ob in obstacles],
                              self.n, self._pair_index,
                              [ob.angular_velocity_rad_s for ob in obstacles],
                              [ob.centre_m for ob in obstacles])

    def evaluate_pairs(self, obstacles: list[ObstacleSample]) -> list[PairResult]:
        """Distances and Jacobian rows of every pair, one result each."""
        return self.evaluate_pair_batch(obstacles).results()

    # --------------------------------------------------------------- the cycle
    def step(self, q: list[np.ndarray], targets: list[TargetSample],
             obstacles: list[ObstacleSample]) -> StepResult:
        """One control cycle at joint positions ``q`` (one 10-vector per arm).

        Returns joint velocities of the driven joints per arm (9 each) [rad/s];
        all zeros when a QP fails (``ok`` False, ``message`` says why).
        """
        t0 = time.perf_counter()
        cfg, col = self.tasks, self.collision
        self.update_kinematics(q)
        t1 = time.perf_counter()
        batch = self.evaluate_pair_batch(obstacles)
        dist = batch.distance_m
        t2 = time.perf_counter()

        # Pose rows and the manipulability gradient need pinocchio / batched algebra;
        # everything else is placed by one compiled call (app.assembly).
        k = self.n_arms
        J_pose = np.empty((k, 6, N))
        rate_pose = np.empty((k, 6))
        ee_pos, ee_rot = [], []
        pose_rows = (self.pose.split_rows_and_error if self._track_rows == 3
                     else self.pose.rows_and_error)
        for i, (st, tg) in enumerate(zip(self.states, targets, strict=True)):
            J_pose[i], rate_pose[i], e = pose_rows(st, tg.T_world_target, tg.twist_body)
            ee_pos.append(vec_norm(tg.T_world_target.translation - st.T_world_tip.translation))
            ee_rot.append(vec_norm(e[3:]))
        manip, grads = manipulability_gradients(np.array([st.J_tip_world for st in self.states]))
        shafts = [st.T_world_shaft for st in self.states]
        (J1, b1, C, d, J3, b3, w3, Jh, bh, wh, Jo, bo, J4, b4, w4, betas, beta_arm, min_dist,
         rcm_error) = assemble_levels(
            np.array([T.rotation for T in shafts]), np.array([T.translation for T in shafts]),
            np.array([st.J_shaft_lwa for st in self.states]), self._trocars,
            self._rcm_rate, cfg.tracking_max_linear_m_s, self.rcm_rows,
            cfg.insertion_limits, cfg.shaft_trocar_min_m, cfg.shaft_trocar_max_m,
            self._insertion_rate, INSERTION_INFLUENCE_M, J_pose, rate_pose, self._track_rows,
            grads, manip,
            cfg.manipulability, cfg.manipulability_gain_per_s, cfg.manipulability_weight,
            dist, batch.d_dot_ext, batch.J, self._pair_member, self._pair_on,
            cfg.collision_avoidance, cfg.collision_damper, col.activation_distance_m,
            col.safety_distance_m, col.damper_influence_distance_m, self._damper_xi,
            self._collision_rate, cfg.collision_weight, INACTIVE_BOUND)
        n = self.n
        problems = [
            LevelProblem(TaskRows(J1, b1, self._ones_rcm)),
            LevelProblem(self._no_rows, InequalityRows(C, d)),
            LevelProblem(TaskRows(J3, b3, w3)),
            LevelProblem(TaskRows(Jh, bh, wh)),
        ]
        if self._track_rows == 3:
            problems.append(LevelProblem(TaskRows(Jo, bo, self._ones_orientation)))
        problems.append(LevelProblem(TaskRows(J4, b4, w4)))
        t3 = time.perf_counter()

        q_all = np.concatenate([qi[:N] for qi in q])
        lower, upper = joint_velocity_bounds(q_all, self._q_lower, self._q_upper, self._v_max,
                                             self.dt_s, cfg.joint_limit_gain)
        ok, message = True, ""
        levels: list[LevelReport] = []
        try:
            result = self.hqp.solve(lower, upper, problems)
            dq_all = result.dq
            levels = result.levels
            if not np.all(np.isfinite(dq_all)):
                raise SolverError("cascade", "non-finite joint velocity")
            if result.failure:
                ok, message = False, result.failure
        except SolverError as exc:
            ok, message = False, str(exc)
            dq_all = np.zeros(n)
        t4 = time.perf_counter()

        reports = [
            ArmReport(ee_pos[i], ee_rot[i], float(rcm_error[i]), float(manip[i]),
                      float(beta_arm[i]), float(min_dist[i]))
            for i in range(self.n_arms)
        ]
        phases = {
            "kinematics": (t1 - t0) * 1e6,
            "distances": (t2 - t1) * 1e6,
            "assembly": (t3 - t2) * 1e6,
            "qp": (t4 - t3) * 1e6,
        }
        contacts = ([self.pairs[j].label for j in np.flatnonzero(dist < col.safety_distance_m)]
                    if self.n_pairs and dist.min() < col.safety_distance_m else [])
        return StepResult([dq_all[self._block(i)].copy() for i in range(self.n_arms)], reports,
                          batch, betas, ok, message, levels, phases, contacts)

    def integrate(self, q: list[np.ndarray], dq: list[np.ndarray]) -> list[np.ndarray]:
        """Explicit Euler step of the driven joints: ``q + dq dt`` (grasp unchanged)."""
        out = []
        for qi, dqi in zip(q, dq, strict=True):
            qn = qi.copy()
            qn[:N] += dqi * self.dt_s
            out.append(qn)
        return out
