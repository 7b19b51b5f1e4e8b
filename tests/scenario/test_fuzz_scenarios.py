"""Scenario-file fuzzing: generated and mutated files either run or exit 2 with one line.

Starting from the shipped Case II file, hypothesis deletes keys, replaces values
with hostile ones (NaN, inf, 1e308, wrong types, nested tables), adds unknown
keys, or corrupts the TOML text itself.  Every outcome must be exit 0 with finite
metrics, or exit 2 with a single ``error: <file>: ...`` line -- never a traceback.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest
import tomllib
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.cli import main

ROOT = Path(__file__).resolve().parents[2]
BASE = tomllib.loads((ROOT / "scenarios" / "case2_static_obstacle.toml").read_text())

HOSTILE = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -1e308, 0, -1, 0.0, -0.5, 1e-300,
                     True, False, "", "circle", "1.0", [], [0.0], [1, 2, 3, 4],
                     [[1.0, 2.0, 3.0]], {"x": 1}]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(min_value=-10**6, max_value=10**6),
    st.text(max_size=8),
    st.lists(st.floats(min_value=-2, max_value=2), min_size=0, max_size=5),
)


def _paths(d: dict[str, Any], prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for k, v in d.items():
        out.append(prefix + (k,))
        if isinstance(v, dict):
            out.extend(_paths(v, prefix + (k,)))
    return out


def _copy(d: Any) -> Any:
    return json.loads(json.dumps(d))


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def _dump(d: dict[str, Any], prefix: str = "") -> str:
    """A small TOML writer: scalars first, then sub-tables."""
    lines, tables = [], []
    for k, v in d.items():
        key = json.dumps(k)
        if isinstance(v, dict) and v:
            tables.append((k, v))
        else:
            lines.append(f"{key} = {_toml_value(v)}")
    text = "\n".join(lines) + "\n"
    for k, v in tables:
        name = f"{prefix}.{json.dumps(k)}" if prefix else json.dumps(k)
        text += f"\n[{name}]\n" + _dump(v, name)
    return text


@st.composite
def mutated_scenarios(draw: st.DrawFn) -> str:
    raw = _copy(BASE)
    for _ in range(draw(st.integers(min_value=1, max_value=3))):
        paths = _paths(raw)
        path = draw(st.sampled_from(paths))
        parent = raw
        for key in path[:-1]:
            parent = parent[key]
        action = draw(st.sampled_from(["delete", "replace", "replace", "add"]))
        if action == "delete":
            parent.pop(path[-1], None)
        elif action == "replace":
            parent[path[-1]] = draw(HOSTILE)
        else:
            parent[draw(st.sampled_from(["extra", "radius", "speed", "dt"]))] = draw(HOSTILE)
    text = _dump(raw)
    if draw(st.booleans()) and draw(st.booleans()):
        # Corrupt the text: drop or insert one character.
        i = draw(st.integers(min_value=0, max_value=max(len(text) - 1, 0)))
        if draw(st.booleans()):
            text = text[:i] + text[i + 1:]
        else:
            text = text[:i] + draw(st.sampled_from(list("[]=\"'#{},.\n"))) + text[i:]
    return text


def _check_outcome(code: int, err: str, path: Path, out: Path) -> None:
    assert "Traceback" not in err
    if code == 0:
        metrics = json.loads((out / "metrics.json").read_text())
        for name in metrics["arm_names"]:
            arm = metrics[name]
            for key in ("ee_pos_error_m", "rcm_error_m"):
                assert all(math.isfinite(x) for x in arm[key].values())
        assert metrics["failed_solves"] == 0 or metrics["failure_messages"]
    else:
        assert code == 2, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, err
        assert lines[0].startswith("error: ") and path.name in lines[0], lines[0]


def test_roundtrip_writer_loads_base(tmp_path: Path) -> None:
    """The fuzzer's TOML writer reproduces the base file's content."""
    assert tomllib.loads(_dump(BASE)) == BASE


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=mutated_scenarios())
def test_mutated_files_run_or_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                     text: str) -> None:
    """A mutated scenario file runs (exit 0) or is rejected with exit 2 and one line."""
    path = tmp_path / "fuzz.toml"
    path.write_text(text)
    out = tmp_path / "out"
    capsys.readouterr()
    code = main(["run", str(path), "--out", str(out), "--no-plots", "--quiet",
                 "--set", "scenario.duration_s=0.005"])
    _check_outcome(code, capsys.readouterr().err, path, out)


@settings(max_examples=25, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.binary(max_size=200))
def test_random_bytes_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                             data: bytes) -> None:
    """Arbitrary bytes as a scenario file never crash the loader."""
    path = tmp_path / "bytes.toml"
    path.write_bytes(data)
    capsys.readouterr()
    code = main(["run", str(path), "--out", str(tmp_path / "o"), "--no-plots", "--quiet"])
    _check_outcome(code, capsys.readouterr().err, path, tmp_path / "o")
