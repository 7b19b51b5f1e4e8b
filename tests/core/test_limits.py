"""Joint limits: the velocity bounds in isolation and the closed loop.

Closed loop: the teleoperation scene with both targets moved far out of reach
(and turned by ~2.5 rad), so the tracking level keeps pushing the arms and tool
wrists into their limits for 2000 cycles (2 s at 1 kHz).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import pinocchio as pin
import pytest

from app.limits import joint_velocity_bounds
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from app.scenario.trajectory import TargetSample
from tests.support import PANDA_DRIVEN, scenario_path

N_CYCLES = 2000
RCM_TOL_M = 1e-4


# ------------------------------------------------------------- closed loop
@dataclass
class ClosedLoop:
    """Per-cycle records of the far-target run."""

    q_lower: list[np.ndarray]
    q_upper: list[np.ndarray]
    q: list[list[np.ndarray]] = field(default_factory=list)  # after each step
    dq: list[list[np.ndarray]] = field(default_factory=list)
    rcm_error_m: list[list[float]] = field(default_factory=list)  # at each step's input
    ok: list[bool] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)


def _far_targets(T_start: list[pin.SE3]) -> list[TargetSample]:
    """Targets ~0.7 m away from the start poses and turned by 2.5 rad."""
    left = pin.SE3(T_start[0].rotation @ pin.exp3(np.array([2.5, 0.0, 0.0])),
                   np.array([-0.3, 0.4, -0.5]))
    right = pin.SE3(T_start[1].rotation @ pin.exp3(np.array([0.0, 2.5, 0.5])),
                    np.array([0.5, -0.4, -0.4]))
    return [TargetSample(T, np.zeros(6)) for T in (left, right)]


def _run_closed_loop(n_cycles: int, **task_overrides: float) -> ClosedLoop:
    """Drive ``controller.step`` of the teleop scene towards unreachable targets."""
    scenario = load_scenario(scenario_path("teleop"))
    if task_overrides:
        scenario = replace(scenario, tasks=replace(scenario.tasks, **task_overrides))
    scene = build_scene(scenario)
    ctl = scene.controller
    targets = _far_targets([tr.sample(0.0).T_world_target for tr in scene.trajectories])
    obstacles = scene.obstacle_samples(0.0)
    rec = ClosedLoop([a.q_lower[:PANDA_DRIVEN].copy() for a in scene.arms],
                     [a.q_upper[:PANDA_DRIVEN].copy() for a in scene.arms])
    q = [qi.copy() for qi in scene.q0]
    for _ in range(n_cycles):
        res = ctl.step(q, targets, obstacles)
        q = ctl.integrate(q, res.dq)
        rec.q.append([qi.copy() for qi in q])
        rec.dq.append([d.copy() for d in res.dq])
        rec.rcm_error_m.append([a.rcm_error_m for a in res.arms])
        rec.ok.append(res.ok)
        if not res.ok:
            rec.messages.append(res.message)
    # The error of the last integrated state.
    final = ctl.step(q, targets, obstacles)
    rec.rcm_error_m.append([a.rcm_error_m for a in final.arms])
    return rec


@pytest.fixture(scope="module")
def closed_loop() -> ClosedLoop:
    """2000 cycles with the shipped gains and rate caps (5 cm/s, 1 rad/s)."""
    return _run_closed_loop(N_CYCLES)


@pytest.fixture(scope="module")
def closed_loop_fast() -> ClosedLoop:
    """300 cycles with ten times the tracking rate caps (0.5 m/s, 5 rad/s): the
    velocity limits saturate at once."""
    return _run_closed_loop(300, tracking_max_linear_m_s=0.5, tracking_max_angular_rad_s=5.0)


@pytest.fixture(params=["shipped-caps", "fast-caps"])
def any_loop(request: pytest.FixtureRequest, closed_loop: ClosedLoop,
             closed_loop_fast: ClosedLoop) -> ClosedLoop:
    return closed_loop if request.param == "shipped-caps" else closed_loop_fast


def test_closed_loop_joints_within_limits(any_loop: ClosedLoop) -> None:
    """After every step every driven joint lies in ``[q_lower, q_upper]`` (exactly)."""
    for k, q in enumerate(any_loop.q):
        for i, qi in enumerate(q):
            d = qi[:PANDA_DRIVEN]
            below = np.flatnonzero(d < any_loop.q_lower[i])
            above = np.flatnonzero(d > any_loop.q_upper[i])
            assert below.size == 0 and above.size == 0, (
                f"step {k}, arm {i}: joints {below.tolist()} below / {above.tolist()} above")


def test_closed_loop_finite(any_loop: ClosedLoop) -> None:
    """No NaN or inf in any joint position or velocity."""
    assert all(np.all(np.isfinite(qi)) for q in any_loop.q for qi in q)
    assert all(np.all(np.isfinite(d)) for dq in any_loop.dq for d in dq)


def test_closed_loop_rcm_held(any_loop: ClosedLoop) -> None:
    """The shaft stays through the trocar (RCM error < 0.1 mm) the whole time."""
    worst = float(np.max(any_loop.rcm_error_m))
    assert worst < RCM_TOL_M, f"RCM error reached {worst:.3e} m"


def test_closed_loop_reaches_limits(closed_loop: ClosedLoop) -> None:
    """The run does exercise the limits: some driven joint gets within 1 mrad of one."""
    margin = min(
        float(np.min(np.minimum(qi[:PANDA_DRIVEN] - closed_loop.q_lower[i],
                                closed_loop.q_upper[i] - qi[:PANDA_DRIVEN])))
        for q in closed_loop.q for i, qi in enumerate(q))
    assert margin < 1e-3


def _assert_no_failed_cycle(loop: ClosedLoop) -> None:
    n_failed = len(loop.ok) - int(np.sum(loop.ok))
    first = loop.ok.index(False) if n_failed else None
    assert n_failed == 0, (f"{n_failed}/{len(loop.ok)} cycles failed, first at cycle "
                           f"{first}: {loop.messages[:1]}")


def test_closed_loop_solver_never_fails(closed_loop: ClosedLoop) -> None:
    """No cycle of the far-target run (shipped caps) has a failed QP level."""
    _assert_no_failed_cycle(closed_loop)


def test_closed_loop_solver_never_fails_fast_caps(closed_loop_fast: ClosedLoop) -> None:
    """No cycle of the far-target run with 10x rate caps has a failed QP level.

    Regression: before 6dadb9e a level misreported infeasible made the controller
    return dq = 0, the state stayed put and every later cycle failed the same way
    (290 of 300 cycles failed, frozen from cycle 10).
    """
    _assert_no_failed_cycle(closed_loop_fast)


# --------------------------------------------------- joint_velocity_bounds alone
N_JOINTS = 9
Q_LOWER = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973, -1.3963,
                    -1.3963])
Q_UPPER = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973, 1.3963, 1.3963])
V_MAX = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61, 3.0, 3.0])


def _inside_samples(rng: np.random.Generator, n: int) -> np.ndarray:
    """Joint positions inside the limits: uniform, and on or within 1e-9 rad of a limit."""
    q = rng.uniform(Q_LOWER, Q_UPPER, size=(n, N_JOINTS))
    gap = rng.choice([0.0, 1e-15, 1e-12, 1e-9], size=q.shape)
    pick = rng.integers(0, 3, size=q.shape)  # 0: uniform, 1: near lower, 2: near upper
    return np.where(pick == 1, Q_LOWER + gap, np.where(pick == 2, Q_UPPER - gap, q))


@pytest.mark.parametrize("gain", [0.1, 0.5, 1.0])
@pytest.mark.parametrize("dt", [1e-3, 1e-2])
def test_bounds_inside_limits_contain_zero(gain: float, dt: float) -> None:
    """Inside the limits (on them included): ``-v_max <= lower <= 0 <= upper <= v_max``,
    so holding still is always admissible."""
    rng = np.random.default_rng(11)
    q = _inside_samples(rng, 2000)
    lower, upper = joint_velocity_bounds(q, Q_LOWER, Q_UPPER, V_MAX, dt, gain)
    assert np.all(lower >= -V_MAX) and np.all(upper <= V_MAX)
    bad = np.argwhere((lower > 0.0) | (upper < 0.0))
    assert bad.size == 0, (f"{len(bad)} joints inside their limits with 0 outside the "
                           f"bounds, e.g. q={q[tuple(bad[0])]!r}: "
                           f"[{lower[tuple(bad[0])]!r}, {upper[tuple(bad[0])]!r}]")


def test_bounds_at_the_limit_vanish_towards_it() -> None:
    """On a limit the bound towards it is zero (to 1e-9 rad/s) and the other is ``v_max``."""
    lower, upper = joint_velocity_bounds(Q_LOWER.copy(), Q_LOWER, Q_UPPER, V_MAX, 1e-3, 0.5)
    assert np.all(np.abs(lower) <= 1e-9) and np.all(lower <= 0.0)
    np.testing.assert_array_equal(upper, V_MAX)
    lower, upper = joint_velocity_bounds(Q_UPPER.copy(), Q_LOWER, Q_UPPER, V_MAX, 1e-3, 0.5)
    assert np.all(np.abs(upper) <= 1e-9) and np.all(upper >= 0.0)
    np.testing.assert_array_equal(lower, -V_MAX)


@pytest.mark.parametrize("side", ["below", "above"])
def test_bounds_far_outside_return_at_the_velocity_limit(side: str) -> None:
    """Far outside (the position bound asks more than ``v_max``): eq. 17's midpoint of
    the position bound and the velocity limit would exceed ``v_max``; both bounds sit
    at the velocity limit instead, pointing back in (the velocity limit is hard)."""
    dt, gain = 1e-3, 0.5
    rng = np.random.default_rng(12)
    excess = rng.uniform(0.01, 0.2, N_JOINTS)  # >> v_max dt / gain ~ 6 mrad
    q = Q_LOWER - excess if side == "below" else Q_UPPER + excess
    lower, upper = joint_velocity_bounds(q, Q_LOWER, Q_UPPER, V_MAX, dt, gain)
    np.testing.assert_array_equal(lower, upper)
    np.testing.assert_array_equal(lower, V_MAX if side == "below" else -V_MAX)


@pytest.mark.parametrize("offset_rad", [1.0, 1e3, -1e3, 1e300, -1e300])
def test_no_state_asks_more_than_the_velocity_limit(offset_rad: float) -> None:
    """However far outside (a corrupted or hostile state), the box stays within
    ``[-v_max, v_max]`` (the paper's midpoint gave 2.5e5 rad/s at 1000 rad off)."""
    for dt in (1e-4, 1e-3, 2e-2):
        for gain in (0.1, 1.0):
            q = 0.5 * (Q_LOWER + Q_UPPER) + offset_rad
            lower, upper = joint_velocity_bounds(q, Q_LOWER, Q_UPPER, V_MAX, dt, gain)
            assert np.all(np.abs(lower) <= V_MAX) and np.all(np.abs(upper) <= V_MAX)
            assert np.all(lower <= upper)
            np.testing.assert_array_equal(lower, -np.sign(offset_rad) * V_MAX)


def test_bounds_slightly_outside_push_back() -> None:
    """Just outside (within ``v_max dt / gain``): no relaxation is needed; the box
    excludes 0 and every velocity in it moves the joint back towards its range."""
    dt, gain = 1e-3, 0.5
    q = Q_LOWER - 1e-4
    lower, upper = joint_velocity_bounds(q, Q_LOWER, Q_UPPER, V_MAX, dt, gain)
    np.testing.assert_allclose(lower, gain * 1e-4 / dt, rtol=1e-9)
    np.testing.assert_array_equal(upper, V_MAX)
    assert np.all(lower > 0.0)


@pytest.mark.parametrize("v_scale", [1.0, 1e6], ids=["v_max", "no-velocity-limit"])
@pytest.mark.parametrize("gain", [0.1, 0.5, 0.9, 0.999, 1.0])
@pytest.mark.parametrize("dt", [1e-3, 4e-3])
def test_one_euler_step_never_crosses_a_limit(gain: float, dt: float, v_scale: float) -> None:
    """From inside, ``q + dq dt`` stays in the limits for any ``dq`` in the bounds
    (both bounds and random points between them), with no tolerance.  With the
    velocity limit scaled out of the way the position bound is active for every
    joint, also far from the limit, where rounding is largest.

    Regression: before 5e1345c, with ``gain = 1`` ``q + ((q_upper - q) / dt) dt``
    rounded to 1-2 ulp (~1e-15 rad) beyond the limit in up to 15 % of the joints.
    """
    rng = np.random.default_rng(13)
    q = rng.uniform(Q_LOWER, Q_UPPER, size=(2000, N_JOINTS))
    # Many joints close to a limit, where the position bound is the active one.
    near = rng.random(q.shape) < 0.5
    side = rng.random(q.shape) < 0.5
    gap = rng.uniform(0.0, 1e-3, q.shape)
    q = np.where(near & side, Q_LOWER + gap, np.where(near, Q_UPPER - gap, q))
    lower, upper = joint_velocity_bounds(q, Q_LOWER, Q_UPPER, v_scale * V_MAX, dt, gain)
    for dq in (lower, upper, lower + rng.random(q.shape) * (upper - lower)):
        q_next = q + dq * dt
        assert np.all(q_next >= Q_LOWER), float(np.min(q_next - Q_LOWER))
        assert np.all(q_next <= Q_UPPER), float(np.max(q_next - Q_UPPER))
