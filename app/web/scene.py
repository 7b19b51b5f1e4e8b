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
  and rotation for the other shapes); the obstacles themselves are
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

Gizmo motion: a gizmo update moves the target by the gizmo's motion divided by
the motion scale (:data:`MOTION_SCALES`) while that tool's clutch is engaged;
with the clutch released the gizmo moves alone, and re-engaging continues from
the current target.  One handle may be made the only active (visible) one.

Only what changed is written, inside the publisher's ``server.atomic()``.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
import viser

from app.colours import arm_colour
from app.model.collision import tool_capsules
from app.model.robot import ArmModel
from app.runtime.inputs import (
    InputSlot,
    InvalidInput,
    PoseInput,
    validate_orientation,
    validate_point,
    validate_pose,
)
from app.runtime.snapshot import Snapshot
from app.runtime.teleop import scaled_target
from app.scenario.scene import Scene
from app.scenario.spec import CircleTarget
from app.scenario.trajectory import rotation_from_rpy
from app.scenario.viewing import obstacle_extent_m
from app.web import meshes
from app.web.access import OperatorRoles

JOINT_EPS_RAD = 1e-6
"""Joint motion below this is not redrawn [rad]."""
TIP_EPS_M = 1e-7
"""Tip motion below this is not redrawn [m]."""
PATH_SAMPLES = 240
TIP_ACCENT_RADIUS_M = 0.0012
"""Sphere in the arm's colour (:mod:`app.colours`) at each tool tip [m]."""
TARGET_ACCENT_RADIUS_M = 0.0025
"""Sphere in the arm's colour at the centre of each target gizmo [m]."""
OBSTACLE_RGB = meshes.OBSTACLE_RGB
TARGET_GIZMO_SCALE_M = 0.022
"""Arrow length of a target gizmo [m]: a few cm at the site, smaller than the
targets' spacing so two gizmos never cover each other."""
WALL_NODE = "/body/abdominal_wall"
"""The abdominal wall surface (hidden on pages drawn without a GPU, see
:meth:`app.web.view.CameraDirector.fast_drawing`)."""
OBSTACLE_GIZMO_SCALE_M = 0.018
"""Arrow length of an obstacle gizmo [m]."""
OBSTACLE_GIZMO_LIFT_M = 0.0
MOTION_SCALES = {"1:1": 1.0, "1:2": 2.0, "1:3": 3.0, "1:5": 5.0}
"""Motion scaling: hand (gizmo) motion : tip-target motion."""
GOAL_SHOWN_M = 5e-4
"""The applied target is drawn apart from its gizmo when they differ by more [m]."""
TRAIL_POINTS = 150
"""Tip positions kept in each arm's trail (``/<arm>/trail``)."""
TRAIL_PERIOD_S = 0.1
"""Simulated time between two trail points [s]."""
LABEL_RGB = (30, 30, 30)
IDENTITY_WXYZ = np.array([1.0, 0.0, 0.0, 0.0])
UNIT_TOL = 1e-6
"""A gizmo quaternion farther than this from unit is written back normalised."""


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


def beta_rgb(beta: np.ndarray) -> np.ndarray:
    """Colours (N, 3) uint8 for transition gains in [0, 1]: green, yellow, red."""
    b = np.clip(np.asarray(beta, float), 0.0, 1.0)[:, None]
    green, yellow, red = (np.array(c, float) for c in ((40, 200, 90), (250, 200, 40),
                                                       (230, 40, 40)))
    lo = green + (yellow - green) * np.clip(2.0 * b, 0.0, 1.0)
    out = np.where(b < 0.5, lo, yellow + (red - yellow) * np.clip(2.0 * b - 1.0, 0.0, 1.0))
    return out.astype(np.uint8)


@dataclass
class _ArmNodes:
    """Handles of one arm and the state last drawn."""

    arm: ArmModel
    data: pin.Data
    joints: list[tuple[int, int, viser.FrameHandle]]  # (joint id, q index, node)
    grasp_joint: int
    jaw_b: viser.FrameHandle
    tip: viser.FrameHandle
    target: viser.TransformControlsHandle
    goal: viser.FrameHandle
    trail: viser.LineSegmentsHandle
    capsules: list[viser.MeshHandle]
    moving_target: bool
    last_q: np.ndarray
    last_tip: np.ndarray = field(default_factory=lambda: np.full(7, np.nan))
    trail_pts: list[np.ndarray] = field(default_factory=list)
    trail_t: float = -1.0
    goal_shown: bool = False


