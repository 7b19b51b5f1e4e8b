"""The browser camera and the page itself: framing, presets, endoscope, page script.

Wiring only: the numbers come from :mod:`app.scenario.viewing`.

- The initial camera (what a freshly connected client is sent) frames the surgical
  site of the running scene (:func:`app.scenario.viewing.frame_site`); a scenario switch
  reframes it and every connected client's camera.
- Per client, the camera is kept in the browser's localStorage with the scenario
  it belongs to (key :data:`STORAGE_KEY`): a reload of the same scenario comes back
  to the same view, another scenario starts framed.
- The panel's view buttons act on the clicking client's camera only.
- The page script (:mod:`app.web.page`) is sent to every page.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import viser
from viser import _messages

from app.runtime.snapshot import Snapshot
from app.scenario.scene import Scene
from app.scenario.viewing import (
    VIEW_DIRECTIONS,
    CameraView,
    camera_view_of,
    endoscope_camera,
    frame_site,
    frame_site_above,
    tool_direction,
)
from app.web.buffer_events import page_may_have_left
from app.web.declutter import Label
from app.web.page import (
    HEARTBEAT_PERIOD_S,
    NOTICE_SEEN_KEY,
    PAGE_TITLE,
    RENDERER_KEY,
    SOFTWARE_NOTICE_ID,
    SOFTWARE_NOTICE_S,
    STALE_S,
    VISER_STORAGE_PREFIX,
    page_script,
)
from app.web.scene import WALL_NODE

__all__ = ["FRUSTUM_LABEL", "FRUSTUM_NODE", "HEARTBEAT_PERIOD_S", "NOTICE_SEEN_KEY",
           "PAGE_TITLE", "RENDERER_KEY", "SOFTWARE_NOTICE_ID", "SOFTWARE_NOTICE_S", "STALE_S",
           "STORAGE_KEY", "VISER_STORAGE_PREFIX", "CameraDirector", "frustum_shown_by_default",
           "page_script"]

STORAGE_KEY = "hqp-camera"
STORE_PERIOD_S = 1.0
"""A client's camera is written to its localStorage at most this often [s]."""
RENDERER_WAIT_S = 60.0
"""How long a new client's page is given to say which renderer draws it."""
RENDERER_POLL_S = 0.2
"""Pause between two questions to a page that has not said yet [s]."""
FAST_LIGHT_NODE = "/fast_drawing_light"
ENDOSCOPE_ASPECT = 4.0 / 3.0
FRUSTUM_SCALE_M = 0.012
FRUSTUM_NODE = "/endoscope"
FRUSTUM_LABEL = "endoscope view"
"""The frustum's label (node ``/endoscope/label``, at its far end)."""


def frustum_shown_by_default(scene: Scene) -> bool:
    """Whether the endoscope frustum is drawn when a scene starts: only where an arm
    holds the endoscope (its ``camera_frame``), which the frustum then follows.  Other
    scenes look through a virtual laparoscope (the *Endoscope* view) whose pyramid,
    drawn in their default view, sat unexplained over the left target; the View tab
    shows it on demand."""
    return any(getattr(a, "camera_frame", None) is not None for a in scene.arms)


def _tips(snap: Snapshot) -> list[np.ndarray]:
    return [a.T_world_tip.translation.copy() for a in snap.arms]


def _key(scene: Scene) -> str:
    src = scene.scenario.source
    return src.name if src is not None else scene.scenario.name


