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
and the resident memory of the server and of the control process over time.  It
also checks at the end that the page is still served and that a new client
connects and receives only finite values.

The simulated clients run in a child process of their own
(:mod:`app.devtools.soak_fleet`), so the server's memory is the server's alone; it
is sampled once per second with the rates and reported when every client is
connected, at the end of the loaded phase's warm-up and at the end: flat means
no growth after the warm-up beyond :data:`~app.devtools.soak_report.MEMORY_TOLERANCE`
(at least :data:`~app.devtools.soak_report.MEMORY_TOLERANCE_MIN_KB`); a loaded phase of
a minute or more fails when it is not flat.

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
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from app.devtools.soak_fleet import ChildFleet, Fleet
from app.devtools.soak_landing import LAND_TOL_M, LAND_WITHIN_S, LandCheck
from app.devtools.soak_measure import cpu_s, cpu_steal, fill_slowest, rates_of, rss_kb
from app.devtools.soak_report import (
    DEFAULT_CLIENTS,
    DEFAULT_DRAGGERS,
    DEFAULT_SCENARIO,
    HIGH_STEAL,
    MEMORY_JUDGED_S,
    SAMPLE_PERIOD_S,
    SLOW_WINDOW_FRACTION,
    SoakConfig,
    SoakReport,
)
from app.devtools.soak_users import (
    DRAG_DURATION_S,
    DRAG_RATE_HZ,
    PAUSE_S,
    DragLayout,
    connect,
    drag_goal,
    drag_pose,
    drag_timing,
)
from app.devtools.wire_client import WireClient
from app.web.allocator import heap_kb
from app.web.server import LiveApp

BASELINE_FRACTION = 0.1
BASELINE_MAX_S = 10.0
"""The first phase (one idle client) lasts this share of the run, at most this long [s]."""
SETTLE_S = 0.3
"""Wait after the drags stop before the final counters are read [s]."""

Progress = Callable[[str], None]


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


