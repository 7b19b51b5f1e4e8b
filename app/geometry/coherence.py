"""Temporal coherence of the pair distances: a cycle measures only the pairs that may
have come near (closed form where a pair has one, coal otherwise), then their
Jacobian rows, in two compiled calls around coal (:meth:`PairCoherence.batch`)."""

from __future__ import annotations

import math

import coal
import numpy as np
from numba import njit

from app.geometry.capsules import CapsuleLayout
from app.geometry.closest import (
    PAIR_CAPSULE_OBSTACLE,
    PAIR_CAPSULES,
    PAIR_COAL,
    PAIR_SPHERE,
    measure_pairs,
)
from app.geometry.pairs import LINK_INDEX, CollisionPair, PairBatch, PairIndex, pair_rows
from app.model.collision import CapsuleShape

COHERENCE_BAND_M = 0.010
"""A pair may go unmeasured only while it is at least this much farther than its
activation and damper influence distances [m] (:class:`PairCoherence`)."""


COHERENCE_SLACK_M = 0.0005
"""... and only until its shapes may have moved this much since it was measured [m]:
an unmeasured pair's distance is then never above the truth and at most twice this
below it."""


class PairCoherence:
    """Temporal coherence of the pair distances: far pairs are not measured every cycle.

    Distance is 1-Lipschitz in the shapes' Hausdorff distance: if since pair ``k``
    was measured at ``d_k`` no point of shape A moved more than ``m_a`` and none
    of B more than ``m_b``, then now ``d >= d_k - m_a - m_b``.  The bounds:

    - a capsule (a segment swept by a ball) moves by at most the larger of its
      axis end points' displacements;
    - an obstacle placed at ``c`` with rotation ``R``, all of its points within
      ``rho`` of ``c``: ``|c - c_k| + rho ||R - R_k||_F``.

    A pair is measured again when that lower bound is within its threshold
    ``far_m`` (the controller passes the larger of its activation and damper
    influence distances plus :data:`COHERENCE_BAND_M`) or the shapes may have
    moved more than :data:`COHERENCE_SLACK_M`; otherwise its distance is reported
    as the lower bound and its witness points and normal as last measured.  Beyond
    ``far_m`` a pair has no effect on the control (transition gain 0, damper row
    inactive), so the joint velocities are the same as with every pair measured;
    only far distances are reported to within twice the slack, never above the truth.
    In a static scene nothing is measured twice.

    Args:
        pairs: the pairs, in order.
        capsules: every arm's capsules (in arm order), the shapes the pairs refer to.
        obstacles: the obstacle shapes (``geometry``, ``transform``).
    """

    def __init__(self, pairs: list[CollisionPair], capsules: list[list[CapsuleShape]],
                 obstacles: list) -> None:
        self.pairs = pairs
        flat = [c for arm in capsules for c in arm]
        where = {id(c): k for k, c in enumerate(flat)}
        self._link = np.array([3 * arm + LINK_INDEX[c.spec.frame]
                               for arm, caps in enumerate(capsules) for c in caps], dtype=np.int64)
        """Per capsule, the link carrying it."""
        self._z = np.array([[c.spec.z0_m, c.spec.z1_m] for c in flat]).reshape(-1, 2)
        """Per capsule, its axis end points along the link's z [m]."""
        P = len(pairs)
        self.table = np.full((P, 3), -1, dtype=np.int64)
        """Per pair: capsule A, capsule B (tool-tool) or -1, obstacle B or -1."""
        for k, p in enumerate(pairs):
            self.table[k, 0] = where[id(p.capsule_a)]
            if p.capsule_b is not None:
                self.table[k, 1] = where[id(p.capsule_b)]
            elif p.obstacle_index is not None:
                self.table[k, 2] = p.obstacle_index
        self.kind = np.array([_pair_kind(p) for p in pairs], dtype=np.int64)
        """Per pair, closed form or coal (:data:`app.geometry.closest.PAIR_COAL` ...)."""
        self._capsule_radius_m = np.array([c.spec.radius_m for c in flat])
        sizes = np.array([_radius_and_half(o.geometry) for o in obstacles]).reshape(-1, 2)
        self._obstacle_radius_m = sizes[:, 0].copy()
        self._obstacle_half_m = sizes[:, 1].copy()
        self._rest = np.zeros(P, dtype=np.int64)
        self.reach_m = np.array([_reach_m(o.geometry) for o in obstacles])
        """Per obstacle, how far its points lie from its origin at most [m]."""
        self.ref_a = np.zeros((P, 2, 3))
        self.ref_b = np.zeros((P, 2, 3))
        self.ref_R = np.zeros((P, 3, 3))
        self.d_ref = np.full(P, -np.inf)
        self.p_a = np.zeros((P, 3))
        self.p_b = np.zeros((P, 3))
        self.normal = np.zeros((P, 3))
        self._ends = np.zeros((len(flat), 2, 3))
        self._need = np.zeros(P, dtype=np.bool_)
        self._idx = np.zeros(P, dtype=np.int64)
        self.measured = 0
        """Pairs measured in the last cycle."""
        self.layout: CapsuleLayout | None = None
        """The layout that places the capsules, when it places only those of coal's
        pairs (:class:`CapsuleLayout`): a closed-form pair that falls back to coal has
        its capsules placed first.  ``None``: every capsule is placed."""

    def batch(self, R_links: np.ndarray, o_links: np.ndarray, J_lwa: np.ndarray,
              motion: np.ndarray, rotations: np.ndarray, far_m: np.ndarray,
              index: PairIndex, col0: np.ndarray, ncol: np.ndarray, n_total: int) -> PairBatch:
        """The cycle's pairs, measuring only those that need it (obstacles placed;
        capsules placed where coal measures them), with their Jacobian rows.

        Args:
            R_links, o_links: every arm's link rotations and origins [m], link
                ``3 * arm + {shaft, wrist, jaw}``.
            J_lwa: (k, >= 3, 6, W) every arm's world-aligned link Jacobians, frames
                shaft, wrist, jaw first (:class:`app.model.kinematics.ArmKinematics`'s
                stack), zero beyond an arm's columns.
            motion: :func:`obstacle_motion` rows (velocity, angular velocity, centre).
            rotations: (m, 3, 3) the obstacles' orientations.
            far_m: (P,) the distance beyond which a pair need not be measured [m]
                (infinite: every pair is).
            index, col0, ncol, n_total: the pair layout and the stacked columns.
        """
        distance = np.empty(len(self.pairs))
        centres_m = motion[:, 6:9]
        n_idx, m = _measure_needed(
            self.table, self._link, self._z, R_links, o_links, centres_m, rotations,
            self.reach_m, self.ref_a, self.ref_b, self.ref_R, self.d_ref, far_m,
            COHERENCE_SLACK_M, self._ends, distance, self._need, self._idx, self.kind,
            self._capsule_radius_m, self._obstacle_radius_m, self._obstacle_half_m, self.p_a,
            self.p_b, self.normal, self._rest)
        if m:
            self.measure_rest(distance, m)
        self.measured = n_idx
        p_a, p_b, J, d_dot_ext = _commit_and_rows(
            self._idx[:n_idx], self.table, self._ends, centres_m, rotations, self.ref_a,
            self.ref_b, self.ref_R, self.d_ref, distance, self.p_a, self.p_b, self.normal,
            J_lwa, o_links, index.rows, motion, col0, ncol, n_total)
        return PairBatch(distance, p_a, p_b, J, d_dot_ext)

    def measure_rest(self, distance: np.ndarray, m: int) -> None:
        """Coal's share of a cycle: the first ``m`` pairs the plan left to it
        (:func:`_measure_needed`'s ``rest``), their distances into ``distance`` [m].

        With a layout, the capsules of these pairs (and only these) get their coal
        placements of the cycle first, each once: a pair the plan did not ask for
        needs none, and placing every capsule of a coal pair each cycle cost ~1 us a
        capsule (16 us of an anatomy cycle)."""
        pairs, layout, table = self.pairs, self.layout, self.table
        placed: set[int] = set()
        for k in self._rest[:m].tolist():
            if layout is not None:
                a, b, _ = table[k].tolist()
                if a not in placed:
                    layout.place_one(a)
                    placed.add(a)
                if b >= 0 and b not in placed:
                    layout.place_one(b)
                    placed.add(b)
            distance[k] = pairs[k].query_into(self.p_a[k], self.p_b[k], self.normal[k])

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays of the two compiled calls, by name (kept for the coherence's
        lifetime: a caller may hold them, :mod:`app.control.compiled_cycle`)."""
        return {"table": self.table, "link": self._link, "z": self._z, "reach_m": self.reach_m,
                "ref_a": self.ref_a, "ref_b": self.ref_b, "ref_R": self.ref_R,
                "d_ref": self.d_ref, "ends": self._ends, "need": self._need, "idx": self._idx,
                "kind": self.kind, "capsule_radius_m": self._capsule_radius_m,
                "obstacle_radius_m": self._obstacle_radius_m,
                "obstacle_half_m": self._obstacle_half_m, "p_a": self.p_a, "p_b": self.p_b,
                "normal": self.normal, "rest": self._rest}

@njit(cache=True, inline="always")  # inlined by app.control.compiled_cycle
def _measure_needed(table: np.ndarray, link: np.ndarray, z: np.ndarray, R_links: np.ndarray,
                    o_links: np.ndarray, centres: np.ndarray, rotations: np.ndarray,
                    reach_m: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray,
                    ref_R: np.ndarray, d_ref: np.ndarray, far_m: np.ndarray, slack_m: float,
                    ends: np.ndarray, distance: np.ndarray, need: np.ndarray, idx: np.ndarray,
                    kind: np.ndarray, capsule_radius_m: np.ndarray,
                    obstacle_radius_m: np.ndarray, obstacle_half_m: np.ndarray,
                    p_a: np.ndarray, p_b: np.ndarray, normal: np.ndarray,
                    rest: np.ndarray) -> tuple[int, int]:
    """:func:`_coherence_plan`, then the pairs that need it (into ``idx``) measured in
    closed form where they have one (:func:`measure_pairs`).  Returns how many need
    measuring and how many of them are left to coal (in ``rest``)."""
    _coherence_plan(table, link, z, R_links, o_links, centres, rotations, reach_m, ref_a,
                    ref_b, ref_R, d_ref, far_m, slack_m, ends, distance, need)
    n = 0
    for k in range(need.shape[0]):
        if need[k]:
            idx[n] = k
            n += 1
    m = measure_pairs(idx[:n], kind, table, ends, capsule_radius_m, centres, rotations,
                      obstacle_radius_m, obstacle_half_m, distance, p_a, p_b, normal, rest)
    return n, m


@njit(cache=True, inline="always")  # inlined by app.control.compiled_cycle
def _commit_and_rows(idx: np.ndarray, table: np.ndarray, ends: np.ndarray,
                     centres: np.ndarray, rotations: np.ndarray, ref_a: np.ndarray,
                     ref_b: np.ndarray, ref_R: np.ndarray, d_ref: np.ndarray,
                     distance: np.ndarray, cp_a: np.ndarray, cp_b: np.ndarray,
                     normal: np.ndarray, J_lwa: np.ndarray, o_links: np.ndarray,
                     rows: np.ndarray, motion: np.ndarray, col0: np.ndarray, ncol: np.ndarray,
                     n_total: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_coherence_commit` of the measured pairs ``idx``, then the batch's own
    witness points (copies of the coherence's) and :func:`pair_rows`."""
    _coherence_commit(idx, table, ends, centres, rotations, ref_a, ref_b, ref_R, d_ref,
                      distance)
    P = distance.shape[0]
    p_a = cp_a.copy()
    p_b = cp_b.copy()
    J = np.zeros((P, n_total))
    d_dot_ext = np.zeros(P)
    pair_rows(J_lwa, o_links, p_a, p_b, normal, rows, motion, col0, ncol, J, d_dot_ext)
    return p_a, p_b, J, d_dot_ext


