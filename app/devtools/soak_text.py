"""The soak report's human-readable summary (:meth:`app.devtools.soak_report.SoakReport.lines`)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from app.devtools.soak_config import HIGH_STEAL, SLOW_WINDOW_FRACTION
from app.runtime.invariants import RCM_LIMIT_M

if TYPE_CHECKING:
    from app.devtools.soak_report import SoakReport


def report_lines(r: SoakReport) -> list[str]:
    """The human-readable summary."""
    c = r.config
    inv = r.invariants
    where = "in its own process" if c.control == "process" else "in a thread"
    out = [f"soak: {c.duration_s / 60.0:.2f} min ({r.wall_s:.0f} s wall), "
           f"{c.scenario.name}, {c.clients} client(s), {c.draggers} dragging, seed {c.seed}, "
           f"control loop {where}"
           + (f" at {r.control_priority}" if r.control_priority else "")
           + (f", server threads at {r.server_priority}" if r.server_priority else "")
           + (f"; {r.cpu_split}" if r.cpu_split else "")]
    if inv is not None:
        out.append(f"cycles {inv.cycles:,}; rate over 1 s windows: mean "
                   f"{r.rate_mean_hz:.1f} Hz, min {r.rate_min_hz:.1f} Hz, max "
                   f"{r.rate_max_hz:.1f} Hz of {r.target_hz:.0f} Hz "
                   f"({r.windows} windows, {r.slow_windows} below "
                   f"{SLOW_WINDOW_FRACTION * r.target_hz:.0f} Hz); one idle client "
                   f"{r.baseline_hz:.1f} Hz, loaded/idle {r.rate_ratio:.3f}")
        if r.slowest_windows:
            w = r.slowest_windows[0]
            out.append(f"slowest window at {w['t_s']:.0f} s: {w['rate_hz']:.1f} Hz, max step "
                       f"{w['step_ms_max']:.3f} ms, max wake-up lateness "
                       f"{w['wake_late_ms_max']:.3f} ms; max step overall "
                       f"{r.step_ms_max:.3f} ms")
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
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(r.drags.items()))
    out.append(f"drags {sum(r.drags.values()):,} ({kinds}); updates sent "
               f"{r.updates_sent:,}; client non-finite {r.client_non_finite}, "
               f"disconnects {r.client_disconnects}; publisher errors "
               f"{r.publisher_errors}")
    high = r.high_steal_windows
    out.append(f"host steal: {100 * r.steal_mean:.1f} % of the CPU time; "
               f"{len(high)} window(s) at >= {100 * HIGH_STEAL:.0f} % steal (reported apart); "
               f"slowest window below that {r.min_low_steal_hz:.1f} Hz")
    out.append(f"drags of a free tool {r.free_drags:,}, landed "
               f"{r.free_drags_landed:,} ({r.free_drags_contested:,} more contested: "
               f"another user's drag took the tool first); reloads {r.reloads:,} by "
               f"{c.reloaders} reloading client(s)")
    s0, s1 = r.rss_server_kb
    c0, c1 = r.rss_control_kb
    alone = "alone, the clients in their own processes" if c.clients_process else (
        "with the simulated clients in it")
    out.append(f"memory (VmRSS): server ({alone}) {s0 / 1024:.1f} MB with every client "
               f"connected, {r.rss_server_warm_kb / 1024:.1f} MB after "
               f"{r.warmup_s:.0f} s of warm-up, {s1 / 1024:.1f} MB at the end: "
               + ("flat" if r.memory_flat else "NOT flat")
               + f" ({r.memory_growth_kb / 1024:+.1f} MB after the warm-up, tolerance "
               f"{r.memory_tolerance_kb / 1024:.1f} MB; "
               f"{r.memory_slope_kb_min / 1024:+.2f} MB/min); control process "
               f"{c0 / 1024:.1f} -> {c1 / 1024:.1f} MB; machine load "
               f"{r.load_average[0]:.2f} -> {r.load_average[1]:.2f} (1 min)")
    (ci, cl), (si, sl) = r.control_cpu_ms_per_cycle, r.server_cpu_cores
    out.append(f"CPU: control process {ci:.3f} ms a cycle with one idle client, {cl:.3f} "
               f"loaded; server process {si:.2f} / {sl:.2f} of a core"
               + (f", clients' processes {r.clients_cpu_cores[0]:.2f} / "
                  f"{r.clients_cpu_cores[1]:.2f}" if c.clients_process else ""))
    ai, al = r.loop_around_us
    out.append(f"the loop besides the controller step (inputs, checks, statistics, "
               f"snapshots, plots): {ai:.0f} us a cycle with one idle client, {al:.0f} "
               f"loaded (wall, median of the 1 s windows)")
    if r.server_trace:
        peak = r.server_peaks()
        pub = r.publisher
        out.append(
            f"server after the warm-up, at most: {peak['broadcast_messages']} messages "
            f"in viser's broadcast buffer, {peak['page_messages']} in the pages' own "
            f"({peak['fullest_page_messages']} in the fullest); C heap "
            + ("unread" if peak["heap_arenas_kb"] < 0 else
               f"{peak['heap_arenas_kb'] / 1024:.1f} MB of arenas, "
               f"{peak['heap_free_kb'] / 1024:.1f} MB free in them, "
               f"{peak['heap_mapped_kb'] / 1024:.1f} MB mapped blocks")
            + (f"; publisher {pub.get('rate_hz', math.nan):.1f} Hz, "
               f"{pub.get('frame_ms', math.nan):.1f} ms a frame, "
               f"{100 * pub.get('atomic_share', math.nan):.0f} % of the time in "
               f"atomic(), rested after {pub.get('rests', 0):.0f} frame(s)" if pub else ""))
    out.append(r.verdict_line())
    for p in r.problems:
        out.append(f"problem: {p}")
    out.append("result: PASS, all invariants held" if r.ok else "result: FAIL")
    return out
