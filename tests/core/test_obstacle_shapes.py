"""Obstacles of any shape: coal geometry, the pair normal against finite differences,
the obstacle-motion rate (translation and rotation), and the scenario keys.

Every shape (sphere, capsule, box, and meshes written to STL here: an icosphere, a
box and a torus) is checked at seeded random relative poses with a positive
distance: moving or turning the tool capsule or the obstacle by a small step
changes coal's distance by ``n . (delta p at the witness point)`` to first order.
"""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from app.control.controller import HqpController, ObstacleSample
from app.errors import ScenarioError
from app.model.collision import CapsuleShape, DistanceFunctor, tool_capsules
from app.model.robot import ToolGeometry
from app.scenario import ObstacleSpec, load_scenario, parse_scenario, scenario_to_dict
from app.scenario.meshfile import read_mesh
from app.scenario.obstacles import ObstacleShape, SphereShape
from app.scenario.scene import Scene
from app.scenario.trajectory import rotation_from_rpy

ROOT = Path(__file__).resolve().parents[2]
H = 1e-6
"""Finite-difference step [m] and [rad]."""
SEED = 20261216
POSES = 30
"""Random relative poses per shape."""


# ----------------------------------------------------------------- the shapes


def _write_meshes(folder: Path) -> dict[str, Path]:
    """An icosphere, a box and a torus (non-convex) as STL files [m]."""
    meshes = {
        "icosphere": trimesh.creation.icosphere(subdivisions=3, radius=0.012),
        "boxmesh": trimesh.creation.box(extents=(0.02, 0.014, 0.03)),
        "torus": trimesh.creation.torus(major_radius=0.018, minor_radius=0.006,
                                        major_sections=40, minor_sections=24),
    }
    paths = {}
    for name, mesh in meshes.items():
        paths[name] = folder / f"{name}.stl"
        mesh.export(paths[name])
    return paths


@pytest.fixture(scope="module")
def mesh_files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    return _write_meshes(tmp_path_factory.mktemp("meshes"))


def _specs(mesh_files: dict[str, Path]) -> dict[str, ObstacleSpec]:
    rpy = (0.4, -0.7, 1.1)
    origin = (0.0, 0.0, 0.0)
    specs = {
        "sphere": ObstacleSpec("s", origin, radius_m=0.01),
        "capsule": ObstacleSpec("c", origin, radius_m=0.006, shape="capsule", length_m=0.03,
                                rpy_rad=rpy),
        "box": ObstacleSpec("b", origin, shape="box", size_m=(0.02, 0.03, 0.012), rpy_rad=rpy),
    }
    for name, path in mesh_files.items():
        specs[f"mesh-{name}"] = ObstacleSpec(name, origin, shape="mesh", file=path.name,
                                             mesh_path=path, rpy_rad=rpy)
    return specs


SHAPES = ["sphere", "capsule", "box", "mesh-icosphere", "mesh-boxmesh", "mesh-torus"]


def _random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.exp3(rng.normal(size=3) * 2.0)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _jaw() -> CapsuleShape:
    return CapsuleShape(tool_capsules(ToolGeometry())[2])


def test_shapes_are_the_coal_objects_asked_for(mesh_files: dict[str, Path]) -> None:
    specs = _specs(mesh_files)
    kinds = {name: type(ObstacleShape(spec).geometry).__name__ for name, spec in specs.items()}
    assert kinds == {"sphere": "Sphere", "capsule": "Capsule", "box": "Box",
                     "mesh-icosphere": "Convex", "mesh-boxmesh": "Convex", "mesh-torus": "Convex"}
    box = ObstacleShape(specs["box"])
    assert np.allclose(box.geometry.halfSide, [0.01, 0.015, 0.006])
    capsule = ObstacleShape(specs["capsule"])
    assert capsule.geometry.radius == 0.006 and capsule.geometry.halfLength == 0.015
    # The placement carries the spec's orientation, and place() without a rotation
    # goes back to it after a turned placement.
    R0 = rotation_from_rpy(specs["box"].rpy_rad)
    assert np.allclose(box.transform.getRotation(), R0)
    box.place(np.array([0.1, 0.0, 0.0]), np.eye(3))
    assert np.allclose(box.transform.getRotation(), np.eye(3))
    box.place(np.array([0.2, 0.0, 0.0]))
    assert np.allclose(box.transform.getRotation(), R0)
    assert np.allclose(box.transform.getTranslation(), [0.2, 0.0, 0.0])


