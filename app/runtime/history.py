"""Ring buffer of decimated samples for the live plots, and the rows the live loop
puts in it.

The control thread appends one row every few cycles; the publisher copies the
whole window a few times per second.  A lock makes the copy consistent; both
sides hold it for microseconds.
"""

from __future__ import annotations

import math
import threading
from typing import TYPE_CHECKING

import numpy as np

from app.scenario.loader import MAX_ARMS

if TYPE_CHECKING:
    from app.control.controller import StepResult


class PlotHistory:
    """The last ``capacity`` rows of ``columns`` named float columns."""

    def __init__(self, columns: tuple[str, ...], capacity: int) -> None:
        self.columns = columns
        self.capacity = capacity
        self._index = {name: i for i, name in enumerate(columns)}
        self._data = np.full((capacity, len(columns)), np.nan)
        self._count = 0
        self._lock = threading.Lock()

    def clear(self) -> None:
        """Drop every row (scenario switch, reset)."""
        with self._lock:
            self._count = 0

    def append(self, row: list[float]) -> None:
        """Add one row (``len(columns)`` floats)."""
        with self._lock:
            self._data[self._count % self.capacity] = row
            self._count += 1

    def window(self) -> dict[str, np.ndarray]:
        """Rows in time order, as one array per column (copies)."""
        with self._lock:
            n = min(self._count, self.capacity)
            start = self._count - n
            idx = np.arange(start, start + n) % self.capacity
            data = self._data[idx]
        return {name: data[:, i] for name, i in self._index.items()}

    def __len__(self) -> int:
        return min(self._count, self.capacity)


# ------------------------------------------------------------------ the live plots' rows

PLOT_PERIOD_S = 0.02
"""Simulated time between two plot samples [s]."""
PLOT_WINDOW_S = 10.0
"""Simulated time shown by the live plots [s]."""
MAX_PLOT_ARMS = MAX_ARMS
"""Arms the plot history has columns for: as many as a scenario may define."""
ARM_PLOT_COLUMNS: tuple[str, ...] = ("ee_mm", "rcm_um", "beta", "dmin_mm")
"""Per-arm plot columns: EE position error [mm], RCM error [um], beta, min distance [mm]."""
PLOT_COLUMNS: tuple[str, ...] = ("t_s", "step_ms", "qp_ms") + tuple(
    f"{name}_{i}" for i in range(MAX_PLOT_ARMS) for name in ARM_PLOT_COLUMNS)
"""Columns of the live loop's history; per-arm columns end in the arm index (scenario
order); the columns of arms a scene does not have hold NaN."""


def plot_history() -> PlotHistory:
    """An empty history of :data:`PLOT_WINDOW_S` of :data:`PLOT_COLUMNS` rows, one row
    every :data:`PLOT_PERIOD_S` of simulated time."""
    return PlotHistory(PLOT_COLUMNS, max(2, round(PLOT_WINDOW_S / PLOT_PERIOD_S)))


def plot_row(t_s: float, step_max_s: float, qp_max_s: float, res: StepResult) -> list[float]:
    """One row of :data:`PLOT_COLUMNS`: the time [s], the largest step and QP time since
    the last row [ms], and each arm's errors, beta and smallest distance."""
    row = [t_s, step_max_s * 1e3, qp_max_s * 1e3]
    for i in range(MAX_PLOT_ARMS):
        if i < len(res.arms):
            a = res.arms[i]
            dmin = a.min_distance_m * 1e3 if math.isfinite(a.min_distance_m) else math.nan
            row += [a.ee_pos_error_m * 1e3, a.rcm_error_m * 1e6, a.beta, dmin]
        else:
            row += [math.nan] * len(ARM_PLOT_COLUMNS)
    return row
