"""The soak's measurements of processes and of the machine: resident memory and CPU
time from ``/proc``, the host's steal share, cycle rates between samples, and the
slowest rate windows of a run."""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

import numpy as np

from app.devtools.soak_report import SoakReport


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


def steal_share(a: tuple[int, int], b: tuple[int, int]) -> float:
    total = b[1] - a[1]
    return (b[0] - a[0]) / total if total > 0 else math.nan


def rates_of(samples: Sequence[tuple[float, int]]) -> list[float]:
    """Cycle rates [Hz] between consecutive (clock [s], cycles) samples."""
    out = []
    for (t0, n0), (t1, n1) in zip(samples, samples[1:], strict=False):
        if t1 > t0:
            out.append((n1 - n0) / (t1 - t0))
    return out


def fill_slowest(report: SoakReport, rates: list[float],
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
         round(steal_share(start[4], end[4]), 4))
        for start, end, rate in zip(starts, ends, rates, strict=False)]
    if len(window_stats) > 1:
        report.steal_mean = steal_share(window_stats[0][4], window_stats[-1][4])
    order = np.argsort(rates[:len(ends)])[:keep]
    report.slowest_windows = [
        {"t_s": ends[k][0], "rate_hz": float(rates[k]), "step_ms_max": ends[k][1],
         "wake_late_ms_max": ends[k][2], "slowest_step": ends[k][3]} for k in order]
