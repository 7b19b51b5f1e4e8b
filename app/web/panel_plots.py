"""The panel's Plots tab: live uPlot charts of the loop's plot history, one series
per arm (in the arm's colour) and the step and QP times, each under a line with its
series' newest values."""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import viser
import viser.uplot

from app.colours import arm_colour
from app.runtime.control_loop import MAX_PLOT_ARMS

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
"""Per-arm plots: title and the plot-history column (one series per arm)."""
PLOT_UNITS = {"ee": "mm", "rcm": "\u00b5m", "beta": "", "dmin": "mm", "time": "ms"}
PLOT_FLOOR = {"ee": 0.01, "rcm": 1.0, "beta": 1.0, "dmin": 10.0, "time": 1.0}
"""Smallest upper end of each plot's y axis [its unit]: round-off never fills the axis."""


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


class PlotsTab:
    """The charts in the Plots tab (built by :meth:`build`, refreshed by :meth:`update`).

    Args:
        server: the viser server (its shared ``gui``).
        folder: the tab the charts go into.
    """

    def __init__(self, server: viser.ViserServer, folder: Any) -> None:
        self.server = server
        self._folder = folder
        self._shown: dict[str, str] = {}
        self._plots: dict[str, viser.GuiUplotHandle] = {}
        self._plot_values: dict[str, Any] = {}
        """Per plot: the line above it with its series' newest values."""
        self._plot_colours: dict[str, list[str]] = {}
        self.arms: tuple[str, ...] | None = None
        """Arm names the per-arm plots have series for (rebuilt when they change)."""

    def _set(self, key: str, handle: Any, text: str) -> None:
        if self._shown.get(key) != text:
            self._shown[key] = text
            handle.content = text

    def build(self, arm_names: Sequence[str]) -> None:
        """(Re)create the uPlot charts: one series per arm, in the arm's colour, each
        under a line with the series' newest values (:meth:`_show_plot`)."""
        for h in (*self._plots.values(), *self._plot_values.values()):
            h.remove()
        self._plots = {}
        self._plot_values = {}
        self._plot_colours = {}
        self._shown = {}
        x = np.zeros(1)
        specs = {key: (title, [(n, arm_colour(i).hex) for i, n in enumerate(arm_names)])
                 for key, (title, _) in ARM_PLOTS.items()}
        specs["time"] = ("Step time [ms]", list(zip(("step", "qp"), TIME_SERIES_COLOURS,
                                                    strict=True)))
        with self._folder:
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
        self.arms = tuple(arm_names)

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

    def update(self, history: dict[str, np.ndarray], n_arms: int) -> None:
        """Refresh the uPlot charts from the loop's plot history."""
        t = history["t_s"]
        if t.size < 2:
            return
        if self.arms is None or len(self.arms) != min(n_arms, MAX_PLOT_ARMS):
            return  # the plots of a new scene are not built yet (configure)
        t = _finite(t)
        for key, (title, col) in ARM_PLOTS.items():
            ys = [_finite(history[f"{col}_{i}"]) for i in range(len(self.arms))]
            self._show_plot(key, title, t, ys, list(self.arms))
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
