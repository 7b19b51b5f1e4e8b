"""The compiled HQP building blocks against straightforward numpy references."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.hqp import HierarchicalQP, LevelSpec, dense, kernels, projector, qp_solvers


def _spd(rng: np.random.Generator, n: int, damping: float) -> np.ndarray:
    A = rng.normal(size=(n // 2, n))  # rank deficient before the damping
    return A.T @ A + damping * np.eye(n)


@pytest.mark.parametrize("damping", [1e-6, 1e-2, 1.0])
def test_cholesky_solve_matches_numpy(damping: float) -> None:
    rng = np.random.default_rng(1)
    for _ in range(20):
        G = _spd(rng, 18, damping)
        b = rng.normal(size=18)
        x = np.empty(18)
        assert dense.cholesky_solve(G.copy(), b, x)
        ref = np.linalg.solve(G, b)
        assert np.allclose(x, ref, rtol=1e-6, atol=1e-9 / damping)
        assert np.allclose(G @ x, b, atol=1e-8)


@pytest.mark.parametrize("G", [np.diag([1.0, -1.0]), np.zeros((2, 2)),
                               np.array([[np.nan, 0.0], [0.0, 1.0]])])
def test_cholesky_solve_refuses_indefinite_or_nan(G: np.ndarray) -> None:
    assert not dense.cholesky_solve(G.copy(), np.ones(2), np.empty(2))


def _rank_deficient_rows(rng: np.random.Generator, m: int, n: int, rank: int) -> np.ndarray:
    return rng.normal(size=(m, rank)) @ rng.normal(size=(rank, n))


@pytest.mark.parametrize(("m", "rank"), [(4, 4), (6, 3), (27, 9), (27, 18), (30, 18), (5, 0)])
def test_project_out_leaves_an_orthogonal_projector(m: int, rank: int) -> None:
    """From a projector ``N``, removing the rows' span leaves a projector that
    annihilates the rows, and the rank found is the true rank."""
    n = 18
    rng = np.random.default_rng(m * 100 + rank)
    # Start from a non-trivial projector: remove 3 random directions.
    N = np.eye(n)
    rows3 = rng.normal(size=(3, n))
    projector.project_out(N, rows3, rows3, np.arange(3), 1e-10)
    A = _rank_deficient_rows(rng, m, n, rank) if rank else np.zeros((m, n))
    AN = A @ N
    found = projector.project_out(N, AN, A, np.arange(m), 1e-10)
    assert found == min(rank, n - 3)
    assert np.allclose(N, N.T, atol=1e-12)
    assert np.allclose(N @ N, N, atol=1e-10)
    assert np.allclose(AN @ N, 0.0, atol=1e-9 * max(1.0, np.abs(AN).max()))
    assert round(float(np.trace(N))) == n - 3 - found


def _block_rows(rng: np.random.Generator, widths: list[int], rows_per_arm: int,
                coupled: int) -> np.ndarray:
    """Rows of one-arm tasks (zero outside their arm's columns) and ``coupled`` rows
    over two arms (a tool-tool pair), as the cascade's levels have them."""
    n = sum(widths)
    starts = np.concatenate([[0], np.cumsum(widths)])
    out = []
    for a, w in enumerate(widths):
        for _ in range(rows_per_arm):
            row = np.zeros(n)
            row[starts[a]:starts[a] + w] = rng.normal(size=w)
            out.append(row)
    for _ in range(coupled if len(widths) > 1 else 0):
        a, b = rng.choice(len(widths), 2, replace=False)
        row = np.zeros(n)
        row[starts[a]:starts[a + 1]] = rng.normal(size=widths[a])
        row[starts[b]:starts[b + 1]] = rng.normal(size=widths[b])
        out.append(row)
    return np.array(out).reshape(-1, n)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), widths=st.lists(st.integers(6, 9), min_size=1,
                                                        max_size=3),
       rows_per_arm=st.integers(1, 6), coupled=st.integers(0, 2))
def test_the_kernels_skip_exact_zeros_of_one_arm_rows_and_match_numpy(
        seed: int, widths: list[int], rows_per_arm: int, coupled: int) -> None:
    """Rows that are zero outside one arm's columns (the kernels skip those exact
    zeros): the weighted rows, the normal equations, the Cholesky solve and the
    projector match dense numpy, and the projector's blocks stay uncoupled unless a
    coupled row was projected out."""
    rng = np.random.default_rng(seed)
    n = sum(widths)
    N = np.eye(n)
    hi = _block_rows(rng, widths, 2, 0)  # a higher level: N block diagonal after it
    projector.project_out(N, hi, hi, np.arange(hi.shape[0]), 1e-10)
    A = _block_rows(rng, widths, rows_per_arm, coupled)
    m = A.shape[0]
    active = np.ones(m, np.bool_)
    active[rng.random(m) < 0.2] = False
    A[~active] = 0.0
    AN = np.empty((m, n))
    dense.weighted_rows(A, N, False, 0, m, active, AN)
    np.testing.assert_allclose(AN, A @ N, atol=1e-13)
    r = rng.normal(size=m)
    dq = 0.1 * rng.normal(size=n)
    G, rhs = np.empty((n, n)), np.empty(n)
    dense.normal_equations(A, r, 0, m, active, AN, dq, 1e-6, G, rhs)
    ref_G = AN.T @ AN + 1e-6 * np.eye(n)
    np.testing.assert_allclose(G, ref_G, atol=1e-12)
    np.testing.assert_allclose(rhs, AN.T @ (r - A @ dq), atol=1e-12)
    z = np.empty(n)
    assert dense.cholesky_solve(G.copy(), rhs, z)
    np.testing.assert_allclose(ref_G @ z, rhs, atol=1e-8 * (1.0 + np.abs(z).max()))
    rows = np.flatnonzero(active)
    found = projector.project_out(N, AN, A, rows, 1e-10)
    assert found == np.linalg.matrix_rank(np.vstack([hi, A[rows]])) - hi.shape[0]
    assert np.allclose(N, N.T, atol=1e-12) and np.allclose(N @ N, N, atol=1e-10)
    assert np.allclose(A[rows] @ N, 0.0, atol=1e-9)
    if coupled == 0 or len(widths) == 1:
        starts = np.concatenate([[0], np.cumsum(widths)])
        for a in range(len(widths)):
            for b in range(len(widths)):
                if a != b:
                    assert not N[starts[a]:starts[a + 1], starts[b]:starts[b + 1]].any()


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), widths=st.lists(st.integers(6, 9), min_size=1,
                                                        max_size=3),
       coupled=st.integers(0, 2), identity=st.booleans(), own=st.integers(0, 4))
