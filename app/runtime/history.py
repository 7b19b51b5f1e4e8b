"""Ring buffer of decimated samples for the live plots.

The control thread appends one row every few cycles; the publisher copies the
whole window a few times per second.  A lock makes the copy consistent; both
sides hold it for microseconds.
"""

from __future__ import annotations

import threading

import numpy as np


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
