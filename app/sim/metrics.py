"""Metrics of a run, with the names fixed in docs/design.md (``metrics.json``)."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.sim.runner import RunLog


def _stats(x: np.ndarray, keys: tuple[str, ...]) -> dict[str, float]:
    out: dict[str, float] = {}
    for k in keys:
        if k == "mean":
            out[k] = float(np.mean(x))
        elif k == "std":
            out[k] = float(np.std(x))
        elif k == "max":
            out[k] = float(np.max(x))
        elif k == "final":
            out[k] = float(x[-1])
        elif k == "median":
            out[k] = float(np.median(x))
        elif k == "p99":
            out[k] = float(np.percentile(x, 99))
    return out


def compute_metrics(log: RunLog) -> dict[str, Any]:
    """Per-arm and global metrics of a run (SI units; see docs/design.md)."""
    sc = log.scenario
    safety = sc.collision.safety_distance_m
    arms: dict[str, Any] = {}
    for i, name in enumerate(log.arm_names):
        md = log.min_distance_m[:, i]
        arms[name] = {
            "ee_pos_error_m": _stats(log.ee_pos_error_m[:, i], ("mean", "std", "max", "final")),
            "ee_rot_error_rad": _stats(log.ee_rot_error_rad[:, i], ("mean", "max", "final")),
            "rcm_error_m": _stats(log.rcm_error_m[:, i], ("mean", "std", "max")),
            "manipulability": _stats(log.manipulability[:, i], ("mean", "std")),
            "min_distance_m": float(np.min(md)) if np.all(np.isfinite(md)) else None,
            "beta_max": float(np.max(log.beta[:, i])),
            "joint_limit_violations": int(np.sum(log.limit_violations[:, i])),
        }
    step_min = np.min(log.min_distance_m, axis=1)
    return {
        "scenario": sc.name,
        "source": str(sc.source) if sc.source else None,
        "steps": int(len(log.t_s)),
        "dt": sc.dt_s,
        "duration_s": float(len(log.t_s) * sc.dt_s),
        "safety_distance_m": safety,
        "activation_distance_m": sc.collision.activation_distance_m,
        "solve_time_ms": _stats(log.cycle_ms, ("median", "p99", "max")),
        "collisions": int(np.sum(step_min < safety)),
        "min_distance_m": float(np.min(step_min)) if np.all(np.isfinite(step_min)) else None,
        "failed_solves": int(np.sum(~log.ok)),
        "failure_messages": log.messages,
        "tasks": {"manipulability": sc.tasks.manipulability,
                  "collision_avoidance": sc.tasks.collision_avoidance,
                  "collision_damper": sc.tasks.collision_damper,
                  "rcm_rows": sc.tasks.rcm_rows},
        "arm_names": list(log.arm_names),
        **arms,
    }
