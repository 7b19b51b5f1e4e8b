"""An arm's scene nodes: building them (the nested kinematic chain, link meshes, the
tool, trocar, tip, goal and trail; see :mod:`app.web.scene` for the names) and
drawing a snapshot's joints, tip, applied target and trail."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin
import viser

from app.colours import arm_colour
from app.model.collision import tool_capsules
from app.model.robot import ArmModel
from app.runtime.snapshot import Snapshot
from app.scenario.scene import Scene
from app.scenario.spec import CircleTarget
from app.web import meshes

JOINT_EPS_RAD = 1e-6
"""Joint motion below this is not redrawn [rad]."""
TIP_EPS_M = 1e-7
"""Tip motion below this is not redrawn [m]."""
PATH_SAMPLES = 240
TIP_ACCENT_RADIUS_M = 0.0012
"""Sphere in the arm's colour (:mod:`app.colours`) at each tool tip [m]."""
GOAL_SHOWN_M = 5e-4
"""The applied target is drawn apart from its gizmo when they differ by more [m]."""
TRAIL_POINTS = 150
"""Tip positions kept in each arm's trail (``/<arm>/trail``)."""
TRAIL_PERIOD_S = 0.1
"""Simulated time between two trail points [s]."""

Keep = Callable[[Any], Any]
"""Registers a node (and returns it) so that the next build removes it."""


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


@dataclass
class ArmNodes:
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


def _arm_index(snap: Snapshot, nodes: ArmNodes) -> int:
    """Index of ``nodes``' arm in ``snap``."""
    return [a.name for a in snap.scene.arms].index(nodes.arm.name)


def mirror_wxyz(model: pin.Model, data: pin.Data, grasp_joint: int) -> np.ndarray:
    """Orientation of the second jaw: the grasp joint's rotation, reversed."""
    P = model.jointPlacements[grasp_joint].rotation
    R = data.liMi[grasp_joint].rotation
    return wxyz_of(P @ (P.T @ R).T)


