"""Sweep specs: a parameter grid and/or random scenes of one base scenario, read and checked.

A spec is a small TOML file::

    [sweep]
    base = "case3_dynamic_obstacle"       # built-in name, or a path relative to the spec
    runs = 20                             # random draws per grid point (default 1)
    seed = 0                              # seed of the first run (default 0)
    set = ["scenario.duration_s=2.0"]     # fixed overrides (default none)

    [grid]                                # every combination of these values
    "tasks.collision_weight" = [0.01, 0.1]

    [random]                              # uniform in [low, high], per component for lists
    "obstacles.ball.speed_m_s" = [0.01, 0.05]
    "obstacles.ball.centre_m" = [[-0.02, 0.07, -0.09], [0.0, 0.09, -0.08]]

Run ``i`` (``0 <= i < grid points x runs``) has the seed ``seed + i``: its grid point is
``i mod (grid points)`` and its random values are drawn from
``numpy.random.default_rng(seed + i)`` in the order of the ``[random]`` keys, so
``python -m app sweep SPEC --out DIR --seed S`` reruns run ``S`` alone and gives its row.
Every value reaches the scenario as a ``--set`` override, so the scenario layer
validates it (a key it does not know, a value outside its range: exit 2, one line,
before anything runs).
"""

from __future__ import annotations

import itertools
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import ScenarioError

SPEC_TABLES = ("sweep", "grid", "random")
SWEEP_KEYS = ("base", "runs", "seed", "set")
MAX_RUNS = 1_000_000


@dataclass
class SweepSpec:
    """A validated sweep spec (see the module docstring)."""

    path: Path
    base: Path
    runs: int
    seed: int
    fixed: list[str]
    grid: dict[str, list[Any]] = field(default_factory=dict)
    random: dict[str, tuple[Any, Any]] = field(default_factory=dict)

    @property
    def grid_points(self) -> list[dict[str, Any]]:
        keys = list(self.grid)
        return [dict(zip(keys, combo, strict=True))
                for combo in itertools.product(*(self.grid[k] for k in keys))] or [{}]

    @property
    def total(self) -> int:
        return len(self.grid_points) * self.runs

    def parameters(self, seed: int) -> dict[str, Any]:
        """The grid and random values of the run of ``seed``."""
        i = seed - self.seed
        if not 0 <= i < self.total:
            raise ScenarioError(f"{self.path}: --seed {seed} is not a run of this sweep "
                                f"(seeds {self.seed} .. {self.seed + self.total - 1})")
        points = self.grid_points
        params = dict(points[i % len(points)])
        rng = np.random.default_rng(seed)
        for key, (lo, hi) in self.random.items():
            params[key] = _draw(rng, lo, hi)
        return params

    def overrides(self, params: dict[str, Any]) -> list[str]:
        return self.fixed + [f"{k}={_toml(v)}" for k, v in params.items()]


def _draw(rng: np.random.Generator, lo: Any, hi: Any) -> Any:
    if isinstance(lo, list):
        return [_draw(rng, a, b) for a, b in zip(lo, hi, strict=True)]
    if isinstance(lo, int) and isinstance(hi, int):
        return int(rng.integers(lo, hi + 1))
    return float(rng.uniform(lo, hi))


def _toml(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_toml(v) for v in value) + "]"
    if isinstance(value, str):
        return json.dumps(value)
    return repr(value)


