"""The soak's simulated clients as one fleet, run in a process of their own (the
default) or in the server's process.

A :class:`Fleet` holds every simulated client of a soak: the one idle client of the
first phase, then the watchers, the draggers and the reloaders of the loaded phase.
:class:`ChildFleet` runs a :class:`Fleet` in a child process (started with
``spawn``: the server's threads are not forked) and drives it over a pipe with the
same four calls (:meth:`~Fleet.connect_first`, :meth:`~Fleet.load`,
:meth:`~Fleet.stop`, :meth:`~Fleet.close`), so that the server's resident memory
and CPU time are the server's alone: 30 clients, their websocket buffers and their
copies of the scene are not counted in it.

Whether a drag of a free tool lands is decided in the server's process
(:class:`~app.devtools.soak_landing.LandCheck` reads the app's operator rules and
the control loop's target); a child's draggers ask it over one pipe each
(:class:`_LandsOverPipe`).
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from app.devtools.soak_users import (
    CONNECT_TIMEOUT_S,
    Dragger,
    DragLayout,
    Lands,
    Reloader,
    connect,
)
from app.devtools.wire_client import WireClient
from app.runtime import cores

JOIN_S = 10.0
"""How long a dragger's thread is waited for when the fleet stops [s]."""
CHILD_START_S = 120.0
"""Bail-out for the child process to import its modules and answer [s]."""


@dataclass
class FleetResult:
    """What the simulated clients saw and did over a run.

    Attributes:
        drags: drags started, by kind (``target_reachable``, ``obstacle_onto_tool``...).
        updates_sent: pose updates sent by the draggers.
        reloads: connections opened and closed again by the reloaders.
        non_finite: non-finite values the clients received.
        first_non_finite: where the first of them was (a message and field).
        disconnects: clients the server disconnected.
        errors: failures of a dragger or reloader (``"dragging: ..."``).
        pid: the process the clients ran in.
    """

    drags: dict[str, int] = field(default_factory=dict)
    updates_sent: int = 0
    reloads: int = 0
    non_finite: int = 0
    first_non_finite: str = ""
    disconnects: int = 0
    errors: list[str] = field(default_factory=list)
    pid: int = 0


class Fleet:
    """Every simulated client of one soak, in the calling process.

    Args:
        url: the app's websocket URL.
        layout: arm and obstacle names, trocars.
        clients: clients connected during the loaded phase, reloaders included.
        draggers: how many of them drag.
        reloaders: how many of the others reload in a loop.
        seed: seed of the drags and the reload times.
        lands: where the draggers' drags of a free tool are checked, or ``None``.
    """

    def __init__(self, url: str, layout: DragLayout, clients: int, draggers: int,
                 reloaders: int, seed: int, lands: Sequence[Lands | None] | Lands | None
                 ) -> None:
        self.url, self.layout = url, layout
        self.n_clients, self.n_draggers, self.n_reloaders = clients, draggers, reloaders
        self.seed = seed
        self._lands = lands
        self.stop_event = threading.Event()
        self.clients: list[WireClient] = []
        self.draggers: list[Dragger] = []
        self.reloaders: list[Reloader] = []

    def _lands_of(self, k: int) -> Lands | None:
        lands = self._lands
        if isinstance(lands, Sequence):
            return lands[k]
        return lands

    def connect_first(self) -> None:
        """Connect the first phase's idle client (it receives the whole scene)."""
        self.clients.append(connect(self.url, self.layout.arms))

    def load(self) -> None:
        """Connect the other clients, start the draggers and the reloaders."""
        while len(self.clients) < self.n_clients - self.n_reloaders:
            self.clients.append(connect(self.url, self.layout.arms))
        for k in range(self.n_draggers):
            d = Dragger(self.clients[k], self.layout, np.random.default_rng([self.seed, k]),
                        self.stop_event, self._lands_of(k), key=k)
            self.draggers.append(d)
            d.start()
        for k in range(self.n_reloaders):
            r = Reloader(self.url, self.layout.arms,
                         np.random.default_rng([self.seed, 1000 + k]), self.stop_event)
            self.reloaders.append(r)
            r.start()

    def stop(self) -> FleetResult:
        """Stop dragging and reloading, wait for the users, and say what they did."""
        import os

        self.stop_event.set()
        for d in self.draggers:
            d.join(JOIN_S)
        for r in self.reloaders:
            r.join(CONNECT_TIMEOUT_S)
        out = FleetResult(pid=os.getpid())
        for d in self.draggers:
            for kind, n in d.drags.items():
                out.drags[kind] = out.drags.get(kind, 0) + n
            out.updates_sent += d.updates
            if d.error:
                out.errors.append(f"a dragging client failed: {d.error}")
        for r in self.reloaders:
            out.reloads += r.reloads
            out.non_finite += r.non_finite
            if r.error:
                out.errors.append(f"a reloading client failed: {r.error}")
        out.non_finite += sum(len(c.non_finite) for c in self.clients)
        out.first_non_finite = next((str(c.non_finite[0]) for c in self.clients
                                     if c.non_finite), "")
        out.disconnects = sum(1 for c in self.clients if c.closed)
        return out

    def close(self) -> None:
        """Stop (if not yet) and close every connection."""
        self.stop_event.set()
        for d in self.draggers:
            d.join(JOIN_S)
        for r in self.reloaders:
            r.join(CONNECT_TIMEOUT_S)
        for c in self.clients:
            c.close()


