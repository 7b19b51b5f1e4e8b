"""One cycle's kinematic and collision state of all arms: what every task reads.

:class:`Configuration` owns the arms' pinocchio data, the collision shapes and
pairs, and the column layout (:class:`ArmColumns`).  :meth:`Configuration.update`
refreshes, once per cycle and in this order, the inputs of the hierarchy's rows:
forward kinematics and frame Jacobians, the shaft frames, every collision pair's
distance, witness points and Jacobian row, and the targets.  The tip-pose rows,
the manipulability and its gradient and the transition gains ``beta`` live here
too; the compiled assembly (:mod:`app.control.assembly`) writes them with the
level rows.  Tasks (:mod:`app.tasks`, :mod:`app.limits`) only turn these into rows.

Stacked per-arm arrays have a fixed width ``W`` = the largest number of driven
joints of any arm; an arm with fewer driven joints has zero columns at the end
(:class:`ArmColumns` says which columns of the stacked ``dq`` are whose).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from app.control.settings import ObstacleSample, TargetSample
from app.geometry.capsules import CapsuleLayout
from app.geometry.closest import PAIR_COAL
from app.geometry.coherence import PairCoherence
from app.geometry.pairs import CollisionPair, PairBatch, PairIndex, beta_transition
from app.model.collision import CapsuleShape, tool_capsules
from app.model.kinematics import SHAFT, StackedKinematics
from app.model.robot import ArmModel
from app.model.state import ArmState, chain_tables

_NO_TWIST = np.zeros(6)
"""The body twist of a target without one [m/s, rad/s] (read only)."""
_NO_TWIST.flags.writeable = False


@dataclass(frozen=True)
class ArmColumns:
    """Which columns of the stacked joint velocity ``dq`` belong to which arm.

    Attributes:
        col0: (k,) first column of each arm.
        ncol: (k,) driven joints of each arm (arm joints + tool pitch and yaw).
        n: total columns, ``sum(ncol)``.
        width: ``max(ncol)``, the width of the stacked per-arm arrays.
    """

    col0: np.ndarray
    ncol: np.ndarray
    n: int
    width: int

    @staticmethod
    def of(arms: list[ArmModel]) -> ArmColumns:
        ncol = np.array([a.n_driven for a in arms], dtype=np.int64)
        col0 = np.concatenate([[0], np.cumsum(ncol)[:-1]]).astype(np.int64) if len(arms) \
            else np.zeros(0, np.int64)
        return ArmColumns(col0, ncol, int(ncol.sum()), int(ncol.max(initial=0)))

    @property
    def n_arms(self) -> int:
        return len(self.ncol)

    @property
    def uniform(self) -> bool:
        """Every arm has ``width`` driven joints (stacked arrays need no padding)."""
        return self.n == self.width * len(self.ncol)

    def block(self, i: int) -> slice:
        """Columns of arm ``i``."""
        c0 = int(self.col0[i])
        return slice(c0, c0 + int(self.ncol[i]))


def transition_gains(dist_m: np.ndarray, pair_on: np.ndarray, member: np.ndarray, avoid: bool,
                     safety_m: np.ndarray, activation_m: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per pair ``beta`` (:func:`~app.geometry.pairs.beta_transition`, 0 for a pair
    without rows or with avoidance off) and per arm the largest ``beta``, the
    smallest distance [m] and the smallest margin above the pair's safety distance
    [m] of its pairs (``member[i, p]``: pair ``p`` involves arm ``i``)."""
    k, P = member.shape
    betas, beta_arm = np.zeros(P), np.zeros(k)
    min_dist, min_margin = np.zeros(k), np.zeros(k)
    _transition_gains_into(dist_m, pair_on, member, avoid, safety_m, activation_m, betas,
                           beta_arm, min_dist, min_margin)
    return betas, beta_arm, min_dist, min_margin


@njit(cache=True)
def _transition_gains_into(dist_m: np.ndarray, pair_on: np.ndarray, member: np.ndarray,
                           avoid: bool, safety_m: np.ndarray, activation_m: np.ndarray,
                           betas: np.ndarray, beta_arm: np.ndarray, min_dist: np.ndarray,
                           min_margin: np.ndarray) -> None:
    """:func:`transition_gains` into the given arrays."""
    k, P = member.shape
    for p in range(P):
        betas[p] = 0.0
        if avoid and pair_on[p]:
            betas[p] = beta_transition(dist_m[p], safety_m[p], activation_m[p])
    for i in range(k):
        beta_arm[i] = 0.0
        min_dist[i] = np.inf
        min_margin[i] = np.inf
        for p in range(P):
            if member[i, p]:
                beta_arm[i] = max(beta_arm[i], betas[p])
                min_dist[i] = min(min_dist[i], dist_m[p])
                min_margin[i] = min(min_margin[i], dist_m[p] - safety_m[p])


