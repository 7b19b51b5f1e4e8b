"""SIGINT and SIGTERM for the live server: stopping always stops.

A Python signal handler runs in the main thread between two bytecodes, possibly
inside code that holds a lock, and it can be entered again by a second signal
while it runs.  A handler that takes a lock (``threading.Event.set`` does) can
then wait on a lock its own interrupted frame holds, forever: two Ctrl-C in a
row, or ``kill -TERM`` to a process group and then to the server, hung the
server with the port bound.  The handler here takes no lock: it counts the
signal, writes one byte to a non-blocking pipe (the wake-up) and, during start-up
only, raises :class:`StopRequested` so a start of several seconds is cut short
(not inside a callback that C code called, a garbage-collector callback or
llvmlite's while numba loads a cached kernel, where the interpreter or ctypes would
print the exception and drop it, nor inside a module's import, which it would leave
half done: start-up's :meth:`StopSignals.checkpoint` raises it then).
The main thread waits on the pipe with ``select``.

Shutdown is bounded: a watchdog thread, started before the handlers, ends the
process with :data:`FORCED_EXIT_CODE` if the clean stop has not finished within
:data:`STOP_DEADLINE_S` of the first signal (a raise inside a garbage-collector
callback, for one, is printed and dropped by the interpreter, and start-up then
goes on, which is why the handler does not raise there).
"""

from __future__ import annotations

import contextlib
import gc
import os
import select
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any

STOP_DEADLINE_S = 4.0
"""The clean stop's time from the stop request to the process's end [s]; past it the
watchdog ends the process (the port is freed by the kernel either way)."""
FORCED_EXIT_CODE = 3
"""Exit code when the watchdog had to end the process."""
SIGNALS = (signal.SIGINT, signal.SIGTERM)
WATCH_PERIOD_S = 0.05
"""How often the watchdog looks at the signal count [s]."""


class StopRequested(BaseException):
    """Raised by a stop signal that arrives during start-up.

    A ``BaseException`` (as ``KeyboardInterrupt``): an ``except Exception`` inside
    the start-up code does not swallow it.
    """


_LLVM_CALLBACKS = ("_raw_object_cache_notify", "_raw_object_cache_getbuffer")
"""llvmlite's ctypes callbacks, which LLVM calls while numba loads or stores a kernel
of its cache (``llvmlite/binding/executionengine.py``): ctypes prints an exception
raised in them and drops it."""
_LLVM_FILE = os.path.join("llvmlite", "binding", "executionengine.py")
_MAX_DEPTH = 400
"""How far up the interrupted stack :func:`_unsafe_to_raise` looks (frames)."""


_IMPORT_FILES = ("<frozen importlib._bootstrap>", "<frozen importlib._bootstrap_external>")
"""The import machinery's frames: an exception raised inside a module's import leaves
it half imported, and a library that catches it there (trimesh wraps a failed
optional import, then fails at its next use: "unsupported operand type(s) for |:
'ExceptionWrapper' and 'NoneType'") breaks the clean stop."""


def _unsafe_to_raise(frame: FrameType | None) -> bool:
    """Whether ``frame`` or one of its callers is a place a raise must not come from:
    a callback that C code called, whose exception would be printed and dropped (one
    of ``gc.callbacks``, llvmlite's object-cache callbacks :data:`_LLVM_CALLBACKS`),
    or a module's import (:data:`_IMPORT_FILES`).  No lock taken: a list read and
    attribute reads."""
    gc_codes = tuple(getattr(cb, "__code__", None) for cb in tuple(gc.callbacks))
    depth = 0
    while frame is not None and depth < _MAX_DEPTH:
        code = frame.f_code
        if code in gc_codes or code.co_filename in _IMPORT_FILES or (
                code.co_name in _LLVM_CALLBACKS and code.co_filename.endswith(_LLVM_FILE)):
            return True
        frame = frame.f_back
        depth += 1
    return False


