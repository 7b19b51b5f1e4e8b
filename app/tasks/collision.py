"""Collision pairs: distance, witness points and the distance Jacobian.

For shapes A and B with witness points ``p_a``, ``p_b`` and unit normal ``n``
from A to B, the distance rate is ``d_dot = n^T (v_b - v_a)`` where ``v`` are
the velocities of the witness points taken as fixed on their bodies (the
nearest points slide along the surfaces, but to first order that does not change
the distance).  This replaces the paper's eq. (11)-(12), which differentiates the
point-to-segment distance by hand, with the same derivative for any pair of convex
shapes coal supports.  A tool-tool pair puts ``-n^T J_a`` in the columns of
arm a and ``+n^T J_b`` in those of arm b, so both tools move to avoid each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from app.model.collision import CapsuleShape, DistanceFunctor, DistanceQuery, SphereShape
from app.model.state import ArmState

N_DRIVEN = 9


def beta_transition(distance_m: float, safety_m: float, activation_m: float) -> float:
    """Smooth-priority transition gain beta in [0, 1].

    The paper's ``beta = 1 - d / eps_c`` with activation at ``d_eps = eps_c +
    alpha_c`` is ``-alpha_c / eps_c < 0`` when it switches on, so the weights
    jump.  We use the linear ramp that is 0 at the activation distance and 1 at
    the safety distance, clipped to [0, 1]::

        beta = clip((d_eps - d) / (d_eps - eps_c), 0, 1)

    which is continuous in ``d`` (and Lipschitz with constant ``1/alpha_c``).
    """
    span = activation_m - safety_m
    return float(np.clip((activation_m - distance_m) / span, 0.0, 1.0))


@dataclass
class PairResult:
    """One evaluated pair: distance [m], world witness points, Jacobian row.

    Attributes:
        J: (n_total,) row with ``d_dot = J @ dq + d_dot_ext``.
        d_dot_ext: distance rate caused by obstacle motion [m/s].
    """

    distance_m: float
    p_a: np.ndarray
    p_b: np.ndarray
    J: np.ndarray
    d_dot_ext: float


class CollisionPair:
    """A capsule of arm ``arm_a`` against an obstacle sphere or another arm's capsule.

    Args:
        label: human-readable name (``left.jaw|ball``).
        arm_a: index of the arm carrying capsule A.
        capsule_a: the capsule shape of arm a.
        arm_b: index of the other arm, or ``None`` for an obstacle.
        capsule_b: the other arm's capsule (tool-tool pair).
        sphere: the obstacle (arm-obstacle pair).
        obstacle_index: index of that obstacle in the scene.
    """

    def __init__(self, label: str, arm_a: int, capsule_a: CapsuleShape, *,
                 arm_b: int | None = None, capsule_b: CapsuleShape | None = None,
                 sphere: SphereShape | None = None, obstacle_index: int | None = None) -> None:
        if (capsule_b is None) == (sphere is None):
            raise ValueError("a pair needs exactly one of capsule_b and sphere")
        self.label = label
        self.arm_a = arm_a
        self.capsule_a = capsule_a
        self.arm_b = arm_b
        self.capsule_b = capsule_b
        self.sphere = sphere
        self.obstacle_index = obstacle_index
        shape_b = capsule_b if capsule_b is not None else sphere
        assert shape_b is not None
        self._shape_b = shape_b
        self._distance = DistanceFunctor(capsule_a.geometry, shape_b.geometry)

    @property
    def is_tool_tool(self) -> bool:
        return self.capsule_b is not None

    def query(self) -> DistanceQuery:
        """Distance between the placed shapes (capsules must be placed first)."""
        return self._distance(self.capsule_a.transform, self._shape_b.transform)

    def query_into(self, p_a: np.ndarray, p_b: np.ndarray, normal: np.ndarray) -> float:
        """:meth:`query` writing witness points and normal into the given 3-vectors."""
        return self._distance.into(self.capsule_a.transform, self._shape_b.transform, p_a, p_b,
                                   normal)

    def evaluate(self, states: list[ArmState], obstacle_velocity: np.ndarray | None = None,
                 n_total: int | None = None) -> PairResult:
        """Distance, witness points and Jacobian row over all arms' driven joints."""
        n_total = n_total if n_total is not None else N_DRIVEN * len(states)
        res = self.query()
        J = np.zeros(n_total)
        sa = self.arm_a * N_DRIVEN
        J[sa:sa + N_DRIVEN] -= _normal_row(states[self.arm_a], self.capsule_a, res.p_a,
                                           res.normal)
        d_dot_ext = 0.0
        if self.capsule_b is not None:
            assert self.arm_b is not None
            sb = self.arm_b * N_DRIVEN
            J[sb:sb + N_DRIVEN] += _normal_row(states[self.arm_b], self.capsule_b, res.p_b,
                                               res.normal)
        elif obstacle_velocity is not None:
            d_dot_ext = float(res.normal @ obstacle_velocity)
        return PairResult(res.distance_m, res.p_a, res.p_b, J, d_dot_ext)


def _frame_of(state: ArmState, capsule: CapsuleShape) -> tuple[np.ndarray, pin.SE3]:
    """World-aligned Jacobian and placement of the link carrying ``capsule``."""
    frame = capsule.spec.frame
    if frame == "shaft":
        return state.J_shaft_lwa, state.T_world_shaft
    if frame == "wrist":
        return state.J_wrist_lwa, state.T_world_wrist
    return state.J_jaw_lwa, state.T_world_jaw


