"""Tests of the TOML scenario loader (app/scenario/loader.py)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from app.errors import ScenarioError
from app.scenario import (
    CircleTarget,
    CollisionSpec,
    FixedTarget,
    Scenario,
    TaskSpec,
    TeleopTarget,
    apply_overrides,
    load_scenario,
    parse_overrides,
    parse_scenario,
    scenario_to_dict,
)

MINIMAL = """\
[scenario]
name = "minimal"
dt_s = 0.001
duration_s = 1

[arms.left]
base_position_m = [0, -0.4, 0]
trocar_m = [0.0, 0.0, 0.3]

[arms.left.target]
kind = "fixed"
position_m = [0.0, 0.0, 0.2]
"""

FULL = """\
[scenario]
name = "Case I"
description = "two arms, three obstacles"
dt_s = 0.002
duration_s = 10.0

[tasks]
manipulability = false
rcm_rows = 1
damping = 1e-5

[collision]
activation_distance_m = 0.04
safety_distance_m = 0.004

[arms.left]
base_position_m = [0.0, -0.4, 0.0]
base_rpy_rad = [0.0, 0.0, 1.57]
trocar_m = [0.0, -0.05, 0.3]
initial_joints_rad = [0, 0.1, 0, -1.5, 0, 1.6, 0.8]
grasp_rad = 0.3

[arms.left.target]
kind = "circle"
centre_m = [0.0, 0.0, 0.2]
radius_m = 0.03
period_s = 8
normal = [0, 1, 1]
direction = -1
orientation_amplitude_rad = 0.2

[arms.right]
base_position_m = [0.0, 0.4, 0.0]
trocar_m = [0.0, 0.05, 0.3]

[arms.right.target]
kind = "fixed"
position_m = [0.01, 0.0, 0.2]
rpy_rad = [3.14, 0.0, 0.0]

[obstacles.ball]
centre_m = [0.05, 0.0, 0.22]
radius_m = 0.01
motion = "linear"
end_m = [-0.05, 0.0, 0.22]
speed_m_s = 0.02
loop = true

[obstacles.path]
centre_m = [0.0, 0.05, 0.2]
radius_m = 0.008
motion = "waypoints"
waypoints_m = [[0.0, -0.05, 0.2], [0.02, 0.0, 0.25]]
speed_m_s = 0.01
start_time_s = 2

