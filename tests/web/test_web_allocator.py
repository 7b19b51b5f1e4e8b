"""The server process's C allocator gives large freed blocks back
(:mod:`app.web.allocator`): each case runs in a fresh interpreter, so the threshold
glibc has moved to (or the one fixed) is that case's alone."""

from __future__ import annotations

import subprocess
import sys

import pytest

from app.web import allocator
from tests.support import ROOT

BLOCKS = 16
BLOCK_B = 1 << 20

needs_glibc = pytest.mark.skipif(allocator.heap_kb() is None,
                                 reason="glibc's mallinfo2 is not available here")


def _arena_growth_kb(setup: str) -> int:
    """Growth of the C heap's arenas [kB] in a fresh interpreter that allocates
    :data:`BLOCKS` blocks of :data:`BLOCK_B`, each followed by a small block kept
    alive (as a connection's buffers are followed by longer-lived objects), then frees
    the large ones; ``setup`` runs first."""
    code = f"""
from app.web import allocator
{setup}
before = allocator.heap_kb()
pins, blocks = [], []
for _ in range({BLOCKS}):
    blocks.append(bytearray({BLOCK_B}))
    pins.append(bytearray(4096))
del blocks
after = allocator.heap_kb()
print(after["arenas"] - before["arenas"])
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=ROOT, timeout=120)
    return int(out.stdout.split()[-1])


@needs_glibc
def test_large_blocks_freed_are_given_back() -> None:
    total_kb = BLOCKS * BLOCK_B // 1024
    # The threshold glibc moves to after it has freed a large mapped block (up to
    # 32 MB): the large blocks come from the arena, and stay there once freed, under
    # the small blocks allocated after them.
    raised = _arena_growth_kb(f"import ctypes; ctypes.CDLL('libc.so.6').mallopt("
                              f"{allocator.M_MMAP_THRESHOLD}, 32 << 20)")
    fixed = _arena_growth_kb("assert allocator.return_large_blocks()")
    assert raised >= total_kb // 2, raised
    assert fixed < total_kb // 4, fixed


@needs_glibc
def test_the_threshold_is_fixed_once_and_the_heap_read() -> None:
    assert allocator.return_large_blocks() and allocator.return_large_blocks()
    heap = allocator.heap_kb()
    assert heap is not None and set(heap) == {"arenas", "in_use", "free", "mapped"}
    assert all(v >= 0 for v in heap.values()) and heap["in_use"] <= heap["arenas"]
