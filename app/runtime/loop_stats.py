"""The live loop's statistics: per-cycle rings over the last ~1 s of cycles, the
slowest step traced, and the :class:`~app.runtime.snapshot.LoopStats` built from them."""

from __future__ import annotations

import time
from typing import Any

from app.control.controller import StepResult
from app.hqp.gc_clock import COLLECTOR
from app.runtime.invariants import InvariantSummary
from app.runtime.pacing import Pacer, RateMeter
from app.runtime.snapshot import LoopStats

NO_SLOW_STEP: tuple[float, float, int, Any, float] = (0.0, 0.0, -1, None, 0.0)
"""No traced step yet: ``(wall_s, cpu_s, cycle, StepResult, gc_s)``."""
GC_TOLD_S = 1e-4
"""A traced step tells the garbage collector's pauses in it from this much on [s]
(a young generation's collection takes microseconds)."""


class CycleRings:
    """Step, work and wake-up times of the last ``capacity`` cycles, the largest step
    and QP time since the last plot row, and the slowest step of this and the previous
    ring turn (traced: wall against CPU time, phases, solves).

    Args:
        capacity: cycles kept (about 1 s of them).
    """

    def __init__(self, capacity: int) -> None:
        self.step = [0.0] * capacity
        self.work = [0.0] * capacity
        self.wake = [0.0] * capacity
        self.overrun = [0.0] * capacity
        self.block_step_max = 0.0
        self.block_qp_max = 0.0
        self.slow_now = self.slow_prev = NO_SLOW_STEP

    def observe(self, index: int, step_s: float, thread_t0: float, gc_t0: float,
                res: StepResult) -> None:
        """Cycle ``index`` stepped in ``step_s`` [s] from the thread CPU clock ``thread_t0``
        and the collector's clock ``gc_t0`` (:data:`app.hqp.gc_clock.COLLECTOR`) [s]."""
        if step_s > self.slow_now[0]:
            self.slow_now = (step_s, time.thread_time() - thread_t0, index, res,
                             COLLECTOR.total_s - gc_t0)
        k = index % len(self.step)
        self.step[k] = step_s
        if k == len(self.step) - 1:
            self.slow_prev, self.slow_now = self.slow_now, NO_SLOW_STEP

    def block(self, step_s: float, res: StepResult) -> None:
        """Keep the largest step and QP time until the next plot row."""
        self.block_step_max = max(self.block_step_max, step_s)
        qp_s = res.phases_us.get("qp", 0.0) * 1e-6
        self.block_qp_max = max(self.block_qp_max, qp_s)

    def take_block(self) -> tuple[float, float]:
        """The largest step and QP time [s] since the last call, and start again."""
        out = (self.block_step_max, self.block_qp_max)
        self.block_step_max = 0.0
        self.block_qp_max = 0.0
        return out

    def stats(self, cycles_run: int, dt: float, meter: RateMeter, pacer: Pacer,
              failed: int, invariants: InvariantSummary, priority: str) -> LoopStats:
        """The statistics over the filled part of the rings (``cycles_run`` cycles of
        the running scene)."""
        n = min(cycles_run, len(self.step))

        def filled(ring: list[float]) -> list[float]:
            return ring[:n] if n < len(ring) else ring

        steps, works = filled(self.step), filled(self.work)
        wakes, overs = filled(self.wake), filled(self.overrun)
        achieved = meter.rate_hz()
        c = pacer.counters()
        return LoopStats(
            target_hz=1.0 / dt,
            achieved_hz=achieved,
            cycles=c.cycles,
            overruns=c.overruns,
            dropped=c.dropped,
            step_ms_mean=1e3 * sum(steps) / max(len(steps), 1),
            step_ms_max=1e3 * max(steps, default=0.0),
            cycle_ms_mean=1e3 * sum(works) / max(len(works), 1),
            overrun_pct_window=100.0 * sum(overs) / max(len(overs), 1),
            wake_late_ms_max=1e3 * max(wakes, default=0.0),
            realtime_factor=achieved * dt,
            failed_solves=failed,
            invariants=invariants,
            slowest_step=describe_step(max(self.slow_now, self.slow_prev,
                                           key=lambda s: s[0])),
            priority=priority,
        )


def describe_step(slow: tuple[float, float, int, Any, float]) -> str:
    """One line on a traced step ``(wall_s, cpu_s, cycle, StepResult, gc_s)`` (see
    :attr:`~app.runtime.snapshot.LoopStats.slowest_step`; ``gc_s``: the garbage
    collector's pauses in it [s], told from :data:`GC_TOLD_S` on)."""
    wall_s, cpu_s, cycle, res, gc_s = slow
    if res is None:
        return ""
    phases = ", ".join(f"{k} {v / 1e3:.3f}" for k, v in res.phases_us.items())
    solves = "; ".join(f"{lv.name} {lv.status} {lv.iterations} it {lv.solve_time_us / 1e3:.3f} ms"
                       for lv in res.levels if lv.qp and not lv.skipped)
    collector = (f" ({gc_s * 1e3:.3f} ms of it the garbage collector's)"
                 if gc_s >= GC_TOLD_S else "")
    return (f"cycle {cycle}: {wall_s * 1e3:.3f} ms wall{collector}, {cpu_s * 1e3:.3f} ms CPU; "
            f"phases [ms] "
            f"{phases}; QP solves: {solves or 'none'}" + ("" if res.ok else f"; {res.message}"))
