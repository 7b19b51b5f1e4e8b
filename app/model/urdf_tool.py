"""A scenario's tool URDF (``arms.<name>.tool_urdf``) read into the app's tool layout.

Refused, each as a one-line :class:`~app.errors.ModelError`: moving joints that are
not the named pitch, yaw and grasp, mimic, floating or planar joints, and a shaft,
wrist or jaw that does not lie along its frame's z axis (the collision capsules and
the RCM assume so).  A tool without pitch and yaw joints is straight (RCM and tip
position only).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model.urdf_meshes import resolve_mesh
from app.model.urdf_tree import (
    AXIS_TOL_M,
    MOVING,
    REFUSED,
    _bound_continuous,
    _limit,
    _Tree,
    build_model,
    read_urdf,
)


@dataclass(frozen=True)
class UrdfTool:
    """A scenario's tool URDF in the app's tool layout.

    Attributes:
        xml: a URDF with the app's tool names (``tool_base`` .. ``tool_tip``, joints
            ``tool_pitch``, ``tool_yaw``, ``tool_grasp``), the file's placements, axes
            and limits; a missing wrist or grasp is a locked joint (zero range and speed).
        shaft_length_m, wrist_length_m, jaw_length_m: base to pitch axis, pitch to yaw
            axis, yaw axis to tip, along the frames' z axes [m].
        wrist: the tool has pitch and yaw joints.
        visuals: the file's visual meshes, placed on the app's tool frames
            (:class:`ToolVisual`), for a viewer to draw instead of the capsules.
    """

    xml: str
    shaft_length_m: float
    wrist_length_m: float
    jaw_length_m: float
    wrist: bool
    visuals: tuple[ToolVisual, ...] = ()


@dataclass(frozen=True)
class ToolVisual:
    """One visual mesh of a tool URDF on the app's tool layout.

    Attributes:
        frame: the app frame it moves with: ``tool_base`` (the shaft), ``tool_wrist``
            (after the pitch joint), ``tool_jaw`` (after the yaw joint) or
            ``tool_jaw_a`` (the grasping jaw; a viewer mirrors it for the other jaw
            when the file has a single one).
        link: the tool file's link that carries it.
        filename: the mesh reference as written in the file.
        path: the mesh file on disk (:func:`app.model.urdf_meshes.resolve_mesh`), or
            ``None`` when it is not found (then it cannot be drawn).
        xyz_m, rpy_rad: its placement in ``frame``.
        scale: the ``<mesh scale>`` factors.
    """

    frame: str
    link: str
    filename: str
    path: str | None
    xyz_m: tuple[float, float, float]
    rpy_rad: tuple[float, float, float]
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)


_LOCKED_WRIST_M = 0.002
"""A straight tool's locked wrist and jaw lengths (as the laparoscope's) [m]."""


def read_tool(path: Path, pitch: str | None, yaw: str | None, grasp: str | None,
              tip: str | None, package_dirs: Sequence[Path] = ()) -> UrdfTool:
    """Read a tool URDF whose root link mounts on the flange (shaft along its z axis).

    ``package_dirs`` resolve its ``package://`` meshes (then its own folder).
    ``pitch``, ``yaw``, ``grasp`` name its joints (default: ``tool_pitch``, ``tool_yaw``,
    ``tool_grasp`` when the file has them); ``tip`` its tip link (default ``tool_tip``
    when present, else the last link).  A tool without pitch and yaw is straight (RCM
    and position only); one without grasp has none.

    Raises:
        ModelError: one line naming the fault.
    """
    root = read_urdf(path)
    tree = _Tree(root)
    joints = {j.name: j for j in tree.joints}
    moving = [j.name for j in tree.joints if j.type in MOVING]

    def named(given: str | None, default: str, role: str) -> str | None:
        if given is None:
            return default if default in joints and joints[default].type in MOVING else None
        if given not in joints:
            raise ModelError(f"tool_{role}_joint {given!r} is no joint of the tool URDF "
                             f"(its moving joints: {', '.join(moving) or 'none'})")
        if joints[given].type not in ("revolute", "continuous"):
            raise ModelError(f"tool_{role}_joint {given!r} must be revolute, it is "
                             f"{joints[given].type}")
        return given

    p, y, g = (named(pitch, "tool_pitch", "pitch"), named(yaw, "tool_yaw", "yaw"),
               named(grasp, "tool_grasp", "grasp"))
    if (p is None) != (y is None):
        raise ModelError("a tool's wrist needs both tool_pitch_joint and tool_yaw_joint "
                         "(or neither: a straight tool)")
    extra = [n for n in moving if n not in (p, y, g)]
    if extra:
        raise ModelError(f"tool joint {extra[0]!r} is not its pitch, yaw or grasp joint: "
                         f"name it (tool_pitch_joint, tool_yaw_joint, tool_grasp_joint) or "
                         f"make it fixed")
    for j in tree.joints:
        if j.element.find("mimic") is not None:
            raise ModelError(f"tool joint {j.name!r} is a mimic joint: not supported")
        if j.type in REFUSED:
            raise ModelError(f"tool joint {j.name!r} is {j.type}: not supported")
        if j.type == "continuous":
            _bound_continuous(j)
        if j.name in (p, y):
            _limit(j)
    tip_link = tip if tip is not None else ("tool_tip" if "tool_tip" in tree.links
                                            else tree.last_link(skip_grippers=False))
    if tip_link not in tree.links:
        raise ModelError(f"tool_tip_frame {tip_link!r} is no link of the tool URDF")
    model = build_model(ElementTree.tostring(root, encoding="unicode"))
    jid = {n: model.getJointId(n) for n in (p, y, g) if n is not None}
    tip_frame = model.frames[model.getFrameId(tip_link, pin.FrameType.BODY)]  # a link

    def on_z(M: pin.SE3, what: str, positive: bool = True) -> float:
        x, yy, z = (float(v) for v in M.translation)
        if math.hypot(x, yy) > AXIS_TOL_M or (z <= 0.0 if positive else z < 0.0):
            raise ModelError(f"{what} must lie on the +z axis of the frame before it (the "
                             f"shaft, wrist and jaw capsules run along z), it is at "
                             f"({x:.4g}, {yy:.4g}, {z:.4g}) m")
        return z

    def axis(name: str) -> str:
        el = joints[name].element.find("axis")
        a = np.array([float(v) for v in (el.get("xyz", "1 0 0") if el is not None
                                         else "1 0 0").split()], float)
        if a.shape != (3,) or not np.linalg.norm(a) > 0:
            raise ModelError(f"tool joint {name!r}: <axis xyz> must be a nonzero 3-vector")
        return " ".join(repr(float(v)) for v in a / np.linalg.norm(a))

    def lim(name: str | None) -> tuple[float, float, float]:
        if name is None:
            return 0.0, 0.0, 0.0
        j = model.joints[jid[name]]
        return (float(model.lowerPositionLimit[j.idx_q]), float(model.upperPositionLimit[j.idx_q]),
                float(model.velocityLimit[j.idx_v]))

    if p is not None and y is not None:
        if model.parents[jid[p]] != 0:
            raise ModelError(f"tool_pitch_joint {p!r} must be the first moving joint after "
                             f"the tool's root link")
        if model.parents[jid[y]] != jid[p]:
            raise ModelError(f"tool_yaw_joint {y!r} must follow tool_pitch_joint {p!r}")
        if tip_frame.parentJoint != jid[y]:
            raise ModelError(f"tool_tip_frame {tip_link!r} must be on the yaw joint's link "
                             f"(the grasp must not move the tracked tip)")
        M_pitch, M_yaw = model.jointPlacements[jid[p]], model.jointPlacements[jid[y]]
        shaft = on_z(M_pitch, f"the pitch joint {p!r}")
        wrist = on_z(M_yaw, f"the yaw joint {y!r}", positive=False)
        jaw = on_z(tip_frame.placement, f"the tip {tip_link!r}")
        pitch_axis, yaw_axis = axis(p), axis(y)
        M_tip = tip_frame.placement
    else:
        if tip_frame.parentJoint != 0:
            raise ModelError(f"tool_tip_frame {tip_link!r} of a tool without a wrist must not "
                             f"move (it hangs on joint "
                             f"{model.names[tip_frame.parentJoint]!r})")
        length = on_z(tip_frame.placement, f"the tip {tip_link!r}")
        if length <= 3 * _LOCKED_WRIST_M:
            raise ModelError(f"the tip {tip_link!r} is {length * 1e3:.1f} mm from the tool's "
                             f"root: too short for a shaft")
        shaft, wrist, jaw = length - 2 * _LOCKED_WRIST_M, _LOCKED_WRIST_M, _LOCKED_WRIST_M
        M_pitch = pin.SE3(np.eye(3), np.array([0.0, 0.0, shaft]))
        M_yaw = pin.SE3(np.eye(3), np.array([0.0, 0.0, wrist]))
        M_tip = pin.SE3(tip_frame.placement.rotation, np.array([0.0, 0.0, jaw]))
        pitch_axis, yaw_axis = "1 0 0", "0 1 0"
    if g is not None:
        if model.parents[jid[g]] != (jid[y] if y is not None else 0):
            raise ModelError(f"tool_grasp_joint {g!r} must follow the yaw joint (or, without "
                             f"a wrist, the tool's root link)")
        M_grasp = model.jointPlacements[jid[g]]
        if y is None:
            M_grasp = pin.SE3(np.eye(3), np.array([0.0, 0.0, -wrist - shaft])) * M_grasp
        grasp_axis = axis(g)
    else:
        M_grasp, grasp_axis = pin.SE3.Identity(), "0 1 0"
    xml = _TOOL_TEMPLATE.format(
        name=root.get("name", "tool"),
        pitch=_origin(M_pitch), pitch_axis=pitch_axis, pitch_limit=_limit_xml(lim(p)),
        yaw=_origin(M_yaw), yaw_axis=yaw_axis, yaw_limit=_limit_xml(lim(y)),
        grasp=_origin(M_grasp), grasp_axis=grasp_axis, grasp_limit=_limit_xml(lim(g)),
        tip=_origin(M_tip))
    frames = {0: "tool_base", **{jid[n]: f for n, f in ((p, "tool_wrist"), (y, "tool_jaw"),
                                                        (g, "tool_jaw_a")) if n is not None}}
    visuals = _visuals(root, model, frames, path.parent, package_dirs)
    return UrdfTool(xml, shaft, wrist, jaw, p is not None, visuals)


def _three(text: str | None, default: tuple[float, float, float]) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in (text or "").split())
    except ValueError:
        return default
    return (v[0], v[1], v[2]) if len(v) == 3 else default


def _visuals(root: ElementTree.Element, model: pin.Model, frames: dict[int, str],
             folder: Path, package_dirs: Sequence[Path]) -> tuple[ToolVisual, ...]:
    """The file's ``<visual>`` meshes on the app frames ``frames`` (by the joint the
    link moves with), placed as at every joint's 0."""
    out = []
    for link in root.findall("link"):
        name = link.get("name", "")
        if not model.existFrame(name, pin.FrameType.BODY):
            continue
        f = model.frames[model.getFrameId(name, pin.FrameType.BODY)]
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            if mesh is None:
                continue
            origin = visual.find("origin")
            M = pin.SE3(pin.rpy.rpyToMatrix(*_three(
                origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))),
                np.asarray(_three(origin.get("xyz") if origin is not None else None,
                                  (0.0, 0.0, 0.0))))
            T = f.placement * M
            filename = mesh.get("filename", "")
            found = resolve_mesh(filename, folder, package_dirs)
            xyz = tuple(float(x) for x in T.translation)
            rpy = tuple(float(x) for x in pin.rpy.matrixToRpy(T.rotation))
            out.append(ToolVisual(frames.get(int(f.parentJoint), "tool_base"), name, filename,
                                  None if found is None else str(found),
                                  (xyz[0], xyz[1], xyz[2]), (rpy[0], rpy[1], rpy[2]),
                                  _three(mesh.get("scale"), (1.0, 1.0, 1.0))))
    return tuple(out)


