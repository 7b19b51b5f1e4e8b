"""The garbage collector's pauses per thread, so that a cycle's time budget leaves them
out (:class:`app.hqp.solver.HierarchicalQP`)."""

from __future__ import annotations

import gc
import threading
import time


class CollectorClock(threading.local):
    """Wall time the garbage collector has spent in this thread [s] (summed over
    collections; :func:`_on_collection` keeps it).  The cycle's time budget leaves it
    out: a full collection of a large heap (a test process near the end of the suite)
    took over 100 ms inside one cycle whose computation took 0.8 ms, and failed it."""

    total_s = 0.0
    started_s = 0.0


COLLECTOR = CollectorClock()


def _on_collection(phase: str, info: dict) -> None:
    """``gc.callbacks`` hook: a collection runs in the thread that triggered it."""
    if phase == "start":
        COLLECTOR.started_s = time.perf_counter()
    else:
        COLLECTOR.total_s += time.perf_counter() - COLLECTOR.started_s


if _on_collection not in gc.callbacks:
    gc.callbacks.append(_on_collection)
