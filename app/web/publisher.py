"""The scene publisher thread: draws the newest snapshot at display rate.

It never touches controller state: it reads the control loop's ``snapshot`` (a
reference) and the plot history, writes the few node properties that changed
inside ``server.atomic()`` (so every browser applies a frame at once), and
refreshes the panel at a lower rate.  Its own pacing uses the same
:class:`~app.runtime.pacing.Pacer`, so a slow frame delays the next frame, never
the control loop (which only competes with it for the GIL; see
:mod:`app.web.server`).

``server.atomic()`` holds back viser's broadcast buffer: while it is held, no page
is sent anything of the shared scene, and a page that connects is not sent its
replay of it.  So only the shared scene's writes are made inside it; the per-page
work (:class:`~app.web.declutter.PageDeclutter`: for 30 pages, most of a frame's
time) runs after it, at most every :data:`PER_PAGE_PERIOD_S`, its messages going to
single pages' buffers, which ``atomic()`` never held back.  With it inside every
frame, the block was held 86 % of the time with 30 pages, and a reloaded page took
10-60 s to receive the scene.

The publisher works at most :data:`MAX_DUTY` of the time: on a server that gets
little of the CPU its frame rate falls, rather than the other threads' share.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

import viser

from app.runtime.control_loop import ControlSource
from app.runtime.inputs import InputSlot
from app.runtime.pacing import Pacer, RateMeter
from app.runtime.threads import join_thread
from app.web.panel import Panel, PublisherStats
from app.web.scene import SceneView
from app.web.status import ReachMonitor, Status, compose_status

DEFAULT_RATE_HZ = 30.0
NUMBERS_PERIOD_S = 0.2
PLOTS_PERIOD_S = 0.5
PER_PAGE_PERIOD_S = 0.1
"""The per-page work (``per_page``) runs with a frame at most this often [s]: each
page's camera moves at the speed of a hand, and the work grows with the pages."""
MAX_DUTY = 0.5
"""The publisher works at most this share of the time: after a frame longer than its
period it rests as long as the frame took, so viser's event loop (which serves the
pages and takes their drags) gets the interpreter too.  The frame rate falls instead."""


class ScenePublisher:
    """Publishes snapshots of ``loop`` to the scene ``view`` and the ``panel``.

    Args:
        server: the viser server (for ``atomic()`` and the client count).
        loop: the control loop whose snapshots are drawn.
        view: the 3D scene.
        panel: the GUI.
        slot: the input slot (for rejection notices).
        rate_hz: frames per second [Hz].
        per_page: called after each frame (at most every :data:`PER_PAGE_PERIOD_S`),
            outside ``server.atomic()``; each sends single pages their own messages and
            returns how many.
    """

    def __init__(self, server: viser.ViserServer, loop: ControlSource, view: SceneView,
                 panel: Panel, slot: InputSlot, rate_hz: float = DEFAULT_RATE_HZ,
                 per_page: Sequence[Callable[[], int]] = ()) -> None:
        self.server = server
        self.loop = loop
        self.view = view
        self.panel = panel
        self.slot = slot
        self.rate_hz = float(rate_hz)
        self.per_page = list(per_page)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._meter = RateMeter(max(2, int(2 * rate_hz)))
        self._frame_s = 0.0
        self._writes = 0.0
        self.frames = 0
        self.errors = 0
        self.rests = 0
        """Frames after which the publisher rested (:data:`MAX_DUTY`)."""
        self.atomic_s = 0.0
        """Time spent inside ``server.atomic()`` since the start [s]."""
        self._started = time.perf_counter()

    def start(self) -> None:
        """Start the publisher thread."""
        self._thread = threading.Thread(target=self._run, name="hqp-publisher", daemon=True)
        self._thread.start()

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the thread and wait for it [s]."""
        self._stop.set()
        join_thread(self._thread, timeout_s)  # a start cut short by a stop signal too

    def stats(self) -> PublisherStats:
        """Rate, mean frame cost and writes per frame, and the number of clients."""
        return PublisherStats(self._meter.rate_hz(), self._frame_s * 1e3, self._writes,
                              len(self.server.get_clients()))

    def atomic_share(self) -> float:
        """Share of the time since the start spent inside ``server.atomic()``."""
        return self.atomic_s / max(time.perf_counter() - self._started, 1e-9)

    @contextmanager
    def _atomic(self) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            with self.server.atomic():
                yield
        finally:
            self.atomic_s += time.perf_counter() - t0

    def publish_once(self, per_page: bool = True) -> None:
        """Draw the newest snapshot now (also used by the thread): the shared scene
        inside ``server.atomic()``, then (if ``per_page``) the per-page work."""
        snap = self.loop.snapshot
        with self._atomic():
            writes = self.view.update(snap)
        for work in self.per_page if per_page else ():
            writes += work()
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
        with self._atomic():
            self.panel.update_status(Status(
                "info", f"Loading {snap.scene.scenario.name} ...", "loading"), beat=True)

    def _run(self) -> None:
        pacer = Pacer(1.0 / self.rate_hz)
        monitor = ReachMonitor()
        next_numbers = next_plots = next_pages = time.perf_counter()
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                self._announce_switch()
                pages = t0 >= next_pages
                if pages:
                    next_pages = t0 + PER_PAGE_PERIOD_S
                self.publish_once(per_page=pages)
                snap = self.loop.snapshot
                unreachable = monitor.update(snap)
                if t0 >= next_numbers:
                    next_numbers = t0 + NUMBERS_PERIOD_S
                    with self._atomic():
                        self.panel.update_numbers(snap, self.stats())
                        self.panel.update_status(
                            compose_status(snap, unreachable, self.slot.notice(), monitor))
                if t0 >= next_plots:
                    next_plots = t0 + PLOTS_PERIOD_S
                    with self._atomic():
                        self.panel.update_plots(self.loop.history.window(), len(snap.arms))
            except Exception:  # keep drawing; a broken frame must not kill the UI
                self.errors += 1
                if self.errors <= 3:
                    traceback.print_exc()
            worked = time.perf_counter() - t0
            self._frame_s = 0.9 * self._frame_s + 0.1 * worked
            pacer.wait()
            rest = worked * (1.0 - MAX_DUTY) / MAX_DUTY - (time.perf_counter() - t0 - worked)
            if rest > 0.0:
                self.rests += 1
                self._stop.wait(rest)
                pacer.restart()
            self._meter.tick()
