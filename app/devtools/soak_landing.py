"""Whether the drags of a free tool land: the server's side of the soak's check.

A target drag counts as a drag of a free tool when no other simulated user is
dragging that tool and the app's operator rules hold it for nobody, or for the
dragging connection itself; it lands when the control loop's target of that arm
reaches the drag's last pose (:data:`LAND_TOL_M`) within :data:`LAND_WITHIN_S`.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from app.web.server import LiveApp

LAND_WITHIN_S = 2.0
"""A drag of a free tool must have moved the loop's target to its last pose within
this long after its end [s]."""
LAND_TOL_M = 1e-6
"""... to this distance [m]."""


class LandCheck:
    """Which simulated user drags which tool, and whether a free tool's drag lands.

    A target drag counts as a drag of a free tool when no other simulated user is
    dragging that tool and the app's operator rules hold it for nobody, or for this
    user's own connection; it lands when the control loop's target of that arm is
    within :data:`LAND_TOL_M` of the drag's last pose within :data:`LAND_WITHIN_S`.
    A drag whose last pose the app rejects (beyond its target range) is not counted.
    """

    def __init__(self, app: LiveApp) -> None:
        self.app = app
        self._lock = threading.Lock()
        self._dragging: dict[int, int] = {}
        """The dragger (its key) dragging each arm's target now."""
        self.started = 0
        self.landed = 0
        self.missed: list[str] = []

    def claim(self, arm: int, key: int, client_id: int | None) -> bool:
        """Whether dragger ``key`` (the server's client ``client_id``) may count its drag
        of ``arm``'s target (and now does)."""
        holders = self.app.roles.holders()
        with self._lock:
            if arm in self._dragging or not 0 <= arm < len(holders):
                return False
            holder = holders[arm]
            if holder is not None and holder != client_id:
                return False
            self._dragging[arm] = key
            return True

    def release(self, arm: int, key: int, last_m: np.ndarray | None) -> None:
        """The drag ended at ``last_m`` [m]: check that it landed."""
        try:
            if last_m is not None and self._accepted(arm, last_m):
                self._count(arm, last_m)
        finally:
            with self._lock:
                self._dragging.pop(arm, None)

    def _accepted(self, arm: int, last_m: np.ndarray) -> bool:
        """Whether the app's own input check takes this position (the drags' poses are
        unit quaternions, so only the position can be refused)."""
        from app.runtime.inputs import InvalidInput, validate_pose

        loop = self.app.loop
        assert loop is not None
        trocar = np.asarray(loop.snapshot.scene.scenario.arms[arm].trocar_m, float)
        try:
            validate_pose(last_m, (1.0, 0.0, 0.0, 0.0), trocar)
        except InvalidInput:
            return False
        return True

    def _count(self, arm: int, last_m: np.ndarray) -> None:
        loop = self.app.loop
        assert loop is not None
        self.started += 1
        deadline = time.monotonic() + LAND_WITHIN_S
        while True:
            got = loop.snapshot.arms[arm].T_world_target.translation
            if float(np.linalg.norm(got - last_m)) <= LAND_TOL_M:
                self.landed += 1
                return
            if time.monotonic() >= deadline:
                if len(self.missed) < 5:
                    off_mm = 1e3 * float(np.linalg.norm(got - last_m))
                    self.missed.append(f"arm {arm}: target {off_mm:.2f} mm from the drag's "
                                       f"last pose after {LAND_WITHIN_S:.0f} s")
                return
            time.sleep(0.01)
