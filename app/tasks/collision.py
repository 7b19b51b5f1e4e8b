"""Collision pairs: distance, witness points and the distance Jacobian.

For shapes A and B with witness points ``p_a``, ``p_b`` and unit normal ``n``
from A to B, the distance rate is ``d_dot = n^T (v_b - v_a)`` where ``v`` are
the velocities of the witness points taken as fixed on their bodies (the
nearest points slide along the surfaces, but to first order that does not change
the distance).  This replaces the paper's eq. (11)-(12), which differentiates the
point-to-segment distance by hand, with the same derivative for any pair of convex
shapes coal supports.  A tool-tool pair puts ``-n^T J_a`` in the columns of
arm a and ``+n^T J_b`` in those of arm b, so both tools move to avoid each other.

An obstacle moving with velocity ``v`` [m/s] and angular velocity ``omega`` [rad/s]
about its origin ``c`` moves its witness point at ``v + omega x (p_b - c)``, so the
distance changes by ``d_dot_ext = n^T (v + omega x (p_b - c))`` at fixed joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numba import njit

from app.model.collision import CapsuleShape, DistanceFunctor, DistanceQuery
from app.model.obstacles import ObstacleShape
from app.model.state import ArmState

N_DRIVEN = 9


@njit(cache=True)
def beta_transition(distance_m: float, safety_m: float, activation_m: float) -> float:
    """Smooth-priority transition gain beta in [0, 1].

    The paper's ``beta = 1 - d / eps_c`` with activation at ``d_eps = eps_c +
    alpha_c`` is ``-alpha_c / eps_c < 0`` when it switches on, so the weights
    jump.  We use the linear ramp that is 0 at the activation distance and 1 at
    the safety distance, clipped to [0, 1]::

        beta = clip((d_eps - d) / (d_eps - eps_c), 0, 1)

    which is continuous in ``d`` (and Lipschitz with constant ``1/alpha_c``).
    Compiled: :func:`app.assembly.assemble_levels` calls it for every pair.
    """
    span = activation_m - safety_m
    return min(max((activation_m - distance_m) / span, 0.0), 1.0)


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
    """A capsule of arm ``arm_a`` against an obstacle (any shape) or another arm's capsule.

    Args:
        label: human-readable name (``left.jaw|ball``).
        arm_a: index of the arm carrying capsule A.
        capsule_a: the capsule shape of arm a.
        arm_b: index of the other arm, or ``None`` for an obstacle.
        capsule_b: the other arm's capsule (tool-tool pair).
        obstacle: the obstacle (arm-obstacle pair); ``sphere`` is its older name.
        obstacle_index: index of that obstacle in the scene.
    """

    def __init__(self, label: str, arm_a: int, capsule_a: CapsuleShape, *,
                 arm_b: int | None = None, capsule_b: CapsuleShape | None = None,
                 obstacle: ObstacleShape | None = None, obstacle_index: int | None = None,
                 sphere: ObstacleShape | None = None) -> None:
        if obstacle is not None and sphere is not None:
            raise ValueError("give obstacle or its older name sphere, not both")
        obstacle = obstacle if obstacle is not None else sphere
        if (capsule_b is None) == (obstacle is None):
            raise ValueError("a pair needs exactly one of capsule_b and obstacle")
        self.label = label
        self.arm_a = arm_a
        self.capsule_a = capsule_a
        self.arm_b = arm_b
        self.capsule_b = capsule_b
        self.obstacle = obstacle
        self.sphere = obstacle  # the older name
        self.obstacle_index = obstacle_index
        shape_b = capsule_b if capsule_b is not None else obstacle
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
                 n_total: int | None = None,
                 obstacle_angular_velocity: np.ndarray | None = None) -> PairResult:
        """Distance, witness points and Jacobian row over all arms' driven joints.

        ``obstacle_velocity`` [m/s] is that of the obstacle's origin (where it is
        placed) and ``obstacle_angular_velocity`` [rad/s] its rotation about it.
        """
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
        elif obstacle_velocity is not None or obstacle_angular_velocity is not None:
            assert self.obstacle is not None
            v = np.zeros(3) if obstacle_velocity is None else np.asarray(obstacle_velocity, float)
            if obstacle_angular_velocity is not None:
                r = res.p_b - self.obstacle.transform.getTranslation()
                v = v + np.cross(np.asarray(obstacle_angular_velocity, float), r)
            d_dot_ext = float(res.normal @ v)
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

    def __len__(self) -> int:
        return len(self.distance_m)

    def __getitem__(self, k: int) -> PairResult:
        """Pair ``k`` as a :class:`PairResult` (views, no copies)."""
        return PairResult(float(self.distance_m[k]), self.p_a[k], self.p_b[k], self.J[k],
                          float(self.d_dot_ext[k]))

    def results(self) -> list[PairResult]:
        """The batch as one :class:`PairResult` per pair (views, no copies)."""
        return [PairResult(float(self.distance_m[k]), self.p_a[k], self.p_b[k], self.J[k],
                           float(self.d_dot_ext[k])) for k in range(len(self.distance_m))]


_LINK_INDEX = {"shaft": 0, "wrist": 1, "jaw": 2}


class PairIndex:
    """Index table of a fixed list of pairs, so a cycle's rows are built in one kernel call.

    Links are numbered ``3 * arm + {shaft: 0, wrist: 1, jaw: 2}``.

    Attributes:
        rows: (P, 5) int64, per pair ``(link_a, arm_a, link_b, arm_b, obstacle)``; ``link_b``
            and ``arm_b`` are -1 unless it is a tool-tool pair, ``obstacle`` is -1 unless it
            is an arm-obstacle pair (then the index of its obstacle velocity).
        n_arms, n_obstacles: arms and obstacle velocities the pairs refer to (at least).
    """

    def __init__(self, pairs: list[CollisionPair]) -> None:
        self.pairs = pairs
        rows = np.full((len(pairs), 5), -1, dtype=np.int64)
        for k, p in enumerate(pairs):
            rows[k, 0] = 3 * p.arm_a + _LINK_INDEX[p.capsule_a.spec.frame]
            rows[k, 1] = p.arm_a
            if p.capsule_b is not None:
                if p.arm_b is None:
                    raise ValueError(f"tool-tool pair {p.label} has no arm_b")
                rows[k, 2] = 3 * p.arm_b + _LINK_INDEX[p.capsule_b.spec.frame]
                rows[k, 3] = p.arm_b
            if p.obstacle_index is not None:
                rows[k, 4] = p.obstacle_index
        self.rows = rows
        self.n_arms = int(max(rows[:, 1].max(initial=-1), rows[:, 3].max(initial=-1))) + 1
        self.n_obstacles = int(rows[:, 4].max(initial=-1)) + 1


def evaluate_pairs(pairs: list[CollisionPair], states: list[ArmState],
                   obstacle_velocities: list[np.ndarray], n_total: int,
                   index: PairIndex | None = None,
                   obstacle_angular_velocities: list[np.ndarray | None] | None = None,
                   obstacle_centres: list[np.ndarray] | None = None) -> PairBatch:
    """All pairs at once: one coal query each, then the Jacobian rows in one compiled kernel.

    Same result as calling :meth:`CollisionPair.evaluate` on every pair, with
    the per-pair work (``n^T J_p`` for each witness point, ``n . (v + omega x (p_b - c))``)
    done by :func:`_pair_rows` over the stacked link Jacobians (``index`` caches
    the pair layout).

    Args:
        obstacle_velocities: one velocity [m/s] per obstacle (of its origin), indexed by
            ``obstacle_index``.
        n_total: columns of ``J``, ``N_DRIVEN * len(states)``.
        obstacle_angular_velocities: one angular velocity [rad/s] per obstacle (``None``
            entries, or no list, mean 0).
        obstacle_centres: the obstacles' origins [m] (where they are placed), needed
            with a nonzero angular velocity.
    """
    P = len(pairs)
    distance = np.empty(P)
    normal = np.empty((P, 3))
    p_a = np.empty((P, 3))
    p_b = np.empty((P, 3))
    # Iterating the arrays hands out the row views more cheaply than indexing them.
    for k, pair, pa, pb, nk in zip(range(P), pairs, p_a, p_b, normal, strict=True):
        distance[k] = pair.query_into(pa, pb, nk)
    n_arms = len(states)
    J = np.zeros((P, n_arms, N_DRIVEN))
    d_dot_ext = np.zeros(P)
    if P == 0:
        return PairBatch(distance, p_a, p_b, J.reshape(P, n_total), d_dot_ext)
    ix = index if index is not None else PairIndex(pairs)
    # All link Jacobians (world-aligned) and origins: link 3 * arm + {shaft, wrist, jaw}.
    # (np.array over the list is cheaper than filling a preallocated array slice by slice.)
    J_links = np.array([Jl for st in states
                        for Jl in (st.J_shaft_lwa, st.J_wrist_lwa, st.J_jaw_lwa)])
    o_links = np.array([T.translation for st in states
                        for T in (st.T_world_shaft, st.T_world_wrist, st.T_world_jaw)])
    V = np.asarray(obstacle_velocities, dtype=np.float64).reshape(-1, 3)
    # The kernel does not check bounds: the index table must fit the arrays.
    if ix.n_arms > n_arms or ix.n_obstacles > len(V) or J_links.shape[1:] != (6, N_DRIVEN):
        raise IndexError(f"pairs refer to {ix.n_arms} arms and {ix.n_obstacles} obstacles; "
                         f"got {n_arms} arm states, {len(V)} obstacle velocities")
    W, C = _rotation_arrays(obstacle_angular_velocities, obstacle_centres, len(V))
    _pair_rows(J_links, o_links, p_a, p_b, normal, ix.rows, V, W, C, J, d_dot_ext)
    return PairBatch(distance, p_a, p_b, J.reshape(P, n_total), d_dot_ext)


def _rotation_arrays(angular: list[np.ndarray | None] | None,
                     centres: list[np.ndarray] | None, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Angular velocities and origins (n, 3) of the obstacles for :func:`_pair_rows`
    (zeros when no obstacle turns)."""
    if angular is None or all(w is None for w in angular):
        return np.zeros((n, 3)), np.zeros((n, 3))
    if centres is None:
        raise ValueError("obstacle_centres are needed with obstacle_angular_velocities")
    W = np.array([np.zeros(3) if w is None else np.asarray(w, dtype=np.float64).reshape(3)
                  for w in angular]).reshape(-1, 3)
    C = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    if len(W) < n or len(C) < n:
        raise IndexError(f"{len(W)} angular velocities and {len(C)} centres for {n} obstacles")
    return W, C