@njit(cache=True, inline="always")  # inlined by app.control.compiled_cycle
def _tool_frames(R: np.ndarray, p: np.ndarray, J_lwa: np.ndarray, q: np.ndarray,
                 col0: np.ndarray, ncol: np.ndarray, R_links: np.ndarray, o_links: np.ndarray,
                 R_shaft: np.ndarray, p_shaft: np.ndarray, J_shaft: np.ndarray,
                 q_driven: np.ndarray) -> None:
    """The stacked kinematics' tool links (``3 i + {shaft, wrist, jaw}``), shaft frames
    and Jacobians, and the driven joints of every arm in the stacked ``dq``'s order."""
    for i in range(R.shape[0]):
        for f in range(3):
            R_links[3 * i + f] = R[i, f]
            o_links[3 * i + f] = p[i, f]
        R_shaft[i] = R[i, SHAFT]
        p_shaft[i] = p[i, SHAFT]
        J_shaft[i] = J_lwa[i, SHAFT]
        for j in range(ncol[i]):
            q_driven[col0[i] + j] = q[i, j]


class Configuration:
    """Kinematics, tip-pose rows, manipulability and collision pairs of all arms.

    Args:
        arms: arm models (their order fixes the column blocks of ``dq``).
        trocars_m: trocar point of each arm [m].
        obstacles: collision shapes of the obstacles (``geometry``, ``transform``,
            ``place(position_m, rotation)``), one per obstacle.
        obstacle_names: labels of the obstacles (pair labels ``arm.capsule|name``).
        tracking: ``"position_first"`` (position rows, then orientation rows) or
            ``"6d"`` (the SE(3) logarithm): the layout of the pose rows.
    """

    def __init__(self, arms: list[ArmModel], trocars_m: list[np.ndarray], obstacles: list,
                 obstacle_names: list[str], tracking: str) -> None:
        self.arms = arms
        self.columns = ArmColumns.of(arms)
        self.n_arms = len(arms)
        self.n = self.columns.n
        self.kinematics = StackedKinematics([chain_tables(a) for a in arms])
        """Every arm's tool frames and Jacobians, one compiled call a cycle."""
        self.states = [ArmState(a, self.kinematics, i) for i, a in enumerate(arms)]
        self.trocars_m = np.array(trocars_m, dtype=float).reshape(-1, 3)
        self._q_shapes = [(a.nq,) for a in arms]
        """Each arm's joint vector shape (all its joints)."""
        self.capsules = [[CapsuleShape(s) for s in tool_capsules(a.geometry)] for a in arms]
        """Every arm's collision capsules.  A cycle gives coal placements
        (``transform``) only to those of the pairs coal measures in it
        (:meth:`PairCoherence.measure_rest <app.geometry.coherence.PairCoherence.measure_rest>`);
        :meth:`place_capsules` places them all."""
        self.obstacles = list(obstacles)
        self.position_first = tracking == "position_first"
        pairs: list[CollisionPair] = []
        for i, arm in enumerate(arms):
            for c in self.capsules[i]:
                for k, shape in enumerate(self.obstacles):
                    pairs.append(CollisionPair(f"{arm.name}.{c.spec.name}|{obstacle_names[k]}",
                                               i, c, obstacle=shape, obstacle_index=k))
        # Tool-tool pairs for every pair of arms, always measured (a contact is
        # reported whatever is switched on).
        for a in range(self.n_arms):
            for b in range(a + 1, self.n_arms):
                for ca in self.capsules[a]:
                    for cb in self.capsules[b]:
                        pairs.append(CollisionPair(
                            f"{arms[a].name}.{ca.spec.name}|{arms[b].name}.{cb.spec.name}",
                            a, ca, arm_b=b, capsule_b=cb))
        self.pairs = pairs
        self.n_pairs = len(pairs)
        self.is_tool_tool = np.array([p.is_tool_tool for p in pairs], dtype=bool)
        self.own_safety_m = np.array([
            np.nan if p.obstacle is None or getattr(getattr(p.obstacle, "spec", None),
                                                    "safety_distance_m", None) is None
            else float(p.obstacle.spec.safety_distance_m) for p in pairs])
        """Per pair the obstacle's own safety distance [m] (NaN: the configuration's)."""
        self._pair_index = PairIndex(pairs)
        self._measure_all = np.full(self.n_pairs, np.inf)
        """A far distance no pair is beyond: every pair measured (no coherence)."""
        self.coherence = PairCoherence(pairs, self.capsules, self.obstacles)
        self._capsule_layout = CapsuleLayout(
            self.capsules, [p for p, kind in zip(pairs, self.coherence.kind, strict=True)
                            if kind == PAIR_COAL])
        self.coherence.layout = self._capsule_layout
        self.member = np.zeros((self.n_arms, self.n_pairs), dtype=bool)
        """``member[i, p]``: pair ``p`` involves arm ``i``."""
        for k, p in enumerate(pairs):
            self.member[p.arm_a, k] = True
            if p.arm_b is not None:
                self.member[p.arm_b, k] = True
        W = self.columns.width
        k = self.n_arms
        self._motion = np.zeros((len(self.obstacles), 9))
        self._rotations = np.tile(np.eye(3), (len(self.obstacles), 1, 1))
        self._own_rotation = [False] * len(self.obstacles)
        """Whether row ``k`` of the rotations holds the shape's own (unturned) one."""
        self._spinning = [False] * len(self.obstacles)
        """Whether obstacle ``k``'s angular velocity in the motion rows may be nonzero."""
        self.R_links = np.zeros((3 * k, 3, 3))
        self.o_links = np.zeros((3 * k, 3))
        """Every arm's tool-link placements [m], link ``3 i + {shaft, wrist, jaw}``."""
        self.R_shaft = np.zeros((k, 3, 3))
        self.p_shaft_m = np.zeros((k, 3))
        self.J_shaft = np.zeros((k, 6, W))
        """World-aligned shaft-frame Jacobians, zero-padded to width ``W``."""
        self.J_pose = np.zeros((k, 6, W))
        """Tip-pose rows per arm: position then orientation rows (position first), or
        the 6D logarithm rows (:mod:`app.tasks.pose`), written by the compiled assembly."""
        self.rate_pose = np.zeros((k, 6))
        self.ee_pos_error_m = np.zeros(k)
        self.ee_rot_error_rad = np.zeros(k)
        self.manipulability = np.zeros(k)
        self.manip_grad = np.zeros((k, W))
        self._S = np.zeros((k, 6, W))
        self.q_m = [a.neutral() for a in arms]
        self.q_driven = np.zeros(self.n)
        self.batch: PairBatch | None = None
        self.betas = np.zeros(self.n_pairs)
        self.beta_arm = np.zeros(k)
        self.min_distance_m = np.full(k, np.inf)
        self.min_margin_m = np.full(k, np.inf)
        self.targets: list[TargetSample] = []
        self.R_des = np.tile(np.eye(3), (k, 1, 1))
        self.p_des = np.zeros((k, 3))
        self.twist_des = np.zeros((k, 6))
        """The targets' rotations, positions [m] and body twists [m/s, rad/s]
        (:meth:`set_targets`)."""
        self.tracked = np.ones(k)
        """1 for an arm whose tip tracks its target, 0 for one driven by another task
        (a camera arm, :mod:`app.tasks.field_of_view`): its pose rows get weight 0."""

    @property
    def pair_batch(self) -> PairBatch:
        """This cycle's pair distances and rows (:meth:`update_pairs` must have run)."""
        if self.batch is None:
            raise RuntimeError("the pairs are read before update_pairs ran")
        return self.batch

    # ------------------------------------------------------------------ update
    def place_capsules(self) -> None:
        """Give every capsule its coal placement at the last :meth:`update_kinematics`
        (for readers of ``capsule.transform``: a cycle places only the capsules of
        coal's pairs)."""
        for k in range(len(self._capsule_layout.capsules)):
            self._capsule_layout.place_one(k)

    def update_kinematics(self, q: list[np.ndarray]) -> None:
        """Every arm's frames, Jacobians and capsule placements at ``q`` [rad]."""
        kin = self.kinematics
        self.load_joints(q)
        kin.update(kin.q)
        # The shaft, wrist and jaw frames are links 3 i + {0, 1, 2}: the capsules, the
        # shaft rows (RCM, insertion) and the pairs' rows all take them from here.
        _tool_frames(kin.R, kin.p, kin.J_lwa, kin.q, *self.frame_arrays())
        self._capsule_layout.place(self.R_links, self.o_links)

    def load_joints(self, q: list[np.ndarray]) -> None:
        """Take ``q`` [rad] (one vector per arm, all its joints; checked and copied) as the
        joint positions the next kinematics are computed at."""
        q_stack = self.kinematics.q
        if len(q) != self.n_arms:
            raise ValueError(f"q: {len(q)} arms, expected {self.n_arms}")
        for i, (qi, shape, st) in enumerate(zip(q, self._q_shapes, self.states, strict=True)):
            qa = np.array(qi, dtype=float)
            if qa.shape != shape:
                raise ValueError(f"q of arm {i}: shape {qa.shape}, expected {shape}")
            q_stack[i, :shape[0]] = qa
            st.read(qa)
        self.q_m = q

    @property
    def capsule_layout(self) -> CapsuleLayout:
        """Where the capsules are placed each cycle (coal transforms of coal's pairs)."""
        return self._capsule_layout

    def pair_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The obstacles' motion rows and orientations (:meth:`place_obstacles`) and the
        pairs' row layout (:class:`~app.geometry.pairs.PairIndex`), kept for the
        configuration's lifetime."""
        return self._motion, self._rotations, self._pair_index.rows

    def frame_arrays(self) -> tuple[np.ndarray, ...]:
        """:func:`_tool_frames`' arrays after the kinematics' (the columns, then what it
        writes: the links, the shaft frames and Jacobians, the driven joints)."""
        cols = self.columns
        return (cols.col0, cols.ncol, self.R_links, self.o_links, self.R_shaft, self.p_shaft_m,
                self.J_shaft, self.q_driven)

    def update_pairs(self, obstacles: list[ObstacleSample],
                     far_m: np.ndarray | None = None) -> PairBatch:
        """Distances and Jacobian rows of every pair (kinematics must be current).

        With ``far_m`` (the settings' :attr:`~app.control.settings.Settings.far_m`), pairs beyond
        it are measured only when they may have come closer
        (:class:`~app.geometry.coherence.PairCoherence`); without, every pair is
        measured (finite differences of the distances need that).  Capsule, sphere and
        capsule-obstacle pairs are measured in closed form
        (:mod:`app.geometry.closest`), the others by coal."""
        self.place_obstacles(obstacles)
        cols = self.columns
        self.batch = self.coherence.batch(
            self.R_links, self.o_links, self.kinematics.J_lwa, self._motion, self._rotations,
            self.far(far_m), self._pair_index, cols.col0, cols.ncol, cols.n)
        return self.batch

    def far(self, far_m: np.ndarray | None) -> np.ndarray:
        """The distances beyond which pairs need not be measured [m]: ``far_m``, or
        (``None``) none: every pair measured."""
        return self._measure_all if far_m is None else far_m

    def place_obstacles(self, obstacles: list[ObstacleSample]) -> None:
        """Place every obstacle's shape and write its motion rows (velocity [m/s],
        angular velocity [rad/s], centre [m]) and orientation for the pairs."""
        if len(obstacles) != len(self.obstacles):
            raise ValueError(f"obstacles: {len(obstacles)} samples, expected "
                             f"{len(self.obstacles)}")
        if not obstacles:
            return
        motion = self._motion
        rotations = self._rotations
        own, spinning = self._own_rotation, self._spinning
        # One conversion per column block for all obstacles (~0.6 us a numpy write).
        motion[:, 0:3] = [ob.velocity_m_s for ob in obstacles]
        motion[:, 6:9] = [ob.centre_m for ob in obstacles]
        for k, (shape, ob) in enumerate(zip(self.obstacles, obstacles, strict=True)):
            rotation = ob.rotation
            shape.place(ob.centre_m, rotation)
            if rotation is not None:
                rotations[k] = rotation
                own[k] = False
            elif not own[k]:
                # A shape placed without a rotation has its own fixed one: read once.
                rotations[k] = shape.transform.getRotation()
                own[k] = True
            w = ob.angular_velocity_rad_s
            if w is not None:
                motion[k, 3:6] = w
                spinning[k] = True
            elif spinning[k]:
                motion[k, 3:6] = 0.0
                spinning[k] = False

    def set_targets(self, targets: list[TargetSample]) -> None:
        """This cycle's targets, also as the arrays the compiled assembly reads."""
        if len(targets) != self.n_arms:
            raise ValueError(f"targets: {len(targets)} arms, expected {self.n_arms}")
        self.targets = targets
        if not targets:
            return
        # One conversion from pinocchio per target and one numpy write per array for
        # all of them (each write costs ~0.6 us whatever it copies).
        H = np.array([tg.T_world_target.homogeneous for tg in targets])
        self.R_des[:] = H[:, :3, :3]
        self.p_des[:] = H[:, :3, 3]
        self.twist_des[:] = [_NO_TWIST if tg.twist_body is None else tg.twist_body
                             for tg in targets]

    def update(self, q: list[np.ndarray], targets: list[TargetSample],
               obstacles: list[ObstacleSample]) -> None:
        """The inputs of a cycle's rows at joint positions ``q`` (one vector per arm)
        [rad]: kinematics, every pair (all measured) and the targets.  The pose rows,
        manipulability, gains and level rows follow from them in one compiled call
        (:class:`app.control.assembly.CompiledAssembly`)."""
        self.update_kinematics(q)
        self.update_pairs(obstacles)
        self.set_targets(targets)
