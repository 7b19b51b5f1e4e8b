"""Command line: the live demo (default, ``--record DIR`` records it), headless runs and
replays of recorded sessions, sweeps, the report, the benchmark, the soak test and
``compile`` (fill the numba kernel cache, e.g. when building an image).

Exit codes: 0 success, 1 a run failed its own checks or crashed, 2 bad input
(a scenario file or ``--set`` override), with one line on stderr.
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from pathlib import Path

from app.cli_common import _compile_notice, _print_warnings, note_cache
from app.cli_runs import cmd_report, cmd_run, cmd_sweep
from app.cli_tools import COMPILE_PARTS, cmd_bench, cmd_compile, cmd_soak
from app.errors import HqpError, ScenarioError, UsageError
from app.resources import resolve_scenario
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
    comp.add_argument("--parent", type=int, default=None, help=argparse.SUPPRESS)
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


def cmd_serve(args: argparse.Namespace) -> int:
    from app.scenario import load_scenario
    from app.web.origins import ALLOW_ORIGINS_ENV, parse_allowed
    from app.web.serving import serve

    origins = parse_allowed(args.allow_origins, os.environ.get(ALLOW_ORIGINS_ENV))
    scenario = resolve_scenario(args.scenario)
    _print_warnings(load_scenario(scenario, args.overrides))
    _compile_notice()
    return serve(scenario, args.host, args.port, args.overrides, record_dir=args.record,
                 allowed_origins=origins)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command is not None and threading.current_thread() is threading.main_thread():
        # Ctrl-C is KeyboardInterrupt again (:mod:`app.__main__`); the server keeps the
        # default action until it installs its own handler (:mod:`app.web.stop_signals`).
        signal.signal(signal.SIGINT, signal.default_int_handler)
    note_cache()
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
