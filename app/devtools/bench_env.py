"""What :mod:`app.devtools.bench` reads of the process and the machine it runs on (the
resident memory, the packages' versions, the CPU and its load), the C-level
``stdout`` it silences while it measures (OSQP prints on it even when not verbose)
and the heap it freezes while it times, as the live loop does (:func:`frozen_heap`)."""

from __future__ import annotations

import contextlib
import ctypes
import gc
import importlib.metadata
import os
import platform
import sys
from collections.abc import Iterator
from typing import Any

from app.runtime.pacing import freeze_heap


def rss_mb() -> float:
    """Resident set size of this process [MB] (``VmRSS``; NaN where unavailable)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """Time with the heap frozen, as the live loop runs once its scene is built
    (:func:`app.runtime.pacing.freeze_heap`): a full collection of the objects alive
    at the start does not land inside a timed cycle.  The collector stays enabled for
    what the cycles allocate.  On the way out the caller's heap is as it was (frozen
    or not), so a test process goes on collecting its garbage."""
    frozen_before = gc.get_freeze_count() > 0
    freeze_heap()
    try:
        yield
    finally:
        gc.unfreeze()
        if frozen_before:
            gc.freeze()


@contextlib.contextmanager
def _c_stdout_silenced() -> Iterator[None]:
    """Send file descriptor 1 to ``/dev/null`` (C-level prints of OSQP), then restore it."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        yield  # no real stdout (e.g. captured by pytest): nothing to protect
        return
    sys.stdout.flush()
    libc = _libc()
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        if libc is not None:
            libc.fflush(None)
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


def _libc() -> Any:
    try:
        return ctypes.CDLL(None)
    except OSError:
        return None


def _versions() -> dict[str, str | None]:
    """Versions of Python and of the numerical packages (None: not installed)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for key, dist in (("numpy", "numpy"), ("pinocchio", "pin"), ("proxsuite", "proxsuite"),
                      ("coal", "coal"), ("casadi", "casadi"), ("viser", "viser"),
                      ("daqp", "daqp")):
        try:
            out[key] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[key] = None
    if out["pinocchio"] is None:
        try:
            import pinocchio

            out["pinocchio"] = str(pinocchio.__version__)
        except ImportError:
            pass
    return out


def _machine() -> dict[str, Any]:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = []
    return {"cpu": cpu, "logical_cpus": os.cpu_count(), "load_average": load,
            "platform": platform.platform()}
