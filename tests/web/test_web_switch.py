"""A scene switch in a real Chromium, chosen with the mouse in the Scenario picker: no
false "Disconnected" box while the new scene loads, and afterwards the page draws
what the server holds (issue 26: after teleop -> anatomy -> teleop the right tool's
jaws hung beside the target until a reload).

The page's drawing is read from viser's own three.js scene (``window.__viserMutable``):
every node's world position there is compared with the pose a fresh protocol client
composes from the server's messages.  Timeouts are bail-outs.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

from tests.support import connect_client, running_app
from tests.support import poll as poll_until
from tests.web.test_web_browser import TIMEOUT_MS, require_chromium
from tests.web.test_web_first_minute import browser_page

BAIL_OUT_S = 120.0
STALE_TOL_M = 1e-3
"""A node drawn farther than this from where the server has it is stale [m]."""

PAGE_POSITIONS_JS = """(names) => {
  const m = window.__viserMutable;
  if (!m || !m.scene) { return null; }
  const out = {}, world = m.nodeRefFromName[""];
  for (const name of names) {
    const o = m.nodeRefFromName[name];
    if (!o) { continue; }
    let root = o, shown = true;
    for (let q = o; q; q = q.parent) { root = q; if (q.visible === false) { shown = false; } }
    if (root !== m.scene) { continue; }  // no longer in the drawn scene
    const p = new o.position.constructor();
    o.getWorldPosition(p);
    if (world) { world.worldToLocal(p); }  // viser's root turns z up
    out[name] = [p.x, p.y, p.z, shown];
  }
  return out;
}"""
"""World position and visibility of the named nodes as the page draws them
(viser's client keeps each node's three.js object in ``nodeRefFromName``)."""
PAGE_NAMES_JS = """(prefix) => {
  const m = window.__viserMutable, out = [];
  if (!m || !m.scene) { return out; }
  for (const [name, o] of Object.entries(m.nodeRefFromName)) {
    if (!o || !name.startsWith(prefix)) { continue; }
    let root = o;
    while (root.parent) { root = root.parent; }
    if (root === m.scene) { out.push(name); }
  }
  return out;
}"""
"""Names of the nodes under ``prefix`` the page draws (attached to its scene)."""


def pick_scenario(page: Any, title: str) -> None:
    """Open the Scenario picker with the mouse and click ``title``."""
    page.locator('[role="tab"]', has_text="Control").first.click(force=True, timeout=TIMEOUT_MS)
    page.get_by_label("Scenario").first.click(timeout=TIMEOUT_MS)
    page.get_by_role("option", name=title).first.click(timeout=TIMEOUT_MS)


class _OfflineWatch:
    """Polls the page for the "Disconnected" box every 100 ms (from the main thread's
    page calls, in between) and records when it was seen."""

    def __init__(self, page: Any) -> None:
        self.page = page
        self.seen: list[float] = []

    def check(self) -> None:
        if self.page.locator("#hqp-offline").count() > 0:
            self.seen.append(time.monotonic())


def _wait_and_watch(watch: _OfflineWatch, predicate: Any, timeout_s: float) -> bool:
    return poll_until(predicate, timeout_s, every=watch.check)


def _stale_nodes(page: Any, app: Any, arms: list[str]) -> dict[str, Any]:
    """Nodes of the arms drawn away from the server's pose, or drawn but not on the
    server (left over from another scene)."""
    client = connect_client(app, [f"/{a}/tool_tip" for a in arms], BAIL_OUT_S)
    try:
        time.sleep(1.0)  # the rest of the scene
        names = [n for n in client.nodes if any(n.startswith(f"/{a}/") for a in arms)]
        drawn = page.evaluate(PAGE_POSITIONS_JS, names) or {}
        out: dict[str, Any] = {}
        for n in names:
            if n not in drawn or not drawn[n][3]:
                continue
            truth = client.world_pose(n).translation
            err = float(np.linalg.norm(np.array(drawn[n][:3]) - truth))
            if err > STALE_TOL_M:
                out[n] = round(err * 1e3, 1)
        on_page = set(page.evaluate(PAGE_NAMES_JS, "/"))
        for a in arms:
            extra = sorted(n for n in on_page if n.startswith(f"/{a}/") and n not in client.nodes)
            if extra:
                out[f"{a}: not on the server"] = extra[:5]
        return out
    finally:
        client.close()


@pytest.mark.browser
def test_switch_to_anatomy_and_back_shows_no_false_disconnect_and_no_stale_drawing() -> None:
    require_chromium()
    with running_app("teleop") as app, browser_page(app) as page:
        loop = app.loop
        assert loop is not None
        watch = _OfflineWatch(page)
        epoch0 = loop.snapshot.epoch
        pick_scenario(page, "Anatomy: two instruments and an endoscope")
        assert _wait_and_watch(watch, lambda: loop.snapshot.epoch != epoch0
                               and not loop.snapshot.loading
                               and len(loop.snapshot.arms) == 3, BAIL_OUT_S), "no switch"
        # The page has the new scene: its scope arm is drawn.
        assert _wait_and_watch(watch, lambda: "/scope/tool_tip" in set(
            page.evaluate(PAGE_NAMES_JS, "/scope/")), BAIL_OUT_S), "anatomy not drawn"
        _wait_and_watch(watch, lambda: False, 3.0)  # and a few seconds after
        page.screenshot(path="/tmp/hqp_switch_anatomy.png")
        assert not watch.seen, f"'Disconnected' shown {len(watch.seen)} times during the switch"
        epoch1 = loop.snapshot.epoch
        pick_scenario(page, "Teleoperation")
        assert _wait_and_watch(watch, lambda: loop.snapshot.epoch != epoch1
                               and not loop.snapshot.loading
                               and len(loop.snapshot.arms) == 2, BAIL_OUT_S), "no switch back"
        assert _wait_and_watch(watch, lambda: "/scope/tool_tip" not in set(
            page.evaluate(PAGE_NAMES_JS, "/scope/")), BAIL_OUT_S), "the scope is still drawn"
        _wait_and_watch(watch, lambda: False, 3.0)
        assert not watch.seen, f"'Disconnected' shown {len(watch.seen)} times on the way back"
        page.screenshot(path="/tmp/hqp_switch_back.png")
        stale = _stale_nodes(page, app, ["left", "right"])
        assert not stale, f"drawn away from the server's pose [mm]: {stale}"
        # The status line is live again (its heartbeat moves).
        beat = page.get_attribute("#hqp-status", "data-beat")
        assert poll_until(lambda: page.get_attribute("#hqp-status", "data-beat") != beat, 10.0)

