"""Circle targets: the compiled sample against the formula written with pinocchio, and
its twist against finite differences of the pose."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
from hypothesis import given, settings
from hypothesis import strategies as st

from app.scenario.spec import CircleTarget
from app.scenario.trajectory import Trajectory

finite = st.floats(-1.0, 1.0, allow_nan=False)
unit_ish = st.tuples(finite, finite, finite).filter(lambda v: np.linalg.norm(v) > 0.1)


def _reference(tr: Trajectory, spec: CircleTarget, t: float) -> tuple[pin.SE3, np.ndarray]:
    """The circle's pose and body twist with numpy and pinocchio's exp3."""
    w = 2.0 * math.pi / spec.period_s
    th = spec.phase_rad + spec.direction * w * t
    r = spec.radius_m
    u, v = tr._u, tr._v
    p = tr._centre + r * (math.cos(th) * u + math.sin(th) * v)
    v_world = r * spec.direction * w * (-math.sin(th) * u + math.cos(th) * v)
    a = spec.orientation_amplitude_rad
    R = tr._R0 @ pin.exp3(tr._axis * a * math.sin(w * t))
    omega = tr._axis * (a * w * math.cos(w * t))
    return pin.SE3(R, p), np.concatenate([R.T @ v_world, omega])


@settings(max_examples=200, deadline=None)
@given(centre=st.tuples(finite, finite, finite), radius=st.floats(0.0, 0.1),
       period=st.floats(0.5, 60.0), normal=unit_ish, phase=st.floats(-7.0, 7.0),
       direction=st.sampled_from([1, -1]), amplitude=st.floats(-1.0, 1.0),
       axis=unit_ish, t=st.floats(0.0, 600.0))
def test_a_circle_sample_is_the_formula_and_its_twist_the_derivative(
        centre: tuple[float, float, float], radius: float, period: float,
        normal: tuple[float, float, float], phase: float, direction: int, amplitude: float,
        axis: tuple[float, float, float], t: float) -> None:
    spec = CircleTarget(centre, radius, period, normal, phase, direction, (0.1, -0.2, 0.3),
                        amplitude, axis)
    tr = Trajectory(spec, np.array([0.0, 0.0, 0.2]))
    got = tr.sample(t)
    ref_T, ref_twist = _reference(tr, spec, t)
    np.testing.assert_allclose(got.T_world_target.translation, ref_T.translation, atol=1e-14)
    np.testing.assert_allclose(got.T_world_target.rotation, ref_T.rotation, atol=1e-14)
    np.testing.assert_allclose(got.twist_body, ref_twist, atol=1e-12 * (1.0 + radius / period))
    # The body twist is the pose's derivative: log of T(t)^-1 T(t + h) / h.
    h = 1e-6
    ahead = tr.sample(t + h).T_world_target
    fd = pin.log6(got.T_world_target.actInv(ahead)).vector / h
    scale = 1.0 + 2.0 * math.pi / period * (radius + abs(amplitude))
    np.testing.assert_allclose(got.twist_body, fd, atol=1e-4 * scale)
