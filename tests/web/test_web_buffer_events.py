"""Messages queued from any thread reach the pages (:mod:`app.web.buffer_events`), and
the publisher's per-page work runs outside viser's broadcast ``atomic()`` block.

viser's event loop runs in debug mode in these tests: there, asyncio refuses every
call that touches the loop from another thread, so a push that is not safe fails at
once instead of once in a while (``deque mutated during iteration`` under load).
Timeouts are bail-outs, never performance assertions.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

import numpy as np
import pytest
import viser

from app.devtools.wire_client import WireClient
from app.web import LiveApp
from app.web.buffer_events import LoopEvent, guard_buffers
from tests.support import connect_client, poll, running_app

BAIL_OUT_S = 30.0
THREADS = 4
PUSHES = 150
NAMES = ("/left/target", "/right/target", "/left/tool_tip", "/right/tool_tip")


@pytest.fixture
def plain_server() -> Iterator[viser.ViserServer]:
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        yield server
    finally:
        server.stop()


def _connected(server: viser.ViserServer) -> WireClient:
    """A client whose broadcast sender has replayed the scene and waits for more."""
    client = WireClient(f"http://127.0.0.1:{server.get_port()}").connect()
    event = server._websock_server._broadcast_buffer.message_event
    assert poll(lambda: bool(event._waiters) and not event.is_set(), BAIL_OUT_S)
    return client


def _debug_loop(server: viser.ViserServer) -> None:
    loop = server._websock_server._background_event_loop
    assert loop is not None
    loop.set_debug(True)


def test_an_unguarded_push_from_another_thread_touches_the_loop(
        plain_server: viser.ViserServer) -> None:
    # What the guard is for: viser's own push calls asyncio.Event.set() on the
    # calling thread, which resolves the waiting sender's future off the loop.  If
    # this ever passes without the guard, viser has fixed it and the guard can go.
    client = _connected(plain_server)
    try:
        _debug_loop(plain_server)
        with pytest.raises(RuntimeError, match="Non-thread-safe operation"):
            plain_server.scene.add_frame("/probe")
    finally:
        client.close()


def test_guarded_pushes_from_many_threads_all_arrive(plain_server: viser.ViserServer) -> None:
    guard = guard_buffers(plain_server)
    frames = [plain_server.scene.add_frame(f"/f{k}", show_axes=False) for k in range(THREADS)]
    client = _connected(plain_server)
    try:
        _debug_loop(plain_server)
        errors: list[BaseException] = []
        last: dict[str, np.ndarray] = {}

        def push(k: int) -> None:
            try:
                for i in range(1, PUSHES + 1):
                    p = np.array([k, i, 0.0]) * 1e-3
                    frames[k].position = p
                    last[frames[k].name] = p
            except BaseException as exc:  # noqa: BLE001 - reported below
                errors.append(exc)

        threads = [threading.Thread(target=push, args=(k,)) for k in range(THREADS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(BAIL_OUT_S)
        assert errors == []
        # Every node ends where its thread last put it, on the page too.
        assert client.wait_for(lambda c: all(
            name in c.positions and np.allclose(c.positions[name], p)
            for name, p in last.items()), BAIL_OUT_S), {n: client.positions.get(n) for n in last}
        assert isinstance(plain_server._websock_server._broadcast_buffer.message_event,
                          LoopEvent)
        assert guard.broadcast.deferred >= 1
        assert not client.closed
    finally:
        client.close()


def test_a_connection_guarded_when_it_opens(plain_server: viser.ViserServer) -> None:
    guard = guard_buffers(plain_server)
    assert guard_buffers(plain_server).broadcast is guard.broadcast  # once per buffer
    client = _connected(plain_server)
    try:
        assert poll(lambda: guard.connections == 1, BAIL_OUT_S)
        states = plain_server._websock_server._client_state_from_id.values()
        assert [isinstance(s.message_buffer.message_event, LoopEvent) for s in states] == [True]
        # A message to that page alone, pushed off the loop, arrives.
        _debug_loop(plain_server)
        assert poll(lambda: len(plain_server.get_clients()) == 1, BAIL_OUT_S)
        (page,) = plain_server.get_clients().values()
        page.scene.add_frame("/mine", position=(0.01, 0.02, 0.03))
        assert client.wait_for(lambda c: "/mine" in c.nodes, BAIL_OUT_S)
    finally:
        client.close()


@pytest.fixture(scope="module")
def app() -> Iterator[LiveApp]:
    with running_app() as live:
        yield live


def test_the_app_guards_every_buffer(app: LiveApp) -> None:
    assert app.server is not None and app.buffers is not None
    clients = [connect_client(app, NAMES, BAIL_OUT_S) for _ in range(3)]
    try:
        assert poll(lambda: app.buffers is not None and app.buffers.connections >= 3,
                    BAIL_OUT_S)
        websock = app.server._websock_server
        assert isinstance(websock._broadcast_buffer.message_event, LoopEvent)
        assert all(isinstance(s.message_buffer.message_event, LoopEvent)
                   for s in websock._client_state_from_id.values())
    finally:
        for c in clients:
            c.close()


def test_per_page_work_runs_outside_the_broadcast_block(app: LiveApp) -> None:
    assert app.server is not None and app.publisher is not None and app.view is not None
    publisher, buffer = app.publisher, app.server._websock_server._broadcast_buffer
    assert app.declutter is not None and app.declutter.update in publisher.per_page
    held: list[int] = []
    inside: list[int] = []

    def per_page() -> int:
        held.append(buffer.atomic_counter)
        return 0

    def on_frame(_snap: object) -> int:
        inside.append(buffer.atomic_counter)
        return 0

    publisher.per_page.append(per_page)
    app.view.on_frame.append(on_frame)
    try:
        frames = publisher.frames
        assert poll(lambda: publisher.frames >= frames + 5 and len(held) >= 5, BAIL_OUT_S)
    finally:
        publisher.per_page.remove(per_page)
        app.view.on_frame.remove(on_frame)
    assert set(held) == {0}  # the per-page work: outside
    assert min(inside) >= 1  # the shared scene's frame: inside
    assert 0.0 < publisher.atomic_share() < 1.0
    assert publisher.errors == 0


def test_a_write_to_a_page_that_left_is_dropped_without_a_warning(
        plain_server: viser.ViserServer) -> None:
    """The per-page threads write to a page that may leave between their check and
    the write: viser drops it; inside page_may_have_left it does not warn either."""
    import warnings

    from app.web.buffer_events import page_may_have_left

    handles = []
    for _ in range(2):
        client = WireClient(f"http://127.0.0.1:{plain_server.get_port()}").connect()
        assert poll(lambda: len(plain_server.get_clients()) == 1, BAIL_OUT_S)
        (handle,) = plain_server.get_clients().values()
        client.close()
        assert poll(lambda h=handle: h.client_id not in plain_server.get_clients(), BAIL_OUT_S)
        handles.append(handle)
    sanctioned, plain = handles
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with page_may_have_left(sanctioned):
            sanctioned.camera.position = (1.0, 2.0, 3.0)
        assert not [w for w in caught if "closed connection" in str(w.message)]
        plain.camera.position = (1.0, 2.0, 3.0)  # what viser says without it
        assert [w for w in caught if "closed connection" in str(w.message)]