class CameraDirector:
    """Frames the site for new clients, keeps each client's view, moves cameras on request.

    Args:
        server: the viser server.
    """

    def __init__(self, server: viser.ViserServer) -> None:
        self.server = server
        self._lock = threading.Lock()
        self._scene: Scene | None = None
        self._snap: Snapshot | None = None
        self._default: CameraView | None = None
        self._stored_at: dict[int, float] = {}
        self._frustum: viser.CameraFrustumHandle | None = None
        self._frustum_lock = threading.Lock()
        self.frustum_visible = False
        """Whether the endoscope frustum is drawn (the scene's default on a build,
        :func:`frustum_shown_by_default`; :meth:`show_frustum` changes it)."""
        self._moving_scope = False
        self.on_visibility: list[Callable[[], None]] = []
        """Called when the frustum is (re)created: it is shown on every page again."""
        self._scope_pose: np.ndarray | None = None
        self._software: set[int] = set()
        self._moved: dict[int, CameraView] = {}
        """The last view a button gave each client (:meth:`go`): the first framing,
        which waits for the page's stored view, gives that view again instead of
        undoing it (again, not skipped: a page that has not set up its camera yet
        keeps viser's initial field of view otherwise, seen in Chromium)."""
        server._websock_server.queue_message(  # viser's own message (it loads plotly so)
            _messages.RunJavascriptMessage(source=page_script()))

    # ----------------------------------------------------------- scene
    def build(self, snap: Snapshot) -> None:
        """A (new) scene: frame it for new clients and reframe every connected client."""
        view = frame_site(snap.scene, _tips(snap))
        with self._lock:
            self._scene, self._snap, self._default = snap.scene, snap, view
        ic = self.server.initial_camera
        ic.position = tuple(view.position_m)
        ic.look_at = tuple(view.look_at_m)
        ic.up = tuple(view.up)
        ic.fov = view.fov_rad
        ic.near = 0.005
        software = self.software_clients()
        for client in list(self.server.get_clients().values()):
            self._apply(client, view)
            if client.client_id in software:  # the new scene has its own wall node
                self.fast_drawing(client)
        self._moving_scope = any(getattr(a, "camera_frame", None) is not None
                                 for a in snap.scene.arms)
        self.show_frustum(frustum_shown_by_default(snap.scene))

    def show_frustum(self, visible: bool) -> None:
        """Draw the endoscope frustum with its label (node :data:`FRUSTUM_NODE`) at the
        scope's current pose, or remove it, for every client.

        Removed, not hidden: a hidden camera frustum made viser's client (1.1.1,
        Chromium with SwiftShader) draw none of the scene's labels."""
        with self._frustum_lock:
            self.frustum_visible = bool(visible)
            if self._frustum is not None:
                self._frustum.remove()
                self._frustum = None
            self._scope_pose = None
            scene, snap = self._scene, self._snap
            if not self.frustum_visible or scene is None:
                return
            T, fov = endoscope_camera(scene, snap)
            self._frustum = self.server.scene.add_camera_frustum(
                FRUSTUM_NODE, fov=fov, aspect=ENDOSCOPE_ASPECT, scale=FRUSTUM_SCALE_M,
                thickness=1.5, thickness_units="screen", color=(60, 60, 60),
                wxyz=pin.Quaternion(T.rotation).coeffs()[[3, 0, 1, 2]],
                position=T.translation, cast_shadow=False, receive_shadow=False)
            # The label at the far end, on the optical axis (+z of the camera frame).
            self.server.scene.add_label(f"{FRUSTUM_NODE}/label", FRUSTUM_LABEL,
                                        position=(0.0, 0.0, FRUSTUM_SCALE_M),
                                        anchor="bottom-center", font_screen_scale=0.75)
        for cb in self.on_visibility:
            cb()

    def scene_and_snapshot(self) -> tuple[Scene, Snapshot] | None:
        """The running scene and the newest snapshot drawn (``None`` before a build)."""
        scene, snap = self._scene, self._snap
        return None if scene is None or snap is None else (scene, snap)

    def labels(self) -> list[Label]:
        """The frustum's label, placed after the scene's own (:mod:`app.web.declutter`)."""
        frustum = self._frustum
        if frustum is None:
            return []
        w, x, y, z = (float(v) for v in frustum.wxyz)
        R = pin.Quaternion(w, x, y, z).toRotationMatrix()
        return [Label(f"{FRUSTUM_NODE}/label",
                      np.asarray(frustum.position, float) + FRUSTUM_SCALE_M * R[:, 2],
                      FRUSTUM_LABEL, "bottom-center", 3, True)]

    def handles(self) -> list[tuple[str, np.ndarray, bool]]:
        """The frustum (with its label), which sits at the lens: hidden on a page whose
        camera is there (:class:`app.web.declutter.PageDeclutter`)."""
        frustum = self._frustum
        if frustum is None:
            return []
        return [(FRUSTUM_NODE, np.asarray(frustum.position, float), True)]

    def update(self, snap: Snapshot) -> int:
        """Follow an arm's camera frame with the frustum; node properties written."""
        self._snap = snap
        if not self._moving_scope or self._frustum is None:
            return 0
        T, _ = endoscope_camera(snap.scene, snap)
        pose = np.concatenate([T.translation, pin.Quaternion(T.rotation).coeffs()[[3, 0, 1, 2]]])
        with self._frustum_lock:
            if self._frustum is None or (self._scope_pose is not None
                                         and np.allclose(pose, self._scope_pose, atol=1e-6)):
                return 0
            self._scope_pose = pose
            self._frustum.position = pose[:3]
            self._frustum.wxyz = pose[3:]
        return 2

    # ----------------------------------------------------------- clients
    def on_connect(self, client: viser.ClientHandle) -> None:
        """Start the client's first view and its renderer question, each on a thread
        of its own, and return at once: both wait for the page (up to 3 s each), and a
        callback that waited would hold one of viser's worker threads, which also run
        every other client's callbacks (30 pages that never answer held them all)."""
        threading.Thread(target=self._match_renderer, args=(client,), daemon=True,
                         name=f"renderer-{client.client_id}").start()
        threading.Thread(target=self._first_view, args=(client,), daemon=True,
                         name=f"first-view-{client.client_id}").start()

    def _first_view(self, client: viser.ClientHandle) -> None:
        """Restore the client's stored view of this scenario, else frame the site; then
        keep its view stored (also when no scene is built yet: nothing to do)."""
        with self._lock:
            scene, view = self._scene, self._default
        if scene is None or view is None:
            return
        stored: CameraView | None = None
        try:
            raw = client.local_storage.get_item(STORAGE_KEY, timeout=3.0)

            data = json.loads(raw) if raw else None
            if isinstance(data, dict) and data.get("scenario") == _key(scene):
                vals = [np.array(data[k], float) for k in ("position", "look_at", "up")]
                if all(v.shape == (3,) and np.all(np.isfinite(v)) for v in vals):
                    stored = CameraView(vals[0], vals[1], vals[2], view.fov_rad)
        except (RuntimeError, TimeoutError, ValueError, KeyError, TypeError):
            stored = None
        if client.client_id not in self.server.get_clients():
            return  # it left while its storage was read (up to 3 s): nothing to move
        with self._lock:
            moved = self._moved.get(client.client_id)
        # A view button pressed meanwhile wins over the first framing.
        self._apply(client, moved if moved is not None else stored if stored is not None
                    else self._framing_for(client, view))

        @client.camera.on_update
        def _(cam: viser.CameraHandle) -> None:
            now = time.monotonic()
            if now - self._stored_at.get(client.client_id, 0.0) < STORE_PERIOD_S:
                return
            self._stored_at[client.client_id] = now
            current = self._scene
            if current is None:
                return
            vectors = {"position": [float(v) for v in cam.position],
                       "look_at": [float(v) for v in cam.look_at],
                       "up": [float(v) for v in cam.up_direction]}
            if all(math.isfinite(v) for vs in vectors.values() for v in vs):
                client.local_storage.set_item(STORAGE_KEY, json.dumps(
                    {"scenario": _key(current), **vectors}))

    def _match_renderer(self, client: viser.ClientHandle) -> None:
        """Give ``client`` the plain drawing if its page draws with a software WebGL."""
        if self._page_renderer(client) != "software":
            return
        with self._lock:
            if client.client_id not in self.server.get_clients():
                return  # gone meanwhile
            self._software.add(client.client_id)
        self.fast_drawing(client)

    def _page_renderer(self, client: viser.ClientHandle) -> str:
        """``software`` or ``gpu`` as the page script found it, ``unknown`` if the page
        did not say within :data:`RENDERER_WAIT_S` or is gone.

        The script and this question race on a fresh page (the script runs when the
        page has replayed the scene, the question is answered at once), and a page
        busy drawing its first frames in software answers seconds late (the anatomy
        scene, headless Chromium: more than a second), so the question is asked
        again until the script has written its answer.
        """
        deadline = time.monotonic() + RENDERER_WAIT_S
        while True:
            if client.client_id not in self.server.get_clients():
                return "unknown"  # gone: a closed connection only times out
            try:
                value = client.local_storage.get_item(RENDERER_KEY, timeout=2.0)
            except RuntimeError:
                return "unknown"  # disconnected, or the page forbids localStorage
            except TimeoutError:
                value = None  # a page busy with its first frames answers late
            if value in ("software", "gpu"):
                return value
            if time.monotonic() >= deadline:
                return "unknown"
            time.sleep(RENDERER_POLL_S)

    def _framing_for(self, client: viser.ClientHandle, view: CameraView) -> CameraView:
        """``view``, or on a portrait canvas (a phone, where the panel is a sheet over
        the lower part) the site framed into the canvas' top part
        (:func:`app.scenario.viewing.frame_site_above`)."""
        cam = client.camera
        if not getattr(cam, "_state", None) or cam._state.update_timestamp == 0.0:
            return view  # the page has not reported its canvas yet
        w, h = float(cam.image_width), float(cam.image_height)
        scene, snap = self._scene, self._snap
        if not (w > 0.0 and h > w) or scene is None or snap is None:
            return view
        return frame_site_above(scene, _tips(snap), aspect=w / h)

    def forget(self, client: viser.ClientHandle) -> None:
        self._stored_at.pop(client.client_id, None)
        with self._lock:
            self._software.discard(client.client_id)
            self._moved.pop(client.client_id, None)

    def software_clients(self) -> set[int]:
        """Ids of the connected clients whose page draws with a software WebGL."""
        with self._lock:
            return set(self._software)

    @staticmethod
    def fast_drawing(client: viser.ClientHandle) -> None:
        """Draw ``client``'s scene cheaply: no environment map, no shadows, no
        abdominal wall (a large translucent surface), a hemisphere light instead.

        For pages drawn by a software WebGL (no GPU: headless browsers, many
        remote desktops).  Measured in headless Chromium with SwiftShader, teleop
        scene, 956x800 canvas: 0.6 frames/s with viser's default drawing, 5 with
        the environment map and shadows off, 11 with the wall hidden too; a status
        change is seen one frame after it arrives.  Per client: a page with a GPU
        keeps the full drawing.
        """
        with page_may_have_left(client):
            client.scene.configure_environment_map(None)
            client.scene.configure_default_lights(True, cast_shadow=False)
            client.scene.add_light_hemisphere(FAST_LIGHT_NODE, sky_color=(255, 255, 255),
                                              ground_color=(120, 120, 120), intensity=2.0)
            client._websock_connection.queue_message(  # no per-client visibility API
                _messages.SetSceneNodeVisibilityMessage(WALL_NODE, False))

    @staticmethod
    def _apply(client: viser.ClientHandle, view: CameraView) -> None:
        cam = client.camera
        with page_may_have_left(client), client.atomic():
            cam.up_direction = tuple(view.up)
            cam.position = tuple(view.position_m)
            cam.look_at = tuple(view.look_at_m)
            cam.fov = view.fov_rad
            cam.near = 0.005

    def preset(self, name: str) -> CameraView | None:
        """The view called ``name``: ``focus``, ``front``, ``top``, ``endoscope`` or
        ``along <arm>``; ``None`` without a scene or for an unknown name."""
        scene, snap = self._scene, self._snap
        if scene is None or snap is None:
            return None
        tips = _tips(snap)
        if name == "focus":
            return frame_site(scene, tips)
        if name in ("front", "top"):
            return frame_site(scene, tips, VIEW_DIRECTIONS[name])
        if name == "endoscope":
            T, fov = endoscope_camera(scene, snap)
            return camera_view_of(T, fov)
        if name.startswith("along "):
            arm = name[len("along "):]
            names = [a.name for a in scene.arms]
            if arm not in names:
                return None
            i = names.index(arm)
            d = tool_direction(np.asarray(scene.scenario.arms[i].trocar_m, float), tips[i])
            return frame_site(scene, tips, d)
        return None

    def go(self, client: viser.ClientHandle | None, name: str) -> bool:
        """Move ``client``'s camera to the preset ``name``; whether it moved."""
        view = self.preset(name)
        if client is None or view is None:
            return False
        if name == "focus":
            view = self._framing_for(client, view)
        with self._lock:
            self._moved[client.client_id] = view
        self._apply(client, view)
        return True

