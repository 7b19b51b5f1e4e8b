"""The commands of :mod:`app.cli` that run scenarios headless: ``run`` (a scenario, or a
recorded session replayed), ``sweep`` and ``report``, with the summary of a run."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from app.cli_common import _compile_notice, _print_warnings
from app.errors import ScenarioError
from app.resources import resolve_scenario, scenario_dir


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
