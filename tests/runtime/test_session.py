"""Record, replay and export: a live session through the real server and the protocol
client, stopped by SIGTERM, replayed headless to 1e-9 rad; broken session files."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.devtools.wire_client import WireClient
from app.runtime.replay import replay_session
from app.runtime.session_reader import read_session
from tests.support import ROOT, poll

BAIL_OUT_S = 90.0
REPLAY_TOL_RAD = 1e-9


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cli(*args: str, cwd: Path = ROOT) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app", *args], cwd=cwd, text=True,
                          capture_output=True, timeout=BAIL_OUT_S)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A session recorded from ``python -m app --record DIR`` (control loop in its child
    process), driven by a protocol client: a target drag, a capsule drag and turn, a
    grasp and a safety-distance change, pause and play; stopped with SIGTERM."""
    rec = tmp_path_factory.mktemp("rec")
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app", "--port", str(port), "--scenario",
                             "shapes_demo", "--record", str(rec)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client = WireClient(f"http://127.0.0.1:{port}")
        assert poll(lambda: proc.poll() is not None or _connects(client), BAIL_OUT_S), \
            "the server did not come up"
        assert proc.poll() is None
        names = ("/left/target", "/right/target", "/obstacles/rod")
        assert client.wait_for(lambda c: all(n in c.positions for n in names), BAIL_OUT_S)
        assert poll(lambda: any(rec.glob("*.jsonl")), BAIL_OUT_S)
        time.sleep(0.3)
        p = client.positions["/right/target"].copy()
        w = client.orientations.get("/right/target", np.array([1.0, 0, 0, 0]))
        client.drag("/right/target", p + np.array([0.008, -0.006, 0.004]), w, steps=15)
        time.sleep(0.3)
        rod = client.positions["/obstacles/rod"].copy()
        turn = np.array([np.cos(0.3), 0.0, np.sin(0.3), 0.0])
        client.drag("/obstacles/rod", rod + np.array([0.0, 0.01, 0.0]), turn, steps=10)
        time.sleep(0.3)
        client.wait_for(lambda c: any(
            m.get("props", {}).get("label") == "right grasp [rad]" for m in c.gui_values()),
            BAIL_OUT_S)
        client.set_gui("right grasp [rad]", 0.3)
        client.set_gui("Safety [mm]", 6.0)
        time.sleep(0.3)
        client.set_gui("Run", "Pause")
        time.sleep(0.2)
        client.set_gui("Run", "Play")
        time.sleep(0.5)
        client.close()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=BAIL_OUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, out
    files = sorted(rec.glob("*.jsonl"))
    assert len(files) == 1, files
    return files[0]


def _connects(client: WireClient) -> bool:
    try:
        client.connect()
    except OSError:
        return False
    return True


def test_sigterm_leaves_a_complete_session_that_replays_to_1e_9(recorded: Path) -> None:
    session = read_session(recorded)
    assert session.final_q_rad is not None, "SIGTERM must write the end line"
    kinds = [e.get("e") for e in session.events]
    assert "in" in kinds
    fields = {k for e in session.events for k in e}
    # every kind of input reached the loop and was recorded
    assert {"targets", "obstacles", "obstacle_wxyz", "grasp_rad", "settings",
            "commands"} <= fields, fields
    commands = [c for e in session.events for c in e.get("commands", [])]
    assert "pause" in commands and "play" in commands
    result = replay_session(session)
    assert result.cycles == session.cycles > 500
    assert result.samples_compared >= 5
    assert result.final_error_rad is not None and result.final_error_rad <= REPLAY_TOL_RAD
    assert result.max_sample_error_rad <= REPLAY_TOL_RAD
    # the drag moved the right arm: a replay that ignored the inputs would differ
    first = session.samples[0][1]
    assert float(np.max(np.abs(session.final_q_rad[1] - first[1]))) > 1e-3


