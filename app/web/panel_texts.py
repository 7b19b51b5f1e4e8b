"""What the panel writes as text: the Help and View tabs' texts, the status line, the
run state, the Arms table and the Rates section (pure functions of a snapshot; the
panel writes them when they change)."""

from __future__ import annotations

import html
import math
from collections.abc import Callable, Sequence
from typing import Any

from app.colours import arm_colour
from app.runtime.snapshot import Snapshot
from app.web.panel_common import PublisherStats
from app.web.status import Status

HELP_MD = """**Mouse**: left-drag orbits, right-drag (or Shift + left) pans, the wheel zooms.
**Gizmos**: drag an arrow to move along it, a ring to turn. Each tool's target is
labelled and has a dot in the arm's colour; the obstacles' gizmos are labelled too.
*Tools* tab: make one handle the only active one, draw the gizmos in the tool's,
the world's or the endoscope camera's frame (the Endoscope view picks the camera's),
scale hand motion (1:1 to 1:5),
release a tool's clutch to reposition its gizmo without moving the target, snap a
target to its tip, send it home or type a pose.

**Colours**: each arm has its own (panel and plots alike); the red body is an
obstacle; the line between the nearest points of a pair appears within the
activation distance, green (beta 0) -> yellow -> red (beta 1, at the safety
distance), with its distance in mm; the thin line in the arm's colour is the tip's
actual path, the scripted (desired) path is drawn beside it.

**Status**: green tracking, blue avoiding (pair and distance), amber unreachable
(what blocks it), red contact or a failed solve, grey disconnected.

**Without a GPU** (the browser draws WebGL in software) the page is drawn plainly:
no reflections, no shadows, no abdominal wall, so that it still updates several
times a second."""
VIEW_HELP = ("*Focus* frames the site; *Endoscope* looks through the laparoscope (and "
             "puts the gizmos in its frame); *Endoscope picture* shows what it sees in the "
             "canvas' lower left corner. Its "
             "frustum (labelled *endoscope view*) is drawn where an arm holds the "
             "endoscope, elsewhere on demand. Each browser tab keeps its own view, also "
             "over a reload of the same scenario.")


STATUS_COLOURS = {"ok": "#1f7a3a", "info": "#1d5fa8", "warning": "#a86100", "error": "#b3261e"}
STATUS_HEIGHT_EM = 4.2
"""The status line's fixed height [em] (three lines of text): the panel never moves."""


def status_html(status: Status, beat: int) -> str:
    """The status line: fixed height (:data:`STATUS_HEIGHT_EM`), its state in
    ``data-state`` and the heartbeat ``beat`` the page watches in ``data-beat``."""
    colour = STATUS_COLOURS[status.level]
    return (f'<div id="hqp-status" data-state="{status.state}" data-beat="{beat}" '
            f'style="padding:6px 10px;border-radius:6px;background:{colour};color:white;'
            f"font-size:max(12px,0.9em);height:{STATUS_HEIGHT_EM}em;box-sizing:border-box;"
            f"overflow:hidden;display:-webkit-box;-webkit-line-clamp:3;"
            f'-webkit-box-orient:vertical;line-height:1.25em" '
            f'title="{html.escape(status.text)}">'
            f"{html.escape(status.text)}</div>")


def run_html(state: str, detail: str) -> str:
    """The run state under Play / Pause / Reset (its state in ``data-state``)."""
    icon = {"Playing": "&#9654;", "Paused": "&#10074;&#10074;", "Ended": "&#9632;",
            "Looping": "&#8635;"}.get(state, "")
    return (f'<div id="hqp-run" data-state="{state.lower()}" style="font-size:0.9em;'
            f'height:1.6em;white-space:nowrap;overflow:hidden"><b>{icon} {state}</b>'
            f" &nbsp;{html.escape(detail)}</div>")


