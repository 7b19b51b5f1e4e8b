"""DAQP's C entry point, called from compiled kernels without its Python binding.

The installed ``daqp`` extension module is a Cython binding around DAQP's C sources
and exports their functions.  Its ``daqp.solve`` costs ~30 us a call on a level of
the cascade (18 variables, 31-37 rows), of which DAQP's own work is ~11 us: the
rest is the binding (argument conversion, fresh result arrays, a settings struct
filled from keyword arguments, a result dict).  :func:`quadprog` calls
``daqp_quadprog(DAQPResult*, DAQPProblem*, DAQPSettings*)`` directly from a numba
kernel on arrays the caller keeps, with the same settings, so its answers are
DAQP's to the last bit (``tests/core/test_daqp_c.py`` compares every field with
``daqp.solve`` on captured and random levels).

How: the function's address is taken from the extension with :mod:`ctypes` and
given to LLVM under :data:`SYMBOL` (``llvmlite.binding.add_symbol``); kernels declare
it as an external function of that name, so their cached machine code refers to the
symbol, not to an address, and links to this process's copy when it is loaded.

The C structures, as the installed DAQP 0.11 lays them out (its headers are not
shipped; the layout was read from ``daqp_quadprog``'s machine code and from
``daqp_default_settings``'s output, and :func:`check_layout` checks it at import):

* ``DAQPProblem`` (80 bytes): ``int n, m, ms``; pointers ``H, f, A, bupper,
  blower``; ``int *sense, *break_points``; ``int nh, problem_type``.
  ``A`` holds the ``m - ms`` general rows, row-major; ``sense`` (``m`` ints)
  carries the active set in and out and must be zero for a cold start.
* ``DAQPResult``: pointers ``x, lam``; ``double fval, soft_slack``; ``int exitflag,
  iter, nodes``; ``double solve_time, setup_time``.
* ``DAQPSettings``: ``double primal_tol, dual_tol, zero_tol, pivot_tol,
  progress_tol``; ``int cycle_tol, iter_limit``; ``double fval_bound, eps_prox,
  eta_prox, ...`` and more fields after them: a buffer is filled by DAQP's own
  ``daqp_default_settings`` and only the fields set here are written.

DAQP reads its inputs without writing to them (checked by the tests) and
allocates its workspace inside the call.  :func:`check_layout` runs when the first
cascade is built (:class:`app.hqp.qp_solvers.DaqpCalls`), not at import: it compiles
or loads :func:`quadprog`.
"""

from __future__ import annotations

import ctypes
from typing import Any

import daqp
import llvmlite.binding as llvm
import numpy as np
from numba import njit, types

SYMBOL = "hqp_daqp_quadprog"
"""The name the kernels call ``daqp_quadprog`` by."""
SETTINGS_BYTES = 512
"""Size of a settings buffer [bytes] (DAQP 0.11's struct is smaller)."""
PROBLEM_WORDS = 10
"""``DAQPProblem`` as 64-bit words."""
RESULT_WORDS = 10
"""``DAQPResult`` as 64-bit words (its 64 bytes and spare)."""

NOT_CALLED = -100
""":func:`quadprog`'s exit flag when it did not call DAQP: an array too small or not
C-contiguous (DAQP would read or write past it).  DAQP's own flags are -1 to -8 and
1, 2."""

_PRIMAL_TOL = 0  # byte offsets in DAQPSettings
_ITER_LIMIT = 44
_EPS_PROX = 56
_EXITFLAG_WORD = 4  # DAQPResult: exitflag (low half) and iter (high half)

_LIB = ctypes.CDLL(daqp.__file__)
llvm.add_symbol(SYMBOL, ctypes.cast(_LIB.daqp_quadprog, ctypes.c_void_p).value)
_quadprog: Any = types.ExternalFunction(SYMBOL, types.int32(types.intp, types.intp, types.intp))


def settings(primal_tol: float, iter_limit: int, eps_prox: float) -> np.ndarray:
    """A ``DAQPSettings`` buffer: DAQP's defaults with these three fields set (the ones
    ``daqp.solve`` is given by :func:`app.hqp.qp_solvers.daqp_solve`)."""
    buf = np.zeros(SETTINGS_BYTES, dtype=np.uint8)
    _LIB.daqp_default_settings(buf.ctypes.data_as(ctypes.c_void_p))
    buf[_PRIMAL_TOL:_PRIMAL_TOL + 8].view(np.float64)[0] = primal_tol
    buf[_ITER_LIMIT:_ITER_LIMIT + 4].view(np.int32)[0] = iter_limit
    buf[_EPS_PROX:_EPS_PROX + 8].view(np.float64)[0] = eps_prox
    return buf


class LayoutError(RuntimeError):
    """The installed DAQP does not lay out its structures as this module expects."""


