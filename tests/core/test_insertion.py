"""Insertion limits: the trocar stays on the shaft between the flange and the wrist."""

from __future__ import annotations

import functools

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.limits.insertion import (
    ARC_TOL_M,
    INFLUENCE_M,
    LINEAR_MARGIN_M,
    STEP_TOL_M,
    insertion_rows_into,
    insertion_screen,
    insertion_step_fraction,
    trocar_arc_jacobian,
    trocar_arc_length,
)
from app.model.state import ArmState
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from app.scenario.trajectory import TargetSample
from app.tasks.base import INACTIVE_BOUND
from tests.support import PANDA_DRIVEN, random_configuration, scenario_path


def test_arc_length_jacobian_matches_finite_differences() -> None:
    """``d sigma / dq`` against central differences at seeded random configurations."""
    scene = build_scene(load_scenario(scenario_path("case1_tracking")))
    arm = scene.arms[0]
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    state = ArmState(arm)
    rng = np.random.default_rng(11)
    h = 1e-6
    for _ in range(10):
        q = random_configuration(arm, rng)
        state.update(q)
        J = trocar_arc_jacobian(state, trocar)
        fd = np.zeros(PANDA_DRIVEN)
        for j in range(PANDA_DRIVEN):
            dq = np.zeros(arm.nq)
            dq[j] = h
            state.update(q + dq)
            plus = trocar_arc_length(state, trocar)
            state.update(q - dq)
            minus = trocar_arc_length(state, trocar)
            fd[j] = (plus - minus) / (2 * h)
        state.update(q)
        np.testing.assert_allclose(J, fd, atol=1e-6 * max(1.0, np.abs(fd).max()))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), scale_rad_s=st.sampled_from([0.0, 0.1, 1.0, 30.0]),
       window=st.sampled_from([(0.03, 0.27), (0.1, 0.12), (0.2, 0.2), (0.3, 0.01)]),
       dt_s=st.sampled_from([1e-4, 1e-3, 2e-2]), screen=st.booleans())
def test_screen_flags_exactly_the_arms_the_plain_rule_flags(
        seed: int, scale_rad_s: float, window: tuple[float, float], dt_s: float,
        screen: bool) -> None:
    """The controller's screen of a step (all arms in one call, mixed arm models)
    against the rule written per arm with the state's own shaft: every trocar's arc
    length, and which steps go to the exact check (near a bound and outside it or,
    by the linear prediction, within the margin of one); bound windows include an
    empty and a crossed one."""
    ctl = _mixed_scene().controller
    cfg = ctl.config
    rng = np.random.default_rng(seed)
    q = [random_configuration(arm, rng) for arm in ctl.arms]
    ctl.update_kinematics(q)
    dq = rng.normal(0.0, scale_rad_s, ctl.n)
    lo, hi = window
    sigma, check = np.full(ctl.n_arms, np.nan), np.zeros(ctl.n_arms, dtype=np.bool_)
    n_check = insertion_screen(cfg.R_shaft, cfg.p_shaft_m, cfg.J_shaft, cfg.trocars_m,
                               cfg.columns.col0, cfg.columns.ncol, dq, dt_s, screen, lo, hi,
                               INFLUENCE_M, LINEAR_MARGIN_M, sigma, check)
    assert n_check == int(check.sum())
    for i, (state, trocar) in enumerate(zip(ctl.states, cfg.trocars_m, strict=True)):
        s_i = trocar_arc_length(state, trocar)
        assert abs(sigma[i] - s_i) <= 1e-15
        near = not (lo + INFLUENCE_M < s_i < hi - INFLUENCE_M)
        predicted = s_i + dt_s * float(trocar_arc_jacobian(state, trocar)
                                       @ dq[ctl.columns.block(i)])
        inside = lo <= s_i <= hi and lo + LINEAR_MARGIN_M < predicted < hi - LINEAR_MARGIN_M
        if abs(predicted - lo - LINEAR_MARGIN_M) > 1e-12 and abs(
                hi - LINEAR_MARGIN_M - predicted) > 1e-12:  # not on a threshold
            assert check[i] == (screen and near and not inside), (i, s_i, predicted)


_MIXED: list = []


def _mixed_scene():  # type: ignore[no-untyped-def]
    """Two Panda arms and a UR5 arm (their driven columns differ in number)."""
    if not _MIXED:
        _MIXED.append(build_scene(load_scenario(scenario_path("mixed_arms"))))
    return _MIXED[0]


def _bisected_fraction(probe: ArmState, q: np.ndarray, step_rad: np.ndarray,
                       trocar: np.ndarray, lo: float, hi: float) -> float:
    """The largest fraction of ``step_rad`` inside ``[lo, hi]``, by 50 bisections."""
    n = step_rad.size

    def inside(a: float) -> bool:
        qa = q.copy()
        qa[:n] += a * step_rad
        probe.update(qa)
        return lo <= trocar_arc_length(probe, trocar) <= hi

    if inside(1.0):
        return 1.0
    good, bad = 0.0, 1.0
    for _ in range(50):
        mid = 0.5 * (good + bad)
        good, bad = (mid, bad) if inside(mid) else (good, mid)
    return good


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), step_rad=st.sampled_from([1e-4, 1e-3, 5e-3, 5e-2]),
       place=st.sampled_from(["inside", "at", "outside", "on_tolerance", "beyond"]),
       upper=st.booleans())
