"""Helpers the panel's modules share: widget writes and checks, the picker's entries,
the publisher's rates and the rotations the target fields show."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import tomllib
import viser

from app.runtime.inputs import InvalidInput

BENCH_PREFIX = "bench_"
"""Scenario files named so are benchmark scenes, not offered by the picker."""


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


def assign(handle: Any, value: object) -> None:
    """Set a widget's value (viser's setter accepts more types than its getter returns)."""
    handle.value = value


def check_slider(handle: Any) -> float:
    """A slider's value [its unit], which must be finite and within the slider's range.

    Raises:
        InvalidInput: a client sent a value no slider can produce.
    """
    value = float(handle.value)
    lo, hi = float(handle.min), float(handle.max)
    if not (math.isfinite(value) and lo <= value <= hi):
        raise InvalidInput(f"{handle.label} {value:g} outside [{lo:g}, {hi:g}]")
    return value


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
