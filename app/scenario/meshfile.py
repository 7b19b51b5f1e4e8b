"""Obstacle mesh files: where a ``file`` key points, reading it with trimesh, its convex hull.

A mesh obstacle's ``file`` is looked up relative to the scenario file's folder first,
then relative to the package's assets folder (:func:`app.resources.assets_dir`);
an absolute path is taken as it is.  :func:`read_mesh` loads the file (trimesh, no
processing, so non-finite vertices are reported instead of silently dropped),
scales it, checks it against :mod:`app.scenario.ranges` and builds the convex hull
the distance queries use (:mod:`app.scenario.obstacles` says why the hull).  Results
are cached per (path, modification time, size, scale): the scenario loader, the
controller and the live scene read a file once.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.scenario import ranges


class MeshFileError(ValueError):
    """A mesh file the scenario cannot use; the message says why (no file name prefix).

    Attributes:
        key: the obstacle key to blame, ``"file"`` or (the scaled mesh too big) ``"scale"``.
    """

    def __init__(self, message: str, key: str = "file") -> None:
        super().__init__(message)
        self.key = key


@dataclass(frozen=True)
class ObstacleMesh:
    """A scaled obstacle mesh in its own frame and its convex hull [m].

    Attributes:
        vertices_m, faces: the triangle mesh as loaded and scaled ((V, 3) float, (F, 3) int).
        hull_vertices_m, hull_faces: its convex hull, faces wound outwards.
        bounding_radius_m: largest distance of a vertex from the mesh's origin [m].
    """

    vertices_m: np.ndarray
    faces: np.ndarray
    hull_vertices_m: np.ndarray
    hull_faces: np.ndarray
    bounding_radius_m: float


def resolve_mesh_path(file: str, scenario_dir: Path | None) -> Path | None:
    """The existing file meant by ``file``: absolute, or relative to ``scenario_dir``,
    else to the package's assets folder; ``None`` if there is none."""
    from app.resources import assets_dir

    path = Path(file)
    if path.is_absolute():
        return path if path.is_file() else None
    bases = ([scenario_dir] if scenario_dir is not None else []) + [assets_dir()]
    for base in bases:
        candidate = base / path
        if candidate.is_file():
            return candidate
    return None


def read_mesh(path: Path, scale: float = 1.0) -> ObstacleMesh:
    """Load, scale and check the mesh at ``path`` (cached while the file is unchanged).

    Raises:
        MeshFileError: unreadable, not a triangle mesh, empty, more than
            :data:`ranges.MESH_FACES_MAX` faces or :data:`ranges.MESH_FILE_BYTES_MAX`
            bytes, non-finite vertices, a flat convex hull, or a scaled vertex beyond
            :data:`ranges.MESH_EXTENT_M`.
    """
    try:
        st = path.stat()
    except OSError as exc:
        raise MeshFileError(f"cannot read the file ({exc.strerror or exc})") from None
    return _read_mesh(str(path), st.st_mtime_ns, st.st_size, float(scale))


@functools.lru_cache(maxsize=32)
def _read_mesh(path: str, mtime_ns: int, size: int, scale: float) -> ObstacleMesh:
    import trimesh

    if size > ranges.MESH_FILE_BYTES_MAX:
        raise MeshFileError(f"must be at most {ranges.MESH_FILE_BYTES_MAX / 1e6:g} MB, "
                            f"is {size / 1e6:.3g} MB")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for files it cannot parse
        text = " ".join(str(exc).split())
        text = text if len(text) <= 120 else text[:117] + "..."
        raise MeshFileError(f"cannot be read as a mesh by trimesh ({type(exc).__name__}: "
                            f"{text})") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshFileError(f"is not a triangle mesh (trimesh read a {type(mesh).__name__})")
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    vertices = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
    if len(faces) == 0:
        raise MeshFileError("is an empty mesh (no triangles)")
    if len(faces) > ranges.MESH_FACES_MAX:
        raise MeshFileError(f"must have at most {ranges.MESH_FACES_MAX} triangles, "
                            f"has {len(faces)}")
    if not np.all(np.isfinite(vertices)):
        raise MeshFileError("has non-finite vertex coordinates")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise MeshFileError("has triangles that refer to missing vertices")
    used = np.unique(faces)
    vertices = vertices * scale
    reach = float(np.abs(vertices[used]).max())
    if not reach <= ranges.MESH_EXTENT_M:
        raise MeshFileError(
            f"scaled by {scale:g} reaches {reach:.4g} m from its origin; every vertex must lie "
            f"within [{-ranges.MESH_EXTENT_M:g}, {ranges.MESH_EXTENT_M:g}] [m] per coordinate",
            key="scale")
    points = vertices[used]
    hull_vertices, hull_faces = convex_hull(points)
    radius = float(np.sqrt((points * points).sum(axis=1).max()))
    for array in (vertices, faces, hull_vertices, hull_faces):
        array.flags.writeable = False
    return ObstacleMesh(vertices, faces, hull_vertices, hull_faces, radius)


def convex_hull(points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of points (N, 3) [m]: its vertices and triangles, wound outwards.

    Raises:
        MeshFileError: the points span no volume (flat or degenerate).
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points_m, dtype=np.float64)
    try:
        hull = ConvexHull(points)
    except (QhullError, ValueError):
        raise MeshFileError("must enclose a volume (its convex hull is flat or degenerate)"
                            ) from None
    if not hull.volume > 0.0:
        raise MeshFileError("must enclose a volume (its convex hull is flat)")
    keep = np.unique(hull.simplices)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    vertices = points[keep]
    faces = remap[hull.simplices]
    # Wind every face outwards (qhull's simplices have no consistent order).
    inner = vertices.mean(axis=0)
    tri = vertices[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", normal, tri[:, 0] - inner) < 0.0
    faces[flip] = faces[flip][:, ::-1]
    return vertices, faces
