"""User inputs of the live app: validation and the thread-safe latest-value slot.

Viser callbacks run on the web server's event loop or thread pool; the control
thread runs at 1 kHz.  The two meet only here: a callback validates what the
browser sent and stores it in :class:`InputSlot` (a few dict writes under a
lock); the control thread reads :attr:`InputSlot.version` every cycle (one
attribute read) and calls :meth:`InputSlot.take` only when it changed.  Newest
input wins: nothing is queued except the discrete commands (play, reset, ...).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from app.scenario import ranges

MAX_TARGET_DISTANCE_M = 0.5
"""A tool target farther than this from the arm's trocar is rejected [m]."""
NOTICE_LIFETIME_S = 6.0
"""How long a rejection notice stays in the status line [s]."""


class InvalidInput(ValueError):
    """A gizmo or panel value that the live app refuses (message says why)."""


@dataclass(frozen=True)
class PoseInput:
    """A target pose from a gizmo: ``T_world_target`` as position [m] and unit wxyz."""

    position_m: np.ndarray
    wxyz: np.ndarray


@dataclass(frozen=True)
class LiveSettings:
    """Task switches and collision distances changed live from the panel.

    Attributes:
        manipulability: manipulability level on.
        collision_avoidance: the soft collision rows (the priority transition) on.
        activation_distance_m: distance where beta starts to rise [m].
        safety_distance_m: distance where beta reaches 1 [m].
        collision_damper: the velocity dampers (hard safety layer) on; independent of
            ``collision_avoidance``.
    """

    manipulability: bool
    collision_avoidance: bool
    activation_distance_m: float
    safety_distance_m: float
    collision_damper: bool = True


@dataclass(frozen=True)
class LoadScenario:
    """Command: replace the running scenario by the file at ``path``."""

    path: Path


@dataclass(frozen=True)
class StartRecording:
    """Command: restart the running scene from its start and record a session file
    into ``directory`` (:mod:`app.runtime.session`); a recording in progress is closed."""

    directory: Path


SimpleCommand = Literal["play", "pause", "reset", "stop_recording"]
Command = SimpleCommand | LoadScenario | StartRecording


@dataclass(frozen=True)
class InputState:
    """What the control thread takes from the slot: the newest value of everything.

    Attributes:
        targets: user target per arm index (absent: the scenario's trajectory).
        obstacles: user position [m] per obstacle index (absent: scripted motion).
        grasp_rad: jaw half-opening per arm index [rad].
        settings: live task settings, or ``None`` for the scenario's own.
        commands: discrete commands in arrival order (consumed by ``take``).
        obstacle_wxyz: user orientation (unit quaternion w, x, y, z) per obstacle index
            (absent: the scenario's ``rpy_rad``); only obstacles that are not spheres.
    """

    targets: dict[int, PoseInput]
    obstacles: dict[int, np.ndarray]
    grasp_rad: dict[int, float]
    settings: LiveSettings | None
    commands: tuple[Command, ...]
    obstacle_wxyz: dict[int, np.ndarray] = field(default_factory=dict)


def _vector(value: object, what: str) -> np.ndarray:
    """``value`` as a flat float array (a copy).

    Raises:
        InvalidInput: not a list of numbers.
    """
    try:
        return np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError, OverflowError) as exc:
        raise InvalidInput(f"{what} is not a list of numbers") from exc


def validate_pose(position: object, wxyz: object, trocar_m: np.ndarray,
                  max_distance_m: float = MAX_TARGET_DISTANCE_M) -> PoseInput:
    """Check a gizmo pose and return it with a unit quaternion.

    Args:
        position: 3 numbers, the target position in the world [m].
        wxyz: 4 numbers, the target orientation (any nonzero norm).
        trocar_m: the arm's trocar point in the world [m].
        max_distance_m: largest accepted distance from the trocar [m].

    Raises:
        InvalidInput: not finite, zero quaternion, or too far from the trocar.
    """
    p = _vector(position, "position")  # copies: viser reuses its arrays
    q = _vector(wxyz, "orientation")
    if p.shape != (3,) or q.shape != (4,):
        raise InvalidInput(f"expected 3 position and 4 quaternion values, "
                           f"got {p.size} and {q.size}")
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise InvalidInput("pose is not finite")
    # Scale before squaring: the norm of (1e308, 1e308, 0, 0) must not overflow.
    scale = float(np.abs(q).max())
    unit = q / scale if scale > 0.0 else q
    norm = float(np.linalg.norm(unit))
    if scale * norm < 1e-6:
        raise InvalidInput("orientation quaternion is zero")
    offset = p - trocar_m
    if float(np.abs(offset).max()) > max_distance_m:  # (before the norm can overflow)
        raise InvalidInput(f"more than {max_distance_m * 1e3:.0f} mm from the trocar")
    distance = float(np.linalg.norm(offset))
    if distance > max_distance_m:
        raise InvalidInput(f"{distance * 1e3:.0f} mm from the trocar "
                           f"(at most {max_distance_m * 1e3:.0f} mm)")
    return PoseInput(p, unit / norm)


def validate_orientation(wxyz: object) -> np.ndarray:
    """Check a gizmo orientation: 4 finite numbers, not all zero; returns it unit.

    Raises:
        InvalidInput: wrong size, not finite or zero.
    """
    q = _vector(wxyz, "orientation")
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise InvalidInput("orientation must be 4 finite numbers")
    scale = float(np.abs(q).max())
    if scale == 0.0:
        raise InvalidInput("orientation quaternion is zero")
    unit = q / scale
    return unit / float(np.linalg.norm(unit))


