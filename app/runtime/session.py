"""Session files: a live run recorded where its inputs are applied, and its exact replay.

A session is line-delimited JSON (``.jsonl``), one object per line, append-only:

- line 1, the header: ``{"format": "hqp-session", "version": 1, "scenario": {...},
  "dt_s", "sample_every", "created"}`` -- the scenario's full validated content
  (:func:`app.scenario.scenario_to_dict`), so the session replays without its file;
- ``{"e": "in", "n": N, "k": K, ...}``: the inputs the control loop took before its
  ``N``-th cycle since the recording began (``K``: the scene's own cycle index), only
  the fields that changed since the previous ``in`` line: ``targets`` (arm index ->
  position [m] + unit wxyz), ``obstacles`` (index -> centre [m]), ``obstacle_wxyz``,
  ``grasp_rad``, ``settings`` (the live switches and distances, or ``null``) and
  ``commands`` (``"play"``, ``"pause"``, ``"reset"``, ``{"load": NAME}``);
- ``{"e": "scene", "n": N, "ok": true, "scenario": {...}}``: the outcome of a
  scenario switch (the loaded content, or ``"ok": false`` when the load failed);
- ``{"e": "q", "n": N, "k": K, "q_rad": [[...], ...]}``: the joint positions after
  cycle ``N``, every ``sample_every`` cycles;
- ``{"e": "end", "n": N, "q_rad": [...]}``: the last joint positions, at a clean stop.

Floats are written with ``repr``, which round-trips every float64 exactly.  A writer
thread flushes and ``fsync``s every :data:`FLUSH_PERIOD_S`, so a killed server loses
at most that much; the loop itself only appends to a queue.

Replay (:func:`replay_session`) drives an ordinary :class:`~app.runtime.control_loop.ControlLoop`
with the recorded inputs at the recorded cycles (same code path, no pacing), so the
joint trajectory is the recorded one: the test asks 1e-9 rad, it is bit for bit.
"""

from __future__ import annotations

import base64
import collections
import json
import math
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np

from app.errors import ScenarioError
from app.scenario import Scenario, parse_scenario, scenario_to_dict

FORMAT = "hqp-session"
VERSION = 1
"""Format version written; a reader refuses any other."""
FLUSH_PERIOD_S = 0.5
"""Longest time a written line waits in memory before flush + fsync [s]."""
SAMPLE_PERIOD_S = 0.1
"""Simulated time between two recorded joint samples [s] (every cycle is replayed)."""
SESSION_SUFFIX = ".jsonl"


class SessionError(ScenarioError):
    """A session file is unreadable, truncated, corrupted or of another version; the
    message is one line naming the file and the line."""


def is_session_file(path: Path) -> bool:
    """Whether ``path`` starts like a session file (its first bytes are a JSON object
    with ``"format": "hqp-session"``), whatever its suffix."""
    try:
        with open(path, "rb") as f:
            head = f.read(64)
    except OSError:
        return False
    return head.lstrip().startswith(b"{") and b'"format"' in head and FORMAT.encode() in head


# ---------------------------------------------------------------- encoding


def _floats(a: Any) -> list[float]:
    return [float(v) for v in np.asarray(a, float).reshape(-1)]


def _command(cmd: Any) -> Any:
    from app.runtime.inputs import LoadScenario

    if isinstance(cmd, LoadScenario):
        return {"load": Path(cmd.path).name}
    # recording commands steer the recorder, not the scene: not part of the session
    return cmd if cmd in ("play", "pause", "reset") else None


def _encode_state(state: Any, previous: dict[str, Any]) -> dict[str, Any]:
    """The fields of an :class:`~app.runtime.inputs.InputState` that differ from ``previous``
    (updated in place), as JSON values."""
    fields: dict[str, Any] = {
        "targets": {str(i): _floats(p.position_m) + _floats(p.wxyz)
                    for i, p in sorted(state.targets.items())},
        "obstacles": {str(i): _floats(c) for i, c in sorted(state.obstacles.items())},
        "obstacle_wxyz": {str(i): _floats(w) for i, w in sorted(state.obstacle_wxyz.items())},
        "grasp_rad": {str(i): float(g) for i, g in sorted(state.grasp_rad.items())},
        "settings": None if state.settings is None else [
            bool(state.settings.manipulability), bool(state.settings.collision_avoidance),
            float(state.settings.activation_distance_m),
            float(state.settings.safety_distance_m), bool(state.settings.collision_damper)],
    }
    out = {k: v for k, v in fields.items() if previous.get(k, _UNSET) != v}
    previous.update(fields)
    commands = [c for c in map(_command, state.commands) if c is not None]
    if commands:
        out["commands"] = commands
    return out


_UNSET = object()


