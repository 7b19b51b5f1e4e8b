"""The endoscope's picture in a corner of every page: what the surgeon sees while the
user orbits the room view.

viser has no second viewport, but a page can render the scene from any camera pose
on request (``ClientHandle.get_render``: the page draws one extra frame off screen
and sends it back).  Per page, a thread asks it for a small frame from the
endoscope's pose and field of view (:func:`app.scenario.viewing.endoscope_camera`)
every :data:`PIP_PERIOD_S` (longer on a slow page, :data:`PIP_DUTY`) and shows it in
that page's own HTML element, fixed to the bottom-left corner of the canvas
(``#hqp-pip``).  The page draws the frame, so a
page without a GPU pays one more small software-drawn frame per period; the picture
is then as current as the page's own drawing.  Off until switched on in the View tab
(for every page): a page without a GPU takes seconds per picture under load, and
with the picture on by default it answered drags and the server's questions late
(measured in headless Chromium, anatomy scene, on two shared cores).
"""

from __future__ import annotations

import base64
import io
import sys
import threading
import time
from typing import Any

import numpy as np
import pinocchio as pin
import viser

from app.scenario.viewing import endoscope_camera

PIP_SIZE_PX = (200, 150)
"""The picture's width and height [px] (the endoscope's 4:3)."""
PIP_PERIOD_S = 0.5
"""A page is asked for a new picture this often [s] (after the last one arrived)."""
PIP_DUTY = 4.0
"""... and at least this many times as long as the page took to draw the last one: a
page without a GPU (seconds per frame under load) spends at most a fifth of its time
on the picture, and keeps answering drags and the server's questions."""
PIP_START_S = 8.0
"""A new page is left alone this long first (its first frames, its view and renderer
questions) [s]."""
PIP_TIMEOUT_S = 30.0
"""A page that sends no picture within this long is asked again [s]."""
PIP_ID = "hqp-pip"


def pip_html(jpeg: bytes | None, shown: bool) -> str:
    """The corner element with the picture ``jpeg`` (nothing while there is none or
    the picture is off)."""
    if not shown or jpeg is None:
        return f'<div id="{PIP_ID}" data-state="off" style="display:none"></div>'
    w, h = PIP_SIZE_PX
    data = base64.b64encode(jpeg).decode("ascii")
    return (f'<div id="{PIP_ID}" data-state="on" style="position:fixed;left:12px;'
            f"bottom:56px;width:{w}px;height:{h + 18}px;z-index:20;background:#111;"
            f"border:2px solid #1d5fa8;border-radius:6px;overflow:hidden;"
            f'pointer-events:none;box-shadow:0 2px 8px rgba(0,0,0,0.4)">'
            f'<div style="color:white;font-size:11px;line-height:18px;padding:0 6px">'
            f"endoscope view (live)</div>"
            f'<img alt="endoscope view" width="{w}" height="{h}" style="display:block" '
            f'src="data:image/jpeg;base64,{data}"></div>')


def _jpeg(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(image)[..., :3].astype(np.uint8)).save(buf, "JPEG", quality=80)
    return buf.getvalue()


class ScopePicture:
    """Keeps the endoscope's picture in every page's corner.

    Args:
        server: the viser server.
        scene_of: returns the running scene and its newest snapshot (or ``None``).
    """

    def __init__(self, server: viser.ViserServer, scene_of: Any) -> None:
        self.server = server
        self.scene_of = scene_of
        self.enabled = False
        """Whether the pages show the picture (:meth:`set_enabled`)."""
        self._wake = threading.Condition()
        self.frames: dict[int, int] = {}
        """Pictures shown per client."""
        self.errors = 0

    def set_enabled(self, on: bool) -> None:
        """Show (or hide) the picture on every page."""
        with self._wake:
            self.enabled = bool(on)
            self._wake.notify_all()

    def on_connect(self, client: viser.ClientHandle) -> None:
        """Start the client's picture thread (returns at once)."""
        threading.Thread(target=self._run, args=(client,), daemon=True,
                         name=f"pip-{client.client_id}").start()

    def _pose(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        """The endoscope camera: wxyz, position [m] and vertical field of view [rad]."""
        got = self.scene_of()
        if got is None:
            return None
        scene, snap = got
        T, fov = endoscope_camera(scene, snap)
        q = pin.Quaternion(T.rotation)
        return np.array([q.w, q.x, q.y, q.z]), np.asarray(T.translation, float), float(fov)

    def _run(self, client: viser.ClientHandle) -> None:
        cid = client.client_id
        element = client.gui.add_html(pip_html(None, False), order=-1000.0)
        shown_on = False
        t_start = time.monotonic() + PIP_START_S
        while cid in self.server.get_clients() and time.monotonic() < t_start:
            time.sleep(0.2)
        while cid in self.server.get_clients():
            with self._wake:
                if not self.enabled:
                    if shown_on:
                        element.content = pip_html(None, False)
                        shown_on = False
                    self._wake.wait(1.0)
                    continue
            pose = self._pose()
            if pose is None:
                time.sleep(PIP_PERIOD_S)
                continue
            wxyz, position, fov = pose
            w, h = PIP_SIZE_PX
            t0 = time.monotonic()
            try:
                image = client.get_render(h, w, wxyz=wxyz, position=position, fov=fov,
                                          transport_format="jpeg", timeout=PIP_TIMEOUT_S)
            except TimeoutError:
                continue  # a busy page: ask again
            except Exception as exc:  # noqa: BLE001 - viser raises its own on a disconnect
                if cid not in self.server.get_clients():
                    return
                self.errors += 1
                if self.errors <= 3:
                    print(f"endoscope picture: client {cid}: {exc!r}", file=sys.stderr,
                          flush=True)
                time.sleep(1.0)
                continue
            if not self.enabled:
                continue
            element.content = pip_html(_jpeg(image), True)
            shown_on = True
            self.frames[cid] = self.frames.get(cid, 0) + 1
            time.sleep(max(PIP_PERIOD_S, PIP_DUTY * (time.monotonic() - t0)))
