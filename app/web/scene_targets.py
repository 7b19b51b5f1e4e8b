"""The tools' target gizmos of the scene view: each tool's 6D gizmo with its label and
accent, what a drag of it does, and the frame its arrows and rings are drawn in.

Gizmo motion: a gizmo update moves the target by the gizmo's motion divided by
the motion scale (:data:`MOTION_SCALES`) while that tool's clutch is engaged;
with the clutch released the gizmo moves alone, and re-engaging continues from
the current target.  An update from a client that may not move that tool
(:mod:`app.web.access`), or a pose that is not valid, puts the gizmo back.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import viser

from app.colours import arm_colour
from app.model.robot import ArmModel
from app.runtime.inputs import InputSlot, InvalidInput, PoseInput, validate_pose
from app.runtime.snapshot import Snapshot
from app.runtime.teleop import scaled_target
from app.scenario.viewing import endoscope_camera
from app.web.access import OperatorRoles
from app.web.scene_arms import ArmNodes, wxyz_of
from app.web.scene_obstacles import IDENTITY_WXYZ, UNIT_TOL, GizmoPoses

TARGET_ACCENT_RADIUS_M = 0.0025
"""Sphere in the arm's colour at the centre of each target gizmo [m]."""
TARGET_GIZMO_SCALE_M = 0.022
"""Arrow length of a target gizmo [m]: a few cm at the site, smaller than the
targets' spacing so two gizmos never cover each other."""
TARGET_LABEL_Z_M = -0.006
"""A target's label below its gizmo's centre, in the gizmo's frame [m]."""
GIZMO_FRAMES = ("tool", "world", "camera")
"""The frames a target gizmo's arrows and rings can be drawn in: the target's own
(``tool``), the world's, or the endoscope camera's (a drag to the right of the
endoscope picture moves the target to the right in it)."""
MOTION_SCALES = {"1:1": 1.0, "1:2": 2.0, "1:3": 3.0, "1:5": 5.0}
"""Motion scaling: hand (gizmo) motion : tip-target motion."""


