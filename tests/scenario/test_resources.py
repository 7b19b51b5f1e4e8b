"""Package data and scenario names: ``app.resources`` and the CLI's scenario arguments.

A built-in scenario is named by its file stem (``case1_tracking``, ``.toml``
optional); an existing path wins over a name; anything else is exit 2 with one
line listing the built-in names.  The wheel install is in ``test_wheel.py``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from app import resources
from app.cli import main
from app.errors import ScenarioError
from tests.support import ROOT, SCENARIOS


def test_data_dirs_hold_the_repository_files() -> None:
    assert (resources.assets_dir() / "surgical_tool.urdf").is_file()
    names = resources.builtin_scenarios()
    assert names == sorted(p.stem for p in SCENARIOS.glob("*.toml"))
    assert {"teleop", "case1_tracking", "bench_worst_case"} <= set(names)
    assert (resources.assets_dir() / "surgical_tool.urdf").read_bytes() == \
        (ROOT / "assets" / "surgical_tool.urdf").read_bytes()


@pytest.mark.parametrize("name", ["case1_tracking", "case1_tracking.toml"])
def test_builtin_name_resolves(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    path = resources.resolve_scenario(name)
    assert path.is_absolute() and path.name == "case1_tracking.toml" and path.is_file()


def test_existing_path_wins_over_a_name(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    (tmp_path / "teleop").write_text("[scenario]\n")
    assert resources.resolve_scenario("teleop") == Path("teleop")


@pytest.mark.parametrize("arg", ["no_such_case", "sub/case1_tracking", "missing.toml"])
def test_unknown_name_lists_the_builtins(arg: str, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ScenarioError) as info:
        resources.resolve_scenario(arg)
    message = str(info.value)
    assert "\n" not in message and arg in message
    assert all(n in message for n in resources.builtin_scenarios())


def test_cli_unknown_scenario_is_exit_2_with_one_line(capsys: pytest.CaptureFixture[str],
                                                      tmp_path: Path) -> None:
    for argv in (["run", "nope", "--out", str(tmp_path / "o")],
                 ["bench", "--scenario", "nope", "--cycles", "1"],
                 ["--scenario", "nope", "--port", "0"]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: nope: ") and "teleop" in err
    assert not (tmp_path / "o").exists()


def test_cli_runs_a_builtin_by_name_from_another_directory(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    code = main(["run", "case1_tracking", "--out", "out", "--no-plots", "--quiet",
                 "--set", "scenario.duration_s=0.01"])
    assert code == 0
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["steps"] == 10 and metrics["failed_solves"] == 0
    assert os.listdir(tmp_path) == ["out"]
