"""The control loop in a process of its own, so it shares no GIL with the web server.

With the control loop as a thread next to viser's event loop and the scene
publisher, connected clients take a share of the interpreter and the loop falls
short of 1 kHz; in its own process it holds its rate under the same load
(measurements and the command: docs/design.md, see also :mod:`app.web.server`).

The child (``python -m app.runtime.control_process FD SCENARIO [OVERRIDE ...]``)
builds the scene and runs an ordinary :class:`~app.runtime.control_loop.ControlLoop`;
its main thread is a bridge over a socket pair (``multiprocessing`` framing and
pickling) that applies incoming inputs to the child's slot and sends the newest
snapshot at :data:`SNAPSHOT_HZ` and the plot window every :data:`HISTORY_PERIOD_S`.
The parent keeps the real :class:`~app.runtime.inputs.InputSlot` (viser callbacks
write to it), forwards it whenever it changes, and rebuilds the same scene
locally for drawing (``build_scene`` is deterministic), so snapshots travel
without their scene.  A child started with ``python -m`` avoids
``multiprocessing``'s re-import of the parent's ``__main__`` (``python -m app``).
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from multiprocessing.connection import Connection
from pathlib import Path
from typing import cast

import numpy as np
import pinocchio as pin

from app.errors import HqpError
from app.runtime import cores
from app.runtime.control_loop import PLOT_COLUMNS, ControlLoop, load_scene
from app.runtime.inputs import InputSlot
from app.runtime.pacing import raise_thread_priority
from app.runtime.snapshot import Snapshot
from app.runtime.threads import join_thread
from app.scenario.scene import Scene

SNAPSHOT_HZ = 60.0
"""Snapshots sent to the parent per second [Hz] (the publisher draws at ~30 Hz)."""
HISTORY_PERIOD_S = 0.25
"""Period of the plot-window updates [s]."""
START_TIMEOUT_S = 60.0
"""Longest wait for the child's first snapshot [s]."""
SWITCH_INTERVAL_S = 0.0005
"""The child's GIL switch interval [s] (CPython's default: 5 ms).  The bridge thread
shares the GIL with the control thread: a control thread that wakes while the
bridge (un)pickles a message waits until the bridge is asked to let go, which is
after one switch interval.  With the default a real-time control thread woke up to
5-9 ms late in a 30-client soak (docs/results.md)."""

_ROOT = Path(__file__).resolve().parents[2]


class _History:
    """The newest plot window received from the child, of the running scene only.

    The child tags each window with its scene's epoch; after a scenario switch a
    window of the previous scene (sent before the switch, or read across it) is
    not shown as the new scene's: until the new scene's first window arrives the
    window is empty.
    """

    def __init__(self) -> None:
        self._epoch = 0
        self._window: dict[str, np.ndarray] = self._empty()

    @staticmethod
    def _empty() -> dict[str, np.ndarray]:
        return {c: np.zeros(0) for c in PLOT_COLUMNS}

    def scene(self, epoch: int) -> None:
        """The running scene is now ``epoch`` (from its snapshots)."""
        if epoch != self._epoch:
            self._epoch = epoch
            self._window = self._empty()

    def set(self, epoch: int, window: dict[str, np.ndarray]) -> None:
        if epoch == self._epoch:
            self._window = window

    def window(self) -> dict[str, np.ndarray]:
        return self._window


