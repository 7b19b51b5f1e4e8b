"""The 3D scene: node creation and the per-frame publish of one snapshot.

Scene names (contract in docs/design.md):

- ``/<arm>/...``: every node of an arm.  The kinematic chain is nested, one
  node per joint named after its link (Panda:
  ``/<arm>/panda_link1/.../panda_link7/tool_wrist/tool_jaw/tool_jaw_a``; UR5:
  ``/<arm>/shoulder_link/upper_arm_link/...``), each node at its joint's
  placement relative to its parent, so a frame costs one property write
  (``wxyz``; the offsets of revolute joints never change).  Each link's visual
  mesh (from the URDF) is ``<link node>/visual``; a link that is not its joint's
  body (the Panda's ``panda_link0``) gets a fixed node of its own first.
- ``/<arm>/tool_tip``: the tool-tip frame, world pose (``/<arm>`` is the identity).
- ``/<arm>/target``: the target gizmo (6D); ``/<arm>/path``: the desired path.
  ``/<arm>/tool_tip/accent``, ``/<arm>/target/accent`` and the tool's housing are
  drawn in the arm's colour (:mod:`app.colours`).
- ``/obstacles/<name>``: obstacle gizmos (translation only for a sphere, translation
  and rotation for the other shapes; :mod:`app.web.scene_obstacles`); the obstacles are
  ``/obstacle_spheres/<name>`` at the controller's pose (the name predates the other
  shapes and is kept: clients and tests find obstacles by it), a capsule, box or mesh
  as ``.../shape`` under it, and a non-convex mesh's hull (what the controller
  avoids) as ``.../hull``.
- ``/collision/pairs``: one segment between the witness points of each active
  pair, coloured by beta (green 0 -> red 1); ``/collision/label``: the nearest
  active pair's distance in mm at its segment.
- ``/<arm>/goal``: the applied target where it differs from its gizmo (motion
  scaling, clutch); ``/<arm>/trail``: the tip's actual path; labels
  ``/<arm>/target/label``, ``/<arm>/trocar/label``, ``/obstacle_spheres/<name>/label``.
- ``/endoscope``: the endoscope's frustum (:mod:`app.web.view`).

The target gizmos (their motion, clutch, motion scale and frame) are
:mod:`app.web.scene_targets`.  One handle may be made the only active (visible) one.

Only what changed is written, inside the publisher's ``server.atomic()``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import viser

from app.runtime.inputs import InputSlot
from app.runtime.snapshot import Snapshot
from app.scenario.spec import CameraTarget
from app.web import meshes
from app.web.access import OperatorRoles
from app.web.declutter import Label
from app.web.scene_arms import (
    ArmBuilder,
    ArmNodes,
    draw_chain,
    update_goal,
    update_trail,
    wxyz_of,
)
from app.web.scene_obstacles import GizmoPoses, ObstacleNodes
from app.web.scene_pairs import PairDrawing
from app.web.scene_targets import TARGET_LABEL_Z_M, TargetGizmos

WALL_NODE = "/body/abdominal_wall"
"""The abdominal wall surface (hidden on pages drawn without a GPU, see
:meth:`app.web.view.CameraDirector.fast_drawing`)."""
OBSTACLE_GIZMO_LIFT_M = 0.0
TROCAR_LABEL_Z_M = 0.012
"""A trocar's label above the trocar [m]."""
LABEL_RGB = (30, 30, 30)


