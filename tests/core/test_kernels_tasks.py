"""The numba kernels of the manipulability gradient, the batched pair rows and the
limit bounds against straightforward references computed here with numpy.

What the other tests do not pin down:

- manipulability: the suffix-sum / triple-product form and the Cholesky solve
  against ``pinv(J)`` and the explicit Lie-bracket tensor, on random (not only
  robot) Jacobians, exactly singular ones, NaN, and stacks mixing both;
- pair rows: :func:`evaluate_pairs` (one kernel over an index table) against the
  per-pair :meth:`CollisionPair.evaluate` at random configurations with two
  obstacles, i.e. every pair's arm, link and obstacle index;
- bounds: the element-wise kernels against the documented formulas written with
  numpy ufuncs, bit for bit, including NaN, division by zero and broadcasting.
"""

from __future__ import annotations

import numpy as np
import pytest

from app.geometry.capsules import CapsuleLayout
from app.geometry.pairs import (
    CollisionPair,
    PairIndex,
    evaluate_pairs,
    link_placements,
    place_capsules,
)
from app.limits import damper_bound, joint_velocity_bounds
from app.limits.velocity_damper import _damper_rows
from app.model.collision import CapsuleShape, tool_capsules
from app.model.robot import ArmModel
from app.model.state import ArmState
from app.scenario.obstacles import SphereShape
from app.tasks.avoidance import MAX_SEPARATION_M_S
from app.tasks.base import INACTIVE_BOUND
from app.tasks.manipulability import (
    manipulability,
    manipulability_gradient,
    manipulability_gradients,
)
from tests.support import PANDA_DRIVEN, random_configuration

SEED = 20240612


# ------------------------------------------------------------------ manipulability
def _reference_gradient(S: np.ndarray) -> tuple[float, np.ndarray]:
    """``m = sqrt(det(S S^T))`` and ``dm/dq_i = m tr(S^+ dS/dq_i)`` with the full bracket
    tensor ``dS_j/dq_i = [S_i, S_j]`` (j > i), no algebraic shortcut."""
    n = S.shape[1]
    m = float(np.sqrt(np.linalg.det(S @ S.T)))
    S_pinv = np.linalg.pinv(S)
    v, w = S[:3], S[3:]
    grad = np.zeros(n)
    for i in range(n):
        dS = np.zeros_like(S)
        for j in range(i + 1, n):
            dS[:3, j] = np.cross(w[:, i], v[:, j]) + np.cross(v[:, i], w[:, j])
            dS[3:, j] = np.cross(w[:, i], w[:, j])
        grad[i] = m * np.trace(S_pinv @ dS)
    return m, grad


def test_manipulability_gradient_matches_reference() -> None:
    """Random 6x9 Jacobians (scaled over six decades): value to 1e-12, gradient to
    1e-10 of its largest entry (the references' own rounding grows with cond(S))."""
    rng = np.random.default_rng(SEED)
    S = rng.normal(size=(60, 6, PANDA_DRIVEN)) * 10.0 ** rng.uniform(-3, 3, size=(60, 1, 1))
    m, grad = manipulability_gradients(S)
    assert m.shape == (60,) and grad.shape == (60, PANDA_DRIVEN)
    for k in range(len(S)):
        m_ref, g_ref = _reference_gradient(S[k])
        assert m[k] == pytest.approx(m_ref, rel=1e-12)
        np.testing.assert_allclose(grad[k], g_ref, rtol=0, atol=1e-10 * np.abs(g_ref).max())
        assert manipulability(S[k]) == pytest.approx(m_ref, rel=1e-12)


