"""Where to look: camera framing of the surgical site and the endoscope's pose.

Pure numerics (numpy, pinocchio), no UI: the live app (:mod:`app.web`) puts the
results into the browser's camera, the tests check them.

Conventions: a :class:`CameraView` is what a browser camera takes (position,
look-at point, up direction, *vertical* field of view).  A camera placement
``T_world_camera`` (:func:`endoscope_camera`) follows the optical convention of
viser's frustums: +z along the optical axis, +x to the right of the image, +y
down.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from app.scenario.scene import Scene
from app.scenario.spec import CircleTarget, ObstacleSpec

DEFAULT_FOV_RAD = math.radians(50.0)
"""Vertical field of view of the framed browser camera [rad]."""
DEFAULT_ASPECT = 1280.0 / 800.0
"""Canvas width / height the initial view is framed for (the canvas a client reports
replaces it when known)."""
FILL = 0.5
"""Share of the half-canvas (from the centre to an edge) the framed points may use."""
OUTER_FILL = 0.92
"""... and the share the rest of the site (trocars, obstacles, paths) may use."""
MIN_DISTANCE_M = 0.08
"""The framed camera stays at least this far from the look-at point [m]."""
UP = np.array([0.0, 0.0, 1.0])
VIEW_DIRECTIONS: dict[str, np.ndarray] = {
    "default": np.array([0.25, -0.6, 1.0]),
    "front": np.array([0.0, -1.0, 0.12]),
    "top": np.array([0.0, -0.02, 1.0]),
}
"""Direction from the look-at point towards the camera of each preset (not unit)."""
PATH_SAMPLES = 24
"""Samples of a moving target's path included in the framed points."""
ENDOSCOPE_FOV_RAD = math.radians(70.0)
"""Vertical field of view of the virtual laparoscope [rad] (a common 0-degree scope)."""
ENDOSCOPE_PORT_OFFSET_M = np.array([0.0, -0.035, 0.0])
"""The virtual port, from the midpoint of the trocars [m]: on the abdominal wall,
towards the front, between the working ports."""
ENDOSCOPE_INSERTION_M = 0.02
"""How far the virtual scope's lens is inside the port, along its axis [m]."""


class CameraView(NamedTuple):
    """A browser camera: position and look-at point [m], up direction, vertical FOV [rad]."""

    position_m: np.ndarray
    look_at_m: np.ndarray
    up: np.ndarray
    fov_rad: float


def obstacle_extent_m(spec: ObstacleSpec) -> float:
    """Radius of a sphere about the obstacle's origin that holds it [m] (meshes: 3 cm,
    their size is not known here)."""
    if spec.shape == "sphere":
        return float(spec.radius_m)
    if spec.shape == "capsule":
        return float(spec.radius_m + 0.5 * spec.length_m)
    if spec.shape == "box" and spec.size_m is not None:
        return 0.5 * float(np.linalg.norm(spec.size_m))
    return 0.03


def site_points(scene: Scene, tips_m: Sequence[np.ndarray] = ()) -> np.ndarray:
    """Points of the surgical site (N, 3) [m]: trocars, tool tips, targets (a moving
    target's whole path) and every obstacle's bounding box corners."""
    pts: list[np.ndarray] = [np.asarray(a.trocar_m, float) for a in scene.scenario.arms]
    pts += [np.asarray(t, float) for t in tips_m]
    for traj in scene.trajectories:
        if isinstance(traj.spec, CircleTarget):
            ts = np.linspace(0.0, traj.spec.period_s, PATH_SAMPLES, endpoint=False)
        else:
            ts = np.zeros(1)
        pts += [traj.sample(float(t)).T_world_target.translation.copy() for t in ts]
    for spec, motion in zip(scene.scenario.obstacles, scene.obstacles, strict=True):
        r = obstacle_extent_m(spec)
        centre = np.asarray(motion.sample(0.0)[0], float)
        for corner in np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).T.reshape(-1, 3):
            pts.append(centre + r * corner)
    return np.array(pts, float).reshape(-1, 3)