def validate_point(position: object) -> np.ndarray:
    """Check an obstacle centre [m]: 3 finite numbers within the workspace
    (:data:`app.scenario.ranges.WORKSPACE_M` per coordinate).

    Raises:
        InvalidInput: wrong size, not finite or outside the workspace.
    """
    p = _vector(position, "obstacle position")
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise InvalidInput("obstacle position must be 3 finite numbers")
    bound = ranges.WORKSPACE_M
    if float(np.abs(p).max()) > bound:
        raise InvalidInput(f"obstacle position must have every component within "
                           f"[{-bound:g}, {bound:g}] m, got {np.round(p, 3).tolist()}")
    return p


def validate_settings(settings: LiveSettings) -> LiveSettings:
    """Check the live distances against the scenario files' ranges and gap rule
    (:func:`app.scenario.ranges.distance_problem`), all finite.

    Raises:
        InvalidInput: ``collision.<key>: <requirement>, got <value>``.
    """
    act, safe = settings.activation_distance_m, settings.safety_distance_m
    if not (math.isfinite(act) and math.isfinite(safe)):
        raise InvalidInput("distances must be finite")
    problem = ranges.distance_problem(act, safe)
    if problem is not None:
        key, requirement, value = problem
        raise InvalidInput(f"collision.{key}: {requirement}, got {value * 1e3:.4g} mm")
    return settings


class InputSlot:
    """Latest user inputs, shared between viser callbacks and the control thread.

    Writers (any thread) replace entries under a lock and bump :attr:`version`;
    the reader polls ``version`` lock-free and calls :meth:`take` when it moved.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.version = 0
        self._targets: dict[int, PoseInput] = {}
        self._obstacles: dict[int, np.ndarray] = {}
        self._obstacle_wxyz: dict[int, np.ndarray] = {}
        self._grasp: dict[int, float] = {}
        self._settings: LiveSettings | None = None
        self._commands: list[Command] = []
        self._notice = ("", 0.0)
        self.changed = threading.Event()
        """Set by every write; lets a forwarder wait for input instead of polling."""

    # ------------------------------------------------------------- writers
    def set_target(self, arm: int, pose: PoseInput) -> None:
        """Newest target of arm ``arm`` (replaces the previous one)."""
        with self._lock:
            self._targets[arm] = pose
            self.version += 1
        self.changed.set()

    def set_obstacle(self, index: int, centre_m: np.ndarray,
                     wxyz: np.ndarray | None = None) -> None:
        """Newest user position of obstacle ``index`` [m] and, for a shape that turns,
        its orientation (unit quaternion w, x, y, z; ``None`` keeps the previous one)."""
        with self._lock:
            self._obstacles[index] = centre_m
            if wxyz is not None:
                self._obstacle_wxyz[index] = wxyz
            self.version += 1
        self.changed.set()

    def set_grasp(self, arm: int, grasp_rad: float) -> None:
        """Jaw half-opening of arm ``arm`` [rad]."""
        with self._lock:
            self._grasp[arm] = float(grasp_rad)
            self.version += 1
        self.changed.set()

    def set_settings(self, settings: LiveSettings) -> None:
        """Live task settings (already validated)."""
        with self._lock:
            self._settings = settings
            self.version += 1
        self.changed.set()

    def command(self, command: Command, clear_inputs: bool = False) -> None:
        """Queue a discrete command; ``clear_inputs`` drops targets and obstacle
        moves in the same step, so the control thread never sees one without the other."""
        with self._lock:
            if clear_inputs:
                self._targets.clear()
                self._obstacles.clear()
                self._obstacle_wxyz.clear()
            if isinstance(command, LoadScenario):
                self._grasp.clear()
                self._settings = None
            self._commands.append(command)
            self.version += 1
        self.changed.set()

    def notify(self, text: str) -> None:
        """Show ``text`` in the status line for a few seconds (input rejected, ...)."""
        self._notice = (text, time.monotonic())

    # ------------------------------------------------------------- readers
    def has_target(self, arm: int) -> bool:
        """Whether the user has set a target for ``arm`` (lock-free peek)."""
        return arm in self._targets

    def target(self, arm: int) -> PoseInput | None:
        """The newest target of ``arm`` (lock-free peek; ``None``: the user set none)."""
        return self._targets.get(arm)

    def has_obstacle(self, index: int) -> bool:
        """Whether the user has moved obstacle ``index`` (lock-free peek)."""
        return index in self._obstacles

    def notice(self) -> str:
        """The current notice, or ``""`` once it is older than :data:`NOTICE_LIFETIME_S`."""
        text, t = self._notice
        return text if text and time.monotonic() - t < NOTICE_LIFETIME_S else ""

    def replace(self, state: InputState) -> None:
        """Adopt ``state`` wholesale (latest values; its commands are queued).

        Used on the far side of a process boundary, where the sender's slot
        already applied the clearing rules.
        """
        with self._lock:
            self._targets = dict(state.targets)
            self._obstacles = dict(state.obstacles)
            self._obstacle_wxyz = dict(state.obstacle_wxyz)
            self._grasp = dict(state.grasp_rad)
            self._settings = state.settings
            self._commands.extend(state.commands)
            self.version += 1
        self.changed.set()

    def take(self) -> tuple[int, InputState]:
        """The version read and a copy of every latest input; commands are consumed."""
        with self._lock:
            state = InputState(dict(self._targets), dict(self._obstacles), dict(self._grasp),
                               self._settings, tuple(self._commands), dict(self._obstacle_wxyz))
            self._commands.clear()
            return self.version, state