def test_sphere_shape_is_the_sphere_case() -> None:
    sphere = SphereShape(0.01)
    assert isinstance(sphere, ObstacleShape) and sphere.radius_m == 0.01
    assert type(sphere.geometry).__name__ == "Sphere"
    sphere.place(np.array([0.0, 0.0, 0.05]))
    jaw = _jaw()
    jaw.place(pin.SE3.Identity())
    res = DistanceFunctor(jaw.geometry, sphere.geometry)(jaw.transform, sphere.transform)
    # The jaw runs from z = 0 to its length along z: its end cap is nearest.
    g = ToolGeometry()
    assert res.distance_m == pytest.approx(0.05 - g.jaw_length_m - g.jaw_radius_m - 0.01,
                                           abs=1e-9)


def test_bounding_radius(mesh_files: dict[str, Path]) -> None:
    specs = _specs(mesh_files)
    assert specs["sphere"].bounding_radius_m == 0.01
    assert specs["capsule"].bounding_radius_m == pytest.approx(0.006 + 0.015)
    assert specs["box"].bounding_radius_m == pytest.approx(0.5 * np.linalg.norm([0.02, 0.03,
                                                                                 0.012]))
    # (STL stores float32 coordinates)
    assert specs["mesh-icosphere"].bounding_radius_m == pytest.approx(0.012, rel=1e-6)
    assert specs["mesh-torus"].bounding_radius_m == pytest.approx(0.024, rel=1e-6)


# ------------------------------------------------- first-order change of the distance


def _placed_pairs(spec: ObstacleSpec, rng: np.random.Generator
                  ) -> list[tuple[CapsuleShape, ObstacleShape, DistanceFunctor]]:
    """Tool jaw capsule and obstacle at random poses with 1-25 mm between them."""
    out = []
    for _ in range(POSES):
        jaw, ob = _jaw(), ObstacleShape(spec)
        f = DistanceFunctor(jaw.geometry, ob.geometry)
        ob.place(rng.uniform(-0.05, 0.05, 3), _random_rotation(rng))
        c = ob.transform.getTranslation()
        reach = spec.bounding_radius_m + jaw.spec.length_m / 2 + rng.uniform(0.0, 0.02)
        R = _random_rotation(rng)
        centre = c + reach * _unit(rng)
        jaw.place(pin.SE3(R, centre - R[:, 2] * jaw.spec.length_m / 2))
        if f(jaw.transform, ob.transform).distance_m > 1e-3:
            out.append((jaw, ob, f))
    return out


def _move(tf: object, dp: np.ndarray, dR: np.ndarray, about: np.ndarray) -> object:
    """``tf`` turned by ``dR`` about the point ``about`` and moved by ``dp``."""
    import coal

    R, p = tf.getRotation(), tf.getTranslation()  # type: ignore[attr-defined]
    return coal.Transform3s(dR @ R, about + dR @ (p - about) + dp)


@pytest.mark.parametrize("shape", SHAPES)
def test_distance_rate_matches_witness_points(mesh_files: dict[str, Path], shape: str) -> None:
    """For tool motion and for obstacle motion, translation and rotation: the central
    difference of coal's distance equals ``n . v`` at the witness point (``v`` the
    velocity of that point as fixed on its body), and ``p_b - p_a = d n``."""
    spec = _specs(mesh_files)[shape]
    rng = np.random.default_rng(SEED + SHAPES.index(shape))
    cases = _placed_pairs(spec, rng)
    assert len(cases) >= POSES // 2, "too few poses with a positive distance"
    worst = 0.0
    for jaw, ob, f in cases:
        res = f(jaw.transform, ob.transform)
        n = res.normal
        assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-9)
        assert np.allclose(res.p_b - res.p_a, res.distance_m * n, atol=1e-9)
        c_a = jaw.transform.getTranslation()
        c_b = ob.transform.getTranslation()
        u, w = _unit(rng), _unit(rng)
        I3 = np.eye(3)
        moves = [  # (moves A?, translation per unit step, rotation axis or None, expected rate)
            (True, u, None, -n @ u),
            (True, np.zeros(3), w, -n @ np.cross(w, res.p_a - c_a)),
            (False, u, None, n @ u),
            (False, np.zeros(3), w, n @ np.cross(w, res.p_b - c_b)),
        ]
        for moves_a, dp, axis, expected in moves:
            d = []
            for sign in (1.0, -1.0):
                dR = I3 if axis is None else pin.exp3(sign * H * axis)
                if moves_a:
                    d.append(f(_move(jaw.transform, sign * H * dp, dR, c_a), ob.transform)
                             .distance_m)
                else:
                    d.append(f(jaw.transform, _move(ob.transform, sign * H * dp, dR, c_b))
                             .distance_m)
            rate = (d[0] - d[1]) / (2.0 * H)
            worst = max(worst, abs(rate - expected))
            assert rate == pytest.approx(expected, abs=1e-7), (shape, moves_a, axis is None)
    print(f"{shape}: {len(cases)} poses, largest rate error {worst:.2e}")


