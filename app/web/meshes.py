"""Meshes of the live scene: the arm links, the surgical tool, trocars, abdominal wall,
obstacles.

Arm links come from the VISUAL geometry of the arm's URDF in ``example-robot-data``
or the scenario's own (pinocchio's geometry model of :func:`app.model.robot.visual_urdf`,
whose missing meshes are replaced by the collision shapes; the COLLADA files are
loaded by trimesh, which needs ``pycollada``), merged per link and colour and sent as
GLB, whatever the robot (cached per robot kind).  The tool, the trocars and the wall
are generated here with trimesh.  All meshes are in metres, in the frame of the link that carries
them; every tool part extends along that frame's +z axis like the kinematic
model (``assets/surgical_tool.urdf``).  Everything is built once and cached.

trimesh is imported on first use, not with this module: with scipy it takes
~0.8 s, and the live app binds its port before it builds any mesh
(:meth:`app.web.server.LiveApp.start`).
"""

from __future__ import annotations

import functools
import importlib.util
import io
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING

import coal
import numpy as np
import pinocchio as pin

from app.errors import ModelError
from app.model.collision import CapsuleSpec
from app.model.robot import ArmModel, RobotKind, ToolGeometry, robot_urdf, visual_urdf
from app.scenario.meshfile import read_mesh
from app.scenario.obstacles import mesh_path
from app.scenario.spec import ObstacleSpec


def _lazy_module(name: str) -> ModuleType:
    """``name``, executed on its first attribute access (the standard library's
    ``importlib.util.LazyLoader``); an already imported module is returned as is."""
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.find_spec(name)
    if spec is None or spec.loader is None:  # pragma: no cover - a dependency
        raise ImportError(f"no module named {name!r}")
    loader = importlib.util.LazyLoader(spec.loader)
    spec.loader = loader
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    loader.exec_module(module)
    return module


if TYPE_CHECKING:
    import trimesh
else:
    trimesh = _lazy_module("trimesh")

Rgb = tuple[int, int, int]

SHAFT_RGB: Rgb = (200, 202, 208)
HOUSING_RGB: Rgb = (52, 64, 84)
WRIST_RGB: Rgb = (90, 94, 102)
JAW_RGB: Rgb = (214, 190, 120)
CAPSULE_RGB: Rgb = (255, 214, 64)
TROCAR_RGB: Rgb = (62, 110, 170)
WALL_RGB: Rgb = (236, 172, 150)
OBSTACLE_RGB: Rgb = (225, 70, 60)
OBSTACLE_OPACITY = 0.6
HULL_OPACITY = 0.18

HOUSING_RADIUS_M = 0.026
HOUSING_LENGTH_M = 0.06
"""Drive housing at the flange: drawn only, not part of the collision model [m]."""


@dataclass(frozen=True)
class MeshData:
    """A triangle mesh ready for ``add_mesh_simple``: vertices [m], faces, colour."""

    vertices: np.ndarray
    faces: np.ndarray
    rgb: Rgb

    @staticmethod
    def of(mesh: trimesh.Trimesh, rgb: Rgb) -> MeshData:
        return MeshData(np.asarray(mesh.vertices, np.float32),
                        np.asarray(mesh.faces, np.uint32), rgb)


