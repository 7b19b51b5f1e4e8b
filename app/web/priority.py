"""The server's threads at a raised scheduling priority, below the control loop's.

viser's event loop thread takes every page's input (the gizmo drags) and sends every
page its messages: the scene's frames and, to a page that connects, the whole scene
(11 MB of link meshes for the two-arm scene, ~50 ms of compression alone).  On a
2-core machine whose cores are busy (the control loop nearly one of them, and
whatever else runs), that thread got 0.2-0.5 of a core in the many-clients soak
(30 pages, 10 of them reloading in a loop), its callbacks ran 0.3 s late at the
median and up to 5 s late at worst, and drags of a free tool landed more than 2 s
after their end.  Raising that one thread's priority did not help (most likely it
waits for the interpreter's lock, which the server's other threads, the publisher and
viser's workers, hold while the system scheduler runs something else); raising every
thread of the server did (docs/results.md, "Many clients").  So the server's threads
get :data:`SERVER_NICENESS`: :func:`raised_priority` lowers the niceness of the thread
that starts the app while it starts it (the threads it starts inherit it: viser's
event loop, which starts viser's workers, and the publisher), then gives that thread
its own back.  The control process, and the two threads that bridge to it, are
started at that thread's own niceness (:meth:`RaisedPriority.ordinary`): its control
thread raises itself (:data:`~app.runtime.pacing.CONTROL_NICENESS`, above the
server's), its other threads keep the ordinary one.  Where raising it is not permitted
(no root or ``CAP_SYS_NICE``), nothing changes.
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections.abc import Iterator

from app.runtime.pacing import raise_thread_priority

SERVER_NICENESS = -5
"""Niceness of the server's threads (the control loop's is -10, other work's 0)."""


def _niceness(tid: int) -> int | None:
    try:
        return os.getpriority(os.PRIO_PROCESS, tid)
    except (OSError, AttributeError):
        return None


def _set(tid: int, niceness: int) -> None:
    with contextlib.suppress(OSError, AttributeError):
        os.setpriority(os.PRIO_PROCESS, tid, niceness)


class RaisedPriority:
    """The calling thread at a raised priority for a while (see :func:`raised_priority`).

    Attributes:
        state: what it runs at (:func:`~app.runtime.pacing.raise_thread_priority`).
    """

    def __init__(self, niceness: int) -> None:
        self._tid = threading.get_native_id()
        self._before = _niceness(self._tid)
        self.state = raise_thread_priority(niceness)
        self._raised = _niceness(self._tid)

    @contextlib.contextmanager
    def ordinary(self) -> Iterator[None]:
        """The body (which starts what must not inherit the raised priority) at the
        calling thread's own niceness."""
        if self._before is None or self._raised is None or self._raised == self._before:
            yield
            return
        _set(self._tid, self._before)
        try:
            yield
        finally:
            _set(self._tid, self._raised)

    def restore(self) -> None:
        if self._before is not None:
            _set(self._tid, self._before)  # a higher niceness is always allowed


@contextlib.contextmanager
def raised_priority(niceness: int = SERVER_NICENESS) -> Iterator[RaisedPriority]:
    """Run the body (which starts the server's threads) at ``niceness``; the calling
    thread's own niceness is restored afterwards."""
    raised = RaisedPriority(niceness)
    try:
        yield raised
    finally:
        raised.restore()