def arms_table(snap: Snapshot, holders: Sequence[int | None]) -> str:
    """The Arms section: per arm its errors, manipulability, beta, distance, insertion,
    what drives its target, the endoscope holder's view and who holds each tool."""
    names = [f"{a.name} ({arm_colour(i).name})" for i, a in enumerate(snap.scene.arms)]
    rows = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]

    def row(label: str, fmt: Callable[[Any], str]) -> None:
        rows.append(f"| {label} | " + " | ".join(fmt(a) for a in snap.arms) + " |")

    row("EE error", lambda a: f"{a.ee_pos_error_m * 1e3:.3f} mm, "
                              f"{math.degrees(a.ee_rot_error_rad):.2f} deg")
    row("RCM error", lambda a: f"{a.rcm_error_m * 1e6:.2f} \u00b5m")
    row("manipulability", lambda a: f"{a.manipulability:.4f}")
    row("beta", lambda a: f"{a.beta:.2f}")
    row("min distance", lambda a: "-" if not math.isfinite(a.min_distance_m)
        else f"{a.min_distance_m * 1e3:.1f} mm")
    t = snap.scene.scenario.tasks
    row("insertion", lambda a: "-" if not math.isfinite(a.insertion_m)
        else f"{a.insertion_m * 1e3:.1f} mm ({t.shaft_trocar_min_m * 1e3:.0f}-"
             f"{t.shaft_trocar_max_m * 1e3:.0f})")
    row("target", lambda a: "gizmo" if a.user_target else "scenario")
    for cam in snap.cameras:
        # The endoscope holder: both tips in view?, the angle to each, the distance.
        config = next((c for c in snap.scene.controller.cameras if c.arm == cam.arm), None)
        names_followed = ([snap.scene.arms[i].name for i in config.follow]
                          if config is not None else [])
        angles = ", ".join(f"{n} {math.degrees(a):.0f} deg"
                           for n, a in zip(names_followed, cam.tip_angles_rad, strict=False))
        rows.append(f"| camera ({snap.scene.arms[cam.arm].name}) | "
                    + ("tips in view" if cam.in_view else "**a tip is out of view**")
                    + f"; {angles}; working distance {cam.distance_m * 1e3:.0f} mm |")
    rows.append("| operator | " + " | ".join(
        "free" if c is None else f"client {c}" for c in holders) + " |")
    return "\n".join(rows)


def rates_text(snap: Snapshot, pub: PublisherStats) -> str:
    """The Rates section: the control loop's achieved rate and the publisher's."""
    st = snap.stats
    pct = 100.0 * st.achieved_hz / st.target_hz if st.target_hz else 0.0
    if snap.playing:
        head = (f"**Control loop**: **{st.achieved_hz:.1f} Hz** of {st.target_hz:.0f} Hz "
                f"({pct:.1f} %), real-time factor **{st.realtime_factor:.3f}**")
    else:
        head = (f"**Control loop**: paused (no cycles run; {st.target_hz:.0f} Hz when "
                "playing)")
    lines = [head,
             f"**Scene publisher**: {pub.rate_hz:.1f} Hz, **{pub.clients} client(s)**"]
    return "  \n".join(lines)


def internals_text(snap: Snapshot, pub: PublisherStats) -> str:
    """The folded *Loop internals*: step costs, overruns, wake-ups, failed solves."""
    st = snap.stats
    over = 100.0 * st.overruns / st.cycles if st.cycles else 0.0
    internals = [
        f"step {st.step_ms_mean:.3f} ms mean, {st.step_ms_max:.3f} ms max; "
        f"cycle work {st.cycle_ms_mean:.3f} ms",
        f"overruns {st.overrun_pct_window:.1f} % (last s), {st.overruns} in all "
        f"({over:.1f} %), dropped slots {st.dropped}",
        f"worst wake-up {st.wake_late_ms_max:.2f} ms late (last s), "
        f"failed solves {st.failed_solves}",
        f"publisher {pub.frame_ms:.2f} ms/frame, {pub.writes:.0f} writes/frame",
        f"t = {snap.sim_time_s:.2f} s simulated, cycle {snap.cycle}",
    ]
    return "  \n".join(internals)