def _pair_kind(pair: CollisionPair) -> int:
    """Whether a pair has a closed-form distance (:mod:`app.geometry.closest`)."""
    if pair.capsule_b is not None:
        return PAIR_CAPSULES
    geometry = getattr(pair.obstacle, "geometry", None)
    if isinstance(geometry, coal.Sphere):
        return PAIR_SPHERE
    if isinstance(geometry, coal.Capsule):
        return PAIR_CAPSULE_OBSTACLE
    return PAIR_COAL


def _radius_and_half(geometry: object) -> tuple[float, float]:
    """Radius and half axis length of a sphere or capsule obstacle [m] (0, 0 otherwise)."""
    if isinstance(geometry, coal.Sphere):
        return float(geometry.radius), 0.0
    if isinstance(geometry, coal.Capsule):
        return float(geometry.radius), float(geometry.halfLength)
    return 0.0, 0.0


def _reach_m(geometry: coal.CollisionGeometry) -> float:
    """Largest distance of a coal shape's points from its origin [m]."""
    if isinstance(geometry, coal.Sphere):
        return float(geometry.radius)
    if isinstance(geometry, coal.Capsule):
        return float(geometry.halfLength + geometry.radius)
    if isinstance(geometry, coal.Box):
        return float(np.linalg.norm(geometry.halfSide))
    if isinstance(geometry, coal.ConvexBase):
        pts = np.asarray(geometry.points(), dtype=float).reshape(-1, 3)
        return float(np.max(np.linalg.norm(pts, axis=1))) if len(pts) else 0.0
    # Anything else: its bounding sphere (coal computes it for every geometry).
    geometry.computeLocalAABB()
    return float(geometry.aabb_radius + np.linalg.norm(geometry.aabb_center))


