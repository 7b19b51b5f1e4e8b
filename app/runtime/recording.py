"""Starting a recording of the live loop: a fresh scene of the running scenario (what a
replay starts from) and a new session file named after it (:mod:`app.runtime.session`)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING

from app.scenario.scene import Scene, build_scene
from app.scenario.spec import Scenario

if TYPE_CHECKING:
    from app.runtime.session import SessionWriter


def session_path(directory: Path, scenario: Scenario) -> Path:
    """A new file ``session-<date>-<time>-<scenario>.<suffix>`` in ``directory`` (``-2``,
    ``-3``... appended while the name is taken)."""
    from app.runtime.session import SESSION_SUFFIX

    stem = "".join(c if c.isalnum() else "-" for c in
                   (Path(scenario.source).stem if scenario.source else scenario.name))
    path = Path(directory) / f"session-{time.strftime('%Y%m%d-%H%M%S')}-{stem}"
    target, k = path.with_suffix(SESSION_SUFFIX), 2
    while target.exists():
        target, k = Path(f"{path}-{k}{SESSION_SUFFIX}"), k + 1
    return target


def open_session(directory: Path, scenario: Scenario) -> tuple[Scene, SessionWriter]:
    """The scene to record from (built afresh) and the open session file.

    Raises:
        HqpError: the scene cannot be built.
        OSError: the file cannot be created.
    """
    from app.runtime.session import SessionWriter

    scene = build_scene(scenario)
    return scene, SessionWriter(session_path(directory, scenario), scenario)