class ArmBuilder:
    """Creates the nodes of arms.

    Args:
        sc: the server's scene.
        keep: registers each node created (the scene removes them on its next build).
    """

    def __init__(self, sc: viser.SceneApi, keep: Keep) -> None:
        self.sc = sc
        self.keep = keep

    def build(self, i: int, arm: ArmModel, scene: Scene, snap: Snapshot, trocar_m: np.ndarray,
              capsules_visible: bool,
              add_target: Callable[[], viser.TransformControlsHandle]) -> ArmNodes:
        """Arm ``i``'s nodes; ``add_target`` creates its target gizmo."""
        sc = self.sc
        model = arm.model
        data = model.createData()
        q = np.asarray(snap.arms[i].q, float)
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        root = f"/{arm.name}"
        colour = arm_colour(i)
        self.keep(sc.add_frame(root, show_axes=False))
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
            self.keep(node)
            joints.append((j, int(model.joints[j].idx_q), node))
        self._add_link_meshes(arm, path, body)
        g = arm.geometry
        shaft = model.frames[arm.shaft_frame]
        base_path = f"{path[shaft.parentJoint]}/tool_base"
        self.keep(sc.add_frame(base_path, show_axes=False,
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
                             wxyz=mirror_wxyz(model, data, grasp_joint),
                             position=data.liMi[grasp_joint].translation)
        self.keep(jaw_b)
        self._add_mesh(f"{jaw_path}/tool_jaw_b/jaw", meshes.jaw_mesh(g, -1))
        capsule_parent = {"shaft": base_path, "wrist": wrist_path, "jaw": jaw_path}
        capsules = []
        for spec in tool_capsules(g):
            mesh = meshes.capsule_mesh(spec)
            h = sc.add_mesh_simple(f"{capsule_parent[spec.frame]}/capsule_{spec.name}",
                                   mesh.vertices, mesh.faces, color=mesh.rgb, opacity=0.45,
                                   cast_shadow=False, receive_shadow=False,
                                   visible=capsules_visible)
            self.keep(h)
            capsules.append(h)
        T_tip = snap.arms[i].T_world_tip
        tip = sc.add_frame(f"{root}/tool_tip", axes_length=0.012, axes_radius=0.0007,
                           wxyz=wxyz_of(T_tip.rotation), position=T_tip.translation)
        self.keep(tip)
        self.keep(sc.add_icosphere(f"{root}/tool_tip/accent", radius=TIP_ACCENT_RADIUS_M,
                                   color=colour.rgb, subdivisions=2, cast_shadow=False))
        # Trocar, oriented along the shaft at the start.
        axis = data.oMf[arm.shaft_frame].rotation[:, 2]
        self._add_mesh(f"{root}/trocar", meshes.trocar_mesh(axis), position=trocar_m)
        self.keep(sc.add_label(f"{root}/trocar/label", f"{arm.name} trocar",
                               position=(0.0, 0.0, 0.012), anchor="bottom-center",
                               font_screen_scale=0.75))
        target = add_target()
        T_t = snap.arms[i].T_world_target
        goal = sc.add_frame(f"{root}/goal", axes_length=0.008, axes_radius=0.0006,
                            position=T_t.translation, wxyz=wxyz_of(T_t.rotation), visible=False)
        self.keep(goal)
        self.keep(sc.add_icosphere(f"{root}/goal/accent", radius=0.0016, color=colour.rgb,
                                   subdivisions=2, cast_shadow=False))
        trail = sc.add_line_segments(f"{root}/trail", np.zeros((1, 2, 3), np.float32),
                                     colour.rgb, thickness=2.5, thickness_units="screen",
                                     visible=False)
        self.keep(trail)
        traj = scene.trajectories[i]
        moving = isinstance(traj.spec, CircleTarget)
        if moving:
            assert isinstance(traj.spec, CircleTarget)
            ts = np.linspace(0.0, traj.spec.period_s, PATH_SAMPLES + 1)
            pts = np.array([traj.sample(float(t)).T_world_target.translation for t in ts])
            segs = np.stack([pts[:-1], pts[1:]], axis=1).astype(np.float32)
            self.keep(sc.add_line_segments(f"{root}/path", segs, colour.rgb,
                                           thickness=2.0, thickness_units="screen"))
        return ArmNodes(arm, data, joints, grasp_joint, jaw_b, tip, target, goal, trail,
                        capsules, moving, q.copy())

    def _add_link_meshes(self, arm: ArmModel, path: dict[int, str], body: dict[int, str]) -> None:
        """The visual mesh of each of the arm's links (:attr:`ArmModel.link_frames`),
        attached to that link's frame: the joint node when the link is the joint's
        body, otherwise a fixed frame below the joint node at the link's placement."""
        model = self.sc
        frames = {arm.model.frames[f].name: arm.model.frames[f] for f in arm.link_frames}
        for link in meshes.arm_link_meshes(arm):
            f = frames[link.frame]
            j = int(f.parentJoint)
            if j and body.get(j) == link.frame:
                parent = path[j]
            else:
                parent = f"{path[j]}/{link.frame}"
                self.keep(model.add_frame(parent, show_axes=False,
                                          wxyz=wxyz_of(f.placement.rotation),
                                          position=f.placement.translation))
            self.keep(model.add_glb(f"{parent}/visual", link.glb))

    def _add_mesh(self, name: str, mesh: meshes.MeshData,
                  position: np.ndarray | tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        self.keep(self.sc.add_mesh_simple(name, mesh.vertices, mesh.faces,
                                          color=mesh.rgb, position=position))


def draw_chain(nodes: ArmNodes, a: Any) -> int:
    """Draw arm state ``a``'s joints, second jaw and tip; node properties written."""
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
            nodes.jaw_b.wxyz = mirror_wxyz(model, data, nodes.grasp_joint)
            writes += 1
        nodes.last_q = q.copy()
    T = a.T_world_tip
    tip = np.concatenate([T.translation, wxyz_of(T.rotation)])
    if not np.all(np.abs(tip - nodes.last_tip) < TIP_EPS_M):
        nodes.tip.position = tip[:3]
        nodes.tip.wxyz = tip[3:]
        nodes.last_tip = tip
        writes += 2
    return writes


def update_goal(nodes: ArmNodes, a: Any, shown: tuple[np.ndarray, np.ndarray] | None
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


def update_trail(nodes: ArmNodes, snap: Snapshot, reset: bool) -> int:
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
