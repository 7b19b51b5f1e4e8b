"""Prioritised cascade of QPs, one proxsuite dense solver per level (paper eq. 4-7).

Level ``p`` solves, over ``x = [z, w]`` (``z`` in joint-velocity space, ``w``
slack of the level's own inequalities)::

    min  |W^1/2 (J (N z + dq*) - b)|^2 + K_d |z|^2 + K_w |w|^2
    s.t. lower <= N z + dq* <= upper                 (joint limits, slack-optimal box)
         C_p (N z + dq*) - w <= d_p                  (own inequalities, relaxed)
         C_k (N z + dq*)     <= d_k + w_k*   k < p   (higher levels' optimal slack kept)

then ``dq* <- dq* + N z`` and ``N <- N - V V^T`` where the columns of ``V`` are an
orthonormal basis of the row space of ``W^1/2 J N`` (from its SVD): lower levels
move only where this level's task rows do not, so they can never change a
higher level's task velocity.  ``N`` is an orthogonal projector throughout.

Sizes are fixed per level (inactive rows have zero weight or an infinite
bound), so each proxsuite object is initialised once and warm-started.

Shortcut (exact): a level's QP is convex, so if the minimiser of its objective
without constraints (one 9n x 9n linear solve, ``w = 0``) satisfies every
constraint, it *is* the QP's solution.  Most cycles no limit or damper row is
active and the cascade then needs no iterative solve at all; proxsuite runs
only when a constraint would be violated (``unconstrained_first=False`` always
calls proxsuite, e.g. to benchmark it).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import daqp
import numpy as np
import proxsuite
from scipy.linalg import lapack

from app.errors import SolverError
from app.tasks.base import INACTIVE_BOUND, InequalityRows, TaskRows

_PROX = proxsuite.proxqp
_SOLVED = _PROX.QPSolverOutput.PROXQP_SOLVED
_INF_HALF = 0.5 * INACTIVE_BOUND
_FEAS_TOL = 1e-8


@dataclass(frozen=True)
class LevelSpec:
    """Fixed shape and weights of one priority level.

    Attributes:
        name: label used in reports and errors.
        n_objective: number of least-squares rows.
        n_inequality: number of own inequality rows (each gets a slack variable).
        damping: ``K_d``, regularisation of the level's joint-velocity step.
        slack_weight: ``K_w``, weight of the slack norm.
    """

    name: str
    n_objective: int
    n_inequality: int = 0
    damping: float = 1e-6
    slack_weight: float = 1.0


@dataclass
class LevelProblem:
    """Data of one level for one cycle (shapes as in its :class:`LevelSpec`)."""

    objective: TaskRows
    inequality: InequalityRows | None = None


@dataclass
class LevelReport:
    """Outcome of one level: proxsuite status, iterations, solve time [us]."""

    name: str
    status: str
    iterations: int
    solve_time_us: float
    skipped: bool = False
    qp: bool = True
    """False when the unconstrained minimiser was feasible (no proxsuite call)."""


@dataclass
class HqpResult:
    """Joint velocity [rad/s] and per-level reports of one cascade."""

    dq: np.ndarray
    levels: list[LevelReport] = field(default_factory=list)


class HierarchicalQP:
    """A cascade of proxsuite dense QPs with fixed sizes, kept across cycles.

    Args:
        n: number of joint velocities (all arms stacked).
        specs: levels from the highest priority to the lowest.
        eps_abs: proxsuite absolute tolerance.  The levels' Hessians have
            eigenvalues down to the damping (1e-6), so a residual ``eps`` leaves an
            error of ~``eps / 1e-6`` in the flat directions: 1e-12 keeps joint
            velocities within ~1e-6 rad/s of an exact active-set solution (DAQP).
        max_iter: iteration budget of one level; exceeding it is a failure.
        rank_tol: singular values of a level's weighted rows below this are
            treated as zero when building the next null-space projector.
    """

    def __init__(self, n: int, specs: list[LevelSpec], eps_abs: float = 1e-12,
                 max_iter: int = 1000, rank_tol: float = 1e-7,
                 unconstrained_first: bool = True, skip_trivial: bool = True) -> None:
        self.n = n
        self.unconstrained_first = unconstrained_first
        self.skip_trivial = skip_trivial
        # Kept inequality rows are relaxed by this much [units of the row, m/s for
        # the damper] so the solver tolerance cannot make them infeasible below.
        self.keep_tol = 1e-7
        # Pivots of the Gram matrix below this (relative) count as zero in the projector.
        self.pivot_tol = 1e-10
        self.specs = list(specs)
        self.rank_tol = rank_tol
        self._qps: list[proxsuite.proxqp.dense.QP] = []
        self._initialised: list[bool] = []
        self._n_in: list[int] = []
        carried = 0
        for spec in self.specs:
            n_var = n + spec.n_inequality
            n_in = n + spec.n_inequality + carried
            qp = _PROX.dense.QP(n_var, 0, n_in)
            qp.settings.eps_abs = eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = max_iter
            qp.settings.verbose = False
            # The default infeasibility thresholds (1e-4) mistake a small damping
            # for an unbounded direction; our levels are feasible by construction.
            qp.settings.eps_primal_inf = 1e-12
            qp.settings.eps_dual_inf = 1e-12
            self._qps.append(qp)
            self._initialised.append(False)
            self._n_in.append(n_in)
            carried += spec.n_inequality

    def reset(self) -> None:
        """Forget warm starts (after a jump of the state, e.g. a scenario reset)."""
        self._initialised = [False] * len(self._qps)

    def solve(self, lower: np.ndarray, upper: np.ndarray,
              problems: list[LevelProblem]) -> HqpResult:
        """Run the cascade.

        Args:
            lower, upper: joint velocity bounds [rad/s] (``lower <= upper``).
            problems: one per level, in priority order.

        Raises:
            SolverError: a level did not converge or returned non-finite values.
        """
        n = self.n
        # Start from the point of the box nearest to zero (zero inside the limits): then
        # "keep the higher levels' solution" (z = 0) is feasible for every level, also
        # when a joint outside its position limit makes the box exclude zero.
        dq = np.clip(np.zeros(n), lower, upper)
        N = np.eye(n)
        identity = True  # N is still the identity (first level): skip A @ N
        carried_C: list[np.ndarray] = []
        carried_u: list[np.ndarray] = []
        reports: list[LevelReport] = []
        last = len(self.specs) - 1
        for p, (spec, prob) in enumerate(zip(self.specs, problems, strict=True)):
            obj = prob.objective
            sw = np.sqrt(np.maximum(obj.weight, 0.0))
            A = sw[:, None] * obj.J
            AN = A if identity else A @ N
            r0 = sw * (obj.target - obj.J @ dq)
            ineq = prob.inequality
            own_active = (ineq is not None and ineq.d.size > 0
                          and bool(np.any(ineq.d < _INF_HALF)))
            no_objective = not np.any(sw > 0.0)
            if self.skip_trivial and no_objective and (
                    not own_active or self._feasible(dq, lower, upper, ineq, [], [])):
                # Only damping and slack: z = 0, w = 0 is optimal when it is feasible.
                reports.append(LevelReport(spec.name, "skipped", 0, 0.0, skipped=True, qp=False))
            else:
                z, report = self._solve_level(p, spec, AN, r0, N, dq, lower, upper,
                                                 ineq, carried_C, carried_u)
                reports.append(report)
                dq = dq + N @ z
            if ineq is not None and spec.n_inequality:
                Cq = ineq.C @ dq
                carried_C.append(ineq.C)
                # The kept slack is the violation this level actually left,
                # max(0, C dq - d), not the solver's reported w (which can be larger).
                bound = np.where(ineq.d < _INF_HALF, np.maximum(ineq.d, Cq) + self.keep_tol,
                                 INACTIVE_BOUND)
                carried_u.append(bound)
            if p < last and A.shape[0]:
                N = self._project_out(N, AN[sw > 0.0])
                identity = False
        # Solver tolerances may leave dq a hair outside the box: never let it through.
        np.clip(dq, lower, upper, out=dq)
        return HqpResult(dq, reports)

    def _solve_level(self, p: int, spec: LevelSpec, AN: np.ndarray, r0: np.ndarray,
                     N: np.ndarray, dq: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                     ineq: InequalityRows | None, carried_C: list[np.ndarray],
                     carried_u: list[np.ndarray]) -> tuple[np.ndarray, LevelReport]:
        n, m = self.n, spec.n_inequality
        n_var, n_in = n + m, self._n_in[p]
        t0 = time.perf_counter()
        G = AN.T @ AN
        G.flat[::n + 1] += spec.damping
        g_z = -(AN.T @ r0)
        if self.unconstrained_first:
            # G is symmetric positive definite (damping > 0): LAPACK dposv.
            z, info = lapack.dposv(G, -g_z)[1:]
            if info == 0 and self._feasible(dq + N @ z, lower, upper, ineq, carried_C,
                                            carried_u):
                elapsed_us = (time.perf_counter() - t0) * 1e6
                return z, LevelReport(spec.name, "UNCONSTRAINED", 0, elapsed_us, qp=False)
        # Constraint rows over x = [z, w].
        C = np.zeros((n_in, n_var))
        lo = np.full(n_in, -INACTIVE_BOUND)
        up = np.full(n_in, INACTIVE_BOUND)
        C[:n, :n] = N
        # z = 0 (keep the higher levels' solution) must stay feasible: dq is in the box
        # up to the solver tolerance, which this relaxation absorbs.  A margin of
        # _FEAS_TOL keeps the feasible set full-dimensional around z = 0: with rows of
        # a rank-deficient N tight at exactly 0, both proxsuite and DAQP have been seen
        # to declare such feasible levels infeasible.  The final clip removes it.
        lo[:n] = np.minimum(lower - dq, -_FEAS_TOL)
        up[:n] = np.maximum(upper - dq, _FEAS_TOL)
        row = n
        if m:
            assert ineq is not None
            C[row:row + m, :n] = ineq.C @ N
            C[row:row + m, n:] = -np.eye(m)
            up[row:row + m] = np.where(ineq.d < _INF_HALF, ineq.d - ineq.C @ dq, INACTIVE_BOUND)
            row += m
        for Ck, uk in zip(carried_C, carried_u, strict=True):
            k = Ck.shape[0]
            C[row:row + k, :n] = Ck @ N
            up[row:row + k] = np.where(uk < _INF_HALF, np.maximum(uk - Ck @ dq, _FEAS_TOL),
                                       INACTIVE_BOUND)
            row += k
        H = np.zeros((n_var, n_var))
        H[:n, :n] = G
        if m:
            H.flat[n * (n_var + 1)::n_var + 1] = spec.slack_weight
        g = np.zeros(n_var)
        g[:n] = g_z
        x, name, iterations = self._solve_qp(p, H, g, C, lo, up)
        elapsed_us = (time.perf_counter() - t0) * 1e6
        report = LevelReport(spec.name, name, iterations, elapsed_us)
        return x[:n].copy(), report

    @staticmethod
    def _feasible(x: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                  ineq: InequalityRows | None, carried_C: list[np.ndarray],
                  carried_u: list[np.ndarray]) -> bool:
        """Does ``x`` satisfy the box, the own rows (with zero slack) and the kept rows?

        To ``_FEAS_TOL``, the margin the QP itself is given; the box is clipped
        exactly after the cascade.
        """
        tol = _FEAS_TOL
        if not (x - upper).max() <= tol or not (lower - x).max() <= tol:  # NaN fails too
            return False
        if ineq is not None and ineq.d.size and not (ineq.C @ x - ineq.d).max() <= tol:
            return False
        return all((Ck @ x - uk).max() <= tol for Ck, uk in zip(carried_C, carried_u,
                                                                strict=True))

    def _solve_qp(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray, str, int]:
        """Solve level ``p``'s QP ``min 1/2 x'Hx + g'x s.t. lo <= C x <= up``.

        The backend hook (the benchmark's baselines override it).  Bounds beyond
        ``+-INACTIVE_BOUND/2`` are infinite.  Returns ``(x, status, iterations)``.

        Raises:
            SolverError: no usable (converged, finite) solution.
        """
        spec = self.specs[p]
        qp = self._qps[p]
        if not self._initialised[p]:
            # proxsuite 0.8.0 trap: no warm start from a previous result before the
            # first solve; initialise and solve cold, then switch to warm starts.
            qp.settings.initial_guess = _PROX.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.init(H, g, None, None, C, lo, up)
            qp.solve()
            self._initialised[p] = True
            qp.settings.initial_guess = _PROX.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        else:
            qp.update(H, g, None, None, C, lo, up)
            qp.solve()
            if qp.results.info.status != _SOLVED:
                # A stale warm start can mislead the infeasibility detection when
                # the active set changes abruptly: retry once from a cold start.
                qp.settings.initial_guess = _PROX.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
                qp.init(H, g, None, None, C, lo, up)
                qp.solve()
                qp.settings.initial_guess = _PROX.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        info = qp.results.info
        status = info.status
        x = qp.results.x
        name, iterations = status.name, int(info.iter)
        if status != _SOLVED or not np.all(np.isfinite(x)):
            # proxsuite's infeasibility test can misfire on these degenerate (rank-deficient
            # N) but feasible-by-construction levels; DAQP, a dual active-set method, solves
            # them exactly.  Only if both fail is the cycle lost.
            self._initialised[p] = False  # start the next cycle cold
            x, ok = _daqp_fallback(H, g, C, lo, up)
            if not ok:
                raise SolverError(spec.name, f"{name}; DAQP fallback failed too")
            name = f"{name}->DAQP_SOLVED"
        return x, name, iterations

    def _project_out(self, N: np.ndarray, AN: np.ndarray) -> np.ndarray:
        """``N`` minus the orthogonal projector onto the row space of ``AN``.

        Pivoted Cholesky (LAPACK ``dpstrf``) of the Gram matrix ``K = AN AN^T``
        gives the numerical rank ``r`` and ``r`` independent rows ``AN_r`` with
        ``AN_r AN_r^T = L L^T``; the rows of ``X = L^-1 AN_r`` are then an
        orthonormal basis of the row space and the projector is ``X^T X``.  This
        handles levels with more active rows than free directions (rank
        deficient) at ~1/15 of the cost of an SVD; pivots below ``pivot_tol``
        (relative to the largest diagonal entry of ``K``, i.e. singular values
        below ~1e-5 of the largest) count as zero: a smaller threshold lets
        nearly dependent rows through, and ``L^-1`` then amplifies round-off
        until ``N`` is no longer a projector.
        """
        if AN.shape[0] == 0:
            return N
        K = AN @ AN.T
        scale = max(float(K.diagonal().max()), 1.0)
        L, piv, rank, info = lapack.dpstrf(K, tol=self.pivot_tol * scale, lower=1)
        if info < 0:  # pragma: no cover - LAPACK argument error
            raise SolverError("projector", f"dpstrf info {info}")
        if rank == 0:
            return N
        rows = AN[piv[:rank] - 1]
        X, info = lapack.dtrtrs(L[:rank, :rank], rows, lower=1)
        if info != 0:  # pragma: no cover - singular pivot despite the rank test
            raise SolverError("projector", f"dtrtrs info {info}")
        return N - X.T @ X


def _daqp_fallback(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                   up: np.ndarray) -> tuple[np.ndarray, bool]:
    """Solve ``min 1/2 x'Hx + g'x s.t. lo <= Cx <= up`` with DAQP; ``(x, success)``."""
    big = _INF_HALF
    lo_d = np.where(lo < -big, -1e30, lo)
    up_d = np.where(up > big, 1e30, up)
    x, _, exitflag, _ = daqp.solve(H, g, C, up_d, lo_d, primal_tol=1e-9)
    x = np.asarray(x, dtype=float)
    return x, bool(exitflag >= 1 and np.all(np.isfinite(x)))
