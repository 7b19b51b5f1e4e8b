"""Sweeps: a parameter grid and/or random scenes of one base scenario, run in parallel.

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

Each run is one :func:`app.sim.runner.run_scenario` in a Dask worker process (a local
cluster of one single-threaded worker per core unless ``--address`` names a running
scheduler), with no wall-clock budget on a cycle's QPs (a load-dependent limit would
make a seed's outcome depend on the machine's load).  A run *fails* when it has a
failed solve, a step below the safety distance, a joint-limit violation, an RCM error
above :data:`RCM_FAIL_M`, or when its scene cannot be built (an unreachable random
target).  A run that raises, or whose worker process dies, is a failure too
(``lost: its worker died``, ``raised ...``), listed with its seed in the summary's
``failures`` and ``lost_or_raised``; the other runs go on (the local cluster runs a
task once: ``allowed-failures`` 0, and its nanny restarts a dead worker).
"""

from __future__ import annotations

import csv
import itertools
import json
import logging
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import HqpError, ScenarioError

RCM_FAIL_M = 1e-4
"""A run whose RCM error exceeds this fails [m] (the live invariant's bound)."""
SPEC_TABLES = ("sweep", "grid", "random")
SWEEP_KEYS = ("base", "runs", "seed", "set")
MAX_RUNS = 1_000_000
CONNECT_TIMEOUT_S = 10.0
"""Longest wait for a scheduler given by ``--address`` [s]."""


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


# ------------------------------------------------------------------ one run


def _flatten(prefix: str, obj: Any, out: dict[str, Any]) -> None:
    if isinstance(obj, dict):
        for k, v in obj.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(obj, list):
        out[prefix] = " | ".join(map(str, obj))
    else:
        out[prefix] = obj


def run_one(base: str, overrides: list[str]) -> dict[str, Any]:
    """One run in the calling process: metrics flattened (``left.rcm_error_m.max``),
    ``ok``, ``failure``, ``cpu_s`` (this process's CPU time of the run) and ``wall_s``."""
    from app.hqp import solver
    from app.scenario import load_scenario
    from app.sim.metrics import compute_metrics
    from app.sim.runner import run_scenario

    # No wall-clock limit on a cycle here: under load it would decide the outcome, and a
    # seed must give its row again (solver.CYCLE_TIME_BUDGET_S).
    solver.CYCLE_TIME_BUDGET_S = math.inf
    wall, cpu = time.perf_counter(), time.process_time()
    row: dict[str, Any] = {}
    try:
        metrics = compute_metrics(run_scenario(load_scenario(base, overrides)))
        _flatten("", metrics, row)
        reasons = []
        if metrics["failed_solves"]:
            reasons.append(f"{metrics['failed_solves']} failed solves")
        if metrics["collisions"]:
            reasons.append(f"{metrics['collisions']} steps below the safety distance")
        for arm in metrics["arm_names"]:
            if metrics[arm]["joint_limit_violations"]:
                reasons.append(f"{arm}: joint limits")
            if metrics[arm]["rcm_error_m"]["max"] > RCM_FAIL_M:
                reasons.append(f"{arm}: RCM error {metrics[arm]['rcm_error_m']['max']:.3g} m")
        row["failure"] = "; ".join(reasons)
    except HqpError as exc:
        row["failure"] = f"error: {exc}"
    except Exception as exc:  # a bug must cost its run only, with its seed in the summary
        row["failure"] = f"raised {type(exc).__name__}: {exc}".splitlines()[0]
    row["ok"] = not row["failure"]
    row["cpu_s"] = time.process_time() - cpu
    row["wall_s"] = time.perf_counter() - wall
    return row


def _result(future: Any) -> dict[str, Any]:
    """A finished run's row; a run whose worker died (Dask's ``KilledWorker``) or that
    raised outside :func:`run_one` is a failed row that says so."""
    try:
        row = future.result()
    except Exception as exc:
        name = type(exc).__name__
        why = ("its worker died" if name == "KilledWorker"
               else f"raised {name}: {str(exc).splitlines()[0] if str(exc) else ''}")
        return {"ok": False, "failure": f"lost: {why}", "cpu_s": 0.0, "wall_s": math.nan}
    return dict(row)


