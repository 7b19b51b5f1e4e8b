"""Generate the obstacle meshes shipped in ``assets/`` (run from the repository root).

``python assets/make_meshes.py`` rewrites:

- ``organ_blob.stl``: a bumpy ellipsoid (semi-axes 16 x 11 x 9 mm before the bumps),
  5120 triangles, in metres, origin at its centre; slightly non-convex, so the
  controller avoids its convex hull (:mod:`app.scenario.obstacles`).  Used by
  ``scenarios/shapes_demo.toml``.

- ``lobe.stl``: a smooth lobe (a UV sphere of 22 x 24 segments, semi-axes
  14 x 9 x 6 mm, flattened underneath), 1920 triangles: the mesh of the
  two-mesh benchmark scene ``scenarios/bench_meshes.toml``.

- the anatomy of ``scenarios/anatomy.toml`` and ``anatomy_camera.toml`` (metres,
  origin at each organ's centre, all convex or nearly so, since the controller
  avoids an organ's convex hull): ``liver_lobe.stl`` (a bumpy, flattened
  ellipsoid 70 x 45 x 19 mm, 5120 triangles), ``bowel_loop.stl`` (a bent
  sausage, 58 mm long and 18 mm thick, 2048 triangles; three of them in the
  scene), ``vessel.stl`` (a tube 90 mm long and 6 mm across, 4096 triangles).

The output is deterministic (no random numbers); commit it with this script.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

HERE = Path(__file__).resolve().parent
SEMI_AXES_M = np.array([0.016, 0.011, 0.009])
BUMP = 0.08
"""Relative height of the bumps."""


def organ_blob() -> trimesh.Trimesh:
    """The bumpy ellipsoid: an icosphere (4 subdivisions) scaled per axis, each vertex
    pushed along its direction by ``1 + BUMP sin(3 theta) cos(2 phi)``."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    v = np.asarray(sphere.vertices, dtype=np.float64)
    theta = np.arccos(np.clip(v[:, 2], -1.0, 1.0))
    phi = np.arctan2(v[:, 1], v[:, 0])
    radial = 1.0 + BUMP * np.sin(3.0 * theta) * np.cos(2.0 * phi)
    vertices = v * radial[:, None] * SEMI_AXES_M
    return trimesh.Trimesh(vertices, np.asarray(sphere.faces), process=False)


LOBE_SEMI_AXES_M = np.array([0.014, 0.009, 0.006])


def lobe() -> trimesh.Trimesh:
    """The lobe: a UV sphere scaled per axis, its lower half flattened to 60 %."""
    sphere = trimesh.creation.uv_sphere(radius=1.0, count=[22, 24])
    v = np.asarray(sphere.vertices, dtype=np.float64) * LOBE_SEMI_AXES_M
    v[v[:, 2] < 0.0, 2] *= 0.6
    return trimesh.Trimesh(v, np.asarray(sphere.faces), process=True)


def liver_lobe() -> trimesh.Trimesh:
    """Bumpy ellipsoid, flattened below (the lobe's visceral face)."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    v = np.asarray(sphere.vertices, dtype=np.float64)
    theta = np.arccos(np.clip(v[:, 2], -1.0, 1.0))
    phi = np.arctan2(v[:, 1], v[:, 0])
    radial = 1.0 + 0.04 * np.sin(2.0 * theta) * np.cos(3.0 * phi)
    v = v * radial[:, None] * np.array([0.035, 0.0225, 0.011])
    v[v[:, 2] < 0.0, 2] *= 0.7
    return trimesh.Trimesh(v, np.asarray(sphere.faces), process=False)


def bowel_loop() -> trimesh.Trimesh:
    """A capsule (40 mm between the cap centres, radius 9 mm), gently bent about y."""
    mesh = trimesh.creation.capsule(height=0.04, radius=0.009, count=[32, 32])
    v = np.asarray(mesh.vertices, dtype=np.float64)
    # Bend: lift the ends by up to 3 mm (a parabola along the axis, z).
    v[:, 0] += 3.0 * (v[:, 2] / 0.029) ** 2 * 1e-3
    faces = np.asarray(mesh.faces)
    return trimesh.Trimesh(v, faces, process=False)


def vessel() -> trimesh.Trimesh:
    """A straight tube along z, 90 mm long and 6 mm across, finely subdivided."""
    mesh = trimesh.creation.cylinder(radius=0.003, height=0.09, sections=64)
    while len(mesh.faces) < 3000:
        mesh = mesh.subdivide()
    return mesh


def main() -> None:
    for name, mesh in (("organ_blob.stl", organ_blob()), ("lobe.stl", lobe()),
                       ("liver_lobe.stl", liver_lobe()), ("bowel_loop.stl", bowel_loop()),
                       ("vessel.stl", vessel())):
        path = HERE / name
        mesh.export(path)
        print(f"{path.name}: {len(mesh.faces)} triangles, extents "
              f"{np.round(mesh.extents, 4)} m")


if __name__ == "__main__":
    main()
