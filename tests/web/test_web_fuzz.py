"""Wire fuzzing: a raw websocket client sends malformed and extreme messages.

After every case the server must still serve the page over HTTP, a fresh
client must connect and receive only finite values, no client may have been
sent a NaN or infinity, the control loop must keep cycling, and a rejected
input must show in the app's status line.  Messages that viser cannot decode
(wrong types, missing fields, garbage bytes) close the sender's connection
only.  Timeouts are bail-outs for a broken app, never performance assertions.
"""

from __future__ import annotations

import functools
import http.client
import math
import time
from collections.abc import Iterator
from typing import Any

import msgspec.msgpack
import numpy as np
import pytest

from app.cli import build_parser
from app.devtools.wire_client import WireClient
from app.runtime.inputs import (
    MAX_TARGET_DISTANCE_M,
    InvalidInput,
    validate_orientation,
    validate_pose,
)
from app.web import LiveApp
from tests.support import connect_client, running_app, scenario_path
from tests.support import poll as poll_until

BAIL_OUT_S = 30.0
BURST_UPDATES = 3000
BURST_S = 1.0
LEFT, RIGHT, BALL = "/left/target", "/right/target", "/obstacles/ball"
NAMES = (LEFT, RIGHT, "/left/tool_tip", "/right/tool_tip", BALL)


poll = functools.partial(poll_until, timeout_s=BAIL_OUT_S)


@pytest.fixture(scope="module")
def app() -> Iterator[LiveApp]:
    """One app for the module (control loop in its child process, the default)."""
    with running_app() as live:
        yield live


def connect(app: LiveApp) -> WireClient:
    return connect_client(app, NAMES, BAIL_OUT_S,
                          lambda c: any("hqp-status" in _content(m) for m in c.gui.values()))


@pytest.fixture(scope="module")
def watcher(app: LiveApp) -> Iterator[WireClient]:
    """A client that only watches, connected through the whole module."""
    client = connect(app)
    try:
        yield client
    finally:
        client.close()


@pytest.fixture
def fuzzer(app: LiveApp) -> Iterator[WireClient]:
    client = connect(app)
    try:
        yield client
    finally:
        client.close()


def _content(msg: dict[str, Any]) -> str:
    return str(msg.get("props", {}).get("content", ""))


def status_text(client: WireClient) -> str:
    """The status line as the client shows it."""
    return " ".join(_content(m) for m in client.gui_values() if "hqp-status" in _content(m))


def clear_notice(app: LiveApp, watcher: WireClient) -> None:
    """Let the previous case's rejection notice go, so the next one is its own."""
    app.slot.notify("")
    assert watcher.wait_for(lambda c: "rejected" not in status_text(c), BAIL_OUT_S)


def update(name: object, position: object, wxyz: object) -> dict[str, Any]:
    return {"type": "TransformControlsUpdateMessage", "name": name, "wxyz": wxyz,
            "position": position, "owner": ""}


def assert_healthy(app: LiveApp, watcher: WireClient) -> None:
    """The app still serves, accepts clients, sends finite values and cycles."""
    assert app.loop is not None and app.loop.running
    conn = http.client.HTTPConnection("127.0.0.1", app.port, timeout=10)
    conn.request("GET", "/")
    response = conn.getresponse()
    assert response.status == 200 and b"<html" in response.read().lower()
    conn.close()
    fresh = connect(app)
    try:
        time.sleep(0.1)
        assert fresh.non_finite == []
        for name, trocar in ((LEFT, (-0.05, 0.0, 0.0)), (RIGHT, (0.05, 0.0, 0.0))):
            assert np.linalg.norm(fresh.positions[name] - trocar) <= MAX_TARGET_DISTANCE_M
            assert np.linalg.norm(fresh.orientations[name]) == pytest.approx(1.0, abs=1e-6)
    finally:
        fresh.close()
    cycle = app.loop.snapshot.cycle
    assert poll(lambda: app.loop.snapshot.cycle > cycle), "the control loop stopped"  # type: ignore[union-attr]
    assert watcher.non_finite == [] and not watcher.closed
    assert app.loop.snapshot.stats.invariants.ok, app.loop.snapshot.stats.invariants


