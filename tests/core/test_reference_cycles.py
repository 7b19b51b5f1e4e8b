"""The cycle's answers against recorded reference sessions (``tests/data/reference``).

Each file holds a closed-loop run of a shipped scenario recorded with the cycle as
it was before it was compiled (``record.py`` there says how): every cycle's
inputs, joint state and joint velocities.  A rewrite of the cycle must give the
same answers:

* fed each recorded state and input in order, the cycle returns the recorded
  joint velocities within 1e-9 rad/s, or within 10 times the cycle's recorded
  round-off floor where that is larger (``dq_floor_rad_s``: how far the recorded
  cycle itself moved when its joints got 1e-15 rad of noise; near a singularity
  its cascade amplifies round-off, so no second implementation can agree more
  closely there: in the mixed-arms and anatomy scenes the floor is ~1e-8 rad/s);
* run closed loop from the recorded start on the recorded inputs, the joints stay
  within 1e-6 rad of the recorded ones.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from app.control.settings import ObstacleSample, TargetSample
from app.resources import builtin_scenario
from app.scenario import load_scenario
from app.scenario.scene import build_scene

DATA = Path(__file__).resolve().parents[1] / "data" / "reference"
CASES = sorted(p.stem for p in DATA.glob("*.npz"))
DQ_TOL_RAD_S = 1e-9
FLOOR_FACTOR = 10.0
Q_TOL_RAD = 1e-6


def _load(name: str) -> dict[str, np.ndarray]:
    with np.load(DATA / f"{name}.npz") as f:
        return {k: f[k] for k in f.files}


def _inputs(ref: dict[str, np.ndarray], k: int) -> tuple[list[TargetSample],
                                                         list[ObstacleSample]]:
    targets = [TargetSample(pin.SE3(T), tw.copy())
               for T, tw in zip(ref["T_world_target"][k], ref["twist_body"][k], strict=True)]
    obstacles = []
    for o in range(ref["obstacle_centre_m"].shape[1]):
        R = ref["obstacle_rotation"][k, o]
        w = ref["obstacle_angular_velocity_rad_s"][k, o]
        obstacles.append(ObstacleSample(ref["obstacle_centre_m"][k, o].copy(),
                                        ref["obstacle_velocity_m_s"][k, o].copy(),
                                        None if np.isnan(R).any() else R.copy(),
                                        None if np.isnan(w).any() else w.copy()))
    return targets, obstacles


def _scene(ref: dict[str, np.ndarray]):  # type: ignore[no-untyped-def]
    scenario = load_scenario(builtin_scenario(str(ref["scenario"])),
                             [str(s) for s in ref["overrides"]])
    assert scenario.dt_s == float(ref["dt_s"])
    return build_scene(scenario)


def test_reference_files_present() -> None:
    assert len(CASES) >= 4, f"reference sessions missing in {DATA}"
    for name in CASES:
        ref = _load(name)
        assert ref["ok"].all(), f"{name}: the reference has failed cycles"
        floor = ref["dq_floor_rad_s"]
        assert floor.shape == ref["ok"].shape and np.isfinite(floor).all()
        assert np.median(floor) < 1e-7, f"{name}: round-off floor {np.median(floor):.3g}"
        assert np.isfinite(ref["dq_rad_s"][..., :1]).all()


@pytest.mark.parametrize("name", CASES)
def test_recorded_states_give_recorded_velocities(name: str) -> None:
    ref = _load(name)
    scene = _scene(ref)
    ctl = scene.controller
    worst = 0.0
    tol = np.maximum(DQ_TOL_RAD_S, FLOOR_FACTOR * ref["dq_floor_rad_s"])
    for k in range(len(ref["ok"])):
        q = [ref["q_rad"][k, i, :a.nq].copy() for i, a in enumerate(scene.arms)]
        targets, obstacles = _inputs(ref, k)
        res = ctl.step(q, targets, obstacles)
        assert res.ok == bool(ref["ok"][k]), f"{name} cycle {k}: {res.message}"
        for i, dq in enumerate(res.dq):
            err = float(np.max(np.abs(dq - ref["dq_rad_s"][k, i, :len(dq)])))
            worst = max(worst, err)
            assert err <= tol[k], (f"{name} cycle {k} arm {i}: dq differs by {err:.3g} "
                                   f"rad/s (allowed {tol[k]:.3g})")
    assert np.isfinite(worst)


@pytest.mark.parametrize("name", CASES)
def test_closed_loop_stays_on_recorded_joints(name: str) -> None:
    ref = _load(name)
    scene = _scene(ref)
    ctl = scene.controller
    q = [ref["q_rad"][0, i, :a.nq].copy() for i, a in enumerate(scene.arms)]
    for i, qi in enumerate(scene.q0):
        np.testing.assert_allclose(q[i], qi, atol=1e-12, err_msg="the scene's start moved")
    for k in range(len(ref["ok"])):
        for i, a in enumerate(scene.arms):
            err = float(np.max(np.abs(q[i] - ref["q_rad"][k, i, :a.nq])))
            assert err <= Q_TOL_RAD, f"{name} cycle {k} arm {i}: q off by {err:.3g} rad"
        targets, obstacles = _inputs(ref, k)
        res = ctl.step(q, targets, obstacles)
        q = ctl.integrate(q, res.dq)
