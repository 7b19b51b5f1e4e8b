"""``--set dotted.key=value`` overrides, applied onto the raw TOML document before it is
validated, so that they are checked exactly like the file itself."""

from __future__ import annotations

import copy
import sys
from collections.abc import Iterable, Mapping
from typing import Any

from app.scenario.rules import one_line, show

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10 fallback declared in pyproject.toml
    import tomli as tomllib

Override = tuple[list[str], object]
"""A parsed ``--set``: the key path and the value."""


def parse_overrides(items: Iterable[str] | None) -> list[Override]:
    """Parse ``--set`` strings ``dotted.key=value``.

    The value is read as a TOML value (``false``, ``0.02``, ``[0, 0, 1]``, ``"circle"``);
    if that fails it is kept as a bare string (so ``scenario.name=Case I`` works).

    Args:
        items: the override strings (``None`` means none).

    Returns:
        ``(key_path, value)`` pairs, in order.

    Raises:
        ScenarioError: an item has no ``=`` or an empty key part.
    """
    parsed: list[Override] = []
    for item in items or ():
        key, sep, text = item.partition("=")
        path = [part.strip() for part in key.split(".")]
        if not sep or not all(path):
            raise one_line(f"--set: expected dotted.key=value, got {item!r}")
        parsed.append((path, _override_value(text.strip())))
    return parsed


def _override_value(text: str) -> object:
    """Read ``text`` as one TOML value, or return it unchanged if it is not one."""
    try:
        document = tomllib.loads(f"value = {text}")
    except tomllib.TOMLDecodeError:
        return text
    return document["value"] if len(document) == 1 else text


def apply_overrides(raw: Mapping[str, Any], parsed: Iterable[Override]) -> dict[str, Any]:
    """Return a deep copy of ``raw`` with the overrides set (missing tables are created).

    Args:
        raw: the TOML document.
        parsed: output of :func:`parse_overrides`.

    Returns:
        The modified copy; ``raw`` is untouched.

    Raises:
        ScenarioError: an override descends into a value that is not a table.
    """
    document = copy.deepcopy(dict(raw))
    for path, value in parsed:
        node = document
        for depth, key in enumerate(path[:-1], start=1):
            node = node.setdefault(key, {})
            if not isinstance(node, dict):
                where = ".".join(path[:depth])
                raise one_line(f"--set {'.'.join(path)}: {where} is not a table, got {show(node)}")
        node[path[-1]] = copy.deepcopy(value)
    return document
