"""Closed-form capsule distances (app.geometry.closest) against coal, the reference."""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.geometry.closest import capsule_distance, segment_closest
from app.geometry.pairs import evaluate_pairs
from app.model.collision import DistanceFunctor
from app.resources import builtin_scenario
from app.scenario import load_scenario
from app.scenario.scene import build_scene

TOL_M = 1e-9
_unit = st.floats(-1.0, 1.0, allow_nan=False)
_vec = st.tuples(_unit, _unit, _unit)


COAL_MIN_LENGTH_M = 0.002
"""The shortest capsule the tools have (a laparoscope's jaw).  On shorter ones coal's
GJK is itself off by up to ~1e-8 m (a 0.1 mm capsule: 2.5e-8 m), and only the exact
reference below applies."""


COAL_MIN_ANGLE_RAD = 0.01
"""Nearly parallel capsules: coal's own distance is off by up to ~2e-6 m (axes 6e-4 rad
apart, 62 and 4 mm long: 2.3e-6 m), where the closed form agrees with the independent
reference to 1e-12 m; so coal is the reference only for axes at least this far apart."""


def _ends(centre: np.ndarray, R: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    return centre - R[:, 2] * length / 2, centre + R[:, 2] * length / 2


def _point_segment_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    dd = float(d @ d)
    t = 0.0 if dd == 0.0 else min(max(float((p - a) @ d) / dd, 0.0), 1.0)
    return float(np.linalg.norm(p - a - t * d))


def _segment_distance_m(a1: np.ndarray, b1: np.ndarray, a2: np.ndarray, b2: np.ndarray
                        ) -> float:
    """An independent reference: the distance from a point of segment 1 to segment 2
    is convex in its parameter, so a golden-section search finds the minimum."""
    lo, hi = 0.0, 1.0
    g = (np.sqrt(5.0) - 1.0) / 2.0
    f = lambda s: _point_segment_m(a1 + s * (b1 - a1), a2, b2)  # noqa: E731
    for _ in range(200):
        m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
        if f(m1) <= f(m2):
            hi = m2
        else:
            lo = m1
    return min(f(0.5 * (lo + hi)), f(0.0), f(1.0))


@settings(max_examples=400, deadline=None)
@given(st.floats(0.0005, 0.02), st.floats(0.0, 0.1), st.floats(0.0005, 0.02),
       st.floats(0.0, 0.1), _vec, _vec, _vec, _vec, st.booleans())
def test_matches_coal_at_random_poses(r1: float, L1: float, r2: float, L2: float,
                                      w1: tuple, w2: tuple, c1: tuple, c2: tuple,
                                      sphere: bool) -> None:
    """Capsule-capsule and capsule-sphere, apart and penetrating: the distance within
    1e-12 m of an independent search, and distance and witness points within 1e-9 m
    of coal's (where the segments do not touch and no capsule is shorter than the
    tools' shortest)."""
    L1 = max(L1, 1e-4)
    R1, R2 = pin.exp3(3.0 * np.array(w1)), pin.exp3(3.0 * np.array(w2))
    p1, p2 = 0.05 * np.array(c1), 0.05 * np.array(c2)
    g1 = coal.Capsule(r1, L1)
    g2 = coal.Sphere(r2) if sphere else coal.Capsule(r2, max(L2, 1e-4))
    L2 = 0.0 if sphere else max(L2, 1e-4)
    ref = DistanceFunctor(g1, g2)(coal.Transform3s(R1, p1), coal.Transform3s(R2, p2))
    p_a, p_b, n = np.empty(3), np.empty(3), np.empty(3)
    d = capsule_distance(*_ends(p1, R1, L1), r1, *_ends(p2, R2, L2), r2, p_a, p_b, n)
    if np.isnan(d):  # the segments touch: the caller asks coal
        a1, b1 = _ends(p1, R1, L1)
        a2, b2 = _ends(p2, R2, L2)
        q1, q2 = np.empty(3), np.empty(3)
        segment_closest(a1, b1, a2, b2, q1, q2)
        assert np.linalg.norm(q2 - q1) <= 1e-9
        return
    exact = _segment_distance_m(*_ends(p1, R1, L1), *_ends(p2, R2, L2)) - r1 - r2
    assert abs(d - exact) <= 1e-12
    assert abs(float(n @ (p_b - p_a)) - d) <= TOL_M
    if L1 < COAL_MIN_LENGTH_M or (not sphere and L2 < COAL_MIN_LENGTH_M):
        return
    axes = float(np.linalg.norm(np.cross(R1[:, 2], R2[:, 2]))) if not sphere else 1.0
    if axes < COAL_MIN_ANGLE_RAD:
        return
    assert abs(d - ref.distance_m) <= TOL_M
    if axes > 1e-3:  # parallel axes: the closest points are not unique
        assert np.abs(p_a - ref.p_a).max() <= TOL_M
        assert np.abs(p_b - ref.p_b).max() <= TOL_M
        assert np.abs(n - ref.normal).max() <= 1e-6


def test_parallel_segments_give_the_distance_and_valid_witnesses() -> None:
    a1, b1 = np.zeros(3), np.array([0.0, 0.0, 0.1])
    for shift in (-0.05, 0.0, 0.03, 0.2):
        a2 = np.array([0.02, 0.0, shift])
        b2 = a2 + np.array([0.0, 0.0, 0.1])
        p_a, p_b, n = np.empty(3), np.empty(3), np.empty(3)
        d = capsule_distance(a1, b1, 0.002, a2, b2, 0.003, p_a, p_b, n)
        overlap = -0.1 < shift < 0.1
        expected = 0.02 - 0.005 if overlap else np.hypot(0.02, abs(shift) - 0.1) - 0.005
        assert abs(d - expected) <= 1e-12
        assert abs(np.linalg.norm(n) - 1.0) <= 1e-12
        assert abs(float(n @ (p_b - p_a)) - d) <= 1e-12


@pytest.mark.parametrize("angle_rad", [1e-4, 1e-6, 2.4e-8, 1e-10, 1e-13])
@pytest.mark.parametrize("offset_m", [0.0, 1e-6, 0.003])
def test_nearly_parallel_segments_are_exact(angle_rad: float, offset_m: float) -> None:
    """Axes a hair from parallel, crossing (offset 0) or passing ``offset_m`` apart at
    their centres: the distance within 1e-12 m of the independent search, or left to
    coal where the segments touch."""
    L, r = 0.0625, 0.015625
    a1, b1 = np.array([0.0, 0.0, -L / 2]), np.array([0.0, 0.0, L / 2])
    R = pin.exp3(np.array([0.0, angle_rad, 0.0]))
    a2 = np.array([0.0, offset_m, 0.0]) + R @ a1
    b2 = np.array([0.0, offset_m, 0.0]) + R @ b1
    p_a, p_b, n = np.empty(3), np.empty(3), np.empty(3)
    d = capsule_distance(a1, b1, r, a2, b2, r, p_a, p_b, n)
    exact = _segment_distance_m(a1, b1, a2, b2) - 2 * r
    if offset_m == 0.0:
        assert np.isnan(d)  # crossing: the caller asks coal
    else:
        assert abs(d - exact) <= 1e-12, (d, exact)
        assert abs(float(n @ (p_b - p_a)) - d) <= 1e-12


def test_touching_axes_are_left_to_coal() -> None:
    p_a, p_b, n = np.empty(3), np.empty(3), np.empty(3)
    d = capsule_distance(np.array([-0.1, 0, 0]), np.array([0.1, 0, 0]), 0.01,
                         np.array([0, -0.1, 0]), np.array([0, 0.1, 0]), 0.01, p_a, p_b, n)
    assert np.isnan(d)


def test_controller_pairs_equal_coal_for_every_shape() -> None:
    """The mixed scene (tool-tool pairs, a box, a capsule and a mesh obstacle): the
    controller's pair batch, closed forms and coal mixed, against every pair asked of
    coal, at random configurations."""
    scene = build_scene(load_scenario(builtin_scenario("mixed_arms")))
    ctl = scene.controller
    kinds = set(ctl.config.coherence.kind.tolist())
    assert kinds == {0, 1, 3}, kinds  # coal (box, mesh), capsules, a capsule obstacle
    rng = np.random.default_rng(5)
    obstacles = scene.obstacle_samples(0.0)
    for _ in range(40):
        q = [qi + rng.normal(scale=0.05, size=qi.shape) for qi in scene.q0]
        ctl.update_kinematics(q)
        batch = ctl.config.update_pairs(obstacles)
        ref = evaluate_pairs(ctl.pairs, ctl.states, obstacles, ctl.columns)
        assert np.abs(batch.distance_m - ref.distance_m).max() <= TOL_M
        assert np.abs(batch.p_a - ref.p_a).max() <= TOL_M
        assert np.abs(batch.p_b - ref.p_b).max() <= TOL_M
        assert np.abs(batch.J - ref.J).max() <= 1e-8
