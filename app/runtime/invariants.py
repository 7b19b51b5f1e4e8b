"""Safety invariants checked on every control cycle, inside the control loop.

:class:`InvariantMonitor` is fed each cycle's input joint state and
:class:`~app.control.controller.StepResult` (``observe``) and keeps counters only: no
per-cycle allocation beyond a few small temporaries, one numpy call and one
compiled one (:func:`limit_excess`) on the fast path (~5 us per cycle on the
2-core target, timed over 20 000 calls with a real two-arm step result).  The
loop publishes :meth:`InvariantMonitor.summary` with its statistics
(:attr:`~app.runtime.snapshot.LoopStats.invariants`), so in process mode the parent
reads what the child checked.

Invariants (a cycle that breaks one is counted once per kind):

- every joint position and velocity is finite (and so are the RCM error and
  the pair distances);
- every driven joint is within its position limits (to :data:`LIMIT_TOL_RAD`);
- every arm's RCM error is below :data:`RCM_LIMIT_M`;
- every collision pair is at or beyond the safety distance, or is listed in
  ``StepResult.contacts`` (a *reported* contact: counted, not a violation);
- failed solves are counted (the arms hold still; not a violation by itself).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from app.control.controller import StepResult
from app.limits.joint_limits import limit_excess
from app.model.robot import ArmModel

RCM_LIMIT_M = 1e-4
"""Largest allowed RCM error (trocar to shaft line) [m]: 0.1 mm."""
LIMIT_TOL_RAD = 1e-9
"""Numerical tolerance on the joint position limits [rad] (rounding of ``q + dq dt``)."""

_max = np.maximum.reduce
_NO_BOUND = 1e300
"""Half-width of the velocity entries of the check buffer (only inf and NaN exceed it)."""


class InvariantSummary(NamedTuple):
    """Counters of an :class:`InvariantMonitor` at one instant.

    Attributes:
        cycles: control cycles observed.
        wall_s: ``time.monotonic()`` when the summary was taken [s] (system-wide
            clock, comparable across processes).
        max_rcm_error_m: largest RCM error of any arm in any cycle [m].
        min_distance_m: smallest pair distance in any cycle [m] (``inf``: no pairs).
        contact_cycles: cycles with at least one reported contact (a pair
            below the safety distance, listed in ``StepResult.contacts``).
        failed_solves: cycles whose solve failed (``StepResult.ok`` false).
        non_finite: cycles with a NaN or infinity in the joint positions, joint
            velocities, RCM errors or distances.
        limit_violations: cycles with a driven joint beyond its limits.
        max_limit_excess_rad: largest excursion beyond a joint limit [rad] (0 if none).
        rcm_violations: cycles with an RCM error of at least :data:`RCM_LIMIT_M`.
        unreported_contacts: cycles with a pair below the safety distance that
            ``StepResult.contacts`` does not list.
        first_violation: what broke first, with its cycle (empty if nothing did).
        first_failure: the first failed solve's message, with its cycle (empty if none).
    """

    cycles: int
    wall_s: float
    max_rcm_error_m: float
    min_distance_m: float
    contact_cycles: int
    failed_solves: int
    non_finite: int
    limit_violations: int
    max_limit_excess_rad: float
    rcm_violations: int
    unreported_contacts: int
    first_violation: str
    first_failure: str = ""

    @property
    def violations(self) -> int:
        """Cycles that broke an invariant, summed over the kinds."""
        return (self.non_finite + self.limit_violations + self.rcm_violations
                + self.unreported_contacts)

    @property
    def ok(self) -> bool:
        """No invariant was broken (contacts and failed solves are only counted)."""
        return self.violations == 0


EMPTY_SUMMARY = InvariantSummary(0, 0.0, 0.0, math.inf, 0, 0, 0, 0, 0.0, 0, 0, "")


class InvariantMonitor:
    """Checks the invariants of every control cycle and accumulates counters.

    Counters survive :meth:`configure` (scenario switches, live settings), so a
    soak reports every cycle the loop ran.

    Args:
        arms: the arm models (their joint limits).
        safety_distance_m: the controller's safety distance [m]: one for every pair, or
            each pair's own ((P,), the controller's ``settings.safety_m``: an organ
            may have its own, see :class:`app.control.settings.Settings`).
        pair_labels: label of every collision pair, in the controller's order.
    """

    def __init__(self, arms: Sequence[ArmModel], safety_distance_m: float | np.ndarray,
                 pair_labels: Sequence[str]) -> None:
        self.cycles = 0
        self.max_rcm_error_m = 0.0
        self.min_distance_m = math.inf
        self.contact_cycles = 0
        self.failed_solves = 0
        self.non_finite = 0
        self.limit_violations = 0
        self.max_limit_excess_rad = 0.0
        self.rcm_violations = 0
        self.unreported_contacts = 0
        self.first_violation = ""
        self.first_failure = ""
        self._mid = np.zeros(0)
        self._half = np.zeros(0)
        self._buf = np.zeros(0)
        self._nq = 0
        self._driven: tuple[int, ...] = ()
        self._safety = np.zeros(0)
        self._safety_max = 0.0
        self._labels: tuple[str, ...] = ()
        self.configure(arms, safety_distance_m, pair_labels)

    def configure(self, arms: Sequence[ArmModel], safety_distance_m: float | np.ndarray,
                  pair_labels: Sequence[str]) -> None:
        """Adopt new limits, safety distance [m] and pairs; the counters are kept."""
        lower = np.concatenate([a.q_lower[:a.n_driven] for a in arms])
        upper = np.concatenate([a.q_upper[:a.n_driven] for a in arms])
        n_dq = lower.size  # one velocity per driven joint
        self._driven = tuple(a.n_driven for a in arms)
        self._mid = np.concatenate([0.5 * (lower + upper), np.zeros(n_dq)])
        self._half = np.concatenate([0.5 * (upper - lower) + LIMIT_TOL_RAD,
                                     np.full(n_dq, _NO_BOUND)])
        self._nq = lower.size
        self._buf = np.empty_like(self._mid)
        limit_excess(self._buf.copy(), self._mid, self._half)  # loaded before the loop runs
        self._labels = tuple(pair_labels)
        safety = np.asarray(safety_distance_m, dtype=float)
        self._safety = np.broadcast_to(safety, (len(self._labels),)).copy() if safety.ndim == 0 \
            else safety.copy()
        if self._safety.shape != (len(self._labels),):
            raise ValueError(f"{self._safety.size} safety distances for "
                             f"{len(self._labels)} pairs")
        # The per-cycle check compares the smallest distance with the largest safety
        # distance; only then are the pairs looked at one by one.
        self._safety_max = float(self._safety.max()) if self._safety.size else 0.0

    # ------------------------------------------------------------ per cycle
    def observe(self, q: Sequence[np.ndarray], res: StepResult) -> bool:
        """Check one cycle: joint positions ``q`` [rad] (one vector per arm, the
        state ``res`` was computed at) and its result.  Returns whether it held."""
        self.cycles += 1
        buf, mid, half = self._buf, self._mid, self._half
        # One buffer holds the driven joints and the velocities of all arms:
        # |x - mid| - half is > 0 beyond a joint limit or for an infinite
        # velocity (half = 1e300 there), NaN for a NaN; the max propagates NaN.
        np.concatenate((*[qi[:n] for qi, n in zip(q, self._driven, strict=True)], *res.dq),
                       out=buf)
        excess = limit_excess(buf, mid, half)
        rcm = 0.0
        dmin = math.inf
        for a in res.arms:
            r = a.rcm_error_m
            rcm = r if r > rcm or r != r else rcm
            m = a.min_distance_m
            dmin = m if m < dmin or m != m else dmin
        held = True
        if not (excess <= 0.0 and math.isfinite(rcm) and dmin == dmin):
            held = self._slow_path(q, res, rcm, dmin)
        if rcm > self.max_rcm_error_m:
            self.max_rcm_error_m = rcm
        if rcm >= RCM_LIMIT_M:
            held = self._violation("rcm", f"RCM error {rcm * 1e3:.4f} mm")
        if dmin < self.min_distance_m:
            self.min_distance_m = dmin
        if not res.ok:
            self.failed_solves += 1
            if not self.first_failure:
                self.first_failure = f"cycle {self.cycles}: {res.message}"
        if dmin < self._safety_max:
            held = self._check_contacts(res) and held
        return held

    # ------------------------------------------------------------ rare paths
    def _slow_path(self, q: Sequence[np.ndarray], res: StepResult, rcm: float,
                   dmin: float) -> bool:
        """Classify a cycle that failed the fast checks."""
        finite_q = all(bool(np.all(np.isfinite(qi))) for qi in q)
        finite_dq = all(bool(np.all(np.isfinite(d))) for d in res.dq)
        if not (finite_q and finite_dq and math.isfinite(rcm) and dmin == dmin):
            what = [name for name, good in (("q", finite_q), ("dq", finite_dq),
                                            ("RCM error", math.isfinite(rcm)),
                                            ("distance", dmin == dmin)) if not good]
            return self._violation("non_finite", "non-finite " + ", ".join(what))
        excess_q = float(_max(self._buf[:self._nq])) if self._nq else 0.0
        if excess_q > 0.0:
            excess_q += LIMIT_TOL_RAD
            self.max_limit_excess_rad = max(self.max_limit_excess_rad, excess_q)
            return self._violation("limit", f"joint {excess_q:.3g} rad beyond its limit")
        return True  # a finite velocity beyond 1e300 rad/s (not an invariant here)

    def _check_contacts(self, res: StepResult) -> bool:
        """A pair is below the safety distance: it must be a reported contact."""
        if res.contacts:
            self.contact_cycles += 1
        listed = set(res.contacts)
        labels = self._labels
        dist = res.batch.distance_m
        if dist.shape != self._safety.shape:
            return self._violation("contact", f"{dist.size} pair distances for "
                                   f"{self._safety.size} pairs")
        missing = [labels[k] for k in np.flatnonzero(dist < self._safety)
                   if labels[k] not in listed]
        if missing:
            return self._violation("contact", "unreported contact " + ", ".join(missing))
        return True

    def _violation(self, kind: str, text: str) -> bool:
        if kind == "non_finite":
            self.non_finite += 1
        elif kind == "limit":
            self.limit_violations += 1
        elif kind == "rcm":
            self.rcm_violations += 1
        else:
            self.unreported_contacts += 1
        if not self.first_violation:
            self.first_violation = f"cycle {self.cycles}: {text}"
        return False

    # ------------------------------------------------------------ reading
    def summary(self) -> InvariantSummary:
        """The counters now (an immutable copy)."""
        return InvariantSummary(self.cycles, time.monotonic(), self.max_rcm_error_m,
                                self.min_distance_m, self.contact_cycles, self.failed_solves,
                                self.non_finite, self.limit_violations,
                                self.max_limit_excess_rad, self.rcm_violations,
                                self.unreported_contacts, self.first_violation,
                                self.first_failure)
