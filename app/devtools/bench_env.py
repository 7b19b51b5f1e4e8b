"""What :mod:`app.devtools.bench` reads of the process and the machine it runs on (the
resident memory, the packages' versions, the CPU and its load) and the C-level
``stdout`` it silences while it measures (OSQP prints on it even when not verbose)."""

from __future__ import annotations

import contextlib
import ctypes
import importlib.metadata
import os
import platform
import sys
from collections.abc import Iterator
from typing import Any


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
