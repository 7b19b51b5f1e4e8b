"""The control loop of the live app: it alone owns the scene and the joint state.

It runs on a thread of its own, in the server process or (the default) in a
child process (:mod:`app.runtime.control_process`).

Each cycle it (1) takes the newest inputs from the :class:`~app.runtime.inputs.InputSlot`
if their version moved, (2) runs the cycle every driver of the controller shares
(:class:`~app.runtime.cycle.CycleDriver`: the targets, gizmo pose or the scenario's
trajectory, and the obstacles sampled at the simulated time, the HQP step, the
integration), (3) publishes an immutable :class:`~app.runtime.snapshot.Snapshot` by
reference swap, and (4) sleeps until the next deadline
(:class:`~app.runtime.pacing.Pacer`).  Its statistics are
:mod:`app.runtime.loop_stats`, its plot rows :mod:`app.runtime.history`, what it does
with the inputs and commands :mod:`app.runtime.loop_commands`.  Simulated time advances by
exactly ``dt`` per cycle, whatever the wall clock does: when cycles overrun the
simulation runs slower than real time (reported as the real-time factor).

Everything the browser changes reaches the controller through this thread;
switching scenario rebuilds the scene here too, so no other thread ever sees a
half-built controller.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

import numpy as np

from app.control.controller import HqpController, ObstacleSample, StepResult
from app.hqp.gc_clock import COLLECTOR
from app.runtime.cycle import (
    OBSTACLE_FOLLOW_RATE_RAD_S,
    OBSTACLE_FOLLOW_SPEED_M_S,
    CycleDriver,
    build_controller,
    load_scene,
    scenario_settings,
    target_from_pose,
)
from app.runtime.history import (
    ARM_PLOT_COLUMNS,
    MAX_PLOT_ARMS,
    PLOT_COLUMNS,
    PLOT_PERIOD_S,
    PLOT_WINDOW_S,
    PlotHistory,
    plot_history,
    plot_row,
)
from app.runtime.inputs import InputSlot, LiveSettings
from app.runtime.invariants import InvariantMonitor, InvariantSummary
from app.runtime.loop_commands import LoopCommands, SceneLoader
from app.runtime.loop_stats import CycleRings, describe_step
from app.runtime.pacing import Pacer, RateMeter, freeze_heap, raise_thread_priority
from app.runtime.snapshot import EMPTY_STATS, ArmSnapshot, LoopStats, Snapshot
from app.runtime.sources import ControlSource, HistorySource
from app.runtime.threads import join_thread
from app.scenario.scene import Scene
from app.scenario.trajectory import TargetSample

if TYPE_CHECKING:
    from app.runtime.session import SessionWriter

__all__ = [
    "ARM_PLOT_COLUMNS",
    "MAX_PLOT_ARMS",
    "OBSTACLE_FOLLOW_RATE_RAD_S",
    "OBSTACLE_FOLLOW_SPEED_M_S",
    "PLOT_COLUMNS",
    "PLOT_PERIOD_S",
    "PLOT_WINDOW_S",
    "ControlLoop",
    "ControlSource",
    "HistorySource",
    "SceneLoader",
    "build_controller",
    "describe_step",
    "load_scene",
    "scenario_settings",
    "target_from_pose",
]

SPIN_S = 0.0
"""Final part of each wait spent yielding instead of sleeping [s] (see :class:`Pacer`)."""
SLEEP_CHUNK_S: float | None = 1e-4
"""Longest single sleep of the wait between two cycles [s] (see :class:`Pacer`).

