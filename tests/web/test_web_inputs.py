"""Validation of gizmo and panel inputs, and the latest-value slot."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from app.runtime.inputs import (
    InputSlot,
    InvalidInput,
    LiveSettings,
    LoadScenario,
    PoseInput,
    validate_point,
    validate_pose,
    validate_settings,
)

TROCAR = np.array([-0.05, 0.0, 0.0])


def test_pose_is_normalised_and_copied() -> None:
    position = np.array([-0.02, 0.0, -0.08])
    wxyz = np.array([2.0, 0.0, 0.0, 0.0])
    pose = validate_pose(position, wxyz, TROCAR)
    assert np.allclose(pose.wxyz, [1.0, 0.0, 0.0, 0.0])
    position[0] = 9.0  # viser updates its arrays in place
    assert pose.position_m[0] == pytest.approx(-0.02)


@pytest.mark.parametrize(("position", "wxyz", "why"), [
    ([np.nan, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], "not finite"),
    ([0.0, 0.0, -0.05], [np.inf, 0.0, 0.0, 0.0], "not finite"),
    ([0.0, 0.0, -0.05], [0.0, 0.0, 0.0, 0.0], "zero"),
    ([0.6, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0], "from the trocar"),
    ([0.0, 0.0], [1.0, 0.0, 0.0, 0.0], "expected 3"),
])
def test_bad_poses_are_rejected(position: list[float], wxyz: list[float], why: str) -> None:
    with pytest.raises(InvalidInput, match=why):
        validate_pose(position, wxyz, TROCAR)


def test_points_and_settings() -> None:
    assert np.allclose(validate_point((0.0, 0.01, -0.1)), [0.0, 0.01, -0.1])
    with pytest.raises(InvalidInput):
        validate_point((0.0, np.nan, 0.0))
    ok = LiveSettings(True, True, 0.03, 0.005)
    assert validate_settings(ok) is ok
    with pytest.raises(InvalidInput, match="at least 1 mm below activation_distance_m"):
        validate_settings(LiveSettings(True, True, 0.01, 0.01))
    with pytest.raises(InvalidInput, match="safety_distance_m: must be >= 0"):
        validate_settings(LiveSettings(True, True, 0.01, -0.001))
    with pytest.raises(InvalidInput, match=r"activation_distance_m: must be > 0 and <= 0.2"):
        validate_settings(LiveSettings(True, True, 1000.0, 0.005))
    with pytest.raises(InvalidInput, match="within"):
        validate_point((1e300, 0.0, 0.0))


def test_slot_keeps_newest_value_and_consumes_commands() -> None:
    slot = InputSlot()
    v0 = slot.version
    for x in (0.01, 0.02, 0.03):
        slot.set_target(0, PoseInput(np.array([x, 0.0, 0.0]), np.array([1.0, 0, 0, 0])))
    slot.set_grasp(1, 0.3)
    slot.command("pause")
    slot.command("play")
    version, state = slot.take()
    assert version > v0
    assert state.targets[0].position_m[0] == pytest.approx(0.03)
    assert state.grasp_rad == {1: 0.3}
    assert state.commands == ("pause", "play")
    assert slot.has_target(0) and not slot.has_target(1)
    _, again = slot.take()
    assert again.commands == () and 0 in again.targets


def test_reset_and_load_clear_inputs_in_one_step() -> None:
    slot = InputSlot()
    slot.set_target(0, PoseInput(np.zeros(3), np.array([1.0, 0, 0, 0])))
    slot.set_obstacle(0, np.zeros(3))
    slot.set_settings(LiveSettings(False, True, 0.03, 0.005))
    slot.command("reset", clear_inputs=True)
    _, state = slot.take()
    assert state.targets == {} and state.obstacles == {} and state.settings is not None
    slot.set_grasp(0, 0.2)
    slot.command(LoadScenario(Path("x.toml")), clear_inputs=True)
    _, state = slot.take()
    assert state.grasp_rad == {} and state.settings is None


def test_concurrent_writers_lose_nothing_but_older_values() -> None:
    slot = InputSlot()

    def writer(arm: int) -> None:
        for k in range(2000):
            slot.set_target(arm, PoseInput(np.array([k, 0.0, 0.0]), np.array([1.0, 0, 0, 0])))

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    version, state = slot.take()
    assert version == 8000
    assert all(state.targets[i].position_m[0] == 1999 for i in range(4))


def test_notice_expires(monkeypatch: pytest.MonkeyPatch) -> None:
    import app.runtime.inputs as inputs

    now = [1000.0]
    monkeypatch.setattr(inputs.time, "monotonic", lambda: now[0])
    slot = InputSlot()
    slot.notify("left target rejected")
    assert slot.notice() == "left target rejected"
    now[0] += inputs.NOTICE_LIFETIME_S + 0.1
    assert slot.notice() == ""


def test_replace_adopts_a_forwarded_state_and_signals_changes() -> None:
    sender, receiver = InputSlot(), InputSlot()
    assert not sender.changed.is_set()
    sender.set_target(1, PoseInput(np.array([0.1, 0.0, 0.0]), np.array([1.0, 0, 0, 0])))
    sender.command("pause")
    assert sender.changed.is_set()
    _, state = sender.take()
    receiver.set_obstacle(0, np.zeros(3))  # stale: the sender's state has no obstacle moves
    receiver.replace(state)
    assert receiver.changed.is_set()
    _, got = receiver.take()
    assert got.obstacles == {} and got.commands == ("pause",)
    assert got.targets[1].position_m[0] == pytest.approx(0.1)
