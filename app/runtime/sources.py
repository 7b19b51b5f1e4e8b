"""What the publisher, the panel and the app read from a control loop, wherever it
runs (a thread of the server, a child process, or a replay's recorded frames)."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from app.runtime.snapshot import Snapshot


class HistorySource(Protocol):
    """Where the live plots read their samples."""

    def window(self) -> dict[str, np.ndarray]:
        """Samples in time order, one array per column of
        :data:`app.runtime.history.PLOT_COLUMNS`."""
        ...


class ControlSource(Protocol):
    """What the publisher and the app need from a control loop (thread or process)."""

    @property
    def snapshot(self) -> Snapshot: ...

    @property
    def history(self) -> HistorySource: ...

    @property
    def running(self) -> bool: ...

    def start(self) -> None: ...

    def stop(self, timeout_s: float = 5.0) -> None: ...
