"""Live browser teleoperation front end (viser); the only UI code of the package.

It wires the UI to the control loop of :mod:`app.runtime`; modules, one job each:

- :mod:`app.web.server`         :class:`LiveApp` and ``serve`` for the CLI (what ``serve``
  does once the app runs, and its bounded stop, in :mod:`app.web.serving`);
- :mod:`app.web.scene`          scene nodes and the per-frame publish (an arm's nodes in
  :mod:`app.web.scene_arms`, the obstacles' in :mod:`app.web.scene_obstacles`, the
  collision pairs in :mod:`app.web.scene_pairs`, the tools' target gizmos in
  :mod:`app.web.scene_targets`);
- :mod:`app.web.meshes`         arm, tool, trocar and wall meshes;
- :mod:`app.web.panel`          the GUI panel and its Control tab (the other tabs, the
  texts and shared helpers in ``panel_*``);
- :mod:`app.web.declutter`      per page: handles at its camera hidden, labels laid out;
- :mod:`app.web.pip`            the endoscope's picture in the canvas' corner;
- :mod:`app.web.page`           the script every page runs;
- :mod:`app.web.status`         the status line (failed solves, unreachable targets);
- :mod:`app.web.publisher`      the display-rate publisher thread;
- :mod:`app.web.view`           cameras: first framing, view buttons, stored views;
- :mod:`app.web.session_controls` record and replay from the panel;
- :mod:`app.web.access`         who may move the robot (one operator per tool, the code);
- :mod:`app.web.origins`        which pages may open the websocket;
- :mod:`app.web.stop_signals`   SIGINT / SIGTERM that always stop the server;
- :mod:`app.web.buffer_events`  viser's outgoing message buffers, woken from any thread;
- :mod:`app.web.allocator`      the server's C allocator: large freed blocks unmapped;
- :mod:`app.web.priority`       the server's threads at a raised priority.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.web.server import LiveApp
    from app.web.serving import serve

__all__ = ["LiveApp", "serve"]


def __getattr__(name: str) -> Any:
    """Import the server lazily: the control child process must not load viser."""
    if name == "LiveApp":
        from app.web import server

        return server.LiveApp
    if name == "serve":
        from app.web import serving

        return serving.serve
    raise AttributeError(f"module 'app.web' has no attribute {name!r}")
