"""The panel's View tab: the camera buttons (Focus, Front, Top, Endoscope, along a tool),
the endoscope's frustum and its picture in the canvas' corner."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import viser

from app.web.access import OperatorRoles
from app.web.panel_common import assign
from app.web.panel_texts import VIEW_HELP
from app.web.panel_tools import ToolsTab
from app.web.pip import ScopePicture
from app.web.view import CameraDirector


class ViewTab:
    """The View tab's widgets (built in the current ``gui`` context).

    Args:
        server: the viser server.
        roles: who may move what (the Endoscope view turns the gizmos to the camera's
            axes for a client that may move the shared settings).
        camera: the cameras (views, frustum).
        tools: the Tools tab (its gizmo frame).
    """

    def __init__(self, server: viser.ViserServer, roles: OperatorRoles,
                 camera: CameraDirector | None, tools: ToolsTab) -> None:
        self.server = server
        self.roles = roles
        self.camera = camera
        self.tools = tools
        self.pip: ScopePicture | None = None
        """The endoscope's picture in the pages' corner (the panel sets it)."""
        gui = self.server.gui
        self._views = gui.add_button_group("Camera", ("Focus", "Front", "Top", "Endoscope"))
        self._views.on_click(self._view_click)
        self._frustum = gui.add_checkbox("Show endoscope frustum", False,
                                         hint="the pyramid the Endoscope view sees")
        self._frustum.on_update(self._frustum_changed)
        self._pip = gui.add_checkbox("Endoscope picture", False,
                                     hint="a live picture from the endoscope in the "
                                          "canvas' lower left corner")
        self._pip.on_update(self._pip_changed)
        self._along_folder = gui.add_folder("Along a tool")
        self._along: Any = None
        gui.add_markdown(VIEW_HELP)

    def configure(self, arm_names: Sequence[str]) -> None:
        """A "Look along" button per arm of a freshly (re)built scene; the switches as
        the camera and the picture have them."""
        if self._along is not None:
            self._along.remove()
        with self._along_folder:
            self._along = self.server.gui.add_button_group("Look along", tuple(arm_names))
            self._along.on_click(self._along_click)
        if self.camera is not None:  # built before the panel is configured
            assign(self._frustum, self.camera.frustum_visible)
        if self.pip is not None:
            assign(self._pip, self.pip.enabled)

    async def _view_click(self, event: viser.GuiEvent[Any]) -> None:
        name = str(self._views.value).lower()
        if self.camera is not None:
            self.camera.go(event.client, name)
        if name == "endoscope" and self.roles.may_move_shared(event.client_id):
            # Moving in what the endoscope shows: the gizmos take the camera's axes.
            self.tools.use_frame("camera")

    async def _frustum_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.camera is None:
            return
        self.camera.show_frustum(bool(self._frustum.value))

    async def _pip_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.pip is None:
            return
        self.pip.set_enabled(bool(self._pip.value))

    async def _along_click(self, event: viser.GuiEvent[Any]) -> None:
        if self.camera is not None and self._along is not None:
            self.camera.go(event.client, f"along {self._along.value}")
