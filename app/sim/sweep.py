"""Sweeps: a parameter grid and/or random scenes of one base scenario, run in parallel.

The spec and the seed of each run are :mod:`app.sim.sweep_spec`; one run, and when it
fails, :mod:`app.sim.sweep_run`.

Each run is one :func:`app.sim.runner.run_scenario` in a Dask worker process (a local
cluster of one single-threaded worker per core unless ``--address`` names a running
scheduler).  A run that raises, or whose worker process dies, is a failure too
(``lost: its worker died``, ``raised ...``), listed with its seed in the summary's
``failures`` and ``lost_or_raised``; the other runs go on (the local cluster runs a
task once: ``allowed-failures`` 0, and its nanny restarts a dead worker).
"""

from __future__ import annotations

import csv
import json
import logging
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import HqpError, ScenarioError
from app.sim.sweep_run import _warm, run_one
from app.sim.sweep_spec import SweepSpec

CONNECT_TIMEOUT_S = 10.0
"""Longest wait for a scheduler given by ``--address`` [s]."""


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
