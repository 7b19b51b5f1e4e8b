"""A session of a URDF arm replays on another machine: the session carries the arm's
and the tool's URDF bytes (:func:`app.runtime.session.urdf_files`), so the replay does
not read the files again; a URDF edited or removed after the recording changes nothing.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from app.runtime.control_loop import ControlLoop
from app.runtime.inputs import InputSlot
from app.runtime.replay import replay_session
from app.runtime.session import SessionWriter
from app.runtime.session_reader import read_session
from app.scenario import load_scenario
from app.scenario.scene import build_scene
from tests.core.test_urdf_arms import TOOL_KEYS, TOOL_WRIST, generated_arm, write_scenario

REPLAY_TOL_RAD = 1e-9


def test_a_urdf_arm_session_replays_without_its_urdf_files(tmp_path: Path) -> None:
    here, elsewhere = tmp_path / "lab", tmp_path / "elsewhere"
    here.mkdir()
    elsewhere.mkdir()
    urdf, table = generated_arm(here, 3)
    (here / "tool.urdf").write_text(TOOL_WRIST.format(shaft=0.25))
    (here / "pkgs").mkdir()
    path = write_scenario(here, {"gen": {**table, "tool_urdf": "tool.urdf", **TOOL_KEYS,
                                         "package_dirs": ["pkgs"]}}, duration_s=0.3)
    scene = build_scene(load_scenario(path))
    loop = ControlLoop(scene, InputSlot())
    writer = SessionWriter(here / "rec" / "s.jsonl", scene.scenario)
    loop.recorder = writer
    loop.run_cycles(300)
    recorded_q = [q.copy() for q in loop.joints]
    writer.close(loop.cycles_run, loop.joints)
    header = json.loads((here / "rec" / "s.jsonl").read_text().splitlines()[0])
    assert set(header["urdfs"]["gen"]) == {"urdf", "tool_urdf", "package_dirs"}
    # Another machine: the session file alone, the lab's files gone or changed.
    moved = elsewhere / "s.jsonl"
    shutil.copy(here / "rec" / "s.jsonl", moved)
    urdf.write_text(urdf.read_text().replace('lower="-2.8"', 'lower="-0.1"'))
    shutil.rmtree(here / "pkgs")
    (here / "tool.urdf").unlink()
    session = read_session(moved)
    spec = session.scenario.arms[0]
    assert spec.urdf_path is not None and spec.urdf_path.parent != here
    assert spec.package_paths is None  # the recorded folder is gone: meshes only
    result = replay_session(session)
    assert result.cycles == 300 and result.samples_compared > 0
    assert result.max_sample_error_rad <= REPLAY_TOL_RAD
    assert result.final_error_rad is not None and result.final_error_rad <= REPLAY_TOL_RAD
    np.testing.assert_allclose(np.concatenate(result.final_q_rad), np.concatenate(recorded_q),
                               atol=REPLAY_TOL_RAD)
