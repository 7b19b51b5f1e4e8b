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
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pinocchio as pin

from app.control.controller import ArmReport, HqpController, ObstacleSample, StepResult
from app.control.settings import CameraConfig
from app.errors import ScenarioError
from app.limits.insertion import trocar_arc_length
from app.model.robot import ArmModel, build_arm_model
from app.model.state import ArmState
from app.scenario.arm_models import robot_of, tool_of
from app.scenario.obstacles import ObstacleShape
from app.scenario.spec import CameraTarget, Scenario
from app.scenario.trajectory import (
    ObstacleMotion,
    TargetSample,
    Trajectory,
    rotation_from_rpy,
)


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
    orientation follows the shaft.  A continuous joint of a URDF arm (bounded to
    ``[-pi, pi]`` for the controller) turns freely here, its result wrapped back into
    ``[-pi, pi]`` (the same posture).

    Raises:
        ScenarioError: the RCM or the tip pose did not converge below ``tol_m`` (the
            scenario's geometry is out of reach); when joints stopped at their limits,
            the message names them and, found by a second search without those limits,
            how far beyond them the start needs them.
    """
    ik_arms = [_turning_freely(arm, continuous_indices(arm)) for arm in arms]
    q, res, done = _ik(ik_arms, trocars, T_world_targets, seeds, scenario, dt_s,
                       max_iterations, tol_m)
    q = [_wrapped(arm, qi) for arm, qi in zip(arms, q, strict=True)]
    if done:
        _check_insertion(arms, q, trocars, scenario)
        return q
    _check_insertion(arms, q, trocars, scenario)
    worst = max(res.arms, key=lambda a: _ik_error(a, tol_m))
    i = res.arms.index(worst)
    arm = arms[i]
    rot = ("" if arm.tool.straight else
           f", tip orientation error {worst.ee_rot_error_rad:.3g} rad")
    cause = _blocking_limits(arm, ik_arms, i, q, trocars, T_world_targets, scenario, dt_s,
                             max_iterations, tol_m)
    hint = "; move the base, trocar or target closer"
    advice = arm.robot.mount_advice(arm.name)
    if advice:
        hint += f", or: {advice}"
    raise ScenarioError(
        f"{scenario.source or scenario.name}: arms.{arm.name}: no initial configuration "
        f"with the shaft through the trocar and the tip on the target "
        f"(RCM error {worst.rcm_error_m:.3g} m, tip error {worst.ee_pos_error_m:.3g} m{rot}"
        f"{'; ' + res.message if not res.ok else ''}){cause}{hint}, "
        f"got trocar_m={tuple(round(float(x), 4) for x in trocars[i])}")


def continuous_indices(arm: ArmModel) -> list[int]:
    """Indices in ``q`` of the arm's continuous joints (a URDF arm's, bounded to
    ``[-pi, pi]``)."""
    model = arm.model
    return [int(model.joints[model.getJointId(n)].idx_q) for n in arm.robot.continuous
            if model.existJointName(n)]


_FREE_TURNS_RAD = 3.0 * math.pi
"""A continuous joint's range in the initial search: +-1.5 turns, the seed within
``[-pi, pi]`` free to turn a full turn either way."""


def _turning_freely(arm: ArmModel, indices: Sequence[int],
                    bound_rad: float = _FREE_TURNS_RAD) -> ArmModel:
    """The arm with the joints ``indices`` bounded to ``+-bound_rad`` instead (the
    search's copy; the model is shared)."""
    if not indices:
        return arm
    lower, upper = arm.q_lower.copy(), arm.q_upper.copy()
    lower[list(indices)], upper[list(indices)] = -bound_rad, bound_rad
    return replace(arm, q_lower=lower, q_upper=upper)


def _wrapped(arm: ArmModel, q: np.ndarray) -> np.ndarray:
    """``q`` with the continuous joints brought back into ``[-pi, pi]``."""
    q = q.copy()
    for k in continuous_indices(arm):
        q[k] = math.remainder(float(q[k]), 2.0 * math.pi)
    return q


def _ik_error(a: ArmReport, tol_m: float) -> float:
    """An arm's residual in multiples of the tolerances (the RCM and the tip's
    position within ``tol_m``, its orientation within 1e-8 rad)."""
    return max(a.rcm_error_m / tol_m, a.ee_pos_error_m / tol_m, a.ee_rot_error_rad / 1e-8)


def _ik(arms: list[ArmModel], trocars: list[np.ndarray], T_world_targets: list[pin.SE3],
        seeds: list[np.ndarray], scenario: Scenario, dt_s: float, max_iterations: int,
        tol_m: float) -> tuple[list[np.ndarray], StepResult, bool]:
    """The initial search's iterations: ``(q, the last step, converged)``."""
    gain = 0.5 / dt_s
    tasks = replace(scenario.tasks, manipulability=False, collision_avoidance=False,
                    insertion_limits=False,
                    collision_damper=False, rcm_gain_per_s=gain, tracking_gain_per_s=gain,
                    tracking_max_linear_m_s=0.5, tracking_max_angular_rad_s=5.0,
                    joint_limit_gain=0.5)
    # The IK's pseudo-step is no control period: no per-step joint cap.
    ik = HqpController(arms, trocars, [], tasks, scenario.collision, dt_s,
                       max_step_rad=math.inf)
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
            return q, res, True
        q = ik.integrate(q, res.dq)
    assert res is not None
    return q, res, False


LIMIT_TOL_RAD = 1e-3
"""A joint within this of a bound at the end of a failed search is "at its limit" [rad
or m]."""


def _blocking_limits(arm: ArmModel, ik_arms: list[ArmModel], i: int, q: list[np.ndarray],
                     trocars: list[np.ndarray], T_world_targets: list[pin.SE3],
                     scenario: Scenario, dt_s: float, max_iterations: int,
                     tol_m: float) -> str:
    """``"; <joint> at its <lower|upper> limit <x>: the start needs <y>, <d> beyond"``
    for the driven joints of arm ``i`` that ended a failed search at a limit (the
    needed values from a search without their limits); empty when none did."""
    lo, hi, qi = ik_arms[i].q_lower, ik_arms[i].q_upper, q[i]
    n = arm.n_driven
    at = [k for k in range(n) if qi[k] - lo[k] < LIMIT_TOL_RAD or hi[k] - qi[k] < LIMIT_TOL_RAD]
    if not at:
        return ""
    free = list(ik_arms)
    free[i] = _turning_freely(ik_arms[i], at, bound_rad=1e3)
    seeds = list(q)
    q_free, _, done = _ik(free, trocars, T_world_targets, seeds, scenario, dt_s,
                          max_iterations, tol_m)
    names = _joint_names(arm)
    parts = []
    for k in at:
        side, bound = ("upper", hi[k]) if hi[k] - qi[k] < LIMIT_TOL_RAD else ("lower", lo[k])
        text = (f"{arm.driven_joint_label(k)} ({names[k]}) at its {side} limit "
                f"{bound:.4g}")
        need = float(q_free[i][k])
        if done and not lo[k] <= need <= hi[k]:
            text += f": the start needs {need:.4g}, {abs(need - bound):.3g} beyond it"
        elif done:
            text += ": the start needs it elsewhere in its range (try ready_rad or " \
                    "initial_joints_rad)"
        parts.append(text)
    if not done:
        parts.append("no start without those limits either")
    return "; " + "; ".join(parts)


def _joint_names(arm: ArmModel) -> list[str]:
    """The driven joints' names in the model, in ``q`` order."""
    model = arm.model
    names = [""] * arm.nq
    for j in range(1, model.njoints):
        if model.joints[j].nq == 1:
            names[model.joints[j].idx_q] = str(model.names[j])
    return names[:arm.n_driven]


INSERTION_TOL_M = 1e-4
"""Slack of the insertion check at the start [m] (the IK's residual is far below)."""


def _check_insertion(arms: list[ArmModel], q: list[np.ndarray], trocars: list[np.ndarray],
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
    lo, hi = tasks.shaft_trocar_min_m, tasks.shaft_trocar_max_m
    for arm, qi, trocar in zip(arms, q, trocars, strict=True):
        state = ArmState(arm)
        state.update(qi)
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
            f"range [{lo:g}, {hi:g}] m (tasks.shaft_trocar_min_m, shaft_trocar_max_m): {how}"
            + (f"; {advice}" if (advice := state.arm.robot.mount_advice(state.arm.name)) else ""))


__all__ = ["Scene", "build_arms", "build_scene", "camera_configs",
           "find_initial_configuration", "obstacle_shapes"]
