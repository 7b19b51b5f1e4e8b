"""What the control loop does with the inputs it takes: the commands (play, pause,
reset, load a scenario, start and stop a recording) and the input state (targets,
obstacles, settings).

:class:`LoopCommands` is a part of :class:`~app.runtime.control_loop.ControlLoop`
(which derives from it): it works on the loop's own state, on the control thread
only (or the caller's, in :meth:`~app.runtime.control_loop.ControlLoop.run_cycles`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from app.control.controller import HqpController
from app.errors import HqpError
from app.runtime.cycle import CycleDriver, build_controller, scenario_settings
from app.runtime.history import PlotHistory
from app.runtime.inputs import InputSlot, InputState, LiveSettings, LoadScenario, StartRecording
from app.runtime.pacing import Pacer
from app.runtime.recording import open_session
from app.runtime.snapshot import Snapshot
from app.scenario.scene import Scene

if TYPE_CHECKING:
    from app.runtime.session import SessionWriter

SceneLoader = Callable[[Path, Sequence[str]], Scene]


class LoopCommands:
    """The control loop's handling of its inputs (see the module docstring)."""

    slot: InputSlot
    driver: CycleDriver
    recorder: SessionWriter | None
    cycles_run: int
    scene_overrides: tuple[str, ...]
    history: PlotHistory
    _overrides: tuple[str, ...]
    _loader: SceneLoader
    _seen_version: int
    _dirty: bool
    _playing: bool
    _notice: str
    _epoch: int
    _resets: int
    _settings: LiveSettings
    _pacer: Pacer
    _snapshot: Snapshot

    def _install(self, scene: Scene, controller: HqpController) -> None:
        raise NotImplementedError

    def _configure_monitor(self) -> None:
        raise NotImplementedError

    # ---------------------------------------------------------------- inputs
    def _apply_inputs(self) -> None:
        version, state = self.slot.take()
        self._seen_version = version
        self._dirty = True
        commands = state.commands
        starts = [i for i, c in enumerate(commands) if isinstance(c, StartRecording)]
        if starts:
            self._run_commands(commands[:starts[-1]])
            start = commands[starts[-1]]
            assert isinstance(start, StartRecording)
            self._start_recording(start.directory)
            commands = commands[starts[-1] + 1:]
        if self.recorder is not None:
            self.recorder.inputs(self.cycles_run, self.driver.index,
                                 replace(state, commands=commands))
        self._run_commands(commands)
        self._apply_state(state)

    def _run_commands(self, commands: Sequence[object]) -> None:
        for cmd in commands:
            if cmd == "play":
                self._playing = True
                self._notice = ""
            elif cmd == "pause":
                self._playing = False
            elif cmd == "reset":
                self._reset()
            elif isinstance(cmd, LoadScenario):
                self._load(cmd.path)
            elif cmd == "stop_recording":
                self._stop_recording()

    def _start_recording(self, directory: Path) -> None:
        """Close a recording in progress, rebuild the running scenario's scene (a fresh
        controller: what a replay starts from), play, and open a session file."""
        self._stop_recording()
        try:
            scene, writer = open_session(directory, self.driver.scene.scenario)
        except (HqpError, OSError) as exc:
            self._notice = f"cannot record: {exc}"
            return
        self._install(scene, scene.controller)
        self._resets += 1
        self._playing = True
        self.cycles_run = 0
        self.recorder = writer
        self._notice = f"recording to {writer.path}"

    def _stop_recording(self) -> None:
        if self.recorder is not None:
            self.recorder.close(self.cycles_run, self.driver.q)
            self.recorder = None

    def _apply_state(self, state: InputState) -> None:
        driver = self.driver
        driver.apply_inputs(state)
        settings = state.settings or scenario_settings(driver.scene.scenario)
        if settings != self._settings:
            driver.controller = build_controller(driver.scene, settings)
            self._settings = settings
            self._configure_monitor()

    def _reset(self) -> None:
        self.driver.reset()
        self._resets += 1
        self._notice = ""
        self._dirty = True
        self.history.clear()
        self._pacer.restart()

    def _load(self, path: Path) -> None:
        """Replace the scene by the scenario at ``path``; on failure keep the current one.

        The ``--set`` overrides apply to every scenario; one that does not fit
        the new file (a key it lacks) is dropped with a notice.
        """
        self._snapshot = self._snapshot._replace(loading=True)
        notice = ""
        used = self._overrides
        try:
            try:
                scene = self._loader(path, self._overrides)
            except HqpError as exc:
                if not self._overrides:
                    raise
                scene = self._loader(path, ())
                used = ()
                notice = f"{path.name}: --set overrides do not apply, ignored ({exc})"
        except HqpError as exc:
            if self.recorder is not None:
                self.recorder.scene(self.cycles_run, None)
            self._notice = f"cannot load {path.name}: {exc}"
            self._snapshot = self._snapshot._replace(loading=False, notice=self._notice)
            return
        self._epoch += 1
        self.scene_overrides = used
        if self.recorder is not None:
            self.recorder.scene(self.cycles_run, scene.scenario)
        self._install(scene, scene.controller)
        self._notice = notice
        self._playing = True