def test_a_levels_qp_rows_are_the_dot_products_to_the_last_bit(
        seed: int, widths: list[int], coupled: int, identity: bool, own: int) -> None:
    """``level_qp``'s constraint rows ``C N`` (it skips a row's exact zeros and copies
    under the identity) are the plain dot products over ``k`` in order, bit for bit:
    the answers do not depend on the shortcut.  Signed zeros included."""
    rng = np.random.default_rng(seed)
    n = sum(widths)
    N = np.eye(n)
    if not identity:
        hi = _block_rows(rng, widths, 2, coupled)
        projector.project_out(N, hi, hi, np.arange(hi.shape[0]), 1e-10)
    C_all = _block_rows(rng, widths, 3, coupled)
    C_all[rng.random(C_all.shape) < 0.1] = -0.0  # signed zeros inside the blocks
    i_total = C_all.shape[0]
    i0 = min(own, i_total)  # kept rows of higher levels before the level's own
    d_all = np.where(rng.random(i_total) < 0.2, 1e300, rng.normal(size=i_total))
    u_all = rng.normal(size=i_total)
    dq = 0.1 * rng.normal(size=n)
    A = _block_rows(rng, widths, 2, 0)
    r = rng.normal(size=A.shape[0])
    active = np.ones(A.shape[0], np.bool_)
    _, _, C, _, up, _ = qp_solvers.level_qp(
        A, r, 0, A.shape[0], active, N, identity, dq, -np.ones(n), np.ones(n), C_all,
        d_all, u_all, i0, i_total, 1e-6, 1e3, 1e-8, 1e300)
    m = i_total - i0
    for q in range(m + i0):
        src = i0 + q if q < m else q - m
        for j in range(n):
            s = 0.0
            for k in range(n):
                s += float(C_all[src, k]) * float(N[k, j])
            got = C[n + q, j]
            assert got == s and math.copysign(1.0, got) == math.copysign(1.0, s), (q, j)
    assert np.array_equal(C[:n, :n], N)


@pytest.mark.parametrize("scale", [1.0, 1e-3, 1e-6])
def test_project_out_takes_a_weak_independent_row(scale: float) -> None:
    """Independence is judged per row, not against the level's largest row: a row
    scaled by a small weight, nearly but not exactly parallel to a strong one, is
    still projected out (a lower level must not move along it)."""
    rng = np.random.default_rng(7)
    strong = rng.normal(size=18)
    weak = strong + 1e-3 * rng.normal(size=18)  # 1e-3 relative: independent
    A = np.vstack([strong, scale * weak])
    N = np.eye(18)
    assert projector.project_out(N, A, A, np.arange(2), 1e-10) == 2
    assert np.abs(A @ N).max() <= 1e-12


def test_project_out_drops_what_a_higher_level_took() -> None:
    """A row already in the span removed by a higher level (its projection is
    round-off) adds no direction, however small its weight."""
    rng = np.random.default_rng(8)
    row = rng.normal(size=18)
    N = np.eye(18)
    projector.project_out(N, row[None, :], row[None, :], np.arange(1), 1e-10)
    for scale in (1.0, 1e-4):
        A = scale * (row + 1e-9 * rng.normal(size=18))[None, :]
        assert projector.project_out(N.copy(), A @ N, A, np.arange(1), 1e-10) == 0


def test_project_out_only_uses_the_listed_rows() -> None:
    rng = np.random.default_rng(3)
    AN = rng.normal(size=(5, 18))
    N = np.eye(18)
    projector.project_out(N, AN, AN, np.array([0, 2]), 1e-10)
    assert np.allclose(AN[[0, 2]] @ N, 0.0, atol=1e-12)
    assert np.abs(AN[[1, 3, 4]] @ N).max() > 0.1