NAN, INF = math.nan, math.inf
GOOD_P, GOOD_Q = [-0.03, 0.005, -0.085], [0.0, 1.0, 0.0, 0.0]

REJECTED: list[tuple[str, dict[str, Any], str]] = [
    ("nan_position", update(LEFT, [NAN, 0.0, -0.08], GOOD_Q), "left target rejected: pose is not"),
    ("inf_position", update(RIGHT, [0.0, INF, -0.08], GOOD_Q), "right target rejected: pose is"),
    ("huge_position", update(LEFT, [1e308, -1e308, 1e308], GOOD_Q), "more than 500 mm"),
    ("far_position", update(LEFT, [-0.05, 0.0, -0.6], GOOD_Q), "from the trocar"),
    ("zero_quaternion", update(LEFT, GOOD_P, [0.0, 0.0, 0.0, 0.0]), "quaternion is zero"),
    ("nan_quaternion", update(RIGHT, [0.03, 0.0, -0.08], [NAN, 0.0, 1.0, 0.0]), "not finite"),
    ("short_position", update(LEFT, [0.01, 0.02], GOOD_Q), "expected 3 position"),
    ("long_quaternion", update(LEFT, GOOD_P, [1.0, 0.0, 0.0, 0.0, 0.0]), "expected 3 position"),
    ("obstacle_nan", update(BALL, [0.0, NAN, -0.09], [1.0, 0.0, 0.0, 0.0]),
     "obstacle ball rejected"),
    ("obstacle_inf", update(BALL, [INF, 0.0, -0.09], [1.0, 0.0, 0.0, 0.0]),
     "obstacle ball rejected"),
    ("position_is_a_dict", update(LEFT, {"x": 1.0}, GOOD_Q), "position is not a list"),
    ("obstacle_zero_quaternion", update(BALL, [0.0, 0.03, -0.09], [0.0, 0.0, 0.0, 0.0]),
     "obstacle ball rejected: orientation"),
]


@pytest.mark.parametrize(("case", "message", "notice"), REJECTED, ids=[c[0] for c in REJECTED])
def test_bad_gizmo_values_are_rejected_and_not_echoed(
        app: LiveApp, watcher: WireClient, fuzzer: WireClient, case: str,
        message: dict[str, Any], notice: str) -> None:
    clear_notice(app, watcher)
    name = str(message["name"])
    fuzzer.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": ""})
    fuzzer.send(message)
    fuzzer.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": ""})
    assert watcher.wait_for(lambda c: notice in status_text(c), BAIL_OUT_S), status_text(watcher)
    assert notice in app.slot.notice()
    # Every client, the sender included, is sent the gizmo's last valid pose.
    for client in (watcher, fuzzer):
        assert client.wait_for(lambda c: bool(np.all(np.isfinite(c.positions[name]))
                                              and c.positions[name].shape == (3,)
                                              and np.all(np.abs(c.positions[name]) < 1.0)),
                               BAIL_OUT_S), client.positions[name]
    assert fuzzer.non_finite == []
    assert_healthy(app, watcher)


def test_non_unit_quaternion_is_accepted_and_sent_back_unit(
        app: LiveApp, watcher: WireClient, fuzzer: WireClient) -> None:
    goal = np.array([-0.027, 0.002, -0.082])
    fuzzer.send(update(LEFT, goal.tolist(), [1e308, 0.0, 1e308, 0.0]))
    assert app.loop is not None
    assert poll(lambda: np.allclose(app.loop.snapshot.arms[0].T_world_target.translation,  # type: ignore[union-attr]
                                    goal))
    R = app.loop.snapshot.arms[0].T_world_target.rotation
    assert np.allclose(R @ R.T, np.eye(3)) and R[1, 1] == pytest.approx(1.0)  # 90 deg about y
    assert watcher.wait_for(lambda c: np.allclose(c.orientations[LEFT],
                                                  [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]),
                            BAIL_OUT_S), watcher.orientations[LEFT]
    assert_healthy(app, watcher)


