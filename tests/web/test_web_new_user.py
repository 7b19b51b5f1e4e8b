"""What a new user meets in the browser first: the plots draw every series, viser's
software-WebGL notice shows once per browser, the status line stays in view while
the panel scrolls, and the endoscope frustum is not an unexplained pyramid.

The browser tests run Debian's Chromium (software WebGL, as headless) with real mouse
input and read what the page draws: the plots' canvas pixels, the notice's and the
status line's boxes.  The frustum is checked over the wire.  Timeouts are bail-outs.
"""

from __future__ import annotations

import base64
import io
import time
from typing import Any

import numpy as np
import pytest

from app.colours import arm_colour
from app.devtools.wire_client import Message, WireClient
from app.web.panel_plots import ARM_PLOTS, TIME_SERIES_COLOURS
from tests.support import poll as poll_until
from tests.support import running_app
from tests.web.test_web_browser import require_chromium
from tests.web.test_web_first_minute import H, W, browser_page

BAIL_OUT_S = 90.0
COLOUR_TOL = 40
"""A pixel is of a series' colour when no channel is further from it than this."""
MIN_SERIES_PX = 30
"""Pixels of its colour a drawn series leaves at least (a line across the plot: ~200)."""
SOFTWARE_NOTICE_ID = "webgl-software-rendering"
"""The element id of viser's "Software WebGL rendering detected" notice."""
FRUSTUM_NODE = "/endoscope"
FRUSTUM_LABEL = "endoscope view"

PLOT_CANVASES_JS = """() => Object.values(window.__viserTestpoints?.uplots || {}).map(
  (p) => ({title: (p.chart.root.querySelector(".u-title") || {}).textContent || "",
           points: p.chart.data[0].length,
           png: p.chart.ctx.canvas.toDataURL("image/png")}))"""
"""Every plot of the page: its title, its points and its canvas as drawn (viser's
client registers each chart under ``window.__viserTestpoints.uplots``)."""
PLOT_POINTS_JS = """() => Object.values(window.__viserTestpoints?.uplots || {}).map(
  (p) => p.chart.data[0].length)"""
PLOT_STATE_JS = """() => Object.values(window.__viserTestpoints?.uplots || {}).map((p) => {
  const c = p.chart, xs = c.data[0];
  if (c.__hqpTag === undefined) { c.__hqpTag = Math.random(); }
  return {title: (c.root.querySelector(".u-title") || {}).textContent || "", tag: c.__hqpTag,
          x: [c.scales.x.min, c.scales.x.max], data: [xs[0], xs[xs.length - 1]]};
})"""
"""Each plot's x range and its data's, and a tag that a rebuilt chart loses."""


def _rgb(hex_colour: str) -> np.ndarray:
    return np.array([int(hex_colour[k:k + 2], 16) for k in (1, 3, 5)])


def _pixels_of(img: np.ndarray, hex_colour: str) -> int:
    """Opaque pixels of ``img`` (RGBA) within :data:`COLOUR_TOL` of ``hex_colour``."""
    near = np.abs(img[..., :3].astype(int) - _rgb(hex_colour)).max(axis=-1) <= COLOUR_TOL
    return int(np.count_nonzero(near & (img[..., 3] > 200)))


def _expected_colours(n_arms: int) -> dict[str, list[str]]:
    """Each plot's title (its start) -> its series' colours."""
    out = {title: [arm_colour(i).hex for i in range(n_arms)] for title, _ in ARM_PLOTS.values()}
    out["Step time [ms]"] = list(TIME_SERIES_COLOURS)
    return out


REBUILD_GRACE_S = 0.5
"""How long a rebuilt chart may go without an x range [s] (it gets one at its first draw)."""


