"""Temporal coherence of the pair distances (app.geometry.coherence.PairCoherence).

Far pairs are measured only when their shapes may have come closer: the reported
distance of an unmeasured pair must be a lower bound of the true one, within
twice the slack of it, and beyond the pair's threshold; every pair within its
threshold is measured; and the controller's joint velocities are those of a
controller that measures every pair every cycle.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.control.controller import HqpController
from app.control.settings import ObstacleSample
from app.geometry.coherence import COHERENCE_SLACK_M
from app.geometry.pairs import evaluate_pairs
from app.resources import builtin_scenario
from app.scenario import load_scenario
from app.scenario.scene import Scene, build_scene

SCENES = ("mixed_arms", "anatomy", "bench_meshes")
_SCENES: dict[str, Scene] = {}


def scene_of(name: str) -> Scene:
    if name not in _SCENES:
        _SCENES[name] = build_scene(load_scenario(builtin_scenario(name)))
    return _SCENES[name]


SAME_M = 1e-9
"""A measured distance and coal's agree to this [m]."""


def exact_batch(ctl: HqpController):  # type: ignore[no-untyped-def]
    cfg = ctl.config
    return evaluate_pairs(cfg.pairs, cfg.states, cfg._motion, cfg.columns, cfg._pair_index)


@settings(max_examples=25, deadline=None)
@given(name=st.sampled_from(SCENES), seed=st.integers(0, 2**31 - 1),
       step_rad=st.sampled_from([1e-5, 1e-4, 1e-3, 2e-2]),
       obstacle_step_m=st.sampled_from([0.0, 1e-5, 1e-4, 3e-3]))
def test_unmeasured_distances_are_tight_lower_bounds(name: str, seed: int, step_rad: float,
                                                    obstacle_step_m: float) -> None:
    """A random walk of every arm's joints and of every obstacle's pose (steps from
    1e-5 to 2e-2 rad, 0 to 3 mm, turns too, and an occasional jump), 60 cycles."""
    scene = scene_of(name)
    ctl = scene.controller
    cfg = ctl.config
    rng = np.random.default_rng(seed)
    q = [qi + rng.normal(0.0, 0.05, qi.shape) for qi in scene.q0]  # near the site
    obs = scene.obstacle_samples(0.0)
    centres = [o.centre_m.copy() for o in obs]
    rots = [np.eye(3) if o.rotation is None else o.rotation.copy() for o in obs]
    far = ctl.settings.far_m
    skipped = 0
    for k in range(60):
        jump = rng.random() < 0.05
        q = [qi + rng.normal(0.0, 0.3 if jump else step_rad, qi.shape) for qi in q]
        q = [np.clip(qi, a.q_lower, a.q_upper) for qi, a in zip(q, scene.arms, strict=True)]
        for i in range(len(centres)):
            centres[i] = centres[i] + rng.normal(0.0, obstacle_step_m, 3)
            rots[i] = pin.exp3(rng.normal(0.0, 20.0 * obstacle_step_m, 3)) @ rots[i]
        samples = [ObstacleSample(c, np.zeros(3), R, np.zeros(3))
                   for c, R in zip(centres, rots, strict=True)]
        cfg.update_kinematics(q)
        coherent = cfg.update_pairs(samples, far).distance_m.copy()
        measured = cfg.coherence.measured
        exact = exact_batch(ctl).distance_m
        # Measured pairs agree with coal to 1e-9 m, not bit for bit: capsule and sphere
        # pairs are measured in closed form (app.geometry.closest).
        same = np.abs(coherent - exact) <= SAME_M
        skipped += int(np.sum(~same))
        assert np.all(coherent <= exact + SAME_M), (k, np.max(coherent - exact))
        assert np.all(exact - coherent <= 2.0 * COHERENCE_SLACK_M + 1e-9)
        assert np.all(coherent[~same] > far[~same])
        assert np.all(same[exact <= far]), "a pair within its threshold went unmeasured"
        assert measured >= int(np.sum(exact <= far))
    if step_rad <= 1e-5 and obstacle_step_m <= 1e-5:
        assert skipped > 0, "nothing was ever skipped in a nearly static scene"


def test_static_scene_measures_each_far_pair_once() -> None:
    scene = scene_of("anatomy")
    ctl = scene.controller
    cfg = ctl.config
    q = [qi.copy() for qi in scene.q0]
    samples = scene.obstacle_samples(0.0)
    cfg.update_kinematics(q)
    cfg.coherence.d_ref[:] = -np.inf  # forget earlier cycles
    cfg.update_pairs(samples, ctl.settings.far_m)
    assert cfg.coherence.measured == cfg.n_pairs
    near = int(np.sum(exact_batch(ctl).distance_m <= ctl.settings.far_m))
    cfg.update_pairs(samples, ctl.settings.far_m)
    assert cfg.coherence.measured == near < cfg.n_pairs


