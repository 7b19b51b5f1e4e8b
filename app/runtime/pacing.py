"""Fixed-rate pacing with deadline accounting, and a sliding-window rate meter.

:class:`Pacer` keeps an absolute schedule (``deadline_k = start + k * period``)
so wake-up jitter does not accumulate.  A cycle that ends past its deadline is
an *overrun*; the next cycle then starts at once and the schedule is kept while
the lag is at most ``max_lag_periods`` periods (default 1): with a larger bound
the loop runs back to back until it is on schedule again (a burst of at most
that many cycles), so a short hiccup of the machine (preemption on a shared
core, a garbage collection) costs no cycles.  A larger lag resets the schedule
to "now" and the skipped slots are counted as *dropped*.  The caller advances
simulated time by one period per cycle regardless.
"""

from __future__ import annotations

import gc
import os
import threading
import time
from collections.abc import Callable
from typing import NamedTuple

CONTROL_NICENESS = -10
"""Scheduling niceness asked for the control thread: on a shared core the control
loop should win over the web server, the publisher and anything else of ours."""


class PacerCounters(NamedTuple):
    """Deadline accounting since start.

    Attributes:
        cycles: completed cycles.
        overruns: cycles that ended after their deadline.
        dropped: schedule slots skipped after a lag of more than one period.
        wake_late_max_s: worst lateness of a wake-up from sleep [s].
    """

    cycles: int
    overruns: int
    dropped: int
    wake_late_max_s: float


def raise_thread_priority(niceness: int = CONTROL_NICENESS,
                          realtime_priority: int | None = None) -> str:
    """Give the calling thread a higher scheduling priority, where permitted.

    Linux schedules threads as tasks, so this changes the calling thread only
    (threads it starts later inherit it).  With ``realtime_priority`` (1-99) the
    thread asks for ``SCHED_FIFO`` at that priority first: it then runs as soon as it
    wakes, before every ordinary thread of its CPU.  Either needs root or
    ``CAP_SYS_NICE`` (a default Docker container has neither); without it the
    thread keeps its priority and the answer says so.

    Returns:
        what the thread runs at, for the loop's statistics ("SCHED_FIFO 10",
        "nice -10" or "nice 0 (raising it was not permitted)").
    """
    tid = threading.get_native_id()
    if realtime_priority is not None:
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(realtime_priority))
            return f"SCHED_FIFO {realtime_priority}"
        except (OSError, AttributeError):
            pass  # not permitted: an ordinary niceness below
    try:
        if os.getpriority(os.PRIO_PROCESS, tid) > niceness:
            os.setpriority(os.PRIO_PROCESS, tid, niceness)
    except (OSError, AttributeError):
        try:
            now = os.getpriority(os.PRIO_PROCESS, tid)
        except (OSError, AttributeError):
            return "default priority (unknown niceness)"
        return f"nice {now} (raising it was not permitted)"
    return f"nice {os.getpriority(os.PRIO_PROCESS, tid)}"


def freeze_heap() -> int:
    """Collect, then move every object alive into the garbage collector's permanent
    generation (:func:`gc.freeze`), so a full collection no longer scans them.

    The control process holds ~120 000 tracked objects once its scene is built
    (models, compiled kernels, the scene); a full collection of them took 76 ms,
    i.e. 76 missed cycles at 1 kHz whenever the collector chose to run one (a
    20-minute soak had single steps of 19 and 39 ms).  Frozen, it takes ~0 ms.
    Objects frozen earlier are unfrozen first, so the garbage of a scene replaced
    since is collected.  Returns the number of frozen objects.
    """
    gc.unfreeze()
    gc.collect()
    gc.freeze()
    return gc.get_freeze_count()


