"""``python -m app report``: run the paper's four cases and write a Markdown report.

Our numbers sit beside the paper's Tables I-III; the figures of every case are
embedded.  Case I also runs without the manipulability task (Fig. 7).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from app.scenario import load_scenario
from app.sim.metrics import compute_metrics
from app.sim.plots import plot_manipulability, write_plots
from app.sim.runner import RunLog, run_scenario

CASES = (
    ("case1", "case1_tracking.toml"),
    ("case2", "case2_static_obstacle.toml"),
    ("case3", "case3_dynamic_obstacle.toml"),
    ("case4", "case4_two_tools.toml"),
    ("case2_comparable", "case2_comparable.toml"),
    ("case3_comparable", "case3_comparable.toml"),
    ("anatomy_camera", "anatomy_camera.toml"),
)
"""Run by the report.  The ``_comparable`` variants put the obstacle where the
desired path (or pose) stays outside the safety distance, as in the paper's
figures; their scenario files say how the placement was derived."""

DIFFERS = {
    "case2": "our sphere is placed so that the desired path passes 0.84 mm from it, inside "
             "the 5 mm safety distance: the tool must leave the path",
    "case3": "our sphere's line runs through the tool's held pose: the tool must dodge it",
    "case2_comparable": "the path stays 5.5 mm from the sphere (beta peaks at 0.98) and "
                        "collision_weight is 0.01 (the paper gives none; 0.1 gives 1.78 mm)",
    "case3_comparable": "the sphere passes 5.5 mm from the held pose (beta peaks at 0.98) and "
                        "collision_weight is 0.01 (0.1 gives 0.77 mm)",
}
"""What differs from the paper's setting, one line per variant (the report prints it)."""

# The paper's Tables I-III (micrometres for Table I, millimetres for II-III).
PAPER = {
    "case1": {"ee_mean_um": 2.45, "ee_std_um": 2.47, "ee_max_um": 9.88, "rcm_mean_um": 35.96,
              "rcm_std_um": 27.29, "rcm_max_um": 99.64, "manip_off": 0.266, "manip_on": 0.303},
    "case2": {"ee_max_mm": 0.33, "rcm_max_mm": 0.99, "rcm_mean_mm": 0.27, "manip": 0.347},
    "case3": {"ee_max_mm": 0.49, "rcm_max_mm": 0.99, "rcm_mean_mm": 0.11, "manip": 0.261},
}


def _run(path: Path, out: Path, overrides: list[str],
         baseline: RunLog | None = None) -> tuple[dict[str, Any], RunLog]:
    log = run_scenario(load_scenario(path, overrides), progress=True)
    metrics = compute_metrics(log)
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    write_plots(log, out, baseline)
    return metrics, log


def write_report(out_dir: Path, scenario_dir: Path, overrides: list[str] | None = None) -> Path:
    """Run the cases into ``out_dir/<case>/`` and write ``out_dir/report.md``."""
    overrides = list(overrides or [])
    out_dir.mkdir(parents=True, exist_ok=True)
    results: dict[str, dict[str, Any]] = {}
    off, off_log = _run(scenario_dir / CASES[0][1], out_dir / "case1_no_manipulability",
                        overrides + ["tasks.manipulability=false"])
    for key, file in CASES:
        results[key], log = _run(scenario_dir / file, out_dir / key, overrides,
                                 off_log if key == "case1" else None)
        if key == "case1":
            plot_manipulability(log, out_dir / key / "manipulability.png", off_log)
    (out_dir / "summary.json").write_text(json.dumps(
        {"case1_no_manipulability": off, **results}, indent=2) + "\n")
    path = out_dir / "report.md"
    path.write_text(_markdown(results, off, overrides))
    return path


def _um(x: float) -> str:
    return f"{x * 1e6:.3f}"


def _mm(x: float) -> str:
    return f"{x * 1e3:.4f}"


