"""Helpers shared by the test modules (plain functions; fixtures live in conftest.py)."""

from __future__ import annotations

import http.client
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from app.model.robot import ArmModel

if TYPE_CHECKING:
    from app.devtools.wire_client import WireClient
    from app.web import LiveApp

ROOT = Path(__file__).resolve().parents[1]
SCENARIOS = ROOT / "scenarios"

PANDA_DRIVEN = 9
"""Driven joints of a Panda arm with the tool (7 + pitch + yaw); the product reads it
from the model (``ArmModel.n_driven``), and ``tests/sim/test_narms.py`` checks the two agree."""
PANDA_GRASP = 9
"""Index of a Panda arm's grasp in ``q`` (``ArmModel.grasp_index``)."""

JOINT_MARGIN_RAD = 0.05
"""Random configurations stay this far inside the joint limits [rad]."""


def scenario_path(name: str) -> Path:
    """Path of a shipped scenario file, e.g. ``scenario_path("case4_two_tools")``."""
    return SCENARIOS / f"{name}.toml"


def random_configuration(arm: ArmModel, rng: np.random.Generator,
                         margin: float = JOINT_MARGIN_RAD) -> np.ndarray:
    """Uniform random ``q`` inside every joint's limits shrunk by ``margin`` [rad].

    The grasp (``q[9]``) is drawn inside its own range too; it moves no tracked frame.
    """
    return rng.uniform(arm.q_lower + margin, arm.q_upper - margin)


# ------------------------------------------------------------ live-app helpers
def http_status(port: int) -> int | None:
    """The status of ``GET /`` on 127.0.0.1:``port``, ``None`` while nothing answers."""
    try:
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=1)
        conn.request("GET", "/")
        status = conn.getresponse().status
        conn.close()
        return status
    except OSError:
        return None


def poll(predicate: Callable[[], bool], timeout_s: float,
         every: Callable[[], None] | None = None) -> bool:
    """Wait until ``predicate()`` holds (checked every 10 ms, ``every()`` before each
    check) or ``timeout_s`` passes; the last check's result."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if every is not None:
            every()
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


@contextmanager
def running_app(scenario: str = "teleop", **kwargs: Any) -> Iterator[LiveApp]:
    """A started :class:`~app.web.LiveApp` on a free port, stopped on exit."""
    from app.web import LiveApp

    app = LiveApp(scenario_path(scenario), **{"port": 0, **kwargs}).start()
    try:
        yield app
    finally:
        app.stop()


def connect_client(app: LiveApp, names: Sequence[str], timeout_s: float,
                   ready: Callable[[WireClient], bool] | None = None) -> WireClient:
    """A protocol client that has received the scene nodes ``names`` (and ``ready``)."""
    from app.devtools.wire_client import WireClient

    client = WireClient(app.url).connect()
    assert client.wait_for(lambda c: all(n in c.positions for n in names)
                           and (ready is None or ready(c)), timeout_s), \
        "a client did not receive the scene"
    return client
