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
    lo, hi = sc.tasks.shaft_trocar_min_m, sc.tasks.shaft_trocar_max_m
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
        if log.insertion_m is not None:
            s = log.insertion_m[:, i]
            past = np.maximum(np.maximum(lo - s, s - hi), 0.0)
            arms[name]["insertion_m"] = {"min": float(np.min(s)), "max": float(np.max(s)),
                                         "final": float(s[-1])}
            arms[name]["insertion_bounds_m"] = {"min": lo, "max": hi}
            arms[name]["insertion_past_bound_m"] = float(np.max(past))
    step_min = np.min(log.min_distance_m, axis=1)
    margin = (np.min(log.min_margin_m, axis=1) if log.min_margin_m is not None
              else step_min - safety)
    obstacles = {}
    for o, spec in enumerate(sc.obstacles):
        if log.obstacle_min_distance_m is None:
            break
        d = log.obstacle_min_distance_m[:, o]
        own = spec.safety_distance_m if spec.safety_distance_m is not None else safety
        obstacles[spec.name] = {
            "min_distance_m": float(np.min(d)) if np.all(np.isfinite(d)) else None,
            "safety_distance_m": own,
            "steps_below_safety": int(np.sum(d < own)),
        }
    extra: dict[str, Any] = {}
    if obstacles:
        extra["obstacles"] = obstacles
    if log.camera_arms and log.camera_tip_angle_rad is not None:
        from app.scenario.spec import CameraTarget

        cam_i = log.camera_arms[0]
        target = sc.arms[cam_i].target
        assert isinstance(target, CameraTarget)
        angles = log.camera_tip_angle_rad[:, 0, :len(target.follow)]
        worst = np.max(angles, axis=1)
        dist = log.camera_distance_m[:, 0] if log.camera_distance_m is not None else worst
        out = worst > 0.5 * target.fov_rad
        longest, run = 0, 0
        for flag in out:
            run = run + 1 if flag else 0
            longest = max(longest, run)
        extra["camera"] = {
            "arm": log.arm_names[cam_i],
            "follows": list(target.follow),
            "fov_rad": target.fov_rad,
            "tips_in_view_fraction": float(np.mean(worst <= 0.5 * target.fov_rad)),
            "max_tip_angle_deg": float(np.degrees(np.max(worst))),
            "longest_out_of_view_s": longest * sc.dt_s,
            "working_distance_m": _stats(dist, ("mean", "max")) | {"min": float(np.min(dist))},
        }
    return {
        "scenario": sc.name,
        "source": str(sc.source) if sc.source else None,
        "steps": int(len(log.t_s)),
        "dt": sc.dt_s,
        "duration_s": float(len(log.t_s) * sc.dt_s),
        "safety_distance_m": safety,
        "activation_distance_m": sc.collision.activation_distance_m,
        "solve_time_ms": _stats(log.cycle_ms, ("median", "p99", "max")),
        "collisions": int(np.sum(margin < 0.0)),
        "min_distance_m": float(np.min(step_min)) if np.all(np.isfinite(step_min)) else None,
        "failed_solves": int(np.sum(~log.ok)),
        "failure_messages": log.messages,
        "tasks": {"manipulability": sc.tasks.manipulability,
                  "collision_avoidance": sc.tasks.collision_avoidance,
                  "collision_damper": sc.tasks.collision_damper,
                  "insertion_limits": sc.tasks.insertion_limits,
                  "rcm_rows": sc.tasks.rcm_rows},
        "arm_names": list(log.arm_names),
        **extra,
        **arms,
    }
