"""Joining helper threads whose start a stop signal may have cut short."""

from __future__ import annotations

import threading
import time

from app.runtime.threads import join_thread


def test_a_thread_never_started_has_nothing_to_wait_for() -> None:
    t = threading.Thread(target=lambda: None)
    t0 = time.monotonic()
    assert join_thread(t, 5.0) and join_thread(None, 5.0)
    assert time.monotonic() - t0 < 1.0


def test_a_thread_that_ends_is_joined_and_one_that_does_not_is_reported() -> None:
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    assert not join_thread(t, 0.05)  # still running after the timeout
    stop.set()
    assert join_thread(t, 5.0) and not t.is_alive()


def test_a_start_cut_short_is_waited_for_once_the_thread_runs() -> None:
    """The state a stop signal raised inside ``Thread.start`` leaves: the system thread
    exists, but ``start`` did not see it run, so ``join`` refuses it.  Made here by
    hiding the thread's started flag (CPython's ``_started``) until 50 ms later."""
    stop = threading.Event()
    t = threading.Thread(target=stop.wait, daemon=True)
    t.start()
    started = t._started  # type: ignore[attr-defined]
    started.clear()
    try:
        threading.Timer(0.05, started.set).start()
        stop.set()
        t0 = time.monotonic()
        assert join_thread(t, 5.0)
        assert 0.04 <= time.monotonic() - t0 < 2.0  # it waited for the flag, then joined
        assert not t.is_alive()
    finally:
        started.set()