class SessionWriter:
    """Appends one session to ``path``; the control loop calls :meth:`inputs`,
    :meth:`scene`, :meth:`sample` and :meth:`close` (cheap: a queue append each).

    Args:
        path: the file to create (its folder is created).
        scenario: the scene's validated scenario (the header carries its content).
    """

    def __init__(self, path: Path, scenario: Scenario) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.sample_every = max(1, round(SAMPLE_PERIOD_S / scenario.dt_s))
        self._queue: collections.deque[tuple[str, Any]] = collections.deque()
        self._previous: dict[str, Any] = {}
        self._wake = threading.Event()
        self._closed = False
        self._file: IO[str] = open(self.path, "x", encoding="utf-8")  # noqa: SIM115
        self._queue.append(("header", {
            "format": FORMAT, "version": VERSION, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "dt_s": scenario.dt_s, "sample_every": self.sample_every,
            "scenario": scenario_to_dict(scenario), "files": mesh_files(scenario),
            "urdfs": urdf_files(scenario)}))
        self._thread = threading.Thread(target=self._run, name="hqp-session-writer",
                                        daemon=True)
        self._thread.start()

    # -------------------------------------------------- called by the loop
    def inputs(self, n: int, k: int, state: Any) -> None:
        """The inputs taken before cycle ``n`` (scene cycle ``k``)."""
        self._queue.append(("in", (n, k, state)))

    def scene(self, n: int, scenario: Scenario | None) -> None:
        """A scenario switch's outcome (``None``: the load failed)."""
        self._queue.append(("scene", (n, scenario)))

    def sample(self, n: int, k: int, q: list[np.ndarray]) -> None:
        """The joint positions after cycle ``n`` [rad]."""
        self._queue.append(("q", (n, k, [qi.tolist() for qi in q])))

    def close(self, n: int, q: list[np.ndarray]) -> None:
        """Write the end line with the final joint positions [rad] and close the file."""
        if self._closed:
            return
        self._queue.append(("end", (n, [qi.tolist() for qi in q])))
        self._closed = True
        self._wake.set()
        self._thread.join(10.0)

    # ------------------------------------------------------ writer thread
    def _line(self, kind: str, payload: Any) -> dict[str, Any]:
        if kind == "header":
            return payload
        if kind == "in":
            n, k, state = payload
            return {"e": "in", "n": n, "k": k, **_encode_state(state, self._previous)}
        if kind == "scene":
            n, sc = payload
            return ({"e": "scene", "n": n, "ok": False} if sc is None else
                    {"e": "scene", "n": n, "ok": True, "scenario": scenario_to_dict(sc),
                     "files": mesh_files(sc), "urdfs": urdf_files(sc)})
        if kind == "q":
            n, k, q = payload
            return {"e": "q", "n": n, "k": k, "q_rad": q}
        n, q = payload
        return {"e": "end", "n": n, "q_rad": q}

    def _drain(self) -> None:
        lines = []
        while self._queue:
            kind, payload = self._queue.popleft()
            lines.append(json.dumps(self._line(kind, payload), separators=(",", ":")) + "\n")
        self._file.write("".join(lines))  # whole lines in one write
        self._file.flush()
        os.fsync(self._file.fileno())

    def _run(self) -> None:
        try:
            while not self._closed:
                self._wake.wait(FLUSH_PERIOD_S)
                self._drain()
            self._drain()
        finally:
            self._file.close()


def mesh_files(scenario: Scenario) -> dict[str, str]:
    """The bytes of every mesh obstacle's file, base64, by its ``file`` as written (a
    session replays without them)."""
    return {o.file: base64.b64encode(Path(o.mesh_path).read_bytes()).decode("ascii")
            for o in scenario.obstacles
            if o.shape == "mesh" and o.file is not None and o.mesh_path is not None}


def urdf_files(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """The arm and tool URDFs of every URDF arm, by arm name: ``urdf`` and ``tool_urdf``
    (the file's bytes, base64) and ``package_dirs`` (the folders as absolute paths), so
    a session replays with the URDFs it was recorded with, wherever it is read."""
    out: dict[str, dict[str, Any]] = {}
    for arm in scenario.arms:
        entry: dict[str, Any] = {}
        for key, path in (("urdf", arm.urdf_path), ("tool_urdf", arm.tool_urdf_path)):
            if path is not None:
                entry[key] = base64.b64encode(Path(path).read_bytes()).decode("ascii")
        if arm.package_paths:
            entry["package_dirs"] = [str(p) for p in arm.package_paths]
        if entry:
            out[arm.name] = entry
    return out


def _put_urdfs(doc: dict[str, Any], urdfs: object, folder: Path, where: str) -> None:
    """Write the recorded URDFs (:func:`urdf_files`) into ``folder`` and point the arms
    of ``doc`` at them; package folders missing here are left out (they only find the
    meshes drawn)."""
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


# ---------------------------------------------------------------- reading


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


# ----------------------------------------------------------------- replay