class Pacer:
    """Sleep until the next deadline of a fixed period.

    Args:
        period_s: cycle period [s].
        clock: monotonic clock [s] (``time.perf_counter``).
        sleep: sleep function [s] (``time.sleep``; it releases the GIL).
        spin_s: the last part of a wait [s] is spent yielding (``sleep(0)``, which
            releases the GIL) instead of sleeping, so the core does not go idle.
        sleep_chunk_s: longest single sleep [s] (``None``: the wait is one sleep); a
            longer wait is slept in pieces of at most this length.
        max_lag_periods: largest lag behind the schedule, in periods, that is
            caught up by running cycles back to back (>= 1).
        overrun_rest_fraction: after a cycle that overran its deadline, sleep this
            fraction of the time the cycle took (0: none, the next cycle starts at
            once).  A real-time thread needs it: running back to back it would keep
            every lower-priority thread of its CPU off it (the control process's
            bridge, which carries the inputs), and the kernel's real-time throttling
            stops it for 50 ms once it used 95 % of a second.
    """

    def __init__(self, period_s: float, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep, spin_s: float = 0.0,
                 max_lag_periods: float = 1.0, sleep_chunk_s: float | None = None,
                 overrun_rest_fraction: float = 0.0) -> None:
        if not period_s > 0.0:
            raise ValueError(f"period must be positive, got {period_s}")
        if not max_lag_periods >= 1.0:
            raise ValueError(f"max_lag_periods must be >= 1, got {max_lag_periods}")
        self.max_lag_periods = float(max_lag_periods)
        self.period_s = float(period_s)
        self.spin_s = max(0.0, float(spin_s))
        if sleep_chunk_s is not None and not sleep_chunk_s > 0.0:
            raise ValueError(f"sleep_chunk_s must be positive, got {sleep_chunk_s}")
        self.sleep_chunk_s = sleep_chunk_s
        if not 0.0 <= overrun_rest_fraction <= 1.0:
            raise ValueError(f"overrun_rest_fraction must be in [0, 1], "
                             f"got {overrun_rest_fraction}")
        self.overrun_rest_fraction = float(overrun_rest_fraction)
        self._clock = clock
        self._sleep = sleep
        self._slot_start = clock()
        self._resumed = self._slot_start
        """When the current cycle started (the last return of :meth:`wait`)."""
        self.cycles = 0
        self.overruns = 0
        self.rests = 0
        """Overruns followed by a rest (``overrun_rest_fraction``)."""
        self.dropped = 0
        self.wake_late_s = 0.0
        self.wake_late_max_s = 0.0

    def restart(self) -> None:
        """Start a fresh schedule now (after a pause or a long scene rebuild)."""
        self._slot_start = self._resumed = self._clock()

    def wait(self) -> None:
        """End the current cycle: sleep until its deadline, or account for the overrun."""
        self.cycles += 1
        deadline = self._slot_start + self.period_s
        now = self._clock()
        if now <= deadline:
            wake = deadline - self.spin_s
            chunk = self.sleep_chunk_s
            while now < wake:
                self._sleep(wake - now if chunk is None else min(wake - now, chunk))
                now = self._clock()
            while self._clock() < deadline:
                self._sleep(0.0)
            late = self._clock() - deadline
            self.wake_late_s = late
            if late > self.wake_late_max_s:
                self.wake_late_max_s = late
            self._slot_start = deadline
            self._resumed = deadline + late
            return
        self.overruns += 1
        if self.overrun_rest_fraction > 0.0:
            self._sleep(self.overrun_rest_fraction * (now - self._resumed))
            self.rests += 1
            now = self._clock()
        lag = now - deadline
        if lag > self.period_s * self.max_lag_periods:
            self.dropped += int(lag / self.period_s)
            self._slot_start = now
        else:
            self._slot_start = deadline
        self._resumed = now

    def counters(self) -> PacerCounters:
        """Counters since construction."""
        return PacerCounters(self.cycles, self.overruns, self.dropped, self.wake_late_max_s)


class RateMeter:
    """Achieved event rate over a sliding window of the last ``capacity`` ticks.

    ``tick`` is one list store (cheap enough for a 1 kHz loop); ``rate_hz``
    does the arithmetic when asked.
    """

    def __init__(self, capacity: int, clock: Callable[[], float] = time.perf_counter) -> None:
        if capacity < 2:
            raise ValueError("capacity must be at least 2")
        self._clock = clock
        self._times = [0.0] * capacity
        self._count = 0

    def reset(self) -> None:
        """Forget past ticks (after a pause)."""
        self._count = 0

    def tick(self) -> None:
        """Record one event now."""
        self._times[self._count % len(self._times)] = self._clock()
        self._count += 1

    def rate_hz(self) -> float:
        """Events per second over the window, 0 with fewer than two ticks [Hz]."""
        n = min(self._count, len(self._times))
        if n < 2:
            return 0.0
        cap = len(self._times)
        newest = self._times[(self._count - 1) % cap]
        oldest = self._times[(self._count - n) % cap]
        span = newest - oldest
        return (n - 1) / span if span > 0.0 else 0.0

    def window_s(self) -> float:
        """Time covered by the ticks in the window [s]."""
        n = min(self._count, len(self._times))
        if n < 2:
            return 0.0
        cap = len(self._times)
        return self._times[(self._count - 1) % cap] - self._times[(self._count - n) % cap]