def _fleet(config: SoakConfig, url: str, layout: DragLayout, lands: LandCheck
           ) -> Fleet | ChildFleet:
    """The run's simulated clients, in a process of their own unless configured not to."""
    make = ChildFleet if config.clients_process else Fleet
    return make(url, layout, config.clients, config.draggers, config.reloaders, config.seed,
                lands)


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
                  control=config.control, pin_cpus=True)  # as serve does
    fleet: Fleet | ChildFleet | None = None
    fresh: WireClient | None = None
    t_start = time.monotonic()
    load_start = os.getloadavg()[0]
    app.start()
    report.server_priority = app.priority
    report.cpu_split = app.cpu_split.text() if app.cpu_split is not None else ""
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
        lands = LandCheck(app)
        fleet = _fleet(config, app.url, layout, lands)
        report.clients_pids = fleet.pids if isinstance(fleet, ChildFleet) else (os.getpid(),)
        fleet.connect_first()

        # t, step, wake, trace, (steal, total) ticks
        window_stats: list[tuple[float, float, float, str, tuple[int, int]]] = []
        around_us: list[float] = []  # the loop's work a cycle besides the step, per window

        def sample() -> tuple[float, int]:
            stats = loop.snapshot.stats
            now = time.monotonic() - t_start
            window_stats.append((now, stats.step_ms_max, stats.wake_late_ms_max,
                                 stats.slowest_step, cpu_steal()))
            around_us.append((stats.cycle_ms_mean - stats.step_ms_mean) * 1e3)
            report.memory_trace.append((round(now, 3), rss_kb(os.getpid()),
                                        rss_kb(report.control_pid),
                                        sum(rss_kb(p) for p in report.clients_pids)))
            queued = app.buffers.queued() if app.buffers is not None else (-1, -1, -1)
            heap = heap_kb() or {}
            report.server_trace.append((round(now, 3), *queued, heap.get("arenas", -1),
                                        heap.get("free", -1), heap.get("mapped", -1)))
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
                    rates = rates_of(samples[-61:])
                    say(f"  {time.monotonic() - t_start:6.0f} s: {inv.cycles:,} cycles, "
                        f"{np.mean(rates) if rates else math.nan:.1f} Hz last minute, "
                        f"max RCM {inv.max_rcm_error_m * 1e3:.4f} mm, "
                        f"violations {inv.violations}, server "
                        f"{rss_kb(os.getpid()) / 1024:.0f} MB")

        # Phase 1: one idle client (the reference rate).
        baseline_s = min(BASELINE_MAX_S, BASELINE_FRACTION * config.duration_s)

        def cpu_mark() -> tuple[float, float, float, float]:
            return (time.monotonic(), cpu_s(report.control_pid), cpu_s(os.getpid()),
                    sum(cpu_s(p) for p in report.clients_pids))

        def cpu_use(start: tuple[float, float, float, float], samples: list[tuple[float, int]]
                    ) -> tuple[float, float, float]:
            """(control CPU per cycle [ms], server and clients' CPU per wall second)
            since ``start``."""
            now = cpu_mark()
            cycles = samples[-1][1] - samples[0][1] if len(samples) > 1 else 0
            per_cycle = (now[1] - start[1]) * 1e3 / cycles if cycles > 0 else math.nan
            wall = max(now[0] - start[0], 1e-9)
            return per_cycle, (now[2] - start[2]) / wall, (now[3] - start[3]) / wall

        base: list[tuple[float, int]] = []
        where = "in their own processes" if config.clients_process else "in the server's process"
        say(f"phase 1: one idle client for {baseline_s:.0f} s (the clients run {where})")
        cpu_idle = cpu_mark()
        run_phase(time.monotonic() + baseline_s, base)
        idle_use = cpu_use(cpu_idle, base)
        base_rates = rates_of(base)
        report.baseline_hz = float(np.mean(base_rates)) if base_rates else math.nan

        # Phase 2: every client connected, the draggers dragging, the reloaders reloading.
        fleet.load()
        rss_start_server = rss_kb(os.getpid())
        report.loaded_from_s = time.monotonic() - t_start
        report.rss_server_kb = (rss_start_server, 0)
        report.rss_control_kb = (rss_kb(report.control_pid), 0)
        loaded: list[tuple[float, int]] = []
        first_loaded = len(window_stats)
        loaded_s = config.duration_s - baseline_s
        say(f"phase 2: {config.clients} client(s), {config.draggers} dragging, "
            f"{config.reloaders} reloading, for {loaded_s:.0f} s")
        cpu_loaded = cpu_mark()
        run_phase(time.monotonic() + loaded_s, loaded)
        report.loaded_until_s = time.monotonic() - t_start
        loaded_use = cpu_use(cpu_loaded, loaded)
        report.control_cpu_ms_per_cycle = (idle_use[0], loaded_use[0])
        report.loop_around_us = (_median(around_us[1:first_loaded]),
                                 _median(around_us[first_loaded + 1:]))
        report.server_cpu_cores = (idle_use[1], loaded_use[1])
        report.clients_cpu_cores = (idle_use[2], loaded_use[2])
        rates = rates_of(loaded)
        if rates:
            report.rate_mean_hz = float(np.mean(rates))
            report.rate_min_hz = float(np.min(rates))
            report.rate_max_hz = float(np.max(rates))
        report.windows = len(rates)
        fill_slowest(report, rates, window_stats[first_loaded:])

        # Wind down: stop dragging, let the counters catch up, check the app still serves.
        users = fleet.stop()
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
            fresh = connect(app.url, layout.arms)
            time.sleep(0.2)
        except (OSError, RuntimeError) as exc:
            report.problems.append(f"a new client cannot connect: {exc}")
        report.drags = dict(users.drags)
        report.updates_sent = users.updates_sent
        report.reloads = users.reloads
        report.problems += users.errors
        report.free_drags, report.free_drags_landed = lands.started, lands.landed
        report.free_drags_contested = lands.contested
        report.land_latency_max_s = lands.latency_max_s if lands.landed else math.nan
        if lands.missed:
            report.problems.append(f"{lands.started - lands.landed} drag(s) of a free tool did "
                                   f"not land; first: {lands.missed[0]}")
        first_non_finite = users.first_non_finite
        report.client_non_finite = users.non_finite
        report.client_disconnects = users.disconnects
        if fresh is not None:
            report.client_non_finite += len(fresh.non_finite)
            report.client_disconnects += int(fresh.closed)
            first_non_finite = first_non_finite or (
                str(fresh.non_finite[0]) if fresh.non_finite else "")
        if report.client_non_finite:
            report.problems.append(f"clients received {report.client_non_finite} non-finite "
                                   f"value(s), first in {first_non_finite}")
        if report.client_disconnects:
            report.problems.append(f"{report.client_disconnects} client(s) were disconnected")
        assert app.publisher is not None
        report.publisher_errors = app.publisher.errors
        pub = app.publisher.stats()
        report.publisher = {"rate_hz": pub.rate_hz, "frame_ms": pub.frame_ms,
                            "atomic_share": app.publisher.atomic_share(),
                            "rests": float(app.publisher.rests)}
        if report.publisher_errors:
            report.problems.append(f"the scene publisher failed {report.publisher_errors} time(s)")
        if report.invariants.cycles == 0:
            report.problems.append("the control loop ran no cycle")
        if (report.loaded_until_s - report.loaded_from_s >= MEMORY_JUDGED_S
                and not report.memory_flat):
            report.problems.append(
                f"the server's memory grew {report.memory_growth_kb / 1024:.1f} MB after the "
                f"warm-up (tolerance {report.memory_tolerance_kb / 1024:.1f} MB)")
    finally:
        if fleet is not None:
            fleet.close()
        if fresh is not None:
            fresh.close()
        app.stop()
        report.wall_s = time.monotonic() - t_start
        report.load_average = (load_start, os.getloadavg()[0])
    return report


def _median(values: list[float]) -> float:
    """The median of the finite ``values`` (NaN if none)."""
    finite = [v for v in values if math.isfinite(v)]
    return float(np.median(finite)) if finite else math.nan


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


__all__ = [
    "DEFAULT_CLIENTS",
    "DEFAULT_DRAGGERS",
    "DEFAULT_SCENARIO",
    "DRAG_DURATION_S",
    "DRAG_RATE_HZ",
    "HIGH_STEAL",
    "LAND_TOL_M",
    "LAND_WITHIN_S",
    "PAUSE_S",
    "SLOW_WINDOW_FRACTION",
    "DragLayout",
    "SoakConfig",
    "SoakReport",
    "cpu_s",
    "cpu_steal",
    "drag_goal",
    "drag_pose",
    "drag_timing",
    "main",
    "rss_kb",
    "run_soak",
]