def test_feasible_box_rows_kept_rows_and_nan() -> None:
    lower, upper = -np.ones(3), np.ones(3)
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    d = np.array([0.5, 0.2])
    u = np.array([0.5, 0.2])
    x = np.array([0.4, 0.1, 0.0])
    assert dense.feasible(x, lower, upper, C, d, u, 0, 2, 1e-8)  # own rows
    assert dense.feasible(x, lower, upper, C, d, u, 2, 2, 1e-8)  # kept rows
    assert not dense.feasible(np.array([0.6, 0.0, 0.0]), lower, upper, C, d, u, 0, 2, 1e-8)
    assert not dense.feasible(np.array([0.0, 0.3, 0.0]), lower, upper, C, d, u, 2, 2, 1e-8)
    assert not dense.feasible(np.array([0.0, 0.0, 1.1]), lower, upper, C, d, u, 0, 0, 1e-8)
    assert not dense.feasible(np.array([np.nan, 0.0, 0.0]), lower, upper, C, d, u, 0, 0, 1e-8)
    assert not dense.feasible(np.array([0.0, np.nan, 0.0]), -np.full(3, np.inf),
                                np.full(3, np.inf), C, d, u, 0, 2, 1e-8)


def test_keep_bounds_keeps_the_violation_left_and_inactive_rows() -> None:
    C = np.eye(3)
    d = np.array([0.5, -0.1, 1e20])
    dq = np.array([0.2, 0.3, 5.0])
    u = np.zeros(3)
    kernels.keep_bounds(C, d, dq, u, 0, 3, 1e-7, 1e20)
    assert u[0] == pytest.approx(0.5 + 1e-7)  # satisfied: its own bound
    assert u[1] == pytest.approx(0.3 + 1e-7)  # violated by 0.4: the violation is kept
    assert u[2] == 1e20


def _dispatchers() -> dict[str, object]:
    import importlib
    import pkgutil

    from numba.core.registry import CPUDispatcher

    import app

    found: dict[str, object] = {}
    for info in pkgutil.walk_packages(app.__path__, "app."):
        if info.name.startswith("app.web") or info.name in ("app.__main__",):
            continue
        mod = importlib.import_module(info.name)
        for name, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher):
                found[f"{obj.py_func.__module__}.{name}"] = obj
    return found


def test_no_kernel_compiles_after_the_controller_is_built() -> None:
    """Compiling mid-control stalls the loop for seconds: the controller's
    constructor must have compiled every signature a cycle uses, including the
    iterative-QP path (the bench scene's meeting tools make levels need proxsuite)."""
    from app.scenario import load_scenario
    from app.scenario.scene import build_scene
    from tests.support import scenario_path

    dispatchers = _dispatchers()
    scene = build_scene(load_scenario(scenario_path("bench_worst_case")))
    ctl, sc = scene.controller, scene.scenario
    before = {k: len(d.signatures) for k, d in dispatchers.items()}  # type: ignore[attr-defined]
    q = [qi.copy() for qi in scene.q0]
    qp_levels = 0
    for k in range(min(sc.steps, 4000)):
        t = k * sc.dt_s
        res = ctl.step(q, [tr.sample(t) for tr in scene.trajectories], scene.obstacle_samples(t))
        qp_levels += sum(rep.qp and not rep.skipped for rep in res.levels)
        q = ctl.integrate(q, res.dq)
    after = {k: len(d.signatures) for k, d in dispatchers.items()}  # type: ignore[attr-defined]
    assert qp_levels > 0
    assert after == before, {k: (before[k], after[k]) for k in after if after[k] != before[k]}


_LITERAL_PROBE = """
import json, sys
from numba.core import types
from numba.core.registry import CPUDispatcher
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from tests.core.test_hqp_kernels import _dispatchers
from tests.support import scenario_path
for name in sys.argv[1:]:
    scene = build_scene(load_scenario(scenario_path(name)))
    q = [qi.copy() for qi in scene.q0]
    for k in range(20):
        t = k * scene.scenario.dt_s
        res = scene.controller.step(q, [tr.sample(t) for tr in scene.trajectories],
                                    scene.obstacle_samples(t))
        q = scene.controller.integrate(q, res.dq)
found = _dispatchers()
print(json.dumps({"kernels": sum(bool(d.signatures) for d in found.values()),
                  "literal": {n: [str(s) for s in d.signatures
                                  if any(isinstance(a, types.Literal) for a in s)]
                              for n, d in found.items()}}))
"""


def test_no_kernel_is_compiled_for_a_constant_argument(tmp_path: Path) -> None:
    """A kernel called from another with a constant (``f(t, 16)``, ``g(0, ...)``) is
    typed with that literal and compiled for it alone: one more compile per value at
    every first start (the table readers once compiled 106 times, ~11 s).  Built and
    stepped in a process with an empty numba cache (so every kernel compiles there:
    one loaded from a cache would not show what its callers compiled), scenes of
    every kind of row leave no kernel of the package with a literal-typed signature."""
    import json
    import os
    import subprocess
    import sys

    root = Path(__file__).resolve().parents[2]
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    out = subprocess.run([sys.executable, "-c", _LITERAL_PROBE, "teleop", "anatomy_camera",
                          "case3_dynamic_obstacle"], cwd=root, env=env, capture_output=True,
                         text=True, timeout=900, check=True)
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["kernels"] > 30
    assert not {k: v for k, v in got["literal"].items() if v}, got["literal"]


