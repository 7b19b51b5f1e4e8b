"""The soak's simulated users: clients that drag gizmos and pages that reload.

A :class:`Dragger` drags random poses of the tool targets and the obstacle gizmos
at browser-like rates (:func:`drag_goal`, :func:`drag_timing`, :func:`drag_pose`,
shared with the drag bench); a :class:`Reloader` connects, receives the scene, stays
a moment and leaves, over and over.  Each runs on a thread of its own until its stop
event is set.  They only need a websocket URL: no part of the server is imported.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pinocchio as pin

from app.devtools.wire_client import WireClient

DRAG_RATE_HZ = (10.0, 60.0)
"""Range of the update rate of one drag [Hz] (a browser sends one per pointer event)."""
DRAG_DURATION_S = (0.3, 2.0)
"""Range of the length of one drag [s]."""
PAUSE_S = (0.0, 0.4)
"""Range of the pause between two drags of one client [s]."""
CONNECT_TIMEOUT_S = 60.0
"""Bail-out for a client to receive the scene [s]."""
REACH_RADIUS_M = 0.03
"""Reachable targets are drawn within this distance of the current tip [m]."""
UNREACHABLE_RANGE_M = (0.15, 0.7)
"""Unreachable targets are drawn this far from the trocar [m]."""
TURN_MAX_RAD = 0.4
"""Largest orientation change of a reachable target [rad]."""
RELOAD_HOLD_S = (0.5, 2.0)
"""How long a reloading client stays connected before it leaves again [s]."""


def wxyz_of(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix."""
    q = pin.Quaternion(R)
    return np.array([q.w, q.x, q.y, q.z])


@dataclass(frozen=True)
class DragLayout:
    """Names and fixed points of the scene the draggers need: arm names, their trocars
    [m] and the obstacles' gizmo names (``/obstacles/<name>``)."""

    arms: tuple[str, ...]
    trocars_m: tuple[np.ndarray, ...]
    obstacles: tuple[str, ...]


class Lands(Protocol):
    """Where a dragger tells each target drag's start and where it ended, to check that
    drags of a free tool land (:class:`app.devtools.soak_landing.LandCheck`, or that
    check asked from another process)."""

    def claim(self, arm: int, key: int, client_id: int | None) -> bool:
        """The drag of ``arm``'s target by dragger ``key``, whose connection the server
        calls ``client_id``, starts; whether the tool is free for it."""
        ...

    def release(self, arm: int, key: int, last_m: np.ndarray | None) -> None:
        """Dragger ``key``'s drag ended at ``last_m`` [m] (``None``: nothing was sent)."""
        ...