def test_run_session_writes_metrics_plots_report_and_export(recorded: Path,
                                                            tmp_path: Path) -> None:
    out = tmp_path / "out"
    res = _cli("run", str(recorded), "--out", str(out), "--export", str(tmp_path / "x.csv"),
               "--quiet")
    assert res.returncode == 0, res.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["replay"]["final_error_rad"] <= REPLAY_TOL_RAD
    assert (out / "report.md").is_file() and any(out.glob("*.png"))
    with open(tmp_path / "x.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == metrics["steps"]
    for col in ("t_s", "left.q3_rad", "right.q8_rad", "left.ee_pos_error_m", "left.beta",
                "right.min_distance_m", "right.tip_qw", "rod.x_m"):
        assert col in rows[0], col
    # the export's joints are the recorded ones: row n is the state after n cycles
    session = read_session(recorded)
    checked = 0
    for n, q in session.samples:
        if n < len(rows):
            assert float(rows[n]["right.q0_rad"]) == float(q[1][0])
            assert float(rows[n]["left.q6_rad"]) == float(q[0][6])
            checked += 1
    assert checked >= 5
    assert all(np.isfinite(float(r["left.rcm_error_m"])) for r in rows)


def test_parquet_export_matches_csv(tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    res = _cli("run", "case1_tracking", "--out", str(tmp_path), "--no-plots", "--quiet",
               "--set", "scenario.duration_s=0.05", "--export", str(tmp_path / "x.parquet"))
    assert res.returncode == 0, res.stderr
    res = _cli("run", "case1_tracking", "--out", str(tmp_path), "--no-plots", "--quiet",
               "--set", "scenario.duration_s=0.05", "--export", str(tmp_path / "x.csv"))
    assert res.returncode == 0, res.stderr
    table = pq.read_table(tmp_path / "x.parquet").to_pydict()
    with open(tmp_path / "x.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(table["left.q3_rad"]) == len(rows) == 50
    assert [float(r["left.q3_rad"]) for r in rows] == table["left.q3_rad"]


def _error_line(res: subprocess.CompletedProcess[str]) -> str:
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    return lines[0]


def test_truncated_session_is_one_line_exit_2_naming_file_and_line(recorded: Path,
                                                                    tmp_path: Path) -> None:
    lines = recorded.read_text().splitlines(keepends=True)
    cut = tmp_path / "cut.jsonl"
    cut.write_text("".join(lines[:5]) + lines[5][: len(lines[5]) // 2])
    line = _error_line(_cli("run", str(cut), "--out", str(tmp_path / "o")))
    assert f"{cut}:6:" in line and "truncated" in line


def test_corrupted_session_line_is_one_line_exit_2(recorded: Path, tmp_path: Path) -> None:
    lines = recorded.read_text().splitlines(keepends=True)
    bad = tmp_path / "bad.jsonl"
    q_line = next(i for i, s in enumerate(lines) if '"e":"q"' in s)
    lines[q_line] = lines[q_line].replace('"q_rad":[[', '"q_rad":[["x",', 1)
    bad.write_text("".join(lines))
    line = _error_line(_cli("run", str(bad), "--out", str(tmp_path / "o")))
    assert f"{bad}:{q_line + 1}:" in line
    garbage = tmp_path / "garbage.jsonl"
    garbage.write_text(lines[0] + "{not json\n" + "".join(lines[1:]))
    line = _error_line(_cli("run", str(garbage), "--out", str(tmp_path / "o")))
    assert f"{garbage}:2:" in line


def test_a_session_of_another_format_version_is_refused(recorded: Path,
                                                         tmp_path: Path) -> None:
    lines = recorded.read_text().splitlines(keepends=True)
    header = json.loads(lines[0])
    header["version"] = 99
    other = tmp_path / "v99.jsonl"
    other.write_text(json.dumps(header) + "\n" + "".join(lines[1:]))
    line = _error_line(_cli("run", str(other), "--out", str(tmp_path / "o")))
    assert f"{other}:1:" in line and "version 99" in line


def test_a_killed_server_leaves_a_session_that_replays_up_to_its_last_line(
        tmp_path: Path) -> None:
    """SIGKILL: no end line, at most the last flush period lost; what is there replays."""
    port = _free_port()
    proc = subprocess.Popen([sys.executable, "-m", "app", "--port", str(port), "--record",
                             str(tmp_path)], cwd=ROOT, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        assert poll(lambda: any(f.stat().st_size > 2000 for f in tmp_path.glob("*.jsonl")),
                    BAIL_OUT_S)
        time.sleep(1.5)
    finally:
        proc.kill()  # the child control process is left without its parent: it sees EOF
        proc.wait()
    (path,) = tmp_path.glob("*.jsonl")
    assert poll(lambda: _stable(path), BAIL_OUT_S)
    session = read_session(path)
    result = replay_session(session, keep_rows=False)
    assert session.final_q_rad is None or result.final_error_rad is not None
    assert result.samples_compared >= 5
    assert result.max_sample_error_rad <= REPLAY_TOL_RAD


def _stable(path: Path) -> bool:
    size = path.stat().st_size
    time.sleep(1.0)
    return path.stat().st_size == size


def test_panel_record_button_then_replay_with_the_time_slider(tmp_path: Path) -> None:
    """Record and Stop recording from the panel, then Replay that file in the browser:
    the scene shows the recording (the slider moves the tool tip back to where it was)
    and Live returns to the live loop."""
    from tests.support import connect_client, running_app

    with running_app("teleop", record_dir=tmp_path) as app:
        # --record's folder records from the start; Stop, then Record a fresh session
        client = connect_client(app, ("/left/target", "/left/tool_tip"), BAIL_OUT_S)
        try:
            assert poll(lambda: len(list(tmp_path.glob("*.jsonl"))) == 1, BAIL_OUT_S)
            assert client.wait_for(lambda c: {"Session", "Replay time [s]", "Replay run"} <= {
                m.get("props", {}).get("label") for m in c.gui_values()}, BAIL_OUT_S)
            client.set_gui("Session", "Stop recording")
            (first,) = tmp_path.glob("*.jsonl")
            assert poll(lambda: read_ok(first), BAIL_OUT_S)
            time.sleep(1.1)  # a new file name (the name has the second)
            client.set_gui("Session", "Record")
            assert poll(lambda: len(list(tmp_path.glob("*.jsonl"))) == 2, BAIL_OUT_S)
            (second,) = set(tmp_path.glob("*.jsonl")) - {first}
            time.sleep(0.3)
            p = client.positions["/left/target"].copy()
            w = client.orientations.get("/left/target", np.array([1.0, 0, 0, 0]))
            client.drag("/left/target", p + np.array([0.012, 0.0, 0.0]), w, steps=10)
            assert poll(lambda: np.linalg.norm(
                client.world_pose("/left/tool_tip").translation - (p + [0.012, 0, 0])) < 1e-3,
                BAIL_OUT_S)
            time.sleep(0.3)
            client.set_gui("Session", "Stop recording")
            assert poll(lambda: read_ok(second), BAIL_OUT_S)
            assert app.sessions is not None and app.publisher is not None
            client.set_gui("Session file", second.name)
            client.set_gui("Replay", True)
            assert poll(lambda: app.publisher is not None
                        and app.publisher.loop is app.sessions.replay, BAIL_OUT_S)
            client.set_gui("Replay time [s]", 0.0)
            start = app.sessions.replay.frames[0].arms[0].T_world_tip.translation
            assert poll(lambda: np.linalg.norm(
                client.world_pose("/left/tool_tip").translation - start) < 1e-4, BAIL_OUT_S)
            assert np.linalg.norm(start - (p + [0.012, 0, 0])) > 5e-3
            client.set_gui("Replay run", "Play")
            assert poll(lambda: np.linalg.norm(
                client.world_pose("/left/tool_tip").translation - (p + [0.012, 0, 0])) < 1e-3,
                BAIL_OUT_S)
            client.set_gui("Replay run", "Live")
            assert poll(lambda: app.publisher is not None and app.publisher.loop is app.loop,
                        BAIL_OUT_S)
        finally:
            client.close()


def read_ok(path: Path) -> bool:
    try:
        return read_session(path).final_q_rad is not None
    except Exception:
        return False
