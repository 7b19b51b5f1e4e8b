"""The control panel: scenario picker, play/pause/reset, task switches, gains,
grasp sliders, per-arm numbers, rates and live uPlot plots.

Pure wiring: widget callbacks validate and store into the
:class:`~app.web.inputs.InputSlot`; :meth:`Panel.update` shows a snapshot.
Widgets live in ``server.gui``, so every browser tab shares them.  Values the
server writes itself (on a scenario switch) fire the callbacks with no client;
those are ignored.
"""

from __future__ import annotations

import html
import math
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import viser
import viser.uplot

from app.access import OperatorRoles
from app.colours import arm_colour
from app.web.control_loop import MAX_PLOT_ARMS, scenario_settings
from app.web.inputs import (
    InputSlot,
    InvalidInput,
    LiveSettings,
    LoadScenario,
    validate_settings,
)
from app.web.snapshot import Snapshot
from app.web.status import Status

STATUS_COLOURS = {"ok": "#1f7a3a", "info": "#1d5fa8", "warning": "#a86100", "error": "#b3261e"}
TIME_SERIES_COLOURS = ("#000000", "#56b4e9")
"""Step time and QP time (the per-arm plots use each arm's colour, :mod:`app.colours`)."""
ARM_PLOTS = {
    "ee": ("EE position error [mm]", "ee_mm"),
    "rcm": ("RCM error [um]", "rcm_um"),
    "beta": ("beta", "beta"),
    "dmin": ("Min distance [mm]", "dmin_mm"),
}
"""Per-arm plots: title and the plot-history column (one series per arm)."""


class PublisherStats(NamedTuple):
    """Rates of the scene publisher, for the panel.

    Attributes:
        rate_hz: frames published per second [Hz].
        frame_ms: mean time to publish one frame [ms].
        writes: mean node properties written per frame.
        clients: browser connections.
    """

    rate_hz: float
    frame_ms: float
    writes: float
    clients: int


def _assign(handle: Any, value: object) -> None:
    """Set a widget's value (viser's setter accepts more types than its getter returns)."""
    handle.value = value


def _finite(x: np.ndarray) -> np.ndarray:
    """No NaN or infinity leaves the server: gaps become 0."""
    return np.nan_to_num(np.asarray(x, float), nan=0.0, posinf=0.0, neginf=0.0)


def _check_slider(handle: Any) -> float:
    """A slider's value [its unit], which must be finite and within the slider's range.

    Raises:
        InvalidInput: a client sent a value no slider can produce.
    """
    value = float(handle.value)
    lo, hi = float(handle.min), float(handle.max)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InvalidInput(f"{handle.label} {value:g} outside [{lo:g}, {hi:g}]")
    return value


