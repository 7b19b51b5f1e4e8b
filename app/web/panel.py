"""The control panel: scenario picker, play/pause/reset, task switches, gains,
grasp sliders, per-arm numbers, rates and live uPlot plots.

Pure wiring: widget callbacks validate and store into the
:class:`~app.runtime.inputs.InputSlot`; :meth:`Panel.update` shows a snapshot.
Widgets live in ``server.gui``, so every browser tab shares them.  Values the
server writes itself (on a scenario switch) fire the callbacks with no client;
those are ignored.
"""

from __future__ import annotations

import html
import math
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import tomllib
import viser
import viser.uplot

from app.colours import arm_colour
from app.runtime.control_loop import MAX_PLOT_ARMS, scenario_settings
from app.runtime.inputs import (
    InputSlot,
    InvalidInput,
    LiveSettings,
    LoadScenario,
    validate_pose,
    validate_settings,
)
from app.runtime.snapshot import Snapshot
from app.scenario.spec import CircleTarget
from app.scenario.trajectory import rotation_from_rpy
from app.web.access import OperatorRoles
from app.web.scene import MOTION_SCALES, SceneView
from app.web.status import Status
from app.web.view import HEARTBEAT_PERIOD_S, PAGE_TITLE, CameraDirector

STATUS_COLOURS = {"ok": "#1f7a3a", "info": "#1d5fa8", "warning": "#a86100", "error": "#b3261e"}
STATUS_HEIGHT_EM = 4.2
"""The status line's fixed height [em] (three lines of text): the panel never moves."""
BENCH_PREFIX = "bench_"
"""Scenario files named so are benchmark scenes, not offered by the picker."""
HELP_MD = """**Mouse**: left-drag orbits, right-drag (or Shift + left) pans, the wheel zooms.
**Gizmos**: drag an arrow to move along it, a ring to turn. Each tool's target is
labelled and has a dot in the arm's colour; the obstacles' gizmos are labelled too.
*Tools* tab: make one handle the only active one, scale hand motion (1:1 to 1:5),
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
VIEW_HELP = ("*Focus* frames the site; *Endoscope* looks through the laparoscope. Its "
             "frustum (labelled *endoscope view*) is drawn where an arm holds the "
             "endoscope, elsewhere on demand. Each browser tab keeps its own view, also "
             "over a reload of the same scenario.")
TIME_SERIES_COLOURS = ("#d55e00", "#56b4e9")
"""Step time and QP time (the per-arm plots use each arm's colour, :mod:`app.colours`):
neither is black or grey, the colours of the axes and the grid."""
SERIES_STYLES: tuple[tuple[float, tuple[float, ...]], ...] = (
    (2.5, ()), (2.0, (8.0, 8.0)), (2.0, (4.0, 12.0)), (2.0, (2.0, 14.0)))
"""Line width [px] and dash pattern [px] of a plot's first, second, ... series.

Series are drawn in order, each over the ones before: two arms with the same values
(a mirror-symmetric scene: every plot of teleop and case 4) drew the first arm's
line entirely under the second's, and its colour appeared nowhere.  The first series
is solid and the wider, each later one dashed with shorter dashes, so every series
shows in the gaps of those drawn over it."""
PLOT_BELOW = 0.06
"""The y axis starts this fraction of its span below 0 [1]: a series at 0 (a
tracking error at rest, beta without obstacles) is drawn whole, not half cut off by
the plot's lower edge where it also lies on the axis line."""
PLOT_PADDING_PX = (10, 24, 0, 0)
"""uPlot padding (top, right, bottom, left) [px]: the top tick label is not cut by
the title."""
ARM_PLOTS = {
    "ee": ("EE position error [mm]", "ee_mm"),
    "rcm": ("RCM error [\u00b5m]", "rcm_um"),
    "beta": ("beta", "beta"),
    "dmin": ("Min distance [mm]", "dmin_mm"),
}
PLOT_UNITS = {"ee": "mm", "rcm": "\u00b5m", "beta": "", "dmin": "mm", "time": "ms"}
PLOT_FLOOR = {"ee": 0.01, "rcm": 1.0, "beta": 1.0, "dmin": 10.0, "time": 1.0}
"""Smallest upper end of each plot's y axis [its unit]: round-off never fills the axis."""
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


WHO_MESSAGE_S = 5.0
"""How long a client's own line shows its last action's answer before what it holds [s]."""
ENTRY_DIGITS_MM = 2
"""Decimals of the target position fields [mm]."""
ENTRY_DIGITS_DEG = 1
"""Decimals of the target rotation fields [deg]."""
ENTRY_TOL = 1e-6
"""A target field differs from what it showed by more than this [mm or deg]: typed."""


def _same(value: object, shown: Sequence[float]) -> bool:
    """Whether a vector field still holds ``shown`` (within :data:`ENTRY_TOL`)."""
    try:
        v = np.array(value, float)
    except (TypeError, ValueError):
        return False
    return v.shape == (len(shown),) and bool(np.all(np.abs(v - np.array(shown)) <= ENTRY_TOL))


def rpy_of_wxyz(wxyz: Sequence[float] | np.ndarray) -> np.ndarray:
    """Roll, pitch, yaw [rad] of a unit quaternion (w, x, y, z)."""
    import pinocchio as pin

    return np.asarray(pin.rpy.matrixToRpy(rotation_of_wxyz(wxyz)), float)


def rotation_of_wxyz(wxyz: Sequence[float] | np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z)."""
    import pinocchio as pin

    w, x, y, z = (float(v) for v in wxyz)
    return np.asarray(pin.Quaternion(w, x, y, z).normalized().toRotationMatrix(), float)


def remote_address(server: viser.ViserServer, client_id: int) -> str:
    """The IP address a client's websocket comes from (``"unknown"`` if viser does
    not say; such clients then share one limit).  Read from viser's connection
    table (a private attribute, as the pinned viser version has it)."""
    ws = getattr(server, "_websock_server", None)
    conn = getattr(ws, "_live_connections", {}).get(client_id)
    addr = getattr(conn, "remote_address", None)
    return str(addr[0]) if addr else "unknown"


def _finite(x: np.ndarray) -> np.ndarray:
    """No NaN or infinity leaves the server: gaps become 0."""
    return np.nan_to_num(np.asarray(x, float), nan=0.0, posinf=0.0, neginf=0.0)


def nice_upper(value: float) -> float:
    """The smallest of 1, 2, 5 times a power of ten at or above ``1.05 value`` (> 0)."""
    v = max(float(value), 1e-12) * 1.05
    k = math.floor(math.log10(v))
    for m in (1.0, 2.0, 5.0, 10.0):
        if m * 10.0 ** k >= v:
            return m * 10.0 ** k
    return 10.0 ** (k + 1)


def series_style(k: int, label: str, colour: str) -> viser.uplot.Series:
    """The ``k``-th y series of a plot in ``colour`` (:data:`SERIES_STYLES`)."""
    width, dash = SERIES_STYLES[min(k, len(SERIES_STYLES) - 1)]
    series = viser.uplot.Series(label=label, stroke=colour, width=width)
    if dash:
        series["dash"] = dash
    return series


def plot_range(top: float) -> tuple[float, float]:
    """A plot's y range for data in ``[0, top]``: from :data:`PLOT_BELOW` of the span
    below 0 up to ``top``."""
    return (-PLOT_BELOW * top / (1.0 - PLOT_BELOW), top)


def scenario_titles(files: Sequence[Path]) -> dict[str, Path]:
    """Picker entries: each file's ``[scenario] name`` (its stem if it has none or the
    name is taken) -> the file; benchmark files (:data:`BENCH_PREFIX`) left out."""
    out: dict[str, Path] = {}
    for path in files:
        if path.name.startswith(BENCH_PREFIX):
            continue
        try:
            with path.open("rb") as f:
                title = str(tomllib.load(f).get("scenario", {}).get("name", "")).strip()
        except (OSError, tomllib.TOMLDecodeError):
            title = ""
        if not title or title in out:
            title = f"{title} ({path.stem})" if title else path.stem
        out[title] = path
    return out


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
        self._entry_shown: tuple[int, tuple[float, ...], tuple[float, ...]] | None = None
        """What the target fields last showed: arm, position [mm], rpy [deg]."""
        gui = server.gui
        gui.configure_theme(control_width="medium", show_share_button=False,
                            brand_color=(40, 110, 200))
        gui.main_panel.dock_right()
        gui.set_panel_label(PAGE_TITLE)
        self._status = gui.add_html(self._status_html(self._status_now))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Control"):
            names = list(self._files)
            by_file = {p.name: t for t, p in self._files.items()}
            first = by_file.get(current.name, names[0]) if current is not None else names[0]
            self._current = first
            self._picker = gui.add_dropdown("Scenario", names, initial_value=first)
            self._about = gui.add_markdown("")
            self._transport = gui.add_button_group("Run", ("Play", "Pause", "Reset"))
            self._run_state_handle = gui.add_html(self._run_html("Starting", ""))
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
        with tabs.add_tab("Tools"):
            self._build_tools_tab()
        with tabs.add_tab("View"):
            self._views = gui.add_button_group("Camera", ("Focus", "Front", "Top", "Endoscope"))
            self._views.on_click(self._view_click)
            self._frustum = gui.add_checkbox("Show endoscope frustum", False,
                                             hint="the pyramid the Endoscope view sees")
            self._frustum.on_update(self._frustum_changed)
            self._along_folder = gui.add_folder("Along a tool")
            self._along: Any = None
            gui.add_markdown(VIEW_HELP)
        self._plots_folder = tabs.add_tab("Plots")
        with tabs.add_tab("Help"):
            gui.add_markdown(HELP_MD)
        self._plots: dict[str, viser.GuiUplotHandle] = {}
        self._plot_values: dict[str, Any] = {}
        """Per plot: the line above it with its series' newest values."""
        self._plot_colours: dict[str, list[str]] = {}
        self._plot_arms: tuple[str, ...] | None = None
        """Arm names the per-arm plots have series for (rebuilt when they change)."""
        self._clients_lock = threading.RLock()
        self._said: dict[int, tuple[str, float, tuple[str, ...]]] = {}
        """Per client: its last action's answer, when [s, monotonic] and what it held
        then."""
        self._who_shown: dict[int, str] = {}
        self._clients: dict[int, tuple[viser.ClientHandle, Any, Any, list[Any]]] = {}
        """Per connected client: its handle, its "Your control" folder, its status line
        and its per-tool buttons (rebuilt when the scene's tools change)."""

    def _build_tools_tab(self) -> None:
        gui = self.server.gui
        self._active = gui.add_dropdown("Active handle", ("all",), initial_value="all",
                                        hint="only this gizmo is shown and can be grabbed")
        self._scale = gui.add_dropdown("Motion scale", tuple(MOTION_SCALES), initial_value="1:1",
                                       hint="hand : tip motion of every tool gizmo")
        self._clutch_folder = gui.add_folder("Clutch (engaged: the gizmo moves the target)")
        self._clutches: list[Any] = []
        with gui.add_folder("Target of a tool"):
            self._tool = gui.add_dropdown("Tool", ("-",), initial_value="-")
            self._recover = gui.add_button_group("Recover", ("Snap target to tip", "Home"))
            with gui.add_form(None) as form:
                self._entry_pos = gui.add_vector3("Position [mm]", (0.0, 0.0, 0.0), step=0.5)
                self._entry_rpy = gui.add_vector3("Rotation rpy [deg]", (0.0, 0.0, 0.0),
                                                  step=1.0)
                enter = gui.add_button("Apply target")
            # Shown to the resolution the fields are filled with (0.01 mm, 0.1 deg): a
            # page sends back what it shows, so an untouched field must show it whole.
            self._entry_pos.precision = ENTRY_DIGITS_MM
            self._entry_rpy.precision = ENTRY_DIGITS_DEG
            self._entry = form
        self._active.on_update(self._active_changed)
        self._scale.on_update(self._scale_changed)
        self._tool.on_update(self._tool_changed)
        self._recover.on_click(self._recover_click)
        form.on_submit(self._entry_submitted)
        enter.on_click(self._entry_submitted)

    # ----------------------------------------------------------- building
    def _build_plots(self, arm_names: Sequence[str]) -> None:
        """(Re)create the uPlot charts: one series per arm, in the arm's colour, each
        under a line with the series' newest values (:meth:`_show_plot`)."""
        for h in (*self._plots.values(), *self._plot_values.values()):
            h.remove()
        self._plots = {}
        self._plot_values = {}
        self._plot_colours = {}
        self._shown = {k: v for k, v in self._shown.items() if not k.startswith("plot-")}
        x = np.zeros(1)
        specs = {key: (title, [(n, arm_colour(i).hex) for i, n in enumerate(arm_names)])
                 for key, (title, _) in ARM_PLOTS.items()}
        specs["time"] = ("Step time [ms]", list(zip(("step", "qp"), TIME_SERIES_COLOURS,
                                                    strict=True)))
        with self._plots_folder:
            for key, (title, lines) in specs.items():
                series = (viser.uplot.Series(label="t [s]"),) + tuple(
                    series_style(k, label, colour) for k, (label, colour) in enumerate(lines))
                self._plot_colours[key] = [colour for _, colour in lines]
                self._plot_values[key] = self.server.gui.add_html("")
                top = self._plot_top(key, PLOT_FLOOR[key])
                self._shown[f"plot-range-{key}"] = str(top)
                self._plots[key] = self.server.gui.add_uplot(
                    (x,) + tuple(np.zeros(1) for _ in lines), series, title=title,
                    scales=self._plot_scales(top),
                    legend=viser.uplot.Legend(show=True, live=False), aspect=2.2,
                    padding=PLOT_PADDING_PX)
        self._plot_arms = tuple(arm_names)

    @staticmethod
    def _plot_scales(top: float) -> dict[str, viser.uplot.Scale]:
        return {"x": viser.uplot.Scale(time=False, auto=True),
                "y": viser.uplot.Scale(auto=False, range=plot_range(top))}

    @staticmethod
    def _plot_top(key: str, peak: float) -> float:
        """The upper end of a plot's y axis for data up to ``peak`` [its unit]."""
        if key == "beta":
            return 1.0 / (1.0 - PLOT_BELOW)  # beta 1 drawn whole too
        return nice_upper(max(PLOT_FLOOR[key], peak))

    def configure(self, snap: Snapshot) -> None:
        """Align the widgets with a freshly (re)built scene."""
        scene = snap.scene
        src = scene.scenario.source
        titles = {p.resolve(): t for t, p in self._files.items()}
        if src is not None and Path(src).resolve() in titles:
            self._current = titles[Path(src).resolve()]
            _assign(self._picker, self._current)
        sc = scene.scenario
        self._about.content = f"*{html.escape(sc.description)}*" if sc.description else ""
        self._ended = False
        arm_names = [a.name for a in scene.arms]
        self._active.options = ("all", *arm_names, *(o.name for o in sc.obstacles))
        _assign(self._active, "all")
        self._tool.options = tuple(arm_names)
        _assign(self._tool, arm_names[0])
        self._show_entry(0)
        for h in self._clutches:
            h.remove()
        self._clutches = []
        with self._clutch_folder:
            for i, name in enumerate(arm_names):
                c = self.server.gui.add_checkbox(f"Clutch {name}", True)
                c.on_update(self._make_clutch_cb(i))
                self._clutches.append(c)
        if self._along is not None:
            self._along.remove()
        with self._along_folder:
            self._along = self.server.gui.add_button_group("Look along", tuple(arm_names))
            self._along.on_click(self._along_click)
        if self.camera is not None:  # built before the panel is configured
            _assign(self._frustum, self.camera.frustum_visible)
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
                h.visible = hi > lo  # a laparoscope's grasp is locked: nothing to set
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
                             f"is not one of the offered scenarios")
            _assign(self._picker, self._current)  # every client shows the real one again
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
        self._commit(event.client_id, act, safe, revert_fields=False)

    async def _distances_submitted(self, event: viser.GuiEvent[Any]) -> None:
        """Enter in a distance field, leaving it, or "Apply distances": commit both."""
        if event.client_id is None:
            return
        try:
            act, safe = (_check_slider(h) * 1e-3 for h in (self._activation, self._safety))
        except InvalidInput as exc:
            self.slot.notify(f"settings rejected: {exc}")
            self._show_settings(self._valid_settings)
            return
        self._commit(event.client_id, act, safe, revert_fields=True)

    def _commit(self, client_id: int, activation_m: float, safety_m: float,
                revert_fields: bool) -> None:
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

    # ------------------------------------------------------------ tools
    def _arm_index(self, name: str) -> int:
        names = list(self.roles.tools)
        return names.index(name) if name in names else -1

    async def _active_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.view is None:
            return
        self.view.set_active(str(self._active.value))

    async def _scale_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.view is None:
            return
        scale = MOTION_SCALES.get(str(self._scale.value))
        if scale is None or not self.roles.may_move_shared(event.client_id):
            _assign(self._scale, next(k for k, v in MOTION_SCALES.items()
                                      if v == self.view.motion_scale))
            return
        self.view.set_motion_scale(scale)

    def _make_clutch_cb(self, arm: int) -> Callable[[viser.GuiEvent[Any]], Any]:
        async def on_clutch(event: viser.GuiEvent[Any]) -> None:
            if event.client_id is None or self.view is None:
                return
            handle = event.target
            if not self.roles.may_move_tool(arm, event.client_id):
                _assign(handle, self.view.clutch[arm] if arm < len(self.view.clutch) else True)
                return
            self.view.set_clutch(arm, bool(handle.value))
        return on_clutch

    def _entry_of(self, arm: int) -> tuple[tuple[float, ...], tuple[float, ...]] | None:
        """Arm ``arm``'s current target as the fields show it: position [mm] and roll,
        pitch, yaw [deg], rounded to the fields' resolution."""
        if self.view is None:
            return None
        t = self.view.target_of(arm)
        if t is None:
            return None
        rpy = rpy_of_wxyz(t[1])
        return (tuple(round(float(v) * 1e3, ENTRY_DIGITS_MM) for v in t[0]),
                tuple(round(math.degrees(float(v)), ENTRY_DIGITS_DEG) for v in rpy))

    def _show_entry(self, arm: int) -> None:
        """Fill the numeric target fields with arm ``arm``'s target [mm, deg]."""
        shown = self._entry_of(arm)
        if shown is None:
            return
        _assign(self._entry_pos, shown[0])
        _assign(self._entry_rpy, shown[1])
        self._entry_shown = (arm, *shown)

    def _refresh_entry(self) -> None:
        """Keep the target fields on the selected tool's target, whoever moved it last
        (a gizmo drag, another page, the scenario, snap or home); fields that a user
        has edited but not applied are left as typed (see :meth:`_entry_submitted`)."""
        arm = self._arm_index(str(self._tool.value))
        if arm < 0:
            return
        shown = self._entry_shown
        if shown is None or shown[0] != arm:
            self._show_entry(arm)
            return
        if not (_same(self._entry_pos.value, shown[1]) and _same(self._entry_rpy.value, shown[2])):
            return  # being edited
        now = self._entry_of(arm)
        if now is not None and (now[0], now[1]) != (shown[1], shown[2]):
            self._show_entry(arm)

    async def _tool_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None:
            return
        self._show_entry(self._arm_index(str(self._tool.value)))

    def _put(self, arm: int, client_id: int | None, position_m: np.ndarray, R: np.ndarray,
             what: str) -> None:
        """Apply a target from the panel (checked like a gizmo's)."""
        if self.view is None or arm < 0 or client_id is None:
            return
        if not self.roles.may_move_tool(arm, client_id):
            self.slot.notify(f"{what} refused: you do not hold {self.roles.tools[arm]}")
            return
        if self._snap is None:
            return
        trocar = np.asarray(self._snap.scene.scenario.arms[arm].trocar_m, float)
        import pinocchio as pin
        q = pin.Quaternion(R)
        try:
            pose = validate_pose(position_m, [q.w, q.x, q.y, q.z], trocar)
        except InvalidInput as exc:
            self.slot.notify(f"{what} rejected: {exc}")
            return
        self.view.put_target(arm, pose)
        self._show_entry(arm)

    async def _recover_click(self, event: viser.GuiEvent[Any]) -> None:
        arm = self._arm_index(str(self._tool.value))
        snap = self._snap
        if snap is None or arm < 0 or arm >= len(snap.arms):
            return
        if str(self._recover.value) == "Home":
            T = snap.scene.trajectories[arm].sample(0.0).T_world_target
            self._put(arm, event.client_id, T.translation, T.rotation, "home")
        else:
            T = snap.arms[arm].T_world_tip
            self._put(arm, event.client_id, T.translation, T.rotation, "snap to tip")

    async def _entry_submitted(self, event: viser.GuiEvent[Any]) -> None:
        """Apply the typed target: the components typed since the fields last showed the
        target replace those of the *current* target, the others are kept as they are
        now.  A field that showed an old target while the tool moved therefore never
        sends the tool back there (typing y = 5 moves the target in y only)."""
        arm = self._arm_index(str(self._tool.value))
        try:
            typed_p = np.array(self._entry_pos.value, float)
            typed_rpy = np.array(self._entry_rpy.value, float)
        except (TypeError, ValueError):
            self.slot.notify("target entry rejected: not numbers")
            return
        if (typed_p.shape != (3,) or typed_rpy.shape != (3,)
                or not np.all(np.isfinite(np.r_[typed_p, typed_rpy]))):
            self.slot.notify("target entry rejected: not 3 finite numbers each")
            return
        current = self.view.target_of(arm) if self.view is not None else None
        shown = self._entry_shown
        if current is None or shown is None or shown[0] != arm:
            self._put(arm, event.client_id, typed_p * 1e-3,
                      rotation_from_rpy(tuple(np.radians(typed_rpy))), "target entry")
            return
        p_changed = np.abs(typed_p - np.array(shown[1])) > ENTRY_TOL
        r_changed = np.abs(typed_rpy - np.array(shown[2])) > ENTRY_TOL
        if not p_changed.any() and not r_changed.any():
            return  # nothing typed (Enter, or the focus left an untouched field)
        p = np.where(p_changed, typed_p * 1e-3, current[0])
        if r_changed.any():
            rpy = np.where(r_changed, np.radians(typed_rpy), rpy_of_wxyz(current[1]))
            R = rotation_from_rpy((float(rpy[0]), float(rpy[1]), float(rpy[2])))
        else:
            R = rotation_of_wxyz(current[1])
        self._put(arm, event.client_id, p, R, "target entry")

    async def _view_click(self, event: viser.GuiEvent[Any]) -> None:
        if self.camera is not None:
            self.camera.go(event.client, str(self._views.value).lower())

    async def _frustum_changed(self, event: viser.GuiEvent[Any]) -> None:
        if event.client_id is None or self.camera is None:
            return
        self.camera.show_frustum(bool(self._frustum.value))

    async def _along_click(self, event: viser.GuiEvent[Any]) -> None:
        if self.camera is not None and self._along is not None:
            self.camera.go(event.client, f"along {self._along.value}")

    def _show_settings(self, s: LiveSettings | None) -> None:
        """Write ``s`` back into the widgets (their callbacks ignore server writes)."""
        if s is None:
            return
        _assign(self._manip, s.manipulability)
        _assign(self._avoid, s.collision_avoidance)
        _assign(self._damper, s.collision_damper)
        _assign(self._activation, round(s.activation_distance_m * 1e3, 2))
        _assign(self._safety, round(s.safety_distance_m * 1e3, 2))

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
        and per tool "Take over" / "Release" (:mod:`app.web.access`)."""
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
                    ok, message = roles.enter_code(cid, str(code.value),
                                                   remote_address(self.server, cid))
                    _assign(code, "")
                    self._say(cid, message)
                    if not ok:
                        print(f"access: client {cid}: {message}", file=sys.stderr, flush=True)

        with self._clients_lock:
            self._clients[cid] = (client, folder, who, [])
            self._build_tool_buttons(cid)

    def remove_client(self, client: viser.ClientHandle) -> None:
        """Forget a disconnected client's controls."""
        with self._clients_lock:
            self._clients.pop(client.client_id, None)
            self._said.pop(client.client_id, None)
            self._who_shown.pop(client.client_id, None)

    def _say(self, cid: int, message: str) -> None:
        """Show ``message`` in client ``cid``'s own line for :data:`WHO_MESSAGE_S`, or
        until what it holds changes, then what it holds (:meth:`_refresh_who`)."""
        held = self._held_by(cid, self.roles.holders())
        with self._clients_lock:
            self._said[cid] = (message, time.monotonic(), held)
        self._refresh_who(only=cid)

    def _held_by(self, cid: int, holders: Sequence[int | None]) -> tuple[str, ...]:
        return tuple(t for t, h in zip(self.roles.tools, holders, strict=False) if h == cid)

    def _refresh_who(self, only: int | None = None) -> None:
        """Every client's own line: who it is and what it holds now (a take-over by a
        drag, a release, the idle timeout, a scenario switch), or its last action's
        answer for a few seconds."""
        holders = self.roles.holders()
        now = time.monotonic()
        with self._clients_lock:
            entries = [(c, e[2]) for c, e in self._clients.items() if only in (None, c)]
            for cid, who in entries:
                said = self._said.get(cid)
                held = self._held_by(cid, holders)
                refused = self.roles.last_refusal(cid, WHO_MESSAGE_S)
                if said is not None and now - said[1] < WHO_MESSAGE_S and said[2] == held:
                    state = said[0]
                elif refused is not None and refused[0] not in held:
                    state = (f"{refused[0]} is held by client {refused[1]}: your drag did not "
                             f"move it (Take over {refused[0]} takes it)")
                elif not self.roles.authorized(cid):
                    state = "enter the access code to take control"
                else:
                    state = f"you hold {', '.join(held)}" if held else "you hold no tool"
                text = f"You are **client {cid}**: {state}."
                if self._who_shown.get(cid) != text:
                    self._who_shown[cid] = text
                    who.content = text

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
            self._say(cid, message)
            while self.roles.notices:
                self.slot.notify(self.roles.notices.popleft())
        return on_click

    def _make_release(self, tool: int, cid: int, who: Any) -> Callable[[Any], Any]:
        async def on_click(event: viser.GuiEvent[Any]) -> None:
            name = self.roles.tools[tool] if tool < len(self.roles.tools) else "?"
            done = self.roles.release(tool, cid)
            self._say(cid, f"released {name}" if done else f"you do not hold {name}")
        return on_click

    # ------------------------------------------------------------- showing
    def _status_html(self, status: Status) -> str:
        """The status line: fixed height (:data:`STATUS_HEIGHT_EM`), its state in
        ``data-state`` and the heartbeat the page watches in ``data-beat``."""
        colour = STATUS_COLOURS[status.level]
        return (f'<div id="hqp-status" data-state="{status.state}" data-beat="{self._beat}" '
                f'style="padding:6px 10px;border-radius:6px;background:{colour};color:white;'
                f"font-size:0.9em;height:{STATUS_HEIGHT_EM}em;box-sizing:border-box;"
                f"overflow:hidden;display:-webkit-box;-webkit-line-clamp:3;"
                f'-webkit-box-orient:vertical;line-height:1.25em" '
                f'title="{html.escape(status.text)}">'
                f"{html.escape(status.text)}</div>")

    @staticmethod
    def _run_html(state: str, detail: str) -> str:
        icon = {"Playing": "&#9654;", "Paused": "&#10074;&#10074;", "Ended": "&#9632;",
                "Looping": "&#8635;"}.get(state, "")
        return (f'<div id="hqp-run" data-state="{state.lower()}" style="font-size:0.9em;'
                f'height:1.6em;white-space:nowrap;overflow:hidden"><b>{icon} {state}</b>'
                f" &nbsp;{html.escape(detail)}</div>")

    def _set(self, key: str, handle: Any, text: str) -> None:
        if self._shown.get(key) != text:
            self._shown[key] = text
            handle.content = text

    def update_status(self, status: Status) -> None:
        """Show the status line (written when it changes, and every
        :data:`HEARTBEAT_PERIOD_S` with a new heartbeat)."""
        if self._ended and status.state in ("paused", "tracking", "avoiding"):
            snap = self._snap
            t = snap.sim_time_s if snap is not None else 0.0
            status = Status("info", f"ENDED at t = {t:.1f} s: the scripted case is over; "
                            "Reset replays it, Play continues past its end", "ended")
        now = time.monotonic()
        if now - self._beat_t >= HEARTBEAT_PERIOD_S:
            self._beat_t = now
            self._beat += 1
        self._status_now = status
        self._set("status", self._status, self._status_html(status))

    def _scripted(self, snap: Snapshot) -> bool:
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
        self._set("run", self._run_state_handle, self._run_html(state, detail))

    def update_numbers(self, snap: Snapshot, pub: PublisherStats) -> None:
        """Per-arm numbers, the run state and the loop and publisher rates."""
        if snap.epoch != self._epoch:
            self.configure(snap)
        self._snap = snap
        self._run_state(snap)
        self._refresh_entry()
        self._refresh_who()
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
        holders = self.roles.holders()
        rows.append("| operator | " + " | ".join(
            "free" if c is None else f"client {c}" for c in holders) + " |")
        self._set("arms", self._arms_md, "\n".join(rows))
        st = snap.stats
        pct = 100.0 * st.achieved_hz / st.target_hz if st.target_hz else 0.0
        over = 100.0 * st.overruns / st.cycles if st.cycles else 0.0
        if snap.playing:
            head = (f"**Control loop**: **{st.achieved_hz:.1f} Hz** of {st.target_hz:.0f} Hz "
                    f"({pct:.1f} %), real-time factor **{st.realtime_factor:.3f}**")
        else:
            head = (f"**Control loop**: paused (no cycles run; {st.target_hz:.0f} Hz when "
                    "playing)")
        lines = [head,
                 f"**Scene publisher**: {pub.rate_hz:.1f} Hz, **{pub.clients} client(s)**"]
        self._set("rates", self._rates_md, "  \n".join(lines))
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
        self._set("internals", self._internals_md, "  \n".join(internals))

    def update_plots(self, history: dict[str, np.ndarray], n_arms: int) -> None:
        """Refresh the uPlot charts from the loop's plot history."""
        t = history["t_s"]
        if t.size < 2:
            return
        if self._plot_arms is None or len(self._plot_arms) != min(n_arms, MAX_PLOT_ARMS):
            return  # the plots of a new scene are not built yet (configure)
        t = _finite(t)
        for key, (title, col) in ARM_PLOTS.items():
            ys = [_finite(history[f"{col}_{i}"]) for i in range(len(self._plot_arms))]
            self._show_plot(key, title, t, ys, list(self._plot_arms))
        self._show_plot("time", "Step time [ms]", t,
                        [_finite(history["step_ms"]), _finite(history["qp_ms"])], ["step", "qp"])

    def _show_plot(self, key: str, title: str, t: np.ndarray, ys: list[np.ndarray],
                   labels: list[str]) -> None:
        """One chart's data, the line above it with each series' newest value (the
        legend has none until hovered) and a y range from 0 that round-off cannot fill.

        Only the data changes at every refresh.  viser's uPlot component rebuilds the
        whole chart when any other option changes (title, scales); the title used to
        carry the newest values, so every chart was rebuilt at every refresh, and a
        rebuilt chart showed no x range, hence no curve, until its next rebuild (seen
        as plots without curves on a busy page, software-drawn ones above all).  The
        y range changes only when the data outgrow it or fit in a quarter of it."""
        h = self._plots[key]
        h.data = (t, *ys)
        unit = PLOT_UNITS[key]
        latest = " &nbsp; ".join(
            f'<span style="color:{c}">&#9632;</span> {html.escape(n)} '
            f"<b>{float(y[-1]):.3g}</b>{(' ' + unit) if unit else ''}"
            for n, y, c in zip(labels, ys, self._plot_colours[key], strict=True) if y.size)
        self._set(f"plot-values-{key}", self._plot_values[key],
                  f'<div class="hqp-plot-values" data-plot="{key}" style="font-size:0.85em;'
                  f'white-space:nowrap;overflow:hidden;text-overflow:ellipsis">{latest}</div>')
        peak = max([0.0] + [float(np.max(y)) for y in ys if y.size])
        shown = float(self._shown.get(f"plot-range-{key}", "0") or 0.0)
        top = self._plot_top(key, peak)
        if shown > 0.0 and 1.05 * peak <= shown and top > shown / 4.0:
            return  # still fits and does not fit in a quarter: keep the range
        if self._shown.get(f"plot-range-{key}") != str(top):
            self._shown[f"plot-range-{key}"] = str(top)
            h.scales = self._plot_scales(top)