def _obstacle_case(r: dict[str, dict[str, Any]], key: str, title: str) -> list[str]:
    """Cases II / III: the paper's table beside our two geometries."""
    p = PAPER[key]
    variants = [k for k in (key, f"{key}_comparable") if k in r]
    first = r[key]["arm_names"][0] if key in r else "left"
    arms = [r[k][r[k]["arm_names"][0]] for k in variants]

    def row(label: str, paper: object, cell: Any) -> str:
        return f"| {label} | {paper} | " + " | ".join(cell(a, r[k]) for a, k
                                                     in zip(arms, variants, strict=True)) + " |"

    heads = {key: "ours, path inside the safety distance", f"{key}_comparable":
             "ours, comparable geometry"}
    lines = [
        f"## {title}", "",
        f"| metric (arm `{first}`) | paper | " + " | ".join(heads[k] for k in variants) + " |",
        "|---|---|" + "---|" * len(variants),
        row("max. EE position error [mm]", p["ee_max_mm"],
            lambda a, m: _mm(a["ee_pos_error_m"]["max"])),
        row("final EE position error [um]", "-", lambda a, m: _um(a["ee_pos_error_m"]["final"])),
        row("max. RCM error [um]", f"{p['rcm_max_mm'] * 1e3:g}",
            lambda a, m: _um(a["rcm_error_m"]["max"])),
        row("avg. RCM error [um]", f"{p['rcm_mean_mm'] * 1e3:g}",
            lambda a, m: _um(a["rcm_error_m"]["mean"])),
        row("avg. manipulability", p["manip"], lambda a, m: f"{a['manipulability']['mean']:.3f}"),
        row("max. beta", "1 (Fig.)", lambda a, m: f"{a['beta_max']:.3f}"),
        row("min. distance [mm] (safety 5.0)", "-", lambda a, m: _mm(a["min_distance_m"])),
        row("steps below the safety distance", "-", lambda a, m: str(m["collisions"])),
        row("failed solves", "-", lambda a, m: str(m["failed_solves"])),
        "",
        *[f"- {heads[k]}: {DIFFERS[k]}." for k in variants],
        "",
        "The EE error is the deviation from the desired path while avoiding. Our beta is",
        "1 only at the safety distance itself, which a path outside it never reaches.",
        "",
    ]
    for k in variants:
        lines += [f"![transition]({k}/transition.png)", f"![path]({k}/path.png)"]
    return lines + [""]


def _anatomy_section(m: dict[str, Any]) -> list[str]:
    """The surgical scene: organs with their own safety distances and the endoscope."""
    cam = m["camera"]
    arms = m["arm_names"]
    return [
        "## Beyond the paper: anatomy and an endoscope holder", "",
        "`scenarios/anatomy_camera.toml`: two instruments above a liver lobe, three bowel "
        f"loops and a vessel; the `{cam['arm']}` arm holds a 30 deg laparoscope and keeps "
        f"the tips of {', '.join(cam['follows'])} in view.", "",
        "| organ | safety distance [mm] | min. distance [mm] | steps below safety |",
        "|---|---|---|---|",
        *[f"| {name} | {_mm(o['safety_distance_m'])} | {_mm(o['min_distance_m'])} | "
          f"{o['steps_below_safety']} |" for name, o in m["obstacles"].items()],
        "",
        f"Camera: tips in view in {cam['tips_in_view_fraction'] * 100:.1f} % of the cycles, "
        f"largest tip angle {cam['max_tip_angle_deg']:.1f} deg (half the field of view: "
        f"{math.degrees(0.5 * cam['fov_rad']):.0f} deg), longest time out of view "
        f"{cam['longest_out_of_view_s']:.3f} s. Max. RCM error: "
        + ", ".join(f"{a} {_um(m[a]['rcm_error_m']['max'])} um" for a in arms)
        + f"; failed solves: {m['failed_solves']}.", "",
        "![camera](anatomy_camera/camera.png)",
        "![organs](anatomy_camera/obstacles.png)",
        "",
    ]


