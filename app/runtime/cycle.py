"""The one control cycle every driver of the controller runs: headless runs
(:mod:`app.sim.runner`), the live loop (:class:`~app.runtime.control_loop.ControlLoop`,
paced on its thread or stepped by ``run_cycles``) and through it the replay of a
session, the drag bench and the soak.

:class:`CycleDriver` owns one scene's simulated state: the joints, the simulated
time and cycle index, and where the obstacles are.  Each :meth:`~CycleDriver.step`
samples the targets (a gizmo pose set by the user, else the scenario's trajectory)
and the obstacles (a dragged one follows its gizmo at a bounded speed, else its
scripted motion) at the simulated time ``t_k = k dt``, steps the HQP controller at
``q_k``, integrates to ``q_{k+1}`` and advances the time by exactly ``dt``.  Pacing,
inputs, snapshots and statistics are the live loop's business; logs the runner's.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from app.control.controller import HqpController, ObstacleSample, StepResult
from app.runtime.inputs import InputState, LiveSettings, PoseInput
from app.scenario import load_scenario
from app.scenario.scene import Scene, build_scene, camera_configs, obstacle_shapes
from app.scenario.spec import CircleTarget, Scenario
from app.scenario.trajectory import TargetSample, rotation_from_rpy

OBSTACLE_FOLLOW_SPEED_M_S = 0.25
"""A dragged obstacle moves towards its gizmo at most this fast [m/s]: its motion
stays continuous and its velocity (the controller's feed-forward) is known."""
OBSTACLE_FOLLOW_RATE_RAD_S = 2.0
"""... and turns towards the gizmo's orientation at most this fast [rad/s] (shapes
other than spheres), its angular velocity passed to the controller the same way."""

_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False
_ZERO6 = np.zeros(6)
_ZERO6.flags.writeable = False


def load_scene(path: Path, overrides: Sequence[str]) -> Scene:
    """Read a scenario file with ``--set`` overrides and build its scene.

    Raises:
        HqpError: a bad file or override (``ScenarioError``) or no initial posture.
    """
    return build_scene(load_scenario(path, list(overrides)))


def scenario_settings(scenario: Scenario) -> LiveSettings:
    """The live settings a scenario starts with."""
    return LiveSettings(scenario.tasks.manipulability, scenario.tasks.collision_avoidance,
                        scenario.collision.activation_distance_m,
                        scenario.collision.safety_distance_m,
                        scenario.tasks.collision_damper)


def build_controller(scene: Scene, settings: LiveSettings) -> HqpController:
    """A controller for ``scene`` with the live task switches and distances.

    The velocity damper keeps the scenario's margin between its influence and
    safety distances, so its convergence rate ``xi / (d_i - d_s)`` is unchanged.
    """
    sc = scene.scenario
    tasks = replace(sc.tasks, manipulability=settings.manipulability,
                    collision_avoidance=settings.collision_avoidance,
                    collision_damper=settings.collision_damper)
    margin = sc.collision.damper_influence_distance_m - sc.collision.safety_distance_m
    collision = replace(sc.collision, activation_distance_m=settings.activation_distance_m,
                        safety_distance_m=settings.safety_distance_m,
                        damper_influence_distance_m=settings.safety_distance_m + margin)
    return HqpController(scene.arms, [np.asarray(a.trocar_m, float) for a in sc.arms],
                         obstacle_shapes(sc), tasks, collision, sc.dt_s,
                         [o.name for o in sc.obstacles], cameras=camera_configs(sc))


def rotation_of(wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion (w, x, y, z) (rebuilt from Python floats,
    see :func:`target_from_pose`)."""
    w, x, y, z = (float(v) for v in wxyz)
    return pin.Quaternion(w, x, y, z).normalized().toRotationMatrix()


def target_from_pose(pose: PoseInput) -> TargetSample:
    """A motionless target at a gizmo pose (``wxyz`` must be unit).

    The translation is rebuilt from Python floats: in the control process the
    pose arrives unpickled, and a ``pin.SE3`` made from an unpickled array leaks
    ~130 B (pinocchio 4.1 / eigenpy; see :mod:`app.runtime.control_process`).
    """
    w, x, y, z = (float(v) for v in pose.wxyz)
    R = pin.Quaternion(w, x, y, z).toRotationMatrix()
    return TargetSample(pin.SE3(R, np.array([float(v) for v in pose.position_m])), _ZERO6)


class Cycle(NamedTuple):
    """One cycle run by :meth:`CycleDriver.step`.

    Attributes:
        t_s: its simulated time [s].
        q: the joints it started from (its result's errors are theirs) [rad].
        targets: the targets it tracked.
        obstacles: the obstacles it avoided.
        result: the controller's step.
        step_s: wall time of the step and the integration [s].
        thread_t0: the thread's CPU clock when the step began [s]
            (:func:`time.thread_time`; the live loop traces slow steps with it).
    """

    t_s: float
    q: list[np.ndarray]
    targets: list[TargetSample]
    obstacles: list[ObstacleSample]
    result: StepResult
    step_s: float
    thread_t0: float


class CycleDriver:
    """One scene's control cycle and simulated state (see the module docstring).

    Args:
        scene: the scene, at its initial state.
        controller: the controller to step (default: the scene's own).

    Attributes:
        q: the joints now, per arm [rad] (replaced, never modified in place).
        t_s: the simulated time of the next cycle [s], ``index * dt``.
        index: cycles run since the start or the last :meth:`reset`.
        user_targets: arm index -> a target set by the user (gizmo), in place of
            the scenario's trajectory.
        obstacle_goal: obstacle index -> where its gizmo is [m] (it follows).
        obstacle_turn_goal: obstacle index -> its gizmo's rotation (it turns).
    """

    def __init__(self, scene: Scene, controller: HqpController | None = None) -> None:
        self.scene = scene
        self.controller = scene.controller if controller is None else controller
        self.dt = float(scene.scenario.dt_s)
        self.user_targets: dict[int, TargetSample] = {}
        self.obstacle_goal: dict[int, np.ndarray] = {}
        self.obstacle_turn_goal: dict[int, np.ndarray] = {}
        self.static_targets: list[TargetSample | None] = [
            None if isinstance(tr.spec, CircleTarget) else tr.sample(0.0)
            for tr in scene.trajectories]
        """The samples of the targets that do not move (sampled once)."""
        self.max_step_m = OBSTACLE_FOLLOW_SPEED_M_S * self.dt
        self.max_turn_rad = OBSTACLE_FOLLOW_RATE_RAD_S * self.dt
        self.q: list[np.ndarray] = []
        self.t_s = 0.0
        self.index = 0
        self.obstacle_pos: list[np.ndarray] = []
        self.obstacle_rot: list[np.ndarray | None] = []
        self.reset()

    def reset(self) -> None:
        """Back to the scene's initial joints, time 0 and the obstacles' start poses
        (the user's targets and gizmo goals are kept)."""
        scene = self.scene
        self.q = [q.copy() for q in scene.q0]
        self.t_s = 0.0
        self.index = 0
        self.obstacle_pos = [m.sample(0.0)[0] for m in scene.obstacles]
        self.obstacle_rot = [None] * len(scene.obstacles)

    def apply_inputs(self, state: InputState) -> None:
        """Take the user's inputs: gizmo targets and obstacle goals (of arms and
        obstacles this scene has; spheres are not turned) and grasp angles (clamped
        into the grasp joint's range)."""
        scene = self.scene
        n_arms = len(scene.arms)
        self.user_targets = {i: target_from_pose(p) for i, p in state.targets.items()
                             if 0 <= i < n_arms}
        n_obs = len(scene.obstacles)
        self.obstacle_goal = {k: np.array(c, dtype=float) for k, c in state.obstacles.items()
                              if 0 <= k < n_obs}
        specs = scene.scenario.obstacles
        self.obstacle_turn_goal = {k: rotation_of(w) for k, w in state.obstacle_wxyz.items()
                                   if 0 <= k < n_obs and specs[k].shape != "sphere"}
        q = list(self.q)
        for i, g in state.grasp_rad.items():
            if 0 <= i < n_arms:
                arm = scene.arms[i]
                k = arm.grasp_index
                lo, hi = float(arm.q_lower[k]), float(arm.q_upper[k])
                value = min(max(g, lo), hi)
                if q[i][k] != value:
                    q[i] = q[i].copy()
                    q[i][k] = value
        self.q = q

    def step(self) -> Cycle:
        """Run one cycle at :attr:`t_s` from :attr:`q`, integrate, advance the time."""
        t = self.t_s
        q = self.q
        targets = self.targets(t)
        obstacles = self.obstacle_samples()
        t0 = time.perf_counter()
        c0 = time.thread_time()
        res = self.controller.step(q, targets, obstacles)
        self.q = self.controller.integrate(q, res.dq)
        step_s = time.perf_counter() - t0
        self.index += 1
        self.t_s = self.index * self.dt
        return Cycle(t, q, targets, obstacles, res, step_s, c0)

    def targets(self, t: float) -> list[TargetSample]:
        """Each arm's target at simulated time ``t`` [s]: the user's, else the scenario's."""
        out = []
        user = self.user_targets
        for i, tr in enumerate(self.scene.trajectories):
            sample = user.get(i)
            if sample is None:
                sample = self.static_targets[i] or tr.sample(t)
            out.append(sample)
        return out

    def obstacle_samples(self, advance: bool = True) -> list[ObstacleSample]:
        """Obstacles at the simulated time; dragged ones step towards their gizmo
        (``advance``) at most :data:`OBSTACLE_FOLLOW_SPEED_M_S` and turn towards its
        orientation at most :data:`OBSTACLE_FOLLOW_RATE_RAD_S` (an orientation of
        ``None``: the scenario's ``rpy_rad``, never turned)."""
        out = []
        t = self.t_s
        for k, motion in enumerate(self.scene.obstacles):
            goal = self.obstacle_goal.get(k)
            if goal is not None and not advance:
                centre, velocity = self.obstacle_pos[k], _ZERO3
            elif goal is None:
                centre, velocity = motion.sample(t)
            else:
                pos = self.obstacle_pos[k]
                delta = goal - pos
                dist = math.sqrt(float(delta @ delta))
                if dist <= 1e-12:
                    centre, velocity = pos, _ZERO3
                else:
                    s = min(1.0, self.max_step_m / dist)
                    centre = pos + s * delta
                    velocity = (s / self.dt) * delta
            self.obstacle_pos[k] = centre
            rotation, omega = self._turn(k, motion.spec.rpy_rad, advance)
            out.append(ObstacleSample(centre, velocity, rotation, omega))
        return out

    def _turn(self, k: int, rpy_rad: tuple[float, float, float], advance: bool
              ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Orientation and angular velocity [rad/s] (world) of obstacle ``k`` this cycle."""
        goal = self.obstacle_turn_goal.get(k)
        R = self.obstacle_rot[k]
        if goal is None or not advance:
            return R, None
        if R is None:
            R = rotation_from_rpy(rpy_rad)
        phi = pin.log3(R.T @ goal)  # body frame [rad]
        angle = math.sqrt(float(phi @ phi))
        if angle <= 1e-12:
            self.obstacle_rot[k] = goal
            return goal, None
        step = phi * min(1.0, self.max_turn_rad / angle)
        R_next = R @ pin.exp3(step)
        self.obstacle_rot[k] = R_next
        return R_next, (R @ step) / self.dt
