"""DAQP's C entry point called from a kernel (:mod:`app.hqp.daqp_c`) against the
``daqp.solve`` binding: the same answers to the last bit, inputs left as they were."""

from __future__ import annotations

from pathlib import Path

import daqp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from app.hqp import daqp_c, qp_solvers
from app.hqp.dense import solver_bounds_into

DATA = Path(__file__).resolve().parents[1] / "data"


def solver_bounds(lo: np.ndarray, up: np.ndarray, infinite: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    lo_s, up_s = np.empty_like(lo), np.empty_like(up)
    solver_bounds_into(lo, up, infinite, lo_s, up_s)
    return lo_s, up_s


def _random_qp(seed: int, n: int, m: int, kind: str
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A QP ``min 1/2 x'Hx + g'x, lo <= Cx <= up`` (bounds in the cascade's terms,
    inactive ones at +-1e9): well conditioned, ill conditioned (damping 1e-6 on a
    low-rank Hessian, as the cascade's levels), or infeasible."""
    rng = np.random.default_rng(seed)
    J = rng.normal(size=(max(1, n // 2), n))
    H = J.T @ J + (1e-6 if kind == "ill" else 1.0) * np.eye(n)
    g = rng.normal(size=n)
    C = rng.normal(size=(m, n))
    lo = -rng.uniform(0.0, 2.0, m)
    up = rng.uniform(0.0, 2.0, m)
    inactive = rng.random(m) < 0.2
    lo[inactive] = -1e9
    up[rng.random(m) < 0.2] = 1e9
    if kind == "infeasible" and m >= 2:
        C[1] = C[0]
        lo[1], up[1] = up[0] + 1.0, up[0] + 2.0
    return H, g, C, lo, up


@settings(max_examples=150, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 30), m=st.integers(0, 60),
       kind=st.sampled_from(["well", "ill", "infeasible"]),
       eps_prox=st.sampled_from([qp_solvers.DAQP_AUTO_PROX, 0.0, 1e-4]),
       iter_limit=st.sampled_from([qp_solvers.DAQP_ITER_LIMIT, 2]))
def test_the_c_call_gives_the_bindings_answers(seed: int, n: int, m: int, kind: str,
                                               eps_prox: float, iter_limit: int) -> None:
    """Random QPs (empty, small and cascade-sized, infeasible ones, an iteration cap of
    2 that stops some): the exit flag and the iteration count are the binding's with
    the same settings and, where DAQP answers, ``x`` and ``lam`` to the last bit; no
    input was written to."""
    H, g, C, lo, up = _random_qp(seed, n, m, kind)
    lo_d, up_d = solver_bounds(lo, up, 1e30)
    inputs = [a.copy() for a in (H, g, C, lo_d, up_d)]
    x_ref, _, flag_ref, info = daqp.solve(H, g, C, up_d, lo_d, primal_tol=1e-9,
                                          eps_prox=eps_prox, iter_limit=iter_limit)
    work = daqp_c.Workspace(n, m)
    flag, iterations = daqp_c.quadprog(H, g, C, up_d, lo_d, work.x[:n], work.lam[:m],
                                       work.sense[:m], work.problem, work.result,
                                       daqp_c.settings(1e-9, iter_limit, eps_prox))
    assert (flag, iterations) == (flag_ref, info["iterations"])
    if flag >= 1:  # an answer (else x is whatever the binding's fresh array held)
        np.testing.assert_array_equal(work.x[:n], x_ref)
        np.testing.assert_array_equal(work.lam[:m], info["lam"])
    for before, after in zip(inputs, (H, g, C, lo_d, up_d), strict=True):
        np.testing.assert_array_equal(before, after)


def test_the_c_call_gives_the_bindings_answers_on_the_levels_that_broke_daqp() -> None:
    """The captured levels of the cascade on which DAQP once claimed a wrong success or
    called a feasible level infeasible (``tests/data``), with the plain and the
    proximal settings."""
    levels = []
    for name in ("daqp_wrong_success_level", "degenerate_orientation_qps",
                 "degenerate_tracking_qp"):
        with np.load(DATA / f"{name}.npz") as f:
            suffixes = [""] if "H" in f.files else sorted(k[1:] for k in f.files
                                                          if k.startswith("H"))
            levels += [tuple(f[key + s] for key in ("H", "g", "C", "lo", "up"))
                       for s in suffixes]
    checked = 0
    for H, g, C, lo, up in levels:
        lo_d, up_d = solver_bounds(lo, up, 1e30)
        n, m = H.shape[0], C.shape[0]
        for eps_prox in (qp_solvers.DAQP_AUTO_PROX, 1e-4):
            x_ref, _, flag_ref, info = daqp.solve(H, g, C, up_d, lo_d, primal_tol=1e-9,
                                                  eps_prox=eps_prox, iter_limit=1000)
            work = daqp_c.Workspace(n, m)
            flag, iterations = daqp_c.quadprog(
                np.ascontiguousarray(H), np.ascontiguousarray(g), np.ascontiguousarray(C),
                up_d, lo_d, work.x[:n], work.lam[:m], work.sense[:m], work.problem,
                work.result, daqp_c.settings(1e-9, 1000, eps_prox))
            assert (flag, iterations) == (flag_ref, info["iterations"])
            np.testing.assert_array_equal(work.x[:n], x_ref)
            checked += 1
    assert checked == 12


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 20), m=st.integers(1, 40),
       kind=st.sampled_from(["well", "ill", "infeasible"]))
def test_daqp_attempt_judges_with_judge_answer(seed: int, n: int, m: int, kind: str) -> None:
    """The cascade's attempt (call and check in one kernel) returns the verdict
    :func:`~app.hqp.qp_solvers.judge_answer` gives the binding's answer."""
    H, g, C, lo, up = _random_qp(seed, n, m, kind)
    lo_d, up_d = solver_bounds(lo, up, 1e30)
    x_ref, _, flag_ref, _ = daqp.solve(H, g, C, up_d, lo_d, primal_tol=1e-9,
                                       eps_prox=qp_solvers.DAQP_AUTO_PROX,
                                       iter_limit=qp_solvers.DAQP_ITER_LIMIT)
    calls = qp_solvers.DaqpCalls(n, m)
    x, ok, _ = qp_solvers.daqp_solve(H, g, C, lo, up, calls)
    verdict = qp_solvers.judge_answer(flag_ref, C, lo, up, np.asarray(x_ref, dtype=float),
                                      qp_solvers.DAQP_FEAS_TOL)
    assert ok == (verdict == qp_solvers.ATTEMPT_SOLVED)
    assert (x is None) == (verdict == qp_solvers.ATTEMPT_REFUSED)


def test_the_layout_check_passes_on_the_installed_daqp() -> None:
    daqp_c.check_layout()


def test_arrays_too_small_or_strided_are_refused_before_daqp_sees_them() -> None:
    """A workspace smaller than the problem, or a strided matrix, gives the exit flag
    NOT_CALLED: DAQP would write past ``x`` or read the wrong memory."""
    H, g, C, lo, up = _random_qp(3, 6, 8, "well")
    lo_d, up_d = solver_bounds(lo, up, 1e30)
    st = daqp_c.settings(1e-9, 1000, 0.0)
    small = daqp_c.Workspace(5, 8)
    assert daqp_c.quadprog(H, g, C, up_d, lo_d, small.x, small.lam, small.sense,
                           small.problem, small.result, st) == (daqp_c.NOT_CALLED, 0)
    few = daqp_c.Workspace(6, 7)
    assert daqp_c.quadprog(H, g, C, up_d, lo_d, few.x, few.lam, few.sense, few.problem,
                           few.result, st)[0] == daqp_c.NOT_CALLED
    work = daqp_c.Workspace(6, 8)
    wide = np.zeros((8, 12))
    wide[:, ::2] = C
    assert daqp_c.quadprog(H, g, wide[:, ::2], up_d, lo_d, work.x, work.lam, work.sense,
                           work.problem, work.result, st)[0] == daqp_c.NOT_CALLED
    assert daqp_c.quadprog(H, g, C, up_d, lo_d, work.x, work.lam, work.sense, work.problem,
                           work.result, st[:100])[0] == daqp_c.NOT_CALLED
    assert daqp_c.quadprog(H, g, C, up_d, lo_d, work.x, work.lam, work.sense, work.problem,
                           work.result, st)[0] == 1


def test_a_cascades_daqp_arrays_grow_for_a_larger_problem() -> None:
    """``daqp_solve`` on a problem larger than the arrays it was given grows them."""
    H, g, C, lo, up = _random_qp(4, 10, 20, "well")
    calls = qp_solvers.DaqpCalls(3, 4)
    x, ok, _ = qp_solvers.daqp_solve(H, g, C, lo, up, calls)
    assert ok and x is not None and x.shape == (10,)
    assert calls.work.x.shape[0] >= 10 and calls.work.lam.shape[0] >= 20
