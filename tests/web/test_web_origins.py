"""The websocket ``Origin`` check: real handshakes against a real server, and the
rule itself over generated origins (:mod:`app.web.origins`)."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st
from websockets.exceptions import InvalidStatus

from app.devtools.wire_client import WireClient
from app.errors import UsageError
from app.web.origins import OriginPolicy, normalise_origin, parse_allowed
from tests.support import running_app

BAIL_OUT_S = 60.0


def _policy(host: str = "127.0.0.1", port: int = 8080, extra: tuple[str, ...] = ()) -> OriginPolicy:
    p = OriginPolicy(host, extra)
    p.port = port
    return p


def test_a_foreign_origin_gets_no_scene_and_moves_nothing_while_the_page_origins_work(
        capfd: pytest.CaptureFixture[str]) -> None:
    with running_app(allowed_origins=("https://proxy.example.org",)) as app:
        port = app.port
        version = app.slot.version
        for origin in ("http://evil.example", "https://evil.example:8443", "null",
                       f"http://evil.example:{port}", f"http://127.0.0.1:{port + 1}",
                       f"file://{port}"):
            client = WireClient(app.url, origin=origin)
            with pytest.raises(InvalidStatus) as info:
                client.connect()
            assert info.value.response.status_code == 403, origin
            assert client.positions == {}
        assert app.origins.refused.get("http://evil.example") == 1
        assert app.slot.version == version  # nothing reached the inputs
        for origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}",
                       "https://proxy.example.org", None):
            with WireClient(app.url, origin=origin) as ok:
                assert ok.wait_for(lambda c: "/left/target" in c.positions, BAIL_OUT_S), origin
    err = capfd.readouterr().err
    assert "refused a websocket from origin 'http://evil.example'" in err


def test_the_rule_for_page_proxy_and_mapped_port_origins() -> None:
    p = _policy()
    assert p.allows("http://127.0.0.1:8080", "127.0.0.1:8080")
    assert p.allows("http://localhost:8080", "127.0.0.1:8080")  # localhost and 127.0.0.1 alike
    assert p.allows("http://[::1]:8080", "[::1]:8080")
    assert p.allows(None, "127.0.0.1:8080")  # not a browser: the access code decides
    assert not p.allows("http://evil.example", "127.0.0.1:8080")
    assert not p.allows("null", "127.0.0.1:8080")
    assert not p.allows("http://127.0.0.1:9999", "127.0.0.1:8080")
    # DNS rebinding: an attacker's name that resolves here, Origin equal to Host.
    assert not p.allows("http://rebind.example:8080", "rebind.example:8080")
    # A wildcard bind reached by its address, or through a mapped port (docker -p 9000:8080).
    w = _policy("0.0.0.0")
    assert w.allows("http://192.168.1.20:8080", "192.168.1.20:8080")
    assert w.allows("http://localhost:9000", "localhost:9000")
    assert not w.allows("http://localhost:9000", "localhost:9001")
    assert not w.allows("http://rebind.example:9000", "rebind.example:9000")
    # A bind to one address: that address.
    a = _policy("10.1.2.3")
    assert a.allows("http://10.1.2.3:8080", "10.1.2.3:8080")
    assert not a.allows("http://10.1.2.4:8080", "10.1.2.3:8080")
    # Before the port is known no page origin passes the first rule.
    early = OriginPolicy("127.0.0.1")
    assert not early.allows("http://evil.example", "127.0.0.1:8080")
    # Added origins match exactly (after normalisation).
    x = _policy(extra=parse_allowed(["HTTPS://Proxy.Example.org:443/"], None))
    assert x.allows("https://proxy.example.org", "127.0.0.1:8080")
    assert not x.allows("http://proxy.example.org", "127.0.0.1:8080")


_names = st.from_regex(r"[a-z][a-z0-9-]{0,12}\.(example|test|org|com)", fullmatch=True)


@given(name=_names, port=st.integers(1, 65535), host_port=st.integers(1, 65535),
       scheme=st.sampled_from(["http", "https"]), bind=st.sampled_from(
           ["127.0.0.1", "localhost", "0.0.0.0", "::", "10.0.0.5"]))
def test_no_dns_name_of_another_site_passes_whatever_the_host_header(
        name: str, port: int, host_port: int, scheme: str, bind: str) -> None:
    p = _policy(bind, 8080)
    origin = f"{scheme}://{name}:{port}"
    for host in (f"{name}:{port}", f"127.0.0.1:{host_port}", f"localhost:{host_port}", None):
        assert not p.allows(origin, host)


@pytest.mark.parametrize("bad", ["*", "ftp://x.org", "http://x.org/path", "http://",
                                 "http://x.org:99999", "x.org"])
def test_a_bad_allowed_origin_is_a_one_line_usage_error(bad: str) -> None:
    with pytest.raises(UsageError) as info:
        parse_allowed([bad], None)
    assert "\n" not in str(info.value)


def test_origins_are_normalised_and_the_environment_adds_more() -> None:
    assert normalise_origin("HTTP://LocalHost:80") == "http://localhost"
    assert normalise_origin("https://[::1]:8443") == "https://[::1]:8443"
    assert parse_allowed(["https://a.org"], "https://b.org, http://c.org:81") == (
        "https://a.org", "https://b.org", "http://c.org:81")


@pytest.mark.parametrize("wait_s", [5.0, 0.3])
def test_a_handshake_while_the_server_is_being_built_is_held_until_it_is_built(
        wait_s: float, monkeypatch: pytest.MonkeyPatch) -> None:
    """viser listens before its constructor has finished: a websocket accepted then failed
    inside viser (``no attribute '_event_loop'``).  Such a handshake is held until the
    server is built (a client that connects as soon as the port accepts gets its scene),
    or answered 503 once it has waited ``BUILD_WAIT_S``."""
    import asyncio
    import threading
    import time

    import websockets.asyncio.server as ws_server
    from websockets.sync.client import connect

    from app.web import origins

    monkeypatch.setattr(origins, "BUILD_WAIT_S", wait_s)
    loop = asyncio.new_event_loop()
    listening = threading.Event()
    ports: list[int] = []
    stop: list[asyncio.Event] = []
    got: list[object] = []

    async def handler(ws: object) -> None:
        await ws.send("scene")  # type: ignore[attr-defined]

    async def main() -> None:
        stop.append(asyncio.Event())
        async with ws_server.serve(handler, "127.0.0.1", 0) as srv:
            ports.append(srv.sockets[0].getsockname()[1])
            listening.set()
            await stop[0].wait()

    def client() -> None:
        try:
            with connect(f"ws://127.0.0.1:{ports[0]}", open_timeout=10.0) as ws:
                got.append((time.monotonic(), ws.recv(timeout=10.0)))
        except InvalidStatus as exc:
            got.append((time.monotonic(), exc.response.status_code))

    thread = threading.Thread(target=lambda: loop.run_until_complete(main()))
    early = threading.Thread(target=client)
    try:
        with origins.origin_checked_serve(_policy(port=0)):
            thread.start()  # the server is made (and listens) inside the context
            assert listening.wait(10.0)
            early.start()
            time.sleep(1.0)  # the rest of the server's construction
            built_at = time.monotonic()
        early.join(15.0)
        assert len(got) == 1
        answered_at, answer = got[0]  # type: ignore[misc]
        if wait_s > 1.0:
            assert answer == "scene" and answered_at >= built_at
        else:
            assert answer == 503 and answered_at < built_at
        with connect(f"ws://127.0.0.1:{ports[0]}", open_timeout=10.0) as ws:
            assert ws.recv(timeout=10.0) == "scene"
    finally:
        if stop:
            loop.call_soon_threadsafe(stop[0].set)
        if thread.is_alive():
            thread.join(10.0)
        loop.close()
