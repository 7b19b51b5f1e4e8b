"""A headless client of the live app speaking viser's websocket protocol.

It does what the browser does on the wire, for tests and smoke checks:
connects with the ``viser-v<version>`` subprotocol, reports a camera (so the
server counts it as a client), decodes every server frame, keeps the latest
pose of every scene node, and sends gizmo drags.

Server -> client frames: ``[u64 inner size][u64 compressed size][zstd msgpack]``
then 8-byte aligned raw buffers; the msgpack holds ``messages`` (dicts with a
``type``) whose numpy arrays are placeholders ``{"__binary_index", "dtype"}``
into those buffers.  Client -> server frames are plain msgpack dicts.
"""

from __future__ import annotations

import math
import re
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import msgspec.msgpack
import numpy as np
import pinocchio as pin
import viser
import zstandard
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

Message = dict[str, Any]
_CONTAINERS = (dict, list)
_NON_FINITE_BITS = re.compile(rb"\xcb[\x7f\xff][\xf0-\xff]|\xca[\x7f\xff][\x80-\xff]", re.DOTALL)
"""A msgpack float 64 or float 32 marker followed by an all-ones exponent."""


def _inflate(frame: bytes) -> tuple[bytes, dict[str, Any], list[memoryview]]:
    """One server frame's msgpack bytes, their payload and its raw buffers."""
    inner_size = int.from_bytes(frame[0:8], "little")
    compressed_size = int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16:16 + compressed_size],
                                                    max_output_size=inner_size)
    payload = msgspec.msgpack.decode(inner)
    buffers: list[memoryview] = []
    offset = 16 + compressed_size
    view = memoryview(frame)
    for length in payload.get("binaryBufferLengths", ()):
        offset += (8 - offset % 8) % 8
        buffers.append(view[offset:offset + length])
        offset += length
    return inner, payload, buffers


def _resolved(payload: dict[str, Any], buffers: list[memoryview]
              ) -> tuple[list[Message], list[np.ndarray]]:
    """The payload's messages with their buffer placeholders made arrays, and the
    float arrays among them (a frame without buffers is taken as it is)."""
    messages = list(payload.get("messages", ()))
    arrays: list[np.ndarray] = []
    if not buffers:
        return messages, arrays

    def resolve(obj: Any) -> Any:  # only containers are walked: most values are scalars
        if type(obj) is dict:
            if "__binary_index" in obj and "dtype" in obj:
                arr = np.frombuffer(buffers[obj["__binary_index"]], dtype=np.dtype(obj["dtype"]))
                if arr.dtype.kind == "f":
                    arrays.append(arr)
                return arr
            return {k: resolve(v) if type(v) in _CONTAINERS else v for k, v in obj.items()}
        return [resolve(v) if type(v) in _CONTAINERS else v for v in obj]

    return [resolve(m) if type(m) in _CONTAINERS else m for m in messages], arrays


def decode_frame(frame: bytes) -> tuple[list[Message], list[np.ndarray]]:
    """Messages of one server frame, placeholders resolved, and its float buffers."""
    _, payload, buffers = _inflate(frame)
    return _resolved(payload, buffers)


def may_hold_non_finite(packed: bytes) -> bool:
    """Whether msgpack bytes may encode a non-finite float.

    Every msgpack float is a marker byte (``0xcb`` float 64, ``0xca`` float 32) and
    its big-endian bits, whose exponent is all ones only for inf and NaN.  A marker
    byte inside a string or a binary field can make this say ``True`` for a
    payload that holds no such float, never ``False`` for one that does: it is a
    cheap filter before :func:`iter_numbers` walks the decoded messages.
    """
    return _NON_FINITE_BITS.search(packed) is not None