def test_the_step_check_finds_the_largest_fraction_inside_the_bounds(
        seed: int, step_rad: float, place: str, upper: bool) -> None:
    """:func:`insertion_step_fraction` at random configurations, with a bound placed
    just inside, at or just outside the trocar's arc length, with the trocar exactly on
    the bound's tolerance (where a scaled step leaves it) or beyond it, and random
    steps (a grazing step among them): the fraction it returns keeps the trocar within
    the bounds (or no farther out), and is the largest such (50 bisections are the
    reference): within 1e-7 of the step, or within ARC_TOL_M of the reference's arc
    length where the arc length hardly changes along the step.  It takes at most 7
    probes of the kinematics (bisection took 31)."""
    scene = _case1_scene()
    arm = scene.arms[0]
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    rng = np.random.default_rng(seed)
    q = random_configuration(arm, rng)
    probe = ArmState(arm)
    probe.update(q)
    sigma = trocar_arc_length(probe, trocar)
    J = trocar_arc_jacobian(probe, trocar)
    dq = rng.normal(size=PANDA_DRIVEN)
    if rng.random() < 0.3:  # grazing: no first-order motion along the shaft
        dq -= J * (J @ dq) / (J @ J)
    dq *= step_rad / np.abs(dq).max()
    offset = {"inside": 2e-7, "at": 0.0, "outside": -2e-7, "on_tolerance": -STEP_TOL_M,
              "beyond": -1e-4}[place]
    if upper:
        lo_b, hi_b = sigma - 0.1, sigma + offset
    else:
        lo_b, hi_b = sigma - offset, sigma + 0.1
    probes = [0]
    update = probe.update

    def counted(qa: np.ndarray) -> None:
        probes[0] += 1
        update(qa)

    probe.update = counted  # type: ignore[method-assign]
    a = insertion_step_fraction(probe, q, dq, 1.0, trocar, sigma, lo_b, hi_b)
    del probe.update
    assert probes[0] <= 7, probes[0]
    lo = min(lo_b - STEP_TOL_M, sigma)
    hi = max(hi_b + STEP_TOL_M, sigma)
    assert 0.0 <= a <= 1.0
    sigma_a = _arc_after(probe, q, a * dq, trocar)
    assert lo <= sigma_a <= hi
    reference = _bisected_fraction(probe, q, dq, trocar, lo, hi)
    if reference == 1.0:
        assert a == 1.0
    else:  # as far along as the reference, to its precision or to ARC_TOL_M
        assert a <= reference + 1e-9, (a, reference)
        sigma_ref = _arc_after(probe, q, reference * dq, trocar)
        assert (reference - a <= 1e-7 or abs(sigma_ref - sigma_a) <= 2 * ARC_TOL_M), (
            a, reference, sigma_ref - sigma_a)


def _arc_after(probe: ArmState, q: np.ndarray, step_rad: np.ndarray,
               trocar: np.ndarray) -> float:
    qa = q.copy()
    qa[:step_rad.size] += step_rad
    probe.update(qa)
    return trocar_arc_length(probe, trocar)


@functools.cache
def _case1_scene():  # type: ignore[no-untyped-def]
    return build_scene(load_scenario(scenario_path("case1_tracking")))


def test_rows_inactive_in_the_middle_and_active_near_a_bound() -> None:
    """Far from both bounds the rows are infinite; near the upper one only it binds."""
    scene = build_scene(load_scenario(scenario_path("case1_tracking")))
    st = scene.controller.states[0]
    st.update(scene.q0[0])
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    sigma = trocar_arc_length(st, trocar)
    assert 0.05 < sigma < 0.25
    n = st.J_shaft_lwa.shape[1]

    def rows(sigma_max_m: float) -> tuple[np.ndarray, np.ndarray]:
        C, d = np.full((2, n), np.nan), np.full(2, np.nan)
        insertion_rows_into(st.shaft_axis, st.shaft_origin, st.J_shaft_lwa, trocar, 0.03,
                            sigma_max_m, 20.0, INFLUENCE_M, INACTIVE_BOUND, C, d)
        return C, d

    _, d = rows(0.27)
    assert np.all(d == INACTIVE_BOUND)
    C, d = rows(sigma + 0.01)
    assert d[0] == INACTIVE_BOUND and abs(d[1] - 20.0 * 0.01) < 1e-12
    np.testing.assert_array_equal(C[0], -C[1])
    np.testing.assert_array_equal(C[1], trocar_arc_jacobian(st, trocar))