def _basis(direction: np.ndarray, up: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit forward (camera to scene), right and image-up vectors for a view direction
    (look-at point to camera)."""
    d = np.asarray(direction, float)
    forward = -d / np.linalg.norm(d)
    right = np.cross(forward, np.asarray(up, float))
    if np.linalg.norm(right) < 1e-9:  # looking along up: any right will do
        right = np.cross(forward, np.array([0.0, 1.0, 0.0]))
    right /= np.linalg.norm(right)
    return forward, right, np.cross(right, forward)


def frame_points(points_m: np.ndarray, direction: np.ndarray = VIEW_DIRECTIONS["default"],
                 up: np.ndarray = UP, fov_rad: float = DEFAULT_FOV_RAD,
                 aspect: float = DEFAULT_ASPECT, fill: float | np.ndarray = FILL,
                 min_distance_m: float = MIN_DISTANCE_M) -> CameraView:
    """The closest camera along ``direction`` that shows every point within its ``fill``
    of the half-canvas, looking at the centre of the bounding box of the points with
    the smallest fill (all of them when ``fill`` is one number).

    Args:
        points_m: (N, 3) world points [m].
        direction: from the look-at point towards the camera (any length).
        up: the world's up direction (image up is its part normal to the view).
        fov_rad: vertical field of view [rad].
        aspect: canvas width / height.
        fill: largest |normalised device coordinate| a point may reach, in (0, 1]: one
            number, or one per point.
        min_distance_m: the camera stays at least this far from the look-at point [m].
    """
    p = np.asarray(points_m, float).reshape(-1, 3)
    fills = np.broadcast_to(np.asarray(fill, float), (len(p),))
    core = p[fills <= fills.min() + 1e-12]
    centre = 0.5 * (core.min(axis=0) + core.max(axis=0))
    forward, right, image_up = _basis(direction, up)
    rel = p - centre
    x, y, z = rel @ right, rel @ image_up, rel @ forward
    tan_v = math.tan(0.5 * fov_rad)
    tan_h = tan_v * aspect
    # A point at depth D + z projects to x / ((D + z) tan_h): solve |.| <= fill for D.
    need = np.maximum(np.abs(x) / (fills * tan_h), np.abs(y) / (fills * tan_v)) - z
    distance = max(float(need.max()), min_distance_m)
    return CameraView(centre - distance * forward, centre, _basis(direction, up)[2]
                      if abs(float(np.dot(forward, up))) > 0.999 else np.asarray(up, float),
                      float(fov_rad))


def project(points_m: np.ndarray, view: CameraView, width_px: float, height_px: float
            ) -> np.ndarray:
    """Pixel coordinates (N, 2) of world points in a ``width_px`` x ``height_px`` canvas
    (origin top left, y down); NaN behind the camera."""
    p = np.asarray(points_m, float).reshape(-1, 3)
    forward, right, image_up = _basis(view.position_m - view.look_at_m, view.up)
    rel = p - view.position_m
    depth = rel @ forward
    tan_v = math.tan(0.5 * view.fov_rad)
    tan_h = tan_v * width_px / height_px
    with np.errstate(divide="ignore", invalid="ignore"):
        nx = (rel @ right) / (depth * tan_h)
        ny = (rel @ image_up) / (depth * tan_v)
    out = np.stack([(nx + 1.0) * 0.5 * width_px, (1.0 - ny) * 0.5 * height_px], axis=1)
    out[depth <= 0.0] = np.nan
    return out


def tool_direction(trocar_m: np.ndarray, tip_m: np.ndarray) -> np.ndarray:
    """View direction "along a tool": from its tip back out through its trocar, lifted a
    little so the arm's own links do not fill the view."""
    d = np.asarray(trocar_m, float) - np.asarray(tip_m, float)
    d /= max(float(np.linalg.norm(d)), 1e-9)
    return d + np.array([0.0, 0.0, 0.35])


def _look_at_rotation(forward: np.ndarray, up: np.ndarray) -> np.ndarray:
    """World-from-camera rotation with +z along ``forward`` and +y image-down."""
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, np.asarray(up, float))  # image right; then y = z x x points down
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def _arm_camera_pose(arm: object, q: np.ndarray) -> pin.SE3 | None:
    """World pose of an arm model's camera frame (``camera_frame``: a frame index or
    name of its pinocchio model), or ``None`` when the model has none."""
    frame = getattr(arm, "camera_frame", None)
    if frame is None:
        return None
    model = arm.model  # type: ignore[attr-defined]
    fid = model.getFrameId(frame) if isinstance(frame, str) else int(frame)
    data = model.createData()
    pin.framesForwardKinematics(model, data, np.asarray(q, float))
    offset = getattr(arm, "T_tip_camera", None)  # a scope's viewing angle
    return pin.SE3(data.oMf[fid]) * offset if offset is not None else pin.SE3(data.oMf[fid])


