"""What a soak run does (:class:`SoakConfig`) and the thresholds its report judges by."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from app.resources import builtin_scenario

DEFAULT_SCENARIO = builtin_scenario("teleop")
DEFAULT_CLIENTS = 3
DEFAULT_DRAGGERS = 2
SAMPLE_PERIOD_S = 1.0
"""Period of the rate and counter samples [s] (the rate windows)."""
HIGH_STEAL = 0.1
"""A rate window in which the host took at least this share of the machine's CPU time
(``/proc/stat``'s steal column) is reported apart: the rate goal is for the others."""
SLOW_WINDOW_FRACTION = 0.9
"""A rate window below this fraction of the target rate is counted as slow (900 Hz
of 1 kHz)."""
WARMUP_FRACTION = 0.25
WARMUP_MAX_S = 60.0
"""The loaded phase's first this share, at most this long [s], is its warm-up: the
server's memory grows while 30 clients connect, viser sends them the scene and the
allocator's arenas fill; "flat" is judged from its end."""
MEMORY_TOLERANCE = 0.05
MEMORY_TOLERANCE_MIN_KB = 16 * 1024
"""The server's memory is flat when it grows after the warm-up by at most this share
of its after-warm-up figure, and at least this much is allowed [kB]."""
MEMORY_JUDGED_S = 60.0
"""A loaded phase at least this long [s] fails when the server's memory is not flat
(a shorter one reports it only)."""


@dataclass(frozen=True)
class SoakConfig:
    """What a soak run does.

    Attributes:
        duration_s: length of the run, both phases [s]; the loaded phase is counted
            from when its clients are connected.
        clients: websocket clients connected during the loaded phase.
        draggers: how many of them drag (the others only watch).
        seed: seed of the drag generators.
        scenario: scenario file served.
        overrides: ``--set`` overrides.
        control: where the control loop runs (see :class:`~app.web.server.LiveApp`).
        reloaders: how many of the clients that do not drag leave and reconnect in a
            loop (a page reloaded over and over).
        clients_process: the simulated clients run in child processes of their own
            (:class:`~app.devtools.soak_fleet.ChildFleet`), so that the server's memory
            and CPU figures are the server's alone; ``False``: on threads of the
            server's process.
    """

    duration_s: float
    clients: int = DEFAULT_CLIENTS
    draggers: int = DEFAULT_DRAGGERS
    seed: int = 0
    scenario: Path = DEFAULT_SCENARIO
    overrides: tuple[str, ...] = ()
    control: Literal["process", "thread"] = "process"
    reloaders: int = 0
    clients_process: bool = True

    def __post_init__(self) -> None:
        if not (self.duration_s > 0.0 and math.isfinite(self.duration_s)):
            raise ValueError("the duration must be positive")
        if self.clients < 1:
            raise ValueError("at least one client is needed")
        if not 0 <= self.draggers <= self.clients:
            raise ValueError("draggers must be between 0 and the number of clients")
        if not 0 <= self.reloaders <= self.clients - self.draggers:
            raise ValueError("reloaders must be between 0 and the clients that do not drag")
