"""The scene publisher thread: draws the newest snapshot at display rate.

It never touches controller state: it reads the control loop's ``snapshot`` (a
reference) and the plot history, writes the few node properties that changed
inside ``server.atomic()`` (so every browser applies a frame at once), and
refreshes the panel at a lower rate.  Its own pacing uses the same
:class:`~app.runtime.pacing.Pacer`, so a slow frame delays the next frame, never
the control loop (which only competes with it for the GIL; see
:mod:`app.web.server`).
"""

from __future__ import annotations

import threading
import time
import traceback

import viser

from app.runtime.control_loop import ControlSource
from app.runtime.inputs import InputSlot
from app.runtime.pacing import Pacer, RateMeter
from app.web.panel import Panel, PublisherStats
from app.web.scene import SceneView
from app.web.status import ReachMonitor, Status, compose_status

DEFAULT_RATE_HZ = 30.0
NUMBERS_PERIOD_S = 0.2
PLOTS_PERIOD_S = 0.5


class ScenePublisher:
    """Publishes snapshots of ``loop`` to the scene ``view`` and the ``panel``.

    Args:
        server: the viser server (for ``atomic()`` and the client count).
        loop: the control loop whose snapshots are drawn.
        view: the 3D scene.
        panel: the GUI.
        slot: the input slot (for rejection notices).
        rate_hz: frames per second [Hz].
    """

    def __init__(self, server: viser.ViserServer, loop: ControlSource, view: SceneView,
                 panel: Panel, slot: InputSlot, rate_hz: float = DEFAULT_RATE_HZ) -> None:
        self.server = server
        self.loop = loop
        self.view = view
        self.panel = panel
        self.slot = slot
        self.rate_hz = float(rate_hz)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._meter = RateMeter(max(2, int(2 * rate_hz)))
        self._frame_s = 0.0
        self._writes = 0.0
        self.frames = 0
        self.errors = 0

    def start(self) -> None:
        """Start the publisher thread."""
        self._thread = threading.Thread(target=self._run, name="hqp-publisher", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread and wait for it [s]."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout_s)

    def stats(self) -> PublisherStats:
        """Rate, mean frame cost and writes per frame, and the number of clients."""
        return PublisherStats(self._meter.rate_hz(), self._frame_s * 1e3, self._writes,
                              len(self.server.get_clients()))

    def publish_once(self) -> None:
        """Draw the newest snapshot now (also used by the thread)."""
        snap = self.loop.snapshot
        with self.server.atomic():
            writes = self.view.update(snap)
        self._writes = 0.9 * self._writes + 0.1 * writes
        self.frames += 1

    def _announce_switch(self) -> None:
        """Before a new scene is drawn (its build sends every node and its meshes, which
        takes seconds for the anatomy scene, with no heartbeat meanwhile), the status
        line says it is loading, with a fresh heartbeat: the page then allows the
        longer silence of a load (:data:`app.web.page.LOADING_STALE_S`) instead of
        calling the server disconnected."""
        snap = self.loop.snapshot
        if self.view.epoch < 0 or snap.epoch == self.view.epoch:
            return
        with self.server.atomic():
            self.panel.update_status(Status(
                "info", f"Loading {snap.scene.scenario.name} ...", "loading"), beat=True)

    def _run(self) -> None:
        pacer = Pacer(1.0 / self.rate_hz)
        monitor = ReachMonitor()
        next_numbers = next_plots = time.perf_counter()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self._announce_switch()
                self.publish_once()
                snap = self.loop.snapshot
                unreachable = monitor.update(snap)
                if t0 >= next_numbers:
                    next_numbers = t0 + NUMBERS_PERIOD_S
                    with self.server.atomic():
                        self.panel.update_numbers(snap, self.stats())
                        self.panel.update_status(
                            compose_status(snap, unreachable, self.slot.notice(), monitor))
                if t0 >= next_plots:
                    next_plots = t0 + PLOTS_PERIOD_S
                    with self.server.atomic():
                        self.panel.update_plots(self.loop.history.window(), len(snap.arms))
            except Exception:  # keep drawing; a broken frame must not kill the UI
                self.errors += 1
                if self.errors <= 3:
                    traceback.print_exc()
            self._frame_s = 0.9 * self._frame_s + 0.1 * (time.perf_counter() - t0)
            pacer.wait()
            self._meter.tick()
