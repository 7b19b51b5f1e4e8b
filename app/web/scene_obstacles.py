"""Gizmo poses shared by every handle, and the obstacles' nodes and handles.

- :class:`GizmoPoses`: each gizmo's newest valid pose (what a refused or invalid
  update puts back), written through for every page.
- :class:`ObstacleNodes`: per obstacle its gizmo (``/obstacles/<name>``; translation
  only for a sphere), its node at the controller's pose (``/obstacle_spheres/<name>``,
  a capsule, box or mesh as ``.../shape`` under it, a non-convex mesh's hull as
  ``.../hull``) and its label; the gizmos are secondary handles, drawn smaller and
  faint while every handle is active.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

import numpy as np
import pinocchio as pin
import viser

from app.runtime.inputs import InputSlot, InvalidInput, validate_orientation, validate_point
from app.runtime.snapshot import Snapshot
from app.scenario.scene import Scene
from app.scenario.trajectory import rotation_from_rpy
from app.scenario.viewing import obstacle_extent_m
from app.web import meshes
from app.web.access import OperatorRoles
from app.web.declutter import Handle, Label
from app.web.scene_arms import Keep, wxyz_of

OBSTACLE_RGB = meshes.OBSTACLE_RGB
OBSTACLE_GIZMO_SCALE_M = 0.018
"""Arrow length of an obstacle gizmo [m]."""
IDLE_GIZMO_FACTOR = 0.6
"""With Active handle "all", an obstacle's gizmo is drawn this much smaller ...
(the instruments' targets are the handles in use; an obstacle's is full size once it
is the active handle)."""
IDLE_GIZMO_OPACITY = 0.4
"""... and this opaque."""
GIZMO_OPACITY = 0.95
IDENTITY_WXYZ = np.array([1.0, 0.0, 0.0, 0.0])
UNIT_TOL = 1e-6
"""A gizmo quaternion farther than this from unit is written back normalised."""


class GizmoPoses:
    """The newest valid pose of every gizmo, by node name."""

    def __init__(self) -> None:
        self.valid: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def remember(self, gizmo: viser.TransformControlsHandle, position: np.ndarray,
                 wxyz: np.ndarray) -> None:
        """Record the gizmo's newest valid pose (what a rejected update reverts to)."""
        self.valid[gizmo.name] = (np.array(position, float), np.array(wxyz, float))

    def restore(self, gizmo: viser.TransformControlsHandle, position: np.ndarray | None = None,
                wxyz: np.ndarray | None = None) -> None:
        """Put ``gizmo`` back at a valid pose (default: its last valid one), for every client.

        Called from the gizmo's own callback: viser has already stored the
        client's values as sent (any length, NaN ...) and, after the callbacks,
        echoes the stored pose to the other clients and to later joiners.  The
        stored arrays are replaced first so the setters compare well-formed
        values and broadcast the valid pose instead.
        """
        if position is None or wxyz is None:
            if gizmo.name not in self.valid:  # a gizmo of a scene already replaced
                return
            position, wxyz = self.valid[gizmo.name]
        self.remember(gizmo, position, wxyz)
        gizmo._impl.position = np.full(3, np.nan)  # viser internals, see above
        gizmo._impl.wxyz = np.full(4, np.nan)
        gizmo.position = self.valid[gizmo.name][0]
        gizmo.wxyz = self.valid[gizmo.name][1]



