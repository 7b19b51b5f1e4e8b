"""Closed-loop headless runs: the controller stepped over a scenario, with a log.

The cycles are those of the live loop (:class:`app.runtime.cycle.CycleDriver`, which
session replays, the drag bench and the soak run through
:class:`~app.runtime.control_loop.ControlLoop`), run back to back.

Time convention: cycle ``k`` reads the state ``q_k`` at ``t_k = k dt`` and the
targets and obstacles at ``t_k``, and integrates to ``q_{k+1}``.  The errors a
cycle reports are those of its *input* state, i.e. of the previous step against
that step's desired pose; the log therefore keeps cycles ``1..steps`` (the last
one is a measurement only).
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from app.control.controller import HqpController, StepResult
from app.runtime.cycle import CycleDriver
from app.scenario.scene import Scene, build_scene
from app.scenario.spec import Scenario

if TYPE_CHECKING:
    from app.runtime.replay import Segment


@dataclass
class RunLog:
    """Per-step records of a run (arrays indexed by step, then by arm)."""

    scenario: Scenario
    arm_names: list[str]
    t_s: np.ndarray
    ee_pos_error_m: np.ndarray
    ee_rot_error_rad: np.ndarray
    rcm_error_m: np.ndarray
    manipulability: np.ndarray
    beta: np.ndarray
    min_distance_m: np.ndarray
    tip_m: np.ndarray
    tip_desired_m: np.ndarray
    obstacle_m: np.ndarray
    cycle_ms: np.ndarray
    ok: np.ndarray
    limit_violations: np.ndarray
    phases_us: dict[str, np.ndarray] = field(default_factory=dict)
    messages: list[str] = field(default_factory=list)
    q_rad: list[np.ndarray] = field(default_factory=list)
    """Joint positions per arm, each ``(steps, n_joints)`` [rad] (the state each step's
    errors are measured at)."""
    tip_wxyz: np.ndarray | None = None
    """Tool-tip orientation per step and arm, unit quaternion (w, x, y, z)."""
    min_margin_m: np.ndarray | None = None
    """(steps, arms) smallest distance above each pair's own safety distance [m]."""
    obstacle_min_distance_m: np.ndarray | None = None
    """(steps, obstacles) smallest distance of any tool to each obstacle [m]."""
    camera_arms: list[int] = field(default_factory=list)
    camera_tip_angle_rad: np.ndarray | None = None
    """(steps, cameras, followed tips) angle of each tip off the optical axis [rad]."""
    camera_distance_m: np.ndarray | None = None
    """(steps, cameras) lens to the followed tips' midpoint [m]."""
    insertion_m: np.ndarray | None = None
    """(steps, arms) the trocar's arc length along each shaft [m] (the insertion)."""


