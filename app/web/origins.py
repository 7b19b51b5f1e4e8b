"""Which web pages may open the live app's websocket: the ``Origin`` check.

A browser lets any page open a websocket to any address, ``ws://127.0.0.1:8080``
included, and says which page asks in the handshake's ``Origin`` header.  Without
a check, a page of any site open in the same browser as the demo could drive the
arms.  The rule (:meth:`OriginPolicy.allows`), applied to every websocket
handshake before viser sees it:

* **the page this server served**: ``http(s)://H:P`` where ``P`` is the bound port
  and ``H`` is the bound address, ``localhost``, ``127.0.0.1`` or ``[::1]``;
* **same origin through a mapped port** (Docker's ``-p 9000:8080``, a wildcard
  bind reached by its address): the ``Origin`` equals the handshake's ``Host``
  and that host is an IP address, ``localhost`` or this machine's name.  A DNS
  name of someone else's that resolves here (DNS rebinding) is not accepted;
* **origins added** with ``--allow-origin`` or ``$HQP_ALLOW_ORIGINS`` (a reverse
  proxy's ``https://proxy.example.org``), matched exactly.

A handshake without ``Origin`` is not a browser page (browsers always send one):
it is let through, and the access code (:mod:`app.web.access`) still applies to it.
``Origin: null`` (sandboxed frames, ``file://`` pages) is refused.  Each refusal is
answered with HTTP 403 and logged on stderr with the origin.
"""

from __future__ import annotations

import asyncio
import ipaddress
import socket
import sys
import threading
from collections.abc import Awaitable, Iterable, Iterator
from contextlib import contextmanager
from http import HTTPStatus
from typing import Any
from urllib.parse import urlsplit

from app.errors import UsageError

ALLOW_ORIGINS_ENV = "HQP_ALLOW_ORIGINS"
"""Environment variable: more allowed origins, separated by commas or spaces."""
LOG_FIRST = 10
"""Refusals logged per origin before only every :data:`LOG_EVERY`-th is."""
LOG_EVERY = 1000
WILDCARD_HOSTS = frozenset({"", "0.0.0.0", "::"})
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
_DEFAULT_PORTS = {"http": 80, "https": 443}


def normalise_origin(text: str) -> str:
    """``scheme://host[:port]`` in lower case, the scheme's default port left out.

    Raises:
        ValueError: not an http(s) origin (a path, a query, no host, a bad port).
    """
    raw = text.strip()
    parts = urlsplit(raw)
    if parts.scheme.lower() not in _DEFAULT_PORTS:
        raise ValueError(f"origin {text!r}: the scheme must be http or https")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise ValueError(f"origin {text!r}: only scheme://host[:port], no path or user")
    try:
        port = parts.port
    except ValueError as exc:
        raise ValueError(f"origin {text!r}: bad port") from exc
    host = (parts.hostname or "").lower()
    if not host:
        raise ValueError(f"origin {text!r}: no host")
    scheme = parts.scheme.lower()
    shown = f"[{host}]" if ":" in host else host
    if port is None or port == _DEFAULT_PORTS[scheme]:
        return f"{scheme}://{shown}"
    return f"{scheme}://{shown}:{port}"


def parse_allowed(values: Iterable[str], env: str | None) -> tuple[str, ...]:
    """The extra origins from ``--allow-origin`` values and ``$HQP_ALLOW_ORIGINS``.

    Raises:
        UsageError: one that is not an http(s) origin (one line, the CLI's exit 2).
    """
    items = list(values)
    if env:
        items += env.replace(",", " ").split()
    out = []
    for item in items:
        if item.strip() == "*":
            raise UsageError("allowed origin '*': name the page's origin instead "
                                "(e.g. https://proxy.example.org); '*' would let every "
                                "site drive the arms")
        try:
            out.append(normalise_origin(item))
        except ValueError as exc:
            raise UsageError(f"allowed origin: {exc} (--allow-origin or "
                                f"${ALLOW_ORIGINS_ENV})") from None
    return tuple(dict.fromkeys(out))


def _is_ip(host: str) -> bool:
    try:
        ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return False
    return True


def _split_host(value: str) -> tuple[str, int | None]:
    """``host[:port]`` (``[v6]:port`` too) -> lower-case host, port or ``None``."""
    parts = urlsplit(f"//{value.strip()}")
    try:
        port = parts.port
    except ValueError:
        port = -1
    return (parts.hostname or "").lower(), port


