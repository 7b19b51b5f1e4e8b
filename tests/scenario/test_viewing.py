"""Framing, projection, the endoscope's pose and motion scaling (pure numerics)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from app.runtime.control_loop import load_scene
from app.runtime.teleop import scaled_target
from app.scenario.viewing import camera_view_of, endoscope_camera, frame_points, project
from tests.support import scenario_path


def test_framed_points_use_their_fill_and_the_closest_camera() -> None:
    rng = np.random.default_rng(3)
    pts = rng.uniform(-0.05, 0.05, (40, 3))
    view = frame_points(pts, np.array([0.3, -1.0, 0.6]), fill=0.5, aspect=1.6)
    ndc = np.abs(project(pts, view, 1600, 1000) / np.array([800.0, 500.0]) - 1.0)
    assert ndc.max() == pytest.approx(0.5, abs=1e-9)  # one point on the limit: closest
    assert np.allclose(view.look_at_m, 0.5 * (pts.min(0) + pts.max(0)))


def test_endoscope_looks_at_the_targets_image_upright() -> None:
    scene = load_scene(scenario_path("teleop"), ())
    T, fov = endoscope_camera(scene)
    assert np.linalg.det(T.rotation) == pytest.approx(1.0)
    targets = np.array([t.sample(0.0).T_world_target.translation for t in scene.trajectories])
    local = (targets - T.translation) @ T.rotation  # camera coordinates
    assert np.all(local[:, 2] > 0.0)  # in front of the lens
    centroid = local.mean(axis=0)
    assert np.allclose(centroid[:2] / centroid[2], 0.0, atol=1e-9)  # on the optical axis
    # The right arm's target (x > 0) is on the right of the image (+x), world up is up.
    assert local[1, 0] > local[0, 0]
    assert float(T.rotation[:, 1] @ np.array([0.0, 0.0, 1.0])) < 0.0
    assert 0.5 < fov < 2.0


def test_an_arm_camera_frame_wins_over_the_virtual_port() -> None:
    """The anatomy scene's endoscope holder: the view is its 30 deg scope's camera
    (tip frame turned by the viewing angle) with the camera target's field of view."""
    scene = load_scene(scenario_path("anatomy"), ())
    i = [a.name for a in scene.arms].index("scope")
    arm = scene.arms[i]
    assert arm.camera_frame == arm.tip_frame and arm.T_tip_camera is not None
    T, fov = endoscope_camera(scene)
    data = arm.model.createData()
    pin.framesForwardKinematics(arm.model, data, scene.q0[i])
    expected = data.oMf[arm.tip_frame] * arm.T_tip_camera
    assert np.allclose(T.homogeneous, expected.homogeneous)
    # 30 deg between the optical axis and the shaft.
    angle = np.arccos(T.rotation[:, 2] @ data.oMf[arm.tip_frame].rotation[:, 2])
    assert angle == pytest.approx(np.radians(30.0), abs=1e-6)
    assert fov == pytest.approx(scene.controller.cameras[0].fov_rad)


def test_motion_scaling_divides_translation_and_rotation() -> None:
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    target = (np.array([0.1, 0.0, 0.0]), identity)
    before = (np.zeros(3), identity)
    turn = pin.Quaternion(pin.exp3(np.array([0.0, 0.0, 0.5])))
    after = (np.array([0.05, 0.0, 0.0]), np.array([turn.w, turn.x, turn.y, turn.z]))
    p, q = scaled_target(target, before, after, 5.0)
    assert np.allclose(p, [0.11, 0.0, 0.0])
    R = pin.Quaternion(*q).toRotationMatrix()
    assert np.allclose(pin.log3(R), [0.0, 0.0, 0.1])
    # 1:1 with the target at the hand: exactly the hand's pose.
    p1, q1 = scaled_target(before, before, after, 1.0)
    assert np.array_equal(p1, after[0]) and np.array_equal(q1, after[1])


def test_the_scope_camera_sees_both_instrument_tips() -> None:
    """The anatomy scene's endoscope view (the scope arm's camera and field of view),
    as the browser camera it sets, has both instrument tips inside a 1280 x 800 image."""
    scene = load_scene(scenario_path("anatomy"), ())
    ctl = scene.controller
    ctl.update_kinematics(scene.q0)
    T, fov = endoscope_camera(scene)
    view = camera_view_of(T, fov)
    tips = np.array([st.T_world_tip.translation for st, a in zip(ctl.states, scene.arms,
                                                                  strict=True)
                     if a.tool.name == "instrument"])
    px = project(tips, view, 1280, 800)
    assert len(px) == 2 and np.all(np.isfinite(px))
    assert np.all(px >= [0.0, 0.0]) and np.all(px <= [1280.0, 800.0])


@pytest.mark.parametrize("band", [0.3, 0.45, 0.7, 1.0])
def test_site_framed_into_the_top_band_of_a_portrait_canvas(band: float) -> None:
    """Every tip and target lies inside the top ``band`` of a 390 x 844 canvas, at most
    the band's height apart from its middle, and inside the canvas' width; band 1 is
    the plain framing."""
    from app.scenario.viewing import frame_site, frame_site_above

    scene = load_scene(scenario_path("teleop"), ())
    tips = [t.sample(0.0).T_world_target.translation for t in scene.trajectories]
    w, h = 390.0, 844.0
    view = frame_site_above(scene, tips, aspect=w / h, band=band)
    px = project(np.array(tips), view, w, h)
    assert np.all(np.isfinite(px))
    assert np.all(px[:, 1] >= 0.0) and np.all(px[:, 1] <= band * h), px
    assert np.all(px[:, 0] >= 0.0) and np.all(px[:, 0] <= w), px
    if band == 1.0:
        plain = frame_site(scene, tips, aspect=w / h)
        np.testing.assert_allclose(view.position_m, plain.position_m, atol=1e-12)
    with pytest.raises(ValueError, match="band"):
        frame_site_above(scene, tips, aspect=w / h, band=0.0)
