"""The scripts in ``examples/`` run as a user runs them, and say what they claim."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from tests.support import ROOT

EXAMPLES = ROOT / "examples"
BAIL_OUT_S = 300.0


def _run(*args: str) -> str:
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, capture_output=True, text=True,
                          timeout=BAIL_OUT_S)
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_rcm_circle_keeps_the_rcm_to_a_tenth_of_a_millimetre() -> None:
    out = _run(str(EXAMPLES / "rcm_circle.py"), "1.0")
    m = re.search(r"RCM error max ([0-9.]+) um, tip error max ([0-9.]+) um", out)
    assert m, out
    assert float(m.group(1)) < 100.0 and float(m.group(2)) < 1000.0, out


def test_moving_obstacle_writes_its_plot_and_keeps_the_safety_distance(tmp_path: Path) -> None:
    out = _run(str(EXAMPLES / "moving_obstacle.py"), str(tmp_path))
    m = re.search(r"closest approach ([0-9.]+) mm \(safety ([0-9.]+) mm\), failed solves (\d+)",
                  out)
    assert m, out
    assert float(m.group(1)) > float(m.group(2)) and m.group(3) == "0", out
    png = tmp_path / "moving_obstacle.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
