"""Strict priority of the HQP cascade.

Property: adding lower-priority levels never changes what a higher level achieved.
For the cascade solved with all levels (``dq``) and truncated to its first ``k``
levels (``dq_k``), every level ``j < k`` has

* the same weighted task residual ``W^1/2 (J dq - b)`` (lower levels move only in
  the null space of the higher levels' rows), and
* no larger violation of its own inequality rows ``C dq <= d`` (the slack a level
  needed is kept as a hard bound below it);

and ``dq`` always lies in the joint-velocity box ``[lower, upper]``.

Tolerances.  A level's rows are projected out above a relative squared residual
norm ``pivot_tol`` = 1e-10, proxsuite stops at ``eps_abs`` = 1e-9, and kept inequality rows are
relaxed by ``keep_tol`` = 1e-7 (all in ``app/hqp/solver.py``).  Residual
components therefore agree to ~1e-7 * |dq| (|dq| <= ~3 rad/s here) and kept rows
may be exceeded by ~1e-7: we accept 1e-7 abs on residuals (the brief's figure; we
measure ~1e-15) and 1e-6 on inequality rows.
"""

from __future__ import annotations

import copy
import inspect
from dataclasses import dataclass

import numpy as np
import pytest

from app.errors import SolverError
from app.hqp import HierarchicalQP, HqpResult, LevelProblem, LevelSpec, StackedRows
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from app.tasks.base import INACTIVE_BOUND, InequalityRows, TaskRows
from tests.support import scenario_path

RESIDUAL_TOL = 1e-7
INEQUALITY_TOL = 1e-6
ACTIVE = 0.5 * INACTIVE_BOUND
"""Inequality rows with a bound below this are active."""


def weighted_residual(problem: LevelProblem, dq: np.ndarray) -> np.ndarray:
    """``W^1/2 (J dq - b)`` of a level's objective rows."""
    obj = problem.objective
    return np.sqrt(np.maximum(obj.weight, 0.0)) * (obj.J @ dq - obj.target)


def row_violation(problem: LevelProblem, dq: np.ndarray) -> np.ndarray:
    """``max(C dq - d, 0)`` per active inequality row of a level (empty if none)."""
    ineq = problem.inequality
    if ineq is None or ineq.d.size == 0:
        return np.zeros(0)
    active = ineq.d < ACTIVE
    return np.maximum(ineq.C[active] @ dq - ineq.d[active], 0.0)


def assert_priority(specs: list[LevelSpec], problems: list[LevelProblem], dq: np.ndarray,
                    truncated: dict[int, np.ndarray], label: str) -> None:
    """The priority property for ``dq`` (all levels) against each ``truncated[k]``."""
    for k, dq_k in truncated.items():
        for j in range(k):
            r_full = weighted_residual(problems[j], dq)
            r_k = weighted_residual(problems[j], dq_k)
            err = float(np.max(np.abs(r_full - r_k), initial=0.0))
            assert err <= RESIDUAL_TOL, (
                f"{label}: level {specs[j].name!r} residual changed by {err:.3e} "
                f"when levels {[s.name for s in specs[k:]]} were added")
            v_full = row_violation(problems[j], dq)
            v_k = row_violation(problems[j], dq_k)
            worse = float(np.max(v_full - v_k, initial=0.0))
            assert worse <= INEQUALITY_TOL, (
                f"{label}: level {specs[j].name!r} inequality violated {worse:.3e} more "
                f"when levels {[s.name for s in specs[k:]]} were added")


def _has_unconstrained_first() -> bool:
    return "unconstrained_first" in inspect.signature(HierarchicalQP.__init__).parameters


# ------------------------------------------------------- (a) the real controller
@dataclass
class Cycle:
    """One captured controller cycle: the cascade's inputs and its output."""

    step: int
    lower: np.ndarray
    upper: np.ndarray
    problems: list[LevelProblem]
    dq: np.ndarray


@dataclass
class ControllerRecord:
    name: str
    n: int
    specs: list[LevelSpec]
    cycles: list[Cycle]
    truncated: list[dict[int, np.ndarray]]
    forced_qp: list[np.ndarray] | None


CHECKED_CYCLES = {"case2_static_obstacle": 300, "case4_two_tools": 800}
MAX_APPROACH_STEPS = 6000