def test_manipulability_singular_and_mixed_stack() -> None:
    """Exactly rank-deficient (a zero row, all zero) or NaN arms get ``m = 0`` and a
    zero gradient; the regular arms of the same stack are unaffected (bit for bit the
    single-arm result).  (A generic rank-deficient ``S`` gives a rounding-level
    ``m ~ sqrt(eps)``, with any determinant formula.)"""
    rng = np.random.default_rng(SEED + 1)
    S = rng.normal(size=(5, 6, PANDA_DRIVEN))
    S[1, 4] = 0.0  # no angular velocity about y
    S[2] = 0.0
    S[3, 0, 2] = np.nan
    m, grad = manipulability_gradients(S)
    for k in (1, 2, 3):
        assert m[k] == 0.0 and np.all(grad[k] == 0.0), k
        assert manipulability(S[k]) == 0.0
    for k in (0, 4):
        m1, g1 = manipulability_gradient(S[k])
        assert m[k] == m1 > 0.0
        np.testing.assert_array_equal(grad[k], g1)


def test_manipulability_any_layout() -> None:
    """Non-contiguous inputs (a 6x9 slice of a 6x10 Jacobian, Fortran order) give the
    same results as their contiguous copies."""
    rng = np.random.default_rng(SEED + 2)
    J10 = rng.normal(size=(6, 10))
    view = J10[:, :PANDA_DRIVEN]
    assert not view.flags.c_contiguous
    m, g = manipulability_gradient(view)
    m_c, g_c = manipulability_gradient(np.ascontiguousarray(view))
    assert m == m_c and manipulability(view) == manipulability(np.asfortranarray(view))
    np.testing.assert_array_equal(g, g_c)
    stack = np.asfortranarray(rng.normal(size=(2, 6, PANDA_DRIVEN)))
    for a, b in zip(manipulability_gradients(stack),
                    manipulability_gradients(np.ascontiguousarray(stack)), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="shape"):
        manipulability_gradients(rng.normal(size=(2, 3, PANDA_DRIVEN)))


# -------------------------------------------------------------------- pair rows
def test_evaluate_pairs_matches_per_pair(arms: list[ArmModel]) -> None:
    """Two arms, two moving spheres near the tools and all nine tool-tool pairs:
    the batched rows equal :meth:`CollisionPair.evaluate` pair by pair (1e-12)."""
    rng = np.random.default_rng(SEED + 3)
    states = [ArmState(a) for a in arms]
    capsules = [[CapsuleShape(s) for s in tool_capsules(a.geometry)] for a in arms]
    spheres = [SphereShape(0.004), SphereShape(0.01)]
    pairs = [CollisionPair(f"{i}.{c.spec.name}|{o}", i, c, sphere=sph, obstacle_index=o)
             for i in range(2) for c in capsules[i] for o, sph in enumerate(spheres)]
    pairs += [CollisionPair(f"0.{ca.spec.name}|1.{cb.spec.name}", 0, ca, arm_b=1, capsule_b=cb)
              for ca in capsules[0] for cb in capsules[1]]
    index = PairIndex(pairs)
    n_total = 2 * PANDA_DRIVEN
    for _ in range(8):
        for st, caps, arm in zip(states, capsules, arms, strict=True):
            st.update(random_configuration(arm, rng))
            place_capsules(st, caps)
        for o, sph in enumerate(spheres):
            sph.place(states[o].T_world_tip.translation + rng.uniform(-0.03, 0.03, 3))
        velocities = [rng.normal(size=3) * 0.02 for _ in spheres]
        batch = evaluate_pairs(pairs, states, velocities, None, index)
        assert batch.J.shape == (len(pairs), n_total)
        for k, pair in enumerate(pairs):
            ob = pair.obstacle_index
            ref = pair.evaluate(states, None if ob is None else velocities[ob], n_total)
            assert batch.distance_m[k] == ref.distance_m, pair.label
            np.testing.assert_array_equal(batch.p_a[k], ref.p_a)
            np.testing.assert_array_equal(batch.p_b[k], ref.p_b)
            np.testing.assert_allclose(batch.J[k], ref.J, rtol=0,
                                       atol=1e-12 * max(np.abs(ref.J).max(), 1.0),
                                       err_msg=pair.label)
            assert batch.d_dot_ext[k] == pytest.approx(ref.d_dot_ext, rel=1e-12, abs=1e-15)
    # Without the cached index, and with too few obstacle velocities (no silent overrun).
    again = evaluate_pairs(pairs, states, velocities)
    np.testing.assert_array_equal(again.J, batch.J)
    with pytest.raises(IndexError, match="obstacle"):
        evaluate_pairs(pairs, states, velocities[:1], None, index)


