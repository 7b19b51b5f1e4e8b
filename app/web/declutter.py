"""Handles at a page's own camera are hidden on that page.

A gizmo is drawn over everything (``depth_test=False``) and grows as the camera
comes near; one at the camera fills the view and catches every click (the endoscope
holder's target sat on the lens in the *Endoscope* view, and no other handle could be
grabbed).  Per page, every frame, each handle whose centre is within
:data:`NEAR_CAMERA_M` of that page's camera is hidden on that page only, and shown
again once the camera has moved away; other pages are not touched.  The same goes for
the endoscope frustum and its label, which sit at the lens.

The scene's own visibility (the Active handle choice) is sent to every page; when it
changes (:attr:`NearCameraGuard.generation`), each page's hidden set is sent again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable

import numpy as np
import viser
from viser import _messages

NEAR_CAMERA_M = 0.04
"""A handle this close to a page's camera is hidden on that page [m] (about two gizmo
arrow lengths; the instruments' targets sit 80-90 mm from the endoscope's lens)."""

Handle = tuple[str, np.ndarray, bool]
"""A node name, its world position [m] and whether the scene shows it."""


def near_handles(handles: Iterable[Handle], camera_m: np.ndarray,
                 near_m: float = NEAR_CAMERA_M) -> set[str]:
    """The shown handles within ``near_m`` of ``camera_m``."""
    c = np.asarray(camera_m, float)
    return {name for name, p, shown in handles
            if shown and float(np.linalg.norm(np.asarray(p, float) - c)) < near_m}


class NearCameraGuard:
    """Keeps, per page, the handles at its camera hidden (see the module docstring).

    Args:
        server: the viser server.
        sources: each returns handles (:data:`Handle`) to check.
    """

    def __init__(self, server: viser.ViserServer,
                 sources: Iterable[Callable[[], Iterable[Handle]]] = ()) -> None:
        self.server = server
        self.sources = list(sources)
        self.generation = 0
        """Raised by the scene whenever it sends every page a visibility of its own."""
        self._seen = -1
        self._hidden: dict[int, set[str]] = {}
        self._lock = threading.Lock()

    def invalidate(self) -> None:
        """The scene has (re)sent its own visibility: send each page's hidden set again."""
        self.generation += 1

    def handles(self) -> list[Handle]:
        out: list[Handle] = []
        for source in self.sources:
            out.extend(source())
        return out

    def update(self) -> int:
        """Check every page; the visibility messages sent."""
        handles = self.handles()
        shown = {name: s for name, _, s in handles}
        sent = 0
        with self._lock:
            if self._seen != self.generation:
                self._seen = self.generation
                self._hidden = {}  # the scene's message showed them again on every page
            clients = self.server.get_clients()
            for cid in [c for c in self._hidden if c not in clients]:
                del self._hidden[cid]
            for cid, client in clients.items():
                cam = client.camera
                state = getattr(cam, "_state", None)
                if state is None or state.update_timestamp == 0.0:
                    continue  # the page has not reported its camera yet
                near = near_handles(handles, np.asarray(cam.position, float))
                was = self._hidden.get(cid, set())
                if near == was:
                    continue
                conn = client._websock_connection  # viser has no per-client visibility API
                for name in near - was:
                    conn.queue_message(_messages.SetSceneNodeVisibilityMessage(name, False))
                    sent += 1
                for name in was - near:
                    if name in shown:  # still in the scene: as the scene shows it
                        conn.queue_message(_messages.SetSceneNodeVisibilityMessage(
                            name, shown[name]))
                        sent += 1
                self._hidden[cid] = near
        return sent

    def hidden(self, client_id: int) -> set[str]:
        """The handles hidden on page ``client_id`` now."""
        with self._lock:
            return set(self._hidden.get(client_id, set()))
