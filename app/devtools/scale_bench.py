"""``python -m app bench --scale``: how the control cycle grows with arms and with pairs.

Two curves, each point a closed loop of ``cycles`` cycles in this process (after a
warm-up of :data:`WARM_CYCLES`), timed per cycle in wall and thread-CPU time:

* **arms**: 1 to 4 Panda arms around the body wall (the three-arm scene's left,
  right and front arms and a fourth from the back), the first on a 10 mm circle,
  the others holding still; no obstacles, so the pairs are the tool-tool ones
  (9 per pair of arms: 0, 9, 27, 54);
* **pairs**: two arms (the first on its circle) and ``m`` spheres 0.3 m above the
  trocars, beyond every pair's far distance, so each sphere adds 6 far pairs
  (3 capsules of each tool) to the 9 tool-tool pairs: 9 to 207 pairs.  A far pair
  is measured only when it may have come closer
  (:class:`~app.geometry.coherence.PairCoherence`); ``us_per_far_pair`` is the
  least-squares slope of the median cycle time over the number of far pairs.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from app.scenario.loader import parse_scenario
from app.scenario.scene import build_scene

WARM_CYCLES = 200
"""Cycles run before the timed ones (warm starts, caches)."""
ARM_COUNTS = (1, 2, 3, 4)
SPHERE_COUNTS = (0, 1, 4, 11, 22, 33)
"""Spheres of the pairs curve: 9 + 6 m pairs = 9, 15, 33, 75, 141, 207."""

_ARMS = {
    "left": ((-0.65, 0.0, -0.4), 0.0, (-0.05, 0.0, 0.0)),
    "right": ((0.65, 0.0, -0.4), math.pi, (0.05, 0.0, 0.0)),
    "front": ((0.0, -0.65, -0.4), math.pi / 2, (0.0, -0.06, 0.0)),
    "back": ((0.0, 0.65, -0.4), -math.pi / 2, (0.0, 0.06, 0.0)),
}
"""Base position [m], base yaw [rad] and trocar [m] of each arm."""


def _document(n_arms: int, n_spheres: int, cycles: int) -> dict[str, Any]:
    arms: dict[str, Any] = {}
    for k, (name, (base, yaw, trocar)) in enumerate(list(_ARMS.items())[:n_arms]):
        below = (0.75 * trocar[0], 0.75 * trocar[1], -0.075)
        target: dict[str, Any] = (
            {"kind": "circle", "centre_m": [below[0], below[1] + 0.01, -0.08],
             "radius_m": 0.01, "period_s": 10.0, "direction": 1} if k == 0
            else {"kind": "fixed", "position_m": list(below)})
        arms[name] = {"robot": "panda", "base_position_m": list(base),
                      "base_rpy_rad": [0.0, 0.0, yaw], "trocar_m": list(trocar),
                      "target": target}
    obstacles = {f"s{j}": {"centre_m": [-0.2 + 0.04 * (j % 11), -0.1 + 0.1 * (j // 11), 0.3],
                           "radius_m": 0.01, "motion": "static"}
                 for j in range(n_spheres)}
    duration = (WARM_CYCLES + cycles + 10) * 1e-3
    doc: dict[str, Any] = {
        "scenario": {"name": f"scale {n_arms} arms {n_spheres} spheres",
                     "dt_s": 0.001, "duration_s": duration},
        "tasks": {"manipulability": True, "collision_avoidance": True},
        "collision": {"activation_distance_m": 0.03, "safety_distance_m": 0.005},
        "arms": arms,
    }
    if obstacles:
        doc["obstacles"] = obstacles
    return doc


def _time(n_arms: int, n_spheres: int, cycles: int) -> dict[str, Any]:
    scene = build_scene(parse_scenario(_document(n_arms, n_spheres, cycles)))
    ctl = scene.controller
    dt = scene.scenario.dt_s
    q = [qi.copy() for qi in scene.q0]
    wall = np.empty(cycles)
    cpu = np.empty(cycles)
    failed = 0
    for k in range(WARM_CYCLES + cycles):
        t = k * dt
        targets = [tr.sample(t) for tr in scene.trajectories]
        obstacles = scene.obstacle_samples(t)
        w0, c0 = time.perf_counter(), time.thread_time()
        res = ctl.step(q, targets, obstacles)
        q = ctl.integrate(q, res.dq)
        w1, c1 = time.perf_counter(), time.thread_time()
        if k >= WARM_CYCLES:
            wall[k - WARM_CYCLES] = (w1 - w0) * 1e3
            cpu[k - WARM_CYCLES] = (c1 - c0) * 1e3
            failed += not res.ok
    far = int(np.sum(res.batch.distance_m >= ctl.settings.far_m)) if ctl.n_pairs else 0
    return {"arms": n_arms, "spheres": n_spheres, "pairs": ctl.n_pairs, "far_pairs": far,
            "cycle_ms_median": float(np.median(wall)),
            "cycle_ms_p99": float(np.percentile(wall, 99)),
            "cycle_cpu_ms_median": float(np.median(cpu)), "failed_solves": failed}


def run_scale(cycles: int = 2000) -> dict[str, Any]:
    """Both curves (module docstring); ``cycles`` timed cycles a point."""
    arms = [_time(k, 0, cycles) for k in ARM_COUNTS]
    pairs = [_time(2, m, cycles) for m in SPHERE_COUNTS]
    x = np.array([p["far_pairs"] for p in pairs], float)
    y = np.array([p["cycle_cpu_ms_median"] for p in pairs]) * 1e3
    slope = float(np.polyfit(x, y, 1)[0]) if np.ptp(x) > 0 else float("nan")
    return {"cycles": cycles, "arms": arms, "pairs": pairs,
            "us_per_far_pair": slope}


def scale_summary(r: dict[str, Any]) -> str:
    """The curves as two small tables."""
    lines = [f"Scale ({r['cycles']} cycles a point; median wall / CPU ms, p99 wall ms)",
             "  arms  pairs   median    CPU      p99   failed"]
    for p in r["arms"]:
        lines.append(f"  {p['arms']:4d}  {p['pairs']:5d}  {p['cycle_ms_median']:7.3f}  "
                     f"{p['cycle_cpu_ms_median']:7.3f}  {p['cycle_ms_p99']:7.3f}  "
                     f"{p['failed_solves']:6d}")
    lines.append("  spheres  pairs (far)   median    CPU      p99   failed")
    for p in r["pairs"]:
        lines.append(f"  {p['spheres']:7d}  {p['pairs']:5d} ({p['far_pairs']:3d})  "
                     f"{p['cycle_ms_median']:7.3f}  {p['cycle_cpu_ms_median']:7.3f}  "
                     f"{p['cycle_ms_p99']:7.3f}  {p['failed_solves']:6d}")
    lines.append(f"  CPU cost of a far pair: {r['us_per_far_pair']:.2f} us (least-squares slope)")
    return "\n".join(lines)