[obstacles.still]
centre_m = [0.0, 0.0, 0.3]
radius_m = 0.005
"""


def _write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _error(path: Path, text: str | None, overrides: list[str] | None = None) -> str:
    """Load (writing ``text`` first unless None) and return the one-line error message."""
    if text is not None:
        path.write_text(text, encoding="utf-8")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path, overrides)
    message = str(info.value)
    assert "\n" not in message and "\r" not in message
    assert message.startswith(f"{path}: ")
    return message


# --------------------------------------------------------------------------- valid files


def test_minimal_file_loads_with_defaults(tmp_path: Path) -> None:
    path = _write(tmp_path, MINIMAL)
    s = load_scenario(path)
    assert isinstance(s, Scenario)
    assert (s.name, s.description, s.dt_s, s.duration_s) == ("minimal", "", 0.001, 1.0)
    assert s.steps == 1000
    assert s.source == path
    assert s.tasks == TaskSpec() and s.collision == CollisionSpec() and s.obstacles == ()
    (arm,) = s.arms
    assert arm.name == "left"
    assert arm.base_position_m == (0.0, -0.4, 0.0)
    assert all(type(x) is float for x in arm.base_position_m)
    assert arm.base_rpy_rad == (0.0, 0.0, 0.0)
    assert arm.initial_joints_rad is None and arm.grasp_rad == 0.0
    assert arm.target == FixedTarget(position_m=(0.0, 0.0, 0.2))
    assert arm.target.rpy_rad is None


def test_full_file(tmp_path: Path) -> None:
    s = load_scenario(_write(tmp_path, FULL))
    assert s.tasks == TaskSpec(manipulability=False, rcm_rows=1, damping=1e-5)
    assert s.collision == CollisionSpec(activation_distance_m=0.04, safety_distance_m=0.004)
    left, right = s.arms
    assert left.initial_joints_rad == (0.0, 0.1, 0.0, -1.5, 0.0, 1.6, 0.8, 0.0, 0.0, 0.0)
    assert left.grasp_rad == 0.3
    assert left.target == CircleTarget(
        centre_m=(0.0, 0.0, 0.2), radius_m=0.03, period_s=8.0, normal=(0.0, 1.0, 1.0),
        direction=-1, orientation_amplitude_rad=0.2,
    )
    assert right.target == FixedTarget(position_m=(0.01, 0.0, 0.2), rpy_rad=(3.14, 0.0, 0.0))
    ball, path, still = s.obstacles
    assert (ball.motion, ball.end_m, ball.speed_m_s, ball.loop) == (
        "linear", (-0.05, 0.0, 0.22), 0.02, True)
    assert path.waypoints_m == ((0.0, -0.05, 0.2), (0.02, 0.0, 0.25))
    assert path.start_time_s == 2.0 and type(path.start_time_s) is float
    assert (still.motion, still.end_m, still.waypoints_m, still.speed_m_s) == (
        "static", None, (), 0.0)


def test_teleop_and_ten_joints(tmp_path: Path) -> None:
    q = "[0, 0, 0, -1.5, 0, 1.6, 0.8, 0.1, -0.1, 0.2]"
    path = _write(tmp_path, MINIMAL)
    s = load_scenario(path, ['arms.left.target.kind="teleop"', f"arms.left.initial_joints_rad={q}"])
    assert s.arms[0].target == TeleopTarget(position_m=(0.0, 0.0, 0.2))
    assert s.arms[0].initial_joints_rad == (0.0, 0.0, 0.0, -1.5, 0.0, 1.6, 0.8, 0.1, -0.1, 0.2)


# --------------------------------------------------------------------------- the five bad files


def test_syntax_error(tmp_path: Path) -> None:
    path = tmp_path / "broken.toml"
    message = _error(path, MINIMAL.replace("dt_s = 0.001", "dt_s = = 0.001"))
    assert "TOML syntax error" in message and "line 3" in message and "column" in message


def test_unknown_table(tmp_path: Path) -> None:
    message = _error(tmp_path / "x.toml", MINIMAL + "\n[taskz]\nrcm_rows = 1\n")
    assert "taskz: unknown table (did you mean 'tasks'?), got {'rcm_rows': 1}" in message


def test_negative_radius(tmp_path: Path) -> None:
    path = tmp_path / "x.toml"
    message = _error(path, FULL.replace("radius_m = 0.03", "radius_m = -0.01"))
    assert message == f"{path}: arms.left.target.radius_m: must be > 0 and <= 0.5 [m], got -0.01"


def test_string_where_number_belongs(tmp_path: Path) -> None:
    message = _error(tmp_path / "x.toml", MINIMAL.replace("dt_s = 0.001", 'dt_s = "0.001"'))
    assert "scenario.dt_s: must be a number, got '0.001'" in message


def test_missing_file(tmp_path: Path) -> None:
    message = _error(tmp_path / "nowhere.toml", None)
    assert "cannot read file" in message


def test_unreadable_and_non_utf8(tmp_path: Path) -> None:
    (tmp_path / "dir.toml").mkdir()
    assert "cannot read file" in _error(tmp_path / "dir.toml", None)
    (tmp_path / "bin.toml").write_bytes(b"[scenario]\nname = '\xff'\n")
    assert "not UTF-8" in _error(tmp_path / "bin.toml", None)


# --------------------------------------------------------------------------- every rule

# (override applied to FULL, dotted field, repr of the offending value)
BAD_VALUES = [
    ("scenario.dt_s=0", "scenario.dt_s", "must be >= 0.0001 and <= 0.02 [s], got 0"),
    ("scenario.dt_s=0.2", "scenario.dt_s", "0.2"),
    ("scenario.dt_s=true", "scenario.dt_s", "True"),
    ("scenario.dt_s=nan", "scenario.dt_s", "must be finite, got nan"),
    ("scenario.duration_s=-1", "scenario.duration_s", "-1"),
    ("scenario.duration_s=4000", "scenario.duration_s", "4000"),
    ("scenario.duration_s=inf", "scenario.duration_s", "inf"),
    ("scenario.duration_s=0.001", "scenario.duration_s", "must be >= dt_s (0.002), got 0.001"),
    ("scenario.name=1", "scenario.name", "must be a string, got 1"),
    ("scenario.description=[1]", "scenario.description", "[1]"),
    ("scenario.seed=1", "scenario.seed", "unknown key, got 1"),
    ("tasks=3", "tasks", "must be a table, got 3"),
    ("tasks.manipulability=1", "tasks.manipulability", "must be a boolean (true or false), got 1"),
    ("tasks.collision_damper=yes", "tasks.collision_damper", "'yes'"),
    ("tasks.manipulabilty=false", "tasks.manipulabilty", "unknown key"),
    ("tasks.rcm_rows=3", "tasks.rcm_rows", "must be one of 1, 2, got 3"),
    ("tasks.rcm_rows=2.0", "tasks.rcm_rows", "2.0"),
    ("tasks.rcm_rows=true", "tasks.rcm_rows", "True"),
    ("tasks.rcm_gain_per_s=-1", "tasks.rcm_gain_per_s", "must be > 0 and <= 10000.0 [1/s], got -1"),
    ("tasks.tracking_gain_per_s=false", "tasks.tracking_gain_per_s", "False"),
    ("tasks.collision_weight=-0.5", "tasks.collision_weight", "-0.5"),
    ("tasks.manipulability_weight=-1e-3", "tasks.manipulability_weight", "-0.001"),
    ("tasks.tracking_max_linear_m_s=0", "tasks.tracking_max_linear_m_s",
     "must be > 0 and <= 1.0 [m/s], got 0"),
    ("tasks.damping=0", "tasks.damping", "must be >= 1e-09 and <= 1.0, got 0"),
    ("tasks.joint_limit_gain=0", "tasks.joint_limit_gain", "must be > 0 and <= 1, got 0"),
    ("tasks.joint_limit_gain=1.5", "tasks.joint_limit_gain", "1.5"),
    ("collision.activation_distance_m=-0.01", "collision.activation_distance_m", "-0.01"),
    ("collision.damper_xi_m_s=0", "collision.damper_xi_m_s", "must be > 0 and <= 1.0 [m/s], got 0"),
    ("collision.tool_tool=0", "collision.tool_tool", "got 0"),
    ("collision.safety_distance_m=0.04", "collision.safety_distance_m",
     "must be at least 1 mm below activation_distance_m (0.04 m), got 0.04"),
    ("collision.safety_distance_m=0.025", "collision.safety_distance_m",
     "must be at least 1 mm below damper_influence_distance_m (0.02 m), got 0.025"),
    ("arms={}", "arms", "must define 1 to 4 arms, got []"),
    ("arms.1st={}", "arms.1st", "arm name must be a letter followed by at most 31 letters, "
     "digits, '_' or '-' (it is the arm's scene path /<name>/), got '1st'"),
    ("arms.robot=1", "arms.robot", "must be a table, got 1"),
    ("arms.left.robot='kuka'", "arms.left.robot",
     "must be one of 'panda', 'ur5', 'xarm7', got 'kuka'"),
    ("arms.left.robot=5", "arms.left.robot", "must be one of 'panda', 'ur5', 'xarm7', got 5"),
    ("arms.left=1", "arms.left", "must be a table, got 1"),
    ("arms.left.colour='red'", "arms.left.colour", "unknown key, got 'red'"),
    ("arms.left.base_position_m=[0,0]", "arms.left.base_position_m",
     "must have 3 numbers, not 2, got [0, 0]"),
    ("arms.left.base_position_m=0.1", "arms.left.base_position_m",
     "must be an array of numbers, got 0.1"),
    ("arms.left.base_position_m=[0,'a',0]", "arms.left.base_position_m[1]", "'a'"),
    ("arms.left.trocar_m=[0,0,inf]", "arms.left.trocar_m[2]", "must be finite, got inf"),
    ("arms.left.base_rpy_rad=[true,0,0]", "arms.left.base_rpy_rad[0]", "True"),
    ("arms.left.initial_joints_rad=[0,0,0]", "arms.left.initial_joints_rad",
     "must have 7 or 10 numbers, not 3, got [0, 0, 0]"),
    ("arms.left.initial_joints_rad=[0,0,0,0,0,0,'x']", "arms.left.initial_joints_rad[6]", "'x'"),
    ("arms.left.grasp_rad=0.7", "arms.left.grasp_rad",
     "must be >= 0.0 and <= 0.6 [rad], got 0.7"),
    ("arms.left.grasp_rad=-0.1", "arms.left.grasp_rad", "-0.1"),
    ("arms.left.target='fixed'", "arms.left.target", "must be a table, got 'fixed'"),
    ("arms.left.target.kind='line'", "arms.left.target.kind",
     "must be one of 'camera', 'fixed', 'teleop', 'circle', got 'line'"),
    ("arms.left.target.kind=1", "arms.left.target.kind", "got 1"),
    ("arms.left.target.radius_m=0", "arms.left.target.radius_m",
     "must be > 0 and <= 0.5 [m], got 0"),
    ("arms.left.target.period_s=-8", "arms.left.target.period_s", "-8"),
    ("arms.left.target.normal=[0,0,0]", "arms.left.target.normal",
     "must have a nonzero norm, got [0, 0, 0]"),
    ("arms.left.target.phase_rad='pi'", "arms.left.target.phase_rad", "'pi'"),
    ("arms.left.target.direction=2", "arms.left.target.direction", "must be one of 1, -1, got 2"),
    ("arms.left.target.direction=1.0", "arms.left.target.direction", "1.0"),
    ("arms.left.target.direction=true", "arms.left.target.direction", "True"),
    ("arms.left.target.orientation_amplitude_rad=1.6",
     "arms.left.target.orientation_amplitude_rad", "1.6"),
    ("arms.left.target.orientation_amplitude_rad=-0.1",
     "arms.left.target.orientation_amplitude_rad", "-0.1"),
    ("arms.left.target.orientation_axis=[0,0,0]", "arms.left.target.orientation_axis",
     "[0, 0, 0]"),
    ("arms.left.target.rpy_rad=[0,0]", "arms.left.target.rpy_rad", "[0, 0]"),
    ("arms.left.target.position_m=[0,0,0]", "arms.left.target.position_m",
     "unknown key for kind 'circle', got [0, 0, 0]"),
    ("arms.right.target.radius_m=0.02", "arms.right.target.radius_m",
     "unknown key for kind 'fixed', got 0.02"),
    ("arms.right.target.position_m=[0,0,nan]", "arms.right.target.position_m[2]", "nan"),
    ("obstacles=[]", "obstacles", "must be a table, got []"),
    ("obstacles.ball=3", "obstacles.ball", "must be a table, got 3"),
    ("obstacles.9ball={centre_m=[0,0,0], radius_m=0.01}", "obstacles.9ball", "'9ball'"),
    ("obstacles.ball.radius_m=0", "obstacles.ball.radius_m", "must be > 0 and <= 0.5 [m], got 0"),
    ("obstacles.ball.centre_m=[0,0]", "obstacles.ball.centre_m", "[0, 0]"),
    ("obstacles.ball.motion='teleport'", "obstacles.ball.motion",
     "must be one of 'static', 'linear', 'waypoints', got 'teleport'"),
    ("obstacles.ball.speed_m_s=0", "obstacles.ball.speed_m_s",
     "must be > 0 and <= 1.0 [m/s], got 0"),
    ("obstacles.ball.start_time_s=-1", "obstacles.ball.start_time_s",
     "must be >= 0 and <= 3600.0 [s], got -1"),
    ("obstacles.ball.loop=1", "obstacles.ball.loop", "got 1"),
    ("obstacles.ball.waypoints_m=[[0,0,0]]", "obstacles.ball.waypoints_m",
     "unknown key for motion 'linear'"),
    ("obstacles.path.waypoints_m=[]", "obstacles.path.waypoints_m",
     "must be a non-empty array of [x, y, z] points, got []"),
    ("obstacles.path.waypoints_m=[[0,0,0],[0,0]]", "obstacles.path.waypoints_m[1]", "[0, 0]"),
    ("obstacles.path.end_m=[0,0,0]", "obstacles.path.end_m",
     "unknown key for motion 'waypoints'"),
    ("obstacles.still.end_m=[0,0,0]", "obstacles.still.end_m",
     "unknown key for motion 'static', got [0, 0, 0]"),
    ("obstacles.still.speed_m_s=0.1", "obstacles.still.speed_m_s",
     "unknown key for motion 'static'"),
    ("extra.key=1", "extra", "unknown table, got {'key': 1}"),
    # Physical ranges: values that are numbers but not physics.
    ("scenario.dt_s=0.1", "scenario.dt_s", "must be >= 0.0001 and <= 0.02 [s], got 0.1"),
    ("scenario.dt_s=5e-5", "scenario.dt_s", "got 5e-05"),
    ("tasks.manipulability_weight=1e100", "tasks.manipulability_weight", "<= 1.0, got 1e+100"),
    ("tasks.rcm_gain_per_s=1e300", "tasks.rcm_gain_per_s", "got 1e+300"),
    ("tasks.collision_weight=1e9", "tasks.collision_weight", "<= 100.0, got 1000000000.0"),
    ("tasks.damping=1e-300", "tasks.damping", "got 1e-300"),
    ("tasks.tracking='pose'", "tasks.tracking", "must be one of 'position_first', '6d'"),
    ("collision.activation_distance_m=1000", "collision.activation_distance_m",
     "must be > 0 and <= 0.2 [m], got 1000"),
    ("collision.activation_distance_m=1e100", "collision.activation_distance_m", "1e+100"),
    ("collision.damper_influence_distance_m=0.0045", "collision.safety_distance_m",
     "at least 1 mm below damper_influence_distance_m"),
    ("collision={activation_distance_m=0.04, safety_distance_m=0.004, "
     "damper_influence_distance_m=0.0055, damper_xi_m_s=0.9}", "collision.damper_xi_m_s",
     "must be <= (damper_influence_distance_m - safety_distance_m) / dt_s"),
    ("obstacles.ball.radius_m=1e100", "obstacles.ball.radius_m", "got 1e+100"),
    ("obstacles.ball.centre_m=[1e300,0,0]", "obstacles.ball.centre_m",
     "must have every component within [-3, 3] [m]"),
    ("obstacles.ball.speed_m_s=50", "obstacles.ball.speed_m_s", "got 50"),
    ("arms.left.trocar_m=[1e300,0,0]", "arms.left.trocar_m", "within [-3, 3] [m]"),
    ("arms.left.base_position_m=[0,4,0]", "arms.left.base_position_m", "got [0, 4, 0]"),
    ("arms.left.base_rpy_rad=[0,0,100]", "arms.left.base_rpy_rad", "[rad]"),
    ("arms.left.initial_joints_rad=[0,0,0,0,0,0,1e9]", "arms.left.initial_joints_rad[6]",
     "got 1000000000.0"),
    ("arms.left.target.period_s=0.001", "arms.left.target.period_s",
     "tip speed <= 1 m/s"),
    ("arms.left.target.normal=[1e300,0,0]", "arms.left.target.normal", "1e+300"),
    ("arms.left.target.phase_rad=1e300", "arms.left.target.phase_rad", "1e+300"),
]


@pytest.mark.parametrize(("override", "field", "expected"), BAD_VALUES)
def test_bad_value(tmp_path: Path, override: str, field: str, expected: str) -> None:
    path = _write(tmp_path, FULL)
    message = _error(path, None, [override])
    assert message.startswith(f"{path}: {field}: ")
    assert expected in message


MISSING = [
    (MINIMAL, 'name = "minimal"\n', "scenario.name"),
    (MINIMAL, "dt_s = 0.001\n", "scenario.dt_s"),
    (MINIMAL, "duration_s = 1\n", "scenario.duration_s"),
    (MINIMAL, "base_position_m = [0, -0.4, 0]\n", "arms.left.base_position_m"),
    (MINIMAL, "trocar_m = [0.0, 0.0, 0.3]\n", "arms.left.trocar_m"),
    (MINIMAL, MINIMAL[MINIMAL.index("[arms.left.target]"):], "arms.left.target"),
    (MINIMAL, 'kind = "fixed"\n', "arms.left.target.kind"),
    (MINIMAL, "position_m = [0.0, 0.0, 0.2]\n", "arms.left.target.position_m"),
    (MINIMAL, MINIMAL[MINIMAL.index("[arms.left]"):], "arms"),
    (MINIMAL, MINIMAL[: MINIMAL.index("[arms.left]")], "scenario"),
    (FULL, "centre_m = [0.0, 0.0, 0.2]\n", "arms.left.target.centre_m"),
    (FULL, "radius_m = 0.03\n", "arms.left.target.radius_m"),
    (FULL, "period_s = 8\n", "arms.left.target.period_s"),
    (FULL, "end_m = [-0.05, 0.0, 0.22]\n", "obstacles.ball.end_m"),
    (FULL, "speed_m_s = 0.02\n", "obstacles.ball.speed_m_s"),
    (FULL, "waypoints_m = [[0.0, -0.05, 0.2], [0.02, 0.0, 0.25]]\n", "obstacles.path.waypoints_m"),
    (FULL, "speed_m_s = 0.01\n", "obstacles.path.speed_m_s"),
    (FULL, "centre_m = [0.0, 0.0, 0.3]\n", "obstacles.still.position_m"),
    (FULL, "radius_m = 0.005\n", "obstacles.still.radius_m"),
]


@pytest.mark.parametrize(("text", "removed", "field"), MISSING)
def test_missing_required(tmp_path: Path, text: str, removed: str, field: str) -> None:
    assert text.count(removed) == 1
    path = tmp_path / "x.toml"
    message = _error(path, text.replace(removed, ""))
    assert message.startswith(f"{path}: {field}: required")


def test_multi_line_key_still_gives_one_line(tmp_path: Path) -> None:
    message = _error(tmp_path / "x.toml", MINIMAL.replace("[arms.left]", '[arms."a\\nb"]', 1))
    assert "arm name must be a letter" in message


# --------------------------------------------------------------------------- overrides


def test_overrides_apply(tmp_path: Path) -> None:
    path = _write(tmp_path, FULL)
    s = load_scenario(path, [
        "tasks.manipulability=true",
        "arms.left.target.radius_m=0.02",
        "arms.left.target.normal=[0,0,1]",
        "scenario.name=Case II (bare string)",
        "scenario.description = a=b",
        "collision.tool_tool=false",
    ])
    assert s.tasks.manipulability is True
    assert isinstance(s.arms[0].target, CircleTarget)
    assert s.arms[0].target.radius_m == 0.02 and s.arms[0].target.normal == (0.0, 0.0, 1.0)
    assert s.name == "Case II (bare string)" and s.description == "a=b"
    assert s.collision.tool_tool is False


def test_override_manipulability_false_and_new_tables(tmp_path: Path) -> None:
    path = _write(tmp_path, MINIMAL)
    s = load_scenario(path, [
        "tasks.manipulability=false",
        "obstacles.extra.centre_m=[0, 0, 0.25]",
        "obstacles.extra.radius_m=0.01",
        "tasks.rcm_rows=2", "tasks.rcm_rows=1",  # the last one wins
    ])
    assert s.tasks == TaskSpec(manipulability=False, rcm_rows=1)
    assert s.obstacles[0].name == "extra" and s.obstacles[0].centre_m == (0.0, 0.0, 0.25)


def test_override_creating_unknown_key_fails(tmp_path: Path) -> None:
    path = _write(tmp_path, MINIMAL)
    message = _error(path, None, ["arms.left.target.radius_m=0.02"])
    assert "arms.left.target.radius_m: unknown key for kind 'fixed'" in message
    assert "got 0.02" in message
    message = _error(path, None, ["tasks.new.thing=1"])
    assert message == f"{path}: tasks.new: unknown table, got {{'thing': 1}}"


def test_parse_overrides_values() -> None:
    parsed = parse_overrides([
        "a.b=[0,0,1]", "c=false", "d = 0.02", 'e="circle"', "f=circle", "g=", "h=1 # note",
        "i={x=1}", "j=1\nk=2",
    ])
    assert parsed == [
        (["a", "b"], [0, 0, 1]), (["c"], False), (["d"], 0.02), (["e"], "circle"),
        (["f"], "circle"), (["g"], ""), (["h"], 1), (["i"], {"x": 1}), (["j"], "1\nk=2"),
    ]
    assert parse_overrides(None) == [] and parse_overrides([]) == []


@pytest.mark.parametrize("item", ["noequals", "=1", " =1", "a..b=1", ".a=1", "a.=1"])
def test_malformed_override(tmp_path: Path, item: str) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_overrides([item])
    assert str(info.value) == f"--set: expected dotted.key=value, got {item!r}"
    with pytest.raises(ScenarioError, match="--set"):
        load_scenario(_write(tmp_path, MINIMAL), [item])


def test_apply_overrides_copies_and_checks_tables() -> None:
    raw = {"tasks": {"damping": 1e-6}, "scenario": {"name": "x"}}
    out = apply_overrides(raw, parse_overrides(["tasks.damping=1e-3", "a.b.c=1"]))
    assert out == {"tasks": {"damping": 1e-3}, "scenario": {"name": "x"}, "a": {"b": {"c": 1}}}
    assert raw == {"tasks": {"damping": 1e-6}, "scenario": {"name": "x"}}
    with pytest.raises(ScenarioError) as info:
        apply_overrides(raw, parse_overrides(["scenario.name.first=1"]))
    assert str(info.value) == "--set scenario.name.first: scenario.name is not a table, got 'x'"


# --------------------------------------------------------------------------- round trip


def _toml_value(value: object) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, list):
        return "[" + ", ".join(map(_toml_value, value)) + "]"
    assert isinstance(value, (int, float)) and math.isfinite(value)
    return repr(value)


def _toml(table: dict[str, object], prefix: str = "") -> str:
    """Just enough of a TOML writer for scenario_to_dict output."""
    lines = [f"[{prefix}]"] if prefix else []
    lines += [f"{k} = {_toml_value(v)}" for k, v in table.items() if not isinstance(v, dict)]
    text = "\n".join(lines) + "\n\n"
    for key, value in table.items():
        if isinstance(value, dict):
            text += _toml(value, f"{prefix}.{key}" if prefix else key)
    return text


@pytest.mark.parametrize("text", [MINIMAL, FULL])
def test_round_trip(tmp_path: Path, text: str) -> None:
    s = load_scenario(_write(tmp_path, text))
    document = scenario_to_dict(s)
    assert parse_scenario(document, s.source) == s
    again = load_scenario(_write(tmp_path, _toml(document), "resolved.toml"))
    assert again == Scenario(**{**s.__dict__, "source": tmp_path / "resolved.toml"})


def test_to_dict_layout(tmp_path: Path) -> None:
    document = scenario_to_dict(load_scenario(_write(tmp_path, FULL)))
    assert set(document) == {"scenario", "tasks", "collision", "arms", "obstacles"}
    assert document["scenario"]["dt_s"] == 0.002
    assert document["arms"]["left"]["target"]["normal"] == [0.0, 1.0, 1.0]
    assert "rpy_rad" not in document["arms"]["left"]["target"]  # None omitted
    assert document["obstacles"]["still"] == {  # centre_m is written as position_m
        "shape": "sphere", "position_m": [0.0, 0.0, 0.3], "rpy_rad": [0.0, 0.0, 0.0],
        "radius_m": 0.005, "motion": "static"}
    assert "end_m" not in document["obstacles"]["path"]
    assert "obstacles" not in scenario_to_dict(load_scenario(_write(tmp_path, MINIMAL)))


def test_parse_scenario_without_source() -> None:
    with pytest.raises(ScenarioError) as info:
        parse_scenario({"scenario": 1, "arms": {}})
    assert str(info.value) == "<scenario>: scenario: must be a table, got 1"


# --------------------------------------------------------------------------- arm models and counts


def _arm_table(x_m: float, robot: str | None = None) -> dict[str, object]:
    """An ``[arms.<name>]`` table with its base and trocar at ``x_m``."""
    table: dict[str, object] = {"base_position_m": [x_m, -0.4, 0.0],
                                "trocar_m": [x_m, 0.0, 0.3],
                                "target": {"kind": "fixed", "position_m": [x_m, 0.0, 0.2]}}
    if robot is not None:
        table["robot"] = robot
    return table


def _with_arms(tmp_path: Path, arms: dict[str, dict[str, object]]) -> Path:
    """A minimal scenario file with these arms."""
    raw = {"scenario": {"name": "arms", "dt_s": 0.001, "duration_s": 1.0}, "arms": arms}
    return _write(tmp_path, _toml(raw))


def test_robot_key_defaults_to_panda_and_accepts_ur5(tmp_path: Path) -> None:
    path = _with_arms(tmp_path, {"p": _arm_table(0.0), "u": _arm_table(0.2, "ur5"),
                                 "q": _arm_table(-0.2, "panda")})
    p, u, q = load_scenario(path).arms
    assert (p.robot, u.robot, q.robot) == ("panda", "ur5", "panda")
    # The robot survives the round trip through the file layout.
    again = parse_scenario(scenario_to_dict(load_scenario(path)), path)
    assert [a.robot for a in again.arms] == ["panda", "ur5", "panda"]


def test_unknown_robot_lists_the_known_ones(tmp_path: Path) -> None:
    path = _with_arms(tmp_path, {"left": _arm_table(0.0, "kuka")})
    message = _error(path, None)
    assert message == (f"{path}: arms.left.robot: must be one of 'panda', 'ur5', 'xarm7', "
                       f"got 'kuka'")


@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_one_to_four_arms(tmp_path: Path, n: int) -> None:
    names = ["left", "right", "front", "back"][:n]
    path = _with_arms(tmp_path, {name: _arm_table(0.1 * i) for i, name in enumerate(names)})
    s = load_scenario(path)
    assert [a.name for a in s.arms] == names
    assert [a.base_position_m[0] for a in s.arms] == pytest.approx([0.1 * i for i in range(n)])


@pytest.mark.parametrize("n", [0, 5])
def test_zero_or_five_arms_fail(tmp_path: Path, n: int) -> None:
    names = [f"a{i}" for i in range(n)]
    path = _with_arms(tmp_path, {name: _arm_table(0.1 * i) for i, name in enumerate(names)})
    message = _error(path, None)
    assert message == f"{path}: arms: must define 1 to 4 arms, got {names!r}"


@pytest.mark.parametrize("name, problem", [
    ("1st", "arm name must be a letter followed by at most 31 letters, digits, '_' or '-'"),
    ("a/b", "arm name must be a letter"),
    ("a.b", "arm name must be a letter"),
    ("with space", "arm name must be a letter"),
    ("", "arm name must be a letter"),
    ("x" * 33, "arm name must be a letter followed by at most 31 letters"),
    ("obstacles", "arm name must not be one of the scene's own nodes or metrics keys "
     "(WorldAxes, body, camera, collision, dt, endoscope, floor, obstacle_spheres, obstacles, "
     "scenario, source, steps, tasks)"),
    ("WorldAxes", "arm name must not be one of the scene's own nodes"),
    ("collision", "arm name must not be one of the scene's own nodes"),
    ("floor", "arm name must not be one of the scene's own nodes"),
    ("camera", "arm name must not be one of the scene's own nodes or metrics keys"),
])
def test_arm_names_are_scene_path_components(tmp_path: Path, name: str, problem: str) -> None:
    text = MINIMAL.replace("[arms.left]", f"[arms.{json.dumps(name)}]").replace(
        "[arms.left.target]", f"[arms.{json.dumps(name)}.target]")
    message = _error(tmp_path / "x.toml", text)
    assert f"arms.{name}: {problem}" in message and message.endswith(f"got {name!r}")


def test_valid_arm_names(tmp_path: Path) -> None:
    name = "Front_2-b" + "x" * 23  # 32 characters
    text = MINIMAL.replace("[arms.left]", f"[arms.{name}]").replace(
        "[arms.left.target]", f"[arms.{name}.target]")
    assert load_scenario(_write(tmp_path, text)).arms[0].name == name


@pytest.mark.parametrize("robot, good, bad", [
    ("panda", (7, 10), (6, 8, 9, 11)),
    ("ur5", (6, 9), (5, 7, 8, 10)),
])
def test_initial_joints_length_per_robot(tmp_path: Path, robot: str, good: tuple[int, ...],
                                         bad: tuple[int, ...]) -> None:
    path = _with_arms(tmp_path, {"left": _arm_table(0.0, robot)})
    n_all = good[1]
    for n in good:
        q = [0.01 * (k + 1) for k in range(n)]
        s = load_scenario(path, [f"arms.left.initial_joints_rad={q}"])
        # Arm joints only: the tool joints (pitch, yaw, grasp) are padded with 0.
        assert s.arms[0].initial_joints_rad == pytest.approx(q + [0.0] * (n_all - n))
    for n in bad:
        message = _error(path, None, [f"arms.left.initial_joints_rad={[0.0] * n}"])
        assert (f"arms.left.initial_joints_rad: must have {good[0]} or {good[1]} numbers, "
                f"not {n}") in message


def test_grasp_range_comes_from_the_model(tmp_path: Path) -> None:
    import pinocchio as pin

    from app.model.robot import build_arm_model

    arm = build_arm_model("x", pin.SE3.Identity(), "ur5")
    hi = float(arm.q_upper[arm.grasp_index])
    path = _with_arms(tmp_path, {"left": _arm_table(0.0, "ur5")})
    assert load_scenario(path, [f"arms.left.grasp_rad={hi}"]).arms[0].grasp_rad == hi
    message = _error(path, None, [f"arms.left.grasp_rad={hi + 0.01}"])
    assert f"arms.left.grasp_rad: must be >= 0.0 and <= {hi!r} [rad]" in message
