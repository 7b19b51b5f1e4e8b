"""Files shipped with the package: the tool URDF and the built-in scenarios.

The repository keeps them in the top-level ``assets/`` and ``scenarios/``; the
build installs those as the data packages ``app.assets`` and ``app.scenarios``
(``pyproject.toml``), so they are found through :mod:`importlib.resources` in a
wheel install and an editable install alike.  Only when ``app`` is imported
straight from a checkout without being installed (``PYTHONPATH=.``) are the
checkout's directories used instead.

A scenario is named on the command line either by a path or by the name of a
built-in scenario (``case1_tracking``, with or without ``.toml``); an existing
path wins (:func:`resolve_scenario`).
"""

from __future__ import annotations

import functools
import importlib.resources
from pathlib import Path

from app.errors import HqpError, ScenarioError

_CHECKOUT = Path(__file__).resolve().parents[1]


@functools.cache
def _data_dir(package: str, checkout_name: str) -> Path:
    """The directory of the data package ``package`` on the file system."""
    try:
        root = importlib.resources.files(package)
    except ModuleNotFoundError:
        root = None
    if isinstance(root, Path) and root.is_dir():
        return root
    fallback = _CHECKOUT / checkout_name
    if fallback.is_dir():
        return fallback
    raise HqpError(f"package data {package} not found (broken install?): "
                   f"reinstall hqp-surgery")


def assets_dir() -> Path:
    """Directory holding ``surgical_tool.urdf``."""
    return _data_dir("app.assets", "assets")


def scenario_dir() -> Path:
    """Directory holding the built-in ``*.toml`` scenarios."""
    return _data_dir("app.scenarios", "scenarios")


def builtin_scenarios() -> list[str]:
    """Names of the built-in scenarios (file stems, sorted)."""
    return sorted(p.stem for p in scenario_dir().glob("*.toml"))


def builtin_scenario(name: str) -> Path:
    """Path of the built-in scenario ``name`` (``teleop`` or ``teleop.toml``)."""
    return scenario_dir() / f"{name.removesuffix('.toml')}.toml"


def resolve_scenario(arg: str | Path) -> Path:
    """The scenario file meant by a command-line argument: a path, or a built-in name.

    Raises:
        ScenarioError: ``arg`` is neither an existing path nor a built-in name
            (one line listing the built-in names).
    """
    path = Path(arg)
    if path.exists():
        return path
    name = str(arg)
    if len(path.parts) == 1 and name.removesuffix(".toml") in builtin_scenarios():
        return builtin_scenario(name)
    raise ScenarioError(f"{name}: no such file and no built-in scenario of that name "
                        f"(built-in: {', '.join(builtin_scenarios())})")