# ----------------------------------------------------------------- limit bounds
def _reference_joint_bounds(q, q_lower, q_upper, v_max, dt_s, gain):  # type: ignore[no-untyped-def]
    """The module docstring's bounds with numpy ufuncs (margin, clamp, midpoint rule within
    the velocity limit)."""
    ulp = 4.0 * np.finfo(float).eps * (np.abs(q) + np.maximum(np.abs(q_lower), np.abs(q_upper)))
    to_lower = gain * (np.subtract(q_lower, q)) / dt_s
    to_upper = gain * (np.subtract(q_upper, q)) / dt_s
    to_lower = np.where(to_lower < 0.0, np.minimum(to_lower + ulp / dt_s, 0.0), to_lower)
    to_upper = np.where(to_upper > 0.0, np.maximum(to_upper - ulp / dt_s, 0.0), to_upper)
    lower = np.maximum(to_lower, np.negative(v_max))
    upper = np.minimum(to_upper, v_max)
    mid = np.minimum(np.maximum(0.5 * (lower + upper), np.negative(v_max)), v_max)
    bad = lower > upper
    return np.where(bad, mid, lower), np.where(bad, mid, upper)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_joint_velocity_bounds_match_formula() -> None:
    """Inside, near and beyond the limits, with NaN/inf entries, ``dt = 0`` and
    broadcasting ((m, n) against (n,), scalars, lists): identical to the formula."""
    rng = np.random.default_rng(SEED + 4)
    lo = rng.uniform(-3.0, 0.0, PANDA_DRIVEN)
    hi = lo + rng.uniform(0.01, 4.0, PANDA_DRIVEN)
    v_max = rng.uniform(1.0, 3.0, PANDA_DRIVEN)
    q = rng.uniform(lo - 0.5, hi + 0.5, size=(300, PANDA_DRIVEN))
    near = rng.integers(0, 3, size=q.shape)
    gap = rng.choice([0.0, 1e-15, 1e-9, -1e-6, 1e-4], size=q.shape)
    q = np.where(near == 1, lo + gap, np.where(near == 2, hi - gap, q))
    q[rng.random(q.shape) < 0.02] = np.nan
    q[rng.random(q.shape) < 0.01] = np.inf
    cases = [(q, lo, hi, v_max), (q[7], lo, hi, v_max), (q[:, 3], lo[3], hi[3], 2.0),
             (list(q[5]), lo, hi, 1e6 * v_max), (q[0, 0], lo[0], hi[0], v_max[0])]
    for dt_s, gain in [(1e-3, 1.0), (4e-3, 0.3), (0.0, 0.5)]:
        for args in cases:
            got = joint_velocity_bounds(*args, dt_s, gain)
            ref = _reference_joint_bounds(*args, dt_s, gain)
            for g, r in zip(got, ref, strict=True):
                assert g.shape == np.shape(r)
                np.testing.assert_array_equal(g, r)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_damper_rows_match_formula() -> None:
    """The velocity damper's rows are ``C = -J`` and ``d = max(xi (d - d_s) / (d_i - d_s)
    + ext, -MAX_SEPARATION_M_S)`` inside ``d_i`` for a pair with rows, else
    ``INACTIVE_BOUND`` (NaN distances inactive, ``d_i = d_s`` without an exception)."""
    rng = np.random.default_rng(SEED + 5)
    P, n = 200, 18
    d = rng.uniform(-0.01, 0.05, P)
    ext = rng.normal(size=P) * 0.02
    d[:3] = [np.nan, np.inf, -np.inf]
    J = rng.normal(size=(P, n))
    for safety, influence, xi in [(0.005, 0.02, 0.01), (0.005, 0.005, 0.01), (0.0, 0.03, 0.5)]:
        for on in (True, False):
            pair_on = rng.random(P) < 0.8
            C, bound = np.full((P, n), np.nan), np.full(P, np.nan)
            _damper_rows(J, d, ext, pair_on, on, np.full(P, safety), np.full(P, influence),
                         xi, MAX_SEPARATION_M_S, C, bound)
            active = np.maximum(xi * (d - safety) / (influence - safety) + ext,
                                -MAX_SEPARATION_M_S)
            ref = np.where(on & pair_on & (d < influence), active, INACTIVE_BOUND)
            np.testing.assert_array_equal(bound, ref)
            np.testing.assert_array_equal(C, -J)
            for k in range(3, P):
                if on and pair_on[k] and d[k] < influence:
                    assert max(damper_bound(d[k], ext[k], safety, influence, xi),
                               -MAX_SEPARATION_M_S) == bound[k]


