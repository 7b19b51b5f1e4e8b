"""Target trajectories and obstacle motion, sampled in time.

A target sample is the desired tip placement ``T_world_target`` and its body
twist ``nu`` (tip frame, (v, w) [m/s, rad/s]) used as feed-forward.  The twist
is the exact derivative for the analytic paths (circle, fixed).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from app.control.settings import TargetSample
from app.geometry.paths import circle_sample
from app.scenario.spec import CircleTarget, ObstacleSpec, Target, Vec3


def auto_rotation(trocar_m: np.ndarray, point_m: np.ndarray,
                  R_world_base: np.ndarray | None = None) -> np.ndarray:
    """Tool orientation with z from the trocar towards ``point_m`` (wrist straight).

    x is the arm base's x axis (world x without a base rotation) made normal to
    z, so mirrored arms get mirrored tool orientations and neither has to roll
    its last joint half a turn; the base y axis replaces it when z is nearly
    along the base x axis.
    """
    z = np.asarray(point_m, float) - np.asarray(trocar_m, float)
    norm = float(np.linalg.norm(z))
    z = z / norm if norm > 1e-9 else np.array([0.0, 0.0, -1.0])
    R_b = np.eye(3) if R_world_base is None else np.asarray(R_world_base, float)
    ref = R_b[:, 0] if abs(float(R_b[:, 0] @ z)) < 0.9 else R_b[:, 1]
    x = ref - z * float(ref @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def rotation_from_rpy(rpy_rad: Vec3) -> np.ndarray:
    """Rotation matrix from roll-pitch-yaw (fixed axes X, Y, Z) [rad]."""
    return pin.rpy.rpyToMatrix(*[float(a) for a in rpy_rad])


class Trajectory:
    """Time-parameterised tip target of one arm."""

    def __init__(self, target: Target, trocar_m: np.ndarray,
                 R_world_base: np.ndarray | None = None) -> None:
        self.spec = target
        self.trocar_m = np.asarray(trocar_m, float)
        if isinstance(target, CircleTarget):
            c = np.asarray(target.centre_m, float)
            self._centre = c
            nrm = np.asarray(target.normal, float)
            nrm = nrm / np.linalg.norm(nrm)
            ref = np.array([1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
            u = ref - nrm * float(ref @ nrm)
            self._u = u / np.linalg.norm(u)
            self._v = np.cross(nrm, self._u)
            self._R0 = (rotation_from_rpy(target.rpy_rad) if target.rpy_rad is not None
                        else auto_rotation(self.trocar_m, c, R_world_base))
            axis = np.asarray(target.orientation_axis, float)
            self._axis = axis / np.linalg.norm(axis)
        else:
            p = np.asarray(target.position_m, float)
            R = (rotation_from_rpy(target.rpy_rad) if target.rpy_rad is not None
                 else auto_rotation(self.trocar_m, p, R_world_base))
            self._fixed = pin.SE3(R, p)

    def set_pose(self, T_world_target: pin.SE3) -> None:
        """Replace a fixed (non-circle) target's pose."""
        if isinstance(self.spec, CircleTarget):
            raise ValueError("a circle target has no single pose")
        self._fixed = T_world_target.copy()

    def sample(self, t_s: float) -> TargetSample:
        """Target pose and body twist at time ``t_s`` [s]."""
        spec = self.spec
        if not isinstance(spec, CircleTarget):
            return TargetSample(self._fixed.copy(), np.zeros(6))
        R, p, twist = circle_sample(float(t_s), spec.phase_rad, float(spec.direction),
                                    2.0 * math.pi / spec.period_s, spec.radius_m,
                                    spec.orientation_amplitude_rad, self._centre, self._u,
                                    self._v, self._R0, self._axis)
        return TargetSample(pin.SE3(R, p), twist)


class ObstacleMotion:
    """Position [m] and velocity [m/s] of an obstacle's origin over time (orientation fixed)."""

    def __init__(self, spec: ObstacleSpec) -> None:
        self.spec = spec
        start = np.asarray(spec.position_m, float)
        if spec.motion == "linear":
            assert spec.end_m is not None
            pts = [start, np.asarray(spec.end_m, float)]
        elif spec.motion == "waypoints":
            pts = [start] + [np.asarray(w, float) for w in spec.waypoints_m]
        else:
            pts = [start]
        if spec.loop and len(pts) > 1:
            pts.append(start)
        self._pts = np.array(pts)
        seg = np.diff(self._pts, axis=0)
        self._seg_len = np.linalg.norm(seg, axis=1) if len(pts) > 1 else np.zeros(0)
        self._cum = np.concatenate([[0.0], np.cumsum(self._seg_len)])
        self.path_length_m = float(self._cum[-1])

    def sample(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Centre and velocity of the obstacle at ``t_s``."""
        spec = self.spec
        if spec.motion == "static" or self.path_length_m <= 0.0 or t_s <= spec.start_time_s:
            return self._pts[0].copy(), np.zeros(3)
        s = spec.speed_m_s * (t_s - spec.start_time_s)
        if spec.loop:
            s = s % self.path_length_m
        elif s >= self.path_length_m:
            return self._pts[-1].copy(), np.zeros(3)
        i = int(np.searchsorted(self._cum, s, side="right") - 1)
        i = min(max(i, 0), len(self._seg_len) - 1)
        direction = (self._pts[i + 1] - self._pts[i]) / self._seg_len[i]
        return self._pts[i] + direction * (s - self._cum[i]), direction * spec.speed_m_s
