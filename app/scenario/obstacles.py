"""Obstacle geometry for coal: a sphere, capsule, box or triangle mesh in a placed frame.

:class:`ObstacleShape` turns an :class:`~app.scenario.spec.ObstacleSpec` into a coal
collision object (``geometry``) and its placement (``transform``):

- ``sphere``  -> ``coal.Sphere(radius_m)``;
- ``capsule`` -> ``coal.Capsule(radius_m, length_m)``, axis along the local z;
- ``box``     -> ``coal.Box(x, y, z)`` with the full edge lengths ``size_m``;
- ``mesh``    -> ``coal.Convex``: the **convex hull** of the scaled mesh, not the
  triangles (``coal.BVHModelOBBRSS``).

Why the hull for meshes.  Measured on a torus of 1920 triangles against the tool's
jaw capsule (r = 2.5 mm, 20 mm) at 60-80 seeded random poses with the capsule
outside, both give the distance to 2e-9 m of a brute-force point-triangle
reference and a normal equal to the distance gradient to 1e-8: outside a mesh the
BVH is right.  Inside it is not: a BVH has no notion of inside, so with the
capsule 5 mm into an icosphere of 30 mm coal returned -4e-5 m with a normal
tilted 90 deg from the surface normal, and with the capsule deep inside +0.017 m
(a positive distance whose gradient pushes the tool further in).  A tool can end
up inside an obstacle (a drag in the live scene moves the obstacle onto it), so
the BVH's sign would turn the avoidance around.  The convex hull (GJK/EPA) gives
the signed penetration depth there (-5.0 mm and -30 mm, normals along the surface
normal) and costs less (table below).  The price: a non-convex mesh is avoided as
its hull, a conservative shape (the tool never enters a concavity).  The live
scene draws the hull of a non-convex mesh beside the mesh itself.

Cost of one capsule-vs-shape query through :class:`~app.model.collision.DistanceFunctor`
(``into``, tool capsule r = 2.5 mm, 20 mm, 4 cm from the shape), best of 5 x 2000
calls, our 2-core machine shared with other jobs, 2026-12-16::

    sphere 2.6 us, capsule 2.6 us, box 3.3 us,
    mesh (torus, 1920 triangles): convex hull (520 points) 3.4 us; BVH 18.8 us

Measure with ``python -m app.scenario.obstacles`` (prints the same table).
"""

from __future__ import annotations

from pathlib import Path

import coal
import numpy as np

from app.scenario.meshfile import ObstacleMesh, convex_hull, read_mesh
from app.scenario.spec import ObstacleSpec
from app.scenario.trajectory import rotation_from_rpy


def convex_of(vertices_m: np.ndarray, faces: np.ndarray) -> coal.Convex:
    """A ``coal.Convex`` of a convex polytope given as vertices [m] and triangles."""
    points = coal.StdVec_Vec3s()
    for v in np.asarray(vertices_m, dtype=np.float64):
        points.append(v)
    triangles = coal.StdVec_Triangle()
    for a, b, c in np.asarray(faces, dtype=np.int64):
        triangles.append(coal.Triangle(int(a), int(b), int(c)))
    return coal.Convex(points, triangles)


class ObstacleShape:
    """An obstacle's coal geometry and its placement in the world.

    Args:
        spec: the obstacle (shape, size, orientation ``rpy_rad``, start position).
        scenario_dir: folder a relative mesh ``file`` is resolved against when
            ``spec.mesh_path`` is not set (the loader sets it).

    Attributes:
        spec: the obstacle.
        geometry: the coal object (a ``coal.Convex`` hull for meshes).
        transform: its placement, ``coal.Transform3s`` (origin at the obstacle's position).
        mesh: the loaded mesh and its hull (meshes only, else ``None``).
    """

    def __init__(self, spec: ObstacleSpec, scenario_dir: Path | None = None) -> None:
        self.spec = spec
        self.mesh: ObstacleMesh | None = None
        if spec.shape == "sphere":
            self.geometry: coal.CollisionGeometry = coal.Sphere(spec.radius_m)
        elif spec.shape == "capsule":
            self.geometry = coal.Capsule(spec.radius_m, spec.length_m)
        elif spec.shape == "box":
            assert spec.size_m is not None
            self.geometry = coal.Box(*(float(s) for s in spec.size_m))
        elif spec.shape == "mesh":
            self.mesh = read_mesh(mesh_path(spec, scenario_dir), spec.scale)
            self.geometry = convex_of(self.mesh.hull_vertices_m, self.mesh.hull_faces)
        else:
            raise ValueError(f"unknown obstacle shape {spec.shape!r}")
        self.rotation0 = rotation_from_rpy(spec.rpy_rad)
        """The spec's orientation (what :meth:`place` uses without a rotation)."""
        self._turned = False
        self.transform = coal.Transform3s()
        self.transform.setRotation(self.rotation0)
        self.transform.setTranslation(np.asarray(spec.position_m, dtype=float))

    @property
    def radius_m(self) -> float:
        """Sphere or capsule radius [m] (0 for a box or a mesh)."""
        return self.spec.radius_m

    def place(self, position_m: np.ndarray, rotation: np.ndarray | None = None) -> None:
        """Move the obstacle's origin to ``position_m`` [m], turned by ``rotation``
        (3x3, world from obstacle); ``None`` is the spec's ``rpy_rad``."""
        self.transform.setTranslation(np.asarray(position_m, dtype=float))
        if rotation is not None:
            self.transform.setRotation(np.asarray(rotation, dtype=float))
            self._turned = True
        elif self._turned:
            self.transform.setRotation(self.rotation0)
            self._turned = False