def _warm() -> float:
    """Load the kernels in a worker (numba's disk cache) before the timed runs [s]."""
    t0 = time.perf_counter()
    from app.resources import builtin_scenario
    from app.scenario import load_scenario
    from app.scenario.scene import build_scene

    build_scene(load_scenario(builtin_scenario("bench_worst_case")))
    return time.perf_counter() - t0


# -------------------------------------------------------------- the sweep


def _rcm_max(row: dict[str, Any], arms: list[str]) -> float:
    return max((float(row.get(f"{a}.rcm_error_m.max", math.nan)) for a in arms),
               default=math.nan)


def summarize(rows: list[dict[str, Any]], spec: SweepSpec, out: Path) -> dict[str, Any]:
    """Success rate, quantiles of the RCM error and minimum distance, the failures with
    their seeds (and the command that reruns one)."""
    ok = [r for r in rows if r["ok"]]
    arms = [a for r in rows for a in str(r.get("arm_names", "")).split(" | ") if a]
    arms = list(dict.fromkeys(arms))
    rcm = np.array([_rcm_max(r, arms) for r in rows if "steps" in r], float)
    dmin = np.array([r["min_distance_m"] for r in rows
                     if isinstance(r.get("min_distance_m"), float)], float)
    q = (0.0, 0.01, 0.1, 0.5, 0.9, 0.99, 1.0)

    def quant(x: np.ndarray) -> dict[str, float] | None:
        x = x[np.isfinite(x)]
        return {f"p{round(p * 100)}": float(np.quantile(x, p)) for p in q} if x.size else None

    failures = [{"seed": r["seed"], "failure": r["failure"]} for r in rows if not r["ok"]]
    lost = [r["seed"] for r in rows if str(r["failure"]).startswith(("lost:", "raised "))]
    return {
        "runs": len(rows), "ok": len(ok), "lost_or_raised": lost,
        "success_rate": len(ok) / len(rows) if rows else math.nan,
        "rcm_error_max_m": quant(rcm), "min_distance_m": quant(dmin),
        "failures": failures,
        "rerun": f"python -m app sweep {spec.path} --out {out / 'seed-SEED'} --seed SEED",
    }