IGNORED: list[tuple[str, dict[str, Any]]] = [
    ("unknown_gizmo", update("/nope/target", [NAN, 1e308, 0.0], [0.0, 0.0, 0.0, 0.0])),
    ("unknown_scene_node", update("/left/tool_tip", [NAN, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])),
    ("name_is_a_list", update(["/left/target"], GOOD_P, GOOD_Q)),
    ("drag_end_without_start", {"type": "TransformControlsDragEndMessage", "name": LEFT,
                                "owner": ""}),
    ("unknown_gui_uuid", {"type": "GuiUpdateMessage", "uuid": "no-such-uuid",
                          "updates": {"value": NAN}}),
]


@pytest.mark.parametrize(("case", "message"), IGNORED, ids=[c[0] for c in IGNORED])
def test_messages_for_unknown_targets_are_ignored(
        app: LiveApp, watcher: WireClient, fuzzer: WireClient, case: str,
        message: dict[str, Any]) -> None:
    assert app.loop is not None
    loop = app.loop
    targets = [a.T_world_target.translation.copy() for a in loop.snapshot.arms]
    fuzzer.send(message)
    # A valid drag afterwards on the same connection: once the watcher sees it,
    # the fuzz message has been handled.
    marker = np.array([0.0, 0.04, -0.09]) + np.random.default_rng().uniform(-1e-3, 1e-3, 3)
    fuzzer.drag(BALL, marker, np.array([1.0, 0.0, 0.0, 0.0]))
    assert watcher.wait_for(lambda c: np.allclose(c.positions[BALL], marker), BAIL_OUT_S)
    assert all(np.array_equal(a.T_world_target.translation, t)
               for a, t in zip(loop.snapshot.arms, targets, strict=True))
    assert not fuzzer.closed and fuzzer.non_finite == []
    assert_healthy(app, watcher)


UNDECODABLE: list[tuple[str, bytes | str]] = [
    ("string_position", msgspec.msgpack.encode(update(LEFT, ["x", 0.0, 0.0], GOOD_Q))),
    ("position_is_none", msgspec.msgpack.encode(update(LEFT, None, GOOD_Q))),
    ("missing_position", msgspec.msgpack.encode({"type": "TransformControlsUpdateMessage",
                                                 "name": LEFT, "wxyz": GOOD_Q})),
    ("missing_type", msgspec.msgpack.encode({"name": LEFT, "position": GOOD_P})),
    ("unknown_type", msgspec.msgpack.encode({"type": "RmRfMessage", "path": "/"})),
    ("not_a_map", msgspec.msgpack.encode([1, 2, 3])),
    ("garbage_bytes", bytes(range(256)) * 4),
    ("truncated_msgpack", msgspec.msgpack.encode(update(LEFT, GOOD_P, GOOD_Q))[:-7]),
    ("empty_frame", b""),
    ("text_frame", '{"type": "TransformControlsUpdateMessage"}'),
]


@pytest.mark.parametrize(("case", "frame"), UNDECODABLE, ids=[c[0] for c in UNDECODABLE])
def test_undecodable_frames_drop_only_their_sender(
        app: LiveApp, watcher: WireClient, fuzzer: WireClient, case: str,
        frame: bytes | str) -> None:
    assert app.loop is not None
    target = app.loop.snapshot.arms[0].T_world_target.translation.copy()
    fuzzer.send_raw(frame)
    assert fuzzer.wait_for(lambda c: c.closed, BAIL_OUT_S), "viser kept a broken connection"
    assert np.array_equal(app.loop.snapshot.arms[0].T_world_target.translation, target)
    assert_healthy(app, watcher)


def gui_uuid(client: WireClient, label: str) -> str:
    uuids = [u for u, m in client.gui.items() if m.get("props", {}).get("label") == label]
    assert uuids, label
    return uuids[-1]