class Panel:
    """Builds the GUI once and refreshes it from snapshots.

    Args:
        server: the viser server.
        slot: where widget changes go.
        scenario_files: the files offered by the picker.
        on_capsules: called with the capsule checkbox value.
        current: the file running at start (the picker's first value).
    """

    def __init__(self, server: viser.ViserServer, slot: InputSlot,
                 scenario_files: Sequence[Path], on_capsules: Callable[[bool], None],
                 current: Path | None = None, roles: OperatorRoles | None = None) -> None:
        self.server = server
        self.slot = slot
        self.roles = roles if roles is not None else OperatorRoles([])
        self._files = {p.name: p for p in scenario_files}
        self._on_capsules = on_capsules
        self._shown: dict[str, str] = {}
        self._epoch = -1
        self._valid_settings: LiveSettings | None = None
        self._valid_grasp: list[float] = []
        gui = server.gui
        gui.configure_theme(control_width="medium", show_share_button=False,
                            brand_color=(40, 110, 200))
        gui.main_panel.dock_right()
        gui.add_markdown("**HQP surgical teleoperation**: drag a tool's gizmo to move it, "
                         "the red sphere's gizmo to move the obstacle.")
        self._status = gui.add_html(self._status_html(Status("info", "Starting ...")))
        with gui.add_folder("Scenario"):
            names = list(self._files)
            first = current.name if current is not None and current.name in self._files \
                else names[0]
            self._current = first
            self._picker = gui.add_dropdown("Scenario", names, initial_value=first)
            self._transport = gui.add_button_group("Run", ("Play", "Pause", "Reset"))
            self._picker.on_update(self._pick)
            self._transport.on_click(self._transport_click)
        with gui.add_folder("Tasks and gains"):
            self._manip = gui.add_checkbox("Manipulability", True)
            self._avoid = gui.add_checkbox("Collision avoidance", True,
                                           hint="the soft priority transition (beta)")
            self._damper = gui.add_checkbox("Velocity damper (hard safety)", True,
                                            hint="keeps every pair beyond the safety "
                                                 "distance, whatever avoidance says")
            self._activation = gui.add_slider("Activation [mm]", 5.0, 60.0, 0.5, 30.0)
            self._safety = gui.add_slider("Safety [mm]", 0.0, 20.0, 0.5, 5.0)
            self._capsules = gui.add_checkbox("Show capsules", False)
            for h in (self._manip, self._avoid, self._damper, self._activation, self._safety):
                h.on_update(self._settings_changed)
            self._capsules.on_update(self._capsules_changed)
        self._grasp_folder = gui.add_folder("Grasp")
        self._grasp: list[viser.GuiSliderHandle[float]] = []
        with gui.add_folder("Arms"):
            self._arms_md = gui.add_markdown("")
        with gui.add_folder("Rates"):
            self._rates_md = gui.add_markdown("")
        self._plots_folder = gui.add_folder("Plots")
        self._plots: dict[str, viser.GuiUplotHandle] = {}
        self._plot_arms: tuple[str, ...] | None = None
        """Arm names the per-arm plots have series for (rebuilt when they change)."""
        self._clients_lock = threading.Lock()
        self._clients: dict[int, tuple[viser.ClientHandle, Any, Any, list[Any]]] = {}
        """Per connected client: its handle, its "Your control" folder, its status line
        and its per-tool buttons (rebuilt when the scene's tools change)."""

    # ----------------------------------------------------------- building
    def _build_plots(self, arm_names: Sequence[str]) -> None:
        """(Re)create the uPlot charts: one series per arm, in the arm's colour."""
        for h in self._plots.values():
            h.remove()
        self._plots = {}
        x = np.zeros(1)
        specs = {key: (title, [(n, arm_colour(i).hex) for i, n in enumerate(arm_names)])
                 for key, (title, _) in ARM_PLOTS.items()}
        specs["time"] = ("Step time [ms]", list(zip(("step", "qp"), TIME_SERIES_COLOURS,
                                                    strict=True)))
        with self._plots_folder:
            for key, (title, lines) in specs.items():
                series = (viser.uplot.Series(label="t [s]"),) + tuple(
                    viser.uplot.Series(label=label, stroke=colour, width=1.5)
                    for label, colour in lines)
                self._plots[key] = self.server.gui.add_uplot(
                    (x,) + tuple(np.zeros(1) for _ in lines), series, title=title,
                    scales={"x": viser.uplot.Scale(time=False, auto=True),
                            "y": viser.uplot.Scale(auto=True)},
                    legend=viser.uplot.Legend(show=True), aspect=2.2)
        self._plot_arms = tuple(arm_names)

    def configure(self, snap: Snapshot) -> None:
        """Align the widgets with a freshly (re)built scene."""
        scene = snap.scene
        if scene.scenario.source is not None and scene.scenario.source.name in self._files:
            self._current = scene.scenario.source.name
            _assign(self._picker, self._current)
        s = scenario_settings(scene.scenario)
        self._valid_settings = s
        self._show_settings(s)
        names = tuple(a.name for a in scene.arms)
        if names != self._plot_arms:
            self._build_plots(names[:MAX_PLOT_ARMS])
        for h in self._grasp:
            h.remove()
        self._grasp = []
        self._valid_grasp = []
        with self._grasp_folder:
            for i, arm in enumerate(scene.arms):
                k = arm.grasp_index
                lo, hi = float(arm.q_lower[k]), float(arm.q_upper[k])
                value = float(snap.arms[i].q[k])
                h = self.server.gui.add_slider(f"{arm.name} grasp [rad]", lo, hi, 0.01,
                                               round(value, 2))
                h.on_update(self._make_grasp_cb(i))
                self._grasp.append(h)
                self._valid_grasp.append(float(h.value))
        self._epoch = snap.epoch
        self._rebuild_tool_buttons()

    # ----------------------------------------------------------- callbacks
    async def _pick(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None:
            return
        if not self.roles.may_move_shared(event.client_id):
            _assign(self._picker, self._current)
            return
        # Only a file the picker offers is loaded: a client's value never names a path.
        path = self._files.get(str(self._picker.value))
        if path is None:
            self.slot.notify(f"scenario rejected: {str(self._picker.value)[:80]!r} "
                             f"is not one of the offered files")
            _assign(self._picker, self._current)  # every client shows the real one again
            return
        self._current = path.name
        self.slot.command(LoadScenario(path), clear_inputs=True)

    async def _transport_click(self, event: viser.GuiEvent[Any]) -> None:
        if not self.roles.may_move_shared(event.client_id):
            return
        value = str(self._transport.value)
        if value == "Play":
            self.slot.command("play")
        elif value == "Pause":
            self.slot.command("pause")
        elif value == "Reset":
            self.slot.command("reset", clear_inputs=True)

    async def _settings_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None:
            return
        if not self.roles.may_move_shared(event.client_id):
            self._show_settings(self._valid_settings)
            return
        try:
            for h in (self._activation, self._safety):
                _check_slider(h)
            settings = LiveSettings(bool(self._manip.value), bool(self._avoid.value),
                                    float(self._activation.value) * 1e-3,
                                    float(self._safety.value) * 1e-3,
                                    bool(self._damper.value))
            self.slot.set_settings(validate_settings(settings))
            self._valid_settings = settings
        except InvalidInput as exc:
            self.slot.notify(f"settings rejected: {exc}")
            self._show_settings(self._valid_settings)

    def _show_settings(self, s: LiveSettings | None) -> None:
        """Write ``s`` back into the widgets (their callbacks ignore server writes)."""
        if s is None:
            return
        _assign(self._manip, s.manipulability)
        _assign(self._avoid, s.collision_avoidance)
        _assign(self._damper, s.collision_damper)
        _assign(self._activation, round(s.activation_distance_m * 1e3, 1))
        _assign(self._safety, round(s.safety_distance_m * 1e3, 1))

    async def _capsules_changed(self, event: viser.GuiEvent[Any]) -> None:
        self._on_capsules(bool(self._capsules.value))

    def _make_grasp_cb(self, arm: int) -> Callable[[viser.GuiEvent[Any]], Any]:
        async def on_grasp(event: viser.GuiEvent[Any]) -> None:
            if event.client_id is None:
                return
            handle = event.target
            if not self.roles.may_move_tool(arm, event.client_id):
                if arm < len(self._valid_grasp):
                    _assign(handle, self._valid_grasp[arm])
                return
            try:
                value = _check_slider(handle)
            except InvalidInput as exc:
                self.slot.notify(f"grasp rejected: {exc}")
                if arm < len(self._valid_grasp):
                    _assign(handle, self._valid_grasp[arm])
                return
            if arm < len(self._valid_grasp):
                self._valid_grasp[arm] = value
            self.slot.set_grasp(arm, value)
        return on_grasp

    def add_client_controls(self, client: viser.ClientHandle) -> None:
        """This client's own controls: who it is, the access code (when one is set),
        and per tool "Take over" / "Release" (:mod:`app.access`)."""
        roles, cid = self.roles, client.client_id
        # Below the shared panel, folded unless a code is needed: the status line and
        # the scene controls stay where a newcomer looks first.
        with client.gui.add_folder("Your control", order=1000.0,
                                   expand_by_default=roles.access_code is not None) as folder:
            who = client.gui.add_markdown(f"You are **client {cid}**" + (
                "; enter the access code to take control." if not roles.authorized(cid)
                else "."))
            if roles.access_code is not None:
                code = client.gui.add_text("Access code", "")
                enter = client.gui.add_button("Enter code")

                @enter.on_click
                async def _(event: viser.GuiEvent[Any]) -> None:
                    ok, message = roles.enter_code(cid, str(code.value))
                    _assign(code, "")
                    who.content = f"You are **client {cid}**: {message}."
                    if not ok:
                        print(f"access: client {cid}: {message}", file=sys.stderr, flush=True)

        with self._clients_lock:
            self._clients[cid] = (client, folder, who, [])
            self._build_tool_buttons(cid)

    def remove_client(self, client: viser.ClientHandle) -> None:
        """Forget a disconnected client's controls."""
        with self._clients_lock:
            self._clients.pop(client.client_id, None)

    def _rebuild_tool_buttons(self) -> None:
        """Every client's tool buttons, for the tools of the running scene."""
        with self._clients_lock:
            for cid in list(self._clients):
                self._build_tool_buttons(cid)

    def _build_tool_buttons(self, cid: int) -> None:
        """A client's "Take over <tool>" / "Release <tool>" buttons, one pair per tool of
        the running scene (rebuilt on a scenario switch, whatever its number of arms).
        The caller holds ``_clients_lock``."""
        entry = self._clients.get(cid)
        if entry is None:
            return
        client, folder, who, buttons = entry
        for b in buttons:
            b.remove()
        buttons.clear()
        with folder:
            for tool, name in enumerate(self.roles.tools):
                take = client.gui.add_button(f"Take over {name}")
                free = client.gui.add_button(f"Release {name}")
                take.on_click(self._make_take(tool, cid, who))
                free.on_click(self._make_release(tool, cid, who))
                buttons += [take, free]

    def _make_take(self, tool: int, cid: int, who: Any) -> Callable[[Any], Any]:
        async def on_click(event: viser.GuiEvent[Any]) -> None:
            _, message = self.roles.take_over(tool, cid)
            who.content = f"You are **client {cid}**: {message}."
            while self.roles.notices:
                self.slot.notify(self.roles.notices.popleft())
        return on_click

    def _make_release(self, tool: int, cid: int, who: Any) -> Callable[[Any], Any]:
        async def on_click(event: viser.GuiEvent[Any]) -> None:
            name = self.roles.tools[tool] if tool < len(self.roles.tools) else "?"
            done = self.roles.release(tool, cid)
            who.content = (f"You are **client {cid}**: "
                           + (f"released {name}." if done else f"you do not hold {name}."))
        return on_click

    # ------------------------------------------------------------- showing
    @staticmethod
    def _status_html(status: Status) -> str:
        colour = STATUS_COLOURS[status.level]
        return (f'<div id="hqp-status" style="padding:6px 10px;border-radius:6px;'
                f'background:{colour};color:white;font-size:0.9em">'
                f"{html.escape(status.text)}</div>")

    def _set(self, key: str, handle: Any, text: str) -> None:
        if self._shown.get(key) != text:
            self._shown[key] = text
            handle.content = text

    def update_status(self, status: Status) -> None:
        """Show the status line (written only when it changes)."""
        self._set("status", self._status, self._status_html(status))

    def update_numbers(self, snap: Snapshot, pub: PublisherStats) -> None:
        """Per-arm numbers and the loop and publisher rates."""
        if snap.epoch != self._epoch:
            self.configure(snap)
        names = [f"{a.name} ({arm_colour(i).name})" for i, a in enumerate(snap.scene.arms)]
        rows = ["| | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]

        def row(label: str, fmt: Callable[[Any], str]) -> None:
            rows.append(f"| {label} | " + " | ".join(fmt(a) for a in snap.arms) + " |")

        row("EE error", lambda a: f"{a.ee_pos_error_m * 1e3:.3f} mm, "
                                  f"{math.degrees(a.ee_rot_error_rad):.2f} deg")
        row("RCM error", lambda a: f"{a.rcm_error_m * 1e6:.2f} um")
        row("manipulability", lambda a: f"{a.manipulability:.4f}")
        row("beta", lambda a: f"{a.beta:.2f}")
        row("min distance", lambda a: "-" if not math.isfinite(a.min_distance_m)
            else f"{a.min_distance_m * 1e3:.1f} mm")
        row("target", lambda a: "gizmo" if a.user_target else "scenario")
        holders = self.roles.holders()
        rows.append("| operator | " + " | ".join(
            "free" if c is None else f"client {c}" for c in holders) + " |")
        self._set("arms", self._arms_md, "\n".join(rows))
        st = snap.stats
        pct = 100.0 * st.achieved_hz / st.target_hz if st.target_hz else 0.0
        over = 100.0 * st.overruns / st.cycles if st.cycles else 0.0
        state = "running" if snap.playing else "paused"
        lines = [
            f"**Control loop** ({state}): **{st.achieved_hz:.1f} Hz** of {st.target_hz:.0f} Hz "
            f"({pct:.1f} %), real-time factor {st.realtime_factor:.3f}",
            f"step {st.step_ms_mean:.3f} ms mean, {st.step_ms_max:.3f} ms max; "
            f"cycle work {st.cycle_ms_mean:.3f} ms",
            f"overruns {st.overrun_pct_window:.1f} % (last s), {st.overruns} in all "
            f"({over:.1f} %), dropped slots {st.dropped}",
            f"worst wake-up {st.wake_late_ms_max:.2f} ms late (last s), "
            f"failed solves {st.failed_solves}",
            f"**Scene publisher**: {pub.rate_hz:.1f} Hz, {pub.frame_ms:.2f} ms/frame, "
            f"{pub.writes:.0f} writes/frame, **{pub.clients} client(s)**",
            f"t = {snap.sim_time_s:.2f} s simulated, cycle {snap.cycle}",
        ]
        self._set("rates", self._rates_md, "  \n".join(lines))

    def update_plots(self, history: dict[str, np.ndarray], n_arms: int) -> None:
        """Refresh the uPlot charts from the loop's plot history."""
        t = history["t_s"]
        if t.size < 2:
            return
        if self._plot_arms is None or len(self._plot_arms) != min(n_arms, MAX_PLOT_ARMS):
            return  # the plots of a new scene are not built yet (configure)
        t = _finite(t)
        for key, (_, col) in ARM_PLOTS.items():
            ys = [_finite(history[f"{col}_{i}"]) for i in range(len(self._plot_arms))]
            self._plots[key].data = (t, *ys)
        self._plots["time"].data = (t, _finite(history["step_ms"]), _finite(history["qp_ms"]))
