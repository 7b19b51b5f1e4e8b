"""Meshes of the live scene: finite, in the right frames, loadable for every arm model."""

from __future__ import annotations

import io

import numpy as np
import pinocchio as pin
import pytest
import trimesh

from app.model.collision import tool_capsules
from app.model.robot import ROBOTS, ToolGeometry, build_arm_model, robot_urdf, robots_dir
from app.scenario.trajectory import rotation_from_rpy
from app.web import meshes

G = ToolGeometry()


def _glb_vertices(glb: bytes) -> np.ndarray:
    """Every vertex of a GLB, in its root frame [m]."""
    scene = trimesh.load(io.BytesIO(glb), file_type="glb", force="scene")
    parts = [m for m in scene.dump(concatenate=False) if isinstance(m, trimesh.Trimesh)]
    assert parts
    return np.vstack([np.asarray(m.vertices) for m in parts])


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_arm_links_load_and_sit_where_pinocchio_puts_them(robot: str) -> None:
    """Every visual link of the URDF is a non-empty, finite GLB attached to a frame of the
    arm model; placed at that frame for a random posture (off-origin base), its bounding
    box is the one of pinocchio's own visual geometry (loaded by coal, not trimesh)."""
    T_base = pin.SE3(rotation_from_rpy((0.1, -0.2, 0.7)), np.array([0.3, -0.4, 0.05]))
    arm = build_arm_model("a", T_base, robot)
    links = meshes.arm_link_meshes(arm)
    names = [arm.model.frames[f].name for f in arm.link_frames]
    assert [link.frame for link in links] == names and len(names) == arm.n_arm + 1
    assert meshes.arm_link_meshes(arm) is links  # cached per robot kind
    rng = np.random.default_rng(3)
    q = rng.uniform(arm.q_lower, arm.q_upper)
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, q)
    # Reference: the URDF alone (base at the origin), pinocchio's VISUAL geometry.
    urdf = str(robot_urdf(arm.robot))
    ref_model = pin.buildModelFromUrdf(urdf)
    visual = pin.buildGeomFromUrdf(ref_model, urdf, pin.VISUAL,
                                   package_dirs=[str(robots_dir().parent.parent)])
    ref_data, ref_geom = ref_model.createData(), visual.createData()
    q_ref = pin.neutral(ref_model)
    q_ref[:arm.n_arm] = q[:arm.n_arm]
    pin.forwardKinematics(ref_model, ref_data, q_ref)
    pin.updateGeometryPlacements(ref_model, ref_data, visual, ref_geom)
    for link in links:
        assert link.glb[:4] == b"glTF" and link.vertices > 500
        v = _glb_vertices(link.glb)
        assert np.all(np.isfinite(v)) and len(v) == link.vertices
        assert 0.02 < float(np.max(np.ptp(v, axis=0))) < 1.0  # metres, not millimetres
        assert arm.model.existFrame(link.frame)
        M = data.oMf[arm.model.getFrameId(link.frame)]
        world = v @ M.rotation.T + M.translation
        ref = []
        for k, g in enumerate(visual.geometryObjects):
            if ref_model.frames[g.parentFrame].name == link.frame:
                oMg = T_base * ref_geom.oMg[k]
                ref.append(np.asarray(g.geometry.vertices()) @ oMg.rotation.T + oMg.translation)
        assert ref, link.frame
        ref_v = np.vstack(ref)
        np.testing.assert_allclose(world.min(axis=0), ref_v.min(axis=0), atol=1e-5)
        np.testing.assert_allclose(world.max(axis=0), ref_v.max(axis=0), atol=1e-5)


def test_housing_takes_the_arm_colour() -> None:
    assert meshes.housing_mesh().rgb == meshes.HOUSING_RGB
    assert meshes.housing_mesh((0, 114, 178)).rgb == (0, 114, 178)


def test_tool_parts_follow_the_kinematics() -> None:
    shaft = meshes.shaft_mesh(G)
    assert shaft.vertices[:, 2].max() == pytest.approx(G.shaft_length_m, abs=1e-6)
    wrist = meshes.wrist_mesh(G)
    assert wrist.vertices[:, 2].max() == pytest.approx(G.wrist_length_m, abs=1e-6)
    jaw_a, jaw_b = meshes.jaw_mesh(G, +1), meshes.jaw_mesh(G, -1)
    assert jaw_a.vertices[:, 2].max() == pytest.approx(G.jaw_length_m, abs=1e-6)
    # The two jaws sit on either side of the jaw plane x = 0 (they part when grasping).
    assert jaw_b.vertices[:, 0].max() <= 1e-9 and jaw_a.vertices[:, 0].min() < 0.0 < \
        jaw_a.vertices[:, 0].max()
    for part in (shaft, wrist, jaw_a, jaw_b, meshes.housing_mesh()):
        assert np.all(np.isfinite(part.vertices)) and part.faces.max() < len(part.vertices)


def test_capsules_match_collision_model() -> None:
    for spec in tool_capsules(G):
        mesh = meshes.capsule_mesh(spec)
        z = mesh.vertices[:, 2]
        assert z.min() == pytest.approx(spec.z0_m - spec.radius_m, abs=1e-6)
        assert z.max() == pytest.approx(spec.z1_m + spec.radius_m, abs=1e-6)


def test_wall_passes_through_symmetric_trocars() -> None:
    trocars = [np.array([-0.05, 0.0, 0.0]), np.array([0.05, 0.0, 0.0])]
    wall = meshes.abdominal_wall_mesh(trocars)
    v = wall.vertices
    assert np.all(np.isfinite(v))
    # Height of the dome at the trocars, from the nearest vertices.
    for t in trocars:
        nearest = v[np.argsort(np.linalg.norm(v[:, :2] - t[:2], axis=1))[:3]]
        assert np.abs(nearest[:, 2] - t[2]).max() < 2e-3


def test_trocar_cannula_points_out_of_the_body() -> None:
    axis = np.array([0.3, 0.0, -1.0])
    mesh = meshes.trocar_mesh(axis)
    along = mesh.vertices @ (-axis / np.linalg.norm(axis))
    assert along.max() == pytest.approx(0.04, abs=1e-3) and along.min() > -0.01
