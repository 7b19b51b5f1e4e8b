"""Insertion limits: the trocar must stay on the shaft, between the flange and the wrist.

The RCM task keeps the shaft *line* through the trocar, but a line is infinite:
without a bound the tool could slide in until the flange enters the body, or
out until the wrist leaves it.  With the shaft origin ``p_a`` (at the flange),
unit axis ``s`` and trocar ``p_t``, the trocar sits at arc length
``sigma = s^T (p_t - p_a)`` along the shaft [m].  Differentiating with
``s_dot = w x s``::

    sigma_dot = -s^T v_a + (s x r)^T w,  r = p_t - p_a
              = J_sigma dq,  J_sigma = -s^T J_v + (s x r)^T J_w   (world-aligned)

and the bounds ``sigma_min <= sigma <= sigma_max`` become damper-style rows
(the remaining margin may shrink at rate ``gain`` [1/s])::

    -J_sigma dq <= gain (sigma - sigma_min)      J_sigma dq <= gain (sigma_max - sigma)

active only within ``influence_m`` of a bound (inactive rows are infinite).
``sigma_min`` bounds how deep the tool goes (the flange approaches the trocar),
``sigma_max`` how far it retracts (the wrist approaches the trocar).
They join the ``safety`` level, with slack, below the RCM.

The rows are linear in ``dq``; ``sigma`` is not.  Where the rows let the trocar
approach a bound at their rate, the second-order term of one Euler step (a few
millimetres of shaft motion per step at the joint step limit) carried it past
the bound: 0.03-0.08 mm in headless runs at 1-20 ms periods, 0.21 mm in the live
scene.  :func:`insertion_step_fraction` therefore checks the step on the exact
kinematics: it returns the largest fraction of the step that keeps the trocar
within the bounds (or, if it already lies outside, no farther out) to
:data:`STEP_TOL_M`; the controller scales the step by it.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from app.model.state import ArmState
from app.tasks.base import INACTIVE_BOUND, Limit

if TYPE_CHECKING:
    from app.control.configuration import Configuration
    from app.control.settings import Settings

INFLUENCE_M = 0.02
"""The rows switch on within this distance of a bound [m]."""
LINEAR_MARGIN_M = 5e-4
"""A step whose linear prediction keeps the trocar this far inside both bounds is not
checked on the exact kinematics [m]: the second-order term of one step stayed below
0.1 mm at the joint step limit (5 mrad), at every period from 0.1 to 20 ms."""
STEP_TOL_M = 1e-6
"""How far past a bound the checked step may leave the trocar [m]."""
STEP_SEARCH_ITERATIONS = 30
"""Most kinematics probes of :func:`insertion_step_fraction` after the whole step's."""
ARC_TOL_M = 1e-12
""":func:`insertion_step_fraction` stops once the inside end of its bracket is this
close to the bound [m] (the arc length's round-off is ~1e-16 m)."""
BRACKET_TOL = 2.0 ** -30
""":func:`insertion_step_fraction` stops once its bracket is this narrow (fraction of
the step)."""


@njit(cache=True)
def arc_length_row(s: np.ndarray, p: np.ndarray, J_lwa: np.ndarray, trocar: np.ndarray,
                   ncol: int, row: np.ndarray) -> float:
    """The trocar's arc length along the shaft ``sigma = s . (trocar - p)`` [m] and its
    Jacobian ``d sigma / dq`` into ``row[:ncol]`` [m/rad].

    ``s``, ``p``: unit shaft axis and shaft origin; ``J_lwa``: 6 x n world-aligned
    shaft Jacobian.  With the trocar fixed, ``d sigma = ds . r - s . dp`` where
    ``ds = w x s``: ``(s x r) . w - s . v``.
    """
    r0, r1, r2 = trocar[0] - p[0], trocar[1] - p[1], trocar[2] - p[2]
    sigma = s[0] * r0 + s[1] * r1 + s[2] * r2
    c0, c1, c2 = s[1] * r2 - s[2] * r1, s[2] * r0 - s[0] * r2, s[0] * r1 - s[1] * r0
    for j in range(ncol):
        row[j] = (-(s[0] * J_lwa[0, j] + s[1] * J_lwa[1, j] + s[2] * J_lwa[2, j])
                  + c0 * J_lwa[3, j] + c1 * J_lwa[4, j] + c2 * J_lwa[5, j])
    return sigma