class _Progress:
    """A one-line progress bar on stderr when it is a terminal."""

    def __init__(self, total: int, label: str, enabled: bool) -> None:
        self.total = max(total, 1)
        self.label = label
        self.enabled = enabled and sys.stderr.isatty()
        self._last = -1
        self._t0 = time.perf_counter()

    def update(self, k: int) -> None:
        if not self.enabled:
            return
        pct = int(100 * k / self.total)
        if pct == self._last:
            return
        self._last = pct
        bar = "#" * (pct // 4) + "-" * (25 - pct // 4)
        elapsed = time.perf_counter() - self._t0
        sys.stderr.write(f"\r{self.label} [{bar}] {pct:3d}%  {elapsed:5.1f} s")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def new_log(scenario: Scenario, arm_names: list[str], t_s: np.ndarray, n_obstacles: int
            ) -> RunLog:
    """An empty :class:`RunLog` of ``len(t_s)`` steps."""
    steps, n_arms = len(t_s), len(arm_names)
    shape = (steps, n_arms)
    return RunLog(
        scenario=scenario, arm_names=list(arm_names), t_s=np.asarray(t_s, float),
        ee_pos_error_m=np.zeros(shape), ee_rot_error_rad=np.zeros(shape),
        rcm_error_m=np.zeros(shape), manipulability=np.zeros(shape), beta=np.zeros(shape),
        min_distance_m=np.full(shape, np.inf), tip_m=np.zeros((steps, n_arms, 3)),
        tip_desired_m=np.zeros((steps, n_arms, 3)),
        obstacle_m=np.zeros((steps, n_obstacles, 3)),
        cycle_ms=np.zeros(steps), ok=np.ones(steps, bool),
        limit_violations=np.zeros(shape, int),
    )


class StepRecorder:
    """Writes one cycle into step ``j`` of a :class:`RunLog` (headless runs and
    session replays share it, so their logs and metrics are the same)."""

    def __init__(self, log: RunLog, ctl: HqpController) -> None:
        steps, n_arms = len(log.t_s), len(log.arm_names)
        self.log, self.ctl = log, ctl
        log.q_rad = [np.zeros((steps, a.nq)) for a in ctl.arms]
        log.tip_wxyz = np.zeros((steps, n_arms, 4))
        log.min_margin_m = np.full((steps, n_arms), np.inf)
        log.insertion_m = np.full((steps, n_arms), np.nan)
        n_obs = len(ctl.obstacles)
        log.obstacle_min_distance_m = np.full((steps, n_obs), np.inf)
        pair_obstacle = np.array([-1 if p.obstacle_index is None else p.obstacle_index
                                  for p in ctl.pairs], dtype=int)
        self._obstacle_pairs = [np.flatnonzero(pair_obstacle == o) for o in range(n_obs)]
        cams = ctl.cameras
        log.camera_arms = [c.arm for c in cams]
        n_follow = max((len(c.follow) for c in cams), default=0)
        log.camera_tip_angle_rad = np.full((steps, len(cams), n_follow), np.nan)
        log.camera_distance_m = np.full((steps, len(cams)), np.nan)
        # Driven joints (arm + tool pitch and yaw) and their limits, per arm.
        self._driven = [a.n_driven for a in ctl.arms]
        self._lower = [a.q_lower[:n] for a, n in zip(ctl.arms, self._driven, strict=True)]
        self._upper = [a.q_upper[:n] for a, n in zip(ctl.arms, self._driven, strict=True)]

    def record(self, j: int, res: StepResult, q: list[np.ndarray], tips: list[pin.SE3],
               targets: list[pin.SE3], obstacle_centres_m: list[np.ndarray]) -> None:
        """Step ``j``: the cycle's result at joints ``q`` [rad], the tips' and targets'
        poses and the obstacles' positions [m]."""
        log = self.log
        for i, rep in enumerate(res.arms):
            log.ee_pos_error_m[j, i] = rep.ee_pos_error_m
            log.ee_rot_error_rad[j, i] = rep.ee_rot_error_rad
            log.rcm_error_m[j, i] = rep.rcm_error_m
            log.manipulability[j, i] = rep.manipulability
            log.beta[j, i] = rep.beta
            log.min_distance_m[j, i] = rep.min_distance_m
            log.min_margin_m[j, i] = rep.min_margin_m  # type: ignore[index]
            log.insertion_m[j, i] = rep.insertion_m  # type: ignore[index]
            log.tip_m[j, i] = tips[i].translation
            quat = pin.Quaternion(tips[i].rotation)
            log.tip_wxyz[j, i] = (quat.w, quat.x, quat.y, quat.z)  # type: ignore[index]
            log.q_rad[i][j] = q[i]
            log.tip_desired_m[j, i] = targets[i].translation
            qi = q[i][:self._driven[i]]
            log.limit_violations[j, i] = int(np.any(qi < self._lower[i] - 1e-12)
                                             or np.any(qi > self._upper[i] + 1e-12))
        for o, centre in enumerate(obstacle_centres_m):
            log.obstacle_m[j, o] = centre
            rows = self._obstacle_pairs[o]
            if rows.size:
                log.obstacle_min_distance_m[j, o] = float(  # type: ignore[index]
                    res.batch.distance_m[rows].min())
        for c, cam in enumerate(res.cameras):
            log.camera_tip_angle_rad[j, c, :len(cam.tip_angles_rad)] = (  # type: ignore[index]
                cam.tip_angles_rad)
            log.camera_distance_m[j, c] = cam.distance_m  # type: ignore[index]


def run_scene(scene: Scene, steps: int | None = None, progress: bool = False) -> RunLog:
    """Run ``steps`` control cycles (default: the scenario's duration).

    The cycles are the live loop's own (:class:`~app.runtime.cycle.CycleDriver`),
    unpaced, without inputs: the scenario's targets and obstacle motions.
    """
    sc = scene.scenario
    ctl = scene.controller
    steps = sc.steps if steps is None else steps
    log = new_log(sc, [a.name for a in scene.arms], np.arange(1, steps + 1) * sc.dt_s,
                  len(scene.obstacles))
    recorder = StepRecorder(log, ctl)
    phases: dict[str, list[float]] = {}
    bar = _Progress(steps, sc.name, progress)
    driver = CycleDriver(scene, ctl)
    for k in range(steps + 1):
        t, q, targets, obstacles, res, step_s, _ = driver.step()
        if k >= 1:
            recorder.record(k - 1, res, q, [st.T_world_tip for st in ctl.states],
                            [tg.T_world_target for tg in targets],
                            [ob.centre_m for ob in obstacles])
        if k == steps:
            break
        log.cycle_ms[k] = step_s * 1e3
        log.ok[k] = res.ok
        if not res.ok and len(log.messages) < 20:
            log.messages.append(f"t={t:.3f} s: {res.message}")
        for name, us in res.phases_us.items():
            phases.setdefault(name, []).append(us)
        if k % 100 == 0:
            bar.update(k)
    bar.update(steps)
    bar.close()
    log.phases_us = {k: np.array(v) for k, v in phases.items()}
    return log


def run_scenario(scenario: Scenario, steps: int | None = None, progress: bool = False) -> RunLog:
    """Build the scene of ``scenario`` and run it."""
    return run_scene(build_scene(scenario), steps=steps, progress=progress)


def segment_log(segment: Segment) -> RunLog:
    """A :class:`~app.sim.runner.RunLog` of a replayed segment (metrics, plots, export)."""
    rows = segment.rows
    n_obs = len(rows[0][4]) if rows else 0
    log = new_log(segment.scenario, list(segment.arm_names), np.array([r[0] for r in rows]),
                  n_obs)
    assert segment.controller is not None
    recorder = StepRecorder(log, segment.controller)
    for j, (t_s, q, tips, targets, obstacles, res) in enumerate(rows):
        recorder.record(j, res, q, tips, targets, [centre for centre, _rot in obstacles])
        log.cycle_ms[j] = res.phases_us.get("total", sum(res.phases_us.values())) * 1e-3
        log.ok[j] = res.ok
        if not res.ok and len(log.messages) < 20:
            log.messages.append(f"t={t_s:.3f} s: {res.message}")
    return log
