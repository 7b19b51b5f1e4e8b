"""Typed scenario description (what a TOML file in ``scenarios/`` becomes once validated).

Units are in the field names: ``_m`` metres, ``_s`` seconds, ``_rad`` radians,
``_per_s`` 1/s, ``_m_s`` m/s.  Orientations are roll-pitch-yaw (XYZ, fixed axes)
in radians; ``None`` means "automatic": the tool z axis points from the arm's
trocar to the target point, which is the natural posture for a tool through
that trocar.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from app.control.settings import CollisionConfig, TaskConfig

TaskSpec = TaskConfig
"""The ``[tasks]`` table is the controller's own task configuration
(:mod:`app.control.settings`)."""
CollisionSpec = CollisionConfig
"""The ``[collision]`` table is the controller's collision configuration."""

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class FixedTarget:
    """The tool tip holds one pose."""

    position_m: Vec3
    rpy_rad: Vec3 | None = None
    kind: Literal["fixed"] = "fixed"


@dataclass(frozen=True)
class TeleopTarget:
    """The target is moved by the user (live app); headless it holds its start pose."""

    position_m: Vec3
    rpy_rad: Vec3 | None = None
    kind: Literal["teleop"] = "teleop"


@dataclass(frozen=True)
class CircleTarget:
    """6D circular path: the tip runs a circle while the orientation oscillates.

    Position: ``centre + radius (cos(th) u + sin(th) v)`` with ``th = phase +
    direction 2 pi t / period`` and ``(u, v)`` an orthonormal basis of the plane
    normal to ``normal``.  Orientation: the base orientation (``rpy_rad`` or
    automatic, taken at the centre) rotated about ``orientation_axis`` (tool
    frame) by ``orientation_amplitude_rad * sin(2 pi t / period)``.
    """

    centre_m: Vec3
    radius_m: float
    period_s: float
    normal: Vec3 = (0.0, 0.0, 1.0)
    phase_rad: float = 0.0
    direction: int = 1
    rpy_rad: Vec3 | None = None
    orientation_amplitude_rad: float = 0.0
    orientation_axis: Vec3 = (0.0, 1.0, 0.0)
    kind: Literal["circle"] = "circle"


@dataclass(frozen=True)
class CameraTarget:
    """An endoscope that keeps the instruments' tips in view (a laparoscope arm only).

    The arm starts with its lens at ``position_m`` (orientation automatic, or
    ``rpy_rad``) and is then driven by the field-of-view task
    (:mod:`app.tasks.field_of_view`): its optical axis towards the midpoint of the
    tips of the arms in ``follow`` (default: every other arm), the distance to that
    point within ``distance_m``, the image kept upright; while every tip is within
    ``dead_zone_rad`` of the axis and the distance within its band, it stays still.

    Attributes:
        fov_rad: the camera's full field of view [rad] (a tip is "in view" within
            half of it minus ``margin_rad``).
        gain_per_s: rate at which the pointing and distance errors beyond the dead
            zone are removed [1/s].
    """

    position_m: Vec3
    rpy_rad: Vec3 | None = None
    follow: tuple[str, ...] = ()
    distance_m: tuple[float, float] = (0.05, 0.12)
    dead_zone_rad: float = 0.15
    fov_rad: float = 1.2217304763960306  # 70 deg
    margin_rad: float = 0.1
    gain_per_s: float = 2.0
    kind: Literal["camera"] = "camera"


Target = FixedTarget | TeleopTarget | CircleTarget | CameraTarget


@dataclass(frozen=True)
class ArmSpec:
    """One manipulator: arm model, base placement, trocar, target, optional start joints.

    ``robot`` names a built-in arm model (``app.model.robot.ROBOTS``: ``"panda"``,
    ``"ur5"``, ``"xarm7"``), or ``urdf`` is the scenario's own arm URDF (then ``robot``
    is ``None``); ``initial_joints_rad`` then holds all of that model's joints (arm,
    tool pitch, yaw and grasp) [rad].  ``tool_urdf`` replaces ``tool`` by the
    scenario's own tool URDF (then ``tool`` is ``None``).  Paths are as written in
    the file (relative to it); the ``*_path`` fields are where the loader found them.
    """

    name: str
    base_position_m: Vec3
    base_rpy_rad: Vec3
    trocar_m: Vec3
    target: Target
    initial_joints_rad: tuple[float, ...] | None = None
    grasp_rad: float = 0.0
    robot: str | None = "panda"
    tool: str | None = "instrument"
    """The tool it carries: ``"instrument"`` (the 3-DOF surgical tool) or
    ``"laparoscope"`` (a rigid 10 mm scope with a camera at its tip)."""
    view_angle_rad: float = 0.0
    """A laparoscope's viewing angle: 0 (straight) or e.g. 30 deg (oblique) [rad]."""
    urdf: str | None = None
    """The arm's own URDF (relative to the scenario file), instead of ``robot``."""
    mount_frame: str | None = None
    """The URDF's link the tool is mounted on (``None``: the last link of its chain)."""
    mount_xyz_m: Vec3 | None = None
    """The tool base's position on the mount frame (``None``: 0) [m]."""
    mount_rpy_rad: Vec3 | None = None
    """The tool base's orientation on the mount frame (``None``: 0) [rad]."""
    ready_rad: tuple[float, ...] | None = None
    """The URDF arm's seed posture, one angle per driven joint (``None``: mid-range)."""
    package_dirs: tuple[str, ...] | None = None
    """Folders (relative to the scenario file) that resolve ``package://`` meshes."""
    tool_urdf: str | None = None
    """The tool's own URDF (relative to the scenario file), instead of ``tool``."""
    tool_pitch_joint: str | None = None
    tool_yaw_joint: str | None = None
    tool_grasp_joint: str | None = None
    tool_tip_frame: str | None = None
    tool_radius_m: float | None = None
    """The tool URDF's capsule radius (``None``: the instrument's 2.5 mm) [m]."""
    urdf_path: Path | None = None
    package_paths: tuple[Path, ...] | None = None
    tool_urdf_path: Path | None = None


