"""Replaying a session file: the recorded inputs fed to an ordinary control loop.

Replay (:func:`replay_session`) drives a :class:`~app.runtime.control_loop.ControlLoop`
with the recorded inputs at the recorded cycles (same code path, no pacing), so the
joint trajectory is the recorded one: the test asks 1e-9 rad, it is bit for bit.
The file format is :mod:`app.runtime.session`.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import HqpError
from app.runtime.session import SessionError
from app.runtime.session_reader import Session, _decode_state
from app.scenario import Scenario


@dataclass
class Segment:
    """The cycles of one scene of a replay (a scenario switch starts a new one)."""

    scenario: Scenario
    arm_names: list[str]
    t_s: list[float] = field(default_factory=list)
    q_rad: list[list[np.ndarray]] = field(default_factory=list)
    rows: list[Any] = field(default_factory=list)
    """Per cycle ``(t_s, q, tips, targets, obstacles, StepResult)``."""
    controller: Any = None
    """The controller that ran the segment (its pairs, cameras and limits)."""


@dataclass
class ReplayResult:
    """What a replay produced and how far it is from the recording.

    Attributes:
        segments: the cycles, per scene.
        final_q_rad: the joint positions after the last cycle [rad].
        max_sample_error_rad: largest difference to a recorded joint sample [rad].
        final_error_rad: difference to the recorded final positions [rad] (``None``
            without an end line).
        cycles: cycles replayed.
        samples_compared: recorded samples checked.
    """

    segments: list[Segment]
    final_q_rad: list[np.ndarray]
    max_sample_error_rad: float
    final_error_rad: float | None
    cycles: int
    samples_compared: int
    frames: list[Any] = field(default_factory=list)


def _q_error(a: list[np.ndarray], b: list[np.ndarray]) -> float:
    if len(a) != len(b) or any(x.shape != y.shape for x, y in zip(a, b, strict=True)):
        return math.inf
    return max((float(np.max(np.abs(x - y))) for x, y in zip(a, b, strict=True)),
               default=0.0)


def replay_session(session: Session, keep_rows: bool = True, frame_every: int = 0
                   ) -> ReplayResult:
    """Re-run a session headless: the recorded inputs at their cycles, unpaced.

    Args:
        keep_rows: keep every cycle's report (for metrics, plots and the export).
        frame_every: also keep the loop's snapshot every this many cycles (0: none),
            for the browser's replay (:mod:`app.web.session_controls`).

    Raises:
        SessionError: the session asks for cycles while the recorded loop was paused
            (an inconsistent file).
    """
    from app.runtime.control_loop import ControlLoop
    from app.runtime.inputs import InputSlot
    from app.scenario.scene import build_scene

    scenes = iter([e for e in session.events if e["e"] == "scene"])

    def loader(path: Path, overrides: object) -> Any:
        event = next(scenes, None)
        if event is None or not event["ok"]:
            raise HqpError(f"{path.name}: the recorded load failed")
        return build_scene(event["parsed"])

    scene = build_scene(session.scenario)
    slot = InputSlot()
    loop = ControlLoop(scene, slot, loader=loader)
    segments: list[Segment] = []

    frames: list[Any] = []

    def on_cycle(t: float, q: list[np.ndarray], targets: Any, obstacles: Any, res: Any
                 ) -> None:
        if frame_every and loop.cycles_run % frame_every == 0:
            frames.append(loop.snapshot)
        sc = loop.scene.scenario
        if not segments or segments[-1].scenario is not sc:
            segments.append(Segment(sc, [a.name for a in sc.arms],
                                    controller=loop.controller))
        seg = segments[-1]
        if keep_rows:
            tips = [st.T_world_tip.copy() for st in loop.controller.states]
            seg.rows.append((t, q, tips, [tg.T_world_target for tg in targets],
                             [(o.centre_m.copy(), None if o.rotation is None
                               else np.array(o.rotation)) for o in obstacles], res))

    loop.on_cycle = on_cycle
    samples = collections.deque(session.samples)
    worst = 0.0
    compared = 0

    def run_to(n: int) -> None:
        nonlocal worst, compared
        while loop.cycles_run < n:
            if not loop.playing:
                raise SessionError(f"{session.path}: the recording asks for cycle {n} while "
                                   f"its loop was paused at cycle {loop.cycles_run}")
            loop.run_cycles(1)
            while samples and samples[0][0] == loop.cycles_run:
                worst = max(worst, _q_error(samples.popleft()[1], loop.joints))
                compared += 1

    acc: dict[str, Any] = {}
    for event in session.events:
        run_to(event["n"])
        if event["e"] == "in":
            slot.replace(_decode_state(acc, event))
            before = loop.cycles_run
            loop.run_cycles(1)
            while samples and samples[0][0] == loop.cycles_run and loop.cycles_run > before:
                worst = max(worst, _q_error(samples.popleft()[1], loop.joints))
                compared += 1
    run_to(session.cycles)
    final = [q.copy() for q in loop.joints]
    err = None if session.final_q_rad is None else _q_error(session.final_q_rad, final)
    return ReplayResult(segments, final, worst, err, loop.cycles_run, compared, frames)