class SceneView(TargetGizmos):
    """Creates the scene of a :class:`~app.scenario.scene.Scene` and redraws snapshots.

    Args:
        server: the viser server.
        slot: where gizmo callbacks store the user's targets and obstacle moves.
    """

    def __init__(self, server: viser.ViserServer, slot: InputSlot,
                 roles: OperatorRoles | None = None) -> None:
        self.server = server
        self.slot = slot
        self.roles = roles if roles is not None else OperatorRoles([])
        """Who may move what (:mod:`app.web.access`); every client may by default."""
        self.epoch = -1
        self._resets = -1
        self._handles: list[viser.SceneNodeHandle] = []
        self._arms: list[ArmNodes] = []
        self.poses = GizmoPoses()
        self._valid = self.poses.valid
        """Each gizmo's newest valid pose, by node name."""
        self._obstacles = ObstacleNodes(server.scene, slot, self.roles, self._keep, self.poses)
        """Per obstacle: not a sphere, so its gizmo and node turn."""
        self._pairs: PairDrawing | None = None
        self.capsules_visible = False
        self.writes = 0
        self.motion_scale = 1.0
        """Hand : target motion of every tool gizmo (:data:`MOTION_SCALES`)."""
        self.clutch: list[bool] = []
        """Per tool: the clutch is engaged (gizmo motion moves the target)."""
        self.active = "all"
        """The one handle shown and grabbable (an arm or obstacle name), or ``all``."""
        self._targets: list[tuple[np.ndarray, np.ndarray]] = []
        """Per tool: the target last applied (position [m], unit wxyz)."""
        self.on_build: list[Callable[[Snapshot], None]] = []
        """Called after every (re)build with its snapshot (the camera reframes)."""
        self.on_visibility: list[Callable[[], None]] = []
        """Called whenever the scene has sent every page the visibility of its handles
        (a build, the Active handle): per-page overrides are sent again
        (:class:`app.web.declutter.PageDeclutter`)."""
        self._untracked: set[int] = set()
        self._trocars: list[np.ndarray] = []
        """Per obstacle: its label's node, text and offset below its centre [m]."""
        """Arms whose target no task tracks (an endoscope holder steered by the
        field-of-view task): their gizmo would move nothing, so none is shown."""
        self.gizmo_frame = "tool"
        """The frame of the target gizmos (:data:`GIZMO_FRAMES`)."""
        self._snap: Snapshot | None = None
        self._frame_R: np.ndarray | None = None
        """The camera rotation the gizmos were last turned to (``camera`` frame)."""
        self._dragging: set[str] = set()
        """Gizmos a page is dragging now (left as they are until the drag ends)."""
        self.on_frame: list[Callable[[Snapshot], int]] = []
        """Called every frame inside the publisher's ``atomic()``; each returns the node
        properties it wrote (the endoscope frustum follows a camera frame)."""

    # ------------------------------------------------------------- building
    def build(self, snap: Snapshot) -> None:
        """(Re)create every node for the scene of ``snap`` (removes the old ones)."""
        names = {h.name for h in self._handles}
        for h in self._handles:  # removing a node removes its subtree
            parts = h.name.split("/")
            if not any("/".join(parts[:k]) in names for k in range(2, len(parts))):
                h.remove()
        self._handles, self._arms, self._pairs = [], [], None
        self._valid.clear()
        self._obstacles = ObstacleNodes(self.server.scene, self.slot, self.roles, self._keep,
                                        self.poses)
        scene = snap.scene
        self._snap = snap
        self._dragging = set()
        self.roles.reset([a.name for a in scene.arms])
        self._targets = [(a.T_world_target.translation.copy(), wxyz_of(a.T_world_target.rotation))
                         for a in snap.arms]
        self.clutch = [True] * len(scene.arms)
        self.active = "all"
        self._untracked = {i for i, t in enumerate(scene.trajectories)
                           if isinstance(t.spec, CameraTarget)}
        sc = self.server.scene
        trocars = [np.asarray(a.trocar_m, float) for a in scene.scenario.arms]
        self._trocars = trocars
        base_z = min(float(a.T_world_base.translation[2]) for a in scene.arms)
        self._keep(sc.add_grid("/floor", 2.4, 1.6, cell_size=0.1, section_size=0.5,
                               position=(0.0, 0.0, base_z), shadow_opacity=0.2))
        wall = meshes.abdominal_wall_mesh(trocars)
        self._keep(sc.add_mesh_simple(WALL_NODE, wall.vertices, wall.faces,
                                      color=wall.rgb, opacity=0.12, side="double",
                                      cast_shadow=False, receive_shadow=False))
        builder = ArmBuilder(sc, self._keep)
        for i, arm in enumerate(scene.arms):
            self._arms.append(builder.build(
                i, arm, scene, snap, trocars[i], self.capsules_visible,
                functools.partial(self._add_target_gizmo, i, arm, snap, trocars[i])))
        self._obstacles.build(scene, snap)
        if scene.controller.n_pairs:
            self._pairs = PairDrawing(sc, self._keep)
        self.epoch = snap.epoch
        self._resets = snap.resets
        for cb in self.on_build:
            cb(snap)
        self._visibility_sent()

    def _keep(self, handle: viser.SceneNodeHandle) -> viser.SceneNodeHandle:
        self._handles.append(handle)
        return handle

    # ------------------------------------------------------------- drawing
    def set_capsules_visible(self, visible: bool) -> None:
        """Show or hide the collision capsules of every tool."""
        self.capsules_visible = visible
        for a in self._arms:
            for h in a.capsules:
                h.visible = visible


    def set_active(self, name: str) -> None:
        """Show only the handle of ``name`` (an arm or obstacle name), or every one (``all``)."""
        self.active = name
        for i, a in enumerate(self._arms):
            a.target.visible = i not in self._untracked and name in ("all", a.arm.name)
        self._obstacles.set_active(name)
        self._visibility_sent()

    def _visibility_sent(self) -> None:
        for cb in self.on_visibility:
            cb()

    def steered_arms(self) -> list[str]:
        """The arms a user steers with a gizmo (all but those whose target no task
        tracks)."""
        return [a.arm.name for i, a in enumerate(self._arms) if i not in self._untracked]

    def labels(self) -> list[Label]:
        """The labels of the nearest pair's distance and the targets (first), trocars
        and obstacles where they are drawn,
        for the per-page layout (:class:`app.web.declutter.PageDeclutter`)."""
        out = []
        pairs = self._pairs
        if pairs is not None and pairs.label_text:
            out.append(Label("/collision/label", pairs.label_at, pairs.label_text,
                             "bottom-center", 0, True))
        for i, a in enumerate(self._arms):
            name = a.arm.name
            pos, wxyz = self._valid.get(a.target.name, (None, None))
            if pos is not None and wxyz is not None:
                R = pin.Quaternion(float(wxyz[0]), float(wxyz[1]), float(wxyz[2]),
                                   float(wxyz[3])).toRotationMatrix()
                out.append(Label(f"/{name}/target/label", pos + TARGET_LABEL_Z_M * R[:, 2],
                                 f"{name} target", "top-center", 0,
                                 i not in self._untracked and self.active in ("all", name)))
            if i < len(self._trocars):
                out.append(Label(f"/{name}/trocar/label",
                                 self._trocars[i] + np.array([0.0, 0.0, TROCAR_LABEL_Z_M]),
                                 f"{name} trocar", "bottom-center", 1, True))
        out += self._obstacles.labels()
        return out

    def handles(self) -> list[tuple[str, np.ndarray, bool]]:
        """Every gizmo: its node name, its position [m] and whether it is shown."""
        out = []
        for i, a in enumerate(self._arms):
            p = self._valid.get(a.target.name, (np.asarray(a.target.position), None))[0]
            out.append((a.target.name, p, i not in self._untracked
                        and self.active in ("all", a.arm.name)))
        return out + self._obstacles.handles(self.active)

    @property
    def _gizmos(self) -> list[viser.TransformControlsHandle]:
        """The obstacles' gizmos."""
        return self._obstacles.gizmos

    def update(self, snap: Snapshot) -> int:
        """Draw ``snap``; returns the number of node properties written.

        Call inside ``server.atomic()`` so clients apply the frame at once.
        """
        if snap.epoch != self.epoch:
            self.build(snap)
        self._snap = snap
        writes = self._follow_camera()
        reset = snap.resets != self._resets
        self._resets = snap.resets
        for i, nodes in enumerate(self._arms):
            writes += self._update_arm(i, nodes, snap, reset)
        writes += self._obstacles.update(snap, reset)
        if self._pairs is not None:
            writes += self._pairs.update(snap)
        for cb in self.on_frame:
            writes += cb(snap)
        self.writes += writes
        return writes

    def _update_arm(self, i: int, nodes: ArmNodes, snap: Snapshot, reset: bool) -> int:
        a = snap.arms[i]
        writes = draw_chain(nodes, a)
        scripted = nodes.moving_target and not a.user_target and not self.slot.has_target(i)
        if reset or scripted:
            wxyz = wxyz_of(a.T_world_target.rotation)
            shown = self._frame_wxyz(wxyz)
            nodes.target.position = a.T_world_target.translation
            nodes.target.wxyz = shown
            self._remember(nodes.target, a.T_world_target.translation, shown)
            if i < len(self._targets):
                self._targets[i] = (a.T_world_target.translation.copy(), wxyz)
            writes += 2
        gizmo = self._valid.get(nodes.target.name)
        if gizmo is not None and self.gizmo_frame != "tool":
            # Drawn in another frame: only its position says where the target is.
            gizmo = (gizmo[0], wxyz_of(a.T_world_target.rotation))
        writes += update_goal(nodes, a, gizmo)
        writes += update_trail(nodes, snap, reset)
        return writes