@njit(cache=True)
def insertion_rows_into(s: np.ndarray, p: np.ndarray, J_lwa: np.ndarray, trocar: np.ndarray,
                        sigma_min_m: float, sigma_max_m: float, gain_per_s: float,
                        influence_m: float, inactive: float, C_out: np.ndarray,
                        d_out: np.ndarray) -> float:
    """Both rows into ``C_out`` (2 x n: ``-J_sigma``, ``+J_sigma``) and ``d_out`` (2,).

    ``s``, ``p``: unit shaft axis and shaft origin; ``J_lwa``: 6 x n world-aligned
    shaft Jacobian.  A bound farther than ``influence_m`` gets ``d = inactive``.
    Returns ``sigma`` [m].
    """
    sigma = arc_length_row(s, p, J_lwa, trocar, J_lwa.shape[1], C_out[1])
    for j in range(J_lwa.shape[1]):
        C_out[0, j] = -C_out[1, j]
    d_out[0] = gain_per_s * (sigma - sigma_min_m) if sigma - sigma_min_m < influence_m \
        else inactive
    d_out[1] = gain_per_s * (sigma_max_m - sigma) if sigma_max_m - sigma < influence_m \
        else inactive
    return sigma




def trocar_arc_length(state: ArmState, trocar_m: np.ndarray) -> float:
    """Position of the trocar along the shaft, from the tool base [m]."""
    return float(state.shaft_axis @ (trocar_m - state.shaft_origin))


def trocar_arc_jacobian(state: ArmState, trocar_m: np.ndarray) -> np.ndarray:
    """``d sigma / dq`` over the arm's driven joints (n_driven,): the upper row of
    :func:`insertion_rows_into`."""
    n = state.J_shaft_lwa.shape[1]
    row = np.empty(n)
    arc_length_row(state.shaft_axis, state.shaft_origin, state.J_shaft_lwa,
                   np.asarray(trocar_m, dtype=float), n, row)
    return row


@njit(cache=True)
def insertion_screen(R: np.ndarray, p: np.ndarray, J_shaft: np.ndarray, trocars: np.ndarray,
                     col0: np.ndarray, ncol: np.ndarray, dq: np.ndarray, dt_s: float,
                     screen: bool, sigma_min_m: float, sigma_max_m: float, influence_m: float,
                     margin_m: float, sigma_out: np.ndarray, check_out: np.ndarray) -> int:
    """Every arm's trocar arc length ``sigma`` [m] (into ``sigma_out``) from this cycle's
    shaft frames (``R``, ``p``, ``J_shaft``: per arm, as the insertion rows take them)
    and, with ``screen``, whether the step ``dq`` (all arms' columns) [rad/s] must be
    checked on the exact kinematics (:func:`insertion_step_fraction`; into
    ``check_out``): the trocar within ``influence_m`` of a bound and either outside
    the bounds or, by the linear prediction ``sigma + dt J_sigma dq``, within
    ``margin_m`` of one.  Returns how many arms need the check."""
    n_check = 0
    row = np.empty(J_shaft.shape[2])
    for i in range(trocars.shape[0]):
        nc, c0 = ncol[i], col0[i]
        sigma = arc_length_row(R[i, :, 2], p[i], J_shaft[i], trocars[i], nc, row)
        sigma_out[i] = sigma
        check = False
        if screen and not (sigma_min_m + influence_m < sigma < sigma_max_m - influence_m):
            rate = 0.0
            for j in range(nc):
                rate += row[j] * dq[c0 + j]
            predicted = sigma + dt_s * rate
            check = not (sigma_min_m <= sigma <= sigma_max_m
                         and sigma_min_m + margin_m < predicted < sigma_max_m - margin_m)
        check_out[i] = check
        if check:
            n_check += 1
    return n_check


