"""Live browser teleoperation front end (viser); the only UI code of the package.

Modules, one job each:

- :mod:`app.web.inputs`       validation and the thread-safe latest-input slot;
- :mod:`app.web.pacing`       fixed-rate deadlines and rate meters;
- :mod:`app.web.snapshot`     the immutable state handed from control to display;
- :mod:`app.web.history`      ring buffer behind the live plots;
- :mod:`app.web.control_loop` the control loop that owns the controller state;
- :mod:`app.web.control_process` that loop in a child process (no shared GIL);
- :mod:`app.web.meshes`       Panda, tool, trocar and wall meshes;
- :mod:`app.web.scene`        scene nodes and the per-frame publish;
- :mod:`app.web.panel`        the GUI panel;
- :mod:`app.web.status`       the status line (failed solves, unreachable targets);
- :mod:`app.web.publisher`    the display-rate publisher thread;
- :mod:`app.web.server`       :class:`LiveApp` and ``serve`` for the CLI;
- :mod:`app.web.wire_client`  a headless client speaking viser's websocket protocol.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.web.server import LiveApp, serve

__all__ = ["LiveApp", "serve"]


def __getattr__(name: str) -> Any:
    """Import the server lazily: the control child process must not load viser."""
    if name in __all__:
        from app.web import server

        return getattr(server, name)
    raise AttributeError(f"module 'app.web' has no attribute {name!r}")