@njit(cache=True, error_model="numpy")
def _pair_rows(J_links: np.ndarray, o_links: np.ndarray, p_a: np.ndarray, p_b: np.ndarray,
               normal: np.ndarray, rows: np.ndarray, v_obstacles: np.ndarray,
               w_obstacles: np.ndarray, c_obstacles: np.ndarray, J: np.ndarray,
               d_dot_ext: np.ndarray) -> None:
    """Fill ``J`` (P, n_arms, 9, zeros on entry) and ``d_dot_ext`` (P,) for every pair.

    Side A: ``J[k, arm_a] -= n^T J_pa``; side B (tool-tool): ``J[k, arm_b] += n^T J_pb``,
    with ``n^T J_p = n^T J_v + (r x n)^T J_w`` (see :func:`_normal_row`, ``r`` from the
    link origin [m]); obstacle pairs: ``d_dot_ext[k] = n . (v + omega x (p_b - c))`` [m/s]
    with the obstacle's velocity ``v``, angular velocity ``omega`` and origin ``c``.
    """
    for k in range(rows.shape[0]):
        n0, n1, n2 = normal[k, 0], normal[k, 1], normal[k, 2]
        for side in range(2):
            link = rows[k, 2 * side]
            if link < 0:
                continue
            arm = rows[k, 2 * side + 1]
            p = p_a if side == 0 else p_b
            sign = -1.0 if side == 0 else 1.0
            r0 = p[k, 0] - o_links[link, 0]
            r1 = p[k, 1] - o_links[link, 1]
            r2 = p[k, 2] - o_links[link, 2]
            c0 = r1 * n2 - r2 * n1
            c1 = r2 * n0 - r0 * n2
            c2 = r0 * n1 - r1 * n0
            Jl = J_links[link]
            for j in range(Jl.shape[1]):
                J[k, arm, j] += sign * (n0 * Jl[0, j] + n1 * Jl[1, j] + n2 * Jl[2, j]
                                        + c0 * Jl[3, j] + c1 * Jl[4, j] + c2 * Jl[5, j])
        ob = rows[k, 4]
        if ob >= 0:
            w0, w1, w2 = w_obstacles[ob, 0], w_obstacles[ob, 1], w_obstacles[ob, 2]
            r0 = p_b[k, 0] - c_obstacles[ob, 0]
            r1 = p_b[k, 1] - c_obstacles[ob, 1]
            r2 = p_b[k, 2] - c_obstacles[ob, 2]
            d_dot_ext[k] = (n0 * (v_obstacles[ob, 0] + w1 * r2 - w2 * r1)
                            + n1 * (v_obstacles[ob, 1] + w2 * r0 - w0 * r2)
                            + n2 * (v_obstacles[ob, 2] + w0 * r1 - w1 * r0))
