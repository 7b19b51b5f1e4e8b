"""Session files: a live run recorded where its inputs are applied; the format and its writer.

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

Reading a session back: :mod:`app.runtime.session_reader`; its exact replay:
:mod:`app.runtime.replay`.
"""

from __future__ import annotations

import base64
import collections
import json
import os
import threading
import time
from pathlib import Path
from typing import IO, Any

import numpy as np

from app.errors import ScenarioError
from app.scenario import Scenario, scenario_to_dict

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