def test_degenerate_level_recorded_live_is_solved_within_the_relaxed_margin() -> None:
    """A tracking-level QP recorded in live drags (obstacle pushed onto a tool):
    z = 0 is strictly feasible, yet proxsuite and DAQP at the 1e-8 margin both
    reported it infeasible (the cycle was lost).  It must now come back finite,
    within the relaxed margin of every row, and not worse than z = 0."""
    from pathlib import Path

    from app.hqp import HierarchicalQP, LevelSpec
    from app.hqp.level_chain import RELAXED_MARGIN

    data = np.load(Path(__file__).parents[1] / "data" / "degenerate_tracking_qp.npz")
    H, g, C, lo, up = (data[k] for k in ("H", "g", "C", "lo", "up"))
    assert np.all(lo <= 0.0) and np.all(up >= 0.0)  # z = 0 is feasible
    n, m_kept = H.shape[0], C.shape[0] - H.shape[0]
    specs = [LevelSpec("safety", 0, m_kept), LevelSpec("tracking", 27)]
    hqp = HierarchicalQP(n, specs)
    x, status, _ = hqp._solve_qp(1, H, g, C, lo, up)
    assert np.all(np.isfinite(x)), status
    Cx = C @ x
    assert np.all(Cx <= up + RELAXED_MARGIN + 1e-9) and np.all(Cx >= lo - RELAXED_MARGIN - 1e-9)
    assert 0.5 * x @ H @ x + g @ x <= 0.0  # at least as good as keeping z = 0


def _kkt_optimal(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray, up: np.ndarray,
                 x: np.ndarray, tol: float = 1e-7) -> bool:
    """A certificate of optimality: ``x`` is feasible and ``H x + g`` is a nonnegative
    combination of the rows active at ``x`` (upper active: ``-C_i``, lower: ``+C_i``)."""
    Cx = C @ x
    if np.any(Cx > up + tol) or np.any(Cx < lo - tol):
        return False
    # Active: at its bound to round-off (the active set lands on bounds exactly).
    upper = np.flatnonzero((up < 5e19) & (Cx >= up - 1e-11))
    lower = np.flatnonzero((lo > -5e19) & (Cx <= lo + 1e-11))
    A = np.vstack([C[upper], -C[lower]])
    grad = H @ x + g
    if A.shape[0] == 0:
        return float(np.abs(grad).max()) <= tol
    lam = np.linalg.lstsq(A.T, -grad, rcond=None)[0]
    return bool(np.abs(A.T @ lam + grad).max() <= tol and lam.min() >= -tol)


def test_degenerate_deep_levels_recorded_in_a_soak_are_solved_exactly() -> None:
    """Orientation-level QPs recorded in a 3-minute soak (joints pinned at limits,
    a rank-6 projector, flat directions of curvature 1e-6): DAQP, DAQP with
    proximal regularisation, the relaxed margin and proxsuite all refused them.
    The primal active-set fallback must return a KKT-optimal point."""
    from pathlib import Path

    from app.hqp import HierarchicalQP, LevelSpec

    data = np.load(Path(__file__).parents[1] / "data" / "degenerate_orientation_qps.npz")
    k = 0
    while f"H{k}" in data:
        H, g, C, lo, up = (data[f"{key}{k}"] for key in ("H", "g", "C", "lo", "up"))
        n, kept = H.shape[0], C.shape[0] - H.shape[0]
        specs = [LevelSpec("safety", 0, kept), LevelSpec("orientation", 6)]
        x, status, _ = HierarchicalQP(n, specs)._solve_qp(1, H, g, C, lo, up)
        assert status.endswith("SOLVED"), status
        assert _kkt_optimal(H, g, C, lo, up, x), status
        k += 1
    assert k == 4


def test_a_wrong_daqp_success_is_not_taken() -> None:
    """A level from a 20-minute soak of the teleop scene (the orientation level under
    the RCM, the safety rows and the position-first tracking; Hessian condition 4e6,
    the box on a rank-8 projector), on which DAQP with its automatic proximal
    setting has claimed success at a point 2.6 rad/s outside the box.  The cascade
    checks the answer and takes the next method's; the level is solved to a KKT
    point."""
    data = np.load(Path(__file__).parents[1] / "data" / "daqp_wrong_success_level.npz")
    H, g, C, lo, up = (data[k] for k in ("H", "g", "C", "lo", "up"))
    n = H.shape[0]
    specs = [LevelSpec("safety", 0, C.shape[0] - n), LevelSpec("orientation", 6)]
    x, status, _ = HierarchicalQP(n, specs)._solve_qp(1, H, g, C, lo, up)
    assert status.endswith("SOLVED"), status
    assert dense.row_violation(C, lo, up, x) <= 1e-9, status
    assert _kkt_optimal(H, g, C, lo, up, x), status