@pytest.mark.parametrize("name", ["anatomy_camera", "case3_dynamic_obstacle", "mixed_arms"])
def test_joint_velocities_are_those_of_measuring_every_pair(name: str) -> None:
    """The closed loop with and without coherence, side by side for 1.5 s: the same
    joint velocities (1e-12 rad/s) and the same contacts at every cycle."""
    runs = []
    for coherent in (True, False):
        scene = build_scene(load_scenario(builtin_scenario(name)))
        scene.controller.coherent_pairs = coherent
        runs.append(scene)
    a, b = runs
    qa = [qi.copy() for qi in a.q0]
    qb = [qi.copy() for qi in b.q0]
    dt = a.scenario.dt_s
    skipped = 0
    for k in range(1500):
        t = k * dt
        ra = a.controller.step(qa, [tr.sample(t) for tr in a.trajectories], a.obstacle_samples(t))
        rb = b.controller.step(qb, [tr.sample(t) for tr in b.trajectories], b.obstacle_samples(t))
        assert ra.ok == rb.ok and ra.contacts == rb.contacts
        for da, db in zip(ra.dq, rb.dq, strict=True):
            np.testing.assert_allclose(da, db, rtol=0.0, atol=1e-12, err_msg=f"cycle {k}")
        skipped += a.controller.config.n_pairs - a.controller.config.coherence.measured
        qa = a.controller.integrate(qa, ra.dq)
        qb = b.controller.integrate(qb, rb.dq)
    assert skipped > 0


@pytest.mark.parametrize("name", ["case4_two_tools", "mixed_arms"])
def test_only_coal_pairs_capsules_are_placed_and_a_fallback_places_its_own(name: str) -> None:
    """The controller gives coal placements only to the capsules of coal's pairs; a
    closed-form pair whose axes touch falls back to coal (:func:`measure_pairs`) and
    has its two capsules placed first: its distance is coal's at the cycle's link
    placements, not at wherever the capsules were last put."""
    scene = build_scene(load_scenario(builtin_scenario(name)))
    cfg = scene.controller.config
    coh, layout = cfg.coherence, cfg._capsule_layout
    coal_capsules = {int(c) for k in np.flatnonzero(coh.kind == 0) for c in coh.table[k, :2]
                     if c >= 0}
    assert sorted(coal_capsules) == layout._placed
    k = int(np.flatnonzero(coh.kind == 1)[0])  # a tool-tool pair: closed form
    a, b = int(coh.table[k, 0]), int(coh.table[k, 1])
    la, lb = int(layout.link[a]), int(layout.link[b])
    assert la != lb
    n_links = cfg.R_links.shape[0]
    R_links = np.tile(np.eye(3), (n_links, 1, 1))
    o_links = np.arange(n_links * 3, dtype=float).reshape(n_links, 3)  # apart
    R_links[lb] = pin.rpy.rpyToMatrix(np.pi / 2, 0.0, 0.0)  # b's axis across a's
    mid = lambda c: 0.5 * float(coh._z[c].sum())  # noqa: E731  # centre along its link z
    o_links[lb] = o_links[la] + mid(a) * R_links[la][:, 2] - mid(b) * R_links[lb][:, 2]
    for j, c in enumerate(layout.capsules):  # stale coal placements, far apart
        c.transform.setTranslation(np.array([5.0 * j, 7.0, 0.0]))
    layout.place(R_links, o_links)
    P = cfg.n_pairs
    coh.d_ref[:] = -np.inf
    cols = cfg.columns
    distance = coh.batch(R_links, o_links, cfg.kinematics.J_lwa, cfg._motion, cfg._rotations,
                         np.full(P, np.inf), cfg._pair_index, cols.col0, cols.ncol,
                         cols.n).distance_m
    radii = coh._capsule_radius_m
    assert distance[k] == pytest.approx(-(radii[a] + radii[b]), abs=1e-9)  # crossing axes
    every = type(layout)([[c for c in layout.capsules]])
    every.link, every.z_mid_m = layout.link, layout.z_mid_m
    every.place(R_links, o_links)
    assert distance[k] == pytest.approx(cfg.pairs[k].query().distance_m, abs=1e-12)
