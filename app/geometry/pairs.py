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
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin
from numba import njit

from app.model.collision import CapsuleShape, DistanceFunctor, DistanceQuery
from app.model.state import ArmState

if TYPE_CHECKING:
    from app.control.configuration import ArmColumns


@njit(cache=True)
def beta_transition(distance_m: float, safety_m: float, activation_m: float) -> float:
    """Smooth-priority transition gain beta in [0, 1].

    The paper's ``beta = 1 - d / eps_c`` with activation at ``d_eps = eps_c +
    alpha_c`` is ``-alpha_c / eps_c < 0`` when it switches on, so the weights
    jump.  We use the linear ramp that is 0 at the activation distance and 1 at
    the safety distance, clipped to [0, 1]::

        beta = clip((d_eps - d) / (d_eps - eps_c), 0, 1)

    which is continuous in ``d`` (and Lipschitz with constant ``1/alpha_c``).
    Compiled: :func:`app.control.configuration.transition_gains` calls it for every pair.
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
        obstacle: the obstacle (arm-obstacle pair): an
            :class:`app.scenario.obstacles.ObstacleShape` (not imported here: the kernel
            modules stay apart from the scenario layer); ``sphere`` is its older name.
        obstacle_index: index of that obstacle in the scene.
    """

    def __init__(self, label: str, arm_a: int, capsule_a: CapsuleShape, *,
                 arm_b: int | None = None, capsule_b: CapsuleShape | None = None,
                 obstacle: Any = None, obstacle_index: int | None = None,
                 sphere: Any = None) -> None:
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
        """Distance, witness points and Jacobian row over all arms' driven joints
        (arm ``i``'s columns follow those of arms ``0 .. i-1``).

        ``obstacle_velocity`` [m/s] is that of the obstacle's origin (where it is
        placed) and ``obstacle_angular_velocity`` [rad/s] its rotation about it.
        """
        widths = [st.J_shaft_lwa.shape[1] for st in states]
        starts = np.concatenate([[0], np.cumsum(widths)]).astype(int)
        n_total = n_total if n_total is not None else int(starts[-1])
        res = self.query()
        J = np.zeros(n_total)
        sa = starts[self.arm_a]
        J[sa:sa + widths[self.arm_a]] -= _normal_row(states[self.arm_a], self.capsule_a,
                                                     res.p_a, res.normal)
        d_dot_ext = 0.0
        if self.capsule_b is not None:
            assert self.arm_b is not None
            sb = starts[self.arm_b]
            J[sb:sb + widths[self.arm_b]] += _normal_row(states[self.arm_b], self.capsule_b,
                                                         res.p_b, res.normal)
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
    """Move an arm's capsules to its current link placements (one SE3 product each;
    the controller places all arms' capsules at once with
    :class:`app.geometry.capsules.CapsuleLayout`)."""
    for c in capsules:
        c.place(_frame_of(state, c)[1])


def link_placements(states: list[ArmState]) -> tuple[np.ndarray, np.ndarray]:
    """Every arm's tool-link rotations (3 k, 3, 3) and origins (3 k, 3) [m] in the
    world, link ``3 * arm + {shaft, wrist, jaw}`` (the layout of :class:`PairIndex`)."""
    links = [T for st in states for T in (st.T_world_shaft, st.T_world_wrist, st.T_world_jaw)]
    if not links:
        return np.zeros((0, 3, 3)), np.zeros((0, 3))
    return np.array([T.rotation for T in links]), np.array([T.translation for T in links])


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


LINK_INDEX = {"shaft": 0, "wrist": 1, "jaw": 2}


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
            rows[k, 0] = 3 * p.arm_a + LINK_INDEX[p.capsule_a.spec.frame]
            rows[k, 1] = p.arm_a
            if p.capsule_b is not None:
                if p.arm_b is None:
                    raise ValueError(f"tool-tool pair {p.label} has no arm_b")
                rows[k, 2] = 3 * p.arm_b + LINK_INDEX[p.capsule_b.spec.frame]
                rows[k, 3] = p.arm_b
            if p.obstacle_index is not None:
                rows[k, 4] = p.obstacle_index
        self.rows = rows
        self.n_arms = int(max(rows[:, 1].max(initial=-1), rows[:, 3].max(initial=-1))) + 1
        self.n_obstacles = int(rows[:, 4].max(initial=-1)) + 1


