"""What a soak run measured: its report (the configuration and the thresholds are in
:mod:`app.devtools.soak_config`, re-exported here; the text of :meth:`SoakReport.lines`
in :mod:`app.devtools.soak_text`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.devtools.soak_config import (
    DEFAULT_CLIENTS,
    DEFAULT_DRAGGERS,
    DEFAULT_SCENARIO,
    HIGH_STEAL,
    MEMORY_JUDGED_S,
    MEMORY_TOLERANCE,
    MEMORY_TOLERANCE_MIN_KB,
    SAMPLE_PERIOD_S,
    SLOW_WINDOW_FRACTION,
    WARMUP_FRACTION,
    WARMUP_MAX_S,
    SoakConfig,
)
from app.devtools.soak_text import report_lines
from app.runtime.invariants import RCM_LIMIT_M, InvariantSummary

__all__ = [
    "DEFAULT_CLIENTS", "DEFAULT_DRAGGERS", "DEFAULT_SCENARIO", "HIGH_STEAL", "MEMORY_JUDGED_S",
    "MEMORY_TOLERANCE", "MEMORY_TOLERANCE_MIN_KB", "SAMPLE_PERIOD_S", "SLOW_WINDOW_FRACTION",
    "WARMUP_FRACTION", "WARMUP_MAX_S", "SoakConfig", "SoakReport"
]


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
    process's and the clients' processes' VmRSS [kB], summed; 0 where there is no such
    process)."""
    server_trace: list[tuple[float, int, int, int, int, int, int]] = field(
        default_factory=list)
    """With every memory sample, where the server's memory is: (time [s since start],
    messages in viser's broadcast buffer, in all pages' own buffers, in the fullest
    page's (:meth:`app.web.buffer_events.BufferGuard.queued`), the C heap's arenas, the
    free space in them and the blocks mapped on their own [kB]
    (:func:`app.web.allocator.heap_kb`; -1 where it cannot be read))."""
    publisher: dict[str, float] = field(default_factory=dict)
    """The scene publisher at the end: ``rate_hz``, ``frame_ms`` (mean work of a frame),
    ``atomic_share`` (share of the time inside viser's broadcast ``atomic()``: no page
    is sent the shared scene meanwhile), ``rests`` (frames after which it rested:
    :data:`app.web.publisher.MAX_DUTY`)."""
    loaded_from_s: float = math.nan
    """When the loaded phase began [s since start]."""
    loaded_until_s: float = math.nan
    """... and when it ended."""
    clients_pids: tuple[int, ...] = ()
    """The processes the simulated clients ran in (the server's with
    ``clients_process=False``)."""
    control_pid: int = 0
    control_priority: str = ""
    """The control thread's scheduling priority (:attr:`LoopStats.priority`)."""
    server_priority: str = ""
    """The server threads' (:attr:`app.web.server.LiveApp.priority`)."""
    cpu_split: str = ""
    """Which CPUs the control process and the server ran on (:mod:`app.runtime.cores`;
    empty: no split)."""
    load_average: tuple[float, float] = (math.nan, math.nan)
    control_cpu_ms_per_cycle: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the control process per control cycle [ms], (idle phase, loaded
    phase): all its threads, the control thread's sleep excluded.  With the loop
    in a thread (``control="thread"``) it is the server's process."""
    loop_around_us: tuple[float, float] = (math.nan, math.nan)
    """What the live loop does a cycle besides the controller step (inputs, the
    invariant monitor, statistics, recording, snapshots, plot rows), wall time [us]:
    the median over the 1 s windows of (:attr:`~app.runtime.snapshot.LoopStats.cycle_ms_mean`
    - ``step_ms_mean``), with one idle client and loaded."""
    server_cpu_cores: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the server process (viser, the publisher, and the simulated clients
    when they run in it) per wall second, (idle, loaded) [cores]; with the loop in a
    thread it includes the loop."""
    clients_cpu_cores: tuple[float, float] = (math.nan, math.nan)
    """CPU time of the clients' processes per wall second, (idle, loaded) [cores] (the
    server's own figure with ``clients_process=False``)."""
    steal_mean: float = math.nan
    """The host's steal share of the machine's CPU time over the loaded phase."""
    free_drags: int = 0
    """Target drags of a tool that was free when they started."""
    free_drags_landed: int = 0
    """... of which the loop's target reached the drag's last pose in time."""
    free_drags_contested: int = 0
    """Drags of a free tool that another simulated user's drag of the same tool took
    first (the operator rules; not in :attr:`free_drags`)."""
    land_latency_max_s: float = math.nan
    """The longest time from the end of a drag of a free tool to its landing [s]."""
    reloads: int = 0
    """Connections opened (and closed again) by the reloading clients."""
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every invariant held and the app kept running and serving."""
        return not self.problems and self.invariants is not None and self.invariants.ok

    def _slow(self, windows: list[tuple[float, float, float, float]]) -> int:
        """How many of ``windows`` are below :data:`SLOW_WINDOW_FRACTION` of the target."""
        floor = SLOW_WINDOW_FRACTION * self.target_hz
        return sum(1 for w in windows if w[1] < floor)

    @property
    def slow_windows(self) -> int:
        """Loaded windows below :data:`SLOW_WINDOW_FRACTION` of the target rate."""
        return self._slow(self.window_trace)

    @property
    def min_low_steal_hz(self) -> float:
        """The slowest loaded window whose steal share is below :data:`HIGH_STEAL`."""
        rates = [w[1] for w in self.low_steal_windows]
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

    def rate_percentile_hz(self, q: float) -> float:
        """The ``q``-th percentile of the loaded windows' rates [Hz] (NaN without any)."""
        rates = [w[1] for w in self.window_trace]
        return float(np.percentile(rates, q)) if rates else math.nan

    @property
    def low_steal_windows(self) -> list[tuple[float, float, float, float]]:
        """The loaded windows in which the host took less than :data:`HIGH_STEAL`."""
        return [w for w in self.window_trace if not w[3] >= HIGH_STEAL]

    @property
    def slow_low_steal_windows(self) -> int:
        """Low-steal windows below :data:`SLOW_WINDOW_FRACTION` of the target rate."""
        return self._slow(self.low_steal_windows)

    @property
    def rate_held(self) -> bool:
        """Every loaded window in which the host took less than :data:`HIGH_STEAL` at
        :data:`SLOW_WINDOW_FRACTION` of the target rate or above.  A window the host
        took more of is judged by the invariants alone (no failed solve, the RCM kept:
        :attr:`ok`): the machine was not ours to run at the rate."""
        return bool(self.low_steal_windows) and self.slow_low_steal_windows == 0

    @property
    def all_free_drags_landed(self) -> bool:
        """Some drags of a free tool, and every one of them landed."""
        return self.free_drags > 0 and self.free_drags_landed == self.free_drags

    def verdict(self) -> dict[str, Any]:
        """What the issue asks of a many-clients soak, each with its figures: the rate
        per 1 s window, the server's memory after the warm-up, the drags of a free tool."""
        floor = SLOW_WINDOW_FRACTION * self.target_hz
        return {
            "rate": {"held": self.rate_held, "windows": len(self.window_trace),
                     "at_or_above": len(self.window_trace) - self.slow_windows,
                     "low_steal_windows": len(self.low_steal_windows),
                     "low_steal_at_or_above": (len(self.low_steal_windows)
                                               - self.slow_low_steal_windows),
                     "min_low_steal_hz": self.min_low_steal_hz,
                     "floor_hz": floor, "min_hz": self.rate_min_hz,
                     "p5_hz": self.rate_percentile_hz(5.0),
                     "median_hz": self.rate_percentile_hz(50.0)},
            "memory": {"flat": self.memory_flat,
                       "slope_mb_per_min": self.memory_slope_kb_min / 1024.0,
                       "growth_mb": self.memory_growth_kb / 1024.0,
                       "tolerance_mb": self.memory_tolerance_kb / 1024.0},
            "free_tool_drags": {"all_landed": self.all_free_drags_landed,
                                "sent": self.free_drags, "landed": self.free_drags_landed,
                                "contested": self.free_drags_contested,
                                "latency_max_s": self.land_latency_max_s},
        }

    def verdict_line(self) -> str:
        """:meth:`verdict` in one line."""
        v = self.verdict()
        rate, mem, drags = v["rate"], v["memory"], v["free_tool_drags"]
        judged = "held" if rate["held"] else "NOT held" if rate["low_steal_windows"] else (
            f"not shown held (the host took {100 * HIGH_STEAL:.0f} % or more of every "
            "window)")
        return (f"verdict: rate {judged} "
                f"({rate['low_steal_at_or_above']} of {rate['low_steal_windows']} low-steal "
                f"1 s windows at >= {rate['floor_hz']:.0f} Hz, slowest "
                f"{rate['min_low_steal_hz']:.1f}; all {rate['windows']} windows: "
                f"{rate['at_or_above']} at >= {rate['floor_hz']:.0f} Hz, min "
                f"{rate['min_hz']:.1f}, 5th percentile {rate['p5_hz']:.1f}, median "
                f"{rate['median_hz']:.1f} Hz); memory "
                f"{'flat' if mem['flat'] else 'NOT flat'} after the warm-up "
                f"({mem['slope_mb_per_min']:+.2f} MB/min, {mem['growth_mb']:+.1f} MB); "
                f"drags of a free tool: {drags['landed']} of {drags['sent']} landed "
                f"(slowest {drags['latency_max_s']:.2f} s after its end; "
                f"{drags['contested']} contested, taken first by another user)")

    def server_peaks(self) -> dict[str, int]:
        """The largest figures of :attr:`server_trace` after the warm-up (all of it if
        none is after it): messages in the buffers, C heap [kB]."""
        end = self.loaded_from_s + self.warmup_s
        rows = [r for r in self.server_trace if r[0] >= end] or self.server_trace
        keys = ("broadcast_messages", "page_messages", "fullest_page_messages",
                "heap_arenas_kb", "heap_free_kb", "heap_mapped_kb")
        return {k: max((int(r[i + 1]) for r in rows), default=-1) for i, k in enumerate(keys)}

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
            "server_priority": self.server_priority,
            "cpu_split": self.cpu_split,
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
            "free_tool_drags": {"started": self.free_drags, "landed": self.free_drags_landed,
                                "contested": self.free_drags_contested,
                                "latency_max_s": self.land_latency_max_s},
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
                       "clients": {"pids": list(self.clients_pids),
                                   "own_process": self.config.clients_process},
                       "loaded_from_s": self.loaded_from_s,
                       "trace": {"columns": ["t_s", "server", "control", "clients"],
                                 "rows": [list(s) for s in self.memory_trace]}},
            "load_average_1min": {"start": self.load_average[0], "end": self.load_average[1]},
            "cpu": {"control_ms_per_cycle": {"idle": self.control_cpu_ms_per_cycle[0],
                                             "loaded": self.control_cpu_ms_per_cycle[1]},
                    "loop_besides_step_us": {"idle": self.loop_around_us[0],
                                             "loaded": self.loop_around_us[1]},
                    "server_cores": {"idle": self.server_cpu_cores[0],
                                     "loaded": self.server_cpu_cores[1]},
                    "clients_cores": {"idle": self.clients_cpu_cores[0],
                                      "loaded": self.clients_cpu_cores[1]}},
            "server": {"publisher": dict(self.publisher),
                       "after_warmup_max": self.server_peaks(),
                       "trace": {"columns": ["t_s", "broadcast_messages", "page_messages",
                                             "fullest_page_messages", "heap_arenas_kb",
                                             "heap_free_kb", "heap_mapped_kb"],
                                 "rows": [list(r) for r in self.server_trace]}},
            "verdict": self.verdict(),
            "problems": list(self.problems),
        }
        return _json_safe(out)

    def lines(self) -> list[str]:
        """The human-readable summary (:func:`app.devtools.soak_text.report_lines`)."""
        return report_lines(self)


def _json_safe(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_safe(v) for v in obj]
    return obj
