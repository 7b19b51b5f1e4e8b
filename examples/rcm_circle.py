"""One tool runs a circle under its trocar; the controller keeps the remote centre
of motion while it tracks the tip.  Headless, no web app: the controller as a library.

    python examples/rcm_circle.py [SECONDS]

The scene is the paper's Case I (``scenarios/case1_tracking.toml``); the loop below is
the whole closed loop: sample the targets, one control cycle, integrate.
"""

from __future__ import annotations

import sys

from app.resources import builtin_scenario
from app.scenario import load_scenario
from app.scenario.scene import build_scene


def main(seconds: float = 2.0) -> dict[str, float]:
    """Run ``seconds`` of Case I; returns the worst RCM and tip errors [m]."""
    scene = build_scene(load_scenario(builtin_scenario("case1_tracking")))
    ctl, dt = scene.controller, scene.scenario.dt_s
    q = [qi.copy() for qi in scene.q0]
    worst = {"rcm_error_m": 0.0, "ee_pos_error_m": 0.0}
    for k in range(int(round(seconds / dt))):
        t = k * dt
        targets = [trajectory.sample(t) for trajectory in scene.trajectories]
        result = ctl.step(q, targets, scene.obstacle_samples(t))
        if not result.ok:
            raise RuntimeError(result.message)  # the arms would hold still
        q = ctl.integrate(q, result.dq)
        if k > 0:  # cycle k reports the errors of its input state
            for arm in result.arms:
                worst["rcm_error_m"] = max(worst["rcm_error_m"], arm.rcm_error_m)
                worst["ee_pos_error_m"] = max(worst["ee_pos_error_m"], arm.ee_pos_error_m)
    return worst


if __name__ == "__main__":
    out = main(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0)
    print(f"RCM error max {out['rcm_error_m'] * 1e6:.3f} um, "
          f"tip error max {out['ee_pos_error_m'] * 1e6:.3f} um")
