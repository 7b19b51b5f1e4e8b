"""Command line: the live demo (default, ``--record DIR`` records it), headless runs and
replays of recorded sessions, sweeps, the report, the benchmark, the soak test and
``compile`` (fill the numba kernel cache, e.g. when building an image).

Exit codes: 0 success, 1 a run failed its own checks or crashed, 2 bad input
(a scenario file or ``--set`` override), with one line on stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from app.errors import HqpError, ScenarioError, UsageError
from app.resources import resolve_scenario, scenario_dir
from app.runtime.first_start import READY_LINE, cache_dir, compiled_count, kernel_count
from app.scenario import Scenario, scenario_warnings
from app.web.stop_signals import StopRequested

DEFAULT_SCENARIO = "teleop"
"""The built-in scenario of the live demo and of ``soak``."""
SCENARIO_HELP = "a scenario file, or the name of a built-in scenario"


def _add_set(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a scenario value, e.g. --set tasks.manipulability=false "
                        "(repeatable; VALUE is a TOML value)")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m app",
        description="Hierarchical QP collision avoidance for 1-4 surgical manipulators. "
                    "Without a command, serves the live teleoperation demo.")
    parser.add_argument("--host", default=os.environ.get("HQP_HOST", "127.0.0.1"),
                        help="address to bind the web server (default $HQP_HOST or 127.0.0.1)")
    # argparse converts a string default with ``type``: a bad HQP_PORT is a usage error
    parser.add_argument("--port", type=int, default=os.environ.get("HQP_PORT", "8080"),
                        help="web server port (default $HQP_PORT or 8080)")
    parser.add_argument("--allow-origin", dest="allow_origins", action="append", default=[],
                        metavar="ORIGIN",
                        help="also accept websockets from pages of this origin, e.g. a "
                             "reverse proxy's https://proxy.example.org (repeatable; "
                             "$HQP_ALLOW_ORIGINS adds more, comma-separated)")
    parser.add_argument("--scenario", default=DEFAULT_SCENARIO,
                        help=f"scenario of the live demo: {SCENARIO_HELP} (default teleop)")
    parser.add_argument("--record", type=Path, metavar="DIR", default=None,
                        help="record the live session into a session file in DIR "
                             "(replay it with: run SESSION --out OUT)")
    _add_set(parser)
    sub = parser.add_subparsers(dest="command")

    run = sub.add_parser("run", help="run a scenario (or replay a recorded session) headless; "
                                     "write metrics.json and plots")
    run.add_argument("scenario_file", metavar="SCENARIO",
                     help=SCENARIO_HELP + ", or a session file recorded with --record")
    run.add_argument("--export", type=Path, metavar="FILE", default=None,
                     help="also write every step (joints, tip poses, errors, distances, "
                          "beta) to FILE.csv or FILE.parquet")
    run.add_argument("--out", type=Path, required=True, help="output directory")
    run.add_argument("--no-plots", action="store_true", help="only write metrics.json")
    run.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    _add_set(run)

    sweep = sub.add_parser("sweep", help="run a grid or random scenes of a spec file in "
                                         "parallel (Dask); one table and a summary")
    sweep.add_argument("spec", type=Path, metavar="SPEC", help="the sweep spec (TOML)")
    sweep.add_argument("--out", type=Path, required=True, help="output directory")
    sweep.add_argument("--address", default=None,
                       help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 "
                            "(default: a local cluster, one worker per core)")
    sweep.add_argument("--workers", type=int, default=None,
                       help="workers of the local cluster (default: the cores)")
    sweep.add_argument("--seed", dest="only_seed", type=int, default=None, metavar="SEED",
                       help="run only the run of this seed (reproduces its row)")
    sweep.add_argument("--quiet", action="store_true", help="no progress bar")

    rep = sub.add_parser("report", help="run the four paper cases; write a Markdown report")
    rep.add_argument("--out", type=Path, required=True, help="output directory")
    _add_set(rep)

    bench = sub.add_parser("bench", help="time the two-arm control cycle")
    bench.add_argument("--json", action="store_true", help="print one JSON object")
    bench.add_argument("--cycles", type=int, default=None,
                       help="timed cycles (default 5000; with --scale, a point: 2000)")
    bench.add_argument("--scenario", dest="bench_scenario", default=None,
                       help=f"scenario to time: {SCENARIO_HELP} (default bench_worst_case; "
                            "with --drags teleop)")
    bench.add_argument("--memory-cycles", type=int, default=0, metavar="N",
                       help="also run N untimed cycles and report the resident memory "
                            "after 1000 and after N (default 0: off; 100000 takes ~2 min)")
    bench.add_argument("--no-baselines", dest="baselines", action="store_false",
                       help="time our cycle only (no casadi/OSQP, proxsuite-only, DAQP)")
    bench.add_argument("--scale", action="store_true",
                       help="time the cycle with 1-4 arms and with 9-207 pairs "
                            "(app.devtools.scale_bench)")
    bench.add_argument("--drags", action="store_true",
                       help="time the live control loop under the soak's random drags, "
                            "clocked by its cycles, with no server (app.devtools.drag_bench)")
    bench.add_argument("--draggers", type=int, default=2,
                       help="with --drags: simulated users dragging (default 2)")
    bench.add_argument("--seed", type=int, default=0,
                       help="with --drags: seed of the drags (default 0)")
    _add_set(bench)

    comp = sub.add_parser("compile", help="compile every numba kernel into the cache and "
                                          "exit (once per version; later starts load them)")
    comp.add_argument("--jobs", type=int, default=None,
                      help="processes compiling side by side (default: 2, or 1 on one core)")
    comp.add_argument("--part", choices=COMPILE_PARTS, default=None, help=argparse.SUPPRESS)
    comp.add_argument("--first", type=Path, default=None, help=argparse.SUPPRESS)
    _add_set(comp)

    soak = sub.add_parser("soak", help="drag targets and obstacles from simulated clients "
                                       "against the live app; check the invariants every cycle")
    soak.add_argument("--minutes", type=float, default=1.0,
                      help="length of the run [min] (default 1)")
    soak.add_argument("--clients", type=int, default=3,
                      help="websocket clients connected (default 3)")
    soak.add_argument("--draggers", type=int, default=2,
                      help="how many of the clients drag (default 2)")
    soak.add_argument("--reloaders", type=int, default=0,
                      help="clients (besides the draggers) that leave and reconnect in a "
                           "loop, as a reloaded page does (default 0)")
    soak.add_argument("--seed", type=int, default=0, help="seed of the drags (default 0)")
    soak.add_argument("--scenario", dest="soak_scenario", default=DEFAULT_SCENARIO,
                      help=f"scenario served: {SCENARIO_HELP} (default teleop)")
    soak.add_argument("--control", choices=("process", "thread"), default="process",
                      help="run the control loop in a child process (default) or a thread")
    soak.add_argument("--json", action="store_true", help="print one JSON object")
    _add_set(soak)
    return parser


def _cache_is_empty() -> bool:
    """Whether the kernel cache of this version holds no compiled kernel yet (numba
    creates the directory as soon as a kernel module is imported, so look inside)."""
    return cache_dir() is not None and compiled_count() == 0


_COLD_CACHE = False
"""Set by :func:`main` before any kernel module is imported."""


def _compile_notice() -> None:
    """One line on stderr (terminal or not: nohup, ``docker logs``) when the kernels are
    about to be compiled; called once the arguments are known to be good."""
    if _COLD_CACHE:
        print(f"first start of this version: compiling the numba kernels (~60 s of CPU, "
              f"once; cached in {os.environ.get('NUMBA_CACHE_DIR')})", file=sys.stderr,
              flush=True)


def _summary(metrics: dict) -> str:
    lines = [f"{metrics['scenario']}: {metrics['steps']} steps, "
             f"collisions {metrics['collisions']}, failed solves {metrics['failed_solves']}, "
             f"cycle median {metrics['solve_time_ms']['median']:.3f} ms"]
    width = max([5, *map(len, metrics["arm_names"])])
    for name in metrics["arm_names"]:
        a = metrics[name]
        md = a["min_distance_m"]
        lines.append(
            f"  {name:{width}s} EE err mean {a['ee_pos_error_m']['mean'] * 1e6:8.3f} um "
            f"max {a['ee_pos_error_m']['max'] * 1e6:8.3f} um final "
            f"{a['ee_pos_error_m']['final'] * 1e6:7.3f} um | RCM max "
            f"{a['rcm_error_m']['max'] * 1e6:7.3f} um | manip {a['manipulability']['mean']:.3f}"
            f" | min dist {'-' if md is None else f'{md * 1e3:.2f} mm'}")
    return "\n".join(lines)


def _print_warnings(scenario: Scenario) -> None:
    for line in scenario_warnings(scenario):
        print(f"warning: {line}", file=sys.stderr)


def cmd_replay(args: argparse.Namespace, path: Path) -> int:
    """``run SESSION``: replay a recorded session headless, check it against the
    recording, write metrics.json, plots and report.md of each scene it went through."""
    from app.runtime.replay import replay_session
    from app.runtime.session_reader import read_session
    from app.sim.metrics import compute_metrics
    from app.sim.plots import write_plots
    from app.sim.runner import segment_log

    if args.overrides:
        raise ScenarioError(f"{path}: --set does not apply to a recorded session "
                            f"(it replays the recorded scenario)")
    session = read_session(path)
    _compile_notice()
    result = replay_session(session)
    args.out.mkdir(parents=True, exist_ok=True)
    replay = {"session": str(path), "cycles": result.cycles,
              "samples_compared": result.samples_compared,
              "max_sample_error_rad": result.max_sample_error_rad,
              "final_error_rad": result.final_error_rad}
    final = ("not recorded (no clean stop)" if result.final_error_rad is None
             else f"differ by {result.final_error_rad:.3g} rad")
    lines = [f"# Replay of {path.name}", "",
             f"{result.cycles} cycles; {result.samples_compared} recorded joint samples "
             f"compared, largest difference {result.max_sample_error_rad:.3g} rad; final "
             f"joints {final}.",
             ""]
    for k, seg in enumerate(result.segments):
        out = args.out if k == 0 else args.out / f"segment-{k + 1}"
        out.mkdir(parents=True, exist_ok=True)
        log = segment_log(seg)
        if len(log.t_s) == 0:
            continue
        metrics = compute_metrics(log)
        metrics["replay"] = replay
        (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        if not args.no_plots:
            write_plots(log, out)
        if args.export is not None and k == 0:
            from app.sim.export import export_log

            export_log(log, args.export)
        lines += [f"## Scene {k + 1}: {seg.scenario.name} ({out})", "", "```",
                  _summary(metrics), "```", ""]
        if not args.quiet:
            print(_summary(metrics))
    (args.out / "report.md").write_text("\n".join(lines))
    if not args.quiet:
        print(lines[2])
        print(f"wrote {args.out / 'metrics.json'}")
    bad = [e for e in (result.max_sample_error_rad, result.final_error_rad)
           if e is not None and not e <= 1e-9]
    if bad:
        print(f"error: the replay differs from the recording by {max(bad):.3g} rad",
              file=sys.stderr)
        return 1
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from app.runtime.session import is_session_file
    from app.scenario import load_scenario
    from app.sim.metrics import compute_metrics
    from app.sim.plots import write_plots
    from app.sim.runner import run_scenario

    given = Path(args.scenario_file)
    if args.export is not None:
        from app.sim.export import check_export_path

        check_export_path(args.export)
    if given.is_file() and (given.suffix == ".jsonl" or is_session_file(given)):
        return cmd_replay(args, given)
    scenario = load_scenario(resolve_scenario(args.scenario_file), args.overrides)
    _print_warnings(scenario)
    _compile_notice()
    log = run_scenario(scenario, progress=not args.quiet)
    metrics = compute_metrics(log)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    if not args.no_plots:
        write_plots(log, args.out)
    if args.export is not None:
        from app.sim.export import export_log

        export_log(log, args.export)
    if not args.quiet:
        print(_summary(metrics))
        print(f"wrote {args.out / 'metrics.json'}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from app.sim.sweep import run_sweep
    from app.sim.sweep_spec import load_spec

    spec = load_spec(args.spec)
    _compile_notice()
    return run_sweep(spec, args.out, address=args.address, workers=args.workers,
                     only_seed=args.only_seed, progress=not args.quiet)


def cmd_report(args: argparse.Namespace) -> int:
    from app.sim.report import write_report

    _compile_notice()
    path = write_report(args.out, scenario_dir(), args.overrides)
    print(f"wrote {path}")
    return 0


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
        from app.tasks.manipulability import manipulability

        warm_up(18)
        manipulability(np.eye(6, 9))
        return
    # Building a controller compiles (or loads) every kernel its cycle uses.  Every
    # built-in scene is built: they differ in which kernels their cycles use (the
    # position-first or 6D pose rows, mesh obstacles, a camera arm, N arms), and one
    # scene left out means that scene compiles at its first start (seconds).  Then
    # the joint-centering rows (a switch no shipped scene turns on): with them every
    # kernel of the package is cached (app.runtime.first_start counts them).
    if first is not None:
        build_scene(load_scenario(first, overrides))
        print(READY_LINE, flush=True)
    for name in builtin_scenarios():
        build_scene(load_scenario(builtin_scenario(name)))
    build_scene(load_scenario(builtin_scenario("teleop"), ["tasks.joint_centering=true"]))


def cmd_compile(args: argparse.Namespace) -> int:
    if args.part is not None:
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

        procs = [subprocess.Popen([sys.executable, "-m", "app", "compile", "--part", part])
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


def cmd_serve(args: argparse.Namespace) -> int:
    from app.scenario import load_scenario
    from app.web.origins import ALLOW_ORIGINS_ENV, parse_allowed
    from app.web.server import serve

    origins = parse_allowed(args.allow_origins, os.environ.get(ALLOW_ORIGINS_ENV))
    scenario = resolve_scenario(args.scenario)
    _print_warnings(load_scenario(scenario, args.overrides))
    _compile_notice()
    return serve(scenario, args.host, args.port, args.overrides, record_dir=args.record,
                 allowed_origins=origins)


def main(argv: list[str] | None = None) -> int:
    global _COLD_CACHE
    args = build_parser().parse_args(argv)
    _COLD_CACHE = _cache_is_empty()
    commands = {"run": cmd_run, "report": cmd_report, "bench": cmd_bench, "soak": cmd_soak,
                "compile": cmd_compile, "sweep": cmd_sweep, None: cmd_serve}
    try:
        return commands[args.command](args)
    except (ScenarioError, UsageError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except HqpError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except StopRequested:  # a stop signal while serve installed its handlers
        return 0