def test_every_daqp_answer_is_checked_against_its_constraints(monkeypatch: pytest.MonkeyPatch
                                                              ) -> None:
    """Fault injection: DAQP reports success (exit flag 1) with a point outside the
    box on every call.  No such point is taken: each level falls through to the
    primal active set, the cycle is not a failure and the answer is in the box and
    equal to the cascade's with an honest DAQP.  (DAQP is called from a compiled
    kernel; the lie is injected after it, and judged by the same judge it uses,
    which test_daqp_attempt_judges_with_judge_answer ties to it.  The compiled QP
    levels hand such a level back to the chain:
    test_the_compiled_qp_levels_hand_back_what_daqp_does_not_solve.)"""
    from app.hqp import LevelProblem, qp_solvers
    from app.tasks.base import InequalityRows, TaskRows

    rng = np.random.default_rng(11)
    n = 6
    specs = [LevelSpec("high", 2), LevelSpec("low", 0, 4), LevelSpec("lowest", 3)]
    problems = [LevelProblem(TaskRows(rng.normal(size=(2, n)), np.array([0.5, -0.4]),
                                      np.ones(2))),
                LevelProblem(TaskRows(np.zeros((0, n)), np.zeros(0), np.zeros(0)),
                             InequalityRows(rng.normal(size=(4, n)), np.full(4, -0.3))),
                LevelProblem(TaskRows(rng.normal(size=(3, n)), np.ones(3), np.ones(3)))]
    lower, upper = -0.2 * np.ones(n), 0.2 * np.ones(n)
    honest = HierarchicalQP(n, specs).solve(lower, upper, problems)
    real = qp_solvers.daqp_attempt

    def lying(H, g, C, lo, up, lo_d, up_d, x, *rest):  # type: ignore[no-untyped-def]
        feas_tol = rest[-1]
        _, iterations = real(H, g, C, lo, up, lo_d, up_d, x, *rest)
        x += 5.0
        return qp_solvers.judge_answer(1, C, lo, up, x, feas_tol), iterations

    monkeypatch.setattr(qp_solvers, "daqp_attempt", lying)
    chain_only = HierarchicalQP(n, specs)
    chain_only._daqp_in_run = False  # the lie reaches the chain, not the compiled run
    res = chain_only.solve(lower, upper, problems)
    statuses = [lv.status for lv in res.levels]
    assert res.failure == "", statuses
    qp_levels = [s for s, lv in zip(statuses, res.levels, strict=True) if lv.qp]
    assert qp_levels and all(s.startswith("DAQP_WRONG->ACTIVE_SET_SOLVED") for s in qp_levels)
    assert np.all(res.dq >= lower - 1e-12) and np.all(res.dq <= upper + 1e-12)
    np.testing.assert_allclose(res.dq, honest.dq, atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), rank=st.integers(1, 12), pinned=st.integers(0, 8))
def test_primal_active_set_is_optimal_on_projected_boxes(seed: int, rank: int,
                                                         pinned: int) -> None:
    """Random levels of the cascade's shape: box rows through a rank-``rank``
    projector, ``pinned`` joints at a limit (bound 1e-8 on one side), damping 1e-6.
    From ``z = 0`` the primal active set returns a KKT point."""
    from app.hqp.qp_solvers import primal_active_set as _primal_active_set

    rng = np.random.default_rng(seed)
    n = 18
    V = np.linalg.qr(rng.normal(size=(n, rank)))[0]
    N = V @ V.T
    AN = rng.normal(size=(6, n)) @ N
    H = AN.T @ AN + 1e-6 * np.eye(n)
    g = -(AN.T @ rng.normal(size=6))
    lo, up = -rng.uniform(0.1, 3.0, n), rng.uniform(0.1, 3.0, n)
    for j in rng.choice(n, size=pinned, replace=False):
        if rng.random() < 0.5:
            up[j] = 1e-8
        else:
            lo[j] = -1e-8
    x, converged, _ = _primal_active_set(H, g, N, lo, up, np.zeros(n))
    assert converged
    assert _kkt_optimal(H, g, N, lo, up, x)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 12))
def test_box_fraction_is_the_largest_step_that_stays_in_the_box(seed: int, n: int) -> None:
    rng = np.random.default_rng(seed)
    lower, upper = -rng.uniform(0.0, 2.0, n), rng.uniform(0.0, 2.0, n)
    dq = rng.uniform(lower, upper)
    step = rng.normal(0.0, 3.0, n) * (rng.random(n) < 0.8)
    alpha = dense.box_fraction(dq, step, lower, upper)
    assert 0.0 <= alpha <= 1.0
    x = dq + alpha * step
    assert np.all(x >= lower - 1e-12) and np.all(x <= upper + 1e-12)
    if alpha < 1.0:  # a joint reaches its bound: no larger fraction fits
        x = dq + min(1.0, alpha * (1.0 + 1e-6) + 1e-12) * step
        assert np.any(x < lower) or np.any(x > upper)


def test_a_lower_levels_step_out_of_the_box_is_scaled_not_refused() -> None:
    """Fault injection: the solver of the lower level returns three times its answer,
    which leaves the joint-velocity box.  The cascade takes the largest part of the
    step inside the box (reported ``SCALED``), the higher level's rows are kept as
    they were, and the cycle is not a failure."""
    from app.hqp import HierarchicalQP, LevelProblem, LevelSpec
    from app.tasks.base import InequalityRows, TaskRows

    rng = np.random.default_rng(4)
    n = 6
    specs = [LevelSpec("high", 2), LevelSpec("low", 0, 4)]
    A = rng.normal(size=(2, n))
    C = rng.normal(size=(4, n))
    problems = [LevelProblem(TaskRows(A, np.array([0.05, -0.02]), np.ones(2))),
                LevelProblem(TaskRows(np.zeros((0, n)), np.zeros(0), np.zeros(0)),
                             InequalityRows(C, np.full(4, -0.3)))]
    lower, upper = -0.2 * np.ones(n), 0.2 * np.ones(n)
    honest = HierarchicalQP(n, specs).solve(lower, upper, problems)

    class Overshooting(HierarchicalQP):
        def _solve_qp(self, p, H, g, C, lo, up):  # type: ignore[no-untyped-def]
            x, status, it = super()._solve_qp(p, H, g, C, lo, up)
            return 3.0 * x, status, it

    hqp = Overshooting(n, specs)
    res = hqp.solve(lower, upper, problems)
    assert res.failure == ""
    assert any("SCALED" in lv.status for lv in res.levels), [lv.status for lv in res.levels]
    assert np.all(res.dq >= lower - 1e-12) and np.all(res.dq <= upper + 1e-12)
    np.testing.assert_allclose(A @ res.dq, A @ honest.dq, atol=1e-9)