@njit(cache=True)
def _capsule_moved(ends: np.ndarray, ref: np.ndarray) -> float:
    """How far a capsule's points moved at most: the larger displacement of its two
    axis end points (2, 3) from ``ref`` (2, 3) [m]."""
    moved = 0.0
    for e in range(2):
        dx = ends[e, 0] - ref[e, 0]
        dy = ends[e, 1] - ref[e, 1]
        dz = ends[e, 2] - ref[e, 2]
        moved = max(moved, math.sqrt(dx * dx + dy * dy + dz * dz))
    return moved


@njit(cache=True)
def _coherence_plan(table: np.ndarray, link: np.ndarray, z: np.ndarray, R_links: np.ndarray,
                    o_links: np.ndarray, centres: np.ndarray, rotations: np.ndarray,
                    reach_m: np.ndarray, ref_a: np.ndarray, ref_b: np.ndarray,
                    ref_R: np.ndarray, d_ref: np.ndarray, far_m: np.ndarray, slack_m: float,
                    ends: np.ndarray, distance: np.ndarray, need: np.ndarray) -> None:
    """Every capsule's axis end points (into ``ends``); per pair, the lower bound of
    its distance since it was measured (into ``distance``) and whether it must be
    measured now (``need``); see :class:`PairCoherence`."""
    for c in range(link.shape[0]):
        lk = link[c]
        for e in range(2):
            for i in range(3):
                ends[c, e, i] = o_links[lk, i] + z[c, e] * R_links[lk, i, 2]
    for k in range(table.shape[0]):
        moved = _capsule_moved(ends[table[k, 0]], ref_a[k])
        b = table[k, 1]
        if b >= 0:
            moved += _capsule_moved(ends[b], ref_b[k])
        else:
            o = table[k, 2]
            dx = centres[o, 0] - ref_b[k, 0, 0]
            dy = centres[o, 1] - ref_b[k, 0, 1]
            dz = centres[o, 2] - ref_b[k, 0, 2]
            fro = 0.0
            for i in range(3):
                for j in range(3):
                    r = rotations[o, i, j] - ref_R[k, i, j]
                    fro += r * r
            moved += math.sqrt(dx * dx + dy * dy + dz * dz) + reach_m[o] * math.sqrt(fro)
        bound = d_ref[k] - moved
        distance[k] = bound
        # "not (...)" also measures when a bound or threshold is NaN.
        need[k] = not (bound > far_m[k] and moved <= slack_m)


@njit(cache=True)
def _coherence_commit(idx: np.ndarray, table: np.ndarray, ends: np.ndarray,
                      centres: np.ndarray, rotations: np.ndarray, ref_a: np.ndarray,
                      ref_b: np.ndarray, ref_R: np.ndarray, d_ref: np.ndarray,
                      distance: np.ndarray) -> None:
    """The measured pairs ``idx``: their shapes' placements and distances become the
    references of the next bounds."""
    for k in idx:
        a = table[k, 0]
        ref_a[k] = ends[a]
        b = table[k, 1]
        if b >= 0:
            ref_b[k] = ends[b]
        else:
            o = table[k, 2]
            ref_b[k, 0] = centres[o]
            ref_R[k] = rotations[o]
        d_ref[k] = distance[k]
