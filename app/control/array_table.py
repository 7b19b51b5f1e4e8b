"""Many arrays as one argument of a compiled call: a table of their addresses and shapes.

A numba call unboxes every array argument (~0.07 us an array on our machines): the
controller's two calls for the rows took 128 of them, ~9 us a cycle.  An
:class:`ArrayTable` is one ``int64`` array, a row per array (its data address and up
to four dimensions); a kernel rebuilds each array from its row with the readers
below (:func:`numba.carray` on the address: a view of the same memory, no copy).
Passing the table costs one argument (~0.3 us for 60 arrays instead of ~4.5 us).

The table keeps a reference to every array, so the memory it points to lives as
long as the table.  Each array must be C-contiguous and of the kind (type and number
of dimensions) the kernel reads its row as: :class:`ArrayTable` checks both when it
is built and raises ``TypeError`` otherwise, since a row read as another kind would
read memory as the wrong type.  A table points at the arrays it was given: an owner
that replaces an array (instead of writing into it) must build a new table.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
from numba import carray, types
from numba.extending import intrinsic, register_jitable

_DTYPES = {"f": np.dtype(np.float64), "i": np.dtype(np.int64), "b": np.dtype(np.bool_)}


def _pointer_at(element: types.Type) -> Callable[[int], Any]:
    """An intrinsic that turns an integer address into a pointer to ``element``s."""

    @intrinsic
    def pointer_at(typingctx, address):  # type: ignore[no-untyped-def]
        sig = types.CPointer(element)(types.int64)

        def codegen(context, builder, signature, args):  # type: ignore[no-untyped-def]
            return builder.inttoptr(args[0], context.get_value_type(signature.return_type))

        return sig, codegen

    return cast("Callable[[int], Any]", pointer_at)


_float_pointer = _pointer_at(types.float64)
_int_pointer = _pointer_at(types.int64)
_bool_pointer = _pointer_at(types.boolean)  # one byte each, as numpy's bool_

# The readers are overloads (register_jitable), not kernels: only kernels call them,
# and an overload is typed with a plain int row first.  A kernel called with a
# constant row (``f3(t, 16)``) is typed with the literal 16 and compiles once per
# row: as kernels the readers compiled 106 times in the controller's calls, ~11 s of
# a first start.  Each now compiles once, when the first kernel that reads a table
# does (nothing at import: the server binds its port first).


@register_jitable
def f1(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` of table ``t`` as a 1-D ``float64`` array."""
    return carray(_float_pointer(t[k, 0]), (t[k, 1],))


@register_jitable
def f2(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 2-D ``float64`` array."""
    return carray(_float_pointer(t[k, 0]), (t[k, 1], t[k, 2]))


@register_jitable
def f3(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 3-D ``float64`` array."""
    return carray(_float_pointer(t[k, 0]), (t[k, 1], t[k, 2], t[k, 3]))


@register_jitable
def f4(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 4-D ``float64`` array."""
    return carray(_float_pointer(t[k, 0]), (t[k, 1], t[k, 2], t[k, 3], t[k, 4]))


@register_jitable
def i1(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 1-D ``int64`` array."""
    return carray(_int_pointer(t[k, 0]), (t[k, 1],))


@register_jitable
def i2(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 2-D ``int64`` array."""
    return carray(_int_pointer(t[k, 0]), (t[k, 1], t[k, 2]))


@register_jitable
def b1(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 1-D boolean array."""
    return carray(_bool_pointer(t[k, 0]), (t[k, 1],))


@register_jitable
def b2(t: np.ndarray, k: int) -> np.ndarray:
    """Row ``k`` as a 2-D boolean array."""
    return carray(_bool_pointer(t[k, 0]), (t[k, 1], t[k, 2]))


def kind_of(a: np.ndarray) -> str:
    """The reader an array needs: ``f``, ``i`` or ``b`` and its number of dimensions."""
    for letter, dtype in _DTYPES.items():
        if a.dtype == dtype and 1 <= a.ndim <= 4:
            return f"{letter}{a.ndim}"
    return f"?{a.ndim}"


class ArrayTable:
    """The rows of a compiled call's arrays (module docstring).

    Args:
        arrays: the arrays, in the order the kernel reads them.
        kinds: for each, the reader the kernel uses (``"f3"``: :func:`f3` ...).
        what: the call's name, for the error message.

    Raises:
        TypeError: an array is not C-contiguous, or not of its kind.
    """

    def __init__(self, arrays: Sequence[np.ndarray], kinds: Sequence[str], what: str) -> None:
        if len(arrays) != len(kinds):
            raise TypeError(f"{what}: {len(arrays)} arrays for {len(kinds)} kinds")
        rows = np.zeros((len(arrays), 5), dtype=np.int64)
        for k, (a, kind) in enumerate(zip(arrays, kinds, strict=True)):
            if not isinstance(a, np.ndarray) or kind_of(a) != kind or not 1 <= a.ndim <= 4:
                got = kind_of(a) if isinstance(a, np.ndarray) else type(a).__name__
                raise TypeError(f"{what}: array {k} is {got}, the kernel reads it as {kind}")
            if not a.flags.c_contiguous:
                raise TypeError(f"{what}: array {k} is not C-contiguous")
            rows[k, 0] = a.ctypes.data
            rows[k, 1:1 + a.ndim] = a.shape
        self.rows = rows
        """(n, 5) ``int64``: each array's address and dimensions (the kernel's argument)."""
        self._arrays = tuple(arrays)  # keeps the memory the rows point to alive

    def __len__(self) -> int:
        return len(self._arrays)