def _concat(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """One mesh from several (trimesh types the result loosely)."""
    mesh = trimesh.util.concatenate(parts) if len(parts) > 1 else parts[0]
    if not isinstance(mesh, trimesh.Trimesh):  # pragma: no cover - trimesh contract
        raise ModelError("mesh concatenation did not give a triangle mesh")
    return mesh


# ----------------------------------------------------------------- arm links


@dataclass(frozen=True)
class LinkMesh:
    """The visual mesh of one arm link, as GLB, in the frame of that link.

    Attributes:
        frame: the link's frame name (one of :attr:`ArmModel.link_frames`).
        glb: the binary glTF, metres, merged per colour.
        vertices: vertex count.
    """

    frame: str
    glb: bytes
    vertices: int


def arm_link_meshes(arm: ArmModel) -> tuple[LinkMesh, ...]:
    """The visual meshes of every link of ``arm`` that carries one (cached per robot kind)."""
    frames = tuple(arm.model.frames[f].name for f in arm.link_frames)
    return _robot_link_meshes(arm.robot, frames)


@functools.cache
def _robot_link_meshes(kind: RobotKind, frames: tuple[str, ...]) -> tuple[LinkMesh, ...]:
    """Build pinocchio's VISUAL geometry model of ``kind``'s URDF and merge, per link
    frame in ``frames``, the geometry objects attached to it.

    Each object's mesh file is loaded with trimesh, scaled by ``meshScale`` and
    placed by its ``placement`` relative to the frame (pinocchio stores it
    relative to the parent joint, like the frame's own placement).

    Raises:
        ModelError: a mesh file is missing or cannot be read.
    """
    xml, _ = visual_urdf(kind)  # mesh references made absolute, missing ones replaced
    model = pin.buildModelFromXML(xml)
    visual = pin.buildGeomFromUrdfString(model, xml, pin.VISUAL,
                                         package_dirs=[str(robot_urdf(kind).parent)])
    groups: dict[str, dict[Rgb, list[trimesh.Trimesh]]] = {name: {} for name in frames}
    for g in visual.geometryObjects:
        frame = model.frames[g.parentFrame]
        if frame.name not in groups:
            continue
        if frame.parentJoint != g.parentJoint:  # pragma: no cover - pinocchio contract
            raise ModelError(f"{kind.name}: visual {g.name} is not on its frame's joint")
        T = (frame.placement.inverse() * g.placement).homogeneous
        for part, rgb in _geometry_parts(g, kind.name):
            part.apply_transform(T)
            groups[frame.name].setdefault(rgb, []).append(part)
    out = []
    for name in frames:
        if not groups[name]:
            raise ModelError(f"{kind.name}: link {name} has no visual mesh in its URDF")
        out.append(_link_glb(name, groups[name]))
    return tuple(out)


def _geometry_parts(g: pin.GeometryObject, robot: str
                    ) -> list[tuple[trimesh.Trimesh, Rgb]]:
    """Triangle meshes of one visual geometry object, scaled, in the object's frame."""
    shape = g.geometry
    fallback = _rgb_of(g.meshColor)
    if isinstance(shape, coal.Box):
        return [(trimesh.creation.box(extents=2.0 * np.asarray(shape.halfSide)), fallback)]
    if isinstance(shape, coal.Cylinder):
        return [(trimesh.creation.cylinder(radius=shape.radius, height=2.0 * shape.halfLength),
                 fallback)]
    if isinstance(shape, coal.Sphere):
        return [(trimesh.creation.icosphere(radius=shape.radius), fallback)]
    path = Path(g.meshPath)
    if not path.is_file():
        raise ModelError(f"{robot} visual mesh not found: {path}")
    try:
        loaded = trimesh.load(path, force="scene")
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ModelError(f"reading {path.name} needs pycollada (pip install pycollada): "
                         f"{exc}") from exc
    if not isinstance(loaded, trimesh.Scene):  # pragma: no cover - force="scene"
        raise ModelError(f"{path.name} did not load as a scene")
    scale = np.asarray(g.meshScale, float)
    parts = []
    for part in loaded.dump(concatenate=False):
        if not isinstance(part, trimesh.Trimesh) or len(part.faces) == 0:
            continue  # points or paths: nothing to draw
        mesh = trimesh.Trimesh(np.asarray(part.vertices) * scale, part.faces, process=False)
        parts.append((mesh, _material_rgb(part, fallback)))
    if not parts:
        raise ModelError(f"{path.name} holds no triangles")
    return parts


def _link_glb(frame: str, groups: dict[Rgb, list[trimesh.Trimesh]]) -> LinkMesh:
    """One GLB of a link's parts, merged per colour (texture coordinates dropped)."""
    scene = trimesh.Scene()
    count = 0
    for k, (colour, parts) in enumerate(sorted(groups.items())):
        mesh = _concat(parts)
        count += len(mesh.vertices)
        material = trimesh.visual.material.PBRMaterial(
            baseColorFactor=(*colour, 255), metallicFactor=0.05, roughnessFactor=0.55)
        mesh.visual = trimesh.visual.TextureVisuals(material=material)
        scene.add_geometry(mesh, geom_name=f"{frame}_{k}")
    with io.BytesIO() as buffer:
        scene.export(buffer, file_type="glb")
        return LinkMesh(frame, buffer.getvalue(), count)


def _rgb_of(colour: object) -> Rgb:
    """8-bit RGB of a colour given as floats in [0, 1] or as 0-255 numbers."""
    c = np.asarray(colour, float).reshape(-1)[:3]
    if c.max() <= 1.0:
        c = c * 255.0
    r, g, b = (int(round(v)) for v in np.clip(c, 0, 255))
    return (r, g, b)


def _material_rgb(mesh: trimesh.Trimesh, fallback: Rgb) -> Rgb:
    """Base colour of a loaded sub-mesh (``fallback``, the URDF's, when it has none)."""
    material = getattr(mesh.visual, "material", None)
    colour = getattr(material, "baseColorFactor", None)
    if colour is None:
        colour = getattr(material, "main_color", None)
    if colour is None:
        return fallback
    c = np.asarray(colour).reshape(-1)[:3]
    if c.dtype.kind == "f" and c.max() <= 1.0:
        c = c * 255.0
    r, g, b = (int(v) for v in np.clip(c, 0, 255))
    return (r, g, b)


# ---------------------------------------------------------------------- tool


def _cylinder_z(radius_m: float, z0_m: float, z1_m: float, sections: int = 24) -> trimesh.Trimesh:
    """Cylinder along +z from ``z0_m`` to ``z1_m``."""
    mesh = trimesh.creation.cylinder(radius=radius_m, height=z1_m - z0_m, sections=sections)
    mesh.apply_translation((0.0, 0.0, 0.5 * (z0_m + z1_m)))
    return mesh


def _rotated(mesh: trimesh.Trimesh, axis: tuple[float, float, float],
             angle_rad: float) -> trimesh.Trimesh:
    mesh.apply_transform(trimesh.transformations.rotation_matrix(angle_rad, axis))
    return mesh


def housing_mesh(rgb: Rgb = HOUSING_RGB) -> MeshData:
    """Drive housing at the flange (tool_base frame): a cylinder tapering to the shaft,
    coloured ``rgb`` (the live scene uses the arm's colour)."""
    body = _cylinder_z(HOUSING_RADIUS_M, 0.0, HOUSING_LENGTH_M, sections=40)
    cone = trimesh.creation.cone(radius=0.6 * HOUSING_RADIUS_M, height=0.025, sections=40)
    cone.apply_translation((0.0, 0.0, HOUSING_LENGTH_M))
    return MeshData.of(_concat([body, cone]), rgb)


def shaft_mesh(g: ToolGeometry) -> MeshData:
    """The shaft (tool_base frame), from the housing to the pitch axis."""
    return MeshData.of(_cylinder_z(g.shaft_radius_m, HOUSING_LENGTH_M, g.shaft_length_m),
                       SHAFT_RGB)


def wrist_mesh(g: ToolGeometry) -> MeshData:
    """The wrist link (tool_wrist frame): a short tube with the pitch pin along x."""
    tube = _cylinder_z(0.95 * g.shaft_radius_m, -0.001, g.wrist_length_m)
    pitch_pin = _rotated(_cylinder_z(0.0011, -0.0031, 0.0031, 12), (0.0, 1.0, 0.0), np.pi / 2)
    return MeshData.of(_concat([tube, pitch_pin]), WRIST_RGB)


def jaw_mesh(g: ToolGeometry, side: int) -> MeshData:
    """One jaw (tool_jaw_a frame for ``side=+1``, its mirror for ``side=-1``).

    A tapered wedge on one side of the jaw plane, from the yaw axis (z = 0) to
    the tip (z = jaw length); the grasp angle rotates it about y, so the two
    jaws part symmetrically.  The ``+1`` jaw also carries the yaw pin.
    """
    L, w = g.jaw_length_m, g.jaw_radius_m
    x0, x1 = 0.0, side * 0.9 * w
    pts = [(x0, -0.75 * w, 0.0), (x0, 0.75 * w, 0.0), (x1, -0.75 * w, 0.0),
           (x1, 0.75 * w, 0.0), (x0, -0.25 * w, L), (x0, 0.25 * w, L),
           (0.35 * x1, -0.25 * w, L), (0.35 * x1, 0.25 * w, L)]
    wedge = trimesh.convex.convex_hull(np.array(pts))
    parts = [wedge]
    if side > 0:
        parts.append(_rotated(_cylinder_z(0.0011, -0.0028, 0.0028, 12), (1.0, 0.0, 0.0),
                              np.pi / 2))
    return MeshData.of(_concat(parts), JAW_RGB)


def capsule_mesh(spec: CapsuleSpec) -> MeshData:
    """A collision capsule in the frame that carries it (from ``z0_m`` to ``z1_m``)."""
    mesh = trimesh.creation.capsule(height=spec.length_m, radius=spec.radius_m, count=(12, 12))
    mesh.apply_translation((0.0, 0.0, 0.5 * (spec.z0_m + spec.z1_m)))
    return MeshData.of(mesh, CAPSULE_RGB)


# ----------------------------------------------------------------- the body


def trocar_mesh(axis_world: np.ndarray) -> MeshData:
    """A trocar at the origin: a ring in the wall and a cannula sticking out of it.

    Args:
        axis_world: shaft direction through the trocar, pointing into the body.
    """
    ring = trimesh.creation.torus(major_radius=0.007, minor_radius=0.0022,
                                  major_sections=32, minor_sections=12)
    cannula = trimesh.creation.annulus(r_min=0.0032, r_max=0.0042, height=0.045, sections=32)
    cannula.apply_translation((0.0, 0.0, 0.0175))  # from 5 mm inside to 40 mm outside
    out = -np.asarray(axis_world, float)
    out /= np.linalg.norm(out)
    ref = np.array([1.0, 0.0, 0.0]) if abs(out[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(ref, out)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(out, x), out])
    mesh = _concat([ring, cannula])
    mesh.apply_transform(T)
    return MeshData.of(mesh, TROCAR_RGB)


def abdominal_wall_mesh(trocars_m: list[np.ndarray], half_x_m: float = 0.22,
                        half_y_m: float = 0.17, dome_m: float = 0.035) -> MeshData:
    """A shallow elliptic dome through the trocars (world frame) [m].

    ``z = z_top - dome (r_x^2 + r_y^2)`` over the ellipse ``r <= 1`` centred
    between the trocars, with ``z_top`` chosen so the dome passes through them
    (exactly when they sit symmetrically).
    """
    pts = np.array(trocars_m, float).reshape(-1, 3)
    cx, cy = pts[:, 0].mean(), pts[:, 1].mean()
    r2 = ((pts[:, 0] - cx) / half_x_m) ** 2 + ((pts[:, 1] - cy) / half_y_m) ** 2
    z_top = float(pts[:, 2].mean() + dome_m * r2.mean())
    n_r, n_t = 20, 72
    verts = [(cx, cy, z_top)]
    for i in range(1, n_r + 1):
        r = i / n_r
        for j in range(n_t):
            th = 2.0 * np.pi * j / n_t
            verts.append((cx + half_x_m * r * np.cos(th), cy + half_y_m * r * np.sin(th),
                          z_top - dome_m * r * r))
    faces = [(0, 1 + j, 1 + (j + 1) % n_t) for j in range(n_t)]
    for i in range(n_r - 1):
        a, b = 1 + i * n_t, 1 + (i + 1) * n_t
        for j in range(n_t):
            jn = (j + 1) % n_t
            faces += [(a + j, b + j, b + jn), (a + j, b + jn, a + jn)]
    return MeshData(np.array(verts, np.float32), np.array(faces, np.uint32), WALL_RGB)


def check_meshes_available(arms: Sequence[ArmModel]) -> None:
    """Load the link meshes of every arm once (at start, so errors surface early).

    Raises:
        ModelError: a mesh cannot be read.
    """
    for arm in arms:
        arm_link_meshes(arm)


# ------------------------------------------------------------- obstacles


def obstacle_meshes(spec: ObstacleSpec) -> list[tuple[str, MeshData, float]]:
    """What the live scene draws for an obstacle that is not a sphere, in its own frame:
    ``(part, mesh, opacity)`` items.  A capsule (axis z) or box as is; a mesh as loaded,
    plus its convex hull, fainter, when that differs (the hull is what the controller
    avoids, :mod:`app.scenario.obstacles`)."""
    if spec.shape == "capsule":
        shape = trimesh.creation.capsule(height=spec.length_m, radius=spec.radius_m,
                                         count=(24, 24))
        return [("shape", MeshData.of(shape, OBSTACLE_RGB), OBSTACLE_OPACITY)]
    if spec.shape == "box":
        assert spec.size_m is not None
        shape = trimesh.creation.box(extents=spec.size_m)
        return [("shape", MeshData.of(shape, OBSTACLE_RGB), OBSTACLE_OPACITY)]
    if spec.shape != "mesh":
        raise ValueError(f"obstacle {spec.name}: no mesh for shape {spec.shape!r}")
    mesh = read_mesh(mesh_path(spec), spec.scale)
    parts = [("shape", MeshData(np.asarray(mesh.vertices_m, np.float32),
                                np.asarray(mesh.faces, np.uint32), OBSTACLE_RGB),
              OBSTACLE_OPACITY)]
    hull = trimesh.Trimesh(mesh.hull_vertices_m, mesh.hull_faces, process=False)
    solid = trimesh.Trimesh(mesh.vertices_m, mesh.faces, process=True)
    if not (solid.is_volume and abs(solid.volume - hull.volume) <= 1e-3 * hull.volume):
        parts.append(("hull", MeshData(np.asarray(mesh.hull_vertices_m, np.float32),
                                       np.asarray(mesh.hull_faces, np.uint32), OBSTACLE_RGB),
                      HULL_OPACITY))
    return parts