def _number(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def load_spec(path: Path) -> SweepSpec:
    """Read and check a sweep spec; every grid value and both ends of every random
    range are applied to the base scenario once (parsed, not run).

    Raises:
        ScenarioError: one line ``SPEC: key: what``.
    """
    import tomllib

    from app.resources import resolve_scenario
    from app.scenario import load_scenario

    label = str(path)
    try:
        raw = tomllib.loads(Path(path).read_text("utf-8"))
    except OSError as exc:
        raise ScenarioError(f"{label}: cannot read file: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ScenarioError(f"{label}: not a TOML file: {exc}") from None
    for key in raw:
        if key not in SPEC_TABLES:
            raise ScenarioError(f"{label}: unknown table [{key}] (expected [sweep], [grid], "
                                f"[random])")
    sweep = raw.get("sweep")
    if not isinstance(sweep, dict):
        raise ScenarioError(f"{label}: needs a [sweep] table with base = SCENARIO")
    for key in sweep:
        if key not in SWEEP_KEYS:
            raise ScenarioError(f"{label}: sweep.{key}: unknown key (expected base, runs, "
                                f"seed, set)")
    base_name = sweep.get("base")
    if not isinstance(base_name, str):
        raise ScenarioError(f"{label}: sweep.base: must be a scenario name or file")
    relative = Path(path).parent / base_name
    try:
        base = relative if relative.is_file() else resolve_scenario(base_name)
    except ScenarioError as exc:
        raise ScenarioError(f"{label}: sweep.base: {exc}") from None
    runs, seed = sweep.get("runs", 1), sweep.get("seed", 0)
    if not (isinstance(runs, int) and not isinstance(runs, bool) and 1 <= runs <= MAX_RUNS):
        raise ScenarioError(f"{label}: sweep.runs: must be an integer in [1, {MAX_RUNS}], "
                            f"got {runs!r}")
    if not (isinstance(seed, int) and not isinstance(seed, bool) and 0 <= seed < 2**62):
        raise ScenarioError(f"{label}: sweep.seed: must be an integer >= 0, got {seed!r}")
    fixed = sweep.get("set", [])
    if not (isinstance(fixed, list) and all(isinstance(s, str) for s in fixed)):
        raise ScenarioError(f"{label}: sweep.set: must be a list of \"KEY=VALUE\" strings")
    grid = raw.get("grid", {})
    rand = raw.get("random", {})
    if not isinstance(grid, dict) or not isinstance(rand, dict):
        raise ScenarioError(f"{label}: [grid] and [random] must be tables of dotted keys")
    for key, values in grid.items():
        if not (isinstance(values, list) and values):
            raise ScenarioError(f"{label}: grid.\"{key}\": must be a non-empty list of values")
    ranges: dict[str, tuple[Any, Any]] = {}
    for key, value in rand.items():
        ranges[key] = _range(label, key, value)
    spec = SweepSpec(Path(path), Path(base), runs, seed, list(fixed), dict(grid), ranges)
    if spec.total > MAX_RUNS:
        raise ScenarioError(f"{label}: {spec.total} runs (grid points x runs), at most "
                            f"{MAX_RUNS}")
    checks: list[tuple[str, list[str]]] = [("sweep.set", spec.fixed)]
    checks += [(f"grid.\"{k}\"", spec.fixed + [f"{k}={_toml(v)}"])
               for k, vs in spec.grid.items() for v in vs]
    checks += [(f"random.\"{k}\"", spec.fixed + [f"{k}={_toml(end)}"])
               for k, ends in spec.random.items() for end in ends]
    for where, overrides in checks:
        try:
            load_scenario(base, overrides)
        except ScenarioError as exc:
            raise ScenarioError(f"{label}: {where}: {exc}") from None
    return spec


def _range(label: str, key: str, value: object) -> tuple[Any, Any]:
    where = f"{label}: random.\"{key}\""
    if not (isinstance(value, list) and len(value) == 2):
        raise ScenarioError(f"{where}: must be [low, high] (numbers, or lists of numbers of "
                            f"one length), got {value!r}")
    lo, hi = value
    if _number(lo) and _number(hi):
        pairs = [(lo, hi)]
    elif (isinstance(lo, list) and isinstance(hi, list) and len(lo) == len(hi) > 0
          and all(map(_number, lo + hi))):
        pairs = list(zip(lo, hi, strict=True))
    else:
        raise ScenarioError(f"{where}: must be [low, high] (numbers, or lists of numbers of "
                            f"one length), got {value!r}")
    for a, b in pairs:
        if a > b:
            raise ScenarioError(f"{where}: low {a!r} is above high {b!r}")
    return lo, hi