def run_sweep(spec: SweepSpec, out: Path, address: str | None = None,
              workers: int | None = None, only_seed: int | None = None,
              progress: bool = True) -> int:
    """Run the sweep (or one seed), write ``runs.csv``, ``summary.json`` and
    ``summary.md`` into ``out``; print the summary.  Returns the exit code (0)."""
    from app.sim.runner import _Progress

    seeds = ([only_seed] if only_seed is not None
             else list(range(spec.seed, spec.seed + spec.total)))
    params = {s: spec.parameters(s) for s in seeds}
    jobs = [(s, spec.overrides(params[s])) for s in seeds]
    base = str(spec.base)
    out.mkdir(parents=True, exist_ok=True)
    wall0 = time.perf_counter()
    rows: dict[int, dict[str, Any]] = {}
    engine = ""
    startup_s = 0.0
    worker_cpu_s = here_cpu_s = math.nan
    if len(jobs) == 1:
        engine = "this process"
        rows[jobs[0][0]] = run_one(base, jobs[0][1])
    else:
        try:
            from distributed import Client, LocalCluster, as_completed
        except ImportError:
            raise ScenarioError("sweep needs Dask's distributed scheduler: pip install "
                                "'hqp-surgery[sweep]' (--seed S runs one seed without it)"
                                ) from None

        cluster = None
        if address is None:
            import dask

            n = workers or os.cpu_count() or 1
            # A run whose worker dies is recorded as lost (with its seed), not run again
            # on the next worker: the nanny restarts the worker for the other runs.
            try:
                with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
                    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                                           dashboard_address=None, silence_logs=logging.ERROR)
            except Exception as exc:  # e.g. a worker process killed while it starts
                raise HqpError(f"sweep: the local Dask cluster did not start "
                               f"({type(exc).__name__}: {exc}); nothing ran") from None
            client = Client(cluster)
            engine = f"local Dask cluster, {n} worker processes"
        else:
            try:
                client = Client(address, timeout=CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:
                raise ScenarioError(f"--address {address}: cannot connect: {exc}") from None
            engine = f"Dask scheduler {address}"
        try:
            # A worker that dies meanwhile is restarted by its nanny and loads the kernels
            # at its first run; the sweep goes on ("ignore": no answer from it).
            client.run(_warm, on_error="ignore")
            startup_s = time.perf_counter() - wall0
            cpu_workers0 = client.run(time.process_time, on_error="ignore")
            cpu_here0 = time.process_time()
            futures = {client.submit(run_one, base, ov, pure=False, key=f"run-{s}"): s
                       for s, ov in jobs}
            bar = _Progress(len(jobs), "sweep", progress)
            for done, fut in enumerate(as_completed(futures), start=1):
                rows[futures[fut]] = _result(fut)
                bar.update(done)
            bar.close()
            cpu_workers1 = client.run(time.process_time, on_error="ignore")
            worker_cpu_s = sum(cpu_workers1[w] - cpu_workers0.get(w, 0.0)
                               for w in cpu_workers1)
            here_cpu_s = time.process_time() - cpu_here0
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    wall = time.perf_counter() - wall0
    table = []
    for s in seeds:
        row = {"seed": s, "ok": rows[s]["ok"], "failure": rows[s]["failure"]}
        row.update({f"param.{k}": json.dumps(v) if isinstance(v, list) else v
                    for k, v in params[s].items()})
        row.update({k: v for k, v in rows[s].items() if k not in row})
        table.append(row)
    columns = list(dict.fromkeys(k for r in table for k in r))
    with open(out / "runs.csv", "w", newline="") as f:
        w = csv.DictWriter(f, columns)
        w.writeheader()
        for r in table:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    summary = summarize(table, spec, out)
    cpu = float(sum(r["cpu_s"] for r in table))
    n_workers = workers or os.cpu_count() or 1
    summary["timing"] = {"engine": engine, "wall_s": wall, "startup_s": startup_s,
                         "sum_run_cpu_s": cpu, "workers": n_workers,
                         "worker_process_cpu_s": worker_cpu_s,
                         "client_and_scheduler_cpu_s": here_cpu_s,
                         "wall_over_cores_worth": wall / (cpu / n_workers) if cpu else None}
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    text = _summary_text(summary)
    (out / "summary.md").write_text(text + "\n")
    print(text)
    print(f"wrote {out / 'runs.csv'}", file=sys.stderr)
    return 0


def _summary_text(s: dict[str, Any]) -> str:
    def fmt(qs: dict[str, float] | None, scale: float, unit: str) -> str:
        if qs is None:
            return "-"
        return ", ".join(f"{k} {v * scale:.3g}" for k, v in qs.items()) + f" {unit}"

    t = s["timing"]
    lines = [f"{s['runs']} runs, {s['ok']} ok: success rate {100 * s['success_rate']:.1f} %",
             f"RCM error (max per run): {fmt(s['rcm_error_max_m'], 1e6, 'um')}",
             f"minimum distance: {fmt(s['min_distance_m'], 1e3, 'mm')}",
             f"time: {t['wall_s']:.1f} s wall ({t['engine']}; start-up {t['startup_s']:.1f} s), "
             f"runs' CPU {t['sum_run_cpu_s']:.1f} s over {t['workers']} cores"
             + (f": wall / cores' worth {t['wall_over_cores_worth']:.2f}"
                if t["wall_over_cores_worth"] else "")
             + ("" if math.isnan(t["worker_process_cpu_s"]) else
                f"; workers' process CPU {t['worker_process_cpu_s']:.1f} s, client and "
                f"scheduler {t['client_and_scheduler_cpu_s']:.1f} s")]
    if s["failures"]:
        lines.append(f"failures ({len(s['failures'])}; rerun one: {s['rerun']}):")
        lines += [f"  seed {f['seed']}: {f['failure']}" for f in s["failures"][:20]]
        if len(s["failures"]) > 20:
            lines.append(f"  ... {len(s['failures']) - 20} more in runs.csv")
    return "\n".join(lines)
