"""The collision pairs in the scene: a segment between the witness points of each
active pair, coloured by beta (``/collision/pairs``), and the nearest active pair's
distance in mm at its segment (``/collision/label``)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import viser

from app.runtime.snapshot import Snapshot


def beta_rgb(beta: np.ndarray) -> np.ndarray:
    """Colours (N, 3) uint8 for transition gains in [0, 1]: green, yellow, red."""
    b = np.clip(np.asarray(beta, float), 0.0, 1.0)[:, None]
    green, yellow, red = (np.array(c, float) for c in ((40, 200, 90), (250, 200, 40),
                                                       (230, 40, 40)))
    lo = green + (yellow - green) * np.clip(2.0 * b, 0.0, 1.0)
    out = np.where(b < 0.5, lo, yellow + (red - yellow) * np.clip(2.0 * b - 1.0, 0.0, 1.0))
    return out.astype(np.uint8)


class PairDrawing:
    """The pair segments and the distance label of one scene.

    Args:
        sc: the server's scene.
        keep: registers each node created (the scene removes them on its next build).
    """

    def __init__(self, sc: viser.SceneApi, keep: Callable[[Any], Any]) -> None:
        self._lines = keep(sc.add_line_segments(
            "/collision/pairs", np.zeros((1, 2, 3), np.float32), (0, 0, 0),
            thickness=5.0, thickness_units="screen", visible=False))
        self._label = keep(sc.add_label("/collision/label", "", visible=False,
                                        anchor="bottom-center", font_screen_scale=0.9))
        self._state: tuple[int, bytes] = (-1, b"")
        self._label_text = ""
        self.label_at = np.zeros(3)
        """Where the distance label is drawn [m] (meaningful while it has a text)."""

    def update(self, snap: Snapshot) -> int:
        """Draw ``snap``'s active pairs; node properties written."""
        active = [k for k, b in enumerate(snap.betas) if b > 0.0]
        writes = self._update_label(snap, active)
        if not active:
            if self._state[0] != 0:
                self._lines.visible = False
                self._state = (0, b"")
                return writes + 1
            return writes
        pts = np.stack([snap.pairs.p_a[active], snap.pairs.p_b[active]], axis=1).astype(np.float32)
        key = (len(active), pts.tobytes())
        if key == self._state:
            return 0
        colours = np.repeat(beta_rgb(snap.betas[active])[:, None, :], 2, axis=1)
        self._lines.points = pts
        self._lines.colors = colours
        writes += 2
        if self._state[0] <= 0:
            self._lines.visible = True
            writes += 1
        self._state = key
        return writes

    @property
    def label_text(self) -> str:
        """The distance label's text, empty while it is hidden."""
        return self._label_text

    def _update_label(self, snap: Snapshot, active: list[int]) -> int:
        """The nearest active pair's distance [mm] at the middle of its segment."""
        label = self._label
        if not active:
            if self._label_text:
                self._label_text = ""
                label.visible = False
                return 1
            return 0
        k = min(active, key=lambda j: float(snap.pairs.distance_m[j]))
        text = f"{snap.pairs.distance_m[k] * 1e3:.1f} mm"
        mid = 0.5 * (snap.pairs.p_a[k] + snap.pairs.p_b[k])
        label.position = mid
        self.label_at = mid
        writes = 1
        if text != self._label_text:
            if not self._label_text:
                label.visible = True
                writes += 1
            label.text = text
            self._label_text = text
            writes += 1
        return writes
