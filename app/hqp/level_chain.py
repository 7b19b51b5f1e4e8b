"""The solvers of one level's QP, tried in turn until one answers (the fallback chain).

A level the cascade's shortcut cannot serve (:mod:`app.hqp.solver`) is solved here:
DAQP first, then a primal active-set method from the level's known feasible point,
then DAQP with proximal regularisation and with a relaxed margin
(:meth:`LevelQpChain.solve` gives the order and why).  The proxsuite solvers, one per
level and warm-started across cycles, are kept here for ``backend="proxsuite"``.
"""

from __future__ import annotations

import numpy as np
import proxsuite

from app.errors import SolverError
from app.hqp import dense, qp_solvers
from app.hqp.levels import LevelSpec

_PROX = proxsuite.proxqp
_SOLVED = _PROX.QPSolverOutput.PROXQP_SOLVED
RELAXED_MARGIN = 1e-5
"""The margin around ``z = 0`` of the last DAQP attempt [rad/s or the rows' units]."""
PROXIMAL_EPS = 1e-4
"""DAQP's proximal regularisation for a later attempt (after the active set): it
solves some of the levels plain DAQP calls infeasible (see docs/design.md)."""


class LevelQpChain:
    """The level-QP solvers of a cascade and the order they are tried in.

    Args:
        n: number of joint velocities (all arms stacked).
        specs: the cascade's levels, from the highest priority to the lowest.
        backend: ``"daqp"`` (DAQP first) or ``"proxsuite"`` (proxsuite dense,
            warm-started, before the DAQP chain).
        eps_abs, max_iter, max_iter_in: proxsuite's settings
            (:class:`app.hqp.solver.HierarchicalQP` documents them).
    """

    def __init__(self, n: int, specs: list[LevelSpec], backend: str, eps_abs: float,
                 max_iter: int, max_iter_in: int) -> None:
        self.n = n
        self.backend = backend
        self.names = tuple(spec.name for spec in specs)
        self.n_inequality = tuple(spec.n_inequality for spec in specs)
        self._qps: list[proxsuite.proxqp.dense.QP] = []
        self._initialised: list[bool] = []
        carried = 0
        for spec in specs:
            n_var = n + spec.n_inequality
            n_in = n + spec.n_inequality + carried
            qp = _PROX.dense.QP(n_var, 0, n_in)
            qp.settings.eps_abs = eps_abs
            qp.settings.eps_rel = 0.0
            qp.settings.max_iter = max_iter
            # proxsuite also iterates inside each outer iteration (default 1500): a
            # level DAQP refused with a 1e100 weight spun for 20-30 s per call.
            qp.settings.max_iter_in = max_iter_in
            qp.settings.verbose = False
            # The default infeasibility thresholds (1e-4) mistake a small damping
            # for an unbounded direction; our levels are feasible by construction.
            qp.settings.eps_primal_inf = 1e-12
            qp.settings.eps_dual_inf = 1e-12
            self._qps.append(qp)
            self._initialised.append(False)
            carried += spec.n_inequality
        self.daqp = qp_solvers.DaqpCalls(n + max((s.n_inequality for s in specs), default=0),
                                          n + carried)

    def reset(self) -> None:
        """Forget proxsuite's warm starts."""
        self._initialised = [False] * len(self._qps)

    def solve(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray, str, int]:
        """Solve level ``p``'s QP ``min 1/2 x'Hx + g'x s.t. lo <= C x <= up``.

        Bounds beyond ``+-INACTIVE_BOUND/2`` are infinite.  Returns ``(x, status, iterations)``.

        The attempts, in order (``backend`` puts proxsuite first instead):

        1. DAQP; 2. a primal active-set method from the level's known feasible point
        (:func:`app.hqp.qp_solvers.primal_active_set`, exact, ~0.1-0.3 ms); only if it hits its
        iteration cap: 3. DAQP with proximal regularisation (:data:`PROXIMAL_EPS`);
        4. DAQP with the relaxed margin (:data:`RELAXED_MARGIN`); 5. the active-set
        method's last (feasible) iterate.  ``backend="proxsuite"`` tries proxsuite
        (warm-started) before all of them.

        Every level is feasible by construction (``z = 0`` with the optimal slack of
        its own rows keeps the higher levels' solution), but its feasible set can be a
        sliver: a low-rank projector as box rows, joints pinned at a limit, nearly
        parallel damper rows, all active within 1e-8 of ``z = 0``.  Each solver has
        been seen to call such a level infeasible; the primal method, which starts
        feasible, cannot.  Only a non-finite problem raises.
        """
        if not dense.qp_is_finite(H, g, C, lo, up):
            raise SolverError(self.names[p], "non-finite level problem")
        x0 = qp_solvers.feasible_point(up, self.n, self.n_inequality[p])
        capped: list[np.ndarray] = []

        def active_set(p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                       up: np.ndarray) -> tuple[np.ndarray | None, str, int]:
            x, converged, iterations = qp_solvers.primal_active_set(H, g, C, lo, up, x0)
            if converged:
                return x, "ACTIVE_SET_SOLVED", iterations
            capped.append(x)
            return None, "ACTIVE_SET_CAPPED", iterations

        attempts = [self._try_daqp, active_set, self._try_daqp_proximal, self._try_daqp_relaxed]
        if self.backend == "proxsuite":
            # proxsuite first, warm-started.  It is not in the DAQP chain: on the levels
            # that reach this far it only hit its iteration cap, ~50 ms each, enough to
            # spend a cycle's time budget (a 3-minute soak lost a cycle to it).
            attempts.insert(0, self._try_proxsuite)
        names = []
        for attempt in attempts:
            x, name, iterations = attempt(p, H, g, C, lo, up)
            names.append(name)
            if x is not None:
                return x, "->".join(names), iterations
        # Every solver refused: the active set's last iterate is feasible and no worse
        # than keeping the higher levels' solution.
        names.append("ACTIVE_SET_ITERATE")
        return capped[0], "->".join(names), qp_solvers.ACTIVE_SET_ITER

    def _try_daqp(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray, lo: np.ndarray,
                  up: np.ndarray) -> tuple[np.ndarray | None, str, int]:
        x, ok, it = qp_solvers.daqp_solve(H, g, C, lo, up, self.daqp)
        return (x if ok else None), qp_solvers.daqp_status("DAQP", "DAQP_SOLVED", x, ok), it

    def _try_daqp_proximal(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray,
                           lo: np.ndarray, up: np.ndarray) -> tuple[np.ndarray | None, str, int]:
        x, ok, it = qp_solvers.daqp_solve(H, g, C, lo, up, self.daqp,
                                           eps_prox=PROXIMAL_EPS)
        status = qp_solvers.daqp_status("DAQP_PROXIMAL", "DAQP_PROXIMAL_SOLVED", x, ok)
        return (x if ok else None), status, it

    def _try_daqp_relaxed(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray,
                          lo: np.ndarray, up: np.ndarray) -> tuple[np.ndarray | None, str, int]:
        """The margin around ``z = 0`` widened to :data:`RELAXED_MARGIN`: the result may
        exceed a kept row or the box by at most that much [rad/s, m/s]; the box is
        clipped after the cascade."""
        x, ok, it = qp_solvers.daqp_solve(H, g, C, np.minimum(lo, -RELAXED_MARGIN),
                                          np.maximum(up, RELAXED_MARGIN), self.daqp)
        return (x if ok else None), qp_solvers.daqp_status("DAQP_RELAXED", "DAQP_RELAXED", x,
                                                           ok), it

    def _try_proxsuite(self, p: int, H: np.ndarray, g: np.ndarray, C: np.ndarray,
                       lo: np.ndarray, up: np.ndarray) -> tuple[np.ndarray | None, str, int]:
        """proxsuite dense, warm-started from the previous cycle when it is the first
        attempt (``backend="proxsuite"``), otherwise cold."""
        qp = self._qps[p]
        warm = self.backend == "proxsuite" and self._initialised[p]
        if warm:
            qp.update(H, g, None, None, C, lo, up)
            qp.solve()
        if not warm or qp.results.info.status != _SOLVED:
            # A stale warm start can mislead the infeasibility detection when the active
            # set changes abruptly: solve cold.  (proxsuite 0.8.0 trap: no warm start
            # from a previous result before the first solve.)
            qp.settings.initial_guess = _PROX.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
            qp.init(H, g, None, None, C, lo, up)
            qp.solve()
            qp.settings.initial_guess = _PROX.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        info = qp.results.info
        x = qp.results.x
        ok = info.status == _SOLVED and bool(np.all(np.isfinite(x)))
        self._initialised[p] = ok
        return (x.copy() if ok else None), info.status.name, int(info.iter)