def test_deep_target_cannot_push_the_flange_into_the_body() -> None:
    """A target 0.3 m deeper than the start: the tool follows until the trocar is
    ``shaft_trocar_min_m`` from the tool base (deepest insertion) and stops there."""
    scene = build_scene(load_scenario(scenario_path("teleop")))
    ctl = scene.controller
    q = [qi.copy() for qi in scene.q0]
    T0 = [tr.sample(0.0).T_world_target for tr in scene.trajectories]
    deep = pin.SE3(T0[0].rotation, T0[0].translation + 0.3 * T0[0].rotation[:, 2])
    targets = [TargetSample(deep, np.zeros(6)), TargetSample(T0[1], np.zeros(6))]
    trocar = np.array(scene.scenario.arms[0].trocar_m)
    obstacles = scene.obstacle_samples(0.0)
    sigma_min = scene.scenario.tasks.shaft_trocar_min_m
    sigmas = []
    for _ in range(4000):
        res = ctl.step(q, targets, obstacles)
        assert res.ok, res.message
        q = ctl.integrate(q, res.dq)
        ctl.update_kinematics(q)
        sigmas.append(trocar_arc_length(ctl.states[0], trocar))
        assert res.arms[0].rcm_error_m < 1e-4
    assert min(sigmas) >= sigma_min - 1e-4
    assert sigmas[-1] < sigma_min + 5e-3  # it did go as deep as allowed


# ------------------------------------------------------------------ kept bounds
PAST_TOL_M = 5e-5
"""The bound may be passed by at most this [m] (the issue's 0.05 mm); the step check
keeps it to 1 um."""
_SCENES: dict[tuple[str, float], object] = {}


def _scene(name: str, dt_s: float):  # type: ignore[no-untyped-def]
    key = (name, dt_s)
    if key not in _SCENES:
        _SCENES[key] = build_scene(load_scenario(scenario_path(name), [f"scenario.dt_s={dt_s}"]))
    return _SCENES[key]


def _drive(scene, arm: int, offset_tool: np.ndarray, seconds: float  # type: ignore[no-untyped-def]
           ) -> tuple[float, float, float]:
    """Move arm ``arm``'s target by ``offset_tool`` (tool frame [m]) over half of
    ``seconds``, hold it for the rest; returns the worst pass of a bound [m], the worst
    RCM error [m] and the closest approach to the retraction bound [m]."""
    ctl, sc = scene.controller, scene.scenario
    dt = sc.dt_s
    lo, hi = sc.tasks.shaft_trocar_min_m, sc.tasks.shaft_trocar_max_m
    q = [qi.copy() for qi in scene.q0]
    T0 = [tr.sample(0.0).T_world_target for tr in scene.trajectories]
    trocars = [np.array(a.trocar_m) for a in sc.arms]
    obstacles = scene.obstacle_samples(0.0)
    steps = int(round(seconds / dt))
    worst_past = worst_rcm = 0.0
    nearest_hi = np.inf
    for k in range(steps + 1):
        a = min(1.0, k / (0.5 * steps))
        T = T0[arm]
        goal = pin.SE3(T.rotation, T.translation + a * (T.rotation @ offset_tool))
        targets = [TargetSample(goal if i == arm else Ti, np.zeros(6)) for i, Ti in enumerate(T0)]
        res = ctl.step(q, targets, obstacles)
        assert res.ok, res.message
        for i, state in enumerate(ctl.states):
            s = trocar_arc_length(state, trocars[i])
            worst_past = max(worst_past, lo - s, s - hi)
            nearest_hi = min(nearest_hi, hi - s) if i == arm else nearest_hi
        worst_rcm = max(worst_rcm, max(r.rcm_error_m for r in res.arms))
        q = ctl.integrate(q, res.dq)
    return worst_past, worst_rcm, nearest_hi


def test_a_target_pulled_out_through_the_trocar_stops_the_tool_at_the_bound() -> None:
    """The left target 0.3 m out along the shaft: the wrist comes to the trocar and
    stops there, within 1 um (it went 0.03-0.08 mm past before the step check)."""
    scene = _scene("teleop", 0.005)
    past, rcm, nearest = _drive(scene, 0, np.array([0.0, 0.0, -0.3]), 3.0)
    assert past <= 2e-6, past
    assert nearest < 1e-4  # it did retract as far as allowed
    assert rcm < 1e-4


@pytest.mark.slow
@settings(max_examples=14, deadline=None, derandomize=True)
@given(name=st.sampled_from(["teleop", "mixed_arms", "three_arms"]),
       dt_s=st.sampled_from([0.0002, 0.001, 0.005, 0.02]),
       along=st.floats(-0.35, 0.35), lateral=st.tuples(st.floats(-0.04, 0.04),
                                                      st.floats(-0.04, 0.04)),
       arm=st.integers(0, 2))
def test_no_target_path_passes_an_insertion_bound(name: str, dt_s: float, along: float,
                                                  lateral: tuple[float, float],
                                                  arm: int) -> None:
    """Target paths through and beside the trocar (along the shaft, in or out, with a
    lateral offset) in the live scenes, a UR5 arm among them, at accepted periods."""
    scene = _scene(name, dt_s)
    arm = arm % len(scene.arms)
    past, rcm, _ = _drive(scene, arm, np.array([lateral[0], lateral[1], along]), 1.2)
    assert past <= PAST_TOL_M, (past, name, dt_s)
    assert rcm < 1e-4