def evaluate_pairs(pairs: list[CollisionPair], states: list[ArmState],
                   obstacles: list | np.ndarray, columns: ArmColumns | None = None,
                   index: PairIndex | None = None) -> PairBatch:
    """Every pair asked of coal, then the Jacobian rows in one compiled kernel: the
    reference of the controller's pairs (:meth:`app.geometry.coherence.PairCoherence.batch`).

    Same result as calling :meth:`CollisionPair.evaluate` on every pair, with
    the per-pair work (``n^T J_p`` for each witness point, the obstacle's motion
    ``n . (v + w x (p_b - c))``) done by :func:`pair_rows` over the stacked link
    Jacobians (``index`` caches the pair layout).  Each pair's capsules are placed
    first from ``states``.

    Args:
        obstacles: per obstacle (indexed by ``obstacle_index``) an
            :class:`~app.control.settings.ObstacleSample` (velocity [m/s], angular velocity
            [rad/s], centre [m]) or just its velocity (a 3-vector) [m/s]; or
            their :func:`obstacle_motion` array.
        columns: the :class:`~app.control.configuration.ArmColumns` of the stacked ``dq``
            (default: every arm's driven joints in order).
    """
    P = len(pairs)
    distance = np.empty(P)
    normal = np.empty((P, 3))
    p_a = np.empty((P, 3))
    p_b = np.empty((P, 3))
    _, o_links = link_placements(states)
    placed: set[int] = set()
    for pair in pairs:
        for arm, c in ((pair.arm_a, pair.capsule_a), (pair.arm_b, pair.capsule_b)):
            if c is not None and arm is not None and id(c) not in placed:
                place_capsules(states[arm], [c])
                placed.add(id(c))
    for k, pair, pa, pb, nk in zip(range(P), pairs, p_a, p_b, normal, strict=True):
        distance[k] = pair.query_into(pa, pb, nk)
    n_arms = len(states)
    if columns is None:
        ncol = np.array([st.J_shaft_lwa.shape[1] for st in states], dtype=np.int64)
        col0 = np.concatenate([[0], np.cumsum(ncol)[:-1]]).astype(np.int64)
        n_total, W = int(ncol.sum()), int(ncol.max(initial=0))
    else:
        col0, ncol = columns.col0, columns.ncol
        n_total, W = columns.n, columns.width
    J = np.zeros((P, n_total))
    d_dot_ext = np.zeros(P)
    if P == 0:
        return PairBatch(distance, p_a, p_b, J, d_dot_ext)
    ix = index if index is not None else PairIndex(pairs)
    J_links = np.zeros((n_arms, 3, 6, W))
    for i, st in enumerate(states):
        nc = int(ncol[i])
        J_links[i, 0, :, :nc] = st.J_shaft_lwa
        J_links[i, 1, :, :nc] = st.J_wrist_lwa
        J_links[i, 2, :, :nc] = st.J_jaw_lwa
    motion = obstacles if isinstance(obstacles, np.ndarray) else obstacle_motion(obstacles)
    # The kernel does not check bounds: the index table must fit the arrays.
    if ix.n_arms > n_arms or ix.n_obstacles > len(motion):
        raise IndexError(f"pairs refer to {ix.n_arms} arms and {ix.n_obstacles} obstacles; "
                         f"got {n_arms} arm states, {len(motion)} obstacle motions")
    pair_rows(J_links, o_links, p_a, p_b, normal, ix.rows, motion, col0, ncol, J, d_dot_ext)
    return PairBatch(distance, p_a, p_b, J, d_dot_ext)


def obstacle_motion(obstacles: list) -> np.ndarray:
    """(m, 9) per obstacle: velocity [m/s], angular velocity [rad/s], centre [m].

    An entry is an :class:`~app.control.settings.ObstacleSample` or a bare velocity 3-vector
    (no rotation)."""
    out = np.zeros((len(obstacles), 9))
    for k, ob in enumerate(obstacles):
        if hasattr(ob, "velocity_m_s"):
            out[k, 0:3] = ob.velocity_m_s
            if ob.angular_velocity_rad_s is not None:
                out[k, 3:6] = ob.angular_velocity_rad_s
            out[k, 6:9] = ob.centre_m
        else:
            out[k, 0:3] = ob
    return out


@njit(cache=True, error_model="numpy")
def pair_rows(J_links: np.ndarray, o_links: np.ndarray, p_a: np.ndarray, p_b: np.ndarray,
               normal: np.ndarray, rows: np.ndarray, motion: np.ndarray, col0: np.ndarray,
               ncol: np.ndarray, J: np.ndarray, d_dot_ext: np.ndarray) -> None:
    """Fill ``J`` (P, n, zeros on entry) and ``d_dot_ext`` (P,) for every pair.

    ``J_links`` (k, >= 3, 6, W): per arm its world-aligned link Jacobians, shaft,
    wrist and jaw first (link ``3 * arm + f`` is ``J_links[arm, f]``).
    Side A: ``J[k, arm_a columns] -= n^T J_pa``; side B (tool-tool): ``+= n^T J_pb``,
    with ``n^T J_p = n^T J_v + (r x n)^T J_w`` (see :func:`_normal_row`, ``r`` from the
    link origin [m]); obstacle pairs: ``d_dot_ext[k] = n . (v + w x (p_b - c))`` [m/s],
    the velocity of the obstacle's witness point (``motion`` rows: v, w, c).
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
            Jl = J_links[arm, link - 3 * arm]
            base = col0[arm]
            for j in range(ncol[arm]):
                J[k, base + j] += sign * (n0 * Jl[0, j] + n1 * Jl[1, j] + n2 * Jl[2, j]
                                          + c0 * Jl[3, j] + c1 * Jl[4, j] + c2 * Jl[5, j])
        ob = rows[k, 4]
        if ob >= 0:
            m = motion[ob]
            r0 = p_b[k, 0] - m[6]
            r1 = p_b[k, 1] - m[7]
            r2 = p_b[k, 2] - m[8]
            v0 = m[0] + m[4] * r2 - m[5] * r1
            v1 = m[1] + m[5] * r0 - m[3] * r2
            v2 = m[2] + m[3] * r1 - m[4] * r0
            d_dot_ext[k] = n0 * v0 + n1 * v1 + n2 * v2
