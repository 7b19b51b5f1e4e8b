"""What each page hides of the shared scene, for its own camera: handles at the
camera and labels that would cover others.

- A gizmo is drawn over everything (``depth_test=False``) and grows as the camera
  comes near; one at the camera fills the view and catches every click (the
  endoscope holder's target sat on the lens in the *Endoscope* view, and no other
  handle could be grabbed).  Each handle whose centre is within
  :data:`NEAR_CAMERA_M` of a page's camera is hidden on that page, the endoscope
  frustum and its label too, until the camera moves away.
- Labels are laid out per page: projected with that page's camera and canvas,
  taken in order of priority (targets, trocars, obstacles, the frustum), and a
  label whose box would overlap one already placed is hidden on that page.

Only that page is sent the visibility (viser's per-connection message); the scene's
own visibility (the Active handle choice) goes to every page, and when it changes
(:meth:`PageDeclutter.invalidate`) each page's hidden set is sent again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable
from typing import NamedTuple

import numpy as np
import viser
from viser import _messages

from app.scenario.viewing import CameraView, project
from app.web.buffer_events import page_may_have_left

NEAR_CAMERA_M = 0.04
"""A handle this close to a page's camera is hidden on that page [m] (about two gizmo
arrow lengths; the instruments' targets sit 80-90 mm from the endoscope's lens)."""
CHAR_PX = 5.6
"""Width of a label's character on the page [px] (viser's labels at a font scale of
0.75, measured in Chromium: 'obstacle vessel' is ~80 px wide)."""
LABEL_PAD_PX = (10.0, 18.0)
"""A label's box beyond its text: width and height [px]."""

Handle = tuple[str, np.ndarray, bool]
"""A node name, its world position [m] and whether the scene shows it."""


class Label(NamedTuple):
    """A label node as the page draws it."""

    name: str
    position_m: np.ndarray
    text: str
    anchor: str
    """``top-center`` (below its point) or ``bottom-center`` (above it)."""
    priority: int
    """Lower first: placed before the others."""
    shown: bool


def near_handles(handles: Iterable[Handle], camera_m: np.ndarray,
                 near_m: float = NEAR_CAMERA_M) -> set[str]:
    """The shown handles within ``near_m`` of ``camera_m``."""
    c = np.asarray(camera_m, float)
    return {name for name, p, shown in handles
            if shown and float(np.linalg.norm(np.asarray(p, float) - c)) < near_m}


def label_box(label: Label, px: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """A label's box on the page: x0, y0, x1, y1 [px]."""
    w = (len(label.text) * CHAR_PX + LABEL_PAD_PX[0]) * scale
    h = LABEL_PAD_PX[1] * scale
    x, y = float(px[0]), float(px[1])
    y0 = y if label.anchor.startswith("top") else y - h
    return np.array([x - w / 2, y0, x + w / 2, y0 + h])


def covered_labels(labels: Iterable[Label], view: CameraView, width_px: float,
                   height_px: float, hidden: Iterable[str] = ()) -> set[str]:
    """The labels to hide so that no two shown ones overlap on a ``width_px`` x
    ``height_px`` page seen from ``view``: placed by priority, a label over one already
    placed is left out.  Labels under a node in ``hidden`` are not placed."""
    placed: list[np.ndarray] = []
    out: set[str] = set()
    hidden = set(hidden)
    todo = [lab for lab in labels if lab.shown
            and not any(lab.name.startswith(h + "/") or lab.name == h for h in hidden)]
    todo.sort(key=lambda lab: lab.priority)
    if not todo:
        return out
    pts = project(np.array([lab.position_m for lab in todo]), view, width_px, height_px)
    for lab, px in zip(todo, pts, strict=True):
        if not np.all(np.isfinite(px)):
            continue  # behind the camera: not drawn anyway
        box = label_box(lab, px)
        if any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3]
               for b in placed):
            out.add(lab.name)
        else:
            placed.append(box)
    return out


class PageDeclutter:
    """Keeps, per page, the handles at its camera and the covered labels hidden (see
    the module docstring).

    Args:
        server: the viser server.
        handles: each returns handles (:data:`Handle`) to check.
        labels: each returns labels (:class:`Label`) to lay out.
    """

    def __init__(self, server: viser.ViserServer,
                 handles: Iterable[Callable[[], Iterable[Handle]]] = (),
                 labels: Iterable[Callable[[], Iterable[Label]]] = ()) -> None:
        self.server = server
        self.handle_sources = list(handles)
        self.label_sources = list(labels)
        self.generation = 0
        self._seen = -1
        self._hidden: dict[int, set[str]] = {}
        self._lock = threading.Lock()

    def invalidate(self) -> None:
        """The scene has (re)sent its own visibility: send each page's hidden set again."""
        self.generation += 1

    def _handles(self) -> list[Handle]:
        return [h for source in self.handle_sources for h in source()]

    def _labels(self) -> list[Label]:
        return [lab for source in self.label_sources for lab in source()]

    def update(self) -> int:
        """Check every page; the visibility messages sent."""
        handles, labels = self._handles(), self._labels()
        shown = {name: s for name, _, s in handles} | {lab.name: lab.shown for lab in labels}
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
                w, h = float(cam.image_width), float(cam.image_height)
                if w > 0 and h > 0:
                    view = CameraView(np.asarray(cam.position, float),
                                      np.asarray(cam.look_at, float),
                                      np.asarray(cam.up_direction, float), float(cam.fov))
                    near |= covered_labels(labels, view, w, h, near)
                was = self._hidden.get(cid, set())
                if near == was:
                    continue
                conn = client._websock_connection  # viser has no per-client visibility API
                with page_may_have_left(client):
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
        """The nodes hidden on page ``client_id`` now."""
        with self._lock:
            return set(self._hidden.get(client_id, set()))
