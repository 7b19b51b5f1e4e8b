"""What the commands of :mod:`app.cli` share: the first start's one-line notice that the
numba kernels are about to be compiled, and a scenario's warnings on stderr."""

from __future__ import annotations

import os
import sys

from app.runtime.first_start import cache_dir, compiled_count
from app.scenario import Scenario, scenario_warnings


def _cache_is_empty() -> bool:
    """Whether the kernel cache of this version holds no compiled kernel yet (numba
    creates the directory as soon as a kernel module is imported, so look inside)."""
    return cache_dir() is not None and compiled_count() == 0


_COLD_CACHE = False
"""Set by :func:`app.cli.main` (:func:`note_cache`) before any kernel module is imported."""


def note_cache() -> None:
    """Read whether the kernel cache is empty, for :func:`_compile_notice`."""
    global _COLD_CACHE
    _COLD_CACHE = _cache_is_empty()


def _compile_notice() -> None:
    """One line on stderr (terminal or not: nohup, ``docker logs``) when the kernels are
    about to be compiled; called once the arguments are known to be good."""
    if _COLD_CACHE:
        print(f"first start of this version: compiling the numba kernels (~95 s of CPU, "
              f"once; cached in {os.environ.get('NUMBA_CACHE_DIR')})", file=sys.stderr,
              flush=True)


def _print_warnings(scenario: Scenario) -> None:
    for line in scenario_warnings(scenario):
        print(f"warning: {line}", file=sys.stderr)

