"""The commands of :mod:`app.cli` that measure or prepare the product: ``bench``, ``soak``
and ``compile`` (every numba kernel into the cache, in two parts side by side)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from app.cli_common import _compile_notice
from app.errors import UsageError
from app.resources import resolve_scenario
from app.runtime.first_start import READY_LINE, compiled_count, exit_with_parent, kernel_count


def cmd_bench(args: argparse.Namespace) -> int:
    from app.devtools.bench import run_bench

    if args.cycles is None:
        args.cycles = 2000 if args.scale else 5000
    if args.cycles < 1 or args.draggers < 1:
        print(f"error: bench needs --cycles >= 1 and --draggers >= 1, got {args.cycles} "
              f"and {args.draggers}", file=sys.stderr)
        return 2
    if args.scale:
        from app.devtools.scale_bench import run_scale, scale_summary

        _compile_notice()
        scale = run_scale(args.cycles)
        print(json.dumps(scale) if args.json else scale_summary(scale))
        return 0
    default = "teleop" if args.drags else "bench_worst_case"
    scenario = resolve_scenario(args.bench_scenario or default)
    _compile_notice()
    if args.drags:
        from app.devtools.drag_bench import run_drag_bench, summary

        drag_result = run_drag_bench(scenario, args.cycles, args.overrides, seed=args.seed,
                                     draggers=args.draggers)
        print(json.dumps(drag_result) if args.json else summary(drag_result))
        return 0
    result = run_bench(scenario, args.cycles, args.overrides,
                       quiet=args.json, memory_cycles=args.memory_cycles, baselines=args.baselines)
    if args.json:
        print(json.dumps(result))
    return 0


def cmd_soak(args: argparse.Namespace) -> int:
    from app.devtools.soak import main as soak_main

    if not (0.0 < args.minutes < float("inf") and args.clients >= 1
            and 0 <= args.draggers <= args.clients
            and 0 <= args.reloaders <= args.clients - args.draggers):
        print("error: soak needs --minutes > 0, --clients >= 1, "
              "0 <= --draggers <= --clients and 0 <= --reloaders <= --clients - --draggers",
              file=sys.stderr)
        return 2
    scenario = resolve_scenario(args.soak_scenario)
    _compile_notice()
    return soak_main(args.minutes, args.clients, args.draggers, args.seed, scenario,
                     args.overrides, args.json, args.control, args.reloaders)


COMPILE_PARTS = ("solver", "scenes")
"""The two halves of ``compile`` that run side by side: the cascade's kernels and the
library helpers (``solver``); every built-in scene's cycle (``scenes``), whose first
~18 s compile the kinematics, pair and task kernels while ``solver`` compiles the
cascade's, so the scenes find those cached when they get there."""


def _compile_part(part: str, first: Path | None = None, overrides: list[str] | None = None
                  ) -> None:
    """One part of ``compile``; ``scenes`` builds ``first`` (with ``overrides``) before
    the built-in scenes and then prints ``READY_LINE`` on stdout (a first start waits
    for that line only, and lets the rest compile while it runs)."""
    import numpy as np

    from app.resources import builtin_scenario, builtin_scenarios
    from app.scenario import load_scenario
    from app.scenario.scene import build_scene

    if part == "solver":
        from app.hqp.kernels import warm_up
        from app.limits.joint_limits import limit_excess
        from app.tasks.manipulability import manipulability

        warm_up(18)
        manipulability(np.eye(6, 9))
        limit_excess(np.zeros(1), np.zeros(1), np.ones(1))
        return
    # Building a controller compiles (or loads) every kernel its cycle uses.  Every
    # built-in scene is built: they differ in which kernels their cycles use (the
    # position-first or 6D pose rows, mesh obstacles, a camera arm, N arms), and one
    # scene left out means that scene compiles at its first start (seconds).  Then
    # the joint-centering rows (a switch no shipped scene turns on), and the parts the
    # cycle's compiled calls inline (app.control.compiled_cycle), on their own as the
    # tests' and finite differences' path runs them: with them every kernel of the
    # package is cached (app.runtime.first_start counts them).
    if first is not None:
        build_scene(load_scenario(first, overrides))
        print(READY_LINE, flush=True)
    for name in builtin_scenarios():
        build_scene(load_scenario(builtin_scenario(name)))
    scene = build_scene(load_scenario(builtin_scenario("teleop"),
                                      ["tasks.joint_centering=true"]))
    controller = scene.controller
    controller.update_kinematics([arm.neutral() for arm in controller.arms])
    controller.evaluate_pair_batch(scene.obstacle_samples(0.0))


def cmd_compile(args: argparse.Namespace) -> int:
    if args.part is not None:
        if args.parent is not None:  # a child of a first start or of ``compile``
            exit_with_parent(args.parent)
        _compile_part(args.part, args.first, args.overrides)
        return 0
    _compile_notice()
    wall, cpu = time.perf_counter(), time.process_time()
    jobs = args.jobs if args.jobs is not None else min(2, os.cpu_count() or 1)
    if jobs < 1:
        raise UsageError(f"compile: --jobs {jobs}: at least 1")
    child_cpu = 0.0
    if jobs == 1:
        for part in COMPILE_PARTS:
            _compile_part(part)
    else:
        import resource
        import subprocess

        procs = [subprocess.Popen([sys.executable, "-m", "app", "compile",
                                   "--parent", str(os.getpid()), "--part", part])
                 for part in COMPILE_PARTS]
        codes = [p.wait() for p in procs]
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        child_cpu = usage.ru_utime + usage.ru_stime
        if any(codes):
            print(f"error: compiling the kernels failed (exit codes {codes})", file=sys.stderr)
            return 1
    print(f"numba kernels ready ({compiled_count()} of {kernel_count()} cached) in "
          f"{time.perf_counter() - wall:.1f} s "
          f"({time.process_time() - cpu + child_cpu:.1f} s CPU); "
          f"cache: {os.environ.get('NUMBA_CACHE_DIR')}")
    return 0
