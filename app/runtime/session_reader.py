"""Reading a session file back (the format is :mod:`app.runtime.session`): every line
checked, the recorded scenarios rebuilt with their mesh files and URDFs, and an ``in``
line turned back into the inputs the control loop took."""

from __future__ import annotations

import base64
import json
import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import ScenarioError
from app.runtime.session import FORMAT, VERSION, SessionError
from app.scenario import Scenario, parse_scenario


def _put_urdfs(doc: dict[str, Any], urdfs: object, folder: Path, where: str) -> None:
    """Write the recorded URDFs (:func:`app.runtime.session.urdf_files`) into ``folder``
    and point the arms of ``doc`` at them; package folders missing here are left out
    (they only find the meshes drawn)."""
    if not isinstance(urdfs, dict):
        raise SessionError(f"{where}: 'urdfs' is not a table")
    arms = doc.get("arms")
    for name, entry in urdfs.items():
        table = arms.get(name) if isinstance(arms, dict) else None
        if not isinstance(table, dict) or not isinstance(entry, dict):
            raise SessionError(f"{where}: urdfs.{name}: no such arm in the recorded scenario")
        for key in ("urdf", "tool_urdf"):
            if key not in entry:
                continue
            local = f"{name}_{key}.urdf"
            try:
                (folder / local).write_bytes(base64.b64decode(str(entry[key]), validate=True))
            except ValueError:
                raise SessionError(f"{where}: urdfs.{name}.{key}: not base64") from None
            table[key] = local
        dirs = [d for d in entry.get("package_dirs") or [] if Path(str(d)).is_dir()]
        table.pop("package_dirs", None)
        if dirs:
            table["package_dirs"] = [str(d) for d in dirs]


@dataclass
class Session:
    """A session file read back.

    Attributes:
        path: the file.
        scenario: the scenario recorded in the header.
        events: the ``in`` and ``scene`` lines in order (dicts as written).
        samples: ``(n, q_rad)`` joint samples after cycle ``n``.
        cycles: cycles recorded (the end line's, else the last line's ``n``).
        final_q_rad: the end line's joint positions (``None``: no clean stop, the
            last sample stands in).
    """

    path: Path
    scenario: Scenario
    dt_s: float
    events: list[dict[str, Any]] = field(default_factory=list)
    samples: list[tuple[int, list[np.ndarray]]] = field(default_factory=list)
    cycles: int = 0
    final_q_rad: list[np.ndarray] | None = None


def _parse_scenario_dict(doc: object, where: str, files: object = None,
                         urdfs: object = None) -> Scenario:
    """The recorded scenario; its mesh files (``files``) and URDFs (``urdfs``) are
    written to a temporary folder, which becomes the scenario's folder."""
    if not isinstance(doc, dict):
        raise SessionError(f"{where}: 'scenario' is not a table")
    source = None
    if files or urdfs:
        folder = Path(tempfile.mkdtemp(prefix="hqp-session-"))
        source = folder / "session.toml"
    if urdfs:
        _put_urdfs(doc, urdfs, folder, where)
    if files:
        if not isinstance(files, dict):
            raise SessionError(f"{where}: 'files' is not a table")
        names: dict[str, str] = {}
        for k, (name, data) in enumerate(files.items()):
            local = f"mesh{k}{Path(str(name)).suffix}"
            try:
                (folder / local).write_bytes(base64.b64decode(str(data), validate=True))
            except ValueError:
                raise SessionError(f"{where}: files.{name}: not base64") from None
            names[str(name)] = local
        for ob in (doc.get("obstacles") or {}).values():
            if isinstance(ob, dict) and ob.get("file") in names:
                ob["file"] = names[ob["file"]]
    try:
        return parse_scenario(doc, source)
    except ScenarioError as exc:
        raise SessionError(f"{where}: recorded scenario is invalid: {exc}") from None


