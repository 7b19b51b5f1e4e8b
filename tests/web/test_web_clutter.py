"""The anatomy scene starts uncluttered (issue 26: nine gizmos, overlapping labels).

In a real Chromium, read from viser's three.js scene and its scene tree: the
endoscope holder shows no gizmo (its target moves nothing), the obstacles' gizmos are
drawn smaller and fainter than the instruments' targets until one is chosen as the
active handle (chosen with the mouse in the Tools tab), and no two labels the page
draws overlap, in the first view and in the Endoscope view.  Timeouts are bail-outs.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from app.scenario.viewing import project
from tests.support import poll as poll_until
from tests.support import running_app
from tests.web.test_web_browser import TIMEOUT_MS, require_chromium
from tests.web.test_web_first_minute import browser_page, browser_view
from tests.web.test_web_handles import _endoscope_view, _tab

BAIL_OUT_S = 90.0
TEXT_PX = (5.0, 11.0)
"""The least a label's character takes on the page, width and height [px] (smaller
than the server's own estimate, so only real overlaps count)."""

PAGE_LABELS_JS = """() => {
  const tree = window.__viserSceneTree.getState(), out = {};
  for (const [name, node] of Object.entries(tree)) {
    const msg = node && node.message;
    if (msg && msg.type === "LabelMessage") { out[name] = !!node.effectiveVisibility; }
  }
  return out;
}"""
"""Every label of the page and whether the page draws it (its visibility and its
parents'; viser draws labels in one batch, without an object of their own)."""
PAGE_GIZMOS_JS = """() => {
  const m = window.__viserMutable, tree = window.__viserSceneTree.getState(), out = {};
  for (const [name, node] of Object.entries(tree)) {
    const msg = node && node.message;
    if (!msg || msg.type !== "TransformControlsMessage") { continue; }
    const o = m.nodeRefFromName[name];
    let shown = !!o && node.effectiveVisibility !== false;
    for (let q = o; q; q = q.parent) { if (q.visible === false) { shown = false; } }
    out[name] = {shown: shown, scale: msg.props.scale, opacity: msg.props.opacity};
  }
  return out;
}"""
"""Every gizmo of the page: drawn or not, its scale and opacity."""


def _overlaps(page: Any, app: Any) -> list[tuple[str, str]]:
    """Pairs of labels the page draws over each other: the labels the page shows, at
    the points the server puts them, projected with the page's camera."""
    drawn = page.evaluate(PAGE_LABELS_JS)
    view, w, h = browser_view(app)
    boxes = []
    for lab in app.view.labels() + app.camera.labels():
        if not drawn.get(lab.name, False):
            continue
        px = project(lab.position_m, view, w, h)[0]
        if not np.all(np.isfinite(px)) or not (0 <= px[0] <= w and 0 <= px[1] <= h):
            continue
        bw, bh = len(lab.text) * TEXT_PX[0], TEXT_PX[1]
        y0 = px[1] if lab.anchor.startswith("top") else px[1] - bh
        boxes.append((lab.text, (px[0] - bw / 2, y0, px[0] + bw / 2, y0 + bh)))
    return [(a, b) for k, (a, p) in enumerate(boxes) for (b, q) in boxes[:k]
            if p[0] < q[2] and q[0] < p[2] and p[1] < q[3] and q[1] < p[3]]


def _settled(page: Any, app: Any) -> list[tuple[str, str]]:
    """The overlaps left once the page has followed the layout: none in two looks in a
    row within 15 s (the layout follows the page's camera and the moving distance
    label, and a software-drawn page applies it a few frames late), else the last
    look's.  Without a layout the labels of a still scene overlap all along."""
    out: list[tuple[str, str]] = []
    clean = 0
    t_end = time.monotonic() + 15.0
    while time.monotonic() < t_end and clean < 2:
        out = _overlaps(page, app)
        clean = clean + 1 if not out else 0
        time.sleep(0.4)
    return [] if clean >= 2 else out


@pytest.mark.browser
def test_anatomy_starts_uncluttered_and_labels_do_not_overlap() -> None:
    require_chromium()
    with running_app("anatomy") as app, browser_page(app) as page:
        assert poll_until(lambda: len(page.evaluate(PAGE_GIZMOS_JS)) >= 7, BAIL_OUT_S)
        time.sleep(1.0)
        page.screenshot(path="/tmp/hqp_anatomy_default.png")
        gizmos = page.evaluate(PAGE_GIZMOS_JS)
        assert not gizmos["/scope/target"]["shown"], "the endoscope holder shows a gizmo"
        targets = [gizmos[f"/{a}/target"] for a in ("left", "right")]
        obstacles = {n: g for n, g in gizmos.items() if n.startswith("/obstacles/")}
        assert all(t["shown"] for t in targets)
        assert obstacles and all(g["shown"] for g in obstacles.values())
        for n, g in obstacles.items():
            assert g["scale"] < 0.8 * targets[0]["scale"] and g["opacity"] < 0.6, (n, g)
        overlaps = _settled(page, app)
        hidden = {c: app.declutter.hidden(c) for c in app.server.get_clients()}
        assert not overlaps, f"labels overlap in the first view: {overlaps}; hidden {hidden}"
        # The liver chosen as the active handle (mouse, Tools tab): it alone, full size.
        _tab(page, "Tools")
        page.get_by_label("Active handle").first.click(timeout=TIMEOUT_MS)
        page.get_by_role("option", name="liver", exact=True).first.click(timeout=TIMEOUT_MS)
        assert poll_until(lambda: page.evaluate(PAGE_GIZMOS_JS)["/obstacles/liver"]["scale"]
                          >= targets[0]["scale"] * 0.8, BAIL_OUT_S)
        gizmos = page.evaluate(PAGE_GIZMOS_JS)
        assert gizmos["/obstacles/liver"]["opacity"] > 0.9
        assert [n for n, g in gizmos.items() if g["shown"]] == ["/obstacles/liver"], gizmos
        page.get_by_label("Active handle").first.click(timeout=TIMEOUT_MS)
        page.get_by_role("option", name="all", exact=True).first.click(timeout=TIMEOUT_MS)
        assert poll_until(lambda: page.evaluate(PAGE_GIZMOS_JS)["/left/target"]["shown"],
                          BAIL_OUT_S)
        # The Endoscope view: no label over another either.
        _endoscope_view(page, app)
        overlaps = _settled(page, app)
        page.screenshot(path="/tmp/hqp_anatomy_endoscope_labels.png")
        assert not overlaps, f"labels overlap in the endoscope view: {overlaps}"
