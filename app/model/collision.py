"""Coal collision geometry: tool capsules, obstacle spheres, pairwise distances.

Obstacles of other shapes (capsule, box, mesh) are :mod:`app.scenario.obstacles`.

Each tool carries three capsules (paper Fig. 4C splits shaft and jaw; we add the
11.5 mm wrist link between them so no part of the tool is uncovered):

- ``shaft``: from the tool base to the pitch axis, on the shaft link;
- ``wrist``: from the pitch axis to the yaw axis, on the wrist link;
- ``jaw``:   from the yaw axis to the jaw tip, on the jaw link.

A :class:`DistanceQuery` returns the signed distance between the two surfaces
[m] and the witness points on each surface (world frame).
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from app.model.robot import ToolGeometry

CapsuleName = str  # "shaft" | "wrist" | "jaw"
CAPSULES: tuple[CapsuleName, ...] = ("shaft", "wrist", "jaw")


@dataclass(frozen=True)
class CapsuleSpec:
    """A capsule along the local z axis of a tool frame, from ``z0_m`` to ``z1_m``."""

    name: CapsuleName
    frame: str  # "shaft" | "wrist" | "jaw": which ArmState placement carries it
    z0_m: float
    z1_m: float
    radius_m: float

    @property
    def length_m(self) -> float:
        return self.z1_m - self.z0_m


def tool_capsules(g: ToolGeometry) -> tuple[CapsuleSpec, ...]:
    """The three capsules of a tool with geometry ``g``."""
    return (
        CapsuleSpec("shaft", "shaft", 0.0, g.shaft_length_m, g.shaft_radius_m),
        CapsuleSpec("wrist", "wrist", 0.0, g.wrist_length_m, g.shaft_radius_m),
        CapsuleSpec("jaw", "jaw", 0.0, g.jaw_length_m, g.jaw_radius_m),
    )


@dataclass
class DistanceQuery:
    """Result of one distance query between shapes A and B (world frame).

    Attributes:
        distance_m: surface-to-surface distance (negative when penetrating).
        p_a, p_b: witness points on A and B [m].
        normal: unit vector from A towards B (``p_b - p_a`` direction).
    """

    distance_m: float
    p_a: np.ndarray
    p_b: np.ndarray
    normal: np.ndarray


class CapsuleShape:
    """A coal capsule placed by a frame placement and the capsule spec."""

    def __init__(self, spec: CapsuleSpec) -> None:
        self.spec = spec
        self.geometry = coal.Capsule(spec.radius_m, spec.length_m)
        self.offset = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.5 * (spec.z0_m + spec.z1_m)]))
        self.transform = coal.Transform3s()

    def place(self, T_world_frame: pin.SE3) -> None:
        """Move the capsule with its carrying frame."""
        T = T_world_frame * self.offset
        self.transform.setRotation(T.rotation)
        self.transform.setTranslation(T.translation)

    def segment(self) -> tuple[np.ndarray, np.ndarray]:
        """End points of the capsule's axis in the world [m]."""
        R = self.transform.getRotation()
        c = self.transform.getTranslation()
        h = 0.5 * self.spec.length_m * R[:, 2]
        return c - h, c + h


_REQUEST = coal.DistanceRequest()
_REQUEST.enable_signed_distance = True
_REQUEST.gjk_tolerance = 1e-9
"""coal's GJK stops when its duality gap is below this [m].  coal's default, 1e-6, left
mesh distances 1e-7 m off, with an error that jumps as GJK stops one iteration earlier
or later: a 1e-15 rad change of the joints moved a capsule-mesh distance by 1.7e-7 m
and, through the avoidance rows, the joint velocities by 2e-3 rad/s (anatomy scene).
At 1e-9 the distance is continuous to round-off."""


class DistanceFunctor:
    """A coal ``ComputeDistance`` for one fixed pair of shapes, its result reused.

    Calling coal through a prepared functor and one ``DistanceResult`` costs
    ~1 us instead of ~10 us for ``coal.distance`` with fresh objects.
    """

    def __init__(self, geom_a: coal.CollisionGeometry, geom_b: coal.CollisionGeometry) -> None:
        # coal's functor keeps raw pointers to the geometries: hold them, or a temporary
        # geometry is freed under it (a segmentation fault at the first call).
        self._geometries = (geom_a, geom_b)
        self._compute = coal.ComputeDistance(geom_a, geom_b)
        self._result = coal.DistanceResult()

    def __call__(self, tf_a: coal.Transform3s, tf_b: coal.Transform3s) -> DistanceQuery:
        p_a, p_b, normal = np.empty(3), np.empty(3), np.empty(3)
        d = self.into(tf_a, tf_b, p_a, p_b, normal)
        return DistanceQuery(d, p_a, p_b, normal)

    def into(self, tf_a: coal.Transform3s, tf_b: coal.Transform3s, p_a: np.ndarray,
             p_b: np.ndarray, normal: np.ndarray) -> float:
        """Distance [m]; witness points and normal written into the given 3-vectors."""
        res = self._result
        res.clear()
        d = self._compute(tf_a, tf_b, _REQUEST, res)
        p_a[:] = res.getNearestPoint1()
        p_b[:] = res.getNearestPoint2()
        # coal's normal is the unit vector from A to B (also when penetrating).
        normal[:] = res.normal
        return float(d)
