"""Joining a helper thread whose start may have been cut short.

During start-up a stop signal raises :class:`app.web.stop_signals.StopRequested`
wherever the main thread is, also inside :meth:`threading.Thread.start` while it
waits for the new thread to run.  That thread then exists but its ``start`` never
returned, and :meth:`threading.Thread.join` refuses it ("cannot join thread before
it is started"): a server stopped at that moment printed that traceback on its way
out (a burst of SIGINT 0.5-6 s into start-up).
"""

from __future__ import annotations

import threading
import time

_POLL_S = 0.001


def join_thread(thread: threading.Thread | None, timeout_s: float) -> bool:
    """Wait up to ``timeout_s`` [s] for ``thread`` to end, whether or not its start
    completed; returns whether it has ended (or never ran).

    A thread that was never started (``None``, or its start interrupted before the
    system thread existed) has nothing to wait for.  One whose start was interrupted
    after that is waited for once it runs: it sees the stop its owner set and ends.
    """
    if thread is None:
        return True
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            thread.join(max(0.0, deadline - time.monotonic()))
            return not thread.is_alive()
        except RuntimeError:  # its start() did not complete
            if thread.ident is None or time.monotonic() >= deadline:
                return True  # no system thread (yet): nothing of it runs
            time.sleep(_POLL_S)
