"""Sweeps on a real local Dask cluster (2 single-threaded workers): the table, the
summary, a failing seed rerun alone; bad specs are exit 2 with one line."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.support import ROOT

BAIL_OUT_S = 300.0
SPEC = """\
[sweep]
base = "case3_dynamic_obstacle"
runs = 20
seed = 500
set = ["scenario.duration_s=0.1", "tasks.collision_avoidance=false",
       "tasks.collision_damper=false"]

[grid]
"tasks.manipulability" = [true, false]

[random]
"obstacles.ball.centre_m" = [[-0.01, -0.03, -0.095], [-0.01, 0.03, -0.085]]
"obstacles.ball.speed_m_s" = [0.01, 0.05]
"""
TIMING = ("cpu_s", "wall_s")


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "app", *args], cwd=ROOT, text=True,
                          capture_output=True, timeout=BAIL_OUT_S)


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path) as f:
        return list(csv.DictReader(f))


def _same_run(a: dict[str, str], b: dict[str, str]) -> None:
    keys = [k for k in a if k not in TIMING and not k.startswith("solve_time_ms")]
    assert {k: a[k] for k in keys} == {k: b[k] for k in keys}


def test_forty_run_sweep_table_summary_and_a_failing_seed_rerun_alone(tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    res = _cli("sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "2")
    assert res.returncode == 0, res.stderr
    rows = _rows(tmp_path / "out" / "runs.csv")
    assert len(rows) == 40
    assert [int(r["seed"]) for r in rows] == list(range(500, 540))
    for col in ("seed", "ok", "failure", "param.tasks.manipulability",
                "param.obstacles.ball.centre_m", "param.obstacles.ball.speed_m_s",
                "collisions", "min_distance_m", "left.rcm_error_m.max", "cpu_s"):
        assert col in rows[0], col
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["runs"] == 40
    failures = [r for r in rows if r["ok"] == "False"]
    # the random sphere passes through the tool in some scenes, clear of it in others
    assert 0 < len(failures) < 40
    assert summary["success_rate"] == pytest.approx((40 - len(failures)) / 40)
    assert [f["seed"] for f in summary["failures"]] == [int(r["seed"]) for r in failures]
    assert summary["rcm_error_max_m"]["p50"] < 1e-4
    assert "success rate" in res.stdout and "failures" in res.stdout
    seed = failures[0]["seed"]
    again = _cli("sweep", str(spec), "--out", str(tmp_path / "one"), "--seed", seed)
    assert again.returncode == 0, again.stderr
    (row,) = _rows(tmp_path / "one" / "runs.csv")
    _same_run(failures[0], row)


@pytest.mark.parametrize(("text", "needle"), [
    ('[sweep]\nbase = "teleop"\nbogus = 1\n', "sweep.bogus: unknown key"),
    ('[sweep]\nbase = "teleop"\n[grids]\n', "unknown table [grids]"),
    ('[sweep]\nbase = "no_such_scene"\n', "sweep.base"),
    ('[sweep]\nbase = "teleop"\nruns = 0\n', "sweep.runs"),
    ('[sweep]\nbase = "teleop"\n[random]\n"obstacles.ball.radius_m" = [0.02, 0.01]\n',
     "low 0.02 is above high 0.01"),
    ('[sweep]\nbase = "teleop"\n[random]\n"obstacles.ball.radius_m" = [0.01]\n',
     "must be [low, high]"),
    ('[sweep]\nbase = "teleop"\n[random]\n"tasks.no_such_gain" = [0.0, 1.0]\n',
     'random."tasks.no_such_gain"'),
    ('[sweep]\nbase = "teleop"\n[grid]\n"collision.safety_distance_m" = [-1.0]\n',
     'grid."collision.safety_distance_m"'),
    ('[sweep]\nbase = "teleop"\n[grid]\n"tasks.manipulability" = []\n', "non-empty list"),
    ("[sweep\n", "not a TOML file"),
])
def test_bad_spec_is_one_line_exit_2(tmp_path: Path, text: str, needle: str) -> None:
    spec = tmp_path / "bad.toml"
    spec.write_text(text)
    res = _cli("sweep", str(spec), "--out", str(tmp_path / "out"))
    assert res.returncode == 2, (res.stdout, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith(f"error: {spec}") and needle in lines[0], lines[0]
    assert not (tmp_path / "out").exists()


def test_sweep_on_a_running_cluster_by_address(tmp_path: Path) -> None:
    """--address: the sweep connects to a scheduler it did not start (one worker here)."""
    from distributed import LocalCluster

    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.replace("runs = 20", "runs = 2"))
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        res = _cli("sweep", str(spec), "--out", str(tmp_path / "out"), "--address",
                   cluster.scheduler_address, "--quiet")
    assert res.returncode == 0, res.stderr
    rows = _rows(tmp_path / "out" / "runs.csv")
    assert [int(r["seed"]) for r in rows] == [500, 501, 502, 503]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["timing"]["engine"] == f"Dask scheduler {cluster.scheduler_address}"


def test_an_unreachable_address_is_one_line_exit_2(tmp_path: Path) -> None:
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.replace("runs = 20", "runs = 2"))
    res = _cli("sweep", str(spec), "--out", str(tmp_path / "out"), "--address",
               "tcp://127.0.0.1:1")
    assert res.returncode == 2, res.stderr
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("error: --address tcp://127.0.0.1:1: cannot connect")
