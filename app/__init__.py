"""Hierarchical QP collision avoidance for surgical manipulators (1 to 4 arms).

The package is laid out by responsibility:

- :mod:`app.model`     pinocchio arm+tool models, coal collision geometry, kinematic state;
- :mod:`app.control.settings`    the controller's configuration records and per-cycle inputs;
- :mod:`app.control.configuration` one cycle's kinematics, pose rows and collision pairs;
- :mod:`app.tasks`     task objects, one per module (RCM, tracking, hold, orientation,
                        avoidance, manipulability, joint centering);
- :mod:`app.limits`    joint limits, velocity damper, insertion limits (inequalities);
- :mod:`app.control.hierarchy` levels as lists of tasks and limits, QP sizes derived from them;
- :mod:`app.hqp`       the prioritised cascade of level QPs (DAQP first, a primal
                        active set and proxsuite as fallbacks; numba kernels);
- :mod:`app.control.controller` the default hierarchy and the control cycle;
- :mod:`app.scenario`  TOML scenario files, trajectories and obstacle motion;
- :mod:`app.sim`       headless runs, metrics, plots and the report;
- :mod:`app.web`       the viser teleoperation front end (the only UI code);
- :mod:`app.resources` the shipped tool URDF and built-in scenarios (package data).
"""

import signal as _signal
import sys as _sys

if _sys.argv[:1] == ["-m"]:  # ``python -m app...`` is importing its package
    # Ctrl-C while the package and its libraries import (pinocchio, coal, viser: a
    # second or more on a loaded machine) ends the process at once, as SIGTERM does:
    # Python's handler would raise KeyboardInterrupt inside some library's import,
    # and one that catches it there (trimesh wraps failed optional imports) is left
    # half imported.  Only then: a program that imports the package keeps its own
    # handler.  app.cli.main puts Python's back for the commands.
    _signal.signal(_signal.SIGINT, _signal.SIG_DFL)

import ast as _ast  # noqa: E402
import contextlib as _contextlib  # noqa: E402
import hashlib as _hashlib
import os as _os
import tempfile as _tempfile
from pathlib import Path as _Path

# The controller works on matrices of at most ~30 x 30: multi-threaded BLAS only
# adds wake-up latency and steals the second core from the control loop.  Set
# before numpy is first imported (``python -m app`` imports this package first);
# an explicit environment setting wins.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_var, "1")


def _module_file(root: _Path, module: str) -> _Path | None:
    """The source file of ``app.<...>`` under ``root`` (the ``app`` directory), if any."""
    parts = module.split(".")[1:]
    base = root.joinpath(*parts)
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if parts and candidate.is_file():
            return candidate
    return None


def _import_statements(source: str) -> list[_ast.stmt]:
    """The import statements of a module, at any indentation.

    Parsing whole modules at every start would dominate the import of ``app``, so
    only the lines that begin an import (with their bracketed continuation lines)
    are parsed; a line of prose in a docstring that happens to start with ``from``
    does not parse and is skipped.
    """
    lines = source.splitlines()
    found: list[_ast.stmt] = []
    i = 0
    while i < len(lines):
        text = lines[i].lstrip()
        i += 1
        if not text.startswith(("from ", "import ")):
            continue
        while text.count("(") > text.count(")") and i < len(lines):
            text += "\n" + lines[i]
            i += 1
        with _contextlib.suppress(SyntaxError):
            found += _ast.parse(text).body
    return found


def _app_imports(root: _Path, path: _Path) -> set[_Path]:
    """The files of the ``app`` modules that the module at ``path`` imports (at any
    depth, relative imports included)."""
    package = ["app", *path.relative_to(root).with_suffix("").parts]
    package.pop()  # the module itself, or the ``__init__`` of a package
    names: list[str] = []
    for node in _import_statements(path.read_text(encoding="utf-8")):
        if isinstance(node, _ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, _ast.ImportFrom):
            if node.level:
                prefix = ".".join(package[: len(package) - node.level + 1])
                base = f"{prefix}.{node.module}" if node.module else prefix
            else:
                base = node.module or ""
            names.append(base)
            names += [f"{base}.{a.name}" for a in node.names]  # submodules
    found = set()
    for name in names:
        if name.split(".")[0] == "app":
            target = _module_file(root, name)
            if target is not None:
                found.add(target)
    return found


def _kernel_sources(root: _Path) -> list[_Path]:
    """The files that define numba kernels (import from numba and use ``njit``) and,
    transitively, the ``app`` modules they import: what compiled code can depend on."""
    todo = []
    for path in root.rglob("*.py"):
        source = path.read_bytes()
        if b"njit" in source and b"numba" in source and path != root / "__init__.py":
            todo.append(path)
    seen: set[_Path] = set()
    while todo:
        path = todo.pop()
        if path in seen:
            continue
        seen.add(path)
        todo += _app_imports(root, path)
    return sorted(seen)


def _cache_key(root: _Path) -> str:
    """Hash of the package location and of the sources its kernels depend on.

    numba's own cache only checks the file that defines a kernel: a kernel that
    calls kernels from other modules (``app.tasks.rcm``) would keep running stale
    machine code after those change.  The key hashes the kernel modules and every
    ``app`` module they import, transitively (:func:`_kernel_sources`), so an edit
    there recompiles everything once, and an edit anywhere else (the web front
    end, the runner, the CLI) recompiles nothing.  numba files its cache by source
    path, so the location is part of the key: another install compiles afresh.
    """
    digest = _hashlib.sha1(str(root.resolve()).encode() + b"\0")
    for path in _kernel_sources(root):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def _numba_cache_dir() -> str:
    """``$XDG_CACHE_HOME/hqp-surgery/numba/<key>`` (``~/.cache`` by default, the temp
    directory when neither is writable); see :func:`_cache_key`."""
    base = _os.environ.get("XDG_CACHE_HOME") or _os.path.join(_os.path.expanduser("~"), ".cache")
    if not _os.access(_os.path.dirname(base) or ".", _os.W_OK) and not _os.access(base, _os.W_OK):
        base = _tempfile.gettempdir()
    return _os.path.join(base, "hqp-surgery", "numba", _cache_key(_Path(__file__).parent))


_os.environ.setdefault("NUMBA_CACHE_DIR", _numba_cache_dir())

__version__ = "0.1.0"