class ControlProcess:
    """A :class:`~app.runtime.control_loop.ControlSource` running in a child process.

    Args:
        scenario_path: the scenario the child starts with.
        scene: the parent's copy of that scene (for drawing).
        slot: the parent's input slot; its changes are forwarded.
        overrides: ``--set`` overrides (the child applies them to every scenario).
        cpu: the CPU the child moves to before it starts its threads
            (:mod:`app.runtime.cores`; ``None``: it stays on the parent's CPUs).
    """

    def __init__(self, scenario_path: Path, scene: Scene, slot: InputSlot,
                 overrides: Sequence[str] = (), cpu: int | None = None) -> None:
        self.scenario_path = Path(scenario_path).resolve()  # the child runs in another cwd
        self.cpu = cpu
        self.slot = slot
        self.overrides = tuple(overrides)
        self._scenes: dict[int, Scene] = {0: scene}
        self._history = _History()
        self._snapshot: Snapshot | None = None
        self._first = threading.Event()
        self._stop = threading.Event()
        self._send_lock = threading.Lock()
        self._conn: Connection | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self._threads: list[threading.Thread] = []
        self.error = ""

    # ------------------------------------------------------------ protocol
    @property
    def snapshot(self) -> Snapshot:
        """The newest snapshot from the child, with the parent's scene."""
        if self._snapshot is None:
            raise RuntimeError("control process not started")
        return self._snapshot

    @property
    def history(self) -> _History:
        return self._history

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def returncode(self) -> int | None:
        """The child's exit code once it has exited (negative: killed by that signal)."""
        return None if self._proc is None else self._proc.poll()

    def kill(self) -> None:
        """Kill the child at once (no clean stop, no end line in a recording)."""
        if self._proc is not None and self._proc.poll() is None:
            with contextlib.suppress(OSError):
                self._proc.kill()

    @property
    def pid(self) -> int | None:
        """Process id of the child (``None`` before :meth:`start`)."""
        return None if self._proc is None else self._proc.pid

    def start(self) -> None:
        """Start the child and wait for its first snapshot (:meth:`launch`, then
        :meth:`wait_started`).

        Raises:
            HqpError: the child could not start (its error message is included).
        """
        self.launch()
        self.wait_started()

    def launch(self) -> None:
        """Start the child without waiting for it: it imports, builds its scene and
        warms up (~2 s) while the caller does its own work."""
        if self._proc is not None:
            return
        parent_sock, child_sock = socket.socketpair()
        fd = child_sock.fileno()
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(_ROOT),
                                                          env.get("PYTHONPATH", "")]))
        env.pop(cores.CONTROL_CPU_ENV, None)
        if self.cpu is not None:
            env[cores.CONTROL_CPU_ENV] = str(self.cpu)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "app.runtime.control_process", str(fd),
             str(self.scenario_path), *self.overrides],
            pass_fds=[fd], env=env, cwd=_ROOT)
        child_sock.close()
        self._conn = Connection(parent_sock.detach())
        self._threads = [threading.Thread(target=self._receive, name="hqp-control-rx",
                                          daemon=True),
                         threading.Thread(target=self._forward, name="hqp-control-tx",
                                          daemon=True)]
        for t in self._threads:
            t.start()

    def wait_started(self) -> None:
        """Wait for the launched child's first snapshot.

        Raises:
            HqpError: the child could not start (its error message is included).
        """
        assert self._proc is not None, "launch() first"
        if not self._first.wait(START_TIMEOUT_S) or self._snapshot is None:
            code = None
            with contextlib.suppress(subprocess.TimeoutExpired):
                code = self._proc.wait(1.0)  # EOF can arrive just before the exit status
            reason = self.error or ("timeout" if code is None else f"it exited with code {code}")
            self.stop()
            raise HqpError(f"control process did not start: {reason}")

    def stop(self, timeout_s: float = 5.0) -> None:
        """Ask the child to stop, wait for it (kill it if it hangs) [s]."""
        self._stop.set()
        if self._proc is not None and not self._first.is_set():
            # Still starting (the caller gave up, e.g. on a bad mesh): it reads no
            # message before its loop runs, and nothing it holds needs a clean stop.
            self._proc.kill()
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._send(("stop", None))
        if self._proc is not None:
            try:
                self._proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait(timeout_s)
        for t in self._threads:  # a start cut short by a stop signal too
            join_thread(t, timeout_s)
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    # ------------------------------------------------------------- bridges
    def _send(self, message: tuple[str, object]) -> None:
        assert self._conn is not None
        with self._send_lock:
            self._conn.send(message)

    def _forward(self) -> None:
        """Parent -> child: the slot's newest state whenever it changes."""
        while not self._stop.is_set():
            if not self.slot.changed.wait(0.05):
                continue
            self.slot.changed.clear()
            _, state = self.slot.take()
            try:
                self._send(("inputs", state))
            except (OSError, ValueError):
                return

    def _receive(self) -> None:
        """Child -> parent: snapshots, plot windows, errors.

        Runs until the child closes its end (EOF), also while :meth:`stop` waits:
        if the parent stopped reading first, a child blocked sending a snapshot
        into the full socket would never read "stop" (a deadlock seen in the
        soak test).
        """
        assert self._conn is not None
        conn = self._conn
        while True:
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                break
            if kind == "snapshot":
                snap, source = payload
                self._snapshot = _from_wire(snap)._replace(
                    scene=self._scene_for(snap.epoch, source))
                self._history.scene(snap.epoch)
                self._first.set()
            elif kind == "history":
                epoch, window = payload
                self._history.set(epoch, window)
            elif kind == "error":
                self.error = str(payload)
                self._first.set()
        # The child is gone: wake a start() still waiting for its first snapshot.
        self._first.set()

    def _scene_for(self, epoch: int, source: tuple[str, tuple[str, ...]] | None) -> Scene:
        scene = self._scenes.get(epoch)
        if scene is None:
            assert source is not None, "a new epoch always carries its scenario"
            scene = load_scene(Path(source[0]), source[1])
            self._scenes = {epoch: scene}
        return scene