@pytest.mark.browser
def test_every_plot_draws_each_of_its_series_in_its_colour() -> None:
    """teleop is mirror-symmetric: both arms have the same errors, beta and distances,
    and at rest most are 0.  Every series must still show its colour (the left arm's
    line was drawn entirely under the right arm's, and lines at 0 lay on the plot's
    lower edge)."""
    require_chromium()
    from PIL import Image

    with running_app("teleop") as app, browser_page(app) as page:
        loop = app.loop
        assert loop is not None
        n_arms = len(loop.snapshot.arms)
        assert poll_until(lambda: loop.snapshot.sim_time_s > 3.0, BAIL_OUT_S)
        page.get_by_role("tab", name="Plots").click()
        expected = _expected_colours(n_arms)

        def points() -> list[int]:
            return list(page.evaluate(PLOT_POINTS_JS))

        assert poll_until(lambda: len(points()) == len(expected)
                          and min(points()) >= 100, BAIL_OUT_S), points()
        # For 4 s (8 data pushes): every chart has an x range over its data all the
        # time (a chart rebuilt at each push showed none, and no curve, for a while),
        # and is rebuilt at most once (a change of its y range), not at every push.
        # The one rebuild allowed (a step-time spike changes that chart's y range)
        # leaves the new chart without an x range until its first draw: a chart seen
        # for less than REBUILD_GRACE_S is not asked for one yet.
        tags: dict[str, set[float]] = {}
        first_seen: dict[tuple[str, float], float] = {}
        first_tag: dict[str, float] = {}
        t_end = time.monotonic() + 4.0
        while time.monotonic() < t_end:
            for c in page.evaluate(PLOT_STATE_JS):
                lo, hi = c["x"]
                name = c["title"].split(":")[0]
                now = time.monotonic()
                born = first_seen.setdefault((name, c["tag"]), now)
                original = first_tag.setdefault(name, c["tag"]) == c["tag"]
                if original or now - born >= REBUILD_GRACE_S:
                    assert lo is not None and hi is not None and lo < c["data"][1] \
                        and hi > c["data"][0], \
                        f"{c['title']}: x range {c['x']}, data {c['data']}"
                tags.setdefault(name, set()).add(c["tag"])
            time.sleep(0.1)
        rebuilt = {t: len(v) - 1 for t, v in tags.items() if len(v) > 2}
        assert not rebuilt, f"charts rebuilt while only their data changed: {rebuilt}"
        page.screenshot(path="/tmp/hqp_plots_tab.png")
        found: dict[str, list[int]] = {}
        for k, chart in enumerate(page.evaluate(PLOT_CANVASES_JS)):
            img = np.asarray(Image.open(io.BytesIO(base64.b64decode(
                chart["png"].split(",", 1)[1]))).convert("RGBA"))
            Image.fromarray(img).save(f"/tmp/hqp_plot_{k}.png")
            title = next(t for t in expected if chart["title"].startswith(t))
            found[title] = [_pixels_of(img, c) for c in expected[title]]
        assert set(found) == set(expected), found
        missing = {t: [c for c, n in zip(expected[t], px, strict=True) if n < MIN_SERIES_PX]
                   for t, px in found.items()}
        assert not any(missing.values()), f"series not drawn: {missing}; pixels {found}"


def _notice_box(page: Any) -> dict[str, float] | None:
    """viser's software-WebGL notice's box on the page, if it is shown."""
    notice = page.locator(f"#{SOFTWARE_NOTICE_ID}")
    if notice.count() == 0 or not notice.first.is_visible():
        return None
    box = notice.first.bounding_box()
    return box if box and box["width"] > 0 and box["height"] > 0 else None


@pytest.mark.browser
def test_software_webgl_notice_is_shown_once_per_browser() -> None:
    """The first page of a browser shows viser's notice (over the left trocar of
    teleop, for a few seconds); two reloads in the same browser do not show it."""
    require_chromium()
    with running_app("teleop") as app, browser_page(app) as page:
        # viser showed it (it may be gone already: it shows for a few seconds).
        assert page.locator(f"#{SOFTWARE_NOTICE_ID}").count() == 1, \
            "the first page got no software-WebGL notice"
        page.screenshot(path="/tmp/hqp_notice_first.png")
        for k in range(2):
            page.reload(timeout=BAIL_OUT_S * 1e3)
            # The status line comes with the server's first messages, after the page
            # script: from then on the notice must not be seen.
            page.locator("#hqp-status").wait_for(timeout=BAIL_OUT_S * 1e3)
            t_end = time.monotonic() + 4.0
            while time.monotonic() < t_end:
                box = _notice_box(page)
                assert box is None, f"reload {k + 1}: the notice is shown again at {box}"
                time.sleep(0.2)
            page.screenshot(path=f"/tmp/hqp_notice_reload_{k + 1}.png")


def _panel_scroll(page: Any) -> dict[str, float]:
    """The panel's scroll area around the status line: scroll position and sizes."""
    return dict(page.evaluate("""() => {
      const v = document.getElementById("hqp-status").closest(".mantine-ScrollArea-viewport");
      return {top: v.scrollTop, height: v.clientHeight, content: v.scrollHeight};
    }"""))


def _status_box(page: Any) -> dict[str, float]:
    """The status line's box on the page [px] (its element is replaced twice a second,
    with the heartbeat: read in one go in the page)."""
    box: dict[str, float] | None = None

    def read() -> bool:
        nonlocal box
        box = page.evaluate("""() => {
          const e = document.getElementById("hqp-status");
          if (!e) { return null; }
          const r = e.getBoundingClientRect();
          return {x: r.x, y: r.y, width: r.width, height: r.height};
        }""")
        return box is not None and box["height"] > 0

    assert poll_until(read, BAIL_OUT_S), "no status line"
    assert box is not None
    return box


