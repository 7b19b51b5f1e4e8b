"""The status line: what the user must know now, most important first.

A target is reported *unreachable* when its tip error stays above
:data:`REACH_TOL_M` (or :data:`REACH_TOL_RAD`) without shrinking over
:data:`REACH_WINDOW_S` of simulated time: the hierarchy is then following it as
closely as the RCM and the joint limits allow, and the remaining error is shown.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal, NamedTuple

from app.runtime.snapshot import Snapshot

REACH_TOL_M = 1e-3
"""Tip position error above which a settled target counts as unreachable [m]."""
REACH_TOL_RAD = math.radians(1.0)
"""Tip orientation error above which a settled target counts as unreachable [rad]."""
REACH_WINDOW_S = 0.5
"""Simulated time over which the error must have stopped shrinking [s]."""
REACH_PROGRESS = 0.02
"""Relative decrease over the window below which the error counts as settled."""

Level = Literal["ok", "info", "warning", "error"]


class Status(NamedTuple):
    """One status line: its severity, its text and its state's name (``tracking``,
    ``avoiding``, ``unreachable``, ``contact``, ``failed``, ``paused``, ``ended``,
    ``notice``, ``loading``; the page adds ``disconnected``)."""

    level: Level
    text: str
    state: str = ""


JOINT_LIMIT_NEAR_RAD = 2e-3
"""A joint this close to a limit counts as blocking an unreachable target [rad]."""


def _blocker(snap: Snapshot, i: int) -> str:
    """The priority that holds arm ``i`` off its target: its joint limits when a driven
    joint sits at one, otherwise the RCM (the trocar) and the insertion limits."""
    arm, q = snap.scene.arms[i], snap.arms[i].q
    n = getattr(arm, "n_driven", len(q))
    at_limit = [k for k in range(min(n, len(q)))
                if q[k] - arm.q_lower[k] < JOINT_LIMIT_NEAR_RAD
                or arm.q_upper[k] - q[k] < JOINT_LIMIT_NEAR_RAD]
    if at_limit:
        label = getattr(arm, "driven_joint_label", lambda k: f"joint {k + 1}")
        return "joint limits have priority (" + ", ".join(label(k) for k in at_limit) + ")"
    return "the RCM and insertion limits have priority"


AVOID_MEMORY_S = 1.0
"""An arm that avoided (beta > 0) within this much simulated time is reported as
avoiding, not as unreachable [s]: beta falls to 0 for a cycle whenever the tool has
been pushed just out of the activation distance."""
PAIR_HYSTERESIS_M = 1e-3
"""The AVOIDING line keeps the pair it named unless another is nearer by this [m]
(two pairs a fraction of a millimetre apart made it flip every few seconds)."""


class ReachMonitor:
    """Tells, per arm, whether the tip error has settled above tolerance (and the arm
    has not been avoiding an obstacle meanwhile: see :data:`AVOID_MEMORY_S`)."""

    def __init__(self) -> None:
        self._samples: list[deque[tuple[float, float, float]]] = []
        self._key: tuple[int, int] = (-1, -1)
        self._avoided_at: list[float] = []
        self.shown_pair = ""
        """The pair the last AVOIDING line named (for :data:`PAIR_HYSTERESIS_M`)."""

    def update(self, snap: Snapshot) -> list[bool]:
        """Feed one snapshot; returns per arm whether its target is unreachable."""
        key = (snap.epoch, snap.resets)
        if key != self._key or len(self._samples) != len(snap.arms):
            self._key = key
            self._samples = [deque() for _ in snap.arms]
            self._avoided_at = [-math.inf] * len(snap.arms)
        out = []
        for i, (a, samples) in enumerate(zip(snap.arms, self._samples, strict=True)):
            if a.beta > 0.0:
                self._avoided_at[i] = snap.sim_time_s
            avoiding = snap.sim_time_s - self._avoided_at[i] <= AVOID_MEMORY_S
            if not samples or snap.sim_time_s > samples[-1][0]:
                samples.append((snap.sim_time_s, a.ee_pos_error_m, a.ee_rot_error_rad))
            while len(samples) > 2 and snap.sim_time_s - samples[1][0] >= REACH_WINDOW_S:
                samples.popleft()
            t0, e0, r0 = samples[0]
            settled_window = snap.sim_time_s - t0 >= REACH_WINDOW_S
            far = a.ee_pos_error_m > REACH_TOL_M or a.ee_rot_error_rad > REACH_TOL_RAD
            stalled = (a.ee_pos_error_m > (1.0 - REACH_PROGRESS) * e0
                       or a.ee_pos_error_m <= REACH_TOL_M) and (
                a.ee_rot_error_rad > (1.0 - REACH_PROGRESS) * r0
                or a.ee_rot_error_rad <= REACH_TOL_RAD)
            out.append(settled_window and far and stalled
                       and not (avoiding and a.ee_pos_error_m > REACH_TOL_M))
        return out


def compose_status(snap: Snapshot, unreachable: list[bool], notice: str,
                   monitor: ReachMonitor | None = None) -> Status:
    """The single most important message for ``snap``.

    Order: loading, failed solve, contact below the safety distance (whatever is
    switched on), notices (rejected inputs, load errors), unreachable targets,
    active collision avoidance, paused, all well.  With ``monitor`` the AVOIDING line
    keeps naming the same pair while it stays within :data:`PAIR_HYSTERESIS_M` of
    the nearest.
    """
    names = [a.name for a in snap.scene.arms]
    if snap.loading:
        return Status("info", "Loading scenario ...", "loading")
    if not snap.ok:
        held = ("Higher levels kept" if "kept the levels above" in snap.message
                else "Arms hold still")
        return Status("error", f"FAILED SOLVE: {snap.message}. {held}.", "failed")
    safety_m = snap.settings.safety_distance_m
    contacts = [f"{name} at {a.min_distance_m * 1e3:.1f} mm" for name, a
                in zip(names, snap.arms, strict=True) if a.min_distance_m < safety_m]
    if contacts:
        damper = "" if snap.settings.collision_damper else " (velocity damper off)"
        return Status("error", f"CONTACT below the {safety_m * 1e3:.1f} mm safety distance: "
                      + "; ".join(contacts) + damper, "contact")
    if snap.notice:
        return Status("warning", snap.notice, "notice")
    if notice:
        return Status("warning", notice, "notice")
    parts = []
    for i, (name, a, bad) in enumerate(zip(names, snap.arms, unreachable, strict=True)):
        # A position held off while avoiding is "avoiding", not unreachable; an
        # orientation out of reach is the wrist's, whatever avoidance does.
        if bad and (a.beta <= 0.0 or a.ee_pos_error_m <= REACH_TOL_M):
            parts.append(f"{name} target unreachable: {a.ee_pos_error_m * 1e3:.1f} mm, "
                         f"{math.degrees(a.ee_rot_error_rad):.1f} deg remaining; "
                         + _blocker(snap, i))
    if parts:
        return Status("warning", "; ".join(parts), "unreachable")
    labels = [p.label for p in snap.scene.controller.pairs]
    pairs = sorted((float(snap.pairs.distance_m[k]), labels[k], float(b))
                   for k, b in enumerate(snap.betas) if b > 0.0 and k < len(labels))
    if pairs:
        d, label, beta = pairs[0]
        if monitor is not None:
            kept = next((p for p in pairs if p[1] == monitor.shown_pair), None)
            if kept is not None and kept[0] - d < PAIR_HYSTERESIS_M:
                d, label, beta = kept
            monitor.shown_pair = label
        more = f" (+{len(pairs) - 1} more pairs)" if len(pairs) > 1 else ""
        off = [f"{n} {a.ee_pos_error_m * 1e3:.1f} mm off its target"
               for n, a in zip(names, snap.arms, strict=True)
               if a.beta > 0.0 and a.ee_pos_error_m > REACH_TOL_M]
        return Status("info", f"AVOIDING {label.replace('|', ' / ')} at {d * 1e3:.1f} mm "
                      f"(beta {beta:.2f}){more}" + ("; " + ", ".join(off) if off else ""),
                      "avoiding")
    if not snap.playing:
        return Status("info", f"PAUSED at t = {snap.sim_time_s:.2f} s", "paused")
    return Status("ok", f"TRACKING: all targets reached (t = {snap.sim_time_s:.1f} s)",
                  "tracking")
