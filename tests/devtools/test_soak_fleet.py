"""The soak's fleet of simulated clients: how it is split over processes, and the
wire client's cheap check for non-finite numbers in what the server sends."""

from __future__ import annotations

import math
import struct

import msgspec.msgpack
import numpy as np
import pytest
import zstandard
from hypothesis import given, settings
from hypothesis import strategies as st

from app.devtools.soak_fleet import FleetResult, split_fleet
from app.devtools.wire_client import WireClient, decode_frame, may_hold_non_finite


@settings(max_examples=300, deadline=None)
@given(clients=st.integers(1, 60), draggers=st.integers(0, 60), reloaders=st.integers(0, 60),
       per=st.integers(1, 9))
def test_the_split_keeps_every_client_and_the_first_phase_client(
        clients: int, draggers: int, reloaders: int, per: int) -> None:
    draggers = min(draggers, clients)
    reloaders = min(reloaders, clients - draggers)
    shares = split_fleet(clients, draggers, reloaders, per)
    assert all(1 <= s.clients <= per for s in shares)
    assert all(s.draggers in (0, s.clients) and s.reloaders in (0, s.clients)
               and not (s.draggers and s.reloaders) for s in shares)  # one kind a process
    assert sum(s.draggers for s in shares) == draggers
    assert sum(s.reloaders for s in shares) == reloaders
    # the first phase's client always stays (Fleet.connect_first), so at least one does
    assert sum(s.clients for s in shares) == max(clients - reloaders, 1) + reloaders
    assert [s.first for s in shares] == [True] + [False] * (len(shares) - 1)
    assert shares[0].reloaders == 0 and (shares[0].draggers > 0) == (draggers > 0)
    # every dragger and reloader keeps its fleet-wide number: seeds and land keys
    keys = [s.first_dragger + k for s in shares for k in range(s.draggers)]
    assert keys == list(range(draggers))
    numbers = [s.first_reloader + k for s in shares for k in range(s.reloaders)]
    assert numbers == list(range(reloaders))


def test_the_split_refuses_an_empty_process() -> None:
    with pytest.raises(ValueError, match="per_process"):
        split_fleet(3, 1, 1, 0)


def test_results_of_the_processes_add_up() -> None:
    a = FleetResult({"target_reachable": 2}, 10, 1, 0, "", 1, ["x"], (11,))
    b = FleetResult({"target_reachable": 1, "obstacle_around": 4}, 5, 2, 3, "msg", 0, [],
                    (12, 13))
    m = a.merged(b)
    assert m.drags == {"target_reachable": 3, "obstacle_around": 4}
    assert (m.updates_sent, m.reloads, m.non_finite, m.disconnects) == (15, 3, 3, 1)
    assert m.first_non_finite == "msg" and m.errors == ["x"] and m.pids == (11, 12, 13)


_FINITE = st.floats(allow_nan=False, allow_infinity=False)
_ANY_FLOAT = st.floats(allow_nan=True, allow_infinity=True)
_NAN_BITS = st.integers(0, 2**52 - 1).map(lambda m: struct.unpack(
    ">d", struct.pack(">Q", (0x7FF << 52) | m))[0])  # NaNs of any payload, and +inf


def _values(floats: st.SearchStrategy[float]) -> st.SearchStrategy[object]:
    leaves = st.one_of(floats, st.integers(-2**40, 2**40), st.text(max_size=8),
                       st.binary(max_size=16), st.booleans(), st.none())
    return st.recursive(leaves, lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=6), inner, max_size=5)),
        max_leaves=30)


def _has_non_finite(obj: object) -> bool:
    if isinstance(obj, float):
        return not math.isfinite(obj)
    if isinstance(obj, dict):
        return any(_has_non_finite(v) for v in obj.values())
    if isinstance(obj, list):
        return any(_has_non_finite(v) for v in obj)
    return False


@settings(max_examples=500, deadline=None)
@given(value=_values(st.one_of(_ANY_FLOAT, _NAN_BITS, st.sampled_from(
    [math.inf, -math.inf, math.nan, -math.nan]))))
def test_the_cheap_check_never_misses_a_non_finite_float64(value: object) -> None:
    packed = msgspec.msgpack.encode(value)
    if _has_non_finite(value):
        assert may_hold_non_finite(packed)


@settings(max_examples=300, deadline=None)
@given(bits=st.integers(0, 2**23 - 1), sign=st.booleans(), before=st.binary(max_size=20))
def test_the_cheap_check_never_misses_a_non_finite_float32(bits: int, sign: bool,
                                                          before: bytes) -> None:
    word = (int(sign) << 31) | (0xFF << 23) | bits
    packed = msgspec.msgpack.encode(before) + b"\xca" + struct.pack(">I", word)
    assert may_hold_non_finite(packed)


@settings(max_examples=200, deadline=None)
@given(values=st.lists(_FINITE, max_size=20))
def test_finite_floats_alone_pass_the_cheap_check_unless_their_bits_look_like_a_marker(
        values: list[float]) -> None:
    """A false alarm costs only the full walk; it needs a marker-like byte run inside
    a number, so a list of finite floats that has none passes."""
    packed = msgspec.msgpack.encode(values)
    body = b"".join(struct.pack(">d", v) for v in values)
    marker_like = any(body[i] in (0xCA, 0xCB) for i in range(len(body)))
    if not marker_like:
        assert not may_hold_non_finite(packed)


def _frame(messages: list[dict[str, object]], buffers: list[np.ndarray]) -> bytes:
    """A server frame as viser sends it: sizes, zstd msgpack, 8-byte aligned buffers."""
    raw = [b.tobytes() for b in buffers]
    inner = msgspec.msgpack.encode({"messages": messages,
                                    "binaryBufferLengths": [len(r) for r in raw]})
    packed = zstandard.ZstdCompressor().compress(inner)
    out = len(inner).to_bytes(8, "little") + len(packed).to_bytes(8, "little") + packed
    for r in raw:
        out += b"\0" * ((8 - len(out) % 8) % 8) + r
    return out


def test_the_client_reports_a_non_finite_number_of_a_message_and_of_a_buffer() -> None:
    client = WireClient("ws://127.0.0.1:1")
    client._handle(_frame([{"type": "SetPositionMessage", "name": "/a",
                            "position": [0.0, 1.0, 2.0]}], []))
    assert client.non_finite == [] and client.message_count == 1
    client._handle(_frame([{"type": "SetPositionMessage", "name": "/b",
                            "position": [0.0, math.nan, 2.0]}], []))
    assert client.non_finite == ["SetPositionMessage /b"]
    points = {"__binary_index": 0, "dtype": "<f4"}
    client._handle(_frame([{"type": "SceneNodeUpdateMessage", "name": "/a",
                            "updates": {"points": points, "scale": 1.0}}],
                          [np.array([1.0, np.inf], np.float32)]))
    assert client.non_finite[1:] == ["binary buffer of 2 floats"]
    messages, arrays = decode_frame(_frame([{"type": "X", "deep": [[{"v": points}]]}],
                                           [np.arange(3, dtype=np.float32)]))
    assert np.array_equal(messages[0]["deep"][0][0]["v"], [0.0, 1.0, 2.0])
    assert len(arrays) == 1