@pytest.mark.browser
def test_status_line_stays_in_view_when_the_panel_is_scrolled_to_the_bottom() -> None:
    require_chromium()
    with running_app("teleop") as app, browser_page(app) as page:
        before = _status_box(page)
        s0 = _panel_scroll(page)
        assert s0["content"] > s0["height"] + 100, f"nothing to scroll: {s0}"
        # The real wheel over the panel's Arms section, until it scrolls no further.
        arms = page.get_by_text("Arms", exact=True).first.bounding_box()
        assert arms is not None
        page.mouse.move(arms["x"] + 40, arms["y"] + arms["height"] / 2)
        # Until it is at the bottom, or three wheel turns in a row moved nothing (a
        # loaded machine may let one turn pass before it scrolls).
        last, still = -1.0, 0
        for _ in range(80):
            page.mouse.wheel(0, 250)
            time.sleep(0.15)
            s = _panel_scroll(page)
            if s["top"] + s["height"] >= s["content"] - 2:
                break
            still = still + 1 if s["top"] == last else 0
            if still >= 3:
                break
            last = s["top"]
        s1 = _panel_scroll(page)
        assert s1["top"] + s1["height"] >= s1["content"] - 2, f"not at the bottom: {s1}"
        page.screenshot(path="/tmp/hqp_panel_scrolled.png")
        box = _status_box(page)
        assert box["y"] >= 0 and box["y"] + box["height"] <= H, \
            f"status line at {box} outside the {W}x{H} page"
        assert box["height"] >= 0.9 * before["height"], (before, box)
        # Nothing of the panel covers it: its centre is the status line on the page.
        on_top = page.evaluate("""([x, y]) => {
          const e = document.elementFromPoint(x, y);
          return !!(e && e.closest("#hqp-status"));
        }""", [box["x"] + box["width"] / 2, box["y"] + box["height"] / 2])
        assert on_top, "the status line is covered"
        # The Rates section scrolled into view beneath it.
        rates = page.get_by_text("Control loop", exact=False).first.bounding_box()
        assert rates is not None and box["y"] + box["height"] <= rates["y"] < H, (box, rates)


class _VisibilityClient(WireClient):
    """A protocol client that also keeps each node's visibility (viser's
    ``SetSceneNodeVisibilityMessage``)."""

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self.visible: dict[str, bool] = {}

    def _apply(self, msg: Message) -> None:
        super()._apply(msg)
        if msg.get("type") == "SetSceneNodeVisibilityMessage":
            self.visible[str(msg["name"])] = bool(msg["visible"])


def _frustum_shown(client: _VisibilityClient) -> bool:
    """Whether the page would draw the frustum: its node is there and not hidden."""
    return FRUSTUM_NODE in client.nodes and client.visible.get(FRUSTUM_NODE, True)


def _label_of_frustum(client: _VisibilityClient) -> str | None:
    node = client.nodes.get(f"{FRUSTUM_NODE}/label")
    return None if node is None else str(node.get("props", {}).get("text"))


def _client_with_the_scene(app: Any) -> _VisibilityClient:
    client = _VisibilityClient(app.url).connect()
    assert client.wait_for(lambda c: "/left/tool_tip" in c.positions
                           and any(m.get("props", {}).get("label") == "Show endoscope frustum"
                                   for m in c.gui.values()), BAIL_OUT_S), \
        "no scene or no frustum switch"
    time.sleep(0.5)  # the rest of the first messages
    return client


def test_endoscope_frustum_is_hidden_in_teleop_and_labelled_when_shown() -> None:
    """teleop's default view: the virtual laparoscope's frustum is not drawn; the View
    tab's switch draws it (for every page), with its label."""
    with running_app("teleop") as app:
        client = _client_with_the_scene(app)
        try:
            assert not _frustum_shown(client), "the frustum is drawn in teleop's default view"
            client.set_gui("Show endoscope frustum", True)
            assert client.wait_for(lambda c: _frustum_shown(c)
                                   and _label_of_frustum(c) == FRUSTUM_LABEL, BAIL_OUT_S), \
                (client.nodes.get(FRUSTUM_NODE), _label_of_frustum(client))
            other = _client_with_the_scene(app)  # a page opened now sees it too
            try:
                assert _frustum_shown(other) and _label_of_frustum(other) == FRUSTUM_LABEL
            finally:
                other.close()
            client.set_gui("Show endoscope frustum", False)
            assert client.wait_for(lambda c: not _frustum_shown(c), BAIL_OUT_S)
        finally:
            client.close()


def test_endoscope_frustum_is_shown_and_labelled_where_an_arm_holds_the_endoscope() -> None:
    with running_app("anatomy") as app:
        client = _client_with_the_scene(app)
        try:
            assert client.wait_for(lambda c: _frustum_shown(c)
                                   and _label_of_frustum(c) == FRUSTUM_LABEL, BAIL_OUT_S)
        finally:
            client.close()