def gui_value(client: WireClient, label: str) -> Any:
    """A widget's value as the client shows it (creation value, then updates)."""
    msg = client.gui[gui_uuid(client, label)]
    return msg.get("props", {}).get("value", msg.get("value"))


@pytest.mark.parametrize("value", ["/etc/passwd", "../x.toml", "../../scenarios/teleop.toml",
                                   str(scenario_path("case1_tracking")), "teleop.toml\x00.sh",
                                   ""])
def test_scenario_picker_never_names_a_file(app: LiveApp, watcher: WireClient,
                                            fuzzer: WireClient, value: str) -> None:
    """Only the files the picker offers load; a client's value is a key, never a path."""
    assert app.loop is not None
    clear_notice(app, watcher)
    epoch = app.loop.snapshot.epoch
    fuzzer.send({"type": "GuiUpdateMessage", "uuid": gui_uuid(fuzzer, "Scenario"),
                 "updates": {"value": value}})
    assert watcher.wait_for(lambda c: "scenario rejected" in status_text(c), BAIL_OUT_S)
    # Everyone is shown the scenario that runs, and it did not change.
    assert watcher.wait_for(lambda c: gui_value(c, "Scenario") == "Teleoperation", BAIL_OUT_S)
    time.sleep(0.3)
    assert app.loop.snapshot.epoch == epoch and not app.loop.snapshot.loading
    assert app.loop.snapshot.scene.scenario.source == scenario_path("teleop")
    assert_healthy(app, watcher)


@pytest.mark.parametrize(("label", "value", "notice"), [
    ("left grasp [rad]", NAN, "grasp rejected"),
    ("right grasp [rad]", 1e308, "grasp rejected"),
    ("Activation [mm]", 1e308, "settings rejected"),
    ("Activation [mm]", -INF, "settings rejected"),
    ("Safety [mm]", NAN, "settings rejected"),
    ("Activation [mm]", 5.0, "settings rejected"),  # in range, but not above the 5 mm safety
])
def test_bad_slider_values_are_rejected_and_reverted(
        app: LiveApp, watcher: WireClient, fuzzer: WireClient, label: str, value: float,
        notice: str) -> None:
    assert app.loop is not None
    clear_notice(app, watcher)
    settings = app.loop.snapshot.settings
    before = gui_value(watcher, label)
    fuzzer.send({"type": "GuiUpdateMessage", "uuid": gui_uuid(fuzzer, label),
                 "updates": {"value": value}})
    if label.endswith("[mm]"):  # the distances commit with their form (Enter, blur)
        fuzzer.submit_form_of(label)
    assert watcher.wait_for(lambda c: notice in status_text(c), BAIL_OUT_S), status_text(watcher)
    assert watcher.wait_for(lambda c: gui_value(c, label) == before, BAIL_OUT_S)
    assert app.loop.snapshot.settings == settings
    assert all(math.isfinite(a.q[9]) for a in app.loop.snapshot.arms)
    assert_healthy(app, watcher)


