"""The numba cache key: it follows the kernel sources and what they import, nothing else.

``app/__init__.py`` keys ``NUMBA_CACHE_DIR`` by the files that define kernels and
the ``app`` modules they import (transitively), so an edit in the web front end,
the runner or a docstring of the CLI never recompiles, while an edit of a module a
kernel depends on always does.  The compile notice (printed without a terminal
too) is checked on a fresh install in ``test_wheel.py``.  ``python -m app compile``
(what the Docker image runs at build time) must leave no kernel of a shipped
scene to be compiled at its first start.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import app
from app.runtime.first_start import compiled_count, kernel_count

APP = Path(app.__file__).resolve().parent


def _copy(tmp_path: Path) -> Path:
    root = tmp_path / "app"
    shutil.copytree(APP, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def _relative(paths: list[Path], root: Path) -> set[str]:
    return {p.relative_to(root).as_posix() for p in paths}


def test_kernel_sources_are_the_kernel_modules_and_their_imports() -> None:
    sources = _relative(app._kernel_sources(APP), APP)
    kernels = {p.relative_to(APP).as_posix() for p in APP.rglob("*.py")
               if "from numba import njit" in p.read_text()}
    assert kernels and kernels <= sources
    # what the kernels import, directly or not
    assert {"tasks/base.py", "model/state.py", "model/robot.py"} <= sources
    assert not any(s.startswith(("web/", "sim/", "scenario/")) for s in sources), sources
    assert not {"__init__.py", "cli.py", "control/controller.py", "devtools/bench.py"} & sources


def test_relative_and_function_level_imports_are_followed(tmp_path: Path) -> None:
    root = _copy(tmp_path)
    (root / "extra.py").write_text("X = 1\n")
    (root / "more.py").write_text("Y = 2\n")
    kernels = root / "hqp" / "kernels.py"
    kernels.write_text(kernels.read_text() + "\n\ndef _late():\n    from ..extra import X\n"
                       "    from app import more\n    return X, more\n")
    sources = _relative(app._kernel_sources(root), root)
    assert {"extra.py", "more.py"} <= sources


def test_editing_web_or_sim_code_keeps_the_key(tmp_path: Path) -> None:
    root = _copy(tmp_path)
    key = app._cache_key(root)
    for rel in ("web/panel.py", "sim/runner.py", "cli.py", "control/controller.py", "__init__.py"):
        path = root / rel
        path.write_text(path.read_text() + "\n# an edit\n")
        assert app._cache_key(root) == key, rel


def test_editing_a_kernel_dependency_changes_the_key(tmp_path: Path) -> None:
    root = _copy(tmp_path)
    keys = {app._cache_key(root)}
    for rel in ("tasks/base.py", "hqp/kernels.py", "model/state.py", "control/configuration.py"):
        path = root / rel
        path.write_text(path.read_text() + "\n# an edit\n")
        keys.add(app._cache_key(root))
    assert len(keys) == 5


def test_the_key_depends_on_the_location(tmp_path: Path) -> None:
    a = _copy(tmp_path / "a")
    b = _copy(tmp_path / "b")
    assert app._cache_key(a) != app._cache_key(b)


_PROBE = """
import json, sys
from numba.core.registry import CPUDispatcher
from app.resources import builtin_scenario, builtin_scenarios
from app.scenario import load_scenario
from app.scenario.scene import build_scene
for name in builtin_scenarios():
    build_scene(load_scenario(builtin_scenario(name)))  # its controller runs one cycle
# Then the live loop of every scene under the soak's drags (targets and obstacles
# moved as a browser does): a kernel called with other argument types there (a
# read-only array, another layout) is compiled inside a control cycle.
from app.devtools.drag_bench import run_drag_bench
for name in builtin_scenarios():
    run_drag_bench(builtin_scenario(name), 300, warmup=300)
misses = {}
for mod in list(sys.modules.values()):
    if getattr(mod, "__name__", "").startswith("app"):
        for key, value in vars(mod).items():
            if isinstance(value, CPUDispatcher) and sum(value.stats.cache_misses.values()):
                misses[mod.__name__ + "." + key] = sum(value.stats.cache_misses.values())
print(json.dumps(misses))
"""


def test_compile_leaves_no_kernel_of_a_shipped_scene_to_compile(tmp_path: Path) -> None:
    """Into an empty cache, ``python -m app compile``; then every built-in scene is
    built (and runs its controller's warm-up cycle) and runs its live loop under
    drags without one compilation: no kernel dispatcher of the package reports a
    cache miss.  (A read-only twist of a dragged target once compiled a second
    version of the pose rows in the first drag's cycle: a 1.3 s step.)"""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    compiled = subprocess.run([sys.executable, "-m", "app", "compile"], env=env,
                              capture_output=True, text=True, timeout=1200,
                              stdin=subprocess.DEVNULL)
    assert compiled.returncode == 0, compiled.stdout + compiled.stderr
    # Every kernel of the package is cached: the first start's progress counts them
    # (app.runtime.first_start), and a start with one missing compiles again.
    assert compiled_count(tmp_path / "numba") == kernel_count(), sorted(
        p.name for p in (tmp_path / "numba").rglob("*.nbi"))
    probe = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True,
                           text=True, timeout=600, stdin=subprocess.DEVNULL)
    assert probe.returncode == 0, probe.stderr
    misses = json.loads(probe.stdout.strip().splitlines()[-1])
    assert misses == {}, f"compiled after `compile` (first start or first drags): {misses}"