class StopSignals:
    """Installs a lock-free handler for SIGINT and SIGTERM (main thread only).

    Use as a context manager.

    Args:
        restore: put the previous handlers back on exit (otherwise a handler that
            ignores the signals stays: for a process that ends right after).
        deadline_s: time from the first signal to the end of the clean stop [s];
            past it a watchdog thread ends the process.
    """

    def __init__(self, restore: bool = True, deadline_s: float = STOP_DEADLINE_S) -> None:
        self.restore = restore
        """Whether leaving the context puts the previous handlers back."""
        self.count = 0
        """Stop signals received so far."""
        self.last_signal: int | None = None
        self._raising = True
        self._read_fd, self._write_fd = os.pipe()
        os.set_blocking(self._read_fd, False)
        os.set_blocking(self._write_fd, False)
        self._previous: dict[int, Any] = {}
        self.deadline_s = deadline_s
        self._expiry: Callable[[], None] | None = None
        self._done = threading.Event()
        self._watchdog = threading.Thread(target=self._watch, name="hqp-stop-watchdog",
                                          daemon=True)

    # ------------------------------------------------------------ handler
    def _handler(self, signum: int, frame: FrameType | None) -> None:
        # No lock, no allocation beyond ints, safe to re-enter.
        self.count += 1
        self.last_signal = signum
        with contextlib.suppress(OSError):  # a full pipe: a wake-up is pending anyway
            os.write(self._write_fd, b"\0")
        if self._raising and not _unsafe_to_raise(frame):
            raise StopRequested(signum)

    def checkpoint(self) -> None:
        """During start-up, raise :class:`StopRequested` if a signal has come (one that
        landed where it could not raise: inside a callback from C, whose exceptions
        are printed and dropped, or inside an import; :func:`_unsafe_to_raise`)."""
        if self.count and self._raising:
            raise StopRequested(self.last_signal)

    def running(self) -> None:
        """Start-up is over: from now on a signal only sets the flag and wakes
        :meth:`wait` (nothing is raised)."""
        self._raising = False

    # -------------------------------------------------------------- waits
    @property
    def requested(self) -> bool:
        """Whether a stop signal has arrived."""
        return self.count > 0

    def wait(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` [s] for a stop signal; returns whether one came."""
        if self.count:
            return True
        with contextlib.suppress(InterruptedError):
            select.select([self._read_fd], [], [], max(0.0, timeout_s))
        with contextlib.suppress(OSError):
            while os.read(self._read_fd, 4096):
                pass
        return self.count > 0

    def on_expiry(self, callback: Callable[[], None] | None) -> None:
        """What the watchdog calls before it ends the process (e.g. kill a child)."""
        self._expiry = callback

    def _watch(self) -> None:
        """The watchdog thread: from the first signal on, the process has
        ``deadline_s`` to finish its clean stop, or it is ended."""
        first: float | None = None
        while not self._done.wait(WATCH_PERIOD_S):
            if not self.count:
                continue
            now = time.monotonic()
            if first is None:
                first = now
            elif now - first > self.deadline_s:
                os.write(2, f"stop did not finish within {self.deadline_s:.0f} s: forced "
                         f"exit\n".encode())
                if self._expiry is not None:
                    with contextlib.suppress(Exception):
                        self._expiry()
                os._exit(FORCED_EXIT_CODE)

    def finished(self) -> None:
        """The clean stop is done: the watchdog stands down."""
        self._done.set()

    # ---------------------------------------------------------- lifecycle
    def _after(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1  # after __exit__: the process is ending; nothing else to do

    def __enter__(self) -> StopSignals:
        self._watchdog.start()
        for sig in SIGNALS:
            self._previous[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: object) -> None:
        self._raising = False
        for sig, handler in self._previous.items():
            # ``restore``: the handlers from before; otherwise one that only counts, so
            # a late signal cannot cut the process's last lines short.
            signal.signal(sig, handler if self.restore else self._after)
        self.finished()
        for fd in (self._read_fd, self._write_fd):
            with contextlib.suppress(OSError):
                os.close(fd)