# ------------------------------------------------------------------ in a child process


class _LandsOverPipe:
    """A dragger's :class:`~app.devtools.soak_users.Lands`, asked over a pipe to the
    server's process (one pipe per dragger: its calls are never interleaved)."""

    def __init__(self, conn: Connection) -> None:
        self.conn = conn

    def claim(self, arm: int, key: int, client_id: int | None) -> bool:
        self.conn.send(("claim", arm, key, client_id))
        return bool(self.conn.recv())

    def release(self, arm: int, key: int, last_m: np.ndarray | None) -> None:
        self.conn.send(("release", arm, key, None if last_m is None else
                        [float(v) for v in last_m]))
        self.conn.recv()


def _child_main(conn: Connection, land_conns: list[Connection], url: str,
                layout: DragLayout, counts: tuple[int, int, int], seed: int) -> None:
    """The child process: run a :class:`Fleet`, one command from ``conn`` at a time
    (``"first"``, ``"load"``, ``"stop"``, ``"close"``); each is answered with
    ``("ok", value)`` or ``("error", message)``."""
    cores.unpin()  # the clients are not the server: off its CPUs (app.runtime.cores)
    fleet = Fleet(url, layout, *counts, seed, [_LandsOverPipe(c) for c in land_conns])
    conn.send(("ok", None))
    while True:
        try:
            command = conn.recv()
        except EOFError:
            command = "close"
        try:
            value: Any = None
            if command == "first":
                fleet.connect_first()
            elif command == "load":
                fleet.load()
            elif command == "stop":
                value = fleet.stop()
            elif command == "close":
                fleet.close()
        except Exception as exc:  # reported by the soak as a problem
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            continue
        if command == "close":
            break
        conn.send(("ok", value))
    for c in land_conns:
        c.close()
    conn.close()


class ChildFleet:
    """A :class:`Fleet` in a child process of its own, with the same calls.

    Args:
        url, layout, clients, draggers, reloaders, seed: see :class:`Fleet`.
        lands: the server-side check the child's draggers ask, or ``None``.
    """

    def __init__(self, url: str, layout: DragLayout, clients: int, draggers: int,
                 reloaders: int, seed: int, lands: Any = None) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._lands = lands
        pairs = [ctx.Pipe() for _ in range(draggers)] if lands is not None else []
        self._conn, child_conn = ctx.Pipe()
        self._process = ctx.Process(
            target=_child_main, name="soak-clients", daemon=True,
            args=(child_conn, [b for _, b in pairs], url, layout,
                  (clients, draggers, reloaders), seed))
        self._process.start()
        child_conn.close()
        for _, b in pairs:
            b.close()
        self._servers = [threading.Thread(target=self._serve, args=(a,), daemon=True,
                                          name="soak-lands") for a, _ in pairs]
        for t in self._servers:
            t.start()
        self._answer(CHILD_START_S)

    @property
    def pid(self) -> int:
        """The child process's id."""
        return int(self._process.pid or 0)

    def _serve(self, conn: Connection) -> None:
        """Answer one dragger's claims and releases until its pipe closes."""
        lands = self._lands
        while True:
            try:
                request = conn.recv()
            except (EOFError, OSError):
                return
            kind, arm, key, arg = request
            if kind == "claim":
                answer: Any = lands.claim(arm, key, arg)
            else:
                lands.release(arm, key, None if arg is None else np.asarray(arg, float))
                answer = None
            try:
                conn.send(answer)
            except OSError:
                return

    def _answer(self, timeout_s: float) -> Any:
        if not self._conn.poll(timeout_s):
            raise RuntimeError(f"the clients' process did not answer within {timeout_s:.0f} s")
        status, value = self._conn.recv()
        if status != "ok":
            raise RuntimeError(value)
        return value

    def _call(self, command: str, timeout_s: float) -> Any:
        self._conn.send(command)
        return self._answer(timeout_s)

    def connect_first(self) -> None:
        self._call("first", CONNECT_TIMEOUT_S + 5.0)

    def load(self) -> None:
        self._call("load", 30 * CONNECT_TIMEOUT_S)

    def stop(self) -> FleetResult:
        result = self._call("stop", 2 * CONNECT_TIMEOUT_S + 30.0)
        assert isinstance(result, FleetResult)
        return result

    def close(self) -> None:
        """Close the clients and end the child (killed if it does not end in time)."""
        try:
            if self._process.is_alive():
                self._conn.send("close")
        except OSError:
            pass
        self._process.join(CONNECT_TIMEOUT_S + 10.0)
        if self._process.is_alive():
            self._process.kill()
            self._process.join(5.0)
        self._conn.close()
        for t in self._servers:
            t.join(1.0)