def _record(name: str) -> ControllerRecord:
    """Step the scenario's controller until a damper row is active, then capture.

    ``controller.hqp.solve`` is wrapped to capture ``lower``, ``upper`` and the
    level problems of each cycle; the cascade is then re-solved truncated to its
    first ``k`` levels with a ``HierarchicalQP(n, specs[:k])`` kept across cycles
    (warm-started like the controller's), and once with every level forced
    through proxsuite when the solver offers that switch.
    """
    scenario = load_scenario(scenario_path(name))
    scene = build_scene(scenario)
    ctl = scene.controller
    specs = list(ctl.specs)
    safety = [i for i, s in enumerate(specs) if s.n_inequality > 0]
    assert safety, f"{name}: no inequality level (collision damper off?)"
    original = ctl.hqp.solve
    captured: list[tuple[np.ndarray, np.ndarray, list[LevelProblem], np.ndarray]] = []

    def spy(lower: np.ndarray, upper: np.ndarray, problems: list[LevelProblem],
            stacked: StackedRows | None = None) -> HqpResult:
        result = original(lower, upper, problems, stacked)
        captured.append((lower.copy(), upper.copy(), copy.deepcopy(problems), result.dq.copy()))
        return result

    ctl.hqp.solve = spy  # type: ignore[method-assign]
    trunc_qps = {k: HierarchicalQP(ctl.n, specs[:k]) for k in range(1, len(specs))}
    forced = (HierarchicalQP(ctl.n, specs, unconstrained_first=False,  # type: ignore[call-arg]
                             backend="proxsuite")
              if _has_unconstrained_first() else None)
    q = [qi.copy() for qi in scene.q0]
    dt = scenario.dt_s
    cycles: list[Cycle] = []
    truncated: list[dict[int, np.ndarray]] = []
    forced_dq: list[np.ndarray] = []
    n_check = CHECKED_CYCLES[name]
    for step in range(MAX_APPROACH_STEPS + n_check):
        t = step * dt
        res = ctl.step(q, [tr.sample(t) for tr in scene.trajectories],
                       scene.obstacle_samples(t))
        assert res.ok, f"{name} step {step}: {res.message}"
        lower, upper, problems, dq = captured.pop()
        if cycles or any(np.any(problems[i].inequality.d < ACTIVE)  # type: ignore[union-attr]
                         for i in safety):
            cycles.append(Cycle(step, lower, upper, problems, dq))
            truncated.append({k: h.solve(lower, upper, problems[:k]).dq
                              for k, h in trunc_qps.items()})
            if forced is not None:
                forced_dq.append(forced.solve(lower, upper, problems).dq)
            if len(cycles) == n_check:
                break
        q = ctl.integrate(q, res.dq)
    assert len(cycles) == n_check, f"{name}: no damper row became active"
    return ControllerRecord(name, ctl.n, specs, cycles, truncated,
                            forced_dq if forced is not None else None)


@pytest.fixture(scope="module", params=sorted(CHECKED_CYCLES))
def record(request: pytest.FixtureRequest) -> ControllerRecord:
    return _record(request.param)


def test_controller_priority(record: ControllerRecord) -> None:
    """Real controller, cycles with active collision rows: truncating the cascade
    leaves every higher level's residual and inequality violation unchanged."""
    for cyc, trunc in zip(record.cycles, record.truncated, strict=True):
        assert_priority(record.specs, cyc.problems, cyc.dq, trunc,
                        f"{record.name} step {cyc.step}")


def test_controller_dq_in_box(record: ControllerRecord) -> None:
    """Real controller: the cascade's joint velocity lies in ``[lower, upper]``."""
    for cyc in record.cycles:
        assert np.all(cyc.dq >= cyc.lower) and np.all(cyc.dq <= cyc.upper), cyc.step


def test_controller_safety_rows_active(record: ControllerRecord) -> None:
    """The captured window really exercises the damper: a damper row is active
    (distance inside the influence distance) in the first and in most cycles."""
    safety = [i for i, s in enumerate(record.specs) if s.n_inequality > 0]
    n_active = [sum(int(np.sum(c.problems[i].inequality.d < ACTIVE))  # type: ignore[union-attr]
                    for i in safety) for c in record.cycles]
    assert n_active[0] >= 1
    assert np.mean(np.array(n_active) >= 1) >= 0.5


@pytest.mark.skipif(not _has_unconstrained_first(), reason="solver has no proxsuite-only mode")
def test_controller_shortcut_matches_proxsuite(record: ControllerRecord) -> None:
    """The unconstrained-first shortcut is exact: forcing every level through
    proxsuite gives the same task residuals at every level.

    proxsuite stops at a dual residual of 1e-9 on level Hessians whose smallest
    eigenvalue is the damping (1e-6 .. 1e-4), so its ``dq`` is only good to
    ~1e-9 / 1e-6 = 1e-3 rad/s along weakly weighted directions (measured 6e-4);
    the weighted residuals, which those directions barely move, agree to 3e-6.
    We accept 1e-5 on residuals and 2e-3 rad/s on ``dq``.
    """
    assert record.forced_qp is not None
    for cyc, dq_qp in zip(record.cycles, record.forced_qp, strict=True):
        np.testing.assert_allclose(cyc.dq, dq_qp, atol=2e-3, err_msg=f"step {cyc.step}")
        for spec, prob in zip(record.specs, cyc.problems, strict=True):
            np.testing.assert_allclose(weighted_residual(prob, cyc.dq),
                                       weighted_residual(prob, dq_qp), atol=1e-5,
                                       err_msg=f"step {cyc.step}, level {spec.name}")


