"""The soak's simulated clients as one fleet, run in processes of their own (the
default) or in the server's process.

A :class:`Fleet` holds simulated clients of a soak: the one idle client of the first
phase, then the watchers, the draggers and the reloaders of the loaded phase.
:class:`ChildFleet` splits them over child processes (:func:`split_fleet`: the
draggers apart, then the watchers, then the reloaders, at most
:data:`CLIENTS_PER_PROCESS` a process), each a :class:`Fleet` started with
``spawn`` (the server's threads are not forked) and driven over a pipe with the same
four calls (:meth:`~Fleet.connect_first`, :meth:`~Fleet.load`, :meth:`~Fleet.stop`,
:meth:`~Fleet.close`).  So the server's resident memory and CPU time are the
server's alone (30 clients, their websocket buffers and their copies of the scene
are not counted in it), and no client waits for the interpreter lock behind 29
others: in one process of 30 clients on this 2-core machine the readers fell minutes
behind the server (megabytes of updates unread), and the server closed the
draggers' connections when their answers to its pings did not come in time.

Whether a drag of a free tool lands is decided in the server's process
(:class:`~app.devtools.soak_landing.LandCheck` reads the app's operator rules and
the control loop's target); a child's draggers ask it over one pipe each
(:class:`_LandsOverPipe`).
"""

from __future__ import annotations

import multiprocessing
import threading
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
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
"""Bail-out for a child process to import its modules and answer [s]."""
CLIENTS_PER_PROCESS = 6
"""Most simulated clients in one child process of a :class:`ChildFleet`."""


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
    pids: tuple[int, ...] = ()

    def merged(self, other: FleetResult) -> FleetResult:
        """This result and another process's, added up."""
        drags = dict(self.drags)
        for kind, n in other.drags.items():
            drags[kind] = drags.get(kind, 0) + n
        return FleetResult(drags, self.updates_sent + other.updates_sent,
                           self.reloads + other.reloads, self.non_finite + other.non_finite,
                           self.first_non_finite or other.first_non_finite,
                           self.disconnects + other.disconnects, self.errors + other.errors,
                           self.pids + other.pids)


@dataclass(frozen=True)
class FleetShare:
    """The clients one process of a :class:`ChildFleet` runs.

    Attributes:
        clients: its clients, reloaders included.
        draggers: how many of them drag.
        reloaders: how many of them reload in a loop.
        first_dragger: the fleet-wide number of its first dragger (its seed and its
            land-check key).
        first_reloader: the fleet-wide number of its first reloader (its seed).
        first: whether it holds the first phase's idle client.
    """

    clients: int
    draggers: int = 0
    reloaders: int = 0
    first_dragger: int = 0
    first_reloader: int = 0
    first: bool = False