def test_burst_of_thousands_of_updates(app: LiveApp, watcher: WireClient,
                                       fuzzer: WireClient) -> None:
    """3000 updates within ~1 s, a third of them invalid; the last one is valid."""
    assert app.loop is not None
    loop = app.loop
    rng = np.random.default_rng(5)
    centre = np.array([-0.025, 0.0, -0.08])
    bad = [([NAN, 0.0, 0.0], GOOD_Q), ([1e308, 0.0, 0.0], GOOD_Q), (GOOD_P, [0.0] * 4),
           ([0.0, 0.0], GOOD_Q), (GOOD_P, [INF, 0.0, 0.0, 0.0])]
    messages = []
    for k in range(BURST_UPDATES - 1):
        if k % 3 == 2:
            p, q = bad[k % len(bad)]
            messages.append(msgspec.msgpack.encode(update(LEFT, p, q)))
        else:
            p = centre + rng.uniform(-0.005, 0.005, 3)
            messages.append(msgspec.msgpack.encode(update(LEFT, p.tolist(), GOOD_Q)))
    last = centre + np.array([0.002, -0.001, 0.001])
    messages.append(msgspec.msgpack.encode(update(LEFT, last.tolist(), GOOD_Q)))
    quiet0 = loop.snapshot.stats.invariants
    time.sleep(BURST_S)
    s0 = loop.snapshot.stats.invariants
    quiet = (s0.cycles - quiet0.cycles) / max(s0.wall_s - quiet0.wall_s, 1e-9)
    fuzzer.send({"type": "TransformControlsDragStartMessage", "name": LEFT, "owner": ""})
    t0 = time.monotonic()
    chunk = BURST_UPDATES // 20
    for k in range(0, BURST_UPDATES, chunk):
        for m in messages[k:k + chunk]:
            fuzzer.send_raw(m)
        time.sleep(max(0.0, t0 + BURST_S * (k + chunk) / BURST_UPDATES - time.monotonic()))
    sent_s = time.monotonic() - t0
    s1 = loop.snapshot.stats.invariants
    fuzzer.send({"type": "TransformControlsDragEndMessage", "name": LEFT, "owner": ""})
    # The newest (valid) update wins; the invalid ones never reach the controller.
    assert poll(lambda: np.allclose(loop.snapshot.arms[0].T_world_target.translation, last))
    assert watcher.wait_for(lambda c: np.allclose(c.positions[LEFT], last), BAIL_OUT_S)
    assert "left target rejected" in status_text(watcher) or watcher.wait_for(
        lambda c: "left target rejected" in status_text(c), BAIL_OUT_S)
    rate = (s1.cycles - s0.cycles) / max(s1.wall_s - s0.wall_s, 1e-9)
    print(f"\nburst: {BURST_UPDATES} updates sent in {sent_s:.2f} s; control loop "
          f"{rate:.0f} Hz meanwhile, {quiet:.0f} Hz in the second before "
          f"(ratio {rate / quiet:.2f}; target {loop.snapshot.stats.target_hz:.0f} Hz)")
    assert not fuzzer.closed and fuzzer.non_finite == []
    assert_healthy(app, watcher)


def test_server_binds_loopback_unless_told_otherwise(app: LiveApp) -> None:
    assert LiveApp(scenario_path("teleop")).host == "127.0.0.1"
    assert build_parser().parse_args([]).host == "127.0.0.1"
    listening = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as f:
                rows = [line.split() for line in f.readlines()[1:]]
        except OSError:
            continue
        for row in rows:
            address, port = row[1].rsplit(":", 1)
            if int(port, 16) == app.port and row[3] == "0A":  # LISTEN
                listening.add(address)
    assert listening == {"0100007F"}, listening  # 127.0.0.1 only, no IPv6, no 0.0.0.0


def test_validation_of_extreme_values() -> None:
    """The validators themselves: no overflow, no zero quaternion let through."""
    trocar = np.zeros(3)
    pose = validate_pose([0.0, 0.0, -0.1], [1e308, 0.0, 1e308, 0.0], trocar)
    assert np.allclose(pose.wxyz, [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0])
    for position, wxyz, why in (([1e308, 1e308, 0.0], GOOD_Q, "more than 500 mm"),
                                ([0.0, 0.0, 0.0], [1e-300, 0.0, 0.0, 0.0], "zero"),
                                (["a", 0.0, 0.0], GOOD_Q, "not a list of numbers"),
                                ([0.0, 0.0, 0.0], [[1.0], [0.0]], "expected 3 position")):
        with pytest.raises(InvalidInput, match=why):
            validate_pose(position, wxyz, trocar)
    assert np.allclose(validate_orientation([0.0, 0.0, 3.0, 0.0]), [0.0, 0.0, 1.0, 0.0])
    for wxyz in ([0.0] * 4, [NAN, 1.0, 0.0, 0.0], [1.0, 0.0, 0.0], "abcd"):
        with pytest.raises(InvalidInput):
            validate_orientation(wxyz)
