"""The controller's own configuration records and per-cycle inputs.

:class:`TaskConfig` and :class:`CollisionConfig` are what the controller
(:class:`app.control.controller.HqpController`) is built from and reconfigured with;
the scenario files' ``[tasks]`` and ``[collision]`` tables are validated into
exactly these records (:mod:`app.scenario.loader`), so the controller depends on
nothing of the file format.  :class:`TargetSample` and :class:`ObstacleSample`
are one cycle's inputs.  Units are in the field names (``_m`` metres, ``_s``
seconds, ``_per_s`` 1/s, ``_m_s`` m/s, ``_rad`` radians).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin


@dataclass(frozen=True)
class TaskConfig:
    """Which tasks are on, and their gains."""

    manipulability: bool = True
    collision_avoidance: bool = True
    collision_damper: bool = True
    rcm_rows: int = 2
    rcm_gain_per_s: float = 200.0
    tracking_gain_per_s: float = 200.0
    tracking_max_linear_m_s: float = 0.05
    tracking_max_angular_rad_s: float = 1.0
    collision_gain_per_s: float = 1.0
    collision_weight: float = 0.1
    manipulability_gain_per_s: float = 1.0
    manipulability_weight: float = 1e-3
    manipulability_qp: bool = False
    """Solve the lowest level (manipulability, joint centering) by a QP when its
    unconstrained step leaves the joint-velocity box, as the paper does for every
    level.  Default: the largest fraction of that step inside the box is taken
    (:attr:`app.hqp.LevelSpec.scaled`): an ascent step all the same, no QP call, and
    it does not drive joints onto their velocity limits."""
    damping: float = 1e-6
    joint_limit_gain: float = 0.5
    insertion_limits: bool = True
    shaft_trocar_min_m: float = 0.03
    """The trocar stays at least this far along the shaft from the tool base, i.e. the
    flange stays outside the body: the deepest insertion [m]."""
    shaft_trocar_max_m: float = 0.27
    """... and at most this far (the wrist is at 0.28 m): the shallowest insertion [m]."""
    insertion_gain_per_s: float = 20.0
    joint_centering: bool = False
    """A posture task at the lowest level: every driven joint towards the middle of
    its range (:class:`app.tasks.posture.JointCentering`)."""
    joint_centering_gain_per_s: float = 1.0
    joint_centering_weight: float = 1e-4
    tracking: Literal["position_first", "6d"] = "position_first"
    """How the tip target is tracked.  ``"position_first"`` (default, teleoperation):
    the tip position at the blended tracking level and the orientation one level
    below it, so a tip position reachable under the RCM and the limits is reached
    whatever orientation is asked.  ``"6d"``: the paper's single 6D task with the
    SE(3) logarithm (the paper cases use it)."""


@dataclass(frozen=True)
class CollisionConfig:
    """Distances of the smooth priority transition and of the velocity damper [m]."""

    activation_distance_m: float = 0.03
    safety_distance_m: float = 0.005
    damper_influence_distance_m: float = 0.02
    damper_xi_m_s: float = 0.05
    tool_tool: bool = True


@dataclass
class TargetSample:
    """Desired tip pose at one instant and its body twist (feed-forward) [m/s, rad/s]."""

    T_world_target: pin.SE3
    twist_body: np.ndarray


@dataclass
class ObstacleSample:
    """An obstacle at one instant: position [m] and velocity [m/s] of its origin; its
    rotation (3x3, ``None``: the shape's own) and angular velocity [rad/s] (``None``: 0)."""

    centre_m: np.ndarray
    velocity_m_s: np.ndarray
    rotation: np.ndarray | None = None
    angular_velocity_rad_s: np.ndarray | None = None


@dataclass(frozen=True)
class Settings:
    """What the tasks read of the configuration in a cycle: the records themselves
    and the rates discretised for the control period
    (:func:`app.tasks.base.discrete_rate_per_s`).

    Attributes:
        tasks, collision: the configuration records.
        dt_s: control period [s].
        rcm_rate_per_s, insertion_rate_per_s, collision_rate_per_s,
            tracking_rate_per_s, centering_rate_per_s: discrete rates [1/s].
        damper_xi_m_s: the damper's ``xi`` with its rate ``xi / (d_i - d_s)`` discretised.
        pair_on: (P,) which collision pairs get rows (a tool-tool pair with
            ``collision.tool_tool = false`` is measured but has none).
        safety_m, activation_m, influence_m: (P,) each pair's safety, activation and
            damper influence distances [m]: the collision configuration's, or for an
            obstacle with its own safety distance that one, with the configuration's
            ramp widths above it.
        far_m: (P,) beyond this distance a pair acts on nothing, by a margin
            (the larger of its activation and influence distances plus
            :data:`app.geometry.coherence.COHERENCE_BAND_M`): it need not be measured
            every cycle (:class:`app.geometry.coherence.PairCoherence`) [m].
    """

    tasks: TaskConfig
    collision: CollisionConfig
    dt_s: float
    rcm_rate_per_s: float
    insertion_rate_per_s: float
    collision_rate_per_s: float
    tracking_rate_per_s: float
    centering_rate_per_s: float
    damper_xi_m_s: float
    pair_on: np.ndarray
    safety_m: np.ndarray
    activation_m: np.ndarray
    influence_m: np.ndarray
    far_m: np.ndarray

    @staticmethod
    def derive(tasks: TaskConfig, collision: CollisionConfig, dt_s: float,
               is_tool_tool: np.ndarray, own_safety_m: np.ndarray | None = None) -> Settings:
        """The settings for the records; ``own_safety_m`` (P,) holds a pair's own safety
        distance [m] (NaN: the collision configuration's)."""
        from app.geometry.coherence import COHERENCE_BAND_M
        from app.tasks.base import discrete_rate_per_s

        # The damper bound xi (d - d_s) / (d_i - d_s) is a rate xi / (d_i - d_s) times
        # the margin; discretise that rate and express it as xi again.
        gap = collision.damper_influence_distance_m - collision.safety_distance_m
        xi = (discrete_rate_per_s(collision.damper_xi_m_s / gap, dt_s) * gap
              if gap > 0.0 else collision.damper_xi_m_s)
        own = (np.full(len(is_tool_tool), np.nan) if own_safety_m is None
               else np.asarray(own_safety_m, dtype=float))
        safety = np.where(np.isnan(own), collision.safety_distance_m, own)
        activation = safety + (collision.activation_distance_m - collision.safety_distance_m)
        influence = safety + gap
        return Settings(tasks, collision, float(dt_s),
                        discrete_rate_per_s(tasks.rcm_gain_per_s, dt_s),
                        discrete_rate_per_s(tasks.insertion_gain_per_s, dt_s),
                        discrete_rate_per_s(tasks.collision_gain_per_s, dt_s),
                        discrete_rate_per_s(tasks.tracking_gain_per_s, dt_s),
                        discrete_rate_per_s(tasks.joint_centering_gain_per_s, dt_s),
                        xi, ~is_tool_tool | collision.tool_tool, safety, activation, influence,
                        np.maximum(activation, influence) + COHERENCE_BAND_M)


@dataclass(frozen=True)
class CameraConfig:
    """An endoscope-holder arm and what it keeps in view (:mod:`app.tasks.field_of_view`).

    Attributes:
        arm: index of the camera arm (its tool a laparoscope).
        follow: indices of the arms whose tips it keeps in view.
        distance_m: working-distance band ``(min, max)`` from the lens to the tips'
            midpoint [m].
        dead_zone_rad: no pointing correction while the midpoint is within this
            angle of the optical axis and every tip is in view [rad].
        fov_rad: full field of view [rad]; a tip is in view within half of it.
        margin_rad: the pointing correction starts this far inside the edge [rad].
        gain_per_s: rate of the corrections beyond the dead zone [1/s].
    """

    arm: int
    follow: tuple[int, ...]
    distance_m: tuple[float, float] = (0.05, 0.12)
    dead_zone_rad: float = 0.15
    fov_rad: float = 1.2217304763960306
    margin_rad: float = 0.1
    gain_per_s: float = 2.0
