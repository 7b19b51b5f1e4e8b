"""The control panel: scenario picker, play/pause/reset, task switches, gains,
grasp sliders, per-arm numbers, rates and live uPlot plots.

Pure wiring: widget callbacks validate and store into the
:class:`~app.runtime.inputs.InputSlot`; :meth:`Panel.update_numbers` and
:meth:`Panel.update_status` show a snapshot.  Widgets live in ``server.gui``, so every
browser tab shares them.  Values the server writes itself (on a scenario switch) fire
the callbacks with no client; those are ignored.

This module builds the panel and its Control tab; the others are
:mod:`app.web.panel_tools` (Tools), :mod:`app.web.panel_view` (View),
:mod:`app.web.panel_plots` (Plots), :mod:`app.web.panel_clients` (each client's "Your
control"), with the texts in :mod:`app.web.panel_texts` and shared helpers in
:mod:`app.web.panel_common`.
"""

from __future__ import annotations

import html
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import viser

from app.runtime.control_loop import MAX_PLOT_ARMS, scenario_settings
from app.runtime.inputs import (
    InputSlot,
    InvalidInput,
    LiveSettings,
    LoadScenario,
    validate_settings,
)
from app.runtime.snapshot import Snapshot
from app.scenario.spec import CircleTarget
from app.web.access import OperatorRoles
from app.web.panel_clients import ClientControls
from app.web.panel_common import PublisherStats, assign, check_slider, scenario_titles
from app.web.panel_plots import PlotsTab
from app.web.panel_texts import (
    HELP_MD,
    arms_table,
    internals_text,
    rates_text,
    run_html,
    status_html,
)
from app.web.panel_tools import ToolsTab
from app.web.panel_view import ViewTab
from app.web.pip import ScopePicture
from app.web.scene import SceneView
from app.web.status import Status
from app.web.view import HEARTBEAT_PERIOD_S, PAGE_TITLE, CameraDirector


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
                 current: Path | None = None, roles: OperatorRoles | None = None,
                 view: SceneView | None = None, camera: CameraDirector | None = None) -> None:
        self.server = server
        self.slot = slot
        self.roles = roles if roles is not None else OperatorRoles([])
        self.view = view
        self.camera = camera
        self._files = scenario_titles(scenario_files)
        """Picker entry (the scenario's ``[scenario] name``) -> file."""
        self._on_capsules = on_capsules
        self._shown: dict[str, str] = {}
        self._epoch = -1
        self._valid_settings: LiveSettings | None = None
        self._valid_grasp: list[float] = []
        self._ended = False
        self._snap: Snapshot | None = None
        self._beat = 0
        self._beat_t = 0.0
        self._status_now = Status("info", "Starting ...", "loading")
        self.clients = ClientControls(server, slot, self.roles)
        """Each client's own "Your control" folder."""
        gui = server.gui
        gui.configure_theme(control_width="medium", show_share_button=False,
                            brand_color=(40, 110, 200))
        gui.main_panel.dock_right()
        gui.set_panel_label(PAGE_TITLE)
        self._status = gui.add_html(status_html(self._status_now, self._beat))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Control"):
            self._build_control_tab(current)
        with tabs.add_tab("Tools"):
            self.tools = ToolsTab(server, slot, self.roles, view)
        with tabs.add_tab("View"):
            self.view_tab = ViewTab(server, self.roles, camera, self.tools)
        self.plots = PlotsTab(server, tabs.add_tab("Plots"))
        with tabs.add_tab("Help"):
            gui.add_markdown(HELP_MD)

    @property
    def pip(self) -> ScopePicture | None:
        """The endoscope's picture in the pages' corner (set by the server)."""
        return self.view_tab.pip

    @pip.setter
    def pip(self, pip: ScopePicture | None) -> None:
        self.view_tab.pip = pip

    def _build_control_tab(self, current: Path | None) -> None:
        gui = self.server.gui
        names = list(self._files)
        by_file = {p.name: t for t, p in self._files.items()}
        first = by_file.get(current.name, names[0]) if current is not None else names[0]
        self._current = first
        self._picker = gui.add_dropdown("Scenario", names, initial_value=first)
        self._about = gui.add_markdown("")
        self._transport = gui.add_button_group("Run", ("Play", "Pause", "Reset"))
        self._run_state_handle = gui.add_html(run_html("Starting", ""))
        self._loop = gui.add_checkbox("Loop scripted cases", False,
                                      hint="at the scenario's duration: start again "
                                           "(on) or pause (off)")
        self._picker.on_update(self._pick)
        self._transport.on_click(self._transport_click)
        with gui.add_folder("Tasks and distances"):
            self._manip = gui.add_checkbox("Manipulability", True)
            self._avoid = gui.add_checkbox("Collision avoidance", True,
                                           hint="the soft priority transition (beta)")
            self._damper = gui.add_checkbox("Velocity damper (hard safety)", True,
                                            hint="keeps every pair beyond the safety "
                                                 "distance, whatever avoidance says")
            with gui.add_form(None) as form:
                self._activation = gui.add_number("Activation [mm]", 30.0, min=5.0,
                                                  max=60.0, step=0.5,
                                                  hint="Enter or leaving the field applies")
                self._safety = gui.add_number("Safety [mm]", 5.0, min=0.0, max=20.0,
                                              step=0.5,
                                              hint="Enter or leaving the field applies")
                apply = gui.add_button("Apply distances")
            self._distances = form
            form.on_submit(self._distances_submitted)
            apply.on_click(self._distances_submitted)
            self._capsules = gui.add_checkbox("Show capsules", False)
            for h in (self._manip, self._avoid, self._damper):
                h.on_update(self._settings_changed)
            self._capsules.on_update(self._capsules_changed)
        self._grasp_folder = gui.add_folder("Grasp")
        self._grasp: list[viser.GuiSliderHandle[float]] = []
        with gui.add_folder("Arms"):
            self._arms_md = gui.add_markdown("")
        with gui.add_folder("Rates"):
            self._rates_md = gui.add_markdown("")
            with gui.add_folder("Loop internals", expand_by_default=False):
                self._internals_md = gui.add_markdown("")

    # ----------------------------------------------------------- building
    def configure(self, snap: Snapshot) -> None:
        """Align the widgets with a freshly (re)built scene."""
        scene = snap.scene
        src = scene.scenario.source
        titles = {p.resolve(): t for t, p in self._files.items()}
        if src is not None and Path(src).resolve() in titles:
            self._current = titles[Path(src).resolve()]
            assign(self._picker, self._current)
        sc = scene.scenario
        self._about.content = f"*{html.escape(sc.description)}*" if sc.description else ""
        self._ended = False
        arm_names = [a.name for a in scene.arms]
        self.tools.snap = snap
        steered = self.view.steered_arms() if self.view is not None else arm_names
        self.tools.configure(steered or arm_names, [o.name for o in sc.obstacles])
        self.tools.show_frame()
        self.view_tab.configure(arm_names)
        s = scenario_settings(scene.scenario)
        self._valid_settings = s
        self._show_settings(s)
        names = tuple(a.name for a in scene.arms)
        if names != self.plots.arms:
            self.plots.build(names[:MAX_PLOT_ARMS])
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
                h.visible = hi > lo  # a laparoscope's grasp is locked: nothing to set
                self._grasp.append(h)
                self._valid_grasp.append(float(h.value))
        self._epoch = snap.epoch
        self.clients.rebuild_tool_buttons()

    # ----------------------------------------------------------- callbacks
    async def _pick(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None:
            return
        if not self.roles.may_move_shared(event.client_id):
            assign(self._picker, self._current)
            return
        # Only a file the picker offers is loaded: a client's value never names a path.
        path = self._files.get(str(self._picker.value))
        if path is None:
            self.slot.notify(f"scenario rejected: {str(self._picker.value)[:80]!r} "
                             f"is not one of the offered scenarios")
            assign(self._picker, self._current)  # every client shows the real one again
            return
        self._current = str(self._picker.value)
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
        """A switch: applied at once, with the distances in force (an edit of the
        distance fields counts only once committed)."""
        if event.client_id is None:
            return
        v = self._valid_settings
        act = v.activation_distance_m if v is not None else 0.03
        safe = v.safety_distance_m if v is not None else 0.005
        self._commit(event.client_id, act, safe)

    async def _distances_submitted(self, event: viser.GuiEvent[Any]) -> None:
        """Enter in a distance field, leaving it, or "Apply distances": commit both."""
        if event.client_id is None:
            return
        try:
            act, safe = (check_slider(h) * 1e-3 for h in (self._activation, self._safety))
        except InvalidInput as exc:
            self.slot.notify(f"settings rejected: {exc}")
            self._show_settings(self._valid_settings)
            return
        self._commit(event.client_id, act, safe)

    def _commit(self, client_id: int, activation_m: float, safety_m: float) -> None:
        if not self.roles.may_move_shared(client_id):
            self._show_settings(self._valid_settings)
            return
        try:
            settings = LiveSettings(bool(self._manip.value), bool(self._avoid.value),
                                    activation_m, safety_m, bool(self._damper.value))
            self.slot.set_settings(validate_settings(settings))
            self._valid_settings = settings
        except InvalidInput as exc:
            self.slot.notify(f"settings rejected: {exc}")
            self._show_settings(self._valid_settings)

    def _show_settings(self, s: LiveSettings | None) -> None:
        """Write ``s`` back into the widgets (their callbacks ignore server writes)."""
        if s is None:
            return
        assign(self._manip, s.manipulability)
        assign(self._avoid, s.collision_avoidance)
        assign(self._damper, s.collision_damper)
        assign(self._activation, round(s.activation_distance_m * 1e3, 2))
        assign(self._safety, round(s.safety_distance_m * 1e3, 2))

    async def _capsules_changed(self, event: viser.GuiEvent[Any]) -> None:
        self._on_capsules(bool(self._capsules.value))

    def _make_grasp_cb(self, arm: int) -> Callable[[viser.GuiEvent[Any]], Any]:
        async def on_grasp(event: viser.GuiEvent[Any]) -> None:
            if event.client_id is None:
                return
            handle = event.target
            if not self.roles.may_move_tool(arm, event.client_id):
                if arm < len(self._valid_grasp):
                    assign(handle, self._valid_grasp[arm])
                return
            try:
                value = check_slider(handle)
            except InvalidInput as exc:
                self.slot.notify(f"grasp rejected: {exc}")
                if arm < len(self._valid_grasp):
                    assign(handle, self._valid_grasp[arm])
                return
            if arm < len(self._valid_grasp):
                self._valid_grasp[arm] = value
            self.slot.set_grasp(arm, value)
        return on_grasp

    # ----------------------------------------------------------- clients
    def add_client_controls(self, client: viser.ClientHandle) -> None:
        """This client's own controls (:class:`~app.web.panel_clients.ClientControls`)."""
        self.clients.add(client)

    def remove_client(self, client: viser.ClientHandle) -> None:
        """Forget a disconnected client's controls."""
        self.clients.remove(client)

    # ------------------------------------------------------------- showing
    def _set(self, key: str, handle: Any, text: str) -> None:
        if self._shown.get(key) != text:
            self._shown[key] = text
            handle.content = text

    def update_status(self, status: Status, beat: bool = False) -> None:
        """Show the status line (written when it changes, and every
        :data:`HEARTBEAT_PERIOD_S` with a new heartbeat; ``beat``: a new one now)."""
        if self._ended and status.state in ("paused", "tracking", "avoiding"):
            snap = self._snap
            t = snap.sim_time_s if snap is not None else 0.0
            status = Status("info", f"ENDED at t = {t:.1f} s: the scripted case is over; "
                            "Reset replays it, Play continues past its end", "ended")
        now = time.monotonic()
        if beat or now - self._beat_t >= HEARTBEAT_PERIOD_S:
            self._beat_t = now
            self._beat += 1
        self._status_now = status
        self._set("status", self._status, status_html(status, self._beat))

    @staticmethod
    def _scripted(snap: Snapshot) -> bool:
        """Whether the scene runs a script (a moving target or obstacle)."""
        sc = snap.scene.scenario
        return (any(isinstance(t.spec, CircleTarget) for t in snap.scene.trajectories)
                or any(o.motion != "static" for o in sc.obstacles))

    def _run_state(self, snap: Snapshot) -> None:
        """Play / pause / end state with time and duration; a scripted case pauses
        (or, with "Loop", restarts) at its duration."""
        duration = float(snap.scene.scenario.duration_s)
        scripted = self._scripted(snap)
        if snap.playing:
            self._ended = False
        if scripted and snap.playing and snap.sim_time_s >= duration and not snap.loading:
            if bool(self._loop.value):
                self.slot.command("reset")
            else:
                self._ended = True
                self.slot.command("pause")
        state = ("Ended" if self._ended else "Looping" if scripted and bool(self._loop.value)
                 and snap.playing else "Playing" if snap.playing else "Paused")
        detail = (f"t = {snap.sim_time_s:.1f} / {duration:.1f} s" if scripted
                  else f"t = {snap.sim_time_s:.1f} s")
        self._set("run", self._run_state_handle, run_html(state, detail))

    def update_numbers(self, snap: Snapshot, pub: PublisherStats) -> None:
        """Per-arm numbers, the run state and the loop and publisher rates."""
        if snap.epoch != self._epoch:
            self.configure(snap)
        self._snap = snap
        self.tools.snap = snap
        self._run_state(snap)
        self.tools.refresh_entry()
        self.clients.refresh()
        self._set("arms", self._arms_md, arms_table(snap, self.roles.holders()))
        self._set("rates", self._rates_md, rates_text(snap, pub))
        self._set("internals", self._internals_md, internals_text(snap, pub))

    def update_plots(self, history: dict[str, np.ndarray], n_arms: int) -> None:
        """Refresh the uPlot charts from the loop's plot history."""
        self.plots.update(history, n_arms)
