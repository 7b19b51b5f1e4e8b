"""Other QP backends for the same cascade, for the benchmark.

Both classes subclass :class:`app.hqp.solver.HierarchicalQP` and replace only
its level-QP hook ``_solve_qp``: the formulation (null-space projector,
slack-optimal kept inequalities, joint-velocity box on every level, fixed
sizes) is the one the controller runs, so the benchmark can feed them the
problems the controller built in the same cycle and compare joint velocities
before comparing times.

- :class:`CasadiOsqpCascade`: the paper's set-up, CasADi's ``conic`` interface
  with the OSQP plugin, one solver object per level created once and
  warm-started from the previous cycle's primal and dual solution.  Every level
  is solved by OSQP (no unconstrained shortcut, no skipped level).
- :class:`DaqpCascade`: DAQP (dual active set), one ``daqp.Model`` per level,
  optionally with the exact unconstrained-first shortcut.

Every backend result is checked (status and finite values) before it is used; a
failure is retried once from a cold start and then raised as
:class:`~app.errors.SolverError`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from app.errors import SolverError
from app.hqp import HierarchicalQP, LevelSpec
from app.tasks.base import INACTIVE_BOUND

_INF_HALF = 0.5 * INACTIVE_BOUND


def _finite_bounds(b: np.ndarray) -> np.ndarray:
    """``+-INACTIVE_BOUND`` (and beyond) as ``+-inf``."""
    out = b.copy()
    out[out >= _INF_HALF] = np.inf
    out[out <= -_INF_HALF] = -np.inf
    return out


class CasadiOsqpCascade(HierarchicalQP):
    """The paper's baseline: every level by OSQP through CasADi's ``conic`` interface.

    One ``casadi.conic(name, "osqp", {"h": ..., "a": ...}, opts)`` per level,
    with the structural sparsity of that level's Hessian (dense joint block,
    diagonal slack block) and constraint matrix, created once.  Each call is
    warm-started from the level's previous primal and dual solution
    (``x0``, ``lam_x0``, ``lam_a0``).  OSQP's tolerances are tightened
    (``eps_abs = 1e-12``, ``eps_rel = 0``) and solution polishing is on: the
    levels' Hessians have eigenvalues down to the damping (1e-6), so a dual
    residual ``eps`` leaves an error of about ``eps / 1e-6`` in the flat
    directions; with these settings OSQP agrees with DAQP (an exact active-set
    method) to ~1e-7 rad/s on the bench's worst case.

    Args:
        n, specs: as for :class:`~app.hqp.solver.HierarchicalQP`.
        eps_abs, eps_rel: OSQP absolute and relative tolerances.
        max_iter: OSQP iteration budget per level.
        osqp_options: extra OSQP settings (override the defaults above).

    Raises:
        ImportError: CasADi is not installed.
    """

    backend = "casadi-osqp"

    def __init__(self, n: int, specs: list[LevelSpec], *, eps_abs: float = 1e-12,
                 eps_rel: float = 0.0, max_iter: int = 20000,
                 osqp_options: dict[str, Any] | None = None) -> None:
        super().__init__(n, specs, unconstrained_first=False, skip_trivial=False)
        self.n_cold_retries = 0
        self.n_kkt_accepted = 0
        import casadi as ca

        self._ca = ca
        osqp = {"verbose": False, "eps_abs": eps_abs, "eps_rel": eps_rel,
                "eps_prim_inf": 1e-12, "eps_dual_inf": 1e-12, "max_iter": max_iter,
                "polishing": True, "polish_refine_iter": 10}
        osqp.update(osqp_options or {})
        self.osqp_settings: dict[str, Any] = dict(osqp)
        opts: dict[str, Any] = {"osqp": osqp, "warm_start_primal": True,
                                "warm_start_dual": True, "error_on_fail": False}
        self._solvers: list[Any] = []
        self._warm: list[tuple[Any, Any, Any] | None] = []
        carried = 0
        for spec in specs:
            m = spec.n_inequality
            h_sp = ca.Sparsity.dense(n, n)
            a_sp = ca.Sparsity.dense(n + m + carried, n)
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
        x, status, out = self._call(solver, args, H, g, C, lo, up)
        if x is None:
            # Cold retry: a stale warm start should never decide the outcome.
            self.n_cold_retries += 1
            for key in ("x0", "lam_x0", "lam_a0"):
                args.pop(key, None)
            x, status, out = self._call(solver, args, H, g, C, lo, up)
            if x is None:
                self._warm[p] = None
                raise SolverError(f"level {p}", status)
        self._warm[p] = (out["x"], out["lam_x"], out["lam_a"])
        return x, status, -1

    def _call(self, solver: Any, args: dict[str, Any], H: np.ndarray, g: np.ndarray,
              C: np.ndarray, lo: np.ndarray, up: np.ndarray
              ) -> tuple[np.ndarray | None, str, dict[str, Any]]:
        """One OSQP call; ``x`` is None unless the result is usable.

        Usable: status ``solved`` with finite ``x``, or (``solved inaccurate`` /
        ``maximum iterations reached``) with a solution that passes
        :func:`kkt_satisfied` -- at ``eps_abs = 1e-12`` OSQP sometimes stalls just
        above the tolerance with an exact answer in hand.
        """
        out = solver(**args)
        status = str(solver.stats()["return_status"])
        x = np.asarray(out["x"]).ravel()
        if not np.all(np.isfinite(x)):
            return None, f"{status} (non-finite)", out
        if status == "solved":
            return x, status, out
        if status in ("solved inaccurate", "maximum iterations reached") and kkt_satisfied(
                H, g, C, lo, up, x, np.asarray(out["lam_a"]).ravel(),
                np.asarray(out["lam_x"]).ravel()):
            self.n_kkt_accepted += 1
            return x, f"{status} (KKT checked)", out
        return None, status, out


def kkt_satisfied(H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray, up: np.ndarray,
                  x: np.ndarray, lam_a: np.ndarray, lam_x: np.ndarray,
                  tol: float = 1e-10) -> bool:
    """Is ``x`` (with CasADi's multipliers) optimal for ``min 1/2 x'Hx + g'x, lo <= Cx <= up``?

    Checks primal feasibility, stationarity ``H x + g + C' lam_a + lam_x = 0``
    and complementarity (a positive ``lam_a`` only on an upper bound, a negative
    one only on a lower bound), all to ``tol`` in absolute terms.
    """
    Cx = C @ x
    if np.any(Cx > up + tol) or np.any(Cx < lo - tol):
        return False
    if np.max(np.abs(H @ x + g + C.T @ lam_a + lam_x), initial=0.0) > tol:
        return False
    on_upper = lam_a > 0.0
    on_lower = lam_a < 0.0
    if np.any(on_upper & (up >= _INF_HALF)) or np.any(on_lower & (lo <= -_INF_HALF)):
        return False
    comp = np.concatenate([lam_a[on_upper] * (up - Cx)[on_upper],
                           -lam_a[on_lower] * (Cx - lo)[on_lower]])
    return bool(np.max(comp, initial=0.0) <= tol)


class DaqpCascade(HierarchicalQP):
    """The cascade with DAQP (dual active set) as the level-QP backend.

    One ``daqp.Model`` per level, set up on the first solve and then updated
    in place; DAQP warm-starts from the previous cycle's working set.

    Args:
        n, specs: as for :class:`~app.hqp.solver.HierarchicalQP`.
        unconstrained_first: the exact shortcut of
            :class:`~app.hqp.solver.HierarchicalQP` before calling DAQP.
        primal_tol, dual_tol: DAQP tolerances.

    Raises:
        ImportError: daqp is not installed.
    """

    backend = "daqp"

    def __init__(self, n: int, specs: list[LevelSpec], *, unconstrained_first: bool = True,
                 primal_tol: float = 1e-9, dual_tol: float = 1e-12) -> None:
        super().__init__(n, specs, unconstrained_first=unconstrained_first,
                         skip_trivial=unconstrained_first)
        self.n_cold_retries = 0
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
