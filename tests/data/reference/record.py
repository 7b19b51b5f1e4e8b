"""Record the reference sessions the cycle is compared against (``tests/test_reference_cycles.py``).

Run once, with the cycle whose answers are the reference::

    python tests/data/reference/record.py

Each case is a shipped scenario (with optional overrides) run closed loop from its
initial configuration for a number of cycles.  For every cycle ``k`` the file keeps
the cycle's inputs (every target's pose and body twist, every obstacle's centre,
velocity, rotation and angular velocity), the joint state ``q_k`` it read [rad],
the joint velocities it returned [rad/s] and whether it solved (``ok``).  The next
state is ``q_{k+1} = q_k + dq_k dt`` on the driven joints (the controller's own
``integrate``).

Re-recording replaces the reference: do it only when a change of the answers is
intended, and say so in the commit.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[2]
sys.path.insert(0, str(ROOT))

from app.resources import builtin_scenario  # noqa: E402
from app.scenario import load_scenario  # noqa: E402
from app.scenario.scene import build_scene  # noqa: E402

CASES: dict[str, tuple[str, list[str], int]] = {
    # name: (built-in scenario, overrides, cycles)
    "worst_case": ("bench_worst_case", [], 3000),
    "dynamic_obstacle_6d": ("case3_dynamic_obstacle", ['tasks.tracking="6d"'], 1500),
    "mixed_arms": ("mixed_arms", [], 1500),
    "anatomy_camera": ("anatomy_camera", [], 1000),
}
"""The recorded cases: two Pandas and a sphere where most pairs are active and some
cycles need a QP (the benchmark's scene), a moving sphere with 6D tracking, a Panda
beside a UR5, and three arms over organ meshes with an endoscope holder."""


PERTURBED = 4
"""Controllers fed the recorded states plus round-off noise (:data:`NOISE_RAD`)."""
NOISE_RAD = 1e-15
"""Standard deviation of the noise added to every joint [rad] (a few ulp of q)."""


def record(scenario_name: str, overrides: list[str], cycles: int) -> dict[str, np.ndarray]:
    """Run ``cycles`` cycles of the scenario and return the arrays of one case file.

    Beside the run, :data:`PERTURBED` more controllers of the same scenario are fed
    each recorded state with :data:`NOISE_RAD` of noise on every joint, in step; the
    largest difference of their velocities from the recorded ones is the cycle's
    round-off floor ``dq_floor_rad_s``: how far apart two implementations that differ
    only in round-off may be at that state (near a singularity the cascade amplifies
    round-off by up to ~1e8)."""
    scenario = load_scenario(builtin_scenario(scenario_name), overrides)
    scene = build_scene(scenario)
    ctl = scene.controller
    twins = [build_scene(scenario).controller for _ in range(PERTURBED)]
    rng = np.random.default_rng(0)
    dt = scene.scenario.dt_s
    n_arms, n_obs = len(scene.arms), len(scene.obstacles)
    nq = max(a.nq for a in scene.arms)
    nd = max(a.n_driven for a in scene.arms)
    out = {
        "q_rad": np.full((cycles, n_arms, nq), np.nan),
        "dq_rad_s": np.full((cycles, n_arms, nd), np.nan),
        "ok": np.zeros(cycles, bool),
        "dq_floor_rad_s": np.zeros(cycles),
        "T_world_target": np.zeros((cycles, n_arms, 4, 4)),
        "twist_body": np.zeros((cycles, n_arms, 6)),
        "obstacle_centre_m": np.zeros((cycles, n_obs, 3)),
        "obstacle_velocity_m_s": np.zeros((cycles, n_obs, 3)),
        "obstacle_rotation": np.full((cycles, n_obs, 3, 3), np.nan),
        "obstacle_angular_velocity_rad_s": np.full((cycles, n_obs, 3), np.nan),
    }
    q = [qi.copy() for qi in scene.q0]
    for k in range(cycles):
        t = k * dt
        targets = [tr.sample(t) for tr in scene.trajectories]
        obstacles = scene.obstacle_samples(t)
        res = ctl.step(q, targets, obstacles)
        floor = 0.0
        for twin in twins:
            noisy = [qi + NOISE_RAD * rng.normal(size=qi.shape) for qi in q]
            other = twin.step(noisy, targets, obstacles)
            floor = max(floor, max(float(np.abs(a - b).max())
                                   for a, b in zip(other.dq, res.dq, strict=True)))
        out["dq_floor_rad_s"][k] = floor
        for i, (qi, dqi, tg) in enumerate(zip(q, res.dq, targets, strict=True)):
            out["q_rad"][k, i, :len(qi)] = qi
            out["dq_rad_s"][k, i, :len(dqi)] = dqi
            out["T_world_target"][k, i] = tg.T_world_target.homogeneous
            out["twist_body"][k, i] = tg.twist_body
        for o, ob in enumerate(obstacles):
            out["obstacle_centre_m"][k, o] = ob.centre_m
            out["obstacle_velocity_m_s"][k, o] = ob.velocity_m_s
            if ob.rotation is not None:
                out["obstacle_rotation"][k, o] = ob.rotation
            if ob.angular_velocity_rad_s is not None:
                out["obstacle_angular_velocity_rad_s"][k, o] = ob.angular_velocity_rad_s
        out["ok"][k] = res.ok
        q = ctl.integrate(q, res.dq)
    return out


def main() -> None:
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                            text=True, check=False).stdout.strip()
    for name, (scenario_name, overrides, cycles) in CASES.items():
        arrays = record(scenario_name, overrides, cycles)
        np.savez_compressed(HERE / f"{name}.npz", scenario=np.array(scenario_name),
                            overrides=np.array(overrides, dtype=str), dt_s=np.array(
                                load_scenario(builtin_scenario(scenario_name),
                                              overrides).dt_s),
                            commit=np.array(commit), **arrays)
        floor = arrays["dq_floor_rad_s"]
        print(f"{name}: {cycles} cycles, {int((~arrays['ok']).sum())} not ok, round-off "
              f"floor median {np.median(floor):.2g} max {floor.max():.2g} rad/s, "
              f"{int((floor > 1e-9).sum())} cycles above 1e-9")


if __name__ == "__main__":
    main()
