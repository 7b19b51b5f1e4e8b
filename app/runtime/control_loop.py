"""The control loop of the live app: it alone owns the scene and the joint state.

It runs on a thread of its own, in the server process or (the default) in a
child process (:mod:`app.runtime.control_process`).

Each cycle it (1) takes the newest inputs from the :class:`~app.runtime.inputs.InputSlot`
if their version moved, (2) samples the targets (gizmo pose or the scenario's
trajectory) and the obstacles at the simulated time, (3) steps the HQP
controller, integrates, (4) publishes an immutable
:class:`~app.runtime.snapshot.Snapshot` by reference swap, and (5) sleeps until the
next deadline (:class:`~app.runtime.pacing.Pacer`).  Simulated time advances by
exactly ``dt`` per cycle, whatever the wall clock does: when cycles overrun the
simulation runs slower than real time (reported as the real-time factor).

Everything the browser changes reaches the controller through this thread;
switching scenario rebuilds the scene here too, so no other thread ever sees a
half-built controller.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np
import pinocchio as pin

from app.control.controller import HqpController, ObstacleSample, StepResult
from app.errors import HqpError
from app.runtime.history import PlotHistory
from app.runtime.inputs import (
    InputSlot,
    InputState,
    LiveSettings,
    LoadScenario,
    PoseInput,
    StartRecording,
)
from app.runtime.invariants import InvariantMonitor, InvariantSummary
from app.runtime.pacing import Pacer, RateMeter, freeze_heap, raise_thread_priority
from app.runtime.snapshot import EMPTY_STATS, ArmSnapshot, LoopStats, Snapshot
from app.scenario import load_scenario
from app.scenario.loader import MAX_ARMS
from app.scenario.scene import Scene, build_scene, camera_configs, obstacle_shapes
from app.scenario.spec import CircleTarget, Scenario
from app.scenario.trajectory import TargetSample, rotation_from_rpy

if TYPE_CHECKING:
    from app.runtime.session import SessionWriter

SceneLoader = Callable[[Path, Sequence[str]], Scene]

OBSTACLE_FOLLOW_SPEED_M_S = 0.25
"""A dragged obstacle moves towards its gizmo at most this fast [m/s]: its motion
stays continuous and its velocity (the controller's feed-forward) is known."""
OBSTACLE_FOLLOW_RATE_RAD_S = 2.0
"""... and turns towards the gizmo's orientation at most this fast [rad/s] (shapes
other than spheres), its angular velocity passed to the controller the same way."""
PLOT_PERIOD_S = 0.02
"""Simulated time between two plot samples [s]."""
PLOT_WINDOW_S = 10.0
"""Simulated time shown by the live plots [s]."""
SPIN_S = 0.0
"""Final part of each wait spent yielding instead of sleeping [s] (see :class:`Pacer`)."""
CATCH_UP_PERIODS = 5.0
"""Lag behind the 1 kHz schedule [periods] that the loop catches up by running
cycles back to back (a cycle takes ~0.25-0.5 ms, so 5 missed slots are made up
within ~10 ms); beyond it the slots are dropped and counted.  On our shared
2-core machines single cycles of 1-3 ms (preemption, GC) otherwise cost ~2 % of
the rate."""
STATS_EVERY = 50
"""Cycles between two refreshes of the loop statistics."""
SNAPSHOT_EVERY = 4
"""Cycles between two published snapshots while playing: 250 Hz at 1 kHz, above the
60 Hz the control process sends and the ~30 Hz the publisher draws.  A cycle that
failed or touched is published at once, and the last cycle before a pause or the
end of :meth:`ControlLoop.run_cycles` too (building one every cycle cost ~2 % of it)."""
STATS_PERIOD_S = 0.1
"""Longest wall time between two refreshes of the statistics [s] (when cycles are slow)."""
_NO_SLOW_STEP: tuple = (0.0, 0.0, -1, None)
MAX_PLOT_ARMS = MAX_ARMS
"""Arms the plot history has columns for: as many as a scenario may define."""
ARM_PLOT_COLUMNS: tuple[str, ...] = ("ee_mm", "rcm_um", "beta", "dmin_mm")
"""Per-arm plot columns: EE position error [mm], RCM error [um], beta, min distance [mm]."""
PLOT_COLUMNS: tuple[str, ...] = ("t_s", "step_ms", "qp_ms") + tuple(
    f"{name}_{i}" for i in range(MAX_PLOT_ARMS) for name in ARM_PLOT_COLUMNS)
"""Columns of :attr:`ControlLoop.history`; per-arm columns end in the arm index (scenario
order); the columns of arms a scene does not have hold NaN."""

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


def _rotation_of(wxyz: np.ndarray) -> np.ndarray:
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


class HistorySource(Protocol):
    """Where the live plots read their samples."""

    def window(self) -> dict[str, np.ndarray]:
        """Samples in time order, one array per column of :data:`PLOT_COLUMNS`."""
        ...


class ControlSource(Protocol):
    """What the publisher and the app need from a control loop (thread or process)."""

    @property
    def snapshot(self) -> Snapshot: ...

    @property
    def history(self) -> HistorySource: ...

    @property
    def running(self) -> bool: ...

    def start(self) -> None: ...

    def stop(self, timeout_s: float = 5.0) -> None: ...


class ControlLoop:
    """Runs the controller of one scene at the scenario's rate on its own thread.

    Args:
        scene: the scene to start with (its controller is used as built).
        slot: where the user inputs arrive.
        overrides: ``--set`` overrides applied to every scenario loaded later.
        loader: builds a scene from a scenario file (tests may inject one).
    """

    def __init__(self, scene: Scene, slot: InputSlot, overrides: Sequence[str] = (),
                 loader: SceneLoader = load_scene) -> None:
        self.slot = slot
        self._overrides = tuple(overrides)
        self._loader = loader
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._epoch = 0
        self._resets = 0
        self._playing = True
        self._notice = ""
        self._seen_version = -1
        self._failed = 0
        self._stats = EMPTY_STATS
        self._stats_t = 0.0
        self._priority = ""
        self.scene_overrides = self._overrides
        """The overrides the running scene was built with."""
        self.cycles_run = 0
        """Cycles run since the loop was built or a recording started (never reset
        otherwise): the cycle index of a session file."""
        self.on_cycle: Callable[..., None] | None = None
        """Called after every cycle with ``(t_s, q, targets, obstacles, StepResult)``
        (the replay's log)."""
        self.recorder: SessionWriter | None = None
        """The session being recorded, if any."""
        # Per-scene state, (re)set by _install.
        self._scene: Scene = scene
        self._controller: HqpController = scene.controller
        self._settings: LiveSettings = scenario_settings(scene.scenario)
        self._dt = float(scene.scenario.dt_s)
        self._q: list[np.ndarray] = []
        self._sim_t = 0.0
        self._cycle_index = 0
        self._user_targets: dict[int, TargetSample] = {}
        self._obstacle_goal: dict[int, np.ndarray] = {}
        self._obstacle_pos: list[np.ndarray] = []
        self._obstacle_turn_goal: dict[int, np.ndarray] = {}
        self._obstacle_rot: list[np.ndarray | None] = []
        self._static_targets: list[TargetSample | None] = []
        self._max_step_m = 0.0
        self._max_turn_rad = 0.0
        self._decimation = 1
        self._pacer = Pacer(self._dt)
        self._meter = RateMeter(2)
        self._step_ring: list[float] = [0.0]
        self._work_ring: list[float] = [0.0]
        self._wake_ring: list[float] = [0.0]
        self._overrun_ring: list[float] = [0.0]
        self._block_step_max = 0.0
        self._slow_now = self._slow_prev = _NO_SLOW_STEP
        self._block_qp_max = 0.0
        self._dirty = True
        self.history = PlotHistory(PLOT_COLUMNS, 2)
        self._monitor = InvariantMonitor(scene.arms, scene.controller.settings.safety_m,
                                         [p.label for p in scene.controller.pairs])
        self._snapshot: Snapshot
        self._unpublished: tuple[float, list[np.ndarray], list[TargetSample],
                                 list[ObstacleSample], StepResult] | None = None
        """The newest cycle's snapshot arguments while it is not yet published."""
        self._freeze: bool = True
        """The control thread freezes the heap before its next cycle (:func:`freeze_heap`)."""
        self._install(scene, scene.controller)

    # ------------------------------------------------------------------ public
    @property
    def snapshot(self) -> Snapshot:
        """The newest published state (never partially written)."""
        return self._snapshot

    def start(self) -> None:
        """Start the control thread."""
        if self._thread is not None:
            raise RuntimeError("control loop already started")
        self._thread = threading.Thread(target=self._run, name="hqp-control", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the control thread and wait for it [s]; a recording gets its end line."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)
        self._stop_recording()

    @property
    def playing(self) -> bool:
        """Whether cycles run (not paused)."""
        return self._playing

    @property
    def joints(self) -> list[np.ndarray]:
        """The joint positions now, per arm [rad] (do not modify)."""
        return self._q

    @property
    def scene(self) -> Scene:
        """The running scene."""
        return self._scene

    @property
    def controller(self) -> HqpController:
        """The running controller."""
        return self._controller

    @property
    def invariants(self) -> InvariantSummary:
        """The invariant counters now (:attr:`snapshot` carries them every
        :data:`STATS_EVERY` cycles or :data:`STATS_PERIOD_S` in its statistics)."""
        return self._monitor.summary()

    @property
    def running(self) -> bool:
        """Whether the control thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def run_cycles(self, n: int) -> Snapshot:
        """Run ``n`` cycles synchronously in the caller's thread, without pacing.

        For tests and scripts; not allowed while the thread runs.
        """
        if self.running:
            raise RuntimeError("run_cycles while the control thread runs")
        for _ in range(n):
            if self.slot.version != self._seen_version:
                self._apply_inputs()
            if self._playing:
                self._cycle()
            else:
                self._publish_idle()
        self._publish()
        return self._snapshot

    # --------------------------------------------------------------- the loop
    def _run(self) -> None:
        self._priority = raise_thread_priority()
        self._pacer.restart()
        while not self._stop.is_set():
            try:
                if self._freeze:
                    # Once the scene is built (and after every switch): see freeze_heap.
                    self._freeze = False
                    freeze_heap()
                    self._pacer.restart()
                t0 = time.perf_counter()
                if self.slot.version != self._seen_version:
                    self._apply_inputs()
                if not self._playing:
                    self._publish_idle()
                    self._stop.wait(0.01)
                    self._pacer.restart()
                    self._meter.reset()
                    continue
                self._cycle()
                self._work_ring[self._cycle_index % len(self._work_ring)] = (
                    time.perf_counter() - t0)
                overruns = self._pacer.overruns
                self._pacer.wait()
                k = self._cycle_index % len(self._wake_ring)
                late = self._pacer.overruns != overruns
                self._wake_ring[k] = 0.0 if late else self._pacer.wake_late_s
                self._overrun_ring[k] = 1.0 if late else 0.0
                self._meter.tick()
                if (self._pacer.cycles % STATS_EVERY == 0
                        or t0 - self._stats_t > STATS_PERIOD_S):
                    self._stats_t = t0
                    self._stats = self._compute_stats()
            except Exception as exc:  # keep the app alive; show what happened
                traceback.print_exc()
                self._playing = False
                self._notice = f"control loop error: {type(exc).__name__}: {exc}; paused"
                self._snapshot = self._snapshot._replace(playing=False, notice=self._notice,
                                                         loading=False)
                self._stop.wait(0.1)

    def _cycle(self) -> None:
        """One control cycle: sample, step, integrate, publish."""
        t = self._sim_t
        q = self._q
        targets = self._targets(t)
        obstacles = self._obstacle_samples()
        t0 = time.perf_counter()
        c0 = time.thread_time()
        res = self._controller.step(q, targets, obstacles)
        self._q = self._controller.integrate(q, res.dq)
        step_s = time.perf_counter() - t0
        if step_s > self._slow_now[0]:
            self._slow_now = (step_s, time.thread_time() - c0, self._cycle_index, res)
        self._monitor.observe(q, res)
        k = self._cycle_index % len(self._step_ring)
        self._step_ring[k] = step_s
        if k == len(self._step_ring) - 1:
            self._slow_prev, self._slow_now = self._slow_now, _NO_SLOW_STEP
        self._cycle_index += 1
        self.cycles_run += 1
        rec = self.recorder
        if rec is not None and self.cycles_run % rec.sample_every == 0:
            rec.sample(self.cycles_run, self._cycle_index, self._q)
        if not res.ok:
            self._failed += 1
        self._block_step_max = max(self._block_step_max, step_s)
        qp_s = res.phases_us.get("qp", 0.0) * 1e-6
        self._block_qp_max = max(self._block_qp_max, qp_s)
        self._sim_t = self._cycle_index * self._dt
        self._unpublished = (t, q, targets, obstacles, res)
        if self._cycle_index % SNAPSHOT_EVERY == 0 or not res.ok or res.contacts:
            self._publish()
        if self._cycle_index % self._decimation == 0:
            self._append_plot_row(t, res)
        if self.on_cycle is not None:
            self.on_cycle(t, q, targets, obstacles, res)

    # ---------------------------------------------------------------- inputs
    def _apply_inputs(self) -> None:
        version, state = self.slot.take()
        self._seen_version = version
        self._dirty = True
        commands = state.commands
        starts = [i for i, c in enumerate(commands) if isinstance(c, StartRecording)]
        if starts:
            self._run_commands(commands[:starts[-1]])
            start = commands[starts[-1]]
            assert isinstance(start, StartRecording)
            self._start_recording(start.directory)
            commands = commands[starts[-1] + 1:]
        if self.recorder is not None:
            self.recorder.inputs(self.cycles_run, self._cycle_index,
                                 replace(state, commands=commands))
        self._run_commands(commands)
        self._apply_state(state)

    def _run_commands(self, commands: Sequence[object]) -> None:
        for cmd in commands:
            if cmd == "play":
                self._playing = True
                self._notice = ""
            elif cmd == "pause":
                self._playing = False
            elif cmd == "reset":
                self._reset()
            elif isinstance(cmd, LoadScenario):
                self._load(cmd.path)
            elif cmd == "stop_recording":
                self._stop_recording()

    def _start_recording(self, directory: Path) -> None:
        """Close a recording in progress, rebuild the running scenario's scene (a fresh
        controller: what a replay starts from), play, and open a session file."""
        from app.runtime.session import SESSION_SUFFIX, SessionWriter

        self._stop_recording()
        scenario = self._scene.scenario
        try:
            scene = build_scene(scenario)
            stem = "".join(c if c.isalnum() else "-" for c in
                           (Path(scenario.source).stem if scenario.source else scenario.name))
            path = Path(directory) / f"session-{time.strftime('%Y%m%d-%H%M%S')}-{stem}"
            target, k = path.with_suffix(SESSION_SUFFIX), 2
            while target.exists():
                target, k = Path(f"{path}-{k}{SESSION_SUFFIX}"), k + 1
            writer = SessionWriter(target, scenario)
        except (HqpError, OSError) as exc:
            self._notice = f"cannot record: {exc}"
            return
        self._install(scene, scene.controller)
        self._resets += 1
        self._playing = True
        self.cycles_run = 0
        self.recorder = writer
        self._notice = f"recording to {target}"

    def _stop_recording(self) -> None:
        if self.recorder is not None:
            self.recorder.close(self.cycles_run, self._q)
            self.recorder = None

    def _apply_state(self, state: InputState) -> None:
        n_arms = len(self._scene.arms)
        self._user_targets = {i: target_from_pose(p) for i, p in state.targets.items()
                              if 0 <= i < n_arms}
        n_obs = len(self._scene.obstacles)
        self._obstacle_goal = {k: np.array(c, dtype=float) for k, c in state.obstacles.items()
                               if 0 <= k < n_obs}
        specs = self._scene.scenario.obstacles
        self._obstacle_turn_goal = {k: _rotation_of(w) for k, w in state.obstacle_wxyz.items()
                                    if 0 <= k < n_obs and specs[k].shape != "sphere"}
        q = list(self._q)
        for i, g in state.grasp_rad.items():
            if 0 <= i < n_arms:
                arm = self._scene.arms[i]
                k = arm.grasp_index
                lo, hi = float(arm.q_lower[k]), float(arm.q_upper[k])
                value = min(max(g, lo), hi)
                if q[i][k] != value:
                    q[i] = q[i].copy()
                    q[i][k] = value
        self._q = q
        settings = state.settings or scenario_settings(self._scene.scenario)
        if settings != self._settings:
            self._controller = build_controller(self._scene, settings)
            self._settings = settings
            self._configure_monitor()

    def _reset(self) -> None:
        scene = self._scene
        self._q = [q.copy() for q in scene.q0]
        self._sim_t = 0.0
        self._cycle_index = 0
        self._obstacle_pos = [m.sample(0.0)[0] for m in scene.obstacles]
        self._obstacle_rot = [None] * len(scene.obstacles)
        self._resets += 1
        self._notice = ""
        self._dirty = True
        self.history.clear()
        self._pacer.restart()

    def _load(self, path: Path) -> None:
        """Replace the scene by the scenario at ``path``; on failure keep the current one.

        The ``--set`` overrides apply to every scenario; one that does not fit
        the new file (a key it lacks) is dropped with a notice.
        """
        self._snapshot = self._snapshot._replace(loading=True)
        notice = ""
        used = self._overrides
        try:
            try:
                scene = self._loader(path, self._overrides)
            except HqpError as exc:
                if not self._overrides:
                    raise
                scene = self._loader(path, ())
                used = ()
                notice = f"{path.name}: --set overrides do not apply, ignored ({exc})"
        except HqpError as exc:
            if self.recorder is not None:
                self.recorder.scene(self.cycles_run, None)
            self._notice = f"cannot load {path.name}: {exc}"
            self._snapshot = self._snapshot._replace(loading=False, notice=self._notice)
            return
        self._epoch += 1
        self.scene_overrides = used
        if self.recorder is not None:
            self.recorder.scene(self.cycles_run, scene.scenario)
        self._install(scene, scene.controller)
        self._notice = notice
        self._playing = True

    # ------------------------------------------------------------- internals
    def _install(self, scene: Scene, controller: HqpController) -> None:
        """Make ``scene`` the running scene, at its initial state."""
        self._freeze = True
        self._scene = scene
        self._controller = controller
        self._settings = scenario_settings(scene.scenario)
        self._dt = float(scene.scenario.dt_s)
        self._q = [q.copy() for q in scene.q0]
        self._sim_t = 0.0
        self._cycle_index = 0
        self._user_targets = {}
        self._obstacle_goal = {}
        self._obstacle_pos = [m.sample(0.0)[0] for m in scene.obstacles]
        self._obstacle_turn_goal = {}
        self._obstacle_rot = [None] * len(scene.obstacles)
        self._static_targets = [None if isinstance(tr.spec, CircleTarget) else tr.sample(0.0)
                                for tr in scene.trajectories]
        self._max_step_m = OBSTACLE_FOLLOW_SPEED_M_S * self._dt
        self._max_turn_rad = OBSTACLE_FOLLOW_RATE_RAD_S * self._dt
        self._decimation = max(1, round(PLOT_PERIOD_S / self._dt))
        capacity = max(2, round(1.0 / self._dt))
        self._pacer = Pacer(self._dt, spin_s=SPIN_S, max_lag_periods=CATCH_UP_PERIODS)
        self._meter = RateMeter(capacity)
        self._step_ring = [0.0] * capacity
        self._work_ring = [0.0] * capacity
        self._wake_ring = [0.0] * capacity
        self._overrun_ring = [0.0] * capacity
        self._block_step_max = 0.0
        self._block_qp_max = 0.0
        self._dirty = True
        self.history = PlotHistory(PLOT_COLUMNS, max(2, round(PLOT_WINDOW_S / PLOT_PERIOD_S)))
        self._configure_monitor()
        # A first evaluation at q0 (not integrated) fills the snapshot and warms the QPs.
        targets = self._targets(0.0)
        obstacles = self._obstacle_samples()
        res = self._controller.step(self._q, targets, obstacles)
        self._unpublished = None
        self._snapshot = self._make_snapshot(0.0, self._q, targets, obstacles, res, self._playing)

    def _configure_monitor(self) -> None:
        """Point the invariant monitor at the running controller (counters kept)."""
        c = self._controller
        self._monitor.configure(self._scene.arms, c.settings.safety_m,
                                [p.label for p in c.pairs])

    def _targets(self, t: float) -> list[TargetSample]:
        out = []
        user = self._user_targets
        for i, tr in enumerate(self._scene.trajectories):
            sample = user.get(i)
            if sample is None:
                sample = self._static_targets[i] or tr.sample(t)
            out.append(sample)
        return out

    def _obstacle_samples(self, advance: bool = True) -> list[ObstacleSample]:
        """Obstacles at the simulated time; dragged ones step towards their gizmo
        (``advance``) at most :data:`OBSTACLE_FOLLOW_SPEED_M_S` and turn towards its
        orientation at most :data:`OBSTACLE_FOLLOW_RATE_RAD_S` (an orientation of
        ``None``: the scenario's ``rpy_rad``, never turned)."""
        out = []
        t = self._sim_t
        for k, motion in enumerate(self._scene.obstacles):
            goal = self._obstacle_goal.get(k)
            if goal is not None and not advance:
                centre, velocity = self._obstacle_pos[k], _ZERO3
            elif goal is None:
                centre, velocity = motion.sample(t)
            else:
                pos = self._obstacle_pos[k]
                delta = goal - pos
                dist = math.sqrt(float(delta @ delta))
                if dist <= 1e-12:
                    centre, velocity = pos, _ZERO3
                else:
                    s = min(1.0, self._max_step_m / dist)
                    centre = pos + s * delta
                    velocity = (s / self._dt) * delta
            self._obstacle_pos[k] = centre
            rotation, omega = self._turn(k, motion.spec.rpy_rad, advance)
            out.append(ObstacleSample(centre, velocity, rotation, omega))
        return out

    def _turn(self, k: int, rpy_rad: tuple[float, float, float], advance: bool
              ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Orientation and angular velocity [rad/s] (world) of obstacle ``k`` this cycle."""
        goal = self._obstacle_turn_goal.get(k)
        R = self._obstacle_rot[k]
        if goal is None or not advance:
            return R, None
        if R is None:
            R = rotation_from_rpy(rpy_rad)
        phi = pin.log3(R.T @ goal)  # body frame [rad]
        angle = math.sqrt(float(phi @ phi))
        if angle <= 1e-12:
            self._obstacle_rot[k] = goal
            return goal, None
        step = phi * min(1.0, self._max_turn_rad / angle)
        R_next = R @ pin.exp3(step)
        self._obstacle_rot[k] = R_next
        return R_next, (R @ step) / self._dt

    def _make_snapshot(self, t: float, q: list[np.ndarray], targets: list[TargetSample],
                       obstacles: list[ObstacleSample], res: StepResult,
                       playing: bool) -> Snapshot:
        states = self._controller.states
        user = self._user_targets
        arms = tuple(
            ArmSnapshot(q[i], states[i].T_world_tip.copy(), targets[i].T_world_target,
                        i in user, r.ee_pos_error_m, r.ee_rot_error_rad, r.rcm_error_m,
                        r.manipulability, r.beta, r.min_distance_m, r.insertion_m)
            for i, r in enumerate(res.arms))
        goal = self._obstacle_goal
        return Snapshot(self._epoch, self._resets, self._scene, t, self._cycle_index, playing,
                        arms, tuple(o.centre_m for o in obstacles),
                        tuple(k in goal for k in range(len(obstacles))),
                        res.batch, res.betas, res.ok, res.message, self._settings,
                        self._stats, self._notice, False,
                        tuple(ob.rotation if ob.rotation is not None else shape.rotation0
                              for ob, shape in zip(obstacles, self._controller.obstacles,
                                                   strict=True)),
                        tuple(res.cameras))

    def _publish(self) -> None:
        """Publish the newest cycle's snapshot if it is not yet (:data:`SNAPSHOT_EVERY`)."""
        if self._unpublished is not None:
            t, q, targets, obstacles, res = self._unpublished
            self._snapshot = self._make_snapshot(t, q, targets, obstacles, res, True)
            self._unpublished = None

    def _publish_idle(self) -> None:
        """While paused: re-evaluate (no integration) after any change, so the
        panel shows the current state; otherwise only refresh the statistics."""
        self._publish()
        if self._dirty:
            self._dirty = False
            targets = self._targets(self._sim_t)
            obstacles = self._obstacle_samples(advance=False)
            res = self._controller.step(self._q, targets, obstacles)
            self._snapshot = self._make_snapshot(self._sim_t, self._q, targets, obstacles,
                                                 res, False)
        elif self._snapshot.stats is not self._stats or self._snapshot.playing:
            self._snapshot = self._snapshot._replace(stats=self._stats, playing=False)

    def _append_plot_row(self, t: float, res: StepResult) -> None:
        row = [t, self._block_step_max * 1e3, self._block_qp_max * 1e3]
        for i in range(MAX_PLOT_ARMS):
            if i < len(res.arms):
                a = res.arms[i]
                dmin = a.min_distance_m * 1e3 if math.isfinite(a.min_distance_m) else math.nan
                row += [a.ee_pos_error_m * 1e3, a.rcm_error_m * 1e6, a.beta, dmin]
            else:
                row += [math.nan] * len(ARM_PLOT_COLUMNS)
        self.history.append(row)
        self._block_step_max = 0.0
        self._block_qp_max = 0.0

    def _compute_stats(self) -> LoopStats:
        n = min(self._cycle_index, len(self._step_ring))
        steps = self._step_ring[:n] if n < len(self._step_ring) else self._step_ring
        works = self._work_ring[:n] if n < len(self._work_ring) else self._work_ring
        wakes = self._wake_ring[:n] if n < len(self._wake_ring) else self._wake_ring
        overs = self._overrun_ring[:n] if n < len(self._overrun_ring) else self._overrun_ring
        achieved = self._meter.rate_hz()
        c = self._pacer.counters()
        return LoopStats(
            target_hz=1.0 / self._dt,
            achieved_hz=achieved,
            cycles=c.cycles,
            overruns=c.overruns,
            dropped=c.dropped,
            step_ms_mean=1e3 * sum(steps) / max(len(steps), 1),
            step_ms_max=1e3 * max(steps, default=0.0),
            cycle_ms_mean=1e3 * sum(works) / max(len(works), 1),
            overrun_pct_window=100.0 * sum(overs) / max(len(overs), 1),
            wake_late_ms_max=1e3 * max(wakes, default=0.0),
            realtime_factor=achieved * self._dt,
            failed_solves=self._failed,
            invariants=self._monitor.summary(),
            slowest_step=_describe_step(max(self._slow_now, self._slow_prev,
                                            key=lambda s: s[0])),
            priority=self._priority,
        )


def _describe_step(slow: tuple) -> str:
    """One line on a traced step ``(wall_s, cpu_s, cycle, StepResult)`` (see
    :attr:`~app.runtime.snapshot.LoopStats.slowest_step`)."""
    wall_s, cpu_s, cycle, res = slow
    if res is None:
        return ""
    phases = ", ".join(f"{k} {v / 1e3:.3f}" for k, v in res.phases_us.items())
    solves = "; ".join(f"{lv.name} {lv.status} {lv.iterations} it {lv.solve_time_us / 1e3:.3f} ms"
                       for lv in res.levels if lv.qp and not lv.skipped)
    return (f"cycle {cycle}: {wall_s * 1e3:.3f} ms wall, {cpu_s * 1e3:.3f} ms CPU; phases [ms] "
            f"{phases}; QP solves: {solves or 'none'}" + ("" if res.ok else f"; {res.message}"))