# ------------------------------------------------------------------ pose rows
def _rotations() -> list[np.ndarray]:
    """Random rotations and the hard ones: tiny angles, the Taylor switch, near pi
    (both sides of the diagonal formula's switch) and exactly pi about several axes."""
    import pinocchio as pin

    rng = np.random.default_rng(SEED)
    out = [np.eye(3)]
    for _ in range(40):
        out.append(pin.exp3(rng.normal(size=3) * rng.uniform(0.1, 1.0)))
    for angle in (1e-12, 1e-8, 1e-5, 1.2e-4, 1e-3, 0.5, 2.0, np.pi - 0.02, np.pi - 0.01,
                  np.pi - 1e-3, np.pi - 1e-6, np.pi - 1e-10, np.pi):
        for _ in range(4):
            axis = rng.normal(size=3)
            out.append(pin.exp3(axis / np.linalg.norm(axis) * angle))
    for axis in np.eye(3):
        out.append(pin.exp3(axis * np.pi))
    return out


def test_log3_and_jlog3_match_pinocchio() -> None:
    """``log3`` is pinocchio's to 1e-9 and inverts ``exp3``; ``jlog3`` is pinocchio's
    and inverts ``Jexp3``.  Within 1e-6 of pi the rotation vector's sign is
    ill-conditioned (at pi both signs are the same rotation), so there only
    ``exp3(log3(M)) == M`` and the angle are compared."""
    import pinocchio as pin

    from app.tasks.pose import jlog3, log3

    for M in _rotations():
        w = np.empty(3)
        theta = log3(M, w)
        ref = pin.log3(M)
        assert theta == pytest.approx(np.linalg.norm(ref), abs=2e-8)
        assert np.linalg.norm(w) == pytest.approx(np.linalg.norm(ref), abs=1e-9)
        assert np.allclose(pin.exp3(w), M, atol=1e-9), (M, w)
        J = np.empty((3, 3))
        jlog3(theta, w, J)
        assert np.allclose(J @ pin.Jexp3(w), np.eye(3), atol=1e-8), (M, w)
        if np.linalg.norm(ref) < np.pi - 1e-6:
            assert np.allclose(w, ref, atol=1e-9), (M, w, ref)
            assert np.allclose(J, pin.Jlog3(M), atol=1e-9), (M, J - pin.Jlog3(M))