class TargetGizmos:
    """The target gizmos' half of :class:`app.web.scene.SceneView`, its base class; the
    attributes are the view's (set by its ``__init__`` and ``build``)."""

    server: viser.ViserServer
    slot: InputSlot
    roles: OperatorRoles
    poses: GizmoPoses
    motion_scale: float
    clutch: list[bool]
    gizmo_frame: str
    _valid: dict[str, tuple[np.ndarray, np.ndarray]]
    _arms: list[ArmNodes]
    _targets: list[tuple[np.ndarray, np.ndarray]]
    _untracked: set[int]
    _snap: Snapshot | None
    _frame_R: np.ndarray | None
    _dragging: set[str]
    _keep: Callable[[viser.SceneNodeHandle], viser.SceneNodeHandle]

    def _add_target_gizmo(self, i: int, arm: ArmModel, snap: Snapshot,
                          trocar_m: np.ndarray) -> viser.TransformControlsHandle:
        T = snap.arms[i].T_world_target
        gizmo = self.server.scene.add_transform_controls(
            f"/{arm.name}/target", scale=TARGET_GIZMO_SCALE_M, line_width=3.0, depth_test=False,
            disable_sliders=True, opacity=0.95, wxyz=self._frame_wxyz(wxyz_of(T.rotation)),
            position=T.translation, visible=i not in self._untracked)
        self._keep(gizmo)
        self._keep(self.server.scene.add_label(
            f"/{arm.name}/target/label", f"{arm.name} target",
            position=(0.0, 0.0, TARGET_LABEL_Z_M),
            anchor="top-center", font_screen_scale=0.75))
        # The arm's colour at the gizmo's centre, like the accent at its tool tip.
        self._keep(self.server.scene.add_icosphere(
            f"/{arm.name}/target/accent", radius=TARGET_ACCENT_RADIUS_M,
            color=arm_colour(i).rgb, opacity=0.8, subdivisions=2, cast_shadow=False))
        self._remember(gizmo, T.translation, self._frame_wxyz(wxyz_of(T.rotation)))
        slot, name = self.slot, arm.name

        @gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            if not self.roles.may_move_tool(i, event.client_id):
                self._restore(gizmo)  # another client holds this tool, or no code yet
                return
            phase = getattr(event, "phase", "update")
            if phase == "start":
                self._dragging.add(gizmo.name)
            try:
                shown = validate_pose(event.target.position, event.target.wxyz, trocar_m)
                prev = self._valid.get(gizmo.name)
                if i < len(self.clutch) and not self.clutch[i]:
                    pose = None  # clutch released: the gizmo moves alone
                elif prev is None or i >= len(self._targets):
                    pose = shown if self.gizmo_frame == "tool" else validate_pose(
                        shown.position_m, self._targets[i][1], trocar_m)
                else:
                    pos, wxyz = scaled_target(self._targets[i], prev, (shown.position_m,
                                                                       shown.wxyz),
                                              self.motion_scale)
                    pose = validate_pose(pos, wxyz, trocar_m)
            except InvalidInput as exc:
                slot.notify(f"{name} target rejected: {exc}")
                self._restore(gizmo)
                return
            if pose is not None:
                slot.set_target(i, pose)
                self._targets[i] = (pose.position_m.copy(), pose.wxyz.copy())
            if phase == "end":
                self._dragging.discard(gizmo.name)
                if self.gizmo_frame != "tool" and i < len(self._targets):
                    # A ring turned the gizmo with the target: back to its frame.
                    self._restore(gizmo, shown.position_m,
                                  self._frame_wxyz(self._targets[i][1]))
                    return
            if not np.allclose(shown.wxyz, event.target.wxyz, rtol=0.0, atol=UNIT_TOL):
                self._restore(gizmo, shown.position_m, shown.wxyz)  # show it unit
            else:
                self._remember(gizmo, shown.position_m, shown.wxyz)

        return gizmo

    def camera_rotation(self) -> np.ndarray | None:
        """The endoscope camera's rotation in the world (its optical axis +z), as the
        *Endoscope* view and the corner picture have it."""
        snap = self._snap
        if snap is None:
            return None
        return np.asarray(endoscope_camera(snap.scene, snap)[0].rotation, float)

    def _frame_wxyz(self, target_wxyz: np.ndarray) -> np.ndarray:
        """The orientation a target gizmo is drawn with for a target of orientation
        ``target_wxyz`` (:attr:`gizmo_frame`)."""
        if self.gizmo_frame == "world":
            return IDENTITY_WXYZ.copy()
        if self.gizmo_frame == "camera":
            R = self.camera_rotation()
            if R is not None:
                return wxyz_of(R)
        return np.asarray(target_wxyz, float).copy()

    def set_gizmo_frame(self, frame: str) -> None:
        """Draw every target gizmo in ``frame`` (:data:`GIZMO_FRAMES`)."""
        if frame not in GIZMO_FRAMES:
            return
        self.gizmo_frame = frame
        self._frame_R = self.camera_rotation() if frame == "camera" else None
        for i, a in enumerate(self._arms):
            pos = self._valid.get(a.target.name, (None, None))[0]
            if pos is not None and i < len(self._targets):
                self._restore(a.target, pos, self._frame_wxyz(self._targets[i][1]))

    def _follow_camera(self) -> int:
        """In the ``camera`` frame, turn the gizmos with the endoscope (an arm holding it
        moves it), except those being dragged; node properties written."""
        if self.gizmo_frame != "camera":
            return 0
        R = self.camera_rotation()
        if R is None or (self._frame_R is not None
                         and float(np.abs(R - self._frame_R).max()) < 0.02):
            return 0
        self._frame_R = R
        writes = 0
        for i, a in enumerate(self._arms):
            pos = self._valid.get(a.target.name, (None, None))[0]
            if a.target.name in self._dragging or pos is None or i >= len(self._targets):
                continue
            self._restore(a.target, pos, self._frame_wxyz(self._targets[i][1]))
            writes += 1
        return writes

    def _remember(self, gizmo: viser.TransformControlsHandle, position: np.ndarray,
                  wxyz: np.ndarray) -> None:
        self.poses.remember(gizmo, position, wxyz)

    def _restore(self, gizmo: viser.TransformControlsHandle, position: np.ndarray | None = None,
                 wxyz: np.ndarray | None = None) -> None:
        self.poses.restore(gizmo, position, wxyz)


    def set_motion_scale(self, scale: float) -> None:
        """Hand : target motion of every tool gizmo (1 to 5)."""
        self.motion_scale = float(scale)

    def set_clutch(self, arm: int, engaged: bool) -> None:
        """Engage (gizmo motion moves the target) or release arm ``arm``'s clutch."""
        if 0 <= arm < len(self.clutch):
            self.clutch[arm] = bool(engaged)

    def target_of(self, arm: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The target last applied to arm ``arm``: position [m], unit wxyz."""
        return self._targets[arm] if 0 <= arm < len(self._targets) else None

    def put_target(self, arm: int, pose: PoseInput) -> None:
        """Apply a validated target to arm ``arm`` and put its gizmo there (snap to tip,
        home, numeric entry)."""
        if not 0 <= arm < len(self._arms):
            return
        self.slot.set_target(arm, pose)
        self._targets[arm] = (pose.position_m.copy(), pose.wxyz.copy())
        self._restore(self._arms[arm].target, pose.position_m, self._frame_wxyz(pose.wxyz))