def endoscope_camera(scene: Scene, snapshot: object | None = None) -> tuple[pin.SE3, float]:
    """The laparoscope's camera: ``(T_world_camera, vertical fov [rad])``.

    If an arm model exposes a camera frame (``getattr(arm, "camera_frame", None)``: a
    frame index or name; its +z the optical axis, +y image-down), that frame's pose at
    the snapshot's joint positions (``snapshot.arms[i].q``; the scene's initial ones
    without a snapshot) and the arm's ``camera_fov_rad`` (default
    :data:`ENDOSCOPE_FOV_RAD`).  Otherwise a virtual scope through its own port on the
    abdominal wall (:data:`ENDOSCOPE_PORT_OFFSET_M` from the trocars' midpoint),
    :data:`ENDOSCOPE_INSERTION_M` inside it, looking at the targets' centroid.
    """
    arms = getattr(snapshot, "arms", None)
    for i, arm in enumerate(scene.arms):
        q = arms[i].q if arms is not None and i < len(arms) else scene.q0[i]
        T = _arm_camera_pose(arm, q)
        if T is not None:
            fov = next((c.fov_rad for c in getattr(scene.controller, "cameras", [])
                        if c.arm == i), getattr(arm, "camera_fov_rad", ENDOSCOPE_FOV_RAD))
            return T, float(fov)
    trocars = np.array([a.trocar_m for a in scene.scenario.arms], float)
    port = trocars.mean(axis=0) + ENDOSCOPE_PORT_OFFSET_M
    if arms is not None:
        targets = np.array([a.T_world_target.translation for a in arms], float)
    else:
        targets = np.array([t.sample(0.0).T_world_target.translation for t in scene.trajectories])
    goal = targets.mean(axis=0)
    forward = goal - port
    forward /= max(float(np.linalg.norm(forward)), 1e-9)
    R = _look_at_rotation(forward, UP)
    return pin.SE3(R, port + ENDOSCOPE_INSERTION_M * forward), ENDOSCOPE_FOV_RAD


def camera_view_of(T_world_camera: pin.SE3, fov_rad: float, look_distance_m: float = 0.06
                   ) -> CameraView:
    """The browser camera that looks through ``T_world_camera`` (optical +z, image +y
    down), with its orbit centre ``look_distance_m`` ahead [m]."""
    R, p = T_world_camera.rotation, T_world_camera.translation
    return CameraView(p.copy(), p + look_distance_m * R[:, 2], -R[:, 1].copy(), float(fov_rad))


def frame_site(scene: Scene, tips_m: Sequence[np.ndarray], direction: np.ndarray | None = None,
               aspect: float = DEFAULT_ASPECT, fov_rad: float = DEFAULT_FOV_RAD) -> CameraView:
    """The view of the surgical site along ``direction`` (default: the "default" preset):
    tool tips and targets within :data:`FILL` of the half-canvas, centred; trocars and
    obstacles within :data:`OUTER_FILL`."""
    core = np.array([np.asarray(t, float) for t in tips_m]
                    + [t.sample(0.0).T_world_target.translation for t in scene.trajectories])
    rest = site_points(scene)
    fills = np.concatenate([np.full(len(core), FILL), np.full(len(rest), OUTER_FILL)])
    return frame_points(np.vstack([core, rest]),
                        VIEW_DIRECTIONS["default"] if direction is None else direction,
                        fov_rad=fov_rad, aspect=aspect, fill=fills)


PORTRAIT_BAND = 0.45
"""On a portrait canvas (a phone) the site is framed into this top fraction of the
height: the panel opens as a sheet over the lower part."""


def frame_site_above(scene: Scene, tips_m: Sequence[np.ndarray], aspect: float,
                     band: float = PORTRAIT_BAND, fov_rad: float = DEFAULT_FOV_RAD
                     ) -> CameraView:
    """:func:`frame_site`, but with the site in the top ``band`` of the canvas height.

    Framed for a canvas of the same width and ``band`` of the height (vertical
    field of view ``v'`` with ``tan(v'/2) = band tan(v/2)``, aspect ``aspect/band``),
    then camera and look-at are moved down along the image's up direction by
    ``(1 - band) D tan(v/2)`` (``D`` the viewing distance), which puts the look-at
    point of the band's view at normalised height ``1 - band``: the middle of the band.
    """
    if not 0.0 < band <= 1.0:
        raise ValueError(f"band must be in (0, 1], got {band}")
    tan_v = math.tan(0.5 * fov_rad)
    band_fov = 2.0 * math.atan(band * tan_v)
    view = frame_site(scene, tips_m, aspect=aspect / band, fov_rad=band_fov)
    image_up = _basis(view.position_m - view.look_at_m, view.up)[2]
    distance = float(np.linalg.norm(view.look_at_m - view.position_m))
    shift = -(1.0 - band) * distance * tan_v * image_up
    return CameraView(view.position_m + shift, view.look_at_m + shift, view.up, float(fov_rad))