# ------------------------------------------------------------------ the wire


def _to_wire(snap: Snapshot) -> Snapshot:
    """``snap`` for sending: without its scene, arm poses as nested lists.

    Unpickling ``pin.SE3`` (or building one from unpickled arrays) leaks ~130 B
    per object in pinocchio 4.1 / eigenpy (25 MB per 200 000, linear), i.e.
    ~0.5 MB/min in the parent at 60 snapshots/s; floats in lists do not.
    """
    arms = tuple(a._replace(T_world_tip=cast(pin.SE3, a.T_world_tip.homogeneous.tolist()),
                            T_world_target=cast(pin.SE3,
                                                a.T_world_target.homogeneous.tolist()))
                 for a in snap.arms)
    return snap._replace(scene=cast(Scene, None), arms=arms)


def _from_wire(snap: Snapshot) -> Snapshot:
    """Undo :func:`_to_wire` (the scene is put back by the caller)."""
    arms = tuple(a._replace(T_world_tip=pin.SE3(np.array(a.T_world_tip)),
                            T_world_target=pin.SE3(np.array(a.T_world_target)))
                 for a in snap.arms)
    return snap._replace(arms=arms)


# ------------------------------------------------------------------ the child


def _child(conn: Connection, scenario: Path, overrides: tuple[str, ...],
           realtime_priority: int | None = None) -> None:
    try:
        scene = load_scene(scenario, overrides)
    except HqpError as exc:
        conn.send(("error", str(exc)))
        return
    slot = InputSlot()
    loop = ControlLoop(scene, slot, overrides)
    loop.realtime_priority = realtime_priority
    if realtime_priority is not None:  # the bridge (this thread), once the scene is built
        raise_thread_priority(niceness=0, realtime_priority=cores.BRIDGE_REALTIME_PRIORITY)
    loop.start()
    sent_epoch = -1
    period = 1.0 / SNAPSHOT_HZ
    next_history = 0.0
    last_sent: Snapshot | None = None
    next_snapshot = 0.0
    stop = False
    try:
        while loop.running and not stop:
            # Wait for input only until the next snapshot is due: inputs are applied
            # as they come, snapshots go out at SNAPSHOT_HZ however fast inputs arrive
            # (sending one per input took ~80 % of a core and the loop's GIL).
            while True:
                timeout = next_snapshot - time.monotonic()
                if timeout <= 0.0 or not conn.poll(timeout):
                    break
                kind, payload = conn.recv()
                if kind == "stop":
                    stop = True
                    break
                if kind == "inputs":
                    slot.replace(payload)
            if stop:
                break
            next_snapshot = time.monotonic() + period
            snap = loop.snapshot
            if snap is not last_sent:
                last_sent = snap
                source = None
                if snap.epoch != sent_epoch:
                    src = snap.scene.scenario.source or scenario
                    source = (str(src), tuple(loop.scene_overrides))
                    sent_epoch = snap.epoch
                # The scene stays here: the parent rebuilds it from ``source``.
                wire = _to_wire(snap)
                conn.send(("snapshot", (wire, source)))
            now = time.monotonic()
            if now >= next_history:
                next_history = now + HISTORY_PERIOD_S
                # The epoch first: a scene switch replaces the history before it
                # publishes the new epoch's snapshot, so a window read after an
                # epoch-N snapshot is never one of a scene before N.
                epoch = loop.snapshot.epoch
                conn.send(("history", (epoch, loop.history.window())))
    except (EOFError, OSError):
        pass  # the parent went away
    finally:
        loop.stop()


def main(argv: list[str] | None = None) -> int:
    """Child entry point: ``FD SCENARIO [OVERRIDE ...]``."""
    args = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides when to stop
    cpu = cores.pin_control_process()  # before any thread starts: they inherit it
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    conn = Connection(int(args[0]))
    try:
        _child(conn, Path(args[1]), tuple(args[2:]), cores.realtime_priority(cpu))
    finally:
        conn.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
