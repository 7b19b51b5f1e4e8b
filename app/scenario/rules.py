"""Table-driven validation of a scenario's TOML values: the rules and the one-line error.

Each TOML table has a dict of *rules* (key -> converter).  A converter takes the raw
value and its dotted path and returns the typed value, or raises :class:`Invalid`
with a message naming that path; :func:`app.scenario.loader.parse_scenario` turns it
into one :class:`~app.errors.ScenarioError` line ``<file>: <dotted.field>: <problem>,
got <value>``.  Keys absent from the file are left out, so the defaults come from
the dataclasses of :mod:`app.scenario.spec`.
"""

from __future__ import annotations

import difflib
import math
import operator
import re
from collections.abc import Callable, Collection, Iterable, Mapping
from typing import Any, NoReturn

from app.errors import ScenarioError
from app.scenario import ranges
from app.scenario.spec import Vec3

Rule = Callable[[object, str], Any]
"""Converter of one raw TOML value, given its dotted path."""

NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]*")
_NOTHING = object()


class Invalid(Exception):
    """Internal: a field is invalid; the message still lacks the file name."""


def show(value: object, limit: int = 80) -> str:
    """Return ``repr(value)``, shortened to ``limit`` characters."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def fail(where: str, what: str, value: object = _NOTHING) -> NoReturn:
    """Raise the internal error for the field at dotted path ``where``."""
    got = "" if value is _NOTHING else f", got {show(value)}"
    raise Invalid(f"{where or '(top level)'}: {what}{got}")


def dotted(where: str, key: str) -> str:
    """Return the dotted path of ``key`` inside the table at ``where``."""
    return f"{where}.{key}" if where else key


def one_line(message: str) -> ScenarioError:
    """Build the public error, with line breaks collapsed so that it is one line."""
    return ScenarioError(" ".join(message.splitlines()))


def as_table(
    value: object, where: str, allowed: Collection[str] | None = None, context: str = ""
) -> dict[str, Any]:
    """Check that ``value`` is a table whose keys are all in ``allowed``.

    Args:
        value: the raw value.
        where: its dotted path.
        allowed: permitted keys; ``None`` accepts any key.
        context: appended to "unknown key", e.g. ``" for kind 'fixed'"``.

    Returns:
        The table itself.
    """
    if not isinstance(value, dict):
        fail(where, "must be a table", value)
    if allowed is None:
        return value
    for key, item in value.items():
        if key not in allowed:
            what = "unknown table" if isinstance(item, dict) else "unknown key"
            close = difflib.get_close_matches(key, list(allowed), n=1, cutoff=0.75)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            fail(dotted(where, key), what + context + hint, item)
    return value


def read_table(
    value: object,
    where: str,
    rules: Mapping[str, Rule],
    required: Iterable[str] = (),
    context: str = "",
) -> dict[str, Any]:
    """Validate a table against ``rules`` and convert the keys it contains.

    Args:
        value: the raw table.
        where: its dotted path.
        rules: converter of each permitted key.
        required: keys that must be present.
        context: see :func:`as_table`.

    Returns:
        Converted values of the keys present, ready for ``Dataclass(**result)``.
    """
    table = as_table(value, where, rules, context)
    for key in required:
        if key not in table:
            fail(dotted(where, key), "required key is missing")
    return {key: rules[key](item, dotted(where, key)) for key, item in table.items()}


def number_in(
    *,
    gt: float | None = None,
    ge: float | None = None,
    lt: float | None = None,
    le: float | None = None,
    unit: str = "",
) -> Rule:
    """Rule for a finite number (int or float, not bool) within optional bounds.

    ``unit`` (e.g. ``"m"``) is named in the message of an out-of-range value.
    """
    checks = [
        (test, f"{symbol} {bound!r}", bound)
        for test, symbol, bound in (
            (operator.gt, ">", gt),
            (operator.ge, ">=", ge),
            (operator.lt, "<", lt),
            (operator.le, "<=", le),
        )
        if bound is not None
    ]

    def read(value: object, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(where, "must be a number", value)
        try:
            number = float(value)
        except OverflowError:
            number = math.inf
        if not math.isfinite(number):
            fail(where, "must be finite", value)
        if not all(test(number, bound) for test, _, bound in checks):
            suffix = f" [{unit}]" if unit else ""
            fail(where, "must be " + " and ".join(text for _, text, _ in checks) + suffix,
                 value)
        return number

    return read


number = number_in()


def boolean(value: object, where: str) -> bool:
    """Rule for a TOML boolean (``true``/``false``; numbers are rejected)."""
    if not isinstance(value, bool):
        fail(where, "must be a boolean (true or false)", value)
    return value


def string(value: object, where: str) -> str:
    """Rule for a string."""
    if not isinstance(value, str):
        fail(where, "must be a string", value)
    return value


def one_of(*options: object) -> Rule:
    """Rule for a value equal to, and of the same type as, one of ``options``."""

    def read(value: object, where: str) -> Any:
        if not any(type(value) is type(opt) and value == opt for opt in options):
            fail(where, "must be one of " + ", ".join(map(repr, options)), value)
        return value

    return read


def numbers(value: object, where: str, lengths: Collection[int]) -> tuple[float, ...]:
    """Convert an array of finite numbers whose length is one of ``lengths``."""
    if not isinstance(value, (list, tuple)):
        fail(where, "must be an array of numbers", value)
    if len(value) not in lengths:
        counts = " or ".join(map(str, lengths))
        fail(where, f"must have {counts} numbers, not {len(value)}", value)
    return tuple(number(item, f"{where}[{i}]") for i, item in enumerate(value))


def vec3(*, nonzero: bool = False, bound: float = ranges.WORKSPACE_M, unit: str = "m") -> Rule:
    """Rule for ``[x, y, z]`` with every component within ``+-bound``; ``nonzero``
    rejects vectors of norm below 1e-6 (directions)."""

    def read(value: object, where: str) -> Vec3:
        x, y, z = numbers(value, where, (3,))
        if max(abs(x), abs(y), abs(z)) > bound:
            fail(where, f"must have every component within [{-bound:g}, {bound:g}] [{unit}]",
                 value)
        if nonzero and math.sqrt(x * x + y * y + z * z) < 1e-6:
            fail(where, "must have a nonzero norm", value)
        return (x, y, z)

    return read


point = vec3()
angles = vec3(bound=ranges.ANGLE_RAD, unit="rad")
direction = vec3(nonzero=True, bound=1e3, unit="")

def choose(
    table: dict[str, Any], where: str, key: str, options: Collection[str], default: str = ""
) -> str:
    """Read the selector ``key`` (``kind``, ``motion``) that picks a table's rules."""
    if key not in table and not default:
        fail(dotted(where, key), "required key is missing")
    return one_of(*options)(table.get(key, default), dotted(where, key))


def named(value: object, where: str, read: Callable[[str, object, str], Any],
          check: Callable[[str, str], None] | None = None) -> tuple[Any, ...]:
    """Read a table of named sub-tables (arms, obstacles) with ``read(name, raw, path)``;
    ``check(name, path)`` replaces the default name rule (:data:`NAME`)."""
    items = []
    for name, raw in as_table(value, where).items():
        path = dotted(where, name)
        if check is not None:
            check(name, path)
        elif not NAME.fullmatch(name):
            fail(path, f"name must match {NAME.pattern}", name)
        items.append(read(name, raw, path))
    return tuple(items)