def split_fleet(clients: int, draggers: int, reloaders: int,
                per_process: int = CLIENTS_PER_PROCESS) -> list[FleetShare]:
    """The processes of a fleet: the draggers first (the first of them is the first
    phase's client), then the watchers, then the reloaders, each kind in processes
    of at most ``per_process`` clients.

    The first phase's client is always connected, so the fleet holds at least one
    client that stays (a watcher if no one drags).
    """
    if per_process < 1:
        raise ValueError(f"per_process must be at least 1, not {per_process}")
    stays = max(clients - reloaders, 1)
    watchers = stays - draggers
    shares: list[FleetShare] = []
    for start in range(0, draggers, per_process):
        n = min(per_process, draggers - start)
        shares.append(FleetShare(n, draggers=n, first_dragger=start))
    for start in range(0, watchers, per_process):
        shares.append(FleetShare(min(per_process, watchers - start)))
    for start in range(0, reloaders, per_process):
        n = min(per_process, reloaders - start)
        shares.append(FleetShare(n, reloaders=n, first_reloader=start))
    shares[0] = replace(shares[0], first=True)
    return shares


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
        first_dragger, first_reloader: the fleet-wide numbers of this one's first
            dragger and reloader (a :class:`FleetShare` of a larger fleet).
    """

    def __init__(self, url: str, layout: DragLayout, clients: int, draggers: int,
                 reloaders: int, seed: int, lands: Sequence[Lands | None] | Lands | None,
                 first_dragger: int = 0, first_reloader: int = 0) -> None:
        self.url, self.layout = url, layout
        self.n_clients, self.n_draggers, self.n_reloaders = clients, draggers, reloaders
        self.first_dragger, self.first_reloader = first_dragger, first_reloader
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
            key = self.first_dragger + k
            d = Dragger(self.clients[k], self.layout, np.random.default_rng([self.seed, key]),
                        self.stop_event, self._lands_of(k), key=key)
            self.draggers.append(d)
            d.start()
        for k in range(self.n_reloaders):
            r = Reloader(self.url, self.layout.arms, np.random.default_rng(
                [self.seed, 1000 + self.first_reloader + k]), self.stop_event)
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
        out = FleetResult(pids=(os.getpid(),))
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
                layout: DragLayout, share: FleetShare, seed: int) -> None:
    """A child process: run a :class:`Fleet` of ``share``'s clients, one command from
    ``conn`` at a time (``"first"``, ``"load"``, ``"stop"``, ``"close"``); each is
    answered with ``("ok", value)`` or ``("error", message)``."""
    cores.unpin()  # the clients are not the server: off its CPUs (app.runtime.cores)
    fleet = Fleet(url, layout, share.clients, share.draggers, share.reloaders, seed,
                  [_LandsOverPipe(c) for c in land_conns], share.first_dragger,
                  share.first_reloader)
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


class _Child:
    """One child process of a :class:`ChildFleet`: its pipe, and a thread in this
    process per dragger that answers the dragger's land checks."""

    def __init__(self, ctx: Any, url: str, layout: DragLayout, share: FleetShare, seed: int,
                 lands: Any) -> None:
        self.share = share
        self._lands = lands
        pairs = [ctx.Pipe() for _ in range(share.draggers)] if lands is not None else []
        self.conn, child_conn = ctx.Pipe()
        self.process = ctx.Process(
            target=_child_main, name="soak-clients", daemon=True,
            args=(child_conn, [b for _, b in pairs], url, layout, share, seed))
        self.process.start()
        child_conn.close()
        for _, b in pairs:
            b.close()
        self._servers = [threading.Thread(target=self._serve, args=(a,), daemon=True,
                                          name="soak-lands") for a, _ in pairs]
        for t in self._servers:
            t.start()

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

    def answer(self, timeout_s: float) -> Any:
        if not self.conn.poll(timeout_s):
            raise RuntimeError(f"the clients' process did not answer within {timeout_s:.0f} s")
        status, value = self.conn.recv()
        if status != "ok":
            raise RuntimeError(value)
        return value

    def ask_close(self) -> None:
        """Tell the child to close its clients and end."""
        try:
            if self.process.is_alive():
                self.conn.send("close")
        except OSError:
            pass

    def join(self) -> None:
        """Wait for the child to end (killed if it does not end in time)."""
        self.process.join(CONNECT_TIMEOUT_S + 10.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(5.0)
        self.conn.close()
        for t in self._servers:
            t.join(1.0)


class ChildFleet:
    """A fleet in child processes of its own (:func:`split_fleet`), with the calls
    of a :class:`Fleet`.

    Args:
        url, layout, clients, draggers, reloaders, seed: see :class:`Fleet`.
        lands: the server-side check the children's draggers ask, or ``None``.
        per_process: most clients in one child process.
    """

    def __init__(self, url: str, layout: DragLayout, clients: int, draggers: int,
                 reloaders: int, seed: int, lands: Any = None,
                 per_process: int = CLIENTS_PER_PROCESS) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._per_process = per_process
        self._children: list[_Child] = []
        try:
            for share in split_fleet(clients, draggers, reloaders, per_process):
                self._children.append(_Child(ctx, url, layout, share, seed, lands))
            for child in self._children:
                child.answer(CHILD_START_S)
        except BaseException:
            self.close()
            raise

    @property
    def pids(self) -> tuple[int, ...]:
        """The child processes' ids."""
        return tuple(int(c.process.pid or 0) for c in self._children)

    def _call(self, command: str, timeout_s: float, children: list[_Child] | None = None
              ) -> list[Any]:
        """Send ``command`` to every child (or those given) at once, then collect their
        answers (an error of any is raised after all have answered)."""
        chosen = self._children if children is None else children
        for c in chosen:
            c.conn.send(command)
        answers: list[Any] = []
        failure: Exception | None = None
        for c in chosen:
            try:
                answers.append(c.answer(timeout_s))
            except RuntimeError as exc:
                failure = failure or exc
        if failure is not None:
            raise failure
        return answers

    def connect_first(self) -> None:
        self._call("first", CONNECT_TIMEOUT_S + 5.0,
                   [c for c in self._children if c.share.first])

    def load(self) -> None:
        self._call("load", (self._per_process + 1) * CONNECT_TIMEOUT_S)

    def stop(self) -> FleetResult:
        out = FleetResult()
        for result in self._call("stop", 2 * CONNECT_TIMEOUT_S + 30.0):
            assert isinstance(result, FleetResult)
            out = out.merged(result)
        return out

    def close(self) -> None:
        """Close the clients and end the children (all told first, then waited for)."""
        for c in self._children:
            c.ask_close()
        for c in self._children:
            c.join()
