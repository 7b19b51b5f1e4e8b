"""What a soak run does and what it measured: its configuration, its report and the
measurements of processes and of the machine (memory, CPU time, the host's steal)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from app.resources import builtin_scenario
from app.runtime.invariants import RCM_LIMIT_M, InvariantSummary

DEFAULT_SCENARIO = builtin_scenario("teleop")
DEFAULT_CLIENTS = 3
DEFAULT_DRAGGERS = 2
SAMPLE_PERIOD_S = 1.0
"""Period of the rate and counter samples [s] (the rate windows)."""
HIGH_STEAL = 0.1
"""A rate window in which the host took at least this share of the machine's CPU time
(``/proc/stat``'s steal column) is reported apart: the rate goal is for the others."""
SLOW_WINDOW_FRACTION = 0.9
"""A rate window below this fraction of the target rate is counted as slow (900 Hz
of 1 kHz)."""
WARMUP_FRACTION = 0.25
WARMUP_MAX_S = 60.0
"""The loaded phase's first this share, at most this long [s], is its warm-up: the
server's memory grows while 30 clients connect, viser sends them the scene and the
allocator's arenas fill; "flat" is judged from its end."""
MEMORY_TOLERANCE = 0.05
MEMORY_TOLERANCE_MIN_KB = 16 * 1024
"""The server's memory is flat when it grows after the warm-up by at most this share
of its after-warm-up figure, and at least this much is allowed [kB]."""
MEMORY_JUDGED_S = 60.0
"""A loaded phase at least this long [s] fails when the server's memory is not flat
(a shorter one reports it only)."""


@dataclass(frozen=True)
class SoakConfig:
    """What a soak run does.

    Attributes:
        duration_s: length of the run, both phases [s]; the loaded phase is counted
            from when its clients are connected.
        clients: websocket clients connected during the loaded phase.
        draggers: how many of them drag (the others only watch).
        seed: seed of the drag generators.
        scenario: scenario file served.
        overrides: ``--set`` overrides.
        control: where the control loop runs (see :class:`~app.web.server.LiveApp`).
        reloaders: how many of the clients that do not drag leave and reconnect in a
            loop (a page reloaded over and over).
        clients_process: the simulated clients run in a child process of their own
            (:class:`~app.devtools.soak_fleet.ChildFleet`), so that the server's memory
            and CPU figures are the server's alone; ``False``: on threads of the
            server's process.
    """

    duration_s: float
    clients: int = DEFAULT_CLIENTS
    draggers: int = DEFAULT_DRAGGERS
    seed: int = 0
    scenario: Path = DEFAULT_SCENARIO
    overrides: tuple[str, ...] = ()
    control: Literal["process", "thread"] = "process"
    reloaders: int = 0
    clients_process: bool = True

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
    (:func:`~app.devtools.soak_measure.cpu_steal`; NaN where ``/proc/stat`` has no
    steal column)) -- a stall is found by its time and its step, and told apart from
    the host taking the CPU."""
    invariants: InvariantSummary | None = None
    drags: dict[str, int] = field(default_factory=dict)
    updates_sent: int = 0
    client_non_finite: int = 0
    client_disconnects: int = 0
    publisher_errors: int = 0
    rss_server_kb: tuple[int, int] = (0, 0)
    """The server's memory when every client is connected, and at the end [kB]."""
    rss_control_kb: tuple[int, int] = (0, 0)
    memory_trace: list[tuple[float, int, int, int]] = field(default_factory=list)
    """Every sample of both phases: (time [s since start], the server's, the control
    process's and the clients' process's VmRSS [kB]; 0 where there is no such process)."""
    loaded_from_s: float = math.nan
    """When the loaded phase began [s since start]."""
    loaded_until_s: float = math.nan
    """... and when it ended."""
    clients_pid: int = 0
    """The process the simulated clients ran in (the server's with
    ``clients_process=False``)."""
    control_pid: int = 0
    control_priority: str = ""
    """The control thread's scheduling priority (:attr:`LoopStats.priority`)."""
    load_average: tuple[float, float] = (math.nan, math.nan)
    control_cpu_ms_per_cycle: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the control process per control cycle [ms], (idle phase, loaded
    phase): all its threads, the control thread's sleep excluded.  With the loop
    in a thread (``control="thread"``) it is the server's process."""
    server_cpu_cores: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the server process (viser, the publisher, and the simulated clients
    when they run in it) per wall second, (idle, loaded) [cores]; with the loop in a
    thread it includes the loop."""
    clients_cpu_cores: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the clients' process per wall second, (idle, loaded) [cores] (the
    server's own figure with ``clients_process=False``): near a whole core, the
    clients read the scene slower than it is sent."""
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
    def warmup_s(self) -> float:
        """Length of the loaded phase's warm-up [s] (:data:`WARMUP_FRACTION`)."""
        loaded = self.loaded_until_s - self.loaded_from_s
        return min(WARMUP_MAX_S, WARMUP_FRACTION * loaded) if loaded > 0 else math.nan

    @property
    def rss_server_warm_kb(self) -> int:
        """The server's memory at the end of the warm-up [kB] (0 before any sample)."""
        end = self.loaded_from_s + self.warmup_s
        after = [s[1] for s in self.memory_trace if s[0] >= end]
        return after[0] if after else 0

    @property
    def memory_tolerance_kb(self) -> float:
        """Growth after the warm-up still called flat [kB]."""
        return max(MEMORY_TOLERANCE_MIN_KB, MEMORY_TOLERANCE * self.rss_server_warm_kb)

    @property
    def memory_growth_kb(self) -> int:
        """The server's memory at the end less at the end of the warm-up [kB]."""
        warm = self.rss_server_warm_kb
        return self.rss_server_kb[1] - warm if warm else 0

    @property
    def memory_flat(self) -> bool:
        """No growth of the server's memory after the warm-up beyond the tolerance."""
        return bool(self.rss_server_warm_kb) and (
            self.memory_growth_kb <= self.memory_tolerance_kb)

    @property
    def memory_slope_kb_min(self) -> float:
        """Least-squares slope of the server's memory after the warm-up [kB/min]."""
        end = self.loaded_from_s + self.warmup_s
        pts = [(s[0], s[1]) for s in self.memory_trace if s[0] >= end and s[1] > 0]
        if len(pts) < 3:
            return math.nan
        x, y = np.array(pts, float).T
        return float(np.polyfit(x / 60.0, y, 1)[0])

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
            "rss_kb": {"server": {"start": self.rss_server_kb[0],
                                  "after_warmup": self.rss_server_warm_kb,
                                  "end": self.rss_server_kb[1],
                                  "warmup_s": self.warmup_s,
                                  "growth_after_warmup": self.memory_growth_kb,
                                  "tolerance": self.memory_tolerance_kb,
                                  "flat": self.memory_flat,
                                  "slope_per_min_after_warmup": self.memory_slope_kb_min},
                       "control": {"pid": self.control_pid, "start": self.rss_control_kb[0],
                                   "end": self.rss_control_kb[1]},
                       "clients": {"pid": self.clients_pid,
                                   "own_process": self.config.clients_process},
                       "loaded_from_s": self.loaded_from_s,
                       "trace": {"columns": ["t_s", "server", "control", "clients"],
                                 "rows": [list(s) for s in self.memory_trace]}},
            "load_average_1min": {"start": self.load_average[0], "end": self.load_average[1]},
            "cpu": {"control_ms_per_cycle": {"idle": self.control_cpu_ms_per_cycle[0],
                                             "loaded": self.control_cpu_ms_per_cycle[1]},
                    "server_cores": {"idle": self.server_cpu_cores[0],
                                     "loaded": self.server_cpu_cores[1]},
                    "clients_cores": {"idle": self.clients_cpu_cores[0],
                                      "loaded": self.clients_cpu_cores[1]}},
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
        alone = "alone, the clients in their own process" if c.clients_process else (
            "with the simulated clients in it")
        out.append(f"memory (VmRSS): server ({alone}) {s0 / 1024:.1f} MB with every client "
                   f"connected, {self.rss_server_warm_kb / 1024:.1f} MB after "
                   f"{self.warmup_s:.0f} s of warm-up, {s1 / 1024:.1f} MB at the end: "
                   + ("flat" if self.memory_flat else "NOT flat")
                   + f" ({self.memory_growth_kb / 1024:+.1f} MB after the warm-up, tolerance "
                   f"{self.memory_tolerance_kb / 1024:.1f} MB; "
                   f"{self.memory_slope_kb_min / 1024:+.2f} MB/min); control process "
                   f"{c0 / 1024:.1f} -> {c1 / 1024:.1f} MB; machine load "
                   f"{self.load_average[0]:.2f} -> {self.load_average[1]:.2f} (1 min)")
        (ci, cl), (si, sl) = self.control_cpu_ms_per_cycle, self.server_cpu_cores
        out.append(f"CPU: control process {ci:.3f} ms a cycle with one idle client, {cl:.3f} "
                   f"loaded; server process {si:.2f} / {sl:.2f} of a core"
                   + (f", clients' process {self.clients_cpu_cores[0]:.2f} / "
                      f"{self.clients_cpu_cores[1]:.2f}" if c.clients_process else ""))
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