def test_a_spent_cycle_budget_starts_no_iterative_level() -> None:
    """Once the cycle's time budget is spent, no further level QP starts: below the
    hard levels the cascade ends with the levels above (``failure`` names the
    budget), at a hard level it raises.  A negative budget is one spent before the
    cascade starts, whatever the clocks' resolution."""
    from app.hqp import LevelProblem
    from app.hqp.solver import SolverError
    from app.tasks.base import INACTIVE_BOUND, InequalityRows, TaskRows

    rng = np.random.default_rng(7)
    n = 6
    specs = [LevelSpec("a", 2, damping=1e-3), LevelSpec("b", 0, 3, damping=1e-3)]
    lower, upper = -np.ones(n), np.ones(n)

    def problems() -> list[LevelProblem]:
        d = rng.uniform(-0.3, -0.1, 3)  # dq = 0 violates every row: a QP is needed
        d[2] = INACTIVE_BOUND
        # Level a: small rates, so its minimiser is inside the box (no QP there).
        return [LevelProblem(TaskRows(rng.normal(size=(2, n)), 0.01 * rng.normal(size=2),
                                      np.ones(2))),
                LevelProblem(TaskRows(np.zeros((0, n)), np.zeros(0), np.zeros(0)),
                             InequalityRows(np.abs(rng.normal(size=(3, n))), d))]

    spent = HierarchicalQP(n, specs, hard_levels=1, time_budget_s=-1.0)
    fresh = HierarchicalQP(n, specs, hard_levels=1)
    only_a = HierarchicalQP(n, specs[:1])
    stopped = 0
    for _ in range(10):
        probs = problems()
        res = spent.solve(lower, upper, probs)
        full = fresh.solve(lower, upper, probs)
        assert full.failure == ""
        if [r.status for r in full.levels][1] in ("UNCONSTRAINED", "skipped"):
            continue  # no QP was needed: nothing for the budget to stop
        stopped += 1
        assert "time budget" in res.failure and res.levels[-1].status == "FAILED"
        assert np.allclose(res.dq, only_a.solve(lower, upper, probs[:1]).dq, atol=1e-9)
        with pytest.raises(SolverError, match="time budget"):
            HierarchicalQP(n, specs, time_budget_s=-1.0).solve(lower, upper, probs)
    assert stopped >= 5


@settings(max_examples=80, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(3, 12), rank=st.integers(1, 2))
def test_a_scaled_level_takes_the_largest_feasible_part_of_its_step_and_no_qp(
        seed: int, n: int, rank: int) -> None:
    """A ``scaled`` lowest level whose minimiser leaves the box: no QP call, the new
    joint velocity is in the box and on the higher level's kept rows, the higher
    levels' task rows do not move, the level's objective is no worse than keeping
    the higher levels' solution, and no larger fraction of the step is feasible.
    The same level unscaled is solved by the QP and is at least as good."""
    from app.hqp import LevelProblem
    from app.tasks.base import InequalityRows, TaskRows

    rng = np.random.default_rng(seed)
    A_hi = rng.normal(size=(rank, n))
    C = rng.normal(size=(2, n))
    A_lo = rng.normal(size=(2, n))
    lower, upper = -rng.uniform(0.05, 0.3, n), rng.uniform(0.05, 0.3, n)
    problems = [LevelProblem(TaskRows(A_hi, 0.01 * rng.normal(size=rank), np.ones(rank))),
                LevelProblem(TaskRows(np.zeros((0, n)), np.zeros(0), np.zeros(0)),
                             InequalityRows(C, rng.uniform(0.0, 0.05, 2))),
                # A target rate far beyond the box: the minimiser leaves it.
                LevelProblem(TaskRows(A_lo, 50.0 * rng.normal(size=2), np.ones(2)))]

    def specs(scaled: bool) -> list[LevelSpec]:
        return [LevelSpec("hi", rank, damping=1e-6), LevelSpec("safety", 0, 2),
                LevelSpec("lo", 2, damping=1e-4, scaled=scaled)]

    above = HierarchicalQP(n, specs(True)[:2]).solve(lower, upper, problems[:2])
    res = HierarchicalQP(n, specs(True)).solve(lower, upper, problems)
    qp = HierarchicalQP(n, specs(False)).solve(lower, upper, problems)
    assert res.failure == "" and qp.failure == ""
    low = res.levels[-1]
    assert not low.qp
    tol = 1e-9
    assert np.all(res.dq >= lower - tol) and np.all(res.dq <= upper + tol)
    assert np.all(C @ res.dq <= np.maximum(problems[1].inequality.d, C @ above.dq) + 1e-6)
    np.testing.assert_allclose(A_hi @ res.dq, A_hi @ above.dq, atol=1e-7)

    def cost(dq: np.ndarray) -> float:
        r = A_lo @ dq - problems[2].objective.target
        return float(r @ r)

    assert cost(res.dq) <= cost(above.dq) + 1e-12
    if low.status == "UNCONSTRAINED->SCALED":
        # The full minimiser left the feasible set: a slightly longer step would too.
        step = res.dq - above.dq
        longer = above.dq + 1.01 * step if np.abs(step).max() > 1e-9 else None
        if longer is not None:
            outside = (np.any(longer > upper + 1e-12) or np.any(longer < lower - 1e-12)
                       or np.any(C @ longer > np.maximum(problems[1].inequality.d,
                                                         C @ above.dq) + 1e-12))
            assert outside
        assert qp.levels[-1].qp
        # Relative: with a nearly spent null space the costs are ~1e4 and both solvers'
        # rounding is ~1e-10 of that (seed 273, n 3, rank 2: 1.4e-6 apart).
        assert cost(qp.dq) <= cost(res.dq) + 1e-9 * (1.0 + cost(res.dq))


