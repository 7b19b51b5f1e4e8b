"""Reference cascades for the benchmark: the same hierarchy, other QP solvers.

:class:`ReferenceCascade` re-implements the cascade of
:class:`app.hqp.solver.HierarchicalQP` (null-space projector, slack-optimal kept
inequalities, joint-velocity box on every level, fixed sizes) independently of
it, with the level QP handed to a backend:

- :class:`CasadiOsqpCascade`: the paper's set-up, CasADi's ``conic`` interface
  with the OSQP plugin, one solver object per level created once and
  warm-started from the previous cycle's primal and dual solution.  Every level
  is solved by OSQP (no unconstrained shortcut, no skipped level).
- :class:`DaqpCascade`: DAQP (dual active set), one ``daqp.Model`` per level,
  optionally with the same exact unconstrained-first shortcut as
  :class:`~app.hqp.solver.HierarchicalQP`.

Both expose ``solve(lower, upper, problems) -> HqpResult`` like
:class:`~app.hqp.solver.HierarchicalQP`, so the benchmark can feed them the
problems the controller built in the same cycle and compare joint velocities
before comparing times.  Every backend result is checked (status and finite
values) before it is used; a failure is retried once from a cold start and then
raised as :class:`~app.errors.SolverError`.

Level ``p`` over ``x = [z, w]`` (``n`` joint-velocity step variables, ``m``
slacks of the level's own inequalities), exactly as in :mod:`app.hqp.solver`::

    min  1/2 x^T H x + g^T x,   H = [[ (W^1/2 J N)^T (W^1/2 J N) + K_d I, 0 ], [0, K_w I]]
    s.t. min(lower - dq*, 0) <= N z            <= max(upper - dq*, 0)
                                C_p N z - w    <= d_p - C_p dq*
                                C_k N z        <= max(u_k - C_k dq*, 0)   k < p
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from app.errors import SolverError
from app.hqp.solver import HqpResult, LevelProblem, LevelReport, LevelSpec
from app.tasks.base import INACTIVE_BOUND, InequalityRows

_INF_HALF = 0.5 * INACTIVE_BOUND
_FEAS_TOL = 1e-9


class ReferenceCascade:
    """The HQP cascade with a pluggable level-QP backend (see the module docstring).

    Args:
        n: number of joint velocities (all arms stacked).
        specs: levels from the highest priority to the lowest.
        unconstrained_first: try the exact unconstrained minimiser of a level
            before calling the backend (as :class:`~app.hqp.solver.HierarchicalQP`
            does by default); ``False`` solves every level with the backend.
        skip_trivial: skip a level with no weighted row and no active inequality
            (its solution is ``z = 0``); ``False`` still solves it.
        rank_tol: singular values of a level's weighted rows below this are
            treated as zero when building the next null-space projector.
    """

    backend = "none"

    def __init__(self, n: int, specs: list[LevelSpec], *, unconstrained_first: bool = False,
                 skip_trivial: bool = False, rank_tol: float = 1e-7) -> None:
        self.n = n
        self.specs = list(specs)
        self.unconstrained_first = unconstrained_first
        self.skip_trivial = skip_trivial
        self.rank_tol = rank_tol
        self.keep_tol = 1e-7
        self.n_var: list[int] = []
        self.n_in: list[int] = []
        carried = 0
        for spec in self.specs:
            self.n_var.append(n + spec.n_inequality)
            self.n_in.append(n + spec.n_inequality + carried)
            carried += spec.n_inequality
        self.n_backend_calls = 0
        self.n_cold_retries = 0

    # ---------------------------------------------------------------- backend
    def reset(self) -> None:
        """Forget warm starts."""

    def _solve_qp(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray, str, int]:
        """Solve level ``p``'s QP ``min 1/2 x'Hx + g'x, lo <= C x <= up``.

        Infinite bounds are ``+-INACTIVE_BOUND``.  Returns ``(x, status, iterations)``.

        Raises:
            SolverError: the backend failed (after its own retry) or returned non-finite x.
        """
        raise NotImplementedError

    # ---------------------------------------------------------------- cascade
    def solve(self, lower: np.ndarray, upper: np.ndarray,
              problems: list[LevelProblem]) -> HqpResult:
        """Run the cascade.

        Args:
            lower, upper: joint velocity bounds [rad/s] (``lower <= upper``).
            problems: one per level, in priority order.

        Returns:
            The joint velocity [rad/s] and one report per level (solve times in us).

        Raises:
            SolverError: a level's QP failed or returned non-finite values.
        """
        n = self.n
        dq = np.zeros(n)
        N = np.eye(n)
        carried_C: list[np.ndarray] = []
        carried_u: list[np.ndarray] = []
        reports: list[LevelReport] = []
        last = len(self.specs) - 1
        for p, (spec, prob) in enumerate(zip(self.specs, problems, strict=True)):
            obj = prob.objective
            sw = np.sqrt(np.maximum(obj.weight, 0.0))
            A = sw[:, None] * obj.J
            AN = A @ N
            r0 = sw * (obj.target - obj.J @ dq)
            ineq = prob.inequality
            own_active = (ineq is not None and ineq.d.size > 0
                          and bool(np.any(ineq.d < _INF_HALF)))
            if self.skip_trivial and not np.any(sw > 0.0) and not own_active:
                reports.append(LevelReport(spec.name, "skipped", 0, 0.0, skipped=True))
                w_opt = np.zeros(spec.n_inequality)
            else:
                z, w_opt, report = self._solve_level(p, spec, AN, r0, N, dq, lower, upper,
                                                     ineq, carried_C, carried_u)
                reports.append(report)
                dq = dq + N @ z
            if ineq is not None and spec.n_inequality:
                Cq = ineq.C @ dq
                carried_C.append(ineq.C)
                bound = np.where(ineq.d < _INF_HALF,
                                 np.maximum(ineq.d + np.maximum(w_opt, 0.0), Cq) + self.keep_tol,
                                 INACTIVE_BOUND)
                carried_u.append(bound)
            if p < last and A.shape[0]:
                N = self._project_out(N, AN[sw > 0.0])
        np.clip(dq, lower, upper, out=dq)
        return HqpResult(dq, reports)

    def _solve_level(self, p: int, spec: LevelSpec, AN: np.ndarray, r0: np.ndarray,
                     N: np.ndarray, dq: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                     ineq: InequalityRows | None, carried_C: list[np.ndarray],
                     carried_u: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, LevelReport]:
        n, m = self.n, spec.n_inequality
        t0 = time.perf_counter()
        if self.unconstrained_first:
            G = AN.T @ AN
            G[np.arange(n), np.arange(n)] += spec.damping
            z = np.linalg.solve(G, AN.T @ r0)
            if _feasible(z, N, dq, lower, upper, ineq, carried_C, carried_u):
                elapsed_us = (time.perf_counter() - t0) * 1e6
                return z, np.zeros(m), LevelReport(spec.name, "UNCONSTRAINED", 0, elapsed_us,
                                                   qp=False)
        n_var = n + m
        H = np.zeros((n_var, n_var))
        H[:n, :n] = AN.T @ AN
        H[np.arange(n), np.arange(n)] += spec.damping
        if m:
            H[np.arange(n, n_var), np.arange(n, n_var)] = spec.slack_weight
        g = np.zeros(n_var)
        g[:n] = -AN.T @ r0
        n_in = self.n_in[p]
        C = np.zeros((n_in, n_var))
        lo = np.full(n_in, -INACTIVE_BOUND)
        up = np.full(n_in, INACTIVE_BOUND)
        C[:n, :n] = N
        lo[:n] = np.minimum(lower - dq, 0.0)
        up[:n] = np.maximum(upper - dq, 0.0)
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
            up[row:row + k] = np.where(uk < _INF_HALF, np.maximum(uk - Ck @ dq, 0.0),
                                       INACTIVE_BOUND)
            row += k
        self.n_backend_calls += 1
        try:
            x, status, iters = self._solve_qp(p, H, g, C, lo, up)
        except SolverError as exc:
            raise SolverError(spec.name, exc.status) from exc
        elapsed_us = (time.perf_counter() - t0) * 1e6
        return x[:n].copy(), x[n:].copy(), LevelReport(spec.name, status, iters, elapsed_us)

    def _project_out(self, N: np.ndarray, AN: np.ndarray) -> np.ndarray:
        """``N`` minus the orthogonal projector onto the row space of ``AN``.

        Cholesky of the Gram matrix when ``AN`` has well-conditioned full row
        rank, else the SVD with singular values below ``rank_tol`` dropped.
        """
        if AN.shape[0] == 0:
            return N
        K = AN @ AN.T
        try:
            L = np.linalg.cholesky(K)
            d = np.diag(L)
            if d.min() > self.rank_tol and d.min() > 1e-6 * d.max():
                X = np.linalg.solve(L, AN)
                return N - X.T @ X
        except np.linalg.LinAlgError:
            pass
        _, s, Vt = np.linalg.svd(AN, full_matrices=False)
        Vr = Vt[s > self.rank_tol]
        return N - Vr.T @ Vr if Vr.shape[0] else N


def _feasible(z: np.ndarray, N: np.ndarray, dq: np.ndarray, lower: np.ndarray,
              upper: np.ndarray, ineq: InequalityRows | None,
              carried_C: list[np.ndarray], carried_u: list[np.ndarray]) -> bool:
    """Does ``dq + N z`` satisfy the box, the own rows (w = 0) and the kept rows (to 1e-9)?"""
    if not np.all(np.isfinite(z)):
        return False
    x = dq + N @ z
    tol = _FEAS_TOL
    if np.any(x < lower - tol) or np.any(x > upper + tol):
        return False
    if ineq is not None and ineq.d.size and np.any(ineq.C @ x > ineq.d + tol):
        return False
    return all(not np.any(Ck @ x > uk + tol)
               for Ck, uk in zip(carried_C, carried_u, strict=True))


def _finite_bounds(b: np.ndarray) -> np.ndarray:
    """``+-INACTIVE_BOUND`` (and beyond) as ``+-inf``."""
    out = b.copy()
    out[out >= _INF_HALF] = np.inf
    out[out <= -_INF_HALF] = -np.inf
    return out


class CasadiOsqpCascade(ReferenceCascade):
    """The paper's baseline: every level by OSQP through CasADi's ``conic`` interface.

    One ``casadi.conic(name, "osqp", {"h": ..., "a": ...}, opts)`` per level,
    with the structural sparsity of that level's Hessian (dense joint block,
    diagonal slack block) and constraint matrix, created once.  Each call is
    warm-started from the level's previous primal and dual solution
    (``x0``, ``lam_x0``, ``lam_a0``).  OSQP's tolerances are tightened and
    solution polishing is on, so the result agrees with proxsuite's to well
    below 1e-6 rad/s.

    Args:
        n, specs: as for :class:`ReferenceCascade`.
        eps_abs, eps_rel: OSQP absolute and relative tolerances.
        max_iter: OSQP iteration budget per level.
        osqp_options: extra OSQP settings (override the defaults above).

    Raises:
        ImportError: CasADi is not installed.
    """

    backend = "casadi-osqp"

    def __init__(self, n: int, specs: list[LevelSpec], *, eps_abs: float = 1e-10,
                 eps_rel: float = 0.0, max_iter: int = 20000,
                 osqp_options: dict[str, Any] | None = None, rank_tol: float = 1e-7) -> None:
        super().__init__(n, specs, unconstrained_first=False, skip_trivial=False,
                         rank_tol=rank_tol)
        import casadi as ca

        self._ca = ca
        osqp = {"verbose": False, "eps_abs": eps_abs, "eps_rel": eps_rel,
                "eps_prim_inf": 1e-12, "eps_dual_inf": 1e-12, "max_iter": max_iter,
                "polishing": True, "polish_refine_iter": 10}
        osqp.update(osqp_options or {})
        opts = {"osqp": osqp, "warm_start_primal": True, "warm_start_dual": True,
                "error_on_fail": False}
        self._solvers: list[Any] = []
        self._warm: list[tuple[Any, Any, Any] | None] = []
        carried = 0
        for p, spec in enumerate(specs):
            m = spec.n_inequality
            h_sp = ca.Sparsity.dense(n, n)
            a_sp = ca.Sparsity.dense(self.n_in[p], n)
            if m:
                h_sp = ca.diagcat(h_sp, ca.Sparsity.diag(m))
                a_sp = ca.horzcat(a_sp, ca.vertcat(ca.Sparsity(n, m), ca.Sparsity.diag(m),
                                                   ca.Sparsity(carried, m)))
            self._solvers.append(ca.conic(f"hqp_{spec.name}", "osqp",
                                          {"h": h_sp, "a": a_sp}, opts))
            self._warm.append(None)
            carried += m

    def reset(self) -> None:
        """Forget warm starts."""
        self._warm = [None] * len(self._solvers)

    def _solve_qp(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray, str, int]:
        solver = self._solvers[p]
        args: dict[str, Any] = {"h": H, "g": g, "a": C, "lba": _finite_bounds(lo),
                                "uba": _finite_bounds(up)}
        warm = self._warm[p]
        if warm is not None:
            args["x0"], args["lam_x0"], args["lam_a0"] = warm
        out = solver(**args)
        status = str(solver.stats()["return_status"])
        x = np.asarray(out["x"]).ravel()
        if status != "solved" or not np.all(np.isfinite(x)):
            # Cold retry: a stale warm start should never decide the outcome.
            self.n_cold_retries += 1
            for key in ("x0", "lam_x0", "lam_a0"):
                args.pop(key, None)
            out = solver(**args)
            status = str(solver.stats()["return_status"])
            x = np.asarray(out["x"]).ravel()
            if status != "solved" or not np.all(np.isfinite(x)):
                self._warm[p] = None
                raise SolverError(f"level {p}", status if np.all(np.isfinite(x))
                                  else "non-finite")
        self._warm[p] = (out["x"], out["lam_x"], out["lam_a"])
        return x, status, -1


class DaqpCascade(ReferenceCascade):
    """The cascade with DAQP (dual active set) as the level-QP backend.

    One ``daqp.Model`` per level, set up on the first solve and then updated
    in place; DAQP warm-starts from the previous cycle's working set.

    Args:
        n, specs: as for :class:`ReferenceCascade`.
        unconstrained_first: the exact shortcut of
            :class:`~app.hqp.solver.HierarchicalQP` before calling DAQP.
        primal_tol, dual_tol: DAQP tolerances.

    Raises:
        ImportError: daqp is not installed.
    """

    backend = "daqp"

    def __init__(self, n: int, specs: list[LevelSpec], *, unconstrained_first: bool = True,
                 primal_tol: float = 1e-9, dual_tol: float = 1e-12,
                 rank_tol: float = 1e-7) -> None:
        super().__init__(n, specs, unconstrained_first=unconstrained_first,
                         skip_trivial=unconstrained_first, rank_tol=rank_tol)
        import daqp

        self._daqp = daqp
        self._settings = {"primal_tol": primal_tol, "dual_tol": dual_tol, "iter_limit": 1000}
        self._models: list[Any] = [None] * len(self.specs)

    def reset(self) -> None:
        """Forget warm starts."""
        self._models = [None] * len(self.specs)

    def _solve_qp(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray, str, int]:
        lo_f, up_f = _finite_bounds(lo), _finite_bounds(up)
        model = self._models[p]
        if model is None:
            model = self._new_model(H, g, C, up_f, lo_f)
        else:
            flag = model.update(H=H, f=g, A=C, bupper=up_f, blower=lo_f)
            if flag < 0:
                model = self._new_model(H, g, C, up_f, lo_f)
        x, _, exitflag, info = model.solve()
        x = np.asarray(x)
        if exitflag < 1 or not np.all(np.isfinite(x)):
            self.n_cold_retries += 1
            model = self._new_model(H, g, C, up_f, lo_f)
            x, _, exitflag, info = model.solve()
            x = np.asarray(x)
            if exitflag < 1 or not np.all(np.isfinite(x)):
                self._models[p] = None
                raise SolverError(f"level {p}", f"daqp exitflag {exitflag}")
        self._models[p] = model
        return x, "solved", int(info.get("iterations", -1))

    def _new_model(self, H: np.ndarray, g: np.ndarray, C: np.ndarray, up: np.ndarray,
                   lo: np.ndarray) -> Any:
        model = self._daqp.Model()
        model.settings = self._settings
        flag, _ = model.setup(H, g, C, up, lo)
        if flag < 0:
            raise SolverError("setup", f"daqp setup exitflag {flag}")
        return model
