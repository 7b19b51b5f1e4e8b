"""The server process's C allocator: large blocks go back to the system when freed.

Each page's connection costs the server a few MB of C memory while it is open: the
two compression contexts of viser's senders (``zstandard.ZstdCompressor``, about
0.7 MB each once used), the compressed frames of the scene's replay (up to 2 MB
each) and the websocket's buffers.  glibc serves a block of at least its mmap
threshold (128 kB at start) with a mapping of its own and unmaps it when freed, but
it raises that threshold to the size of every such block freed (up to 32 MB), after
which those blocks come from its heap arenas.  The freed space of an arena is kept
(it is given back only from the top of the heap), and the arena's free space grows
with every peak of pages connecting and leaving: in the soak's loaded phase (30
pages, 10 of them reloading) ``mallinfo2`` counted 30 MB of free space in the arenas
at its start and 188 MB at its end, 360 MB of arenas for 150-290 MB in use, while
Python's own objects (``sys.getallocatedblocks``) and viser's buffers stayed the
same.  The resident memory grew by as much.

:func:`return_large_blocks` fixes the threshold (``mallopt(M_MMAP_THRESHOLD)``), which
also stops glibc moving it and the trim threshold: every block of
:data:`MMAP_THRESHOLD_B` or more is a mapping of its own again, returned when freed.
Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys
import threading

MMAP_THRESHOLD_B = 256 * 1024
"""Blocks of at least this size [bytes] are mapped on their own and unmapped when freed."""
M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameter number of the mmap threshold (``malloc.h``)."""

_lock = threading.Lock()
_applied: bool | None = None


def _libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    if not hasattr(libc, "mallopt") or not hasattr(libc, "gnu_get_libc_version"):
        return None  # not glibc (musl has no mallopt parameters to set)
    return libc


def return_large_blocks() -> bool:
    """Fix glibc's mmap threshold at :data:`MMAP_THRESHOLD_B` for this process (once);
    whether it is fixed (``False`` where the C library is not glibc)."""
    global _applied
    with _lock:
        if _applied is None:
            libc = _libc()
            _applied = bool(libc is not None
                            and libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD_B) == 1)
        return _applied


class MallocInfo(ctypes.Structure):
    """glibc's ``struct mallinfo2``."""

    _fields_ = [(name, ctypes.c_size_t) for name in (
        "arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
        "uordblks", "fordblks", "keepcost")]


def heap_kb() -> dict[str, int] | None:
    """This process's C heap [kB]: ``arenas`` (the heap arenas' size), ``in_use`` and
    ``free`` in them, ``mapped`` (blocks mapped on their own); ``None`` where it cannot
    be read (not glibc, or glibc older than 2.33)."""
    libc = _libc()
    if libc is None or not hasattr(libc, "mallinfo2"):
        return None
    libc.mallinfo2.restype = MallocInfo
    info = libc.mallinfo2()
    return {"arenas": int(info.arena) // 1024, "in_use": int(info.uordblks) // 1024,
            "free": int(info.fordblks) // 1024, "mapped": int(info.hblkhd) // 1024}