# ---------------------------------------------------- (b) synthetic level problems
N_SYNTHETIC = 60


def synthetic_problem(rng: np.random.Generator, n: int, shapes: list[tuple[int, int]],
                      target_scale: float, box: tuple[float, float]
                      ) -> tuple[list[LevelSpec], list[LevelProblem], np.ndarray, np.ndarray]:
    """Random levels: ``shapes[i] = (objective rows, inequality rows)``.

    Objective rows: Gaussian ``J``, targets of size ``target_scale``, weights in
    [0.2, 2] with one in five rows zero-weighted (inert).  Inequality rows: unit
    Gaussian normals, bounds in [-0.2, 0.3] (many active at the optimum), one in
    four inactive.  Box: ``-U(box) <= dq <= U(box)``.
    """
    specs, problems = [], []
    for i, (m, mi) in enumerate(shapes):
        J = rng.normal(size=(m, n))
        b = target_scale * rng.normal(size=m)
        w = rng.uniform(0.2, 2.0, size=m)
        w[rng.random(m) < 0.2] = 0.0
        ineq = None
        if mi:
            C = rng.normal(size=(mi, n))
            C /= np.linalg.norm(C, axis=1, keepdims=True)
            d = rng.uniform(-0.2, 0.3, size=mi)
            d[rng.random(mi) < 0.25] = INACTIVE_BOUND
            ineq = InequalityRows(C, d)
        specs.append(LevelSpec(f"level{i}", m, mi))
        problems.append(LevelProblem(TaskRows(J, b, w), ineq))
    lower = -rng.uniform(*box, size=n)
    upper = rng.uniform(*box, size=n)
    return specs, problems, lower, upper


SHAPES = [(2, 0), (0, 3), (6, 2), (2, 0)]
"""Like the controller's levels: RCM, damper inequalities, tracking (+ rows of its
own), manipulability; 12 joints, 10 objective rows, so the last level keeps a
null space of its own."""


@pytest.mark.parametrize("seed", range(N_SYNTHETIC))
def test_synthetic_priority(seed: int) -> None:
    """Random cascades: the priority property, and ``dq`` within the box."""
    rng = np.random.default_rng(1000 + seed)
    n = 12
    specs, problems, lower, upper = synthetic_problem(rng, n, SHAPES, 0.3, (0.5, 2.0))
    dq = HierarchicalQP(n, specs).solve(lower, upper, problems).dq
    assert np.all(np.isfinite(dq))
    assert np.all(dq >= lower) and np.all(dq <= upper)
    truncated = {k: HierarchicalQP(n, specs[:k]).solve(lower, upper, problems[:k]).dq
                 for k in range(1, len(specs))}
    for dq_k in truncated.values():
        assert np.all(dq_k >= lower) and np.all(dq_k <= upper)
    assert_priority(specs, problems, dq, truncated, f"seed {seed}")


def test_synthetic_constraints_exercised() -> None:
    """The synthetic family is not trivial: in most seeds a box bound or an
    inequality row is active at the solution (else priority is only tested on
    unconstrained least squares)."""
    active = 0
    for seed in range(N_SYNTHETIC):
        rng = np.random.default_rng(1000 + seed)
        specs, problems, lower, upper = synthetic_problem(rng, 12, SHAPES, 0.3, (0.5, 2.0))
        dq = HierarchicalQP(12, specs).solve(lower, upper, problems).dq
        on_box = np.any(np.isclose(dq, lower, atol=1e-9) | np.isclose(dq, upper, atol=1e-9))
        on_row = any(p.inequality is not None
                     and np.any(np.abs(p.inequality.C @ dq - p.inequality.d) < 1e-6)
                     for p in problems)
        active += bool(on_box or on_row)
    assert active >= N_SYNTHETIC // 2


def test_synthetic_exact_priority_small() -> None:
    """Hand-made 3-joint cascade: level 0 fixes dq_0 + dq_1 = 1, level 1 asks
    dq_0 = 5 and dq_2 = 2; the result must keep the sum and meet level 1 exactly."""
    specs = [LevelSpec("top", 1), LevelSpec("low", 2)]
    problems = [
        LevelProblem(TaskRows(np.array([[1.0, 1.0, 0.0]]), np.array([1.0]), np.array([1.0]))),
        LevelProblem(TaskRows(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]), np.array([5.0, 2.0]),
                              np.ones(2))),
    ]
    big = np.full(3, 10.0)
    dq = HierarchicalQP(3, specs).solve(-big, big, problems).dq
    np.testing.assert_allclose(dq, [5.0, -4.0, 2.0], atol=1e-4)