def _reference_split_rows(R: np.ndarray, p: np.ndarray, T_des: object, J_local: np.ndarray,
                          twist: np.ndarray, gain: float, max_lin: float, max_ang: float
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The position-first rows of app.tasks.pose's docstring with pinocchio and numpy."""
    import pinocchio as pin

    assert isinstance(T_des, pin.SE3)
    M = R.T @ T_des.rotation
    e = np.concatenate([T_des.translation - p, pin.log3(M)])
    Jlog = pin.Jlog3(M)
    J = np.vstack([R @ J_local[:3], Jlog @ M.T @ J_local[3:]])
    corr = gain * e
    for part, cap in ((slice(0, 3), max_lin), (slice(3, 6), max_ang)):
        norm = np.linalg.norm(corr[part])
        if norm > cap:
            corr[part] *= cap / norm
    corr[:3] += T_des.rotation @ twist[:3]
    corr[3:] += Jlog @ twist[3:]
    return J, corr, e


@pytest.mark.parametrize("twist", [None, "random"])
def test_split_pose_rows_match_the_reference(arms: list[ArmModel], twist: str | None) -> None:
    import pinocchio as pin

    from app.tasks.pose import PoseTask

    rng = np.random.default_rng(SEED + 1)
    task = PoseTask(120.0, max_linear_m_s=0.05, max_angular_rad_s=1.0)
    for arm in arms:
        st = ArmState(arm)
        for k, R_err in enumerate(_rotations()[::3]):
            st.update(random_configuration(arm, rng))
            T = st.T_world_tip
            # Small and large position errors (the linear cap off and on).
            offset = rng.normal(size=3) * (1e-4 if k % 2 else 0.05)
            T_des = pin.SE3(T.rotation @ R_err, T.translation + offset)
            nu = None if twist is None else rng.normal(size=6) * 0.1
            J, rate, e = task.split_rows_and_error(st, T_des, nu)
            J_ref, rate_ref, e_ref = _reference_split_rows(
                T.rotation, T.translation, T_des, st.J_tip_local,
                np.zeros(6) if nu is None else nu, task.gain_per_s, task.max_linear_m_s,
                task.max_angular_rad_s)
            if np.linalg.norm(e_ref[3:]) > np.pi - 1e-9:
                # A half turn: w and -w are the same rotation, and which one a log picks
                # is decided by round-off in R^T R_des; the rotation itself must agree.
                assert np.allclose(pin.exp3(e[3:]), pin.exp3(e_ref[3:]), atol=1e-9)
                assert np.allclose(e[:3], e_ref[:3], atol=1e-9)
                assert np.allclose(J[:3], J_ref[:3], atol=1e-9)
                continue
            assert np.allclose(e, e_ref, atol=1e-9)
            assert np.allclose(J, J_ref, atol=1e-9)
            assert np.allclose(rate, rate_ref, atol=1e-9)


def test_capsules_placed_from_the_stacked_links_match_the_frame_product(
        arms: list[ArmModel]) -> None:
    """:class:`CapsuleLayout` (the controller's way, from :func:`link_placements`) puts
    every capsule where the SE3 product of its frame and offset does
    (:func:`place_capsules`), to the last bits, at random configurations; a capsule
    offset that is not a translation along its link's z is refused."""
    rng = np.random.default_rng(SEED + 5)
    states = [ArmState(a) for a in arms]
    layout_caps = [[CapsuleShape(s) for s in tool_capsules(a.geometry)] for a in arms]
    ref_caps = [[CapsuleShape(s) for s in tool_capsules(a.geometry)] for a in arms]
    layout = CapsuleLayout(layout_caps)
    assert len(layout.capsules) == sum(len(c) for c in ref_caps) > 0
    for _ in range(20):
        for st, caps, arm in zip(states, ref_caps, arms, strict=True):
            st.update(random_configuration(arm, rng))
            place_capsules(st, caps)
        R_links, o_links = link_placements(states)
        for i, st in enumerate(states):
            np.testing.assert_array_equal(R_links[3 * i + 1], st.T_world_wrist.rotation)
            np.testing.assert_array_equal(o_links[3 * i + 2], st.T_world_jaw.translation)
        layout.place(R_links, o_links)
        for mine, ref in zip(layout.capsules, [c for caps in ref_caps for c in caps],
                             strict=True):
            np.testing.assert_array_equal(mine.transform.getRotation(),
                                          ref.transform.getRotation())
            np.testing.assert_allclose(mine.transform.getTranslation(),
                                       ref.transform.getTranslation(), rtol=0, atol=1e-15)
    tilted = CapsuleShape(tool_capsules(arms[0].geometry)[0])
    tilted.offset = tilted.offset * tilted.offset.Random()
    with pytest.raises(ValueError, match="translation along its link's z"):
        CapsuleLayout([[tilted]])