ObstacleKind = Literal["sphere", "capsule", "box", "mesh"]


@dataclass(frozen=True)
class ObstacleSpec:
    """An obstacle of any shape, static or moving at constant speed along a polyline.

    Shape (``shape``), in the obstacle's own frame:

    - ``"sphere"``: ``radius_m``;
    - ``"capsule"``: ``radius_m`` and ``length_m`` (the segment between the two
      hemisphere centres), axis along the local z;
    - ``"box"``: ``size_m`` = full edge lengths along the local x, y, z;
    - ``"mesh"``: the triangle mesh ``file`` (as written in the scenario; ``mesh_path``
      is where the loader found it) scaled by ``scale``; the distance queries use its
      convex hull (:mod:`app.scenario.obstacles`).

    Pose: the frame's origin is at ``position_m`` (the scenario key ``centre_m`` is
    its synonym) and it is turned by ``rpy_rad`` (roll-pitch-yaw, fixed axes X, Y, Z,
    as :func:`app.scenario.trajectory.rotation_from_rpy`).  Motion moves the origin
    only, the orientation stays: ``motion = "linear"`` goes from ``position_m`` to
    ``end_m``; ``"waypoints"`` visits ``position_m`` then each of ``waypoints_m``.
    Motion starts at ``start_time_s``; ``loop`` returns to the start and repeats.
    """

    name: str
    position_m: Vec3
    radius_m: float = 0.0
    """Radius of a sphere or capsule [m]; 0 for the other shapes."""
    shape: ObstacleKind = "sphere"
    length_m: float = 0.0
    """Capsule length between the hemisphere centres [m]; 0 for the other shapes."""
    size_m: Vec3 | None = None
    file: str | None = None
    scale: float = 1.0
    mesh_path: Path | None = None
    rpy_rad: Vec3 = (0.0, 0.0, 0.0)
    safety_distance_m: float | None = None
    """This obstacle's own safety distance (a vessel stricter than a bowel loop) [m];
    ``None``: ``collision.safety_distance_m``.  Its activation and damper influence
    distances keep the scenario's ramp widths above it."""
    motion: Literal["static", "linear", "waypoints"] = "static"
    end_m: Vec3 | None = None
    waypoints_m: tuple[Vec3, ...] = ()
    speed_m_s: float = 0.0
    start_time_s: float = 0.0
    loop: bool = False

    @property
    def centre_m(self) -> Vec3:
        """The origin of the obstacle's frame [m] (the old name of ``position_m``)."""
        return self.position_m

    @property
    def bounding_radius_m(self) -> float:
        """Radius of the smallest sphere about ``position_m`` that holds the shape [m]."""
        if self.shape == "sphere":
            return self.radius_m
        if self.shape == "capsule":
            return self.radius_m + 0.5 * self.length_m
        if self.shape == "box":
            assert self.size_m is not None
            return 0.5 * math.sqrt(sum(s * s for s in self.size_m))
        from app.scenario.meshfile import read_mesh

        assert self.mesh_path is not None
        return read_mesh(self.mesh_path, self.scale).bounding_radius_m


@dataclass(frozen=True)
class Scenario:
    """A validated experiment."""

    name: str
    dt_s: float
    duration_s: float
    arms: tuple[ArmSpec, ...]
    obstacles: tuple[ObstacleSpec, ...] = ()
    tasks: TaskSpec = field(default_factory=TaskSpec)
    collision: CollisionSpec = field(default_factory=CollisionSpec)
    description: str = ""
    source: Path | None = None

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))
