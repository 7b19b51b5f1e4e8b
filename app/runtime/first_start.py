"""The first start of a fresh install: the numba kernels compiled in a child, with progress.

The controller's kernels are compiled once per version into numba's cache
(``$NUMBA_CACHE_DIR``, set in :mod:`app`).  On a fresh install that takes ~95 s of
CPU.  ``python -m app`` binds its port first and shows the progress in the page
while :class:`KernelCompile` runs ``python -m app compile`` in two child processes;
progress is the number of kernels in the cache (one index file each) out of the
package's kernels (:func:`kernel_count`).  ``python -m app compile`` compiles every
one of them (``tests/runtime/test_first_start.py`` checks it), so a kernel never compiles
in the middle of control.
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parents[1]
_KERNEL = re.compile(r"^@njit\(cache=True", re.MULTILINE)
BACKGROUND_NICE = 10
"""Niceness of the compile that goes on after the served scene is ready."""
PARENT_CHECK_S = 0.2
"""How often a compile child checks that the process that started it still lives [s]."""


def exit_with_parent(parent_pid: int) -> None:
    """End this process (exit code 1) within :data:`PARENT_CHECK_S` of the death of
    ``parent_pid``, the process that started it.

    The parent kills its compile children when it stops, but a stop signal can land
    while a child is being started (inside ``subprocess.Popen``, before the parent
    holds its handle), and a parent can be killed outright: a compile child must not
    outlive the app either way.  Checked from a daemon thread: this process's parent
    changes (it is re-parented) when ``parent_pid`` ends.
    """
    def watch() -> None:
        while os.getppid() == parent_pid:
            time.sleep(PARENT_CHECK_S)
        os._exit(1)

    threading.Thread(target=watch, name="hqp-compile-parent-watch", daemon=True).start()


def kernel_count(package: Path = _PACKAGE) -> int:
    """Cached numba kernels the package defines (``@njit(cache=True`` decorators)."""
    return sum(len(_KERNEL.findall(p.read_text(encoding="utf-8")))
               for p in package.rglob("*.py"))


def cache_dir() -> Path | None:
    """numba's cache folder of this version (``None``: numba's default, in-tree)."""
    value = os.environ.get("NUMBA_CACHE_DIR", "")
    return Path(value) if value else None


def compiled_count(directory: Path | None = None) -> int:
    """Kernels already in the cache (index files ``*.nbi``)."""
    folder = cache_dir() if directory is None else directory
    if folder is None or not folder.is_dir():
        return 0
    return sum(1 for _ in folder.rglob("*.nbi"))


def cache_is_cold(directory: Path | None = None) -> bool:
    """Whether the cache lacks some of the package's kernels."""
    return compiled_count(directory) < kernel_count()


READY_LINE = "compile: the first scenario is ready"
"""What ``python -m app compile --part scenes --first FILE`` prints once that file's
scene has been built (its kernels are cached)."""


@dataclass(frozen=True)
class Progress:
    """Where a compile stands.

    Attributes:
        done, total: kernels in the cache, kernels of the package.
        elapsed_s: since the compile started [s].
        left_s: estimated time left [s] (``None`` before the first kernel).
        ready: the served scene's kernels and the solver's are cached.
        failed: a compile process failed (:meth:`KernelCompile.error` says why).
    """

    done: int
    total: int
    elapsed_s: float
    left_s: float | None
    ready: bool
    failed: bool

    def text(self) -> str:
        """One line for a page or a terminal."""
        left = "" if self.left_s is None else f", about {max(self.left_s, 1.0):.0f} s left"
        return (f"First start of this version: compiling the controller's kernels, "
                f"{self.done} of {self.total} done ({self.elapsed_s:.0f} s{left}). "
                f"Later starts skip this.")


class KernelCompile:
    """``python -m app compile`` in two child processes side by side (the solver's
    kernels; the scene ``first`` with ``overrides``, then every built-in scene), polled
    for :class:`Progress`.  The first start waits until ``first``'s kernels are cached
    (:attr:`Progress.ready`); the other scenes' kernels go on compiling meanwhile, at a
    lower priority, and :meth:`kill` stops that when the app stops."""

    def __init__(self, first: Path, overrides: Sequence[str] = ()) -> None:
        self.total = kernel_count()
        self._start_done = compiled_count()
        self._t0 = time.monotonic()
        self._ready = threading.Event()
        # Open for the job's lifetime: both children write to it, kill() closes it.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115
        base = [sys.executable, "-m", "app", "compile", "--parent", str(os.getpid()), "--part"]
        sets = [a for o in overrides for a in ("--set", o)]
        self._solver = self._start([*base, "solver"], subprocess.DEVNULL)
        self._scenes = self._start([*base, "scenes", "--first", str(Path(first).resolve()),
                                    *sets], subprocess.PIPE)
        threading.Thread(target=self._watch, name="hqp-compile-watch", daemon=True).start()

    def _start(self, argv: list[str], stdout: int) -> subprocess.Popen[bytes]:
        return subprocess.Popen(argv, stdout=stdout, stderr=self._stderr,
                                cwd=str(_PACKAGE.parent), env=dict(os.environ))

    def _watch(self) -> None:
        assert self._scenes.stdout is not None
        for line in self._scenes.stdout:
            if line.decode(errors="replace").strip() == READY_LINE:
                self._ready.set()
                with contextlib.suppress(OSError):  # the rest is background work
                    os.setpriority(os.PRIO_PROCESS, self._scenes.pid, BACKGROUND_NICE)

    def poll(self) -> Progress:
        done = min(compiled_count(), self.total)
        elapsed = time.monotonic() - self._t0
        new = done - self._start_done
        left = elapsed * (self.total - done) / new if new > 0 else None
        codes = (self._solver.poll(), self._scenes.poll())
        failed = any(c not in (None, 0) for c in codes)
        ready = codes[0] == 0 and (self._ready.is_set() or codes[1] == 0)
        return Progress(done, self.total, elapsed, left, ready and not failed, failed)

    def error(self) -> str:
        """The children's last line on stderr (after one failed)."""
        self._stderr.seek(0)
        lines = [ln for ln in self._stderr.read().decode(errors="replace").splitlines()
                 if ln.strip()]
        return lines[-1] if lines else "a compile process failed"

    def kill(self) -> None:
        """Stop whatever still compiles (the cache keeps every finished kernel)."""
        for proc in (self._solver, self._scenes):
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if self._scenes.stdout is not None:
            self._scenes.stdout.close()
