"""The ``[obstacles.<name>]`` tables: ``shape`` and ``motion`` select the permitted keys;
a mesh file is found and checked when it is read."""

from __future__ import annotations

from pathlib import Path

from app.scenario import meshfile, ranges
from app.scenario.rules import (
    Rule,
    angles,
    as_table,
    boolean,
    choose,
    dotted,
    fail,
    number_in,
    numbers,
    point,
    read_table,
    string,
)
from app.scenario.spec import ObstacleSpec, Vec3


def waypoints(value: object, where: str) -> tuple[Vec3, ...]:
    """Rule for a non-empty array of points."""
    if not isinstance(value, (list, tuple)) or not value:
        fail(where, "must be a non-empty array of [x, y, z] points", value)
    return tuple(point(item, f"{where}[{i}]") for i, item in enumerate(value))


radius = number_in(gt=0, le=ranges.RADIUS_M, unit="m")


def edge_lengths(value: object, where: str) -> Vec3:
    """Rule for a box's full edge lengths ``[x, y, z]``, each in (0, SIZE_M]."""
    size = numbers(value, where, (3,))
    if not all(0.0 < s <= ranges.SIZE_M for s in size):
        fail(where, f"must have every edge > 0 and <= {ranges.SIZE_M:g} [m]", value)
    return (size[0], size[1], size[2])


SHAPES: dict[str, tuple[dict[str, Rule], tuple[str, ...]]] = {
    "sphere": ({"radius_m": radius}, ("radius_m",)),
    "capsule": ({"radius_m": radius, "length_m": number_in(gt=0, le=ranges.SIZE_M, unit="m")},
                ("radius_m", "length_m")),
    "box": ({"size_m": edge_lengths}, ("size_m",)),
    "mesh": ({"file": string, "scale": number_in(gt=0, le=ranges.MESH_SCALE)}, ("file",)),
}
SHAPE_KEYS = {key for rules, _ in SHAPES.values() for key in rules}
STATIC: dict[str, Rule] = {
    "shape": string,
    "safety_distance_m": number_in(ge=0, le=ranges.SAFETY_M, unit="m"),
    "position_m": point,
    "centre_m": point,
    "rpy_rad": angles,
    "motion": string,
}
MOVING: dict[str, Rule] = {
    "speed_m_s": number_in(gt=0, le=ranges.LINEAR_SPEED_M_S, unit="m/s"),
    "start_time_s": number_in(ge=0, le=ranges.DURATION_S, unit="s"),
    "loop": boolean,
}
MOTIONS: dict[str, tuple[dict[str, Rule], tuple[str, ...]]] = {
    "static": (STATIC, ()),
    "linear": ({**STATIC, "end_m": point, **MOVING}, ("end_m", "speed_m_s")),
    "waypoints": ({**STATIC, "waypoints_m": waypoints, **MOVING}, ("waypoints_m", "speed_m_s")),
}


def read_obstacle(name: str, value: object, where: str, scenario_dir: Path | None = None
                  ) -> ObstacleSpec:
    """Read one ``[obstacles.<name>]`` table; its ``shape`` and ``motion`` select the
    permitted keys.  A mesh ``file`` is found and checked here (:mod:`app.scenario.meshfile`)."""
    table = as_table(value, where)
    shape = choose(table, where, "shape", SHAPES, default="sphere")
    motion = choose(table, where, "motion", MOTIONS, default="static")
    shape_rules, shape_required = SHAPES[shape]
    for key, item in table.items():
        if key in SHAPE_KEYS and key not in shape_rules:
            fail(dotted(where, key), f"unknown key for shape {shape!r}", item)
    if "position_m" in table and "centre_m" in table:
        fail(dotted(where, "centre_m"), "give position_m or its synonym centre_m, not both",
             table["centre_m"])
    if "position_m" not in table and "centre_m" not in table:
        fail(dotted(where, "position_m"), "required key is missing (centre_m is accepted as "
             "its synonym)")
    rules, required = MOTIONS[motion]
    spec = read_table(table, where, {**rules, **shape_rules}, (*shape_required, *required),
                      f" for motion {motion!r}")
    if "centre_m" in spec:
        spec["position_m"] = spec.pop("centre_m")
    if shape == "mesh":
        spec["mesh_path"] = mesh_path(spec["file"], spec.get("scale", 1.0), where, scenario_dir)
    return ObstacleSpec(name=name, **spec)


def mesh_path(file: str, scale: float, where: str, scenario_dir: Path | None) -> Path:
    """Where a mesh obstacle's ``file`` is, after checking that the mesh is usable."""
    from app.resources import assets_dir

    path = meshfile.resolve_mesh_path(file, scenario_dir)
    if path is None:
        folders = ([str(scenario_dir)] if scenario_dir is not None else []) + [str(assets_dir())]
        fail(dotted(where, "file"), "no such file (relative paths are looked up in "
             + " then ".join(folders) + ")", file)
    try:
        meshfile.read_mesh(path, scale)
    except meshfile.MeshFileError as exc:
        key = exc.key
        fail(dotted(where, key), f"{path}: {exc}", file if key == "file" else scale)
    return path