def _markdown(r: dict[str, dict[str, Any]], off: dict[str, Any], overrides: list[str]) -> str:
    moving = r["case1"]["arm_names"][0]
    left = r["case1"][moving]
    m_on, m_off = left["manipulability"]["mean"], off[moving]["manipulability"]["mean"]
    p1 = PAPER["case1"]
    lines = [
        "# HQP collision avoidance: the paper's four cases, reproduced",
        "",
        "Generated by `python -m app report`"
        + (f" with `--set {' --set '.join(overrides)}`" if overrides else "") + ".",
        "Errors are measured after every 1 ms control step against that step's desired pose.",
        "",
        "## Case I: 6D circular path tracking (paper Table I)",
        "",
        f"| metric (moving arm `{moving}`) | paper | ours |",
        "|---|---|---|",
        f"| avg. EE position error [um] | {p1['ee_mean_um']} +- {p1['ee_std_um']} | "
        f"{_um(left['ee_pos_error_m']['mean'])} +- {_um(left['ee_pos_error_m']['std'])} |",
        f"| max. EE position error [um] | {p1['ee_max_um']} | "
        f"{_um(left['ee_pos_error_m']['max'])} |",
        f"| avg. RCM error [um] | {p1['rcm_mean_um']} +- {p1['rcm_std_um']} | "
        f"{_um(left['rcm_error_m']['mean'])} +- {_um(left['rcm_error_m']['std'])} |",
        f"| max. RCM error [um] | {p1['rcm_max_um']} | {_um(left['rcm_error_m']['max'])} |",
        f"| avg. manipulability, no max. task | {p1['manip_off']} +- 0.08 | "
        f"{m_off:.3f} +- {off[moving]['manipulability']['std']:.3f} |",
        f"| avg. manipulability, with max. task | {p1['manip_on']} +- 0.08 | "
        f"{m_on:.3f} +- {left['manipulability']['std']:.3f} |",
        f"| manipulability gain | +{100 * (p1['manip_on'] / p1['manip_off'] - 1):.1f} % | "
        f"+{100 * (m_on / m_off - 1):.1f} % |",
        "",
        "Manipulability is that of the 6x9 tool-tip Jacobian; its value depends on the",
        "arm placement, so compare the gain rather than the absolute numbers.",
        "",
        "![errors](case1/errors.png)",
        "![manipulability](case1/manipulability.png)",
        "",
    ]
    for key, title in (("case2", "Case II: static obstacle (paper Table II)"),
                       ("case3", "Case III: dynamic obstacle (paper Table III)")):
        lines += _obstacle_case(r, key, title)
    m4 = r["case4"]
    tools = m4["arm_names"]
    lines += [
        "## Case IV: two tools on intersecting circles", "",
        "| metric | " + " | ".join(tools) + " |", "|---|" + "---|" * len(tools),
        *["| " + label + " | " + " | ".join(fmt(m4[t]) for t in tools) + " |" for label, fmt in (
            ("max. EE position error [mm]", lambda a: _mm(a["ee_pos_error_m"]["max"])),
            ("final EE position error [um]", lambda a: _um(a["ee_pos_error_m"]["final"])),
            ("max. RCM error [um]", lambda a: _um(a["rcm_error_m"]["max"])),
            ("min. distance [mm]", lambda a: _mm(a["min_distance_m"])),
        )],
        "",
        f"Steps below the safety distance: {m4['collisions']}; failed solves: "
        f"{m4['failed_solves']}; joint-limit violations: "
        f"{sum(m4[t]['joint_limit_violations'] for t in tools)}.",
        "",
        "![transition](case4/transition.png)",
        "![path](case4/path.png)",
        "",
        *(_anatomy_section(r["anatomy_camera"]) if "anatomy_camera" in r else []),
        "## Control cycle (this run, every arm, Python)", "",
        "| case | median [ms] | p99 [ms] | max [ms] |", "|---|---|---|---|",
        *[f"| {k} | {r[k]['solve_time_ms']['median']:.3f} | {r[k]['solve_time_ms']['p99']:.3f} | "
          f"{r[k]['solve_time_ms']['max']:.3f} |" for k in r],
        "",
        "See `python -m app bench` for the timing benchmark.",
        "",
    ]
    return "\n".join(lines)