def _origin(M: pin.SE3) -> str:
    xyz = " ".join(repr(float(v)) for v in M.translation)
    rpy = " ".join(repr(float(v)) for v in pin.rpy.matrixToRpy(M.rotation))
    return f'<origin xyz="{xyz}" rpy="{rpy}"/>'


def _limit_xml(limit: tuple[float, float, float]) -> str:
    lo, hi, v = limit
    return f'<limit lower="{lo!r}" upper="{hi!r}" velocity="{v!r}" effort="1.0"/>'


_TOOL_TEMPLATE = """<?xml version="1.0"?>
<robot name="{name}">
  <link name="tool_base"/>
  <link name="tool_shaft"/>
  <joint name="tool_shaft_joint" type="fixed">
    <parent link="tool_base"/><child link="tool_shaft"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool_wrist"/>
  <joint name="tool_pitch" type="revolute">
    <parent link="tool_shaft"/><child link="tool_wrist"/>
    {pitch}<axis xyz="{pitch_axis}"/>{pitch_limit}
  </joint>
  <link name="tool_jaw"/>
  <joint name="tool_yaw" type="revolute">
    <parent link="tool_wrist"/><child link="tool_jaw"/>
    {yaw}<axis xyz="{yaw_axis}"/>{yaw_limit}
  </joint>
  <link name="tool_jaw_a"/>
  <joint name="tool_grasp" type="revolute">
    <parent link="tool_jaw"/><child link="tool_jaw_a"/>
    {grasp}<axis xyz="{grasp_axis}"/>{grasp_limit}
  </joint>
  <link name="tool_tip"/>
  <joint name="tool_tip_joint" type="fixed">
    <parent link="tool_jaw"/><child link="tool_tip"/>
    {tip}
  </joint>
</robot>
"""
