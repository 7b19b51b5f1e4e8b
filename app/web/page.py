"""The script every page runs once (sent by :class:`app.web.view.CameraDirector`): it
names the tab, says which renderer draws the page, shows viser's software-WebGL notice
once per browser, keeps the status line at the top of the scrolled panel, commits a
form's number fields when one loses focus, and turns the status line grey
("Disconnected") when the server's heartbeat (the ``data-beat`` attribute of the status
line, rewritten every :data:`HEARTBEAT_PERIOD_S`) stops."""

from __future__ import annotations

import json

PAGE_TITLE = "HQP surgical teleoperation"
HEARTBEAT_PERIOD_S = 0.5
"""The server rewrites the status line's heartbeat this often [s]."""
STALE_S = 2.5
"""The page shows "Disconnected" when the heartbeat is older than this [s]."""
LOADING_STALE_S = 30.0
"""... and while the status line says ``loading`` (a scene switch: the new scene's
nodes and meshes keep the server and the page busy for seconds) [s]."""
RENDERER_KEY = "hqp-renderer"
"""localStorage key the page script writes: ``software`` or ``gpu``."""
VISER_STORAGE_PREFIX = "viser-user:"
"""viser's namespace of the keys its ``local_storage`` API reads (its client's
``LOCAL_STORAGE_PREFIX``, verified with viser 1.1.1)."""
SOFTWARE_NOTICE_ID = "webgl-software-rendering"
"""viser's own notice "Software WebGL rendering detected" (the id its client gives the
notification, also the element's id; verified with viser 1.1.1)."""
NOTICE_SEEN_KEY = "hqp-software-notice-seen"
"""localStorage key the page script sets once viser's software notice has been shown."""
SOFTWARE_NOTICE_S = 12.0
"""How long viser's software notice stays up the one time a browser is shown it [s]."""

PAGE_SCRIPT = """
(function () {
  if (window.__hqpPage) { return; }
  window.__hqpPage = true;
  const title = %(title)s;
  const stale = %(stale_ms)d, loadingStale = %(loading_stale_ms)d;
  document.title = title;
  // Which renderer draws this page: a software WebGL (SwiftShader, llvmpipe) draws the
  // scene at a few frames per second at best, and every status change waits for a frame.
  try {
    const gl = document.createElement("canvas").getContext("webgl");
    const ext = gl && gl.getExtension("WEBGL_debug_renderer_info");
    const name = !gl ? "" : String(gl.getParameter(
      ext ? ext.UNMASKED_RENDERER_WEBGL : gl.RENDERER));
    localStorage.setItem(%(renderer_key)s,
      /swiftshader|llvmpipe|software|softpipe/i.test(name) ? "software" : "gpu");
  } catch (e) { /* no WebGL or no storage: full drawing */ }
  // The page's own rules: viser's "Software WebGL rendering detected" notice (top
  // left, over the scene) is shown once per browser, for a few seconds; the status
  // line stays at the top of the panel however far the panel is scrolled (sticky to
  // the panel's scroll area: the panel's hidden-overflow boxes between the two clip
  // instead, which scrolls nothing).
  const css = document.createElement("style");
  css.id = "hqp-page-style";
  css.textContent =
    ".mantine-ScrollArea-content div:has(#hqp-status) { overflow: clip !important; " +
    "min-width: 0; } " +
    ".mantine-ScrollArea-content div:has(> #hqp-status) { position: sticky; top: 0; " +
    "z-index: 4; background: var(--mantine-color-body); padding-bottom: 4px; }";
  document.head.appendChild(css);
  const notice = %(notice_id)s, seenKey = %(seen_key)s;
  function hideNotice() {
    if (document.getElementById("hqp-notice-style")) { return; }
    const hide = document.createElement("style");
    hide.id = "hqp-notice-style";
    hide.textContent = "#" + notice + " { display: none !important; }";
    document.head.appendChild(hide);
  }
  try {
    if (localStorage.getItem(seenKey)) {
      hideNotice();
    } else if (localStorage.getItem(%(renderer_key)s) === "software") {
      localStorage.setItem(seenKey, String(Date.now()));
      setTimeout(hideNotice, %(notice_ms)d);
    }
  } catch (e) { /* no storage: viser's notice as viser shows it */ }
  new MutationObserver(function () {
    if (document.title !== title) { document.title = title; }
  }).observe(document.querySelector("title") || document.head,
             {childList: true, subtree: true, characterData: true});
  // Number fields inside a form commit on Enter (the browser) or when they lose focus.
  document.addEventListener("focusout", function (e) {
    const t = e.target;
    if (t && t.tagName === "INPUT" && t.form && t.form.requestSubmit) {
      t.form.requestSubmit();
    }
  }, true);
  let beat = null, seen = Date.now();
  setInterval(function () {
    const el = document.getElementById("hqp-status");
    if (!el) { return; }
    const b = el.getAttribute("data-beat");
    if (b !== beat) { beat = b; seen = Date.now(); }
    let off = document.getElementById("hqp-offline");
    const limit = el.getAttribute("data-state") === "loading" ? loadingStale : stale;
    if (Date.now() - seen > limit) {
      if (!off) {
        off = document.createElement("div");
        off.id = "hqp-offline";
        off.setAttribute("data-state", "disconnected");
        off.textContent = "Disconnected: the server does not answer. The scene is frozen; " +
          "reload the page when the server is back.";
        off.style.cssText = "position:absolute;inset:0;background:#6b6b6b;color:white;" +
          "padding:6px 10px;border-radius:6px;font-weight:600;z-index:5";
        el.style.position = "relative";
        el.appendChild(off);
      }
    } else if (off) { off.remove(); }
  }, 250);
})();
"""


def page_script() -> str:
    """The script :class:`~app.web.view.CameraDirector` sends every page (see above)."""
    return PAGE_SCRIPT % {"title": json.dumps(PAGE_TITLE), "stale_ms": int(STALE_S * 1e3),
                          "loading_stale_ms": int(LOADING_STALE_S * 1e3),
                          "renderer_key": json.dumps(VISER_STORAGE_PREFIX + RENDERER_KEY),
                          "notice_id": json.dumps(SOFTWARE_NOTICE_ID),
                          "seen_key": json.dumps(NOTICE_SEEN_KEY),
                          "notice_ms": int(SOFTWARE_NOTICE_S * 1e3)}