@pytest.mark.parametrize(("overrides", "scaled"),
                         [((), True), (("tasks.manipulability_qp=true",), False)])
def test_the_lowest_level_is_scaled_unless_the_scenario_asks_for_its_qp(
        overrides: tuple[str, ...], scaled: bool) -> None:
    from app.resources import builtin_scenario
    from app.runtime.control_loop import load_scene

    specs = load_scene(builtin_scenario("teleop"), overrides).controller.hqp.specs
    assert specs[-1].name == "manipulability"
    assert specs[-1].scaled is scaled
    assert not any(s.scaled for s in specs[:-1])


def test_the_cycle_budget_leaves_out_garbage_collector_pauses() -> None:
    """A collection that stalls the thread for three budgets inside the cascade does
    not spend the budget: every level is still solved.  (A full collection in a
    large process, near the end of the test suite, once failed a 0.8 ms cycle.)"""
    import gc
    import time

    from app.hqp import LevelProblem
    from app.tasks.base import INACTIVE_BOUND, InequalityRows, TaskRows

    rng = np.random.default_rng(7)
    n = 6
    specs = [LevelSpec("a", 2, damping=1e-3), LevelSpec("b", 0, 3, damping=1e-3)]
    lower, upper = -np.ones(n), np.ones(n)
    budget_s = 0.02
    d = rng.uniform(-0.3, -0.1, 3)  # dq = 0 violates every row: a QP is needed
    d[2] = INACTIVE_BOUND
    probs = [LevelProblem(TaskRows(rng.normal(size=(2, n)), 0.01 * rng.normal(size=2),
                                   np.ones(2))),
             LevelProblem(TaskRows(np.zeros((0, n)), np.zeros(0), np.zeros(0)),
                          InequalityRows(np.abs(rng.normal(size=(3, n))), d))]
    hqp = HierarchicalQP(n, specs, hard_levels=1, time_budget_s=budget_s)
    assert hqp.solve(lower, upper, probs).levels[1].qp  # level b does need a QP
    stalls: list[float] = []

    def stall(phase: str, info: dict) -> None:  # after the solver's own hook
        if phase == "start" and not stalls:
            t0 = time.thread_time()
            while time.thread_time() - t0 < 3 * budget_s:
                pass
            stalls.append(time.thread_time() - t0)

    threshold = gc.get_threshold()
    gc.callbacks.append(stall)
    gc.set_threshold(1)  # the cascade's first allocations start a collection
    try:
        t0 = time.thread_time()
        res = hqp.solve(lower, upper, probs)
        spent_s = time.thread_time() - t0
    finally:
        gc.set_threshold(*threshold)
        gc.callbacks.remove(stall)
    assert stalls and spent_s > 3 * budget_s
    assert res.failure == "", res.failure
    assert [lv.status for lv in res.levels][1] != "FAILED"


