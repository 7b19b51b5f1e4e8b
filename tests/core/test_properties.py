"""Property-based closed-loop tests: whatever the user does, the invariants hold.

Hypothesis draws sequences of segments; in each, both tool targets jump to a new
pose (reachable or far out of reach, turned by up to 60 deg), the obstacle glides
at up to 2 cm/s towards a random point (possibly straight through a tool), and the
activation and safety distances change live.  After every cycle: no NaN
anywhere, driven joints inside their limits, RCM error < 0.1 mm, and every
collision pair at or beyond the safety distance -- or, when the obstacle pins a
tool against the limits of what RCM and joint limits allow, the contact is
reported and the pair is separating.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.control.controller import ObstacleSample
from app.scenario import load_scenario
from app.scenario.scene import Scene, build_scene
from app.scenario.trajectory import TargetSample
from tests.support import PANDA_DRIVEN, scenario_path

RCM_LIMIT_M = 1e-4
STEPS_PER_SEGMENT = 120

vec3 = st.tuples(*[st.floats(min_value=-1.0, max_value=1.0)] * 3)


@st.composite
def segments(draw: st.DrawFn) -> list[dict]:
    out = []
    for _ in range(draw(st.integers(min_value=1, max_value=4))):
        out.append({
            "targets": [(draw(vec3), draw(st.floats(min_value=0.0, max_value=0.15)),
                         draw(vec3), draw(st.floats(min_value=0.0, max_value=1.05)))
                        for _ in range(2)],
            "obstacle_goal": draw(vec3),
            "obstacle_speed": draw(st.floats(min_value=0.0, max_value=0.02)),
            "activation": draw(st.floats(min_value=0.01, max_value=0.05)),
            "safety": draw(st.floats(min_value=0.002, max_value=0.008)),
        })
    return out


@pytest.fixture(scope="module")
def teleop_scene() -> Scene:
    return build_scene(load_scenario(scenario_path("teleop")))


def _target(T0: pin.SE3, direction: tuple, reach_m: float, axis: tuple,
            angle_rad: float) -> pin.SE3:
    d = np.asarray(direction)
    d = d / np.linalg.norm(d) if np.linalg.norm(d) > 1e-9 else np.zeros(3)
    a = np.asarray(axis)
    a = a / np.linalg.norm(a) if np.linalg.norm(a) > 1e-9 else np.array([1.0, 0.0, 0.0])
    return pin.SE3(T0.rotation @ pin.exp3(a * angle_rad), T0.translation + d * reach_m)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(plan=segments())
def test_invariants_hold_for_any_input(teleop_scene: Scene, plan: list[dict]) -> None:
    """No NaN, limits kept, RCM < 0.1 mm, safety distance kept or contact reported."""
    scene = teleop_scene
    ctl = scene.controller
    base_collision = scene.scenario.collision
    ctl.hqp.reset()
    q = [qi.copy() for qi in scene.q0]
    T0 = [tr.sample(0.0).T_world_target for tr in scene.trajectories]
    centre = np.array(scene.scenario.obstacles[0].centre_m)
    lower = [a.q_lower[:PANDA_DRIVEN] for a in scene.arms]
    upper = [a.q_upper[:PANDA_DRIVEN] for a in scene.arms]
    dt = scene.scenario.dt_s
    try:
        for seg in plan:
            safety = seg["safety"]
            ctl.configure(collision=replace(base_collision, safety_distance_m=safety,
                                            activation_distance_m=max(seg["activation"],
                                                                      safety + 0.005),
                                            damper_influence_distance_m=safety + 0.01))
            targets = [TargetSample(_target(T0[i], *seg["targets"][i]), np.zeros(6))
                       for i in range(2)]
            goal = np.array([0.0, 0.0, -0.08]) + 0.05 * np.asarray(seg["obstacle_goal"])
            step_vec = goal - centre
            dist = float(np.linalg.norm(step_vec))
            vel = (step_vec / dist * seg["obstacle_speed"]) if dist > 1e-9 else np.zeros(3)
            prev: dict[str, float] = {}
            for _ in range(STEPS_PER_SEGMENT):
                if float(np.linalg.norm(goal - centre)) < seg["obstacle_speed"] * dt:
                    vel = np.zeros(3)
                centre = centre + vel * dt
                res = ctl.step(q, targets, [ObstacleSample(centre.copy(), vel.copy())])
                assert res.ok, res.message
                for dq in res.dq:
                    assert np.all(np.isfinite(dq))
                q = ctl.integrate(q, res.dq)
                for i, qi in enumerate(q):
                    assert np.all(np.isfinite(qi))
                    assert np.all(qi[:PANDA_DRIVEN] >= lower[i] - 1e-12)
                    assert np.all(qi[:PANDA_DRIVEN] <= upper[i] + 1e-12)
                for rep in res.arms:
                    assert rep.rcm_error_m < RCM_LIMIT_M
                for pair, pr in zip(ctl.pairs, res.pairs, strict=True):
                    if pr.distance_m < safety - 1e-4:
                        # Only acceptable as a reported contact that is being resolved.
                        assert pair.label in res.contacts
                        assert pr.distance_m >= prev.get(pair.label, -np.inf) - 2e-5
                    prev[pair.label] = pr.distance_m
    finally:
        ctl.configure(collision=base_collision)