@dataclass
class Solved:
    """One synthetic cascade with its full and truncated solutions (or the error)."""

    seed: int
    specs: list[LevelSpec]
    problems: list[LevelProblem]
    lower: np.ndarray
    upper: np.ndarray
    dq: np.ndarray | None
    truncated: dict[int, np.ndarray]
    error: str = ""


N_DEGENERATE = 200


@pytest.fixture(scope="module")
def degenerate_family() -> list[Solved]:
    """200 seeded cascades of the controller's shape with tight boxes (0.3 .. 1 rad/s)
    and large targets: many active rows on a rank-deficient null space."""
    out = []
    for seed in range(5000, 5000 + N_DEGENERATE):
        rng = np.random.default_rng(seed)
        specs, problems, lower, upper = synthetic_problem(rng, 12, SHAPES, 1.0, (0.3, 1.0))
        try:
            dq = HierarchicalQP(12, specs).solve(lower, upper, problems).dq
            truncated = {k: HierarchicalQP(12, specs[:k]).solve(lower, upper, problems[:k]).dq
                         for k in range(1, len(specs))}
        except SolverError as exc:
            out.append(Solved(seed, specs, problems, lower, upper, None, {}, str(exc)))
            continue
        out.append(Solved(seed, specs, problems, lower, upper, dq, truncated))
    return out


def test_synthetic_cascade_never_fails_on_feasible_levels(degenerate_family: list[Solved]
                                                          ) -> None:
    """Every level QP is feasible (z = 0 keeps the higher levels' solution), so the
    cascade must not raise, also with many active rows; its ``dq`` is in the box
    and higher levels' task residuals are unchanged by lower levels.

    Regression: before 6dadb9e proxsuite misreported 12 of these 200 feasible
    levels as PROXQP_PRIMAL_INFEASIBLE (rank-deficient null-space projector with
    active rows) and ``solve`` raised ``SolverError``.
    """
    failures = [f"seed {s.seed}: {s.error}" for s in degenerate_family if s.dq is None]
    assert not failures, f"{len(failures)}/{N_DEGENERATE} feasible cascades failed: {failures[:3]}"
    for s in degenerate_family:
        assert s.dq is not None
        assert np.all(s.dq >= s.lower) and np.all(s.dq <= s.upper), s.seed
        for k, dq_k in s.truncated.items():
            for j in range(k):
                err = float(np.max(np.abs(weighted_residual(s.problems[j], s.dq)
                                          - weighted_residual(s.problems[j], dq_k)), initial=0.0))
                assert err <= RESIDUAL_TOL, (s.seed, s.specs[j].name, err)


def test_synthetic_kept_slack_not_exceeded(degenerate_family: list[Solved]) -> None:
    """Same family: no lower level increases the violation of a higher level's own
    inequality rows beyond the tolerance.

    Regression: before 5e1345c the kept bound used the slack proxsuite reported,
    which can exceed the achieved violation ``C dq - d`` (seed 5118: by 2.35e-5),
    and lower levels used that room.
    """
    for s in degenerate_family:
        if s.dq is None:
            continue
        assert_priority(s.specs, s.problems, s.dq, s.truncated, f"seed {s.seed}")


@pytest.mark.parametrize("seed", range(5))
def test_synthetic_priority_box_excluding_zero(seed: int) -> None:
    """A joint outside its limit gets a box ``[0.4, 0.4]`` (the midpoint rule of
    ``joint_velocity_bounds``): priority must still hold.

    Regression: before 6dadb9e the box was relaxed to contain the running ``dq``
    (starting at 0), so a box excluding 0 was ignored by the levels and the final
    clip changed the top level's residual by up to 0.18.
    """
    rng = np.random.default_rng(7000 + seed)
    n = 12
    specs, problems, lower, upper = synthetic_problem(rng, n, SHAPES, 0.3, (0.5, 2.0))
    j = int(rng.integers(n))
    lower[j] = upper[j] = 0.4
    dq = HierarchicalQP(n, specs).solve(lower, upper, problems).dq
    assert dq[j] == pytest.approx(0.4)
    truncated = {k: HierarchicalQP(n, specs[:k]).solve(lower, upper, problems[:k]).dq
                 for k in range(1, len(specs))}
    assert_priority(specs, problems, dq, truncated, f"seed {seed}, joint {j} outside")