def test_stacked_rows_give_the_same_cascade_as_level_by_level_rows(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The live cycle packs the hierarchy's rows in one call (``StackedRows``, the
    levels' rows are views of it).  Under the soak's drags every cycle's cascade is
    the same, to the bit, as with the rows packed level by level, QP levels included."""
    from app.devtools.drag_bench import run_drag_bench
    from app.resources import builtin_scenario

    solve = HierarchicalQP.solve
    refs: dict[int, HierarchicalQP] = {}
    seen = {"cycles": 0, "qp_levels": 0}

    def both(self, lower, upper, problems, stacked=None):  # type: ignore[no-untyped-def]
        res = solve(self, lower, upper, problems, stacked)
        if stacked is not None:
            ref = refs.setdefault(id(self), HierarchicalQP(self.n, self.specs,
                                                           hard_levels=self.hard_levels))
            other = solve(ref, lower, upper, problems)
            assert np.array_equal(res.dq, other.dq)
            assert [lv.status for lv in res.levels] == [lv.status for lv in other.levels]
            assert res.failure == other.failure
            seen["cycles"] += 1
            seen["qp_levels"] += sum(lv.qp for lv in res.levels)
        return res

    monkeypatch.setattr(HierarchicalQP, "solve", both)
    out = run_drag_bench(builtin_scenario("teleop"), 1500, seed=1, warmup=100)
    assert out["failed_solves"] == 0
    assert seen["cycles"] >= 1600 and seen["qp_levels"] >= 100, seen


def test_stacked_rows_of_the_wrong_shape_are_refused() -> None:
    from app.hqp import LevelProblem, StackedRows
    from app.tasks.base import TaskRows

    n = 4
    hqp = HierarchicalQP(n, [LevelSpec("a", 2)])
    prob = [LevelProblem(TaskRows(np.ones((2, n)), np.zeros(2), np.ones(2)))]
    bad = StackedRows(np.ones((3, n)), np.zeros(3), np.ones(3), np.zeros((0, n)), np.zeros(0))
    with pytest.raises(ValueError, match="stacked rows"):
        hqp.solve(-np.ones(n), np.ones(n), prob, bad)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
@pytest.mark.parametrize("with_objective", [False, True])
def test_a_non_finite_joint_velocity_never_leaves_the_cascade(bad: float,
                                                              with_objective: bool) -> None:
    """A NaN or infinite joint-velocity bound (a NaN joint position gives one): the
    cascade raises instead of returning the non-finite velocity, whether or not a
    level needed a QP (the controller then holds the arms still)."""
    from app.errors import SolverError
    from app.hqp import LevelProblem
    from app.tasks.base import TaskRows

    n = 4
    rows = np.eye(n)[:2] if with_objective else np.zeros((0, n))
    problems = [LevelProblem(TaskRows(rows, np.full(rows.shape[0], 0.1),
                                      np.ones(rows.shape[0])))]
    lower, upper = -np.ones(n), np.ones(n)
    lower[1] = upper[1] = bad
    hqp = HierarchicalQP(n, [LevelSpec("only", rows.shape[0], damping=1e-6)],
                         hard_levels=0)
    with pytest.raises(SolverError):
        hqp.solve(lower, upper, problems)
    lower[1], upper[1] = -1.0, 1.0
    assert np.isfinite(hqp.solve(lower, upper, problems).dq).all()


def _synthetic_cascades(seed: int, count: int):  # type: ignore[no-untyped-def]
    from tests.core.test_priority import synthetic_problem

    rng = np.random.default_rng(seed)
    shapes = [(2, 0), (0, 3), (6, 2), (3, 1), (2, 0)]
    for _ in range(count):
        yield synthetic_problem(rng, 12, shapes, float(rng.choice([0.3, 3.0, 30.0])),
                                (0.05, 2.0))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), hard=st.integers(0, 5))
def test_the_compiled_qp_levels_give_the_python_loops_answers(seed: int, hard: int) -> None:
    """Random cascades with QP levels (targets up to 30, boxes down to 0.05): DAQP's
    first attempt inside the compiled run (:func:`app.hqp.kernels.qp_levels`) gives
    the same joint velocities to the last bit, the same statuses and iterations and
    the same failures as every QP level handed back to the Python chain (which
    calls DAQP first too)."""
    from app.errors import SolverError

    qp_levels_seen = 0
    for specs, problems, lower, upper in _synthetic_cascades(seed, 4):
        compiled = HierarchicalQP(12, specs, hard_levels=hard)
        python = HierarchicalQP(12, specs, hard_levels=hard)
        python._daqp_in_run = False
        try:
            a = compiled.solve(lower, upper, problems)
        except SolverError as exc:
            with pytest.raises(SolverError) as caught:
                python.solve(lower, upper, problems)
            assert str(caught.value) == str(exc)
            continue
        b = python.solve(lower, upper, problems)
        np.testing.assert_array_equal(a.dq, b.dq)
        assert a.failure == b.failure
        assert ([(lv.status, lv.iterations, lv.qp) for lv in a.levels]
                == [(lv.status, lv.iterations, lv.qp) for lv in b.levels])
        qp_levels_seen += sum(lv.qp for lv in a.levels)
    assert qp_levels_seen > 0  # most of these levels need a QP (~80 % over seeds 0-9)


def test_the_compiled_qp_levels_hand_back_what_daqp_does_not_solve() -> None:
    """With DAQP capped at one iteration it solves no level: the compiled run hands
    each QP level back untouched, the chain's active set solves it, the run takes its
    answer and goes on, and the result is the same to the last bit as with every QP
    level handed back."""
    from app.hqp import daqp_c, qp_solvers

    handed = 0
    for specs, problems, lower, upper in _synthetic_cascades(5, 12):
        compiled = HierarchicalQP(12, specs)
        python = HierarchicalQP(12, specs)
        python._daqp_in_run = False
        for hqp in (compiled, python):
            capped = daqp_c.settings(qp_solvers.DAQP_PRIMAL_TOL, 1, qp_solvers.DAQP_AUTO_PROX)
            hqp._chain.daqp._settings[qp_solvers.DAQP_AUTO_PROX] = capped
        a = compiled.solve(lower, upper, problems)
        b = python.solve(lower, upper, problems)
        np.testing.assert_array_equal(a.dq, b.dq)
        assert [lv.status for lv in a.levels] == [lv.status for lv in b.levels]
        handed += sum(lv.status.startswith("DAQP_REFUSED") for lv in a.levels)
    assert handed >= 3