class ObstacleNodes:
    """The obstacles of one scene.

    Args:
        sc: the server's scene.
        slot: where gizmo moves go.
        roles: who may move what.
        keep: registers each node created (the scene removes them on its next build).
        poses: the gizmos' valid poses.
    """

    def __init__(self, sc: viser.SceneApi, slot: InputSlot, roles: OperatorRoles, keep: Keep,
                 poses: GizmoPoses) -> None:
        self.sc, self.slot, self.roles, self.keep, self.poses = sc, slot, roles, keep, poses
        self.gizmos: list[viser.TransformControlsHandle] = []
        self.nodes: list[viser.SceneNodeHandle] = []
        """Per obstacle, the node drawn at its pose (``/obstacle_spheres/<name>``)."""
        self.last: list[np.ndarray] = []
        """Per obstacle, its pose last drawn (centre, wxyz)."""
        self.moving: list[bool] = []
        self.turns: list[bool] = []
        """Per obstacle: not a sphere, so its gizmo and node turn."""
        self.labels_at: list[tuple[str, str, float]] = []
        """Per obstacle: its label's node, text and offset below its centre [m]."""

    def build(self, scene: Scene, snap: Snapshot) -> None:
        """The obstacles of ``scene`` at ``snap``'s poses."""
        sc = self.sc
        for k, spec in enumerate(scene.scenario.obstacles):
            centre = snap.obstacle_centres_m[k]
            R = (snap.obstacle_rotations[k] if k < len(snap.obstacle_rotations)
                 else rotation_from_rpy(spec.rpy_rad))
            wxyz = wxyz_of(R)
            sphere = spec.shape == "sphere"
            gizmo = sc.add_transform_controls(
                f"/obstacles/{spec.name}", scale=OBSTACLE_GIZMO_SCALE_M * IDLE_GIZMO_FACTOR,
                line_width=3.0, disable_rotations=sphere, disable_sliders=True,
                depth_test=False, opacity=IDLE_GIZMO_OPACITY, position=centre,
                wxyz=IDENTITY_WXYZ if sphere else wxyz)
            self.keep(gizmo)
            self.gizmos.append(gizmo)
            self.poses.remember(gizmo, centre, IDENTITY_WXYZ if sphere else wxyz)
            name = f"/obstacle_spheres/{spec.name}"
            node: viser.SceneNodeHandle
            if sphere:
                node = sc.add_icosphere(name, radius=spec.radius_m, color=OBSTACLE_RGB,
                                        subdivisions=3, position=centre)
            else:
                node = sc.add_frame(name, show_axes=False, position=centre, wxyz=wxyz)
                for part, mesh, opacity in meshes.obstacle_meshes(spec):
                    self.keep(sc.add_mesh_simple(f"{name}/{part}", mesh.vertices, mesh.faces,
                                                 color=mesh.rgb, opacity=opacity,
                                                 side="double", cast_shadow=False,
                                                 receive_shadow=False))
            self.keep(node)
            below = -obstacle_extent_m(spec) - 0.003
            self.keep(sc.add_label(f"{name}/label", f"obstacle {spec.name}",
                                   position=(0.0, 0.0, below),
                                   anchor="top-center", font_screen_scale=0.75))
            self.labels_at.append((f"{name}/label", f"obstacle {spec.name}", below))
            self.nodes.append(node)
            self.last.append(np.concatenate([centre, wxyz]))
            self.moving.append(spec.motion != "static")
            self.turns.append(not sphere)
            gizmo.on_update(self._callback(k, spec.name, sphere))

    def _callback(self, index: int, label: str, sphere: bool
                  ) -> Callable[[viser.TransformControlsEvent], Coroutine[Any, Any, None]]:
        """The gizmo callback of obstacle ``index``: a sphere only moves (its gizmo is put
        back to the identity orientation), any other shape moves and turns."""
        slot = self.slot

        async def on_update(event: viser.TransformControlsEvent) -> None:
            gizmo = event.target
            if not self.roles.may_move_shared(event.client_id):
                self.poses.restore(gizmo)
                return
            try:
                centre = validate_point(gizmo.position)
                wxyz = validate_orientation(gizmo.wxyz)
            except InvalidInput as exc:
                slot.notify(f"obstacle {label} rejected: {exc}")
                self.poses.restore(gizmo)
                return
            if sphere:
                slot.set_obstacle(index, centre)
                shown = IDENTITY_WXYZ  # it does not rotate
            else:
                slot.set_obstacle(index, centre, wxyz)
                shown = wxyz
            if not np.allclose(gizmo.wxyz, shown, rtol=0.0, atol=UNIT_TOL):
                self.poses.restore(gizmo, centre, shown)  # identity, or shown unit
            else:
                self.poses.remember(gizmo, centre, shown)

        return on_update

    def set_active(self, name: str) -> None:
        """Show every gizmo small and faint (``all``), or only ``name``'s, full size."""
        for g in self.gizmos:
            mine = name == g.name.rsplit("/", 1)[-1]
            g.visible = name == "all" or mine
            g.scale = OBSTACLE_GIZMO_SCALE_M * (1.0 if mine else IDLE_GIZMO_FACTOR)
            g.opacity = GIZMO_OPACITY if mine else IDLE_GIZMO_OPACITY

    def handles(self, active: str) -> list[Handle]:
        """Every gizmo: node name, position [m], shown with the active handle ``active``."""
        return [(g.name, self.poses.valid.get(g.name, (np.asarray(g.position), None))[0],
                 active in ("all", g.name.rsplit("/", 1)[-1])) for g in self.gizmos]

    def labels(self) -> list[Label]:
        """Each obstacle's label where it is drawn (below the obstacle, in its frame)."""
        out = []
        for k, (node, text, below) in enumerate(self.labels_at):
            if k < len(self.last):
                last = self.last[k]
                R = pin.Quaternion(*(float(v) for v in last[3:])).toRotationMatrix() \
                    if self.turns[k] else np.eye(3)
                out.append(Label(node, last[:3] + below * R[:, 2], text, "top-center", 2,
                                 True))
        return out

    def update(self, snap: Snapshot, reset: bool) -> int:
        """Draw the obstacles of ``snap``; gizmos follow a scripted motion (or a reset);
        node properties written."""
        writes = 0
        for k, node in enumerate(self.nodes):
            c = snap.obstacle_centres_m[k]
            last = self.last[k]
            if not np.array_equal(c, last[:3]):
                node.position = c
                last[:3] = c
                writes += 1
            turns = self.turns[k] and k < len(snap.obstacle_rotations)
            wxyz = wxyz_of(snap.obstacle_rotations[k]) if turns else IDENTITY_WXYZ
            if turns and not np.array_equal(wxyz, last[3:]):
                node.wxyz = wxyz
                last[3:] = wxyz
                writes += 1
            follows = self.moving[k] and not snap.obstacle_user[k]
            if reset or (follows and not self.slot.has_obstacle(k)):
                self.gizmos[k].position = c
                writes += 1
                if turns:
                    self.gizmos[k].wxyz = wxyz
                    writes += 1
                self.poses.remember(self.gizmos[k], c, wxyz)
        return writes