class SimulatedUser:
    """A simulated user on a thread of its own until ``stop`` is set; a failure that is
    not the stop is kept in :attr:`error`."""

    def __init__(self, stop: threading.Event, name: str) -> None:
        self.stop = stop
        self.error = ""
        self._thread = threading.Thread(target=self._guarded, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def join(self, timeout_s: float) -> None:
        self._thread.join(timeout_s)

    def _guarded(self) -> None:
        try:
            self._run()
        except Exception as exc:  # a closed connection, reported by the soak
            if not self.stop.is_set():
                self.error = f"{type(exc).__name__}: {exc}"

    def _run(self) -> None:
        raise NotImplementedError


class Dragger(SimulatedUser):
    """One simulated user: drags random gizmo poses until stopped, on its own thread.

    Args:
        client: its connection.
        layout: arm and obstacle names, trocars.
        rng: its random generator.
        stop: set to end the run.
        lands: where its target drags of a free tool are checked (none: not checked).
        key: its number among the draggers (the land check tells them apart by it).
    """

    def __init__(self, client: WireClient, layout: DragLayout, rng: np.random.Generator,
                 stop: threading.Event, lands: Lands | None = None, key: int = 0) -> None:
        super().__init__(stop, "soak-dragger")
        self.key = key
        self.client = client
        self.layout = layout
        self.rng = rng
        self.lands = lands
        self.drags: dict[str, int] = {}
        self.updates = 0

    def _run(self) -> None:
        while not self.stop.is_set():
            name, kind, position, wxyz = self._goal()
            self.drags[kind] = self.drags.get(kind, 0) + 1
            self._drag(name, position, wxyz)
            self.stop.wait(float(self.rng.uniform(*PAUSE_S)))

    def _goal(self) -> tuple[str, str, np.ndarray, np.ndarray]:
        return drag_goal(self.rng, self.layout, self.client.world_pose)

    def _drag(self, name: str, goal_p: np.ndarray, goal_q: np.ndarray) -> None:
        """Drag from the gizmo's current pose to the goal at a random rate and length;
        every target drag is told to :class:`Lands` (its start and end), which checks
        that a drag of a free tool lands and tells contested drags apart."""
        arm = (self.layout.arms.index(name.split("/")[1])
               if name.endswith("/target") and name.split("/")[1] in self.layout.arms else -1)
        lands = self.lands if arm >= 0 else None
        if lands is not None:
            lands.claim(arm, self.key, server_client_id(self.client))
        last: np.ndarray | None = None
        try:
            last = self._send_drag(name, goal_p, goal_q)
        finally:
            if lands is not None:
                lands.release(arm, self.key, last)

    def _send_drag(self, name: str, goal_p: np.ndarray, goal_q: np.ndarray
                   ) -> np.ndarray | None:
        c = self.client
        T = c.world_pose(name)
        p0 = T.translation.copy()
        q0 = pin.Quaternion(T.rotation)
        q1 = pin.Quaternion(float(goal_q[0]), float(goal_q[1]), float(goal_q[2]),
                            float(goal_q[3]))
        rate, steps = drag_timing(self.rng)
        period = 1.0 / rate
        c.drag_start(name)
        deadline = time.monotonic()
        last: np.ndarray | None = None
        try:
            for k in range(1, steps + 1):
                pose = drag_pose(p0, q0, goal_p, q1, k / steps)
                c.drag_update(name, *pose)
                last = np.asarray(pose[0], float)
                self.updates += 1
                deadline += period
                if self.stop.wait(max(0.0, deadline - time.monotonic())):
                    break
        finally:
            c.drag_end(name)
        return last


def server_client_id(client: WireClient) -> int | None:
    """The id the server gave ``client``, as its panel shows it ("You are client N")."""
    for m in client.gui_values():
        props = m.get("props", {})
        found = re.search(r"You are \*\*client (\d+)\*\*",
                          str(props.get("_markdown", props.get("content", ""))))
        if found:
            return int(found.group(1))
    return None


class Reloader(SimulatedUser):
    """A page reloaded over and over: connect, receive the scene, stay a moment, leave."""

    def __init__(self, url: str, arms: Sequence[str], rng: np.random.Generator,
                 stop: threading.Event) -> None:
        super().__init__(stop, "soak-reloader")
        self.url, self.arms, self.rng = url, tuple(arms), rng
        self.reloads = 0
        self.non_finite = 0

    def _run(self) -> None:
        while not self.stop.is_set():
            client = connect(self.url, self.arms)
            try:
                self.reloads += 1
                self.stop.wait(float(self.rng.uniform(*RELOAD_HOLD_S)))
            finally:
                self.non_finite += len(client.non_finite)
                client.close()


def drag_goal(rng: np.random.Generator, lay: DragLayout, pose_of: Callable[[str], pin.SE3]
              ) -> tuple[str, str, np.ndarray, np.ndarray]:
    """A gizmo and where to drag it: (name, kind, position [m], wxyz), from the world
    poses ``pose_of(name)`` of the gizmos and tool tips (``/<arm>/target``,
    ``/<arm>/tool_tip``, the obstacles' names)."""
    n_arms = len(lay.arms)
    if not lay.obstacles or rng.random() < 0.7:
        i = int(rng.integers(n_arms))
        name = f"/{lay.arms[i]}/target"
        T = pose_of(name)
        tip = pose_of(f"/{lay.arms[i]}/tool_tip").translation
        roll = rng.random()
        if roll < 0.6:
            p = tip + _in_ball(rng, REACH_RADIUS_M)
            return name, "target_reachable", p, wxyz_of(T.rotation @ _turn(rng))
        if roll < 0.85 or n_arms < 2:
            direction = rng.normal(size=3)
            direction /= np.linalg.norm(direction)
            p = lay.trocars_m[i] + direction * rng.uniform(*UNREACHABLE_RANGE_M)
            q = rng.normal(size=4)
            return name, "target_unreachable", p, q / np.linalg.norm(q)
        # Any other tool (with two arms: the other one, no random draw).
        step = 1 + (int(rng.integers(n_arms - 1)) if n_arms > 2 else 0)
        other = lay.arms[(i + step) % n_arms]
        p = pose_of(f"/{other}/tool_tip").translation + rng.normal(0.0, 0.002, 3)
        return name, "target_into_other_tool", p, wxyz_of(T.rotation)
    k = int(rng.integers(len(lay.obstacles)))
    name = lay.obstacles[k]
    tips = [pose_of(f"/{a}/tool_tip").translation for a in lay.arms]
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    if rng.random() < 0.5:
        p = tips[int(rng.integers(n_arms))] + rng.normal(0.0, 0.003, 3)
        return name, "obstacle_onto_tool", p, identity
    p = np.mean(tips, axis=0) + rng.uniform(-0.05, 0.05, 3)
    return name, "obstacle_around", p, identity


def drag_timing(rng: np.random.Generator) -> tuple[float, int]:
    """A drag's update rate [Hz] and number of updates (:data:`DRAG_RATE_HZ`,
    :data:`DRAG_DURATION_S`)."""
    rate_hz = float(rng.uniform(*DRAG_RATE_HZ))
    return rate_hz, max(1, round(rate_hz * float(rng.uniform(*DRAG_DURATION_S))))


def drag_pose(p0: np.ndarray, q0: pin.Quaternion, p1: np.ndarray, q1: pin.Quaternion,
              s: float) -> tuple[np.ndarray, np.ndarray]:
    """The pose a fraction ``s`` along a drag from ``(p0, q0)`` to ``(p1, q1)``:
    position [m] on the straight line, orientation (w, x, y, z) by slerp."""
    q = q0.slerp(s, q1)
    return p0 + (p1 - p0) * s, np.array([q.w, q.x, q.y, q.z])


def _in_ball(rng: np.random.Generator, radius_m: float) -> np.ndarray:
    """A uniform random point in the ball of ``radius_m`` around the origin [m]."""
    v = rng.normal(size=3)
    return v / np.linalg.norm(v) * radius_m * float(rng.random()) ** (1.0 / 3.0)


def _turn(rng: np.random.Generator) -> np.ndarray:
    """A random rotation of at most :data:`TURN_MAX_RAD`."""
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return np.asarray(pin.exp3(axis * rng.uniform(0.0, TURN_MAX_RAD)))


def connect(url: str, arms: Sequence[str]) -> WireClient:
    client = WireClient(url).connect()
    names = [f"/{a}/{n}" for a in arms for n in ("target", "tool_tip")]
    if not client.wait_for(lambda c: all(n in c.positions for n in names), CONNECT_TIMEOUT_S):
        client.close()
        raise RuntimeError("a client did not receive the scene in time")
    return client
