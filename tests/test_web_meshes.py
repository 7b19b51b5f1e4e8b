"""Meshes of the live scene: finite, in the right frames, loadable from the installed Panda."""

from __future__ import annotations

import numpy as np
import pytest

from app.model.collision import tool_capsules
from app.model.robot import ToolGeometry
from app.web import meshes

G = ToolGeometry()


def test_panda_links_load_as_glb() -> None:
    for link in range(8):
        glb = meshes.panda_link_glb(link)
        assert glb[:4] == b"glTF" and len(glb) > 10_000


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
