"""viser's outgoing message buffers, woken safely from any thread.

viser queues a message for the pages on whichever thread sets a handle's property:
the scene publisher's, viser's own worker threads (where it runs the GUI, scene and
connect callbacks), the per-page threads of :mod:`app.web.view` and
:mod:`app.web.pip`.  Its buffer's ``push`` (``viser/infra/_async_message_buffer.py``,
``AsyncMessageBuffer.push``) then calls ``self.message_event.set()`` on that thread,
besides scheduling the same call on the event loop with ``call_soon_threadsafe``.
That event is an :class:`asyncio.Event`, which is not thread-safe: its ``set`` walks
the deque of waiters (one per connection's sender, waiting on the event loop's
thread) while the loop adds and removes them, and resolves their futures off the
loop.  With 30 pages the soak saw it fail in the publisher (``RuntimeError: deque
mutated during iteration`` from ``asyncio.locks.Event.set``), the frame lost; with
the loop in debug mode every such call is refused (``Non-thread-safe operation
invoked on an event loop other than the current one``).

:func:`guard_buffers` gives the broadcast buffer and every connection's buffer a
:class:`LoopEvent`: on the loop's own thread it is the plain event; from any other
thread ``set`` only asks the loop to set it (once until the loop has done so), which
is what viser's own ``call_soon_threadsafe`` next to it already does.  Nothing is
lost: a message is in the buffer before its ``set`` is called, and the senders read
the buffer after the event wakes them.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading

import viser
from viser.infra import WebsockClientConnection
from viser.infra._async_message_buffer import AsyncMessageBuffer


class LoopEvent(asyncio.Event):
    """An :class:`asyncio.Event` of ``loop`` whose :meth:`set` may be called from any
    thread (see the module docstring).

    Args:
        loop: the event loop that waits on it.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        super().__init__()
        self._home = loop
        self._pending = False
        self.deferred = 0
        """Sets asked from another thread and handed to the loop."""

    def set(self) -> None:
        try:
            on_loop = asyncio.get_running_loop() is self._home
        except RuntimeError:
            on_loop = False
        if on_loop:
            super().set()
            return
        if self._pending:
            return  # the loop has yet to run the set asked for: it will see this message
        self._pending = True
        self.deferred += 1
        try:
            self._home.call_soon_threadsafe(self._set_on_loop)
        except RuntimeError:
            self._pending = False  # the loop is closed: nobody waits any more

    def _set_on_loop(self) -> None:
        self._pending = False
        super().set()


def guard_buffer(buffer: AsyncMessageBuffer) -> LoopEvent:
    """Give ``buffer`` a :class:`LoopEvent` (once); a sender already waiting on the old
    event is woken so that it waits on the new one next."""
    current = buffer.message_event
    if isinstance(current, LoopEvent):
        return current
    loop = buffer.event_loop
    event = LoopEvent(loop)
    was_set = current.is_set()
    buffer.message_event = event
    if was_set:
        event.set()
    with contextlib.suppress(RuntimeError):  # a closed loop has no sender left
        loop.call_soon_threadsafe(current.set)
    return event


class BufferGuard:
    """Guards the buffers of one server: the broadcast buffer now, each connection's
    when it opens (before its sender starts)."""

    def __init__(self, server: viser.ViserServer) -> None:
        websock = self._websock = server._websock_server
        self._lock = threading.Lock()
        self.connections = 0
        """Connections whose buffer was guarded."""
        self.broadcast = guard_buffer(websock._broadcast_buffer)
        websock.on_client_connect(self._on_connect)

    def queued(self) -> tuple[int, int, int]:
        """Messages in viser's buffers now: the broadcast buffer's (the shared scene,
        newest message of each node and property, kept for the pages that connect
        later), all pages' own buffers together, and the fullest page's."""
        websock = self._websock
        pages = [len(state.message_buffer.message_from_id)
                 for state in list(websock._client_state_from_id.values())]
        return (len(websock._broadcast_buffer.message_from_id), sum(pages),
                max(pages, default=0))

    def _on_connect(self, conn: WebsockClientConnection) -> None:
        guard_buffer(conn._state.message_buffer)
        with self._lock:
            self.connections += 1


def guard_buffers(server: viser.ViserServer) -> BufferGuard:
    """Make every message buffer of ``server`` safe to push to from any thread."""
    return BufferGuard(server)


def page_may_have_left(client: viser.ClientHandle) -> contextlib.AbstractContextManager[None]:
    """Around writes to one page from a thread other than viser's: the page may leave
    between the check that it is still there and the write (a reload, a closed tab).
    viser drops such a write, which is right, and warns once per connection
    ("Queued a ... on a closed connection"), which here is no fault: the 5-minute
    soak with 10 pages reloading printed it on the server's terminal.  Writes inside
    this context are viser's "sanctioned dead writes" (no warning); a viser without
    that context warns as before."""
    buffer = client._websock_connection.get_message_buffer()
    sanctioned = getattr(buffer, "sanctioned_dead_writes", None)
    return sanctioned() if sanctioned is not None else contextlib.nullcontext()