def _segment_mesh_distance(a: np.ndarray, b: np.ndarray, mesh: trimesh.Trimesh,
                           samples: int = 801) -> float:
    """Brute force: smallest distance from points along segment ab to the mesh's triangles."""
    P = a + np.linspace(0.0, 1.0, samples)[:, None] * (b - a)
    T = np.asarray(mesh.triangles)
    A, B, C = T[:, 0], T[:, 1], T[:, 2]
    Q = P[:, None, :]

    def to_segment(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        d = Y - X
        t = np.clip(np.einsum("ntk,tk->nt", Q - X, d) / np.einsum("tk,tk->t", d, d), 0.0, 1.0)
        return np.linalg.norm(Q - (X + t[..., None] * d), axis=-1)

    best = np.minimum(np.minimum(to_segment(A, B), to_segment(B, C)), to_segment(C, A))
    nrm = np.cross(B - A, C - A)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    h = np.einsum("ntk,tk->nt", Q - A, nrm)
    F = Q - h[..., None] * nrm

    def left_of(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        return np.einsum("ntk,tk->nt", np.cross(Y - X, F - X), nrm) >= 0.0

    inside = left_of(A, B) & left_of(B, C) & left_of(C, A)
    best = np.where(inside, np.minimum(best, np.abs(h)), best)
    return float(best.min())


@pytest.mark.parametrize("shape", ["mesh-icosphere", "mesh-boxmesh"])
def test_convex_mesh_distance_is_the_mesh_distance(mesh_files: dict[str, Path],
                                                   shape: str) -> None:
    """For a convex mesh the hull is the mesh: coal's distance equals a brute-force
    segment-to-triangle distance minus the capsule radius."""
    spec = _specs(mesh_files)[shape]
    mesh = trimesh.load(spec.mesh_path, force="mesh")
    rng = np.random.default_rng(SEED + 100)
    for jaw, ob, f in _placed_pairs(spec, rng)[:10]:
        R, c = ob.transform.getRotation(), ob.transform.getTranslation()
        a, b = jaw.segment()
        # The segment in the mesh's frame.
        truth = _segment_mesh_distance(R.T @ (a - c), R.T @ (b - c), mesh) - jaw.spec.radius_m
        assert f(jaw.transform, ob.transform).distance_m == pytest.approx(truth, abs=1e-7)


def test_non_convex_mesh_is_avoided_as_its_hull(mesh_files: dict[str, Path]) -> None:
    """The torus's hole is inside its hull: a tool through the hole is in contact."""
    ob = ObstacleShape(replace(_specs(mesh_files)["mesh-torus"], rpy_rad=(0.0, 0.0, 0.0)))
    jaw = _jaw()
    jaw.place(pin.SE3(np.eye(3), np.array([0.0, 0.0, -jaw.spec.length_m / 2])))
    res = DistanceFunctor(jaw.geometry, ob.geometry)(jaw.transform, ob.transform)
    # The hull's flat top and bottom are at z = +-6 mm; the capsule (2.5 mm) through the
    # middle reaches 12 mm (the hole's rim) -> 9.5 mm deep at its nearest side.
    assert res.distance_m < -0.009


def test_inside_a_mesh_the_distance_is_negative(mesh_files: dict[str, Path]) -> None:
    """The reason for the hull: deep inside a mesh the signed distance stays negative
    (a triangle BVH returned +17 mm there), and the normal points out of the mesh."""
    ob = ObstacleShape(_specs(mesh_files)["mesh-icosphere"])
    jaw = _jaw()
    for depth in (0.001, 0.005, 0.011):
        x = 0.012 + jaw.spec.radius_m - depth  # the capsule's side is `depth` inside
        jaw.place(pin.SE3(np.eye(3), np.array([x, 0.0, -jaw.spec.length_m / 2])))
        res = DistanceFunctor(jaw.geometry, ob.geometry)(jaw.transform, ob.transform)
        assert res.distance_m == pytest.approx(-depth, abs=2e-4)
        assert res.normal[0] < -0.99  # from the tool towards the obstacle: -x


# ---------------------------------------------- the controller's rows (all shapes)


@pytest.mark.parametrize("shape", SHAPES)
def test_controller_rows_and_obstacle_motion(case4_scene: Scene, mesh_files: dict[str, Path],
                                             shape: str) -> None:
    """``HqpController.evaluate_pair_batch`` with a turned, moving and turning obstacle
    of every shape: each pair's Jacobian row matches finite differences over the 18
    joints, and ``d_dot_ext`` matches moving the obstacle along ``v`` while turning it
    by ``omega`` about its origin."""
    sc = case4_scene.scenario
    spec = _specs(mesh_files)[shape]
    tasks = replace(sc.tasks, manipulability=False)
    ctl = HqpController(case4_scene.arms, [np.asarray(a.trocar_m, float) for a in sc.arms],
                        [ObstacleShape(spec)], tasks, sc.collision, sc.dt_s, [spec.name])
    rng = np.random.default_rng(SEED + 200 + SHAPES.index(shape))
    q = [qi.copy() for qi in case4_scene.q0]
    ctl.update_kinematics(q)
    tip = ctl.states[0].T_world_tip.translation
    axis = ctl.states[0].shaft_axis
    side = _unit(rng)
    side -= axis * (side @ axis)
    centre = tip + (spec.bounding_radius_m + 0.006) * side / np.linalg.norm(side)
    R = _random_rotation(rng)
    v, w = rng.normal(size=3) * 0.02, rng.normal(size=3) * 0.5
    sample = ObstacleSample(centre, v, R, w)
    batch = ctl.evaluate_pair_batch([sample])
    obstacle_rows = [k for k, p in enumerate(ctl.pairs) if p.obstacle_index == 0]
    assert len(obstacle_rows) == 6
    assert batch.distance_m[obstacle_rows].min() > 1e-3

    def distances(qs: list[np.ndarray], ob: ObstacleSample) -> np.ndarray:
        ctl.update_kinematics(qs)
        return ctl.evaluate_pair_batch([ob]).distance_m[obstacle_rows]

    J_fd = np.zeros((len(obstacle_rows), ctl.n))
    for arm in range(len(q)):
        for j in range(9):
            qp = [qi.copy() for qi in q]
            qm = [qi.copy() for qi in q]
            qp[arm][j] += H
            qm[arm][j] -= H
            J_fd[:, 9 * arm + j] = (distances(qp, sample) - distances(qm, sample)) / (2 * H)
    assert np.allclose(batch.J[obstacle_rows], J_fd, atol=1e-5, rtol=1e-4), shape

    def moved(sign: float) -> ObstacleSample:
        return ObstacleSample(centre + sign * H * v, v, pin.exp3(sign * H * w) @ R, w)

    rate_fd = (distances(q, moved(1.0)) - distances(q, moved(-1.0))) / (2 * H)
    ext = batch.d_dot_ext[obstacle_rows]
    assert np.allclose(ext, rate_fd, atol=1e-6), (shape, ext, rate_fd)
    # The rotation term matters here (so the check above could fail without it).
    without = ctl.evaluate_pair_batch([ObstacleSample(centre, v, R)]).d_dot_ext[obstacle_rows]
    if shape != "sphere":
        assert np.abs(without - rate_fd).max() > 1e-4
    # rotation=None is the spec's orientation.
    R0 = rotation_from_rpy(spec.rpy_rad)
    d_none = distances(q, ObstacleSample(centre, v))
    assert np.allclose(d_none, distances(q, ObstacleSample(centre, v, R0)), atol=1e-12)


# ------------------------------------------------------------------ scenario keys

HEAD = """\
[scenario]
name = "shapes"
dt_s = 0.001
duration_s = 1

[arms.left]
base_position_m = [0, -0.4, 0]
trocar_m = [0.0, 0.0, 0.3]

[arms.left.target]
kind = "fixed"
position_m = [0.0, 0.0, 0.2]
"""

OBSTACLES = """
[obstacles.s]
centre_m = [0.05, 0.0, 0.2]
radius_m = 0.01

[obstacles.c]
shape = "capsule"
position_m = [0.0, 0.05, 0.2]
rpy_rad = [0.0, 1.5707963267948966, 0.0]
radius_m = 0.005
length_m = 0.03

[obstacles.b]
shape = "box"
position_m = [-0.05, 0.0, 0.2]
size_m = [0.02, 0.01, 0.03]
motion = "linear"
end_m = [-0.05, 0.02, 0.2]
speed_m_s = 0.01

[obstacles.m]
shape = "mesh"
file = "icosphere.stl"
scale = 2.0
position_m = [0.0, -0.05, 0.2]
"""


@pytest.fixture()
def shapes_file(tmp_path: Path) -> Path:
    _write_meshes(tmp_path)
    path = tmp_path / "shapes.toml"
    path.write_text(HEAD + OBSTACLES, encoding="utf-8")
    return path


def test_every_shape_loads(shapes_file: Path) -> None:
    s = load_scenario(shapes_file)
    by = {o.name: o for o in s.obstacles}
    assert by["s"].shape == "sphere" and by["s"].position_m == (0.05, 0.0, 0.2)
    assert by["s"].centre_m == by["s"].position_m and by["s"].rpy_rad == (0.0, 0.0, 0.0)
    assert by["c"].shape == "capsule" and (by["c"].radius_m, by["c"].length_m) == (0.005, 0.03)
    assert by["c"].rpy_rad[1] == pytest.approx(np.pi / 2)
    assert by["b"].shape == "box" and by["b"].size_m == (0.02, 0.01, 0.03)
    assert by["b"].motion == "linear" and by["b"].radius_m == 0.0
    m = by["m"]
    assert m.shape == "mesh" and m.file == "icosphere.stl" and m.scale == 2.0
    assert m.mesh_path == shapes_file.parent / "icosphere.stl"
    assert m.bounding_radius_m == pytest.approx(0.024, rel=1e-6)
    # The round trip keeps every shape (position_m is written, mesh_path found again).
    assert parse_scenario(scenario_to_dict(s), s.source) == s
    assert "centre_m" not in scenario_to_dict(s)["obstacles"]["s"]


def test_mesh_file_falls_back_to_the_assets_folder(tmp_path: Path) -> None:
    from app.resources import assets_dir

    asset = next(p for p in sorted(assets_dir().glob("*.stl")))
    path = tmp_path / "a.toml"
    path.write_text(HEAD + f'\n[obstacles.m]\nshape = "mesh"\nfile = "{asset.name}"\n'
                    "position_m = [0, 0, 0.25]\n", encoding="utf-8")
    assert load_scenario(path).obstacles[0].mesh_path == asset
    # A file of that name beside the scenario wins.
    trimesh.creation.box(extents=(0.01, 0.01, 0.01)).export(tmp_path / asset.name)
    assert load_scenario(path).obstacles[0].mesh_path == tmp_path / asset.name


def _bad_files(folder: Path) -> None:
    (folder / "notmesh.txt").write_text("hello\n")
    (folder / "garbage.stl").write_text("this is not an STL file\n")
    (folder / "empty.obj").write_text("# no vertices, no faces\n")
    trimesh.creation.icosphere(subdivisions=5, radius=0.01).export(folder / "huge.stl")
    nan = trimesh.creation.box(extents=(0.01, 0.01, 0.01))
    nan.vertices[0] = [np.nan, 0.0, 0.0]
    nan.export(folder / "nan.stl")
    trimesh.Trimesh([[0, 0, 0], [0.01, 0, 0], [0, 0.01, 0]], [[0, 1, 2]],
                    process=False).export(folder / "flat.stl")


HOSTILE = [  # (override, field, expected text in the message)
    ("obstacles.s.size_m=[0.01,0.01,0.01]", "obstacles.s.size_m",
     "unknown key for shape 'sphere', got [0.01, 0.01, 0.01]"),
    ("obstacles.s.length_m=0.01", "obstacles.s.length_m", "unknown key for shape 'sphere'"),
    ("obstacles.s.file='x.stl'", "obstacles.s.file", "unknown key for shape 'sphere'"),
    ("obstacles.b.radius_m=0.01", "obstacles.b.radius_m", "unknown key for shape 'box'"),
    ("obstacles.c.size_m=[0.01,0.01,0.01]", "obstacles.c.size_m",
     "unknown key for shape 'capsule'"),
    ("obstacles.m.radius_m=0.01", "obstacles.m.radius_m", "unknown key for shape 'mesh'"),
    ("obstacles.c.scale=2", "obstacles.c.scale", "unknown key for shape 'capsule'"),
    ("obstacles.s.shape='cone'", "obstacles.s.shape",
     "must be one of 'sphere', 'capsule', 'box', 'mesh', got 'cone'"),
    ("obstacles.s.position_m=[0,0,0.2]", "obstacles.s.centre_m",
     "give position_m or its synonym centre_m, not both, got [0.05, 0.0, 0.2]"),
    ("obstacles.s.radius_m=nan", "obstacles.s.radius_m", "must be finite, got nan"),
    ("obstacles.s.radius_m=-0.01", "obstacles.s.radius_m",
     "must be > 0 and <= 0.5 [m], got -0.01"),
    ("obstacles.c.radius_m=1e300", "obstacles.c.radius_m", "<= 0.5 [m], got 1e+300"),
    ("obstacles.c.length_m=0", "obstacles.c.length_m", "must be > 0 and <= 1.0 [m], got 0"),
    ("obstacles.c.length_m=-0.03", "obstacles.c.length_m", "got -0.03"),
    ("obstacles.c.length_m=inf", "obstacles.c.length_m", "must be finite, got inf"),
    ("obstacles.b.size_m=[-0.01,0.01,0.01]", "obstacles.b.size_m",
     "must have every edge > 0 and <= 1 [m], got [-0.01, 0.01, 0.01]"),
    ("obstacles.b.size_m=[0.01,0,0.01]", "obstacles.b.size_m", "every edge > 0"),
    ("obstacles.b.size_m=[1e300,0.01,0.01]", "obstacles.b.size_m", "got [1e+300, 0.01, 0.01]"),
    ("obstacles.b.size_m=[nan,0.01,0.01]", "obstacles.b.size_m[0]", "must be finite, got nan"),
    ("obstacles.b.size_m=[0.01,0.01]", "obstacles.b.size_m", "must have 3 numbers, not 2"),
    ("obstacles.b.size_m=0.01", "obstacles.b.size_m", "must be an array of numbers"),
    ("obstacles.b.rpy_rad=[0,0,100]", "obstacles.b.rpy_rad",
     "must have every component within [-6.28319, 6.28319] [rad]"),
    ("obstacles.b.rpy_rad=[0,nan,0]", "obstacles.b.rpy_rad[1]", "must be finite"),
    ("obstacles.b.position_m=[1e300,0,0]", "obstacles.b.position_m", "within [-3, 3] [m]"),
    ("obstacles.m.scale=0", "obstacles.m.scale", "must be > 0 and <= 1000.0, got 0"),
    ("obstacles.m.scale=-1", "obstacles.m.scale", "got -1"),
    ("obstacles.m.scale=1e300", "obstacles.m.scale", "<= 1000.0, got 1e+300"),
    ("obstacles.m.scale=nan", "obstacles.m.scale", "must be finite"),
    ("obstacles.m.scale=100", "obstacles.m.scale",
     "reaches 1.2 m from its origin; every vertex must lie within [-1, 1] [m] per coordinate, "
     "got 100"),
    ("obstacles.m.file=3", "obstacles.m.file", "must be a string, got 3"),
    ("obstacles.m.file='missing.stl'", "obstacles.m.file",
     "no such file (relative paths are looked up in"),
    ("obstacles.m.file='notmesh.txt'", "obstacles.m.file", "cannot be read as a mesh by trimesh"),
    ("obstacles.m.file='garbage.stl'", "obstacles.m.file", "is an empty mesh (no triangles)"),
    ("obstacles.m.file='empty.obj'", "obstacles.m.file", "got 'empty.obj'"),
    ("obstacles.m.file='huge.stl'", "obstacles.m.file",
     "must have at most 20000 triangles, has 20480, got 'huge.stl'"),
    ("obstacles.m.file='nan.stl'", "obstacles.m.file", "has non-finite vertex coordinates"),
    ("obstacles.m.file='flat.stl'", "obstacles.m.file", "must enclose a volume"),
    ("obstacles.m.file='.'", "obstacles.m.file", "no such file"),
]


@pytest.mark.parametrize(("override", "field", "expected"), HOSTILE)
def test_hostile_obstacle_values(shapes_file: Path, override: str, field: str,
                                 expected: str) -> None:
    _bad_files(shapes_file.parent)
    with pytest.raises(ScenarioError) as info:
        load_scenario(shapes_file, [override])
    message = str(info.value)
    assert "\n" not in message and "\r" not in message
    assert message.startswith(f"{shapes_file}: {field}: "), message
    assert expected in message, message


def test_missing_shape_keys(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    for table, field in (('shape = "capsule"\nradius_m = 0.01\n', "obstacles.o.length_m"),
                         ('shape = "box"\n', "obstacles.o.size_m"),
                         ('shape = "mesh"\n', "obstacles.o.file"),
                         ("radius_m = 0.01\n", "obstacles.o.position_m")):
        position = "" if table == "radius_m = 0.01\n" else "position_m = [0, 0, 0.25]\n"
        path.write_text(HEAD + "\n[obstacles.o]\n" + position + table, encoding="utf-8")
        with pytest.raises(ScenarioError) as info:
            load_scenario(path)
        assert str(info.value).startswith(f"{path}: {field}: required key is missing")


@pytest.mark.parametrize(("override", "field"), [
    ("obstacles.m.file='missing.stl'", "obstacles.m.file"),
    ("obstacles.s.position_m=[0,0,0.2]", "obstacles.s.centre_m"),
    ("obstacles.b.size_m=[-0.01,0.01,0.01]", "obstacles.b.size_m"),
])
def test_cli_exit_2_one_line(shapes_file: Path, override: str, field: str) -> None:
    """``python -m app run FILE --out DIR`` on a bad obstacle: exit 2, one stderr line
    naming the file and the field, nothing written."""
    out = shapes_file.parent / "out"
    res = subprocess.run([sys.executable, "-m", "app", "run", str(shapes_file), "--out",
                          str(out), "--quiet", "--set", override], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    lines = [line for line in lines if "compiling the numba kernels" not in line]
    assert len(lines) == 1 and lines[0].startswith(f"error: {shapes_file}: {field}: "), res.stderr
    assert not (out / "metrics.json").exists()


def test_read_mesh_is_cached_and_read_only(mesh_files: dict[str, Path]) -> None:
    a = read_mesh(mesh_files["torus"], 1.0)
    assert read_mesh(mesh_files["torus"], 1.0) is a
    assert not a.hull_vertices_m.flags.writeable
    assert len(a.faces) == 1920 and len(a.hull_vertices_m) < len(a.vertices_m)


# ------------------------------------------------------------ the demo and the live loop


def test_shapes_demo_runs_clean(tmp_path: Path) -> None:
    """``python -m app run scenarios/shapes_demo.toml``: no failed solve, RCM within
    10 um, no step below the safety distance, and the obstacles come near (beta > 0)."""
    import json

    out = tmp_path / "out"
    res = subprocess.run([sys.executable, "-m", "app", "run", "scenarios/shapes_demo.toml",
                          "--out", str(out), "--quiet", "--no-plots"], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["failed_solves"] == 0 and m["collisions"] == 0
    assert max(m[a]["rcm_error_m"]["max"] for a in m["arm_names"]) <= 10e-6
    assert max(m[a]["beta_max"] for a in m["arm_names"]) > 0.1


def test_slot_carries_an_obstacle_orientation() -> None:
    from app.runtime.inputs import InputSlot

    slot = InputSlot()
    q = np.array([0.0, 1.0, 0.0, 0.0])
    slot.set_obstacle(1, np.zeros(3), q)
    slot.set_obstacle(1, np.ones(3))  # a move without an orientation keeps it
    _, state = slot.take()
    assert np.array_equal(state.obstacles[1], np.ones(3))
    assert np.array_equal(state.obstacle_wxyz[1], q)
    other = InputSlot()
    other.replace(state)
    assert np.array_equal(other.take()[1].obstacle_wxyz[1], q)
    slot.command("reset", clear_inputs=True)
    assert slot.take()[1].obstacle_wxyz == {}


def test_live_loop_turns_a_dragged_box_at_bounded_rate() -> None:
    """A gizmo orientation for the box reaches the controller: the box turns towards it
    at most OBSTACLE_FOLLOW_RATE_RAD_S, the snapshot carries its orientation and the
    controller places the box with it."""
    from app.runtime.control_loop import OBSTACLE_FOLLOW_RATE_RAD_S, ControlLoop, load_scene
    from app.runtime.inputs import InputSlot

    loop = ControlLoop(load_scene(ROOT / "scenarios" / "shapes_demo.toml", ()), InputSlot())
    names = [o.name for o in loop.snapshot.scene.scenario.obstacles]
    k = names.index("plate")
    R0 = loop.snapshot.obstacle_rotations[k]
    assert np.allclose(R0, rotation_from_rpy((0.0, 0.0, 0.3)))
    goal = pin.exp3(np.array([0.0, 0.0, 0.3])) @ pin.exp3(np.array([0.5, 0.0, 0.0]))
    quat = pin.Quaternion(goal)
    centre = loop.snapshot.obstacle_centres_m[k].copy()
    loop.slot.set_obstacle(k, centre, np.array([quat.w, quat.x, quat.y, quat.z]))
    prev = R0
    dt = loop.snapshot.scene.scenario.dt_s
    for _ in range(300):
        snap = loop.run_cycles(1)
        R = snap.obstacle_rotations[k]
        assert np.linalg.norm(pin.log3(prev.T @ R)) <= OBSTACLE_FOLLOW_RATE_RAD_S * dt + 1e-9
        prev = R
        assert snap.ok
    assert np.allclose(prev, goal, atol=1e-9)
    ctl_R = loop._controller.obstacles[k].transform.getRotation()
    assert np.allclose(ctl_R, goal, atol=1e-9)


def test_live_loop_sphere_ignores_an_orientation() -> None:
    from app.runtime.control_loop import ControlLoop, load_scene
    from app.runtime.inputs import InputSlot
    from tests.support import scenario_path

    loop = ControlLoop(load_scene(scenario_path("teleop"), ()), InputSlot())
    centre = loop.snapshot.obstacle_centres_m[0].copy()
    loop.slot.set_obstacle(0, centre, np.array([0.0, 1.0, 0.0, 0.0]))
    snap = loop.run_cycles(20)
    assert np.allclose(snap.obstacle_rotations[0], np.eye(3))


def test_scene_view_draws_every_shape() -> None:
    """The live scene builds the demo: a gizmo per obstacle (rotations only for the
    non-spheres), each shape under /obstacle_spheres/<name>, the blob's hull beside it."""
    import viser

    from app.runtime.control_loop import ControlLoop, load_scene
    from app.runtime.inputs import InputSlot
    from app.web.scene import SceneView

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        loop = ControlLoop(load_scene(ROOT / "scenarios" / "shapes_demo.toml", ()), InputSlot())
        view = SceneView(server, loop.slot)
        view.build(loop.snapshot)
        names = {h.name for h in view._handles}
        for part in ("plate/shape", "rod/shape", "blob/shape", "blob/hull"):
            assert f"/obstacle_spheres/{part}" in names
        assert "/obstacle_spheres/plate/hull" not in names  # a box is its own hull
        gizmos = {g.name: g for g in view._gizmos}
        assert set(gizmos) == {"/obstacles/plate", "/obstacles/rod", "/obstacles/blob"}
        xyzw = pin.Quaternion(rotation_from_rpy((0.0, 0.0, 0.3))).coeffs()
        assert np.allclose(gizmos["/obstacles/plate"].wxyz, xyzw[[3, 0, 1, 2]])
        assert all(not g._impl.props.disable_rotations for g in gizmos.values())
    finally:
        server.stop()


def test_placed_obstacles_give_the_pairs_their_poses_and_motion(
        case4_scene: Scene, mesh_files: dict[str, Path]) -> None:
    """However samples alternate between turned, unturned, spinning and still, the
    pairs' orientation and motion rows are the shapes' coal poses and the samples'
    velocities (the configuration reads an unturned shape's own rotation once)."""
    sc = case4_scene.scenario
    specs = [replace(s, rpy_rad=(0.3 * k, -0.2, 0.1 * k), name=f"o{k}")
             for k, s in enumerate(_specs(mesh_files).values())]
    shapes = [ObstacleShape(s) for s in specs]
    ctl = HqpController(case4_scene.arms, [np.asarray(a.trocar_m, float) for a in sc.arms],
                        shapes, sc.tasks, sc.collision, sc.dt_s, [s.name for s in specs])
    cfg = ctl.config
    motion, rotations, _ = cfg.pair_arrays()
    rng = np.random.default_rng(SEED + 300)
    for _ in range(40):
        samples = []
        for _shape in shapes:
            turned = rng.random() < 0.4
            spin = rng.random() < 0.4
            samples.append(ObstacleSample(rng.normal(size=3), rng.normal(size=3),
                                          _random_rotation(rng) if turned else None,
                                          rng.normal(size=3) if spin else None))
        cfg.place_obstacles(samples)
        for k, (shape, ob) in enumerate(zip(shapes, samples, strict=True)):
            R_want = shape.rotation0 if ob.rotation is None else ob.rotation
            np.testing.assert_array_equal(shape.transform.getRotation(), R_want)
            np.testing.assert_array_equal(rotations[k], R_want)
            np.testing.assert_array_equal(shape.transform.getTranslation(), ob.centre_m)
            np.testing.assert_array_equal(motion[k, 0:3], ob.velocity_m_s)
            w = ob.angular_velocity_rad_s
            np.testing.assert_array_equal(motion[k, 3:6], np.zeros(3) if w is None else w)
            np.testing.assert_array_equal(motion[k, 6:9], ob.centre_m)
    with pytest.raises(ValueError, match="obstacles: 1 samples, expected"):
        cfg.place_obstacles(samples[:1])