def _normal_row(state: ArmState, capsule: CapsuleShape, point: np.ndarray,
                normal: np.ndarray) -> np.ndarray:
    """``n^T J_p``: velocity along ``normal`` of a point fixed on the capsule's link.

    With ``J_p = J_v - [r]x J_w`` (``r`` from the link origin to the point),
    ``n^T J_p = n^T J_v + (r x n)^T J_w``: one 6-vector times the 6x9 Jacobian.
    """
    J, T = _frame_of(state, capsule)
    r = point - T.translation
    rxn = np.array([r[1] * normal[2] - r[2] * normal[1],
                    r[2] * normal[0] - r[0] * normal[2],
                    r[0] * normal[1] - r[1] * normal[0]])
    return np.concatenate([normal, rxn]) @ J


def place_capsules(state: ArmState, capsules: list[CapsuleShape]) -> None:
    """Move an arm's capsules to its current link placements."""
    for c in capsules:
        c.place(_frame_of(state, c)[1])


@dataclass
class PairBatch:
    """All pairs of one cycle as arrays (row ``k`` is pair ``k``).

    Attributes:
        distance_m: (P,) distances [m].
        p_a, p_b: (P, 3) witness points [m].
        J: (P, n) distance Jacobian rows, ``d_dot = J @ dq + d_dot_ext``.
        d_dot_ext: (P,) distance rates from obstacle motion [m/s].
    """

    distance_m: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    J: np.ndarray
    d_dot_ext: np.ndarray

    def results(self) -> list[PairResult]:
        """The batch as one :class:`PairResult` per pair (views, no copies)."""
        return [PairResult(float(self.distance_m[k]), self.p_a[k], self.p_b[k], self.J[k],
                           float(self.d_dot_ext[k])) for k in range(len(self.distance_m))]


_LINK_INDEX = {"shaft": 0, "wrist": 1, "jaw": 2}


class PairIndex:
    """Index arrays of a fixed list of pairs, so a cycle's rows are built in bulk.

    Links are numbered ``3 * arm + {shaft: 0, wrist: 1, jaw: 2}``.
    """

    def __init__(self, pairs: list[CollisionPair]) -> None:
        self.pairs = pairs
        self.link_a = np.array([3 * p.arm_a + _LINK_INDEX[p.capsule_a.spec.frame]
                                for p in pairs], dtype=int)
        self.arm_a = np.array([p.arm_a for p in pairs], dtype=int)
        self.tt = np.array([k for k, p in enumerate(pairs) if p.capsule_b is not None], dtype=int)
        self.link_b = np.array([3 * p.arm_b + _LINK_INDEX[p.capsule_b.spec.frame]
                                for p in pairs if p.capsule_b is not None and p.arm_b is not None],
                               dtype=int)
        self.arm_b = np.array([p.arm_b for p in pairs if p.capsule_b is not None], dtype=int)
        self.obs = np.array([k for k, p in enumerate(pairs) if p.obstacle_index is not None],
                            dtype=int)
        self.obs_index = np.array([p.obstacle_index for p in pairs
                                   if p.obstacle_index is not None], dtype=int)


def evaluate_pairs(pairs: list[CollisionPair], states: list[ArmState],
                   obstacle_velocities: list[np.ndarray], n_total: int,
                   index: PairIndex | None = None) -> PairBatch:
    """All pairs at once: one coal query each, then the Jacobian rows in bulk.

    Same result as calling :meth:`CollisionPair.evaluate` on every pair, with
    the per-pair numpy work (``n^T J_p`` for each witness point) batched into a
    few array operations over all links (``index`` caches the pair layout).
    """
    P = len(pairs)
    distance = np.empty(P)
    normal = np.empty((P, 3))
    p_a = np.empty((P, 3))
    p_b = np.empty((P, 3))
    for k, pair in enumerate(pairs):
        distance[k] = pair.query_into(p_a[k], p_b[k], normal[k])
    n_arms = len(states)
    J = np.zeros((P, n_arms, N_DRIVEN))
    d_dot_ext = np.zeros(P)
    if P == 0:
        return PairBatch(distance, p_a, p_b, J.reshape(P, n_total), d_dot_ext)
    ix = index if index is not None else PairIndex(pairs)
    # All link Jacobians (world-aligned) and origins: link 3 * arm + {shaft, wrist, jaw}.
    J_links = np.array([Jl for st in states
                        for Jl in (st.J_shaft_lwa, st.J_wrist_lwa, st.J_jaw_lwa)])
    o_links = np.array([T.translation for st in states
                        for T in (st.T_world_shaft, st.T_world_wrist, st.T_world_jaw)])
    # Side A (every pair): -n^T J_pa, with n^T J_p = [n, r x n] . J_link.
    U_a = np.concatenate([normal, _cross_rows(p_a - o_links[ix.link_a], normal)], axis=1)
    J[np.arange(P), ix.arm_a] = -np.einsum("pk,pkj->pj", U_a, J_links[ix.link_a])
    # Side B (tool-tool pairs): +n^T J_pb.
    if ix.tt.size:
        n_tt = normal[ix.tt]
        U_b = np.concatenate([n_tt, _cross_rows(p_b[ix.tt] - o_links[ix.link_b], n_tt)], axis=1)
        J[ix.tt, ix.arm_b] += np.einsum("pk,pkj->pj", U_b, J_links[ix.link_b])
    # Obstacle motion: d_dot_ext = n . v_obstacle.
    if ix.obs.size:
        V = np.asarray(obstacle_velocities, dtype=float).reshape(-1, 3)
        d_dot_ext[ix.obs] = np.einsum("pk,pk->p", normal[ix.obs], V[ix.obs_index])
    return PairBatch(distance, p_a, p_b, J.reshape(P, n_total), d_dot_ext)


def _cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of two (P, 3) arrays (``np.cross`` costs ~15 us here)."""
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out