def _arm_index(snap: Snapshot, nodes: _ArmNodes) -> int:
    """Index of ``nodes``' arm in ``snap``."""
    return [a.name for a in snap.scene.arms].index(nodes.arm.name)


class SceneView:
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
        self._arms: list[_ArmNodes] = []
        self._gizmos: list[viser.TransformControlsHandle] = []
        self._valid: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._spheres: list[viser.SceneNodeHandle] = []
        """Per obstacle, the node drawn at its pose (``/obstacle_spheres/<name>``)."""
        self._moving_obstacles: list[bool] = []
        self._obstacle_turns: list[bool] = []
        """Per obstacle: not a sphere, so its gizmo and node turn."""
        self._pairs: viser.LineSegmentsHandle | None = None
        self._pair_state: tuple[int, bytes] = (-1, b"")
        self._sphere_last: list[np.ndarray] = []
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
        self._pair_label: viser.LabelHandle | None = None
        self._label_text = ""
        self.on_build: list[Callable[[Snapshot], None]] = []
        """Called after every (re)build with its snapshot (the camera reframes)."""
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
        self._handles, self._arms, self._gizmos, self._spheres = [], [], [], []
        self._sphere_last, self._pairs, self._pair_state = [], None, (-1, b"")
        self._valid = {}
        scene = snap.scene
        self.roles.reset([a.name for a in scene.arms])
        self._targets = [(a.T_world_target.translation.copy(), wxyz_of(a.T_world_target.rotation))
                         for a in snap.arms]
        self.clutch = [True] * len(scene.arms)
        self.active = "all"
        sc = self.server.scene
        trocars = [np.asarray(a.trocar_m, float) for a in scene.scenario.arms]
        base_z = min(float(a.T_world_base.translation[2]) for a in scene.arms)
        self._keep(sc.add_grid("/floor", 2.4, 1.6, cell_size=0.1, section_size=0.5,
                               position=(0.0, 0.0, base_z), shadow_opacity=0.2))
        wall = meshes.abdominal_wall_mesh(trocars)
        self._keep(sc.add_mesh_simple(WALL_NODE, wall.vertices, wall.faces,
                                      color=wall.rgb, opacity=0.12, side="double",
                                      cast_shadow=False, receive_shadow=False))
        for i, arm in enumerate(scene.arms):
            self._arms.append(self._build_arm(i, arm, scene, snap, trocars[i]))
        self._build_obstacles(scene, snap)
        if scene.controller.n_pairs:
            self._pairs = sc.add_line_segments(
                "/collision/pairs", np.zeros((1, 2, 3), np.float32), (0, 0, 0),
                thickness=5.0, thickness_units="screen", visible=False)
            self._keep(self._pairs)
            self._pair_label = sc.add_label("/collision/label", "", visible=False,
                                            anchor="bottom-center", font_screen_scale=0.9)
            self._keep(self._pair_label)
        self.epoch = snap.epoch
        self._resets = snap.resets
        for cb in self.on_build:
            cb(snap)

    def _keep(self, handle: viser.SceneNodeHandle) -> viser.SceneNodeHandle:
        self._handles.append(handle)
        return handle

    def _build_arm(self, i: int, arm: ArmModel, scene: Scene, snap: Snapshot,
                   trocar_m: np.ndarray) -> _ArmNodes:
        sc = self.server.scene
        model = arm.model
        data = model.createData()
        q = np.asarray(snap.arms[i].q, float)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        root = f"/{arm.name}"
        colour = arm_colour(i)
        self._keep(sc.add_frame(root, show_axes=False))
        # Joints attached to the universe are placed relative to /<arm> (the identity).
        path = {0: root}
        joints: list[tuple[int, int, viser.FrameHandle]] = []
        body = {f.parentJoint: f.name for f in reversed(list(model.frames))
                if f.type == pin.FrameType.BODY and f.placement.isIdentity()}
        for j in range(1, model.njoints):
            name = body.get(j, model.names[j])
            node_path = f"{path[model.parents[j]]}/{name}"
            path[j] = node_path
            M = data.liMi[j]
            node = sc.add_frame(node_path, show_axes=False, wxyz=wxyz_of(M.rotation),
                                position=M.translation)
            self._keep(node)
            joints.append((j, int(model.joints[j].idx_q), node))
        self._add_link_meshes(arm, path, body)
        g = arm.geometry
        shaft = model.frames[arm.shaft_frame]
        base_path = f"{path[shaft.parentJoint]}/tool_base"
        self._keep(sc.add_frame(base_path, show_axes=False,
                                wxyz=wxyz_of(shaft.placement.rotation),
                                position=shaft.placement.translation))
        for part, mesh in (("housing", meshes.housing_mesh(colour.rgb)),
                           ("shaft", meshes.shaft_mesh(g))):
            self._add_mesh(f"{base_path}/{part}", mesh)
        wrist_path = path[model.frames[arm.wrist_frame].parentJoint]
        jaw_path = path[model.frames[arm.jaw_frame].parentJoint]
        grasp_joint = next(j for j, iq, _ in joints if iq == arm.grasp_index)
        self._add_mesh(f"{wrist_path}/wrist", meshes.wrist_mesh(g))
        self._add_mesh(f"{path[grasp_joint]}/jaw", meshes.jaw_mesh(g, +1))
        jaw_b = sc.add_frame(f"{jaw_path}/tool_jaw_b", show_axes=False,
                             wxyz=self._mirror_wxyz(model, data, grasp_joint),
                             position=data.liMi[grasp_joint].translation)
        self._keep(jaw_b)
        self._add_mesh(f"{jaw_path}/tool_jaw_b/jaw", meshes.jaw_mesh(g, -1))
        capsule_parent = {"shaft": base_path, "wrist": wrist_path, "jaw": jaw_path}
        capsules = []
        for spec in tool_capsules(g):
            mesh = meshes.capsule_mesh(spec)
            h = sc.add_mesh_simple(f"{capsule_parent[spec.frame]}/capsule_{spec.name}",
                                   mesh.vertices, mesh.faces, color=mesh.rgb, opacity=0.45,
                                   cast_shadow=False, receive_shadow=False,
                                   visible=self.capsules_visible)
            self._keep(h)
            capsules.append(h)
        T_tip = snap.arms[i].T_world_tip
        tip = sc.add_frame(f"{root}/tool_tip", axes_length=0.012, axes_radius=0.0007,
                           wxyz=wxyz_of(T_tip.rotation), position=T_tip.translation)
        self._keep(tip)
        self._keep(sc.add_icosphere(f"{root}/tool_tip/accent", radius=TIP_ACCENT_RADIUS_M,
                                    color=colour.rgb, subdivisions=2, cast_shadow=False))
        # Trocar, oriented along the shaft at the start.
        axis = data.oMf[arm.shaft_frame].rotation[:, 2]
        self._add_mesh(f"{root}/trocar", meshes.trocar_mesh(axis), position=trocar_m)
        self._keep(sc.add_label(f"{root}/trocar/label", f"{arm.name} trocar",
                                position=(0.0, 0.0, 0.012), anchor="bottom-center",
                                font_screen_scale=0.75))
        target = self._add_target_gizmo(i, arm, snap, trocar_m)
        T_t = snap.arms[i].T_world_target
        goal = sc.add_frame(f"{root}/goal", axes_length=0.008, axes_radius=0.0006,
                            position=T_t.translation, wxyz=wxyz_of(T_t.rotation), visible=False)
        self._keep(goal)
        self._keep(sc.add_icosphere(f"{root}/goal/accent", radius=0.0016, color=colour.rgb,
                                    subdivisions=2, cast_shadow=False))
        trail = sc.add_line_segments(f"{root}/trail", np.zeros((1, 2, 3), np.float32),
                                     colour.rgb, thickness=2.5, thickness_units="screen",
                                     visible=False)
        self._keep(trail)
        traj = scene.trajectories[i]
        moving = isinstance(traj.spec, CircleTarget)
        if moving:
            assert isinstance(traj.spec, CircleTarget)
            ts = np.linspace(0.0, traj.spec.period_s, PATH_SAMPLES + 1)
            pts = np.array([traj.sample(float(t)).T_world_target.translation for t in ts])
            segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
            self._keep(sc.add_line_segments(f"{root}/path", segs, colour.rgb,
                                            thickness=2.0, thickness_units="screen"))
        return _ArmNodes(arm, data, joints, grasp_joint, jaw_b, tip, target, goal, trail,
                         capsules, moving, q.copy())

    def _add_link_meshes(self, arm: ArmModel, path: dict[int, str], body: dict[int, str]) -> None:
        """The visual mesh of each of the arm's links (:attr:`ArmModel.link_frames`),
        attached to that link's frame: the joint node when the link is the joint's
        body, otherwise a fixed frame below the joint node at the link's placement."""
        model = self.server.scene
        frames = {arm.model.frames[f].name: arm.model.frames[f] for f in arm.link_frames}
        for link in meshes.arm_link_meshes(arm):
            f = frames[link.frame]
            j = int(f.parentJoint)
            if j and body.get(j) == link.frame:
                parent = path[j]
            else:
                parent = f"{path[j]}/{link.frame}"
                self._keep(model.add_frame(parent, show_axes=False,
                                           wxyz=wxyz_of(f.placement.rotation),
                                           position=f.placement.translation))
            self._keep(model.add_glb(f"{parent}/visual", link.glb))

    def _add_mesh(self, name: str, mesh: meshes.MeshData,
                  position: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self._keep(self.server.scene.add_mesh_simple(name, mesh.vertices, mesh.faces,
                                                     color=mesh.rgb, position=position))

    @staticmethod
    def _mirror_wxyz(model: pin.Model, data: pin.Data, grasp_joint: int) -> np.ndarray:
        """Orientation of the second jaw: the grasp joint's rotation, reversed."""
        P = model.jointPlacements[grasp_joint].rotation
        R = data.liMi[grasp_joint].rotation
        return wxyz_of(P @ (P.T @ R).T)

    def _add_target_gizmo(self, i: int, arm: ArmModel, snap: Snapshot,
                          trocar_m: np.ndarray) -> viser.TransformControlsHandle:
        T = snap.arms[i].T_world_target
        gizmo = self.server.scene.add_transform_controls(
            f"/{arm.name}/target", scale=TARGET_GIZMO_SCALE_M, line_width=3.0, depth_test=False,
            disable_sliders=True, opacity=0.95, wxyz=wxyz_of(T.rotation),
            position=T.translation)
        self._keep(gizmo)
        self._keep(self.server.scene.add_label(
            f"/{arm.name}/target/label", f"{arm.name} target", position=(0.0, 0.0, -0.006),
            anchor="top-center", font_screen_scale=0.75))
        # The arm's colour at the gizmo's centre, like the accent at its tool tip.
        self._keep(self.server.scene.add_icosphere(
            f"/{arm.name}/target/accent", radius=TARGET_ACCENT_RADIUS_M,
            color=arm_colour(i).rgb, opacity=0.8, subdivisions=2, cast_shadow=False))
        self._remember(gizmo, T.translation, wxyz_of(T.rotation))
        slot, name = self.slot, arm.name

        @gizmo.on_update
        async def _(event: viser.TransformControlsEvent) -> None:
            if not self.roles.may_move_tool(i, event.client_id):
                self._restore(gizmo)  # another client holds this tool, or no code yet
                return
            try:
                shown = validate_pose(event.target.position, event.target.wxyz, trocar_m)
                prev = self._valid.get(gizmo.name)
                if i < len(self.clutch) and not self.clutch[i]:
                    pose = None  # clutch released: the gizmo moves alone
                elif prev is None or i >= len(self._targets):
                    pose = shown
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
            if not np.allclose(shown.wxyz, event.target.wxyz, rtol=0.0, atol=UNIT_TOL):
                self._restore(gizmo, shown.position_m, shown.wxyz)  # show it unit
            else:
                self._remember(gizmo, shown.position_m, shown.wxyz)

        return gizmo

    def _remember(self, gizmo: viser.TransformControlsHandle, position: np.ndarray,
                  wxyz: np.ndarray) -> None:
        """Record the gizmo's newest valid pose (what a rejected update reverts to)."""
        self._valid[gizmo.name] = (np.array(position, float), np.array(wxyz, float))

    def _restore(self, gizmo: viser.TransformControlsHandle, position: np.ndarray | None = None,
                 wxyz: np.ndarray | None = None) -> None:
        """Put ``gizmo`` back at a valid pose (default: its last valid one), for every client.

        Called from the gizmo's own callback: viser has already stored the
        client's values as sent (any length, NaN ...) and, after the callbacks,
        echoes the stored pose to the other clients and to later joiners.  The
        stored arrays are replaced first so the setters compare well-formed
        values and broadcast the valid pose instead.
        """
        if position is None or wxyz is None:
            if gizmo.name not in self._valid:  # a gizmo of a scene already replaced
                return
            position, wxyz = self._valid[gizmo.name]
        self._remember(gizmo, position, wxyz)
        gizmo._impl.position = np.full(3, np.nan)  # viser internals, see above
        gizmo._impl.wxyz = np.full(4, np.nan)
        gizmo.position = self._valid[gizmo.name][0]
        gizmo.wxyz = self._valid[gizmo.name][1]

    def _build_obstacles(self, scene: Scene, snap: Snapshot) -> None:
        sc = self.server.scene
        self._moving_obstacles, self._obstacle_turns = [], []
        for k, spec in enumerate(scene.scenario.obstacles):
            centre = snap.obstacle_centres_m[k]
            R = (snap.obstacle_rotations[k] if k < len(snap.obstacle_rotations)
                 else rotation_from_rpy(spec.rpy_rad))
            wxyz = wxyz_of(R)
            sphere = spec.shape == "sphere"
            gizmo = sc.add_transform_controls(
                f"/obstacles/{spec.name}", scale=OBSTACLE_GIZMO_SCALE_M, line_width=3.0,
                disable_rotations=sphere, disable_sliders=True,
                depth_test=False, opacity=0.95, position=centre,
                wxyz=IDENTITY_WXYZ if sphere else wxyz)
            self._keep(gizmo)
            self._gizmos.append(gizmo)
            self._remember(gizmo, centre, IDENTITY_WXYZ if sphere else wxyz)
            name = f"/obstacle_spheres/{spec.name}"
            node: viser.SceneNodeHandle
            if sphere:
                node = sc.add_icosphere(name, radius=spec.radius_m, color=OBSTACLE_RGB,
                                        subdivisions=3, position=centre)
            else:
                node = sc.add_frame(name, show_axes=False, position=centre, wxyz=wxyz)
                for part, mesh, opacity in meshes.obstacle_meshes(spec):
                    self._keep(sc.add_mesh_simple(f"{name}/{part}", mesh.vertices, mesh.faces,
                                                  color=mesh.rgb, opacity=opacity,
                                                  side="double", cast_shadow=False,
                                                  receive_shadow=False))
            self._keep(node)
            self._keep(sc.add_label(f"{name}/label", f"obstacle {spec.name}",
                                    position=(0.0, 0.0, -obstacle_extent_m(spec) - 0.003),
                                    anchor="top-center", font_screen_scale=0.75))
            self._spheres.append(node)
            self._sphere_last.append(np.concatenate([centre, wxyz]))
            self._moving_obstacles.append(spec.motion != "static")
            self._obstacle_turns.append(not sphere)
            gizmo.on_update(self._obstacle_callback(k, spec.name, sphere))

    def _obstacle_callback(self, index: int, label: str, sphere: bool
                           ) -> Callable[[viser.TransformControlsEvent], Coroutine[Any, Any, None]]:
        """The gizmo callback of obstacle ``index``: a sphere only moves (its gizmo is put
        back to the identity orientation), any other shape moves and turns."""
        slot = self.slot

        async def on_update(event: viser.TransformControlsEvent) -> None:
            gizmo = event.target
            if not self.roles.may_move_shared(event.client_id):
                self._restore(gizmo)
                return
            try:
                centre = validate_point(gizmo.position)
                wxyz = validate_orientation(gizmo.wxyz)
            except InvalidInput as exc:
                slot.notify(f"obstacle {label} rejected: {exc}")
                self._restore(gizmo)
                return
            if sphere:
                slot.set_obstacle(index, centre)
                shown = IDENTITY_WXYZ  # it does not rotate
            else:
                slot.set_obstacle(index, centre, wxyz)
                shown = wxyz
            if not np.allclose(gizmo.wxyz, shown, rtol=0.0, atol=UNIT_TOL):
                self._restore(gizmo, centre, shown)  # identity, or shown unit
            else:
                self._remember(gizmo, centre, shown)

        return on_update

    # ------------------------------------------------------------- drawing
    def set_capsules_visible(self, visible: bool) -> None:
        """Show or hide the collision capsules of every tool."""
        self.capsules_visible = visible
        for a in self._arms:
            for h in a.capsules:
                h.visible = visible

    def set_motion_scale(self, scale: float) -> None:
        """Hand : target motion of every tool gizmo (1 to 5)."""
        self.motion_scale = float(scale)

    def set_clutch(self, arm: int, engaged: bool) -> None:
        """Engage (gizmo motion moves the target) or release arm ``arm``'s clutch."""
        if 0 <= arm < len(self.clutch):
            self.clutch[arm] = bool(engaged)

    def set_active(self, name: str) -> None:
        """Show only the handle of ``name`` (an arm or obstacle name), or every one (``all``)."""
        self.active = name
        for a in self._arms:
            a.target.visible = name in ("all", a.arm.name)
        for g in self._gizmos:
            g.visible = name in ("all", g.name.rsplit("/", 1)[-1])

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
        self._restore(self._arms[arm].target, pose.position_m, pose.wxyz)

    def update(self, snap: Snapshot) -> int:
        """Draw ``snap``; returns the number of node properties written.

        Call inside ``server.atomic()`` so clients apply the frame at once.
        """
        if snap.epoch != self.epoch:
            self.build(snap)
        writes = 0
        reset = snap.resets != self._resets
        self._resets = snap.resets
        for i, nodes in enumerate(self._arms):
            writes += self._update_arm(i, nodes, snap, reset)
        for k, node in enumerate(self._spheres):
            c = snap.obstacle_centres_m[k]
            last = self._sphere_last[k]
            if not np.array_equal(c, last[:3]):
                node.position = c
                last[:3] = c
                writes += 1
            turns = self._obstacle_turns[k] and k < len(snap.obstacle_rotations)
            wxyz = wxyz_of(snap.obstacle_rotations[k]) if turns else IDENTITY_WXYZ
            if turns and not np.array_equal(wxyz, last[3:]):
                node.wxyz = wxyz
                last[3:] = wxyz
                writes += 1
            follows = self._moving_obstacles[k] and not snap.obstacle_user[k]
            if reset or (follows and not self.slot.has_obstacle(k)):
                self._gizmos[k].position = c
                writes += 1
                if turns:
                    self._gizmos[k].wxyz = wxyz
                    writes += 1
                self._remember(self._gizmos[k], c, wxyz)
        writes += self._update_pairs(snap)
        for cb in self.on_frame:
            writes += cb(snap)
        self.writes += writes
        return writes

    def _update_arm(self, i: int, nodes: _ArmNodes, snap: Snapshot, reset: bool) -> int:
        a = snap.arms[i]
        q = a.q
        writes = 0
        moved = np.abs(q - nodes.last_q) > JOINT_EPS_RAD
        if moved.any():
            model, data = nodes.arm.model, nodes.data
            pin.forwardKinematics(model, data, q)
            for j, iq, node in nodes.joints:
                if moved[iq]:
                    node.wxyz = wxyz_of(data.liMi[j].rotation)
                    writes += 1
            if moved[nodes.arm.grasp_index]:
                nodes.jaw_b.wxyz = self._mirror_wxyz(model, data, nodes.grasp_joint)
                writes += 1
            nodes.last_q = q.copy()
        T = a.T_world_tip
        tip = np.concatenate([T.translation, wxyz_of(T.rotation)])
        if not np.all(np.abs(tip - nodes.last_tip) < TIP_EPS_M):
            nodes.tip.position = tip[:3]
            nodes.tip.wxyz = tip[3:]
            nodes.last_tip = tip
            writes += 2
        scripted = nodes.moving_target and not a.user_target and not self.slot.has_target(i)
        if reset or scripted:
            wxyz = wxyz_of(a.T_world_target.rotation)
            nodes.target.position = a.T_world_target.translation
            nodes.target.wxyz = wxyz
            self._remember(nodes.target, a.T_world_target.translation, wxyz)
            if i < len(self._targets):
                self._targets[i] = (a.T_world_target.translation.copy(), wxyz)
            writes += 2
        writes += self._update_goal(nodes, a, self._valid.get(nodes.target.name))
        writes += self._update_trail(nodes, snap, reset)
        return writes

    @staticmethod
    def _update_goal(nodes: _ArmNodes, a: Any, shown: tuple[np.ndarray, np.ndarray] | None
                     ) -> int:
        """Draw the applied target apart from its gizmo when they differ."""
        T = a.T_world_target
        apart = shown is not None and (
            float(np.linalg.norm(shown[0] - T.translation)) > GOAL_SHOWN_M
            or float(np.abs(shown[1] - wxyz_of(T.rotation)).max()) > 1e-3)
        writes = 0
        if apart:
            nodes.goal.position = T.translation
            nodes.goal.wxyz = wxyz_of(T.rotation)
            writes += 2
        if apart != nodes.goal_shown:
            nodes.goal.visible = apart
            nodes.goal_shown = apart
            writes += 1
        return writes

    @staticmethod
    def _update_trail(nodes: _ArmNodes, snap: Snapshot, reset: bool) -> int:
        """Append the tip to its trail every :data:`TRAIL_PERIOD_S` of simulated time."""
        t = snap.sim_time_s
        if reset or t < nodes.trail_t:
            nodes.trail_pts.clear()
            nodes.trail_t = -1.0
        if nodes.trail_t >= 0.0 and t - nodes.trail_t < TRAIL_PERIOD_S:
            return 0
        nodes.trail_t = t
        p = snap.arms[_arm_index(snap, nodes)].T_world_tip.translation
        if nodes.trail_pts and float(np.linalg.norm(p - nodes.trail_pts[-1])) < 2e-4:
            return 0
        nodes.trail_pts.append(p.copy())
        del nodes.trail_pts[:-TRAIL_POINTS]
        if len(nodes.trail_pts) < 2:
            return 0
        pts = np.array(nodes.trail_pts, np.float32)
        nodes.trail.points = np.stack([pts[:-1], pts[1:]], axis=1)
        if not nodes.trail.visible:
            nodes.trail.visible = True
        return 1

    def _update_pairs(self, snap: Snapshot) -> int:
        if self._pairs is None:
            return 0
        active = [k for k, b in enumerate(snap.betas) if b > 0.0]
        writes = self._update_pair_label(snap, active)
        if not active:
            if self._pair_state[0] != 0:
                self._pairs.visible = False
                self._pair_state = (0, b"")
                return writes + 1
            return writes
        pts = np.stack([snap.pairs.p_a[active], snap.pairs.p_b[active]], axis=1).astype(np.float32)
        key = (len(active), pts.tobytes())
        if key == self._pair_state:
            return 0
        colours = np.repeat(beta_rgb(snap.betas[active])[:, None, :], 2, axis=1)
        self._pairs.points = pts
        self._pairs.colors = colours
        writes += 2
        if self._pair_state[0] <= 0:
            self._pairs.visible = True
            writes += 1
        self._pair_state = key
        return writes

    def _update_pair_label(self, snap: Snapshot, active: list[int]) -> int:
        """The nearest active pair's distance [mm] at the middle of its segment."""
        label = self._pair_label
        if label is None:
            return 0
        if not active:
            if self._label_text:
                self._label_text = ""
                label.visible = False
                return 1
            return 0
        k = min(active, key=lambda j: float(snap.pairs.distance_m[j]))
        text = f"{snap.pairs.distance_m[k] * 1e3:.1f} mm"
        mid = 0.5 * (snap.pairs.p_a[k] + snap.pairs.p_b[k])
        label.position = mid
        writes = 1
        if text != self._label_text:
            if not self._label_text:
                label.visible = True
                writes += 1
            label.text = text
            self._label_text = text
            writes += 1
        return writes
