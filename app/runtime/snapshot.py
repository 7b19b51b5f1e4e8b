"""Immutable state the control thread hands to the scene publisher.

The control thread builds one :class:`Snapshot` per cycle and publishes it by
rebinding a single attribute (an atomic reference swap); readers never see a
half-written state and never take a lock.  ``NamedTuple`` keeps construction
cheap at 1 kHz.  The arrays inside are never written after publication.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import pinocchio as pin

from app.geometry.pairs import PairBatch
from app.runtime.inputs import LiveSettings
from app.runtime.invariants import EMPTY_SUMMARY, InvariantSummary
from app.scenario.scene import Scene


class ArmSnapshot(NamedTuple):
    """One arm at the input state of a cycle.

    Attributes:
        q: joint positions (7 arm, pitch, yaw, grasp) [rad].
        T_world_tip: tool-tip placement.
        T_world_target: the target of this cycle.
        user_target: the target comes from the gizmo, not the scenario's trajectory.
        ee_pos_error_m: tip position error [m].
        ee_rot_error_rad: tip orientation error [rad].
        rcm_error_m: distance of the trocar to the shaft line [m].
        manipulability: sqrt(det(J J^T)) of the tip Jacobian.
        beta: priority-transition gain of the arm, in [0, 1].
        min_distance_m: nearest obstacle or other tool [m] (``inf`` without pairs).
        insertion_m: the trocar's arc length along the shaft [m] (the insertion).
    """

    q: np.ndarray
    T_world_tip: pin.SE3
    T_world_target: pin.SE3
    user_target: bool
    ee_pos_error_m: float
    ee_rot_error_rad: float
    rcm_error_m: float
    manipulability: float
    beta: float
    min_distance_m: float
    insertion_m: float = float("nan")


class LoopStats(NamedTuple):
    """Rates and deadline accounting of the control loop.

    Attributes:
        target_hz: the scenario's control rate, 1/dt [Hz].
        achieved_hz: cycles per second over the last ~1 s [Hz].
        cycles: cycles since start.
        overruns: cycles that finished after their deadline.
        dropped: schedule slots skipped after lagging more than one period.
        Window: the last ~1 s of cycles.
        step_ms_mean: mean controller step time over the window [ms].
        step_ms_max: largest controller step time over the window [ms].
        cycle_ms_mean: mean time of a whole cycle's work (step, inputs, snapshot) [ms].
        overrun_pct_window: share of the window's cycles that overran [%].
        wake_late_ms_max: worst wake-up lateness after sleeping, over the window [ms].
        realtime_factor: simulated seconds per wall-clock second.
        failed_solves: cycles whose QP failed (arms held still).
        invariants: the per-cycle invariant counters (:mod:`app.runtime.invariants`).
        slowest_step: the window's slowest controller step, traced: wall and CPU
            time (CPU far below wall means the thread was preempted), the phases and
            every level that called a QP solver (status, iterations, time).
        priority: the control thread's scheduling priority
            (:func:`app.runtime.pacing.raise_thread_priority`).
    """

    target_hz: float
    achieved_hz: float
    cycles: int
    overruns: int
    dropped: int
    step_ms_mean: float
    step_ms_max: float
    cycle_ms_mean: float
    overrun_pct_window: float
    wake_late_ms_max: float
    realtime_factor: float
    failed_solves: int
    invariants: InvariantSummary = EMPTY_SUMMARY
    slowest_step: str = ""
    priority: str = ""


EMPTY_STATS = LoopStats(0.0, 0.0, 0, 0, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0)


class Snapshot(NamedTuple):
    """Everything the scene and the panel show, as of one control cycle.

    Attributes:
        epoch: incremented whenever the scene is rebuilt (scenario switch).
        resets: incremented at every reset (gizmos go back to the start).
        scene: the running scene (models, trajectories, obstacle specs).
        sim_time_s: simulated time of this cycle [s].
        cycle: cycles since the scenario started.
        playing: the loop is stepping (not paused).
        arms: per-arm state.
        obstacle_centres_m: position (frame origin, a sphere's centre) of each obstacle [m].
        obstacle_user: per obstacle, whether the user moved it (gizmo leads).
        pairs: distances and witness points of every collision pair (arrays;
            ``pairs[k]`` is pair ``k`` as a :class:`~app.geometry.pairs.PairResult`).
        betas: transition gain per pair.
        ok: the last solve succeeded.
        message: why it failed (empty when ``ok``).
        settings: task settings in force.
        stats: rates and deadline accounting.
        notice: a one-off message from the loop (scenario load error, ...).
        loading: a scenario is being built.
        obstacle_rotations: orientation of each obstacle (3x3, world from obstacle).
        cameras: every endoscope holder's view of the tips it follows
            (:class:`app.tasks.field_of_view.CameraReport`).
    """

    epoch: int
    resets: int
    scene: Scene
    sim_time_s: float
    cycle: int
    playing: bool
    arms: tuple[ArmSnapshot, ...]
    obstacle_centres_m: tuple[np.ndarray, ...]
    obstacle_user: tuple[bool, ...]
    pairs: PairBatch
    betas: np.ndarray
    ok: bool
    message: str
    settings: LiveSettings
    stats: LoopStats
    notice: str
    loading: bool
    obstacle_rotations: tuple[np.ndarray, ...] = ()
    cameras: tuple = ()
