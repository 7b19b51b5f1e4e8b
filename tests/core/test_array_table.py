"""Arrays passed to a compiled call as one table of addresses (app.control.array_table):
the kernel reads and writes the very arrays, and a table that would make it read
memory as the wrong type is refused when it is built."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numba import njit

from app.control.array_table import ArrayTable, b1, b2, f1, f2, f3, f4, i1, i2, kind_of


@njit(cache=False)
def _touch(t: np.ndarray) -> tuple[float, float, float, float, int, int, bool, bool]:
    """Read one entry of every reader's array and write one into the 4-D one."""
    a, b, c, d = f1(t, 0), f2(t, 1), f3(t, 2), f4(t, 3)
    e, f, g, h = i1(t, 4), i2(t, 5), b1(t, 6), b2(t, 7)
    d[-1, -1, -1, -1] = 7.5
    return (a[-1], b[-1, -1], c[-1, -1, -1], d[0, 0, 0, 0], e[-1], f[-1, -1], g[-1], h[-1, -1])


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(1, 4), min_size=4, max_size=4), st.integers(0, 10_000))
def test_a_kernel_reads_and_writes_the_arrays_themselves(dims: list[int], seed: int) -> None:
    rng = np.random.default_rng(seed)
    arrays = (rng.normal(size=dims[:1]), rng.normal(size=dims[:2]), rng.normal(size=dims[:3]),
              rng.normal(size=dims), rng.integers(-9, 9, size=dims[:1]),
              rng.integers(-9, 9, size=dims[:2]), rng.random(dims[:1]) < 0.5,
              rng.random(dims[:2]) < 0.5)
    table = ArrayTable(arrays, [kind_of(a) for a in arrays], "test")
    before = arrays[3].copy()
    got = _touch(table.rows)
    before[-1, -1, -1, -1] = 7.5
    assert np.array_equal(arrays[3], before)  # written in place
    want = (arrays[0][-1], arrays[1][-1, -1], arrays[2][-1, -1, -1], before[0, 0, 0, 0],
            arrays[4][-1], arrays[5][-1, -1], arrays[6][-1], arrays[7][-1, -1])
    assert got == pytest.approx(want, rel=0, abs=0)


@pytest.mark.parametrize(("array", "kind", "why"), [
    (np.zeros((3, 4)).T, "f2", "not C-contiguous"),
    (np.zeros((3, 4))[:, ::2], "f2", "not C-contiguous"),
    (np.zeros(3, dtype=np.int64), "f1", "is i1"),
    (np.zeros(3), "f2", "is f1"),
    (np.zeros(3, dtype=np.float32), "f1", "is ?1"),
    (np.zeros(3, dtype=np.int32), "i1", "is ?1"),
    (np.zeros((1, 1, 1, 1, 1)), "f4", "is ?5"),
    ([1.0, 2.0], "f1", "is list"),
])
def test_an_array_of_another_kind_or_layout_is_refused(array: object, kind: str,
                                                       why: str) -> None:
    with pytest.raises(TypeError, match=re.escape(why)):
        ArrayTable([array], [kind], "test")  # type: ignore[list-item]


def test_a_kind_for_every_array() -> None:
    with pytest.raises(TypeError, match="2 arrays for 1 kinds"):
        ArrayTable([np.zeros(1), np.zeros(1)], ["f1"], "test")
