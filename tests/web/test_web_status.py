"""The status line names the real cause: avoidance before limits, joints by the names
a user knows, one pair while two are about as near (:mod:`app.web.status`)."""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from app.model.robot import build_arm_model
from app.web.status import AVOID_MEMORY_S, PAIR_HYSTERESIS_M, ReachMonitor, compose_status


def _snap(t: float, err_m: float, beta: float, distances: tuple[float, float] = (0.02, 0.03),
          betas: tuple[float, float] = (0.0, 0.0)) -> Any:
    arm = SimpleNamespace(name="left")
    a = SimpleNamespace(ee_pos_error_m=err_m, ee_rot_error_rad=0.0, beta=beta,
                        min_distance_m=min(distances), q=np.zeros(10))
    pairs = [SimpleNamespace(label="left.jaw|ball"), SimpleNamespace(label="right.jaw|ball")]
    return SimpleNamespace(
        epoch=0, resets=0, sim_time_s=t, arms=[a], loading=False, ok=True, message="",
        notice="", playing=True, settings=SimpleNamespace(safety_distance_m=0.005),
        scene=SimpleNamespace(arms=[arm], controller=SimpleNamespace(pairs=pairs)),
        pairs=SimpleNamespace(distance_m=np.array(distances)), betas=np.array(betas))


def test_an_arm_pushed_away_is_avoiding_not_unreachable() -> None:
    """5 mm off its target for seconds while an obstacle holds it (beta 0.95, falling
    to 0 for single cycles): never "unreachable"; once it has not avoided for
    AVOID_MEMORY_S, the stalled error is reported as unreachable."""
    monitor = ReachMonitor()
    t = 0.0
    for k in range(300):  # 3 s at 10 ms
        beta = 0.0 if k % 7 == 0 else 0.95
        assert not monitor.update(_snap(t, 5e-3, beta))[0], t
        t += 0.01
    flagged = [monitor.update(_snap(t + 0.01 * k, 5e-3, 0.0))[0] for k in range(200)]
    first = flagged.index(True)
    assert 0.01 * first >= AVOID_MEMORY_S - 0.02


@pytest.mark.parametrize("robot", ["panda", "ur5"])
def test_joints_are_named_as_a_user_knows_them(robot: str) -> None:
    arm = build_arm_model("left", pin.SE3.Identity(), robot)
    names = [arm.driven_joint_label(k) for k in range(arm.n_driven)]
    assert names[:arm.n_arm] == [f"joint {k + 1}" for k in range(arm.n_arm)]
    assert names[arm.n_arm:] == ["wrist pitch", "wrist yaw"]


def test_the_avoiding_line_keeps_its_pair_while_another_is_about_as_near() -> None:
    monitor = ReachMonitor()
    shown = []
    for k in range(40):  # the two pairs trade places by 0.2 mm, back and forth
        d_left = 0.0100 + (0.0002 if k % 2 else -0.0002)
        snap = _snap(0.01 * k, 0.0, 0.5, distances=(d_left, 0.0100), betas=(0.5, 0.5))
        shown.append(compose_status(snap, [False], "", monitor).text.split(" at ")[0])
    assert len(set(shown)) == 1, set(shown)
    # A pair nearer by more than the hysteresis takes over.
    snap = _snap(1.0, 0.0, 0.5, distances=(0.02, 0.02 - 2 * PAIR_HYSTERESIS_M),
                 betas=(0.5, 0.5))
    assert "right.jaw / ball" in compose_status(snap, [False], "", monitor).text