def check_layout() -> None:
    """Refuse a DAQP whose defaults or answers are not where this module reads them.

    DAQP's defaults must sit at the offsets :func:`settings` writes, and a small QP
    with a known answer, solved through :func:`quadprog`, must give that answer, its
    exit flag and an iteration count in range.

    Raises:
        LayoutError: with the installed version and what differs.
    """
    buf = np.zeros(SETTINGS_BYTES, dtype=np.uint8)
    _LIB.daqp_default_settings(buf.ctypes.data_as(ctypes.c_void_p))
    primal = float(buf[_PRIMAL_TOL:_PRIMAL_TOL + 8].view(np.float64)[0])
    limit = int(buf[_ITER_LIMIT:_ITER_LIMIT + 4].view(np.int32)[0])
    version = getattr(daqp, "__version__", "of unknown version")
    if not (0.0 < primal < 1e-3 and 10 <= limit <= 10**7):
        raise LayoutError(f"DAQP {version}: default settings read as primal_tol={primal}, "
                          f"iter_limit={limit}; this build knows DAQP 0.11's layout")
    # min 1/2 |x|^2 - x0 - x1  s.t.  x0 + x1 <= 1, -5 <= x <= 5: x = (0.5, 0.5).
    H, f = np.eye(2), np.array([-1.0, -1.0])
    C = np.array([[1.0, 1.0], [1.0, 0.0], [0.0, 1.0]])
    up, lo = np.array([1.0, 5.0, 5.0]), np.array([-1e30, -5.0, -5.0])
    work = Workspace(2, 3)
    exitflag, iterations = quadprog(H, f, C, up, lo, work.x, work.lam, work.sense,
                                    work.problem, work.result, settings(1e-9, 1000, 0.0))
    if exitflag != 1 or not 0 < iterations < 100 or not np.allclose(work.x[:2], 0.5):
        raise LayoutError(f"DAQP {version}: a known QP gave exit flag {exitflag}, "
                          f"{iterations} iterations, x = {work.x[:2]}; this build knows "
                          f"DAQP 0.11's layout")


_CHECKED: list[bool] = []


def check_layout_once() -> None:
    """:func:`check_layout`, the first time in this process."""
    if not _CHECKED:
        check_layout()
        _CHECKED.append(True)


class Workspace:
    """The arrays :func:`quadprog` fills, sized for up to ``n`` variables and ``m``
    constraints (slices of them are passed for a smaller problem)."""

    def __init__(self, n: int, m: int) -> None:
        self.x = np.zeros(max(n, 1))
        self.lam = np.zeros(max(m, 1))
        self.sense = np.zeros(max(m, 1), dtype=np.int32)
        self.problem = np.zeros(PROBLEM_WORDS, dtype=np.int64)
        self.result = np.zeros(RESULT_WORDS, dtype=np.int64)


@njit(cache=True)
def quadprog(H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray,
             blower: np.ndarray, x: np.ndarray, lam: np.ndarray, sense: np.ndarray,
             problem: np.ndarray, result: np.ndarray, settings_buf: np.ndarray
             ) -> tuple[int, int]:
    """``min 1/2 x'Hx + f'x  s.t.  blower <= A x <= bupper`` by DAQP from a cold start
    (every row a general constraint): ``(exitflag, iterations)``; ``x`` (at least
    ``n``) and ``lam`` (at least ``m``) receive the primal and dual solution.

    All arrays C-contiguous: ``H`` (n, n), ``A`` (m, n), float64; ``sense`` int32 (at
    least ``m``); ``problem``, ``result`` int64 scratch (:class:`Workspace`);
    ``settings_buf`` from :func:`settings`.  Infinite bounds are passed as
    ``+-1e30`` (DAQP's own infinity).  Arrays of the wrong size or not contiguous
    are refused (exit flag :data:`NOT_CALLED`) before DAQP sees them.
    """
    n = H.shape[0]
    m = A.shape[0]
    if (H.shape[1] != n or f.shape[0] != n or A.shape[1] != n or bupper.shape[0] < m
            or blower.shape[0] < m or x.shape[0] < n or lam.shape[0] < m
            or sense.shape[0] < m or problem.shape[0] < PROBLEM_WORDS
            or result.shape[0] < RESULT_WORDS or settings_buf.shape[0] < SETTINGS_BYTES):
        return NOT_CALLED, 0
    if not (H.flags.c_contiguous and A.flags.c_contiguous and f.flags.c_contiguous
            and bupper.flags.c_contiguous and blower.flags.c_contiguous
            and x.flags.c_contiguous and lam.flags.c_contiguous
            and sense.flags.c_contiguous and problem.flags.c_contiguous
            and result.flags.c_contiguous and settings_buf.flags.c_contiguous):
        return NOT_CALLED, 0
    for i in range(m):
        sense[i] = 0
    problem[0] = n | (m << 32)  # n, m
    problem[1] = 0  # ms (no simple bounds) and padding
    problem[2] = H.ctypes.data
    problem[3] = f.ctypes.data
    problem[4] = A.ctypes.data
    problem[5] = bupper.ctypes.data
    problem[6] = blower.ctypes.data
    problem[7] = sense.ctypes.data
    problem[8] = 0  # break_points
    problem[9] = 0  # nh, problem_type (a QP)
    for i in range(result.shape[0]):
        result[i] = 0
    result[0] = x.ctypes.data
    result[1] = lam.ctypes.data
    _quadprog(result.ctypes.data, problem.ctypes.data, settings_buf.ctypes.data)
    word = result[_EXITFLAG_WORD]
    exitflag = word & 0xFFFFFFFF
    if exitflag >= 0x80000000:
        exitflag -= 0x100000000
    return exitflag, (word >> 32) & 0xFFFFFFFF
