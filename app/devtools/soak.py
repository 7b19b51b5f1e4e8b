"""Soak test of the live app: simulated browser clients drag targets and obstacles.

``python -m app soak --minutes M`` (or :func:`run_soak`) starts the live app on
a free loopback port, connects ``clients`` headless websocket clients
(:class:`~app.devtools.wire_client.WireClient`), and lets ``draggers`` of them drag
random poses of the tool targets and the obstacle gizmos at browser-like rates
(10-60 updates per second) for the whole run:

- targets: a few centimetres around the tool tip (reachable), far from the
  trocar or beyond the arm's reach (unreachable; beyond
  :data:`~app.runtime.inputs.MAX_TARGET_DISTANCE_M` the app rejects them), or
  straight into the other tool;
- obstacles: onto a tool tip, or anywhere around the tools.

The invariants are checked on every control cycle where the cycles run (the
control loop, in its child process by default; see :mod:`app.runtime.invariants`);
this module samples their counters and the cycle count once per second, then
prints the summary: cycles, achieved rate (mean and minimum over 1 s windows,
and relative to a first phase with one idle client), the invariant counters,
and the resident memory of the server and of the control process at start and
end.  It also checks at the end that the page is still served and that a new
client connects and receives only finite values.

With ``reloaders`` (``--reloaders``), that many of the clients leave and come back
in a loop, as a page that is reloaded does (a new connection each time, the scene
received, then closed).  Every drag of a tool that is free when it starts (no other
client holds it and no other simulated user drags it) must land: the loop's target
reaches the drag's last pose within :data:`LAND_WITHIN_S`; the report counts those
drags and any that did not.

Everything is bounded: loopback only, a fixed duration, every thread stopped.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import math
import os
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pinocchio as pin

from app.devtools.wire_client import WireClient
from app.resources import builtin_scenario
from app.runtime.invariants import RCM_LIMIT_M, InvariantSummary
from app.web.server import LiveApp

DEFAULT_SCENARIO = builtin_scenario("teleop")
DEFAULT_CLIENTS = 3
DEFAULT_DRAGGERS = 2
DRAG_RATE_HZ = (10.0, 60.0)
"""Range of the update rate of one drag [Hz] (a browser sends one per pointer event)."""
DRAG_DURATION_S = (0.3, 2.0)
"""Range of the length of one drag [s]."""
PAUSE_S = (0.0, 0.4)
"""Range of the pause between two drags of one client [s]."""
SAMPLE_PERIOD_S = 1.0
"""Period of the rate and counter samples [s] (the rate windows)."""
HIGH_STEAL = 0.1
"""A rate window in which the host took at least this share of the machine's CPU time
(``/proc/stat``'s steal column) is reported apart: the rate goal is for the others."""
SLOW_WINDOW_FRACTION = 0.9
"""A rate window below this fraction of the target rate is counted as slow (900 Hz
of 1 kHz)."""
BASELINE_FRACTION = 0.1
BASELINE_MAX_S = 10.0
"""The first phase (one idle client) lasts this share of the run, at most this long [s]."""
CONNECT_TIMEOUT_S = 60.0
"""Bail-out for a client to receive the scene [s]."""
SETTLE_S = 0.3
"""Wait after the drags stop before the final counters are read [s]."""
REACH_RADIUS_M = 0.03
"""Reachable targets are drawn within this distance of the current tip [m]."""
UNREACHABLE_RANGE_M = (0.15, 0.7)
"""Unreachable targets are drawn this far from the trocar [m]."""
TURN_MAX_RAD = 0.4
"""Largest orientation change of a reachable target [rad]."""
LAND_WITHIN_S = 2.0
"""A drag of a free tool must have moved the loop's target to its last pose within
this long after its end [s]."""
LAND_TOL_M = 1e-6
"""... to this distance [m]."""
RELOAD_HOLD_S = (0.5, 2.0)
"""How long a reloading client stays connected before it leaves again [s]."""

Progress = Callable[[str], None]


@dataclass(frozen=True)
class SoakConfig:
    """What a soak run does.

    Attributes:
        duration_s: length of the run, both phases [s].
        clients: websocket clients connected during the loaded phase.
        draggers: how many of them drag (the others only watch).
        seed: seed of the drag generators.
        scenario: scenario file served.
        overrides: ``--set`` overrides.
        control: where the control loop runs (see :class:`~app.web.server.LiveApp`).
        reloaders: how many of the clients that do not drag leave and reconnect in a
            loop (a page reloaded over and over).
    """

    duration_s: float
    clients: int = DEFAULT_CLIENTS
    draggers: int = DEFAULT_DRAGGERS
    seed: int = 0
    scenario: Path = DEFAULT_SCENARIO
    overrides: tuple[str, ...] = ()
    control: Literal["process", "thread"] = "process"
    reloaders: int = 0

    def __post_init__(self) -> None:
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError("the duration must be positive")
        if self.clients < 1:
            raise ValueError("at least one client is needed")
        if not 0 <= self.draggers <= self.clients:
            raise ValueError("draggers must be between 0 and the number of clients")
        if not 0 <= self.reloaders <= self.clients - self.draggers:
            raise ValueError("reloaders must be between 0 and the clients that do not drag")


@dataclass
class SoakReport:
    """The outcome of a soak run (see :meth:`lines` and :meth:`to_dict`).

    Rates are over windows of :data:`SAMPLE_PERIOD_S` (longer only when the
    loop publishes no statistics for that long), timed by the control loop's own
    clock stamps; ``baseline_hz`` is the mean over the first phase
    (one idle client), the others over the loaded phase.  Memory is VmRSS [kB];
    ``load_average`` is the machine's 1-minute load at start and end (other
    work on the machine slows the loop).
    """

    config: SoakConfig
    wall_s: float = 0.0
    target_hz: float = 0.0
    baseline_hz: float = math.nan
    rate_mean_hz: float = math.nan
    rate_min_hz: float = math.nan
    rate_max_hz: float = math.nan
    windows: int = 0
    slowest_windows: list[dict[str, float | str]] = field(default_factory=list)
    """The loaded phase's slowest rate windows, slowest first: their rate [Hz], the
    largest controller step [ms] and the worst wake-up lateness [ms] the loop saw
    in them, when they ended [s since start] and the slowest step's trace
    (:attr:`app.runtime.snapshot.LoopStats.slowest_step`: wall against CPU time, phases,
    QP solves) -- to tell a slow solve from a preempted thread or a late wake-up."""
    step_ms_max: float = math.nan
    """Largest controller step time seen in any loaded window [ms]."""
    window_trace: list[tuple[float, float, float, float]] = field(default_factory=list)
    """Every loaded window, in order: (end [s since start], rate [Hz], largest
    controller step [ms], the host's steal share of the machine's CPU time in it
    (:func:`cpu_steal`; NaN where ``/proc/stat`` has no steal column)) -- a stall is
    found by its time and its step, and told apart from the host taking the CPU."""
    invariants: InvariantSummary | None = None
    drags: dict[str, int] = field(default_factory=dict)
    updates_sent: int = 0
    client_non_finite: int = 0
    client_disconnects: int = 0
    publisher_errors: int = 0
    rss_server_kb: tuple[int, int] = (0, 0)
    rss_control_kb: tuple[int, int] = (0, 0)
    control_pid: int = 0
    control_priority: str = ""
    """The control thread's scheduling priority (:attr:`LoopStats.priority`)."""
    load_average: tuple[float, float] = (math.nan, math.nan)
    control_cpu_ms_per_cycle: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the control process per control cycle [ms], (idle phase, loaded
    phase): all its threads, the control thread's sleep excluded.  With the loop
    in a thread (``control="thread"``) it is the server's process."""
    server_cpu_cores: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the server process (viser, the publisher and the simulated
    clients) per wall second, (idle, loaded) [cores]; with the loop in a thread it
    includes the loop."""
    steal_mean: float = math.nan
    """The host's steal share of the machine's CPU time over the loaded phase."""
    free_drags: int = 0
    """Target drags of a tool that was free when they started."""
    free_drags_landed: int = 0
    """... of which the loop's target reached the drag's last pose in time."""
    reloads: int = 0
    """Connections opened (and closed again) by the reloading clients."""
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every invariant held and the app kept running and serving."""
        return not self.problems and self.invariants is not None and self.invariants.ok

    @property
    def slow_windows(self) -> int:
        """Loaded windows below :data:`SLOW_WINDOW_FRACTION` of the target rate."""
        floor = SLOW_WINDOW_FRACTION * self.target_hz
        return sum(1 for w in self.window_trace if w[1] < floor)

    @property
    def min_low_steal_hz(self) -> float:
        """The slowest loaded window whose steal share is below :data:`HIGH_STEAL`."""
        rates = [w[1] for w in self.window_trace if not w[3] >= HIGH_STEAL]
        return float(min(rates)) if rates else math.nan

    @property
    def high_steal_windows(self) -> list[tuple[float, float, float, float]]:
        """The loaded windows in which the host took at least :data:`HIGH_STEAL`."""
        return [w for w in self.window_trace if w[3] >= HIGH_STEAL]

    @property
    def rate_ratio(self) -> float:
        """Loaded mean rate over the one-idle-client rate."""
        if not (self.baseline_hz > 0.0 and math.isfinite(self.rate_mean_hz)):
            return math.nan
        return self.rate_mean_hz / self.baseline_hz

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON-ready values (``None`` for infinities and NaNs)."""
        inv = self.invariants
        out: dict[str, Any] = {
            "ok": self.ok,
            "minutes": self.config.duration_s / 60.0,
            "wall_s": self.wall_s,
            "scenario": self.config.scenario.name,
            "clients": self.config.clients,
            "draggers": self.config.draggers,
            "seed": self.config.seed,
            "control": self.config.control,
            "control_priority": self.control_priority,
            "cycles": inv.cycles if inv else 0,
            "target_hz": self.target_hz,
            "rate_hz": {"mean": self.rate_mean_hz, "min": self.rate_min_hz,
                        "max": self.rate_max_hz, "windows": self.windows,
                        "baseline_one_idle_client": self.baseline_hz,
                        "loaded_over_baseline": self.rate_ratio,
                        "slowest_windows": list(self.slowest_windows),
                        "below_90_percent_of_target": self.slow_windows,
                        "min_low_steal": self.min_low_steal_hz,
                        "high_steal_windows": {
                            "columns": ["t_s", "rate_hz", "step_ms_max", "steal"],
                            "rows": [list(w) for w in self.high_steal_windows]},
                        "per_window": {"columns": ["t_s", "rate_hz", "step_ms_max", "steal"],
                                       "rows": [list(w) for w in self.window_trace]}},
            "steal": {"mean": self.steal_mean, "high_steal_threshold": HIGH_STEAL},
            "step_ms_max": self.step_ms_max,
            "invariants": None if inv is None else {
                k: v for k, v in inv._asdict().items() if k != "wall_s"},
            "rcm_limit_m": RCM_LIMIT_M,
            "drags": dict(self.drags),
            "updates_sent": self.updates_sent,
            "client_non_finite": self.client_non_finite,
            "client_disconnects": self.client_disconnects,
            "publisher_errors": self.publisher_errors,
            "reloaders": self.config.reloaders,
            "reloads": self.reloads,
            "free_tool_drags": {"started": self.free_drags, "landed": self.free_drags_landed},
            "rss_kb": {"server": {"start": self.rss_server_kb[0], "end": self.rss_server_kb[1]},
                       "control": {"pid": self.control_pid, "start": self.rss_control_kb[0],
                                   "end": self.rss_control_kb[1]}},
            "load_average_1min": {"start": self.load_average[0], "end": self.load_average[1]},
            "cpu": {"control_ms_per_cycle": {"idle": self.control_cpu_ms_per_cycle[0],
                                             "loaded": self.control_cpu_ms_per_cycle[1]},
                    "server_cores": {"idle": self.server_cpu_cores[0],
                                     "loaded": self.server_cpu_cores[1]}},
            "problems": list(self.problems),
        }
        return _json_safe(out)

    def lines(self) -> list[str]:
        """The human-readable summary."""
        c = self.config
        inv = self.invariants
        where = "in its own process" if c.control == "process" else "in a thread"
        out = [f"soak: {c.duration_s / 60.0:.2f} min ({self.wall_s:.0f} s wall), "
               f"{c.scenario.name}, {c.clients} client(s), {c.draggers} dragging, seed {c.seed}, "
               f"control loop {where}"
               + (f" at {self.control_priority}" if self.control_priority else "")]
        if inv is not None:
            out.append(f"cycles {inv.cycles:,}; rate over 1 s windows: mean "
                       f"{self.rate_mean_hz:.1f} Hz, min {self.rate_min_hz:.1f} Hz, max "
                       f"{self.rate_max_hz:.1f} Hz of {self.target_hz:.0f} Hz "
                       f"({self.windows} windows, {self.slow_windows} below "
                       f"{SLOW_WINDOW_FRACTION * self.target_hz:.0f} Hz); one idle client "
                       f"{self.baseline_hz:.1f} Hz, loaded/idle {self.rate_ratio:.3f}")
            if self.slowest_windows:
                w = self.slowest_windows[0]
                out.append(f"slowest window at {w['t_s']:.0f} s: {w['rate_hz']:.1f} Hz, max step "
                           f"{w['step_ms_max']:.3f} ms, max wake-up lateness "
                           f"{w['wake_late_ms_max']:.3f} ms; max step overall "
                           f"{self.step_ms_max:.3f} ms")
                if w.get("slowest_step"):
                    out.append(f"  its slowest step: {w['slowest_step']}")
            dmin = inv.min_distance_m
            out.append(f"max RCM error {inv.max_rcm_error_m * 1e3:.5f} mm "
                       f"(limit {RCM_LIMIT_M * 1e3:.1f} mm); min distance "
                       f"{'-' if not math.isfinite(dmin) else f'{dmin * 1e3:.2f} mm'}; "
                       f"contact cycles {inv.contact_cycles:,}; failed solves "
                       f"{inv.failed_solves:,}"
                       + (f" (first: {inv.first_failure})" if inv.first_failure else ""))
            out.append(f"non-finite values {inv.non_finite}, joint-limit violations "
                       f"{inv.limit_violations} (max excess {inv.max_limit_excess_rad:.3g} rad), "
                       f"RCM violations {inv.rcm_violations}, unreported contacts "
                       f"{inv.unreported_contacts}"
                       + (f"; first: {inv.first_violation}" if inv.first_violation else ""))
        kinds = ", ".join(f"{k} {v}" for k, v in sorted(self.drags.items()))
        out.append(f"drags {sum(self.drags.values()):,} ({kinds}); updates sent "
                   f"{self.updates_sent:,}; client non-finite {self.client_non_finite}, "
                   f"disconnects {self.client_disconnects}; publisher errors "
                   f"{self.publisher_errors}")
        high = self.high_steal_windows
        out.append(f"host steal: {100 * self.steal_mean:.1f} % of the CPU time; "
                   f"{len(high)} window(s) at >= {100 * HIGH_STEAL:.0f} % steal (reported apart); "
                   f"slowest window below that {self.min_low_steal_hz:.1f} Hz")
        out.append(f"drags of a free tool {self.free_drags:,}, landed "
                   f"{self.free_drags_landed:,}; reloads {self.reloads:,} by "
                   f"{c.reloaders} reloading client(s)")
        s0, s1 = self.rss_server_kb
        c0, c1 = self.rss_control_kb
        out.append(f"memory (VmRSS): server {s0 / 1024:.1f} -> {s1 / 1024:.1f} MB, control "
                   f"process {c0 / 1024:.1f} -> {c1 / 1024:.1f} MB; machine load "
                   f"{self.load_average[0]:.2f} -> {self.load_average[1]:.2f} (1 min)")
        (ci, cl), (si, sl) = self.control_cpu_ms_per_cycle, self.server_cpu_cores
        out.append(f"CPU: control process {ci:.3f} ms a cycle with one idle client, {cl:.3f} "
                   f"loaded; server process {si:.2f} / {sl:.2f} of a core")
        for p in self.problems:
            out.append(f"problem: {p}")
        out.append("result: PASS, all invariants held" if self.ok else "result: FAIL")
        return out


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj


def rss_kb(pid: int) -> int:
    """Resident set size of process ``pid`` [kB] (``VmRSS`` of ``/proc/<pid>/status``),
    0 if unavailable."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return 0


def cpu_s(pid: int) -> float:
    """CPU time process ``pid`` has used [s] (user + system, all its threads, from
    ``/proc/<pid>/stat``), NaN if unavailable."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return math.nan


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


# ------------------------------------------------------------------ the drags


@dataclass(frozen=True)
class DragLayout:
    """Names and fixed points of the scene the draggers need: arm names, their trocars
    [m] and the obstacles' gizmo names (``/obstacles/<name>``)."""

    arms: tuple[str, ...]
    trocars_m: tuple[np.ndarray, ...]
    obstacles: tuple[str, ...]


class _SimulatedUser:
    """A simulated user on a thread of its own until ``stop`` is set; a failure that is
    not the stop is kept in :attr:`error`."""

    def __init__(self, stop: threading.Event, name: str) -> None:
        self.stop = stop
        self.error = ""
        self._thread = threading.Thread(target=self._guarded, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)

    def _guarded(self) -> None:
        try:
            self._run()
        except Exception as exc:  # a closed connection, reported by the soak
            if not self.stop.is_set():
                self.error = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        raise NotImplementedError


class _Dragger(_SimulatedUser):
    """One simulated user: drags random gizmo poses until stopped, on its own thread.

    Args:
        client: its connection.
        layout: arm and obstacle names, trocars.
        rng: its random generator.
        stop: set to end the run.
    """

    def __init__(self, client: WireClient, layout: DragLayout, rng: np.random.Generator,
                 stop: threading.Event, lands: _LandCheck | None = None) -> None:
        super().__init__(stop, "soak-dragger")
        self.client = client
        self.layout = layout
        self.rng = rng
        self.lands = lands
        self.drags: dict[str, int] = {}
        self.updates = 0

    def _run(self) -> None:
        while not self.stop.is_set():
            name, kind, position, wxyz = self._goal()
            self.drags[kind] = self.drags.get(kind, 0) + 1
            self._drag(name, position, wxyz)
            self.stop.wait(float(self.rng.uniform(*PAUSE_S)))

    def _goal(self) -> tuple[str, str, np.ndarray, np.ndarray]:
        return drag_goal(self.rng, self.layout, self.client.world_pose)

    def _drag(self, name: str, goal_p: np.ndarray, goal_q: np.ndarray) -> None:
        """Drag from the gizmo's current pose to the goal at a random rate and length;
        a target drag of a free tool is checked to land (:class:`_LandCheck`)."""
        arm = (self.layout.arms.index(name.split("/")[1])
               if name.endswith("/target") and name.split("/")[1] in self.layout.arms else -1)
        claimed = self.lands is not None and arm >= 0 and self.lands.claim(arm, self)
        try:
            last = self._send_drag(name, goal_p, goal_q)
        finally:
            if claimed:
                assert self.lands is not None
                self.lands.release(arm, self, last if self.updates else None)

    def _send_drag(self, name: str, goal_p: np.ndarray, goal_q: np.ndarray
                   ) -> np.ndarray | None:
        c = self.client
        T = c.world_pose(name)
        p0 = T.translation.copy()
        q0 = pin.Quaternion(T.rotation)
        q1 = pin.Quaternion(float(goal_q[0]), float(goal_q[1]), float(goal_q[2]),
                            float(goal_q[3]))
        rate, steps = drag_timing(self.rng)
        period = 1.0 / rate
        c.drag_start(name)
        deadline = time.monotonic()
        last: np.ndarray | None = None
        try:
            for k in range(1, steps + 1):
                pose = drag_pose(p0, q0, goal_p, q1, k / steps)
                c.drag_update(name, *pose)
                last = np.asarray(pose[0], float)
                self.updates += 1
                deadline += period
                if self.stop.wait(max(0.0, deadline - time.monotonic())):
                    break
        finally:
            c.drag_end(name)
        return last


class _LandCheck:
    """Which simulated user drags which tool, and whether a free tool's drag lands.

    A target drag counts as a drag of a free tool when no other simulated user is
    dragging that tool and the app's operator rules hold it for nobody, or for this
    user's own connection; it lands when the control loop's target of that arm is
    within :data:`LAND_TOL_M` of the drag's last pose within :data:`LAND_WITHIN_S`.
    A drag whose last pose the app rejects (beyond its target range) is not counted.
    """

    def __init__(self, app: LiveApp) -> None:
        self.app = app
        self._lock = threading.Lock()
        self._dragging: dict[int, _Dragger] = {}
        self.started = 0
        self.landed = 0
        self.missed: list[str] = []

    def claim(self, arm: int, who: _Dragger) -> bool:
        """Whether ``who`` may count its drag of ``arm``'s target (and now does)."""
        holders = self.app.roles.holders()
        with self._lock:
            if arm in self._dragging or not 0 <= arm < len(holders):
                return False
            holder = holders[arm]
            if holder is not None and holder != server_client_id(who.client):
                return False
            self._dragging[arm] = who
            return True

    def release(self, arm: int, who: _Dragger, last_m: np.ndarray | None) -> None:
        """The drag ended at ``last_m`` [m]: check that it landed."""
        try:
            if last_m is not None and self._accepted(arm, last_m):
                self._count(arm, last_m)
        finally:
            with self._lock:
                self._dragging.pop(arm, None)

    def _accepted(self, arm: int, last_m: np.ndarray) -> bool:
        """Whether the app's own input check takes this position (the drags' poses are
        unit quaternions, so only the position can be refused)."""
        from app.runtime.inputs import InvalidInput, validate_pose

        loop = self.app.loop
        assert loop is not None
        trocar = np.asarray(loop.snapshot.scene.scenario.arms[arm].trocar_m, float)
        try:
            validate_pose(last_m, (1.0, 0.0, 0.0, 0.0), trocar)
        except InvalidInput:
            return False
        return True

    def _count(self, arm: int, last_m: np.ndarray) -> None:
        loop = self.app.loop
        assert loop is not None
        self.started += 1
        deadline = time.monotonic() + LAND_WITHIN_S
        while True:
            got = loop.snapshot.arms[arm].T_world_target.translation
            if float(np.linalg.norm(got - last_m)) <= LAND_TOL_M:
                self.landed += 1
                return
            if time.monotonic() >= deadline:
                if len(self.missed) < 5:
                    off_mm = 1e3 * float(np.linalg.norm(got - last_m))
                    self.missed.append(f"arm {arm}: target {off_mm:.2f} mm from the drag's "
                                       f"last pose after {LAND_WITHIN_S:.0f} s")
                return
            time.sleep(0.01)


def server_client_id(client: WireClient) -> int | None:
    """The id the server gave ``client``, as its panel shows it ("You are client N")."""
    import re

    for m in client.gui_values():
        props = m.get("props", {})
        found = re.search(r"You are \*\*client (\d+)\*\*",
                          str(props.get("_markdown", props.get("content", ""))))
        if found:
            return int(found.group(1))
    return None


class _Reloader(_SimulatedUser):
    """A page reloaded over and over: connect, receive the scene, stay a moment, leave."""

    def __init__(self, url: str, arms: Sequence[str], rng: np.random.Generator,
                 stop: threading.Event) -> None:
        super().__init__(stop, "soak-reloader")
        self.url, self.arms, self.rng = url, tuple(arms), rng
        self.reloads = 0
        self.non_finite = 0

    def _run(self) -> None:
        while not self.stop.is_set():
            client = _connect(self.url, self.arms)
            try:
                self.reloads += 1
                self.stop.wait(float(self.rng.uniform(*RELOAD_HOLD_S)))
            finally:
                self.non_finite += len(client.non_finite)
                client.close()


def drag_goal(rng: np.random.Generator, lay: DragLayout, pose_of: Callable[[str], pin.SE3]
              ) -> tuple[str, str, np.ndarray, np.ndarray]:
    """A gizmo and where to drag it: (name, kind, position [m], wxyz), from the world
    poses ``pose_of(name)`` of the gizmos and tool tips (``/<arm>/target``,
    ``/<arm>/tool_tip``, the obstacles' names)."""
    n_arms = len(lay.arms)
    if not lay.obstacles or rng.random() < 0.7:
        i = int(rng.integers(n_arms))
        name = f"/{lay.arms[i]}/target"
        T = pose_of(name)
        tip = pose_of(f"/{lay.arms[i]}/tool_tip").translation
        roll = rng.random()
        if roll < 0.6:
            p = tip + _in_ball(rng, REACH_RADIUS_M)
            return name, "target_reachable", p, wxyz_of(T.rotation @ _turn(rng))
        if roll < 0.85 or n_arms < 2:
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            p = lay.trocars_m[i] + direction * rng.uniform(*UNREACHABLE_RANGE_M)
            q = rng.normal(size=4)
            return name, "target_unreachable", p, q / np.linalg.norm(q)
        # Any other tool (with two arms: the other one, no random draw).
        step = 1 + (int(rng.integers(n_arms - 1)) if n_arms > 2 else 0)
        other = lay.arms[(i + step) % n_arms]
        p = pose_of(f"/{other}/tool_tip").translation + rng.normal(0.0, 0.002, 3)
        return name, "target_into_other_tool", p, wxyz_of(T.rotation)
    k = int(rng.integers(len(lay.obstacles)))
    name = lay.obstacles[k]
    tips = [pose_of(f"/{a}/tool_tip").translation for a in lay.arms]
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    if rng.random() < 0.5:
        p = tips[int(rng.integers(n_arms))] + rng.normal(0.0, 0.003, 3)
        return name, "obstacle_onto_tool", p, identity
    p = np.mean(tips, axis=0) + rng.uniform(-0.05, 0.05, 3)
    return name, "obstacle_around", p, identity


def drag_timing(rng: np.random.Generator) -> tuple[float, int]:
    """A drag's update rate [Hz] and number of updates (:data:`DRAG_RATE_HZ`,
    :data:`DRAG_DURATION_S`)."""
    rate_hz = float(rng.uniform(*DRAG_RATE_HZ))
    return rate_hz, max(1, round(rate_hz * float(rng.uniform(*DRAG_DURATION_S))))


def drag_pose(p0: np.ndarray, q0: pin.Quaternion, p1: np.ndarray, q1: pin.Quaternion,
              s: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose a fraction ``s`` along a drag from ``(p0, q0)`` to ``(p1, q1)``:
    position [m] on the straight line, orientation (w, x, y, z) by slerp."""
    q = q0.slerp(s, q1)
    return p0 + (p1 - p0) * s, np.array([q.w, q.x, q.y, q.z])


def _in_ball(rng: np.random.Generator, radius_m: float) -> np.ndarray:
    """A uniform random point in the ball of ``radius_m`` around the origin [m]."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v) * radius_m * float(rng.random()) ** (1.0 / 3.0)


def _turn(rng: np.random.Generator) -> np.ndarray:
    """A random rotation of at most :data:`TURN_MAX_RAD`."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return np.asarray(pin.exp3(axis * rng.uniform(0.0, TURN_MAX_RAD)))


# ------------------------------------------------------------------ the run


def _connect(url: str, arms: Sequence[str]) -> WireClient:
    client = WireClient(url).connect()
    names = [f"/{a}/{n}" for a in arms for n in ("target", "tool_tip")]
    if not client.wait_for(lambda c: all(n in c.positions for n in names), CONNECT_TIMEOUT_S):
        client.close()
        raise RuntimeError("a client did not receive the scene in time")
    return client


def _page_served(host: str, port: int) -> bool:
    try:
        conn = http.client.HTTPConnection(host, port, timeout=10)
        conn.request("GET", "/")
        response = conn.getresponse()
        ok = response.status == 200 and b"<html" in response.read().lower()
        conn.close()
        return ok
    except OSError:
        return False


def cpu_steal() -> tuple[int, int]:
    """The machine's (steal, total) CPU time in clock ticks from ``/proc/stat`` (the
    ``cpu`` line; steal is the 8th value: time the hypervisor ran something else
    while this VM wanted the CPU); (0, 0) where it cannot be read."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return 0, 0
    if not fields or fields[0] != "cpu" or len(fields) < 9:
        return 0, 0
    values = [int(v) for v in fields[1:9]]
    return values[7], sum(values)


def _steal_share(a: tuple[int, int], b: tuple[int, int]) -> float:
    total = b[1] - a[1]
    return (b[0] - a[0]) / total if total > 0 else math.nan


def _rates(samples: Sequence[tuple[float, int]]) -> list[float]:
    """Cycle rates [Hz] between consecutive (clock [s], cycles) samples."""
    out = []
    for (t0, n0), (t1, n1) in zip(samples, samples[1:], strict=False):
        if t1 > t0:
            out.append((n1 - n0) / (t1 - t0))
    return out


def _slowest(report: SoakReport, rates: list[float],
             window_stats: list[tuple[float, float, float, str, tuple[int, int]]],
             keep: int = 5) -> None:
    """Fill ``report.slowest_windows`` and ``step_ms_max`` from the loaded phase.

    ``window_stats[k]`` was sampled at the end of rate window ``k - 1``; the loop's
    own step maximum covers about the last second, i.e. that window.  (Samples
    that repeated a clock stamp were dropped from the rates, so the pairing is
    approximate by a window at most.)
    """
    ends = window_stats[1:len(rates) + 1]
    if not ends:
        return
    report.step_ms_max = float(max(end[1] for end in ends))
    starts = window_stats[:len(ends)]
    report.window_trace = [
        (round(float(end[0]), 3), round(float(rate), 1), round(float(end[1]), 3),
         round(_steal_share(start[4], end[4]), 4))
        for start, end, rate in zip(starts, ends, rates, strict=False)]
    if len(window_stats) > 1:
        report.steal_mean = _steal_share(window_stats[0][4], window_stats[-1][4])
    order = np.argsort(rates[:len(ends)])[:keep]
    report.slowest_windows = [
        {"t_s": ends[k][0], "rate_hz": float(rates[k]), "step_ms_max": ends[k][1],
         "wake_late_ms_max": ends[k][2], "slowest_step": ends[k][3]} for k in order]


def run_soak(config: SoakConfig, progress: Progress | None = None) -> SoakReport:
    """Run one soak and return its report (see the module docstring).

    Args:
        config: what to run.
        progress: called with a line about once a minute (and at each phase).

    Raises:
        HqpError: a bad scenario file or override.
    """
    say = progress or (lambda _line: None)
    report = SoakReport(config)
    app = LiveApp(config.scenario, host="127.0.0.1", port=0, overrides=config.overrides,
                  control=config.control)
    clients: list[WireClient] = []
    draggers: list[_Dragger] = []
    reloaders: list[_Reloader] = []
    stop = threading.Event()
    t_start = time.monotonic()
    load_start = os.getloadavg()[0]
    app.start()
    try:
        loop = app.loop
        assert loop is not None
        scene = loop.snapshot.scene
        layout = DragLayout(tuple(a.name for a in scene.arms),
                         tuple(np.asarray(a.trocar_m, float) for a in scene.scenario.arms),
                         tuple(f"/obstacles/{o.name}" for o in scene.scenario.obstacles))
        pid = getattr(loop, "pid", None)
        report.control_pid = int(pid) if pid is not None else os.getpid()
        report.target_hz = 1.0 / float(scene.scenario.dt_s)
        clients.append(_connect(app.url, layout.arms))

        # t, step, wake, trace, (steal, total) ticks
        window_stats: list[tuple[float, float, float, str, tuple[int, int]]] = []

        def sample() -> tuple[float, int]:
            stats = loop.snapshot.stats
            window_stats.append((time.monotonic() - t_start, stats.step_ms_max,
                                 stats.wake_late_ms_max, stats.slowest_step, cpu_steal()))
            inv = stats.invariants
            return inv.wall_s, inv.cycles

        def run_phase(until: float, samples: list[tuple[float, int]]) -> None:
            samples.append(sample())
            next_sample = time.monotonic() + SAMPLE_PERIOD_S
            next_note = time.monotonic() + 60.0
            while (now := time.monotonic()) < until:
                time.sleep(max(0.0, min(next_sample, until) - now))
                if time.monotonic() >= next_sample:
                    next_sample += SAMPLE_PERIOD_S
                    s = sample()
                    if not samples or s[0] > samples[-1][0]:
                        samples.append(s)
                    _check_alive(app, report)
                    if report.problems:
                        return
                if time.monotonic() >= next_note:
                    next_note += 60.0
                    inv = loop.snapshot.stats.invariants
                    rates = _rates(samples[-61:])
                    say(f"  {time.monotonic() - t_start:6.0f} s: {inv.cycles:,} cycles, "
                        f"{np.mean(rates) if rates else math.nan:.1f} Hz last minute, "
                        f"max RCM {inv.max_rcm_error_m * 1e3:.4f} mm, "
                        f"violations {inv.violations}")

        # Phase 1: one idle client (the reference rate).
        baseline_s = min(BASELINE_MAX_S, BASELINE_FRACTION * config.duration_s)
        def cpu_mark() -> tuple[float, float, float]:
            return time.monotonic(), cpu_s(report.control_pid), cpu_s(os.getpid())

        def cpu_use(start: tuple[float, float, float], samples: list[tuple[float, int]]
                    ) -> tuple[float, float]:
            """(control CPU per cycle [ms], server CPU per wall second) since ``start``."""
            now = cpu_mark()
            cycles = samples[-1][1] - samples[0][1] if len(samples) > 1 else 0
            per_cycle = (now[1] - start[1]) * 1e3 / cycles if cycles > 0 else math.nan
            return per_cycle, (now[2] - start[2]) / max(now[0] - start[0], 1e-9)

        base: list[tuple[float, int]] = []
        say(f"phase 1: one idle client for {baseline_s:.0f} s")
        cpu_idle = cpu_mark()
        run_phase(time.monotonic() + baseline_s, base)
        idle_use = cpu_use(cpu_idle, base)
        base_rates = _rates(base)
        report.baseline_hz = float(np.mean(base_rates)) if base_rates else math.nan

        # Phase 2: every client connected, the draggers dragging, the reloaders reloading.
        while len(clients) < config.clients - config.reloaders:
            clients.append(_connect(app.url, layout.arms))
        rss_start_server = rss_kb(os.getpid())
        lands = _LandCheck(app)
        for k in range(config.draggers):
            d = _Dragger(clients[k], layout, np.random.default_rng([config.seed, k]), stop,
                         lands)
            draggers.append(d)
            d.start()
        for k in range(config.reloaders):
            r = _Reloader(app.url, layout.arms, np.random.default_rng([config.seed, 1000 + k]),
                          stop)
            reloaders.append(r)
            r.start()
        report.rss_server_kb = (rss_start_server, 0)
        report.rss_control_kb = (rss_kb(report.control_pid), 0)
        loaded: list[tuple[float, int]] = []
        first_loaded = len(window_stats)
        say(f"phase 2: {config.clients} client(s), {config.draggers} dragging, for "
            f"{config.duration_s - baseline_s:.0f} s")
        cpu_loaded = cpu_mark()
        run_phase(t_start + config.duration_s, loaded)
        loaded_use = cpu_use(cpu_loaded, loaded)
        report.control_cpu_ms_per_cycle = (idle_use[0], loaded_use[0])
        report.server_cpu_cores = (idle_use[1], loaded_use[1])
        rates = _rates(loaded)
        if rates:
            report.rate_mean_hz = float(np.mean(rates))
            report.rate_min_hz = float(np.min(rates))
            report.rate_max_hz = float(np.max(rates))
        report.windows = len(rates)
        _slowest(report, rates, window_stats[first_loaded:])

        # Wind down: stop dragging, let the counters catch up, check the app still serves.
        stop.set()
        for d in draggers:
            d.join(10.0)
        for r in reloaders:
            r.join(CONNECT_TIMEOUT_S)
        time.sleep(SETTLE_S)
        settle_from = time.monotonic()
        while (loop.snapshot.stats.invariants.wall_s < settle_from
               and time.monotonic() - settle_from < 5.0 and loop.running):
            time.sleep(0.02)
        report.invariants = loop.snapshot.stats.invariants
        report.control_priority = loop.snapshot.stats.priority
        report.rss_server_kb = (rss_start_server, rss_kb(os.getpid()))
        report.rss_control_kb = (report.rss_control_kb[0], rss_kb(report.control_pid))
        _check_alive(app, report)
        if not _page_served(app.host, app.port):
            report.problems.append("the page is no longer served over HTTP")
        try:
            fresh = _connect(app.url, layout.arms)
            clients.append(fresh)
            time.sleep(0.2)
        except (OSError, RuntimeError) as exc:
            report.problems.append(f"a new client cannot connect: {exc}")
        for d in draggers:
            for kind, n in d.drags.items():
                report.drags[kind] = report.drags.get(kind, 0) + n
            report.updates_sent += d.updates
            if d.error:
                report.problems.append(f"a dragging client failed: {d.error}")
        report.free_drags, report.free_drags_landed = lands.started, lands.landed
        if lands.missed:
            report.problems.append(f"{lands.started - lands.landed} drag(s) of a free tool did "
                                   f"not land; first: {lands.missed[0]}")
        for r in reloaders:
            report.reloads += r.reloads
            report.client_non_finite += r.non_finite
            if r.error:
                report.problems.append(f"a reloading client failed: {r.error}")
        report.client_non_finite += sum(len(c.non_finite) for c in clients)
        report.client_disconnects = sum(1 for c in clients if c.closed)
        if report.client_non_finite:
            first = next(c.non_finite[0] for c in clients if c.non_finite)
            report.problems.append(f"clients received {report.client_non_finite} non-finite "
                                   f"value(s), first in {first}")
        if report.client_disconnects:
            report.problems.append(f"{report.client_disconnects} client(s) were disconnected")
        assert app.publisher is not None
        report.publisher_errors = app.publisher.errors
        if report.publisher_errors:
            report.problems.append(f"the scene publisher failed {report.publisher_errors} time(s)")
        if report.invariants.cycles == 0:
            report.problems.append("the control loop ran no cycle")
    finally:
        stop.set()
        for d in draggers:
            d.join(10.0)
        for r in reloaders:
            r.join(CONNECT_TIMEOUT_S)
        for c in clients:
            c.close()
        app.stop()
        report.wall_s = time.monotonic() - t_start
        report.load_average = (load_start, os.getloadavg()[0])
    return report


def _check_alive(app: LiveApp, report: SoakReport) -> None:
    """Record a problem if the control loop died or stopped on an error."""
    loop = app.loop
    if loop is None or not loop.running:
        if "the control loop is not running" not in report.problems:
            report.problems.append("the control loop is not running")
        return
    notice = loop.snapshot.notice
    if notice.startswith("control loop error") and notice not in report.problems:
        report.problems.append(notice)


def main(minutes: float, clients: int = DEFAULT_CLIENTS, draggers: int = DEFAULT_DRAGGERS,
         seed: int = 0, scenario: Path = DEFAULT_SCENARIO, overrides: Sequence[str] = (),
         as_json: bool = False, control: Literal["process", "thread"] = "process",
         reloaders: int = 0) -> int:
    """The ``soak`` command: run, print the summary (or one JSON object).

    Returns:
        0 if every invariant held and the app kept serving, 1 otherwise.
    """
    config = SoakConfig(minutes * 60.0, clients, draggers, seed, Path(scenario),
                        tuple(overrides), control, reloaders)

    def progress(line: str) -> None:
        print(line, file=sys.stderr if as_json else sys.stdout, flush=True)

    if as_json:  # stdout carries the JSON object only (viser prints a banner)
        with contextlib.redirect_stdout(sys.stderr):
            report = run_soak(config, progress)
    else:
        report = run_soak(config, progress)
    if as_json:
        print(json.dumps(report.to_dict()))
    else:
        print("\n".join(report.lines()), flush=True)
    return 0 if report.ok else 1


__all__ = ["SoakConfig", "SoakReport", "main", "rss_kb", "run_soak"]