class OriginPolicy:
    """The origins the live app accepts for a websocket (rules: module docstring).

    Args:
        host: the address the server binds.
        extra: more allowed origins (already normalised, :func:`parse_allowed`).
    """

    def __init__(self, host: str, extra: Iterable[str] = ()) -> None:
        self.host = host.strip().lower().strip("[]")
        self.extra = frozenset(extra)
        self.port: int | None = None
        """The bound port; set once the server listens (no origin passes before)."""
        self._names = {n for n in LOOPBACK_NAMES}
        if self.host not in WILDCARD_HOSTS:
            self._names.add(self.host)
        self._machine = {socket.gethostname().lower(), socket.getfqdn().lower()}
        self._lock = threading.Lock()
        self.refused: dict[str, int] = {}
        """Refused handshakes per origin."""

    def allows(self, origin: str | None, host_header: str | None) -> bool:
        """Whether a handshake with these ``Origin`` and ``Host`` headers may proceed."""
        if origin is None:
            return True  # not a browser page
        try:
            normal = normalise_origin(origin)
        except ValueError:
            return False  # "null", garbage
        if normal in self.extra:
            return True
        o = urlsplit(normal)
        o_host = (o.hostname or "").lower()
        o_port = o.port or _DEFAULT_PORTS[o.scheme]
        if self.port is not None and o_port == self.port and o_host in self._names:
            return True
        if host_header:
            h_host, h_port = _split_host(host_header)
            h_port = h_port if h_port is not None else _DEFAULT_PORTS[o.scheme]
            safe = _is_ip(h_host) or h_host in self._names or h_host in self._machine
            if safe and (h_host, h_port) == (o_host, o_port):
                return True
        return False

    def refuse(self, origin: str | None, remote: object) -> None:
        """Count and log one refused handshake (logging thinned out for floods)."""
        key = str(origin)
        with self._lock:
            n = self.refused[key] = self.refused.get(key, 0) + 1
        if n <= LOG_FIRST or n % LOG_EVERY == 0:
            print(f"refused a websocket from origin {key!r} (remote {remote}, {n} so far): "
                  f"not a page of this server; --allow-origin or ${ALLOW_ORIGINS_ENV} adds "
                  f"one", file=sys.stderr, flush=True)


_PATCH_LOCK = threading.Lock()
BUILD_WAIT_S = 5.0
"""How long a websocket handshake that arrives while the server is being built is held
before it is answered 503 [s]."""
BUILD_POLL_S = 0.01
"""How often a held handshake looks whether the server is built [s]."""


@contextmanager
def origin_checked_serve(policy: OriginPolicy) -> Iterator[None]:
    """While active, websocket servers started with ``websockets.asyncio.server.serve``
    check every websocket handshake against ``policy`` before their own
    ``process_request`` (viser's HTTP file server) runs.

    viser starts its server inside ``ViserServer(...)`` and offers no hook into the
    handshake; construct the server inside this context.  A websocket handshake that
    arrives before the context exits is held (up to :data:`BUILD_WAIT_S`, then 503):
    viser 1.1.1 listens before its construction has finished, and a websocket
    accepted then (a client that connects as soon as the port accepts, a page that
    reconnects to a restarting server) failed inside viser with ``'ViserServer' object
    has no attribute '_event_loop'`` and was closed.  Held, it proceeds once the
    server is built; HTTP requests (the page's files) are not held.
    """
    import websockets.asyncio.server as ws_server

    original = ws_server.serve
    built = threading.Event()

    def serve(handler: Any, *args: Any, process_request: Any = None, **kwargs: Any) -> Any:
        async def check(connection: Any, request: Any) -> Any:
            headers = request.headers
            if headers.get("Upgrade", "").lower() == "websocket":
                origin = headers.get("Origin")
                if not policy.allows(origin, headers.get("Host")):
                    policy.refuse(origin, connection.remote_address)
                    return connection.respond(HTTPStatus.FORBIDDEN,
                                              "origin not allowed\n")
                waited = 0.0
                while not built.is_set():
                    if waited >= BUILD_WAIT_S:
                        return connection.respond(HTTPStatus.SERVICE_UNAVAILABLE,
                                                  "server starting\n")
                    await asyncio.sleep(BUILD_POLL_S)
                    waited += BUILD_POLL_S
            response = process_request(connection, request) if process_request else None
            if isinstance(response, Awaitable):
                response = await response
            return response

        return original(handler, *args, process_request=check, **kwargs)

    with _PATCH_LOCK:
        ws_server.serve = serve  # type: ignore[assignment,misc]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]
            built.set()