def iter_numbers(obj: Any) -> Iterator[float]:
    """Every float inside a decoded message (dicts, lists, scalars)."""
    if isinstance(obj, float):
        yield obj
    elif isinstance(obj, dict):
        for v in obj.values():
            yield from iter_numbers(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            yield from iter_numbers(v)


class WireClient:
    """One websocket connection to a running live app.

    Args:
        url: ``ws://host:port`` (or ``http://``, converted).
        origin: the ``Origin`` header to send, as a browser page would (none: a
            script's handshake).
    """

    def __init__(self, url: str, origin: str | None = None) -> None:
        self.url = url.replace("http://", "ws://", 1)
        self.origin = origin
        self._ws: ClientConnection | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self.nodes: dict[str, Message] = {}
        self.positions: dict[str, np.ndarray] = {}
        self.orientations: dict[str, np.ndarray] = {}
        self.gui: dict[str, Message] = {}
        self.initial_camera: dict[str, Any] = {}
        """The initial camera the server sent (``position``, ``look_at``,
        ``up_direction``, ``fov`` [m, rad]; viser's ``initial=True`` messages)."""
        self.camera: dict[str, Any] = {}
        """The newest camera values the server set for this client (same keys)."""
        self.message_count = 0
        self.non_finite: list[str] = []
        self.closed = False

    # ------------------------------------------------------------ lifecycle
    def connect(self, handshake: bool = True) -> WireClient:
        """Open the connection, report a camera (unless ``handshake`` is false: a raw
        client that viser never registers), start reading frames."""
        # No keepalive pings of our own, like a browser's page (its JavaScript cannot
        # send any).  The server's pings stay: a client that reads 20 s behind (its
        # pong queued behind megabytes of unread scene updates) is closed by the
        # server, as a page that falls that far behind is.
        self._ws = connect(self.url, subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                           max_size=None, compression=None, open_timeout=10,
                           origin=self.origin, ping_interval=None)  # type: ignore[arg-type]
        self._thread = threading.Thread(target=self._read, name="wire-client", daemon=True)
        self._thread.start()
        if not handshake:
            return self
        self.send({"type": "ViewerCameraMessage", "wxyz": [1.0, 0.0, 0.0, 0.0],
                   "position": [0.6, -1.2, 0.5], "fov": 1.0, "near": 0.01, "far": 100.0,
                   "image_height": 720, "image_width": 1280, "look_at": [0.0, 0.0, -0.1],
                   "up_direction": [0.0, 0.0, 1.0]})
        return self

    def close(self) -> None:
        """Close the connection."""
        if self._ws is not None:
            self._ws.close()
        if self._thread is not None:
            self._thread.join(5.0)

    def __enter__(self) -> WireClient:
        return self.connect()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------ receiving
    def _read(self) -> None:
        assert self._ws is not None
        try:
            for frame in self._ws:
                if isinstance(frame, bytes):
                    self._handle(frame)
        except ConnectionClosed:
            pass
        finally:
            with self._cond:
                self.closed = True
                self._cond.notify_all()

    def _handle(self, frame: bytes) -> None:
        packed, payload, buffers = _inflate(frame)
        messages, arrays = _resolved(payload, buffers)
        suspect = may_hold_non_finite(packed)  # the walk below only when it may find one
        with self._cond:
            for arr in arrays:
                if not np.all(np.isfinite(arr)):
                    self.non_finite.append(f"binary buffer of {arr.size} floats")
            for msg in messages:
                self.message_count += 1
                if suspect and any(not math.isfinite(v) for v in iter_numbers(msg)):
                    self.non_finite.append(str(msg.get("type")) + " " + str(msg.get("name", "")))
                self._apply(msg)
            self._cond.notify_all()

    def _apply(self, msg: Message) -> None:
        kind = str(msg.get("type", ""))
        name = str(msg.get("name", ""))
        camera = {"SetCameraPositionMessage": ("position", "position"),
                  "SetCameraLookAtMessage": ("look_at", "look_at"),
                  "SetCameraUpDirectionMessage": ("up_direction", "position"),
                  "SetCameraFovMessage": ("fov", "fov")}
        if kind in camera:
            key, field = camera[kind]
            (self.initial_camera if msg.get("initial") else self.camera)[key] = msg[field]
            return
        if kind == "SetPositionMessage":
            self.positions[name] = np.array(msg["position"], float)
        elif kind == "SetOrientationMessage":
            self.orientations[name] = np.array(msg["wxyz"], float)
        elif kind == "RemoveSceneNodeMessage":  # a node goes with its subtree, as in viser
            for store in (self.nodes, self.positions, self.orientations):
                for key in [k for k in store if k == name or k.startswith(name + "/")]:
                    del store[key]
        elif kind.endswith("Message") and "name" in msg and "props" in msg:
            self.nodes[name] = msg
        elif kind == "SceneNodeUpdateMessage" and name in self.nodes:
            self.nodes[name].setdefault("props", {}).update(msg.get("updates", {}))
        elif kind == "GuiRemoveMessage":
            self.gui.pop(str(msg.get("uuid", "")), None)
        elif kind == "GuiUpdateMessage":
            self.gui.setdefault(msg["uuid"], {}).setdefault("props", {}).update(msg["updates"])
        elif "uuid" in msg and "props" in msg:
            self.gui[msg["uuid"]] = msg

    # -------------------------------------------------------------- queries
    def wait_for(self, predicate: Callable[[WireClient], bool], timeout_s: float) -> bool:
        """Block until ``predicate(self)`` holds (checked after every frame) [s]."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate(self):
                remaining = deadline - time.monotonic()
                if remaining <= 0.0 or self.closed:
                    return predicate(self)
                self._cond.wait(min(remaining, 0.1))
            return True

    def local_pose(self, name: str) -> pin.SE3:
        """Pose of node ``name`` in its parent (identity until the server sets it)."""
        p = self.positions.get(name, np.zeros(3))
        w, x, y, z = self.orientations.get(name, np.array([1.0, 0.0, 0.0, 0.0]))
        return pin.SE3(pin.Quaternion(w, x, y, z).toRotationMatrix(), np.array(p, float))

    def world_pose(self, name: str) -> pin.SE3:
        """World pose of node ``name``: its chain of parents composed."""
        with self._lock:
            T = pin.SE3.Identity()
            parts = name.strip("/").split("/")
            for k in range(1, len(parts) + 1):
                T = T * self.local_pose("/" + "/".join(parts[:k]))
            return T

    def names(self, suffix: str = "") -> list[str]:
        """Names of the scene nodes created so far that end with ``suffix``."""
        with self._lock:
            return [n for n in self.nodes if n.endswith(suffix)]

    def gui_values(self) -> list[Message]:
        """The GUI components received (creation props merged with updates)."""
        with self._lock:
            return list(self.gui.values())

    # -------------------------------------------------------------- sending
    def send(self, message: Message) -> None:
        """Send one client -> server message (a dict with its ``type``)."""
        assert self._ws is not None
        self._ws.send(msgspec.msgpack.encode(message))

    def send_raw(self, data: bytes | str) -> None:
        """Send one websocket frame as is (binary for bytes, text for str), for fuzzing."""
        assert self._ws is not None
        self._ws.send(data)

    def set_gui(self, label: str, value: object) -> None:
        """Change the GUI input labelled ``label`` as a user would (value or button click)."""
        with self._lock:
            uuids = [u for u, m in self.gui.items() if m.get("props", {}).get("label") == label
                     and str(m.get("type", "")).endswith("Message")
                     and m.get("type") != "GuiFolderMessage"]
        if not uuids:
            raise KeyError(f"no GUI input labelled {label!r}")
        self.send({"type": "GuiUpdateMessage", "uuid": uuids[-1], "updates": {"value": value}})

    def submit_form_of(self, label: str) -> None:
        """Commit the form holding the input labelled ``label``, as Enter in it does."""
        with self._lock:
            containers = [str(m.get("container_uuid", "")) for m in self.gui.values()
                          if m.get("props", {}).get("label") == label]
        if not containers:
            raise KeyError(f"no GUI input labelled {label!r}")
        self.send({"type": "GuiFormSubmitMessage", "uuid": containers[-1]})

    def drag_start(self, name: str) -> None:
        """Begin dragging the gizmo ``name`` (the browser's pointer-down)."""
        self.send({"type": "TransformControlsDragStartMessage", "name": name, "owner": ""})

    def drag_update(self, name: str, position: np.ndarray, wxyz: np.ndarray) -> None:
        """Move the gizmo ``name`` to a pose [m, unit wxyz] during a drag.

        The server echoes a drag to the other clients only, so the pose sent is
        also recorded here (``positions``, ``orientations``).
        """
        p = [float(v) for v in position]
        q = [float(v) for v in wxyz]
        self.send({"type": "TransformControlsUpdateMessage", "name": name, "wxyz": q,
                   "position": p, "owner": ""})
        with self._lock:
            self.positions[name] = np.array(p)
            self.orientations[name] = np.array(q)

    def drag_end(self, name: str) -> None:
        """End dragging the gizmo ``name`` (the browser's pointer-up)."""
        self.send({"type": "TransformControlsDragEndMessage", "name": name, "owner": ""})

    def drag(self, name: str, position: np.ndarray, wxyz: np.ndarray, steps: int = 1) -> None:
        """Drag the gizmo ``name`` to a pose, as the browser does (start, updates, end).

        Intermediate poses interpolate the position linearly from the gizmo's
        current one over ``steps`` updates, sent back to back.
        """
        start = self.positions.get(name, np.asarray(position, float))
        goal = np.asarray(position, float)
        self.drag_start(name)
        for k in range(1, steps + 1):
            self.drag_update(name, start + (goal - start) * (k / steps), wxyz)
        self.drag_end(name)