A cycle that follows a long idle runs slower: measured on a 2-vCPU VM (2026-12-21,
docs/results.md), the same cycle took ~1.1x its back-to-back CPU time after a
0.1 ms sleep, ~1.5x after 0.4 ms and ~2.5x after 0.8 ms.  A vCPU idle past the
hypervisor's halt-polling window (0.2 ms by default on KVM) is descheduled and
comes back on cold caches.  Slept in pieces of 0.1 ms, the wait never idles that
long: a loop alone on the machine used 25-35 % less CPU a cycle (the extra
wake-ups included).  In the live demo it helps only together with a CPU of the
control process's own (:mod:`app.runtime.cores`).  ``None`` sleeps the whole wait
at once."""
CATCH_UP_PERIODS = 5.0
"""Lag behind the 1 kHz schedule [periods] that the loop catches up by running
cycles back to back (a cycle takes ~0.25-0.5 ms, so 5 missed slots are made up
within ~10 ms); beyond it the slots are dropped and counted.  On our shared
2-core machines single cycles of 1-3 ms (preemption, GC) otherwise cost ~2 % of
the rate."""
OVERRUN_REST_FRACTION = 0.1
"""A real-time control thread sleeps this fraction of an overrun cycle's time before
the next (see :class:`Pacer`): in states whose cycles cost more than the period
(hostile drags, a period shorter than the cycle) it otherwise runs back to back and
its process's bridge, at a lower real-time priority on the same CPU, never runs:
measured in a 20-minute soak (docs/results.md), the inputs of a dragged target
reached the loop 10 s late, and a loop at a 0.1 ms period never sent its first
snapshot.  Resting 10 % keeps the thread's share under the kernel's real-time limit
(95 % of each second) too.  An ordinary thread needs no rest (the kernel shares its
CPU fairly)."""
STATS_EVERY = 50
"""Cycles between two refreshes of the loop statistics."""
SNAPSHOT_EVERY = 8
"""Cycles between two published snapshots while playing: 125 Hz at 1 kHz, twice the
60 Hz the control process sends and four times the ~30 Hz the publisher draws (a
sent snapshot is at most 8 ms old; building one costs ~35 us, ~4 us a cycle).  A
cycle that failed or touched is published at once, and the last cycle before a
pause or the end of :meth:`ControlLoop.run_cycles` too (building one every cycle
cost ~2 % of it)."""
STATS_PERIOD_S = 0.1
"""Longest wall time between two refreshes of the statistics [s] (when cycles are slow)."""


class ControlLoop(LoopCommands):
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
        self._overrun_rest = 0.0
        """:data:`OVERRUN_REST_FRACTION` once the thread runs real-time, else 0."""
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
        self.realtime_priority: int | None = None
        """``SCHED_FIFO`` priority the control thread asks for when it starts
        (:func:`app.runtime.cores.realtime_priority`); ``None``: an ordinary thread at
        a raised niceness."""
        # Per-scene state, (re)set by _install.
        self.driver = CycleDriver(scene)
        """The running scene's cycle and simulated state (joints, time, obstacles)."""
        self._settings: LiveSettings = scenario_settings(scene.scenario)
        self._decimation = 1
        self._pacer = Pacer(self.driver.dt)
        self._meter = RateMeter(2)
        self._rings = CycleRings(1)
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
        join_thread(self._thread, timeout_s)  # a start cut short by a stop signal too
        self._stop_recording()

    @property
    def playing(self) -> bool:
        """Whether cycles run (not paused)."""
        return self._playing

    @property
    def joints(self) -> list[np.ndarray]:
        """The joint positions now, per arm [rad] (do not modify)."""
        return self.driver.q

    @property
    def scene(self) -> Scene:
        """The running scene."""
        return self.driver.scene

    @property
    def controller(self) -> HqpController:
        """The running controller."""
        return self.driver.controller

    _controller = controller
    """The running controller (the name tests and tools have used)."""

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
        self._priority = raise_thread_priority(realtime_priority=self.realtime_priority)
        if self._priority.startswith("SCHED_FIFO"):
            self._overrun_rest = OVERRUN_REST_FRACTION
            self._pacer.overrun_rest_fraction = OVERRUN_REST_FRACTION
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
                rings = self._rings
                index = self.driver.index
                rings.work[index % len(rings.work)] = time.perf_counter() - t0
                overruns = self._pacer.overruns
                self._pacer.wait()
                k = index % len(rings.wake)
                late = self._pacer.overruns != overruns
                rings.wake[k] = 0.0 if late else self._pacer.wake_late_s
                rings.overrun[k] = 1.0 if late else 0.0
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
        """One control cycle (the shared :meth:`CycleDriver.step`), its checks,
        statistics, recording, snapshot and plot row."""
        driver = self.driver
        gc_t0 = COLLECTOR.total_s
        t, q, targets, obstacles, res, step_s, thread_t0 = driver.step()
        index = driver.index
        self._rings.observe(index - 1, step_s, thread_t0, gc_t0, res)
        self._monitor.observe(q, res)
        self.cycles_run += 1
        rec = self.recorder
        if rec is not None and self.cycles_run % rec.sample_every == 0:
            rec.sample(self.cycles_run, index, driver.q)
        if not res.ok:
            self._failed += 1
        self._rings.block(step_s, res)
        self._unpublished = (t, q, targets, obstacles, res)
        if index % SNAPSHOT_EVERY == 0 or not res.ok or res.contacts:
            self._publish()
        if index % self._decimation == 0:
            self.history.append(plot_row(t, *self._rings.take_block(), res))
        if self.on_cycle is not None:
            self.on_cycle(t, q, targets, obstacles, res)

    # ------------------------------------------------------------- internals
    def _install(self, scene: Scene, controller: HqpController) -> None:
        """Make ``scene`` the running scene, at its initial state."""
        self._freeze = True
        self.driver = driver = CycleDriver(scene, controller)
        self._settings = scenario_settings(scene.scenario)
        dt = driver.dt
        self._decimation = max(1, round(PLOT_PERIOD_S / dt))
        capacity = max(2, round(1.0 / dt))
        self._pacer = Pacer(dt, spin_s=SPIN_S, max_lag_periods=CATCH_UP_PERIODS,
                            sleep_chunk_s=SLEEP_CHUNK_S,
                            overrun_rest_fraction=self._overrun_rest)
        self._meter = RateMeter(capacity)
        self._rings = CycleRings(capacity)
        self._dirty = True
        self.history = plot_history()
        self._configure_monitor()
        # A first evaluation at q0 (not integrated) fills the snapshot and warms the QPs.
        targets = driver.targets(0.0)
        obstacles = driver.obstacle_samples()
        res = driver.controller.step(driver.q, targets, obstacles)
        self._unpublished = None
        self._snapshot = self._make_snapshot(0.0, driver.q, targets, obstacles, res,
                                             self._playing)

    def _configure_monitor(self) -> None:
        """Point the invariant monitor at the running controller (counters kept)."""
        c = self.driver.controller
        self._monitor.configure(self.driver.scene.arms, c.settings.safety_m,
                                [p.label for p in c.pairs])

    def _make_snapshot(self, t: float, q: list[np.ndarray], targets: list[TargetSample],
                       obstacles: list[ObstacleSample], res: StepResult,
                       playing: bool) -> Snapshot:
        driver = self.driver
        states = driver.controller.states
        user = driver.user_targets
        arms = tuple(
            ArmSnapshot(q[i], states[i].T_world_tip.copy(), targets[i].T_world_target,
                        i in user, r.ee_pos_error_m, r.ee_rot_error_rad, r.rcm_error_m,
                        r.manipulability, r.beta, r.min_distance_m, r.insertion_m)
            for i, r in enumerate(res.arms))
        goal = driver.obstacle_goal
        return Snapshot(self._epoch, self._resets, driver.scene, t, driver.index, playing,
                        arms, tuple(o.centre_m for o in obstacles),
                        tuple(k in goal for k in range(len(obstacles))),
                        res.batch, res.betas, res.ok, res.message, self._settings,
                        self._stats, self._notice, False,
                        tuple(ob.rotation if ob.rotation is not None else shape.rotation0
                              for ob, shape in zip(obstacles, driver.controller.obstacles,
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
            driver = self.driver
            targets = driver.targets(driver.t_s)
            obstacles = driver.obstacle_samples(advance=False)
            res = driver.controller.step(driver.q, targets, obstacles)
            self._snapshot = self._make_snapshot(driver.t_s, driver.q, targets, obstacles,
                                                 res, False)
        elif self._snapshot.stats is not self._stats or self._snapshot.playing:
            self._snapshot = self._snapshot._replace(stats=self._stats, playing=False)

    def _compute_stats(self) -> LoopStats:
        return self._rings.stats(self.driver.index, self.driver.dt, self._meter, self._pacer,
                                 self._failed, self._monitor.summary(), self._priority)
