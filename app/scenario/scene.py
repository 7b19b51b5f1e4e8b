"""Build a controller, trajectories and obstacle motions from a :class:`Scenario`.

Each arm is built from its ``robot`` model (``app.model.robot.ROBOTS``) or its own
``urdf`` (:mod:`app.scenario.arm_models`).  The
initial configuration of each arm is found by the controller itself: from
the robot's ready posture (or the scenario's ``initial_joints_rad`` as a seed) the
same hierarchy (RCM over tracking) is iterated with a coarse step until the
shaft passes through the trocar and the tip sits on the target's start pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from app.control.controller import HqpController, ObstacleSample
from app.control.settings import CameraConfig
from app.errors import ScenarioError
from app.limits.insertion import trocar_arc_length
from app.model.robot import ArmModel, build_arm_model
from app.scenario.arm_models import robot_of, tool_of
from app.scenario.obstacles import ObstacleShape
from app.scenario.spec import CameraTarget, Scenario
from app.scenario.trajectory import ObstacleMotion, Trajectory, rotation_from_rpy


@dataclass
class Scene:
    """Everything a run needs, built once from a scenario."""

    scenario: Scenario
    arms: list[ArmModel]
    controller: HqpController
    trajectories: list[Trajectory]
    obstacles: list[ObstacleMotion]
    q0: list[np.ndarray]

    def obstacle_samples(self, t_s: float) -> list[ObstacleSample]:
        """Obstacle origins and velocities at ``t_s`` (orientations fixed: the spec's)."""
        return [ObstacleSample(*m.sample(t_s)) for m in self.obstacles]


def build_arms(scenario: Scenario) -> list[ArmModel]:
    """Arm models (each of its ``robot`` kind or its own URDF) placed at the scenario's
    base poses."""
    return [build_arm_model(a.name, pin.SE3(rotation_from_rpy(a.base_rpy_rad),
                                            np.asarray(a.base_position_m, float)),
                            robot_of(a), tool_of(a), a.view_angle_rad)
            for a in scenario.arms]


def _aim_cameras(scenario: Scenario, arms: list[ArmModel],
                 trajectories: list[Trajectory]) -> None:
    """Start each camera arm (without ``rpy_rad``) looking at the followed tips.

    The shaft runs from the trocar through the lens (the RCM fixes it); the roll about
    it turns an oblique scope's view (``view_angle_rad``) towards the midpoint of the
    followed arms' start targets: the camera axis ``cos(a) s - sin(a) y`` is nearest
    to that direction when ``-y`` is its part normal to the shaft ``s``.
    """
    names = [a.name for a in scenario.arms]
    for i, spec in enumerate(scenario.arms):
        t = spec.target
        if not isinstance(t, CameraTarget) or t.rpy_rad is not None:
            continue
        lens = np.asarray(t.position_m, float)
        shaft = lens - np.asarray(spec.trocar_m, float)
        z = shaft / np.linalg.norm(shaft)
        mid = np.mean([trajectories[names.index(n)].sample(0.0).T_world_target.translation
                       for n in t.follow], axis=0)
        g = mid - lens
        side = g - z * float(g @ z)
        if np.linalg.norm(side) < 1e-9 or arms[i].T_tip_camera is None:
            continue
        y = -side / np.linalg.norm(side)
        R = np.column_stack([np.cross(y, z), y, z])
        trajectories[i].set_pose(pin.SE3(R, lens))


def camera_configs(scenario: Scenario) -> list[CameraConfig]:
    """The endoscope-holder arms of a scenario (arms with a ``camera`` target)."""
    names = [a.name for a in scenario.arms]
    out = []
    for i, a in enumerate(scenario.arms):
        t = a.target
        if isinstance(t, CameraTarget):
            out.append(CameraConfig(i, tuple(names.index(n) for n in t.follow), t.distance_m,
                                    t.dead_zone_rad, t.fov_rad, t.margin_rad, t.gain_per_s))
    return out


def obstacle_shapes(scenario: Scenario) -> list[ObstacleShape]:
    """The coal shapes of the scenario's obstacles, at their start poses."""
    folder = None if scenario.source is None else Path(scenario.source).parent
    return [ObstacleShape(o, folder) for o in scenario.obstacles]


def build_scene(scenario: Scenario) -> Scene:
    """Models, controller, trajectories, obstacle motions and the initial joints."""
    arms = build_arms(scenario)
    trocars = [np.asarray(a.trocar_m, float) for a in scenario.arms]
    trajectories = [Trajectory(spec.target, t, arm.T_world_base.rotation)
                    for spec, t, arm in zip(scenario.arms, trocars, arms, strict=True)]
    obstacles = [ObstacleMotion(o) for o in scenario.obstacles]
    _aim_cameras(scenario, arms, trajectories)
    controller = HqpController(arms, trocars, obstacle_shapes(scenario), scenario.tasks,
                               scenario.collision, scenario.dt_s,
                               [o.name for o in scenario.obstacles],
                               cameras=camera_configs(scenario))
    seeds = []
    for arm, spec in zip(arms, scenario.arms, strict=True):
        q = arm.neutral()
        if spec.initial_joints_rad is not None:
            given = np.asarray(spec.initial_joints_rad, float)
            q[:len(given)] = given
        g = arm.grasp_index
        q[g] = min(max(spec.grasp_rad, arm.q_lower[g]), arm.q_upper[g])
        seeds.append(q)
    q0 = find_initial_configuration(arms, trocars, [tr.sample(0.0).T_world_target
                                                    for tr in trajectories], seeds, scenario)
    return Scene(scenario, arms, controller, trajectories, obstacles, q0)


def find_initial_configuration(arms: list[ArmModel], trocars: list[np.ndarray],
                               T_world_targets: list[pin.SE3], seeds: list[np.ndarray],
                               scenario: Scenario, dt_s: float = 0.01,
                               max_iterations: int = 3000, tol_m: float = 1e-9
                               ) -> list[np.ndarray]:
    """Joint positions with the shaft through the trocar and the tip on target.

    Runs the RCM and tracking levels (no collision, no manipulability) with a
    10 ms pseudo-step and gains of half a step, from ``seeds``.  A straight tool (a
    tool URDF without wrist joints) needs the RCM and the tip's position only: its
    orientation follows the shaft.

    Raises:
        ScenarioError: the RCM or the tip pose did not converge below ``tol_m``
            (the scenario's geometry is out of reach).
    """
    gain = 0.5 / dt_s
    tasks = replace(scenario.tasks, manipulability=False, collision_avoidance=False,
                    insertion_limits=False,
                    collision_damper=False, rcm_gain_per_s=gain, tracking_gain_per_s=gain,
                    tracking_max_linear_m_s=0.5, tracking_max_angular_rad_s=5.0,
                    joint_limit_gain=0.5)
    # The IK's pseudo-step is no control period: no per-step joint cap.
    ik = HqpController(arms, trocars, [], tasks, scenario.collision, dt_s,
                       max_step_rad=math.inf)
    from app.scenario.trajectory import TargetSample

    targets = [TargetSample(T, np.zeros(6)) for T in T_world_targets]
    q = [s.copy() for s in seeds]
    res = None
    for _ in range(max_iterations):
        res = ik.step(q, targets, [])
        if not res.ok:
            break
        if all(a.rcm_error_m < tol_m and a.ee_pos_error_m < tol_m
               and (a.ee_rot_error_rad < 1e-8 or arm.tool.straight)
               for a, arm in zip(res.arms, arms, strict=True)):
            _check_insertion(ik, q, trocars, scenario)
            return q
        q = ik.integrate(q, res.dq)
    assert res is not None
    _check_insertion(ik, q, trocars, scenario)
    worst = max(res.arms, key=lambda a: a.rcm_error_m + a.ee_pos_error_m)
    i = res.arms.index(worst)
    raise ScenarioError(
        f"{scenario.source or scenario.name}: arms.{arms[i].name}: no initial configuration "
        f"with the shaft through the trocar and the tip on the target "
        f"(RCM error {worst.rcm_error_m:.3g} m, tip error {worst.ee_pos_error_m:.3g} m"
        f"{'; ' + res.message if not res.ok else ''}); move the base, trocar or target closer, "
        f"got trocar_m={tuple(round(float(x), 4) for x in trocars[i])}")


INSERTION_TOL_M = 1e-4
"""Slack of the insertion check at the start [m] (the IK's residual is far below)."""


def _check_insertion(ik: HqpController, q: list[np.ndarray], trocars: list[np.ndarray],
                     scenario: Scenario) -> None:
    """The start configuration must respect the insertion limits (the IK ignores them).

    The arc length ``sigma`` of the trocar along the shaft must lie within
    ``[tasks.shaft_trocar_min_m, tasks.shaft_trocar_max_m]``; a target above the skin
    (the wrist outside the body) or deeper than the shaft reaches is bad input.

    Raises:
        ScenarioError: one line naming the arm, the depth needed and the range.
    """
    tasks = scenario.tasks
    if not tasks.insertion_limits:
        return
    ik.update_kinematics(q)
    lo, hi = tasks.shaft_trocar_min_m, tasks.shaft_trocar_max_m
    for state, trocar in zip(ik.states, trocars, strict=True):
        sigma = trocar_arc_length(state, trocar)
        if lo - INSERTION_TOL_M <= sigma <= hi + INSERTION_TOL_M:
            continue
        how = (f"{(sigma - hi) * 1e3:.0f} mm too shallow (the wrist would be outside the body)"
               if sigma > hi else
               f"{(lo - sigma) * 1e3:.0f} mm too deep (the flange would be "
               + (f"{-sigma * 1e3:.0f} mm inside the body)" if sigma < 0.0 else
                  f"{sigma * 1e3:.0f} mm from the trocar)"))
        raise ScenarioError(
            f"{scenario.source or scenario.name}: arms.{state.arm.name}.target: the start "
            f"target needs the trocar {sigma:.3f} m along the shaft, outside the insertion "
            f"range [{lo:g}, {hi:g}] m (tasks.shaft_trocar_min_m, shaft_trocar_max_m): {how}")


__all__ = ["Scene", "build_arms", "build_scene", "camera_configs",
           "find_initial_configuration", "obstacle_shapes"]