@njit(cache=True)
def _insertion_level(R: np.ndarray, p: np.ndarray, J_shaft: np.ndarray, trocars: np.ndarray,
                     col0: np.ndarray, ncol: np.ndarray, on: bool, sigma_min_m: float,
                     sigma_max_m: float, gain_per_s: float, influence_m: float,
                     inactive: float, C: np.ndarray, d: np.ndarray) -> None:
    for i in range(trocars.shape[0]):
        c0, nc = col0[i], ncol[i]
        insertion_rows_into(R[i, :, 2], p[i], J_shaft[i, :, :nc], trocars[i], sigma_min_m,
                            sigma_max_m, gain_per_s, influence_m, inactive,
                            C[2 * i:2 * i + 2, c0:c0 + nc], d[2 * i:2 * i + 2])
        if not on:
            d[2 * i] = inactive
            d[2 * i + 1] = inactive


class InsertionLimits(Limit):
    """Two rows per arm: the trocar's arc length along the shaft stays within
    ``[tasks.shaft_trocar_min_m, tasks.shaft_trocar_max_m]`` (inactive when
    ``tasks.insertion_limits`` is off)."""

    name = "insertion"

    def n_rows(self, cfg: Configuration) -> int:
        return 2 * cfg.n_arms

    def fill(self, cfg: Configuration, settings: Settings, C: np.ndarray,
             d: np.ndarray) -> None:
        t = settings.tasks
        _insertion_level(cfg.R_shaft, cfg.p_shaft_m, cfg.J_shaft, cfg.trocars_m,
                         cfg.columns.col0, cfg.columns.ncol, t.insertion_limits,
                         t.shaft_trocar_min_m, t.shaft_trocar_max_m,
                         settings.insertion_rate_per_s, INFLUENCE_M, INACTIVE_BOUND, C, d)

    def value(self, cfg: Configuration, settings: Settings) -> np.ndarray:
        """Per arm ``(-sigma, sigma)`` [m] (the rows are ``-J_sigma``, ``J_sigma``)."""
        out = []
        for st, trocar in zip(cfg.states, cfg.trocars_m, strict=True):
            sigma = trocar_arc_length(st, trocar)
            out += [-sigma, sigma]
        return np.array(out)