class SphereShape(ObstacleShape):
    """A coal sphere of radius ``radius_m`` [m]; :meth:`place` puts its centre (world).

    The sphere case of :class:`~app.scenario.obstacles.ObstacleShape`, built from a radius.
    """

    def __init__(self, radius_m: float) -> None:
        super().__init__(ObstacleSpec(name="sphere", position_m=(0.0, 0.0, 0.0),
                                      radius_m=float(radius_m)))



def mesh_path(spec: ObstacleSpec, scenario_dir: Path | None = None) -> Path:
    """The file of a mesh obstacle: ``spec.mesh_path``, else ``spec.file`` resolved
    against ``scenario_dir`` and the assets folder.

    Raises:
        FileNotFoundError: no such file.
    """
    from app.scenario.meshfile import resolve_mesh_path

    if spec.mesh_path is not None:
        return spec.mesh_path
    found = resolve_mesh_path(spec.file or "", scenario_dir)
    if found is None:
        raise FileNotFoundError(f"obstacle {spec.name}: mesh file {spec.file!r} not found")
    return found


def _measure() -> None:  # pragma: no cover - a measurement, run by hand
    """Print the per-shape query cost of the module docstring."""
    import functools
    import timeit

    import trimesh

    from app.model.collision import DistanceFunctor

    torus = trimesh.creation.torus(major_radius=0.03, minor_radius=0.01, major_sections=40,
                                   minor_sections=24)
    bvh = coal.BVHModelOBBRSS()
    bvh.beginModel(len(torus.faces), len(torus.vertices))
    bvh.addVertices(np.asarray(torus.vertices, dtype=np.float64))
    bvh.addTriangles(np.asarray(torus.faces, dtype=np.int64))
    bvh.endModel()
    hull = convex_hull(np.asarray(torus.vertices, dtype=np.float64))
    tool = coal.Capsule(0.0025, 0.02)
    shapes = {
        "sphere (r 10 mm)": coal.Sphere(0.01),
        "capsule (r 10 mm, 40 mm)": coal.Capsule(0.01, 0.04),
        "box (20 x 30 x 40 mm)": coal.Box(0.02, 0.03, 0.04),
        f"mesh, convex hull ({len(torus.faces)} triangles, {len(hull[0])} hull points)":
            convex_of(*hull),
        f"mesh, BVHModelOBBRSS ({len(torus.faces)} triangles)": bvh,
    }
    from app.resources import assets_dir

    blob = read_mesh(assets_dir() / "organ_blob.stl")
    shapes[f"mesh organ_blob.stl, convex hull ({len(blob.faces)} triangles, "
           f"{len(blob.hull_vertices_m)} hull points)"] = convex_of(blob.hull_vertices_m,
                                                                   blob.hull_faces)
    tf_tool = coal.Transform3s(np.eye(3), np.array([0.07, 0.01, 0.005]))
    tf_shape = coal.Transform3s()
    p_a, p_b, n = np.empty(3), np.empty(3), np.empty(3)
    for label, geometry in shapes.items():
        query = functools.partial(DistanceFunctor(tool, geometry).into, tf_tool, tf_shape,
                                  p_a, p_b, n)
        best = min(timeit.repeat(query, number=2000, repeat=5)) / 2000
        print(f"{label}: {best * 1e6:.2f} us per query")


if __name__ == "__main__":  # pragma: no cover
    _measure()
