"""Whether the drags of a free tool land: the server's side of the soak's check.

Every target drag of a simulated user is told here when it starts (:meth:`LandCheck.claim`)
and when it ends (:meth:`LandCheck.release`).  A drag counts as a drag of a free tool
when, at its start, the app's operator rules hold that tool for nobody or for the
dragging connection itself; it lands when the control loop's target of that arm
reaches the drag's last pose (:data:`LAND_TOL_M`) within :data:`LAND_WITHIN_S`.

Two users may grab the same free tool at once.  The app gives it to the one whose
first message it receives first (one operator per tool, :mod:`app.web.access`) and
refuses the other's updates; which one that is depends on the order in which their
messages cross the sockets, not on the order in which they started.  So a drag that
overlaps another user's drag of the same tool (or starts within :data:`LAND_WITHIN_S`
of its end, its messages may still be on their way) is *contested*: when the tool is
then held by one of those other users, the drag lost the tool by the rules and is
counted apart (:attr:`LandCheck.contested`); the winner's drag is checked like any
other.  A contested drag whose tool is held by nobody else must land too.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np

from app.web.server import LiveApp

LAND_WITHIN_S = 2.0
"""A drag of a free tool must have moved the loop's target to its last pose within
this long after its end [s]."""
LAND_TOL_M = 1e-6
"""... to this distance [m]."""
LATE_S = 10.0
"""A drag that did not land in time is watched this much longer, to tell a late one
from a lost one in its description [s]."""
HISTORY_S = 30.0
"""Ended drags are kept this long for the contest check [s]."""


@dataclass
class _Drag:
    key: int
    client_id: int | None
    start_s: float
    end_s: float | None = None
    free: bool = False
    """The tool was free (or this connection's own) when it started."""

    def duration_s(self) -> float:
        return float("nan") if self.end_s is None else self.end_s - self.start_s


class LandCheck:
    """Which simulated user drags which tool, and whether a free tool's drag lands
    (see the module docstring).  A drag whose last pose the app rejects (beyond its
    target range) is not counted.

    Attributes:
        started: drags of a free tool checked (uncontested, or contested and not lost).
        landed: ... of which the loop's target reached the drag's last pose in time.
        contested: drags of a free tool that another user's drag of the same tool took
            by the operator rules (not in ``started``).
        latency_max_s: the longest time from a drag's end to its landing [s].
        missed: the first few drags that did not land, described (where the page's
            and the input slot's targets were, and whether it landed within
            ``late_s`` more: late, or lost).
    """

    def __init__(self, app: LiveApp, late_s: float = LATE_S) -> None:
        self.app = app
        self.late_s = late_s
        self._lock = threading.Lock()
        self._drags: dict[int, list[_Drag]] = {}
        """Per arm, the drags of its target: those going on and those ended lately."""
        self.started = 0
        self.landed = 0
        self.contested = 0
        self.latency_max_s = 0.0
        self.missed: list[str] = []

    def claim(self, arm: int, key: int, client_id: int | None) -> bool:
        """Dragger ``key`` (the server's client ``client_id``) starts a drag of ``arm``'s
        target; whether it is a drag of a free tool (the drag is noted either way)."""
        holders = self.app.roles.holders()
        now = time.monotonic()
        with self._lock:
            if not 0 <= arm < len(holders):
                return False
            holder = holders[arm]
            drags = self._drags.setdefault(arm, [])
            drags[:] = [d for d in drags if d.key != key
                        and (d.end_s is None or now - d.end_s < HISTORY_S)]
            drag = _Drag(key, client_id, now, free=holder is None or holder == client_id)
            drags.append(drag)
            return drag.free

    def release(self, arm: int, key: int, last_m: np.ndarray | None) -> None:
        """Dragger ``key``'s drag of ``arm`` ended at ``last_m`` [m] (``None``: nothing
        was sent); a drag of a free tool is checked to land."""
        now = time.monotonic()
        with self._lock:
            mine = next((d for d in self._drags.get(arm, ()) if d.key == key
                         and d.end_s is None), None)
            if mine is None:
                return
            mine.end_s = now
            rivals = {d.client_id for d in self._drags[arm] if d is not mine
                      and d.start_s <= now and (d.end_s is None
                                                or d.end_s > mine.start_s - LAND_WITHIN_S)}
        if not mine.free or last_m is None or not self._accepted(arm, last_m):
            return
        holder = self.app.roles.holders()[arm]
        if rivals and holder is not None and holder != mine.client_id and holder in rivals:
            with self._lock:
                self.contested += 1  # another user took it first: the rules, not a loss
            return
        self._count(arm, last_m, now, mine, rivals)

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

    def _describe_miss(self, arm: int, got_m: np.ndarray, last_m: np.ndarray, mine: _Drag,
                       rivals: set[int | None]) -> str:
        """One line on a drag that did not land: how far the loop's target is, and where
        the web front end's target and the input slot's are (which side lost it)."""
        def off_mm(p: object) -> str:
            if p is None:
                return "none"
            return f"{1e3 * float(np.linalg.norm(np.asarray(p, float) - last_m)):.2f} mm"
        view = self.app.view
        shown = None if view is None else view.target_of(arm)
        slot = self.app.slot.target(arm)
        return (f"arm {arm}: target {off_mm(got_m)} from the drag's last pose after "
                f"{LAND_WITHIN_S:.0f} s (held by client {self.app.roles.holders()[arm]}; "
                f"the page's target {off_mm(None if shown is None else shown[0])}, "
                f"the input slot's {off_mm(None if slot is None else slot.position_m)}; "
                f"dragged by client {mine.client_id} for {mine.duration_s():.2f} s, "
                f"rival drags by {sorted(rivals, key=str) or 'none'})")

    def _count(self, arm: int, last_m: np.ndarray, ended_s: float, mine: _Drag,
               rivals: set[int | None]) -> None:
        with self._lock:
            self.started += 1
        start = time.monotonic()
        waited = self._lands_within(arm, last_m, ended_s + LAND_WITHIN_S - start)
        if waited is not None:
            with self._lock:
                self.landed += 1
                self.latency_max_s = max(self.latency_max_s, start + waited - ended_s)
            return
        with self._lock:
            describe = len(self.missed) < 5
        if describe:  # late or lost?  (a miss is rare: waiting here costs little)
            loop = self.app.loop
            assert loop is not None
            got = loop.snapshot.arms[arm].T_world_target.translation
            text = self._describe_miss(arm, got, last_m, mine, rivals)
            late = self._lands_within(arm, last_m, self.late_s)
            text += (f"; it landed {late + LAND_WITHIN_S:.2f} s after the drag's end"
                     if late is not None else f"; not within {self.late_s:g} s more")
            with self._lock:
                self.missed.append(text)

    def _lands_within(self, arm: int, last_m: np.ndarray, within_s: float) -> float | None:
        """How long until the loop's target of ``arm`` reaches ``last_m`` (``None``: not
        within ``within_s``; checked once at least) [s]."""
        loop = self.app.loop
        assert loop is not None
        t0 = time.monotonic()
        while True:
            got = loop.snapshot.arms[arm].T_world_target.translation
            waited = time.monotonic() - t0
            if float(np.linalg.norm(got - last_m)) <= LAND_TOL_M:
                return waited
            if waited >= within_s:
                return None
            time.sleep(0.01)