def insertion_step_fraction(probe: ArmState, q: np.ndarray, dq_driven: np.ndarray,
                            dt_s: float, trocar_m: np.ndarray, sigma_now_m: float,
                            sigma_min_m: float, sigma_max_m: float) -> float:
    """The largest ``a`` in [0, 1] such that the joints ``q + a dq dt`` keep the trocar
    within ``[sigma_min_m, sigma_max_m]`` (within :data:`STEP_TOL_M`), or not farther
    outside than ``sigma_now_m`` where it already is outside.

    The crossing of the bound that the whole step passes is kept in a bracket: its
    inside end ``a_in`` (the trocar within the bounds; ``0`` at first) and its
    outside end (``1`` at first).  Each probe of the exact kinematics is placed at the
    bracket's root of the quadratic through both ends' arc lengths and the newest
    end's slope ``d sigma / d a = J_sigma(q_a) dq dt`` (the probe's Jacobian gives it;
    the middle of the bracket if the quadratic has no root inside).  Over one step the
    arc length is a quadratic to within its third-order term, also where the
    trocar sits at the bound and the step only grazes it (a double root, on which
    Newton's method converges only linearly: 10-15 probes): 2-4 probes, where
    bisection to 2^-30 of the step took 31 (~1 ms a cycle while a user pulls a tool
    against a bound).  It stops when the inside end is within :data:`ARC_TOL_M` of the
    bound or Newton's step from it is below :data:`BRACKET_TOL` of the step, or when
    the bracket is that narrow.  A trocar that starts within :data:`ARC_TOL_M` of the
    bound (where the last scaled step left it) takes one probe more, of the slope at
    ``a = 0``: ``0`` if the step starts outwards (the trocar holds at the bound).

    Args:
        probe: a scratch state of the arm (updated here).
        q: the arm's joints now [rad] (all of them).
        dq_driven: the step's velocities of its driven joints [rad/s].
        dt_s: the control period [s].
        trocar_m: the trocar [m].
        sigma_now_m: the trocar's arc length at ``q`` [m].
        sigma_min_m, sigma_max_m: the bounds [m].
    """
    lo = min(sigma_min_m - STEP_TOL_M, sigma_now_m)  # outside already: no farther
    hi = max(sigma_max_m + STEP_TOL_M, sigma_now_m)
    q = np.asarray(q, dtype=float)
    step = dt_s * np.asarray(dq_driven, dtype=float)
    n = len(step)
    trocar = np.asarray(trocar_m, dtype=float)

    def arc(a: float) -> tuple[float, float]:
        """``sigma(a)`` [m] and ``d sigma / d a`` [m] at ``q + a step``."""
        qa = q.copy()
        qa[:n] += a * step
        probe.update(qa)
        return trocar_arc_length(probe, trocar), float(trocar_arc_jacobian(probe, trocar) @ step)

    sigma, slope = arc(1.0)
    if lo <= sigma <= hi:
        return 1.0
    bound = hi if sigma > hi else lo  # f = sigma - bound: <= 0 inside for hi, >= 0 for lo
    a_in, f_in = 0.0, sigma_now_m - bound
    a_out, f_out = 1.0, sigma - bound
    newest_in = False
    if abs(f_in) <= ARC_TOL_M:
        # The trocar is at the bound already (the last step was scaled to it, or it is
        # outside and may go no farther): the root is a = 0 unless the step starts
        # inwards.  The bracket's roots would all fall on its inside end, so each probe
        # would halve it: 31 probes (~0.6-1.5 ms) every cycle a user pulls against it.
        _, slope = arc(0.0)
        if slope * f_out >= 0.0:
            return 0.0
        newest_in = True  # the quadratic through a = 0's slope
    for _ in range(STEP_SEARCH_ITERATIONS):
        a, f, other_a, other_f = ((a_in, f_in, a_out, f_out) if newest_in
                                  else (a_out, f_out, a_in, f_in))
        nxt = _bracket_root(a, f, slope, other_a, other_f)
        sigma, slope = arc(nxt)
        newest_in = lo <= sigma <= hi
        if newest_in:
            a_in, f_in = nxt, sigma - bound
            if abs(f_in) <= max(abs(slope) * BRACKET_TOL, ARC_TOL_M):
                break
        else:
            a_out, f_out = nxt, sigma - bound
        if abs(a_out - a_in) <= BRACKET_TOL:
            break
    return a_in


def _bracket_root(a: float, f: float, slope: float, b: float, f_b: float) -> float:
    """The root strictly between ``a`` and ``b`` of the quadratic ``p`` with ``p(a) = f``,
    ``p'(a) = slope``, ``p(b) = f_b`` (their middle if it has none there)."""
    h = b - a
    c = (f_b - f - slope * h) / (h * h)
    roots: tuple[float, ...]
    if c == 0.0:
        roots = (-f / slope,) if slope != 0.0 else ()
    else:
        disc = slope * slope - 4.0 * c * f
        if disc < 0.0:
            roots = ()
        else:
            sq = math.sqrt(disc)
            big = -0.5 * (slope + math.copysign(sq, slope))  # no cancellation
            roots = (f / big if big != 0.0 else 0.0, big / c)
    left, right = min(a, b), max(a, b)
    for t in roots:
        if left < a + t < right:
            return a + t
    return 0.5 * (a + b)
