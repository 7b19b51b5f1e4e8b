"""Record and Replay in the browser panel (a folder of its own, next to the panel's).

- **Record** restarts the running scene from its start and records a session file
  into the app's record folder (``--record DIR``, default ``sessions``); **Stop
  recording** closes it.  Both go through the input slot to the control loop, which
  records where it applies inputs (:mod:`app.runtime.session`).
- **Replay** reads a session file, replays it headless in this process (the same
  deterministic replay as ``python -m app run SESSION``), keeps a snapshot every
  :data:`FRAME_PERIOD_S` of simulated time, and lets the publisher draw those instead
  of the live loop: a time slider scrubs, Play / Pause plays them at real time, Live
  returns to the live scene (which kept running meanwhile).
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.errors import HqpError
from app.runtime.control_loop import PLOT_COLUMNS, ControlSource
from app.runtime.inputs import InputSlot, StartRecording
from app.runtime.snapshot import Snapshot
from app.runtime.threads import join_thread
from app.web.access import OperatorRoles

FRAME_PERIOD_S = 1.0 / 30.0
"""Simulated time between two replay frames [s]."""
REPLAY_EPOCH = 1_000_000
"""Epochs of replay frames start here, so the scene view rebuilds on entering and
leaving a replay (live epochs count from 0)."""


class ReplaySource:
    """A :class:`~app.runtime.control_loop.ControlSource` showing recorded frames."""

    def __init__(self, frames: list[Snapshot], dt_s: float, epoch: int) -> None:
        self.frames = [f._replace(epoch=epoch, playing=False) for f in frames]
        self.frame_period_s = dt_s
        self.index = 0
        self.playing = False
        self._empty = {c: np.zeros(0) for c in PLOT_COLUMNS}

    @property
    def duration_s(self) -> float:
        return max(0, len(self.frames) - 1) * self.frame_period_s

    @property
    def snapshot(self) -> Snapshot:
        return self.frames[self.index]

    @property
    def history(self) -> Any:
        return self

    def window(self) -> dict[str, np.ndarray]:
        return self._empty

    @property
    def running(self) -> bool:
        return True

    def start(self) -> None:
        return None

    def stop(self, timeout_s: float = 5.0) -> None:
        return None

    def seek(self, t_s: float) -> None:
        """Show the frame at replay time ``t_s`` [s]."""
        k = round(t_s / self.frame_period_s) if self.frame_period_s > 0 else 0
        self.index = min(max(k, 0), len(self.frames) - 1)


class SessionControls:
    """The "Record and replay" folder.

    Args:
        server: the viser server.
        slot: the live input slot (recording commands go there).
        publisher: whose ``loop`` is swapped for a replay.
        live: the live control source.
        record_dir: where Record writes session files.
        roles: who may change shared things (:mod:`app.web.access`).
    """

    def __init__(self, server: viser.ViserServer, slot: InputSlot, publisher: Any,
                 live: ControlSource, record_dir: Path, roles: OperatorRoles) -> None:
        self.slot = slot
        self.publisher = publisher
        self.live = live
        self.record_dir = Path(record_dir)
        self.roles = roles
        self.replay: ReplaySource | None = None
        self._replays = 0
        self._setting_slider = False
        self._stop = threading.Event()
        gui = server.gui
        with gui.add_folder("Record and replay"):
            self._record = gui.add_button_group("Session", ("Record", "Stop recording"))
            self._file = gui.add_text("Session file", "")
            self._load = gui.add_button("Replay")
            self._time: Any = gui.add_slider("Replay time [s]", 0.0, 1.0, 0.01, 0.0, disabled=True)
            self._transport = gui.add_button_group("Replay run", ("Play", "Pause", "Live"))
            self._info = gui.add_markdown("")
        self._record.on_click(self._record_click)
        self._load.on_click(self._load_click)
        self._time.on_update(self._scrub)
        self._transport.on_click(self._transport_click)
        self._thread = threading.Thread(target=self._play, name="hqp-replay", daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        join_thread(self._thread, 2.0)  # a start cut short by a stop signal too

    async def _record_click(self, event: viser.GuiEvent[Any]) -> None:
        if not self.roles.may_move_shared(event.client_id):
            return
        if self._record.value == "Record":
            self.slot.command(StartRecording(self.record_dir))
        else:
            self.slot.command("stop_recording")

    def load(self, path: Path) -> ReplaySource:
        """Replay ``path`` headless and show its first frame (raises ``HqpError``)."""
        from app.runtime.replay import replay_session
        from app.runtime.session_reader import read_session

        session = read_session(path)
        every = max(1, round(FRAME_PERIOD_S / session.dt_s))
        result = replay_session(session, keep_rows=False, frame_every=every)
        if not result.frames:
            raise HqpError(f"{path}: the session has no cycle to show")
        self._replays += 1
        replay = ReplaySource(result.frames, every * session.dt_s, REPLAY_EPOCH + self._replays)
        self.replay = replay
        self._setting_slider = True
        self._time.max = max(replay.duration_s, replay.frame_period_s)
        self._time.step = replay.frame_period_s
        self._time.value = 0.0
        self._time.disabled = False
        self._setting_slider = False
        self.publisher.loop = replay
        self._info.content = (f"replaying {Path(path).name}: {replay.duration_s:.2f} s, "
                              f"replay error {result.max_sample_error_rad:.1e} rad")
        return replay

    async def _load_click(self, event: viser.GuiEvent[Any]) -> None:
        if not self.roles.may_move_shared(event.client_id):
            return
        name = str(self._file.value).strip()
        path = Path(name)
        if not path.is_absolute() and not path.exists():
            path = self.record_dir / name
        try:
            self.load(path)
        except HqpError as exc:
            self._info.content = f"cannot replay: {exc}"

    async def _scrub(self, event: viser.GuiEvent[Any]) -> None:
        if self.replay is not None and not self._setting_slider:
            self.replay.seek(float(self._time.value))

    async def _transport_click(self, event: viser.GuiEvent[Any]) -> None:
        replay = self.replay
        value = self._transport.value
        if value == "Live" or replay is None:
            self.live_again()
        elif value == "Play":
            if replay.index >= len(replay.frames) - 1:
                replay.index = 0
            replay.playing = True
        else:
            replay.playing = False

    def live_again(self) -> None:
        """Leave the replay: the publisher draws the live loop again."""
        if self.replay is not None:
            self.replay.playing = False
        self.replay = None
        self.publisher.loop = self.live
        self._time.disabled = True
        self._info.content = ""

    def _play(self) -> None:
        """Advance a playing replay at real time (the slider follows)."""
        last = time.monotonic()
        while not self._stop.wait(FRAME_PERIOD_S):
            now = time.monotonic()
            replay = self.replay
            if replay is not None and replay.playing:
                replay.seek((replay.index * replay.frame_period_s) + (now - last))
                if replay.index >= len(replay.frames) - 1:
                    replay.playing = False
                self._setting_slider = True
                try:
                    self._time.value = replay.index * replay.frame_period_s
                finally:
                    self._setting_slider = False
            last = now
