"""Sweeps that lose a run: a worker process killed mid-sweep (real SIGKILL to a real
Dask worker of the sweep's local cluster) and a run that raises.  The lost run is in
the summary with its seed; every other run has its normal row."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from app.sim import sweep_run
from tests.support import ROOT

BAIL_OUT_S = 300.0
SPEC = """\
[sweep]
base = "case1_tracking"
runs = 8
seed = 40
set = ["scenario.duration_s={duration_s}"]
"""


def _descendants(pid: int) -> list[int]:
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = []
        for task in Path(f"/proc/{p}/task").glob("*"):  # children of every thread
            with contextlib.suppress(OSError):
                kids += [int(k) for k in (task / "children").read_text().split()]
        out += kids
        todo += kids
    return out


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _cpu_ticks(pid: int) -> int:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return 0
    return int(fields[11]) + int(fields[12])


def _start(tmp_path: Path, duration_s: float = 4.0) -> subprocess.Popen[str]:
    """A sweep of 8 runs of ``duration_s`` simulated seconds each on 2 workers."""
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.format(duration_s=duration_s))
    return subprocess.Popen([sys.executable, "-m", "app", "sweep", str(spec), "--out",
                             str(tmp_path / "out"), "--workers", "2", "--quiet"], cwd=ROOT,
                            text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _workers(proc: subprocess.Popen[str]) -> list[int]:
    """The sweep's Dask worker processes (spawned by its nannies)."""
    return [p for p in _descendants(proc.pid) if "spawn_main" in _cmdline(p)]


def _finish(proc: subprocess.Popen[str]) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=BAIL_OUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


@pytest.mark.slow
def test_a_worker_killed_inside_a_run_costs_only_that_run(tmp_path: Path) -> None:
    """Wait until a worker has been busy for 6 s (the warm-up takes 2-3 s, 4-5 s on a
    loaded machine, where a kill inside it lost no run; a run of 12 s simulated takes
    about 3 s), kill it: its run is lost and listed with its seed, every other run is
    whole.  Busy: a fifth of a core or more (a loaded machine gives a worker less than
    the half it takes alone; an idle worker takes none)."""
    proc = _start(tmp_path, duration_s=12.0)
    try:
        busy_since: dict[int, float] = {}
        victim = None
        deadline = time.monotonic() + BAIL_OUT_S
        while victim is None and time.monotonic() < deadline and proc.poll() is None:
            workers = _workers(proc)
            before = {p: _cpu_ticks(p) for p in workers}
            time.sleep(0.25)
            now = time.monotonic()
            for p in workers:
                if _cpu_ticks(p) - before[p] >= 5:  # >= 0.05 s of CPU in 0.25 s
                    busy_since.setdefault(p, now)
                    if now - busy_since[p] >= 6.0:
                        victim = p
        assert victim is not None, "no worker was busy for 6 s"
        os.kill(victim, signal.SIGKILL)
    finally:
        out, err = _finish(proc)
    assert proc.returncode == 0, err
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["runs"] == 8
    lost = summary["lost_or_raised"]
    assert 1 <= len(lost) <= 2, summary  # the run that worker was running (and one queued)
    assert {f["seed"] for f in summary["failures"]} == set(lost)
    assert all("its worker died" in f["failure"] for f in summary["failures"]), summary
    with open(tmp_path / "out" / "runs.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    for r in rows:
        if int(r["seed"]) not in lost:
            assert r["ok"] == "True", r
            assert float(r["left.rcm_error_m.max"]) < 1e-4
    assert "its worker died" in out


@pytest.mark.slow
def test_a_worker_killed_while_the_cluster_starts_is_one_line_or_a_whole_sweep(
        tmp_path: Path) -> None:
    proc = _start(tmp_path)
    try:
        deadline = time.monotonic() + BAIL_OUT_S
        while not _workers(proc) and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.02)
        for p in _workers(proc)[:1]:
            os.kill(p, signal.SIGKILL)
    finally:
        out, err = _finish(proc)
    if proc.returncode == 0:  # the nanny restarted it in time: every run is there
        assert json.loads((tmp_path / "out" / "summary.json").read_text())["runs"] == 8
    else:
        assert proc.returncode == 1, err
        lines = [ln for ln in err.splitlines() if ln.startswith("error:")]
        assert lines and "did not start" in lines[0], err
        assert "Traceback" not in err, err


def test_a_run_that_raises_is_a_failed_row_with_the_reason(
        monkeypatch: pytest.MonkeyPatch) -> None:
    from app.sim import runner

    def boom(*_args: object, **_kw: object) -> None:
        raise ZeroDivisionError("a bug in a run")

    monkeypatch.setattr(runner, "run_scenario", boom)
    from app.resources import builtin_scenario

    row = sweep_run.run_one(str(builtin_scenario("case1_tracking")), ["scenario.duration_s=0.01"])
    assert row["ok"] is False
    assert row["failure"] == "raised ZeroDivisionError: a bug in a run"
