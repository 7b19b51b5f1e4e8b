"""The server's threads at a raised priority: threads started inside inherit it, what
is started inside ``ordinary()`` does not, and the caller gets its own back."""

from __future__ import annotations

import os
import threading

from app.web.priority import SERVER_NICENESS, raised_priority


def niceness() -> int:
    return os.getpriority(os.PRIO_PROCESS, threading.get_native_id())


def started_thread_niceness() -> int:
    seen: list[int] = []
    t = threading.Thread(target=lambda: seen.append(niceness()))
    t.start()
    t.join(10.0)
    return seen[0]


def test_threads_started_inside_inherit_it_and_the_caller_gets_its_own_back() -> None:
    before = niceness()
    with raised_priority() as raised:
        permitted = "not permitted" not in raised.state
        inside = started_thread_niceness()
        with raised.ordinary():
            ordinary = started_thread_niceness()
        again = started_thread_niceness()
    assert niceness() == before
    assert ordinary == before
    if permitted and before > SERVER_NICENESS:
        assert raised.state == f"nice {SERVER_NICENESS}"
        assert inside == again == SERVER_NICENESS
    else:  # no CAP_SYS_NICE (or already higher): nothing changes
        assert inside == again == before