def read_session(path: str | Path) -> Session:
    """Read and check a session file.

    A session without its end line (the server was killed) replays up to its last
    line; a line cut short or otherwise broken is an error.

    Raises:
        SessionError: ``FILE:LINE: what`` (not JSON, not an object, unknown format
            or version, a field of the wrong type, cycles going backwards).
    """
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except OSError as exc:
        raise SessionError(f"{path}: cannot read file: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise SessionError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    lines = text.split("\n")
    complete = text.endswith("\n")
    if complete:
        lines.pop()
    if not lines or not lines[0].strip():
        raise SessionError(f"{path}:1: empty file, not a session")
    session: Session | None = None
    last_n = 0
    for number, line in enumerate(lines, start=1):
        where = f"{path}:{number}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as exc:
            cut = " (the file is truncated)" if number == len(lines) and not complete else ""
            raise SessionError(f"{where}: not JSON{cut} ({exc.msg} at column {exc.colno})"
                               ) from None
        if not isinstance(obj, dict):
            raise SessionError(f"{where}: not a JSON object")
        if session is None:
            if obj.get("format") != FORMAT:
                raise SessionError(f"{where}: not a session file (format "
                                   f"{obj.get('format')!r}, expected {FORMAT!r})")
            if obj.get("version") != VERSION:
                raise SessionError(f"{where}: session format version {obj.get('version')!r} "
                                   f"is not supported (this version reads {VERSION})")
            scenario = _parse_scenario_dict(obj.get("scenario"), where, obj.get("files"),
                                            obj.get("urdfs"))
            session = Session(path, scenario, float(scenario.dt_s))
            continue
        kind = obj.get("e")
        n = obj.get("n")
        if not isinstance(n, int) or isinstance(n, bool) or n < last_n:
            raise SessionError(f"{where}: 'n' must be a cycle count >= {last_n}, got {n!r}")
        last_n = n
        try:
            if kind == "in":
                _check_inputs(obj)
                session.events.append(obj)
            elif kind == "scene":
                if obj.get("ok") is True:
                    obj["parsed"] = _parse_scenario_dict(obj.get("scenario"), where,
                                                         obj.get("files"), obj.get("urdfs"))
                elif obj.get("ok") is not False:
                    raise ValueError("'ok' must be true or false")
                session.events.append(obj)
            elif kind == "q":
                session.samples.append((n, _joints(obj.get("q_rad"))))
            elif kind == "end":
                session.final_q_rad = _joints(obj.get("q_rad"))
            else:
                raise ValueError(f"unknown line kind {kind!r}")
        except (ValueError, TypeError) as exc:
            raise SessionError(f"{where}: {exc}") from None
        session.cycles = n
    if session is None:  # pragma: no cover - the first line is handled above
        raise SessionError(f"{path}:1: not a session")
    return session


def _joints(value: object) -> list[np.ndarray]:
    if not isinstance(value, list) or not all(isinstance(q, list) for q in value):
        raise ValueError("'q_rad' must be a list of joint lists")
    out = [np.array(q, dtype=float) for q in value]
    if not all(np.all(np.isfinite(q)) for q in out):
        raise ValueError("'q_rad' holds a value that is not finite")
    return out


def _check_inputs(obj: dict[str, Any]) -> None:
    sizes = {"targets": 7, "obstacles": 3, "obstacle_wxyz": 4}
    for key, size in sizes.items():
        if key in obj:
            table = obj[key]
            if not isinstance(table, dict) or not all(
                    k.isdigit() and isinstance(v, list) and len(v) == size
                    and all(isinstance(x, int | float) and math.isfinite(x) for x in v)
                    for k, v in table.items()):
                raise ValueError(f"'{key}' must map indices to {size} finite numbers")
    if "grasp_rad" in obj and not (isinstance(obj["grasp_rad"], dict) and all(
            isinstance(v, int | float) for v in obj["grasp_rad"].values())):
        raise ValueError("'grasp_rad' must map indices to numbers")
    s = obj.get("settings")
    if s is not None and not (isinstance(s, list) and len(s) == 5):
        raise ValueError("'settings' must be null or 5 values")
    for c in obj.get("commands", []):
        if c not in ("play", "pause", "reset") and not (isinstance(c, dict) and "load" in c):
            raise ValueError(f"unknown command {c!r}")


def _decode_state(acc: dict[str, Any], obj: dict[str, Any]) -> Any:
    """The :class:`~app.runtime.inputs.InputState` of an ``in`` line, given the fields so far
    (``acc``, updated in place)."""
    from app.runtime.inputs import InputState, LiveSettings, LoadScenario, PoseInput

    for key in ("targets", "obstacles", "obstacle_wxyz", "grasp_rad", "settings"):
        if key in obj:
            acc[key] = obj[key]
    targets = {int(i): PoseInput(np.array(v[:3], float), np.array(v[3:], float))
               for i, v in acc.get("targets", {}).items()}
    s = acc.get("settings")
    settings = None if s is None else LiveSettings(bool(s[0]), bool(s[1]), float(s[2]),
                                                   float(s[3]), bool(s[4]))
    commands = tuple(LoadScenario(Path(c["load"])) if isinstance(c, dict) else c
                     for c in obj.get("commands", []))
    return InputState(targets,
                      {int(i): np.array(v, float) for i, v in acc.get("obstacles", {}).items()},
                      {int(i): float(v) for i, v in acc.get("grasp_rad", {}).items()},
                      settings, commands,
                      {int(i): np.array(v, float)
                       for i, v in acc.get("obstacle_wxyz", {}).items()})

