"""The panel's Tools tab: the active handle, motion scaling, each tool's clutch, and a
tool's target (snap to tip, home, typed position and roll-pitch-yaw)."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import viser

from app.runtime.inputs import InputSlot, InvalidInput, validate_pose
from app.runtime.snapshot import Snapshot
from app.scenario.trajectory import rotation_from_rpy
from app.web.access import OperatorRoles
from app.web.panel_common import assign, rotation_of_wxyz, rpy_of_wxyz
from app.web.scene import SceneView
from app.web.scene_targets import GIZMO_FRAMES, MOTION_SCALES

ENTRY_DIGITS_MM = 2
"""Decimals of the target position fields [mm]."""
ENTRY_DIGITS_DEG = 1
"""Decimals of the target rotation fields [deg]."""
ENTRY_TOL = 1e-6
"""A target field differs from what it showed by more than this [mm or deg]: typed."""


def _same(value: object, shown: Sequence[float]) -> bool:
    """Whether a vector field still holds ``shown`` (within :data:`ENTRY_TOL`)."""
    try:
        v = np.array(value, float)
    except (TypeError, ValueError):
        return False
    return v.shape == (len(shown),) and bool(np.all(np.abs(v - np.array(shown)) <= ENTRY_TOL))


class ToolsTab:
    """The Tools tab's widgets (built in the current ``gui`` context).

    Args:
        server: the viser server.
        slot: where targets go.
        roles: who may move what.
        view: the scene (its gizmos, clutches and applied targets).
    """

    def __init__(self, server: viser.ViserServer, slot: InputSlot, roles: OperatorRoles,
                 view: SceneView | None) -> None:
        self.server = server
        self.slot = slot
        self.roles = roles
        self.view = view
        self.snap: Snapshot | None = None
        """The newest snapshot (the panel sets it)."""
        self._entry_shown: tuple[int, tuple[float, ...], tuple[float, ...]] | None = None
        """What the target fields last showed: arm, position [mm], rpy [deg]."""
        gui = server.gui
        self._active = gui.add_dropdown("Active handle", ("all",), initial_value="all",
                                        hint="only this gizmo is shown and can be grabbed")
        self._scale = gui.add_dropdown("Motion scale", tuple(MOTION_SCALES), initial_value="1:1",
                                       hint="hand : tip motion of every tool gizmo")
        self._frame = gui.add_dropdown("Gizmo frame", GIZMO_FRAMES, initial_value="tool",
                                       hint="the axes of the target gizmos: the tool's, the "
                                            "world's or the endoscope camera's (chosen by "
                                            "the Endoscope view)")
        self._clutch_folder = gui.add_folder("Clutch (engaged: the gizmo moves the target)")
        self._clutches: list[Any] = []
        with gui.add_folder("Target of a tool"):
            self._tool = gui.add_dropdown("Tool", ("-",), initial_value="-")
            self._recover = gui.add_button_group("Recover", ("Snap target to tip", "Home"))
            with gui.add_form(None) as form:
                self._entry_pos = gui.add_vector3("Position [mm]", (0.0, 0.0, 0.0), step=0.5)
                self._entry_rpy = gui.add_vector3("Rotation rpy [deg]", (0.0, 0.0, 0.0),
                                                  step=1.0)
                enter = gui.add_button("Apply target")
            # Shown to the resolution the fields are filled with (0.01 mm, 0.1 deg): a
            # page sends back what it shows, so an untouched field must show it whole.
            self._entry_pos.precision = ENTRY_DIGITS_MM
            self._entry_rpy.precision = ENTRY_DIGITS_DEG
            self._entry = form
        self._active.on_update(self._active_changed)
        self._frame.on_update(self._frame_changed)
        self._scale.on_update(self._scale_changed)
        self._tool.on_update(self._tool_changed)
        self._recover.on_click(self._recover_click)
        form.on_submit(self._entry_submitted)
        enter.on_click(self._entry_submitted)

    def configure(self, arm_names: Sequence[str], obstacle_names: Sequence[str]) -> None:
        """The tools and obstacles of a freshly (re)built scene (``arm_names``: those a
        user steers; an endoscope holder that follows the tips has no handle)."""
        self._active.options = ("all", *arm_names, *obstacle_names)
        assign(self._active, "all")
        self._tool.options = tuple(arm_names)
        assign(self._tool, arm_names[0])
        self._show_entry(self._arm_index(arm_names[0]))
        for h in self._clutches:
            h.remove()
        self._clutches = []
        with self._clutch_folder:
            for name in arm_names:
                c = self.server.gui.add_checkbox(f"Clutch {name}", True)
                c.on_update(self._make_clutch_cb(self._arm_index(name)))
                self._clutches.append(c)

    # ----------------------------------------------------------- callbacks
    def _arm_index(self, name: str) -> int:
        names = list(self.roles.tools)
        return names.index(name) if name in names else -1

    async def _active_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.view is None:
            return
        self.view.set_active(str(self._active.value))

    async def _frame_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.view is None:
            return
        frame = str(self._frame.value)
        if frame not in GIZMO_FRAMES or not self.roles.may_move_shared(event.client_id):
            assign(self._frame, self.view.gizmo_frame)
            return
        self.view.set_gizmo_frame(frame)

    def use_frame(self, frame: str) -> None:
        """Draw the target gizmos in ``frame`` and show it (the Endoscope view chooses
        the camera's)."""
        if self.view is None or frame not in GIZMO_FRAMES:
            return
        self.view.set_gizmo_frame(frame)
        assign(self._frame, frame)

    def show_frame(self) -> None:
        """Show the frame the gizmos are drawn in."""
        if self.view is not None:
            assign(self._frame, self.view.gizmo_frame)

    async def _scale_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.view is None:
            return
        scale = MOTION_SCALES.get(str(self._scale.value))
        if scale is None or not self.roles.may_move_shared(event.client_id):
            assign(self._scale, next(k for k, v in MOTION_SCALES.items()
                                     if v == self.view.motion_scale))
            return
        self.view.set_motion_scale(scale)

    def _make_clutch_cb(self, arm: int) -> Callable[[viser.GuiEvent[Any]], Any]:
        async def on_clutch(event: viser.GuiEvent[Any]) -> None:
            if event.client_id is None or self.view is None:
                return
            handle = event.target
            if not self.roles.may_move_tool(arm, event.client_id):
                assign(handle, self.view.clutch[arm] if arm < len(self.view.clutch) else True)
                return
            self.view.set_clutch(arm, bool(handle.value))
        return on_clutch

    # ----------------------------------------------------------- target fields
    def _entry_of(self, arm: int) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """Arm ``arm``'s current target as the fields show it: position [mm] and roll,
        pitch, yaw [deg], rounded to the fields' resolution."""
        if self.view is None:
            return None
        t = self.view.target_of(arm)
        if t is None:
            return None
        rpy = rpy_of_wxyz(t[1])
        return (tuple(round(float(v) * 1e3, ENTRY_DIGITS_MM) for v in t[0]),
                tuple(round(math.degrees(float(v)), ENTRY_DIGITS_DEG) for v in rpy))

    def _show_entry(self, arm: int) -> None:
        """Fill the numeric target fields with arm ``arm``'s target [mm, deg]."""
        shown = self._entry_of(arm)
        if shown is None:
            return
        assign(self._entry_pos, shown[0])
        assign(self._entry_rpy, shown[1])
        self._entry_shown = (arm, *shown)

    def refresh_entry(self) -> None:
        """Keep the target fields on the selected tool's target, whoever moved it last
        (a gizmo drag, another page, the scenario, snap or home); fields that a user
        has edited but not applied are left as typed (see :meth:`_entry_submitted`)."""
        arm = self._arm_index(str(self._tool.value))
        if arm < 0:
            return
        shown = self._entry_shown
        if shown is None or shown[0] != arm:
            self._show_entry(arm)
            return
        if not (_same(self._entry_pos.value, shown[1]) and _same(self._entry_rpy.value, shown[2])):
            return  # being edited
        now = self._entry_of(arm)
        if now is not None and (now[0], now[1]) != (shown[1], shown[2]):
            self._show_entry(arm)

    async def _tool_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None:
            return
        self._show_entry(self._arm_index(str(self._tool.value)))

    def _put(self, arm: int, client_id: int | None, position_m: np.ndarray, R: np.ndarray,
             what: str) -> None:
        """Apply a target from the panel (checked like a gizmo's)."""
        if self.view is None or arm < 0 or client_id is None:
            return
        if not self.roles.may_move_tool(arm, client_id):
            self.slot.notify(f"{what} refused: you do not hold {self.roles.tools[arm]}")
            return
        if self.snap is None:
            return
        trocar = np.asarray(self.snap.scene.scenario.arms[arm].trocar_m, float)
        import pinocchio as pin
        q = pin.Quaternion(R)
        try:
            pose = validate_pose(position_m, [q.w, q.x, q.y, q.z], trocar)
        except InvalidInput as exc:
            self.slot.notify(f"{what} rejected: {exc}")
            return
        self.view.put_target(arm, pose)
        self._show_entry(arm)

    async def _recover_click(self, event: viser.GuiEvent[Any]) -> None:
        arm = self._arm_index(str(self._tool.value))
        snap = self.snap
        if snap is None or arm < 0 or arm >= len(snap.arms):
            return
        if str(self._recover.value) == "Home":
            T = snap.scene.trajectories[arm].sample(0.0).T_world_target
            self._put(arm, event.client_id, T.translation, T.rotation, "home")
        else:
            T = snap.arms[arm].T_world_tip
            self._put(arm, event.client_id, T.translation, T.rotation, "snap to tip")

    async def _entry_submitted(self, event: viser.GuiEvent[Any]) -> None:
        """Apply the typed target: the components typed since the fields last showed the
        target replace those of the *current* target, the others are kept as they are
        now.  A field that showed an old target while the tool moved therefore never
        sends the tool back there (typing y = 5 moves the target in y only)."""
        arm = self._arm_index(str(self._tool.value))
        try:
            typed_p = np.array(self._entry_pos.value, float)
            typed_rpy = np.array(self._entry_rpy.value, float)
        except (TypeError, ValueError):
            self.slot.notify("target entry rejected: not numbers")
            return
        if (typed_p.shape != (3,) or typed_rpy.shape != (3,)
                or not np.all(np.isfinite(np.r_[typed_p, typed_rpy]))):
            self.slot.notify("target entry rejected: not 3 finite numbers each")
            return
        current = self.view.target_of(arm) if self.view is not None else None
        shown = self._entry_shown
        if current is None or shown is None or shown[0] != arm:
            self._put(arm, event.client_id, typed_p * 1e-3,
                      rotation_from_rpy(tuple(np.radians(typed_rpy))), "target entry")
            return
        p_changed = np.abs(typed_p - np.array(shown[1])) > ENTRY_TOL
        r_changed = np.abs(typed_rpy - np.array(shown[2])) > ENTRY_TOL
        if not p_changed.any() and not r_changed.any():
            return  # nothing typed (Enter, or the focus left an untouched field)
        p = np.where(p_changed, typed_p * 1e-3, current[0])
        if r_changed.any():
            rpy = np.where(r_changed, np.radians(typed_rpy), rpy_of_wxyz(current[1]))
            R = rotation_from_rpy((float(rpy[0]), float(rpy[1]), float(rpy[2])))
        else:
            R = rotation_of_wxyz(current[1])
        self._put(arm, event.client_id, p, R, "target entry")
