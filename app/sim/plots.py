"""PNG figures of a run, in the spirit of the paper's Fig. 6-9 (matplotlib, Agg)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from app.colours import arm_colour  # noqa: E402
from app.sim.runner import RunLog  # noqa: E402


def _colour(i: int) -> str:
    """Arm ``i``'s colour, the same as in the live scene and panel (:mod:`app.colours`)."""
    return arm_colour(i).hex


def _floor(x: np.ndarray) -> np.ndarray:
    return np.maximum(x, 1e-12)


def plot_errors(log: RunLog, path: Path) -> Path:
    """EE position and RCM errors over time, log scale (Fig. 6)."""
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for i, name in enumerate(log.arm_names):
        axes[0].semilogy(log.t_s, _floor(log.ee_pos_error_m[:, i]) * 1e6, color=_colour(i),
                         lw=0.9, label=name)
        axes[1].semilogy(log.t_s, _floor(log.rcm_error_m[:, i]) * 1e6, color=_colour(i),
                         lw=0.9, label=name)
    axes[0].set_ylabel("EE position error [um]")
    axes[1].set_ylabel("RCM error [um]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper right")
    axes[0].set_title(log.scenario.name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_manipulability(log: RunLog, path: Path, baseline: RunLog | None = None,
                        arm: int = 0) -> Path:
    """Manipulability over time, with the run without the task if given (Fig. 7)."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    name = log.arm_names[arm]
    ax.plot(log.t_s, log.manipulability[:, arm], color=_colour(arm), lw=1.2,
            label=f"{name}: with maximisation (mean {log.manipulability[:, arm].mean():.3f})")
    if baseline is not None:
        ax.plot(baseline.t_s, baseline.manipulability[:, arm], color="tab:gray", lw=1.2, ls="--",
                label=f"{name}: without (mean {baseline.manipulability[:, arm].mean():.3f})")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("manipulability index")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title(log.scenario.name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_transition(log: RunLog, path: Path) -> Path:
    """Transition gain, EE and RCM errors and distance over time (Fig. 8A / 9A)."""
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    sc = log.scenario
    for i, name in enumerate(log.arm_names):
        c = _colour(i)
        axes[0].plot(log.t_s, log.beta[:, i], color=c, lw=1.0, label=name)
        axes[1].semilogy(log.t_s, _floor(log.ee_pos_error_m[:, i]) * 1e3, color=c, lw=0.9,
                         label=name)
        axes[2].semilogy(log.t_s, _floor(log.rcm_error_m[:, i]) * 1e3, color=c, lw=0.9,
                         label=name)
        axes[3].plot(log.t_s, log.min_distance_m[:, i] * 1e3, color=c, lw=1.0, label=name)
    axes[3].axhline(sc.collision.safety_distance_m * 1e3, color="tab:red", ls="--", lw=1,
                    label="safety distance")
    axes[3].axhline(sc.collision.activation_distance_m * 1e3, color="tab:gray", ls=":", lw=1,
                    label="activation distance")
    axes[0].set_ylabel("beta")
    axes[0].set_ylim(-0.05, 1.05)
    axes[1].set_ylabel("EE error [mm]")
    axes[2].set_ylabel("RCM error [mm]")
    axes[3].set_ylabel("min distance [mm]")
    # No collision pair (a single arm, no obstacle): every distance is inf, none drawn.
    finite = log.min_distance_m[np.isfinite(log.min_distance_m)]
    top = float(finite.max()) if finite.size else math.inf
    cap = 3 * sc.collision.activation_distance_m * 1e3
    axes[3].set_ylim(0, min(top * 1e3 * 1.1, cap) if math.isfinite(top) and top > 0 else cap)
    if not finite.size:
        axes[3].text(0.5, 0.5, "no collision pairs", transform=axes[3].transAxes,
                     ha="center", va="center", color="tab:gray")
    axes[3].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[0].set_title(sc.name)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_path(log: RunLog, path: Path) -> Path:
    """Tool-tip paths against the desired ones, top view (x-y) and side view (x-z)."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 5))
    views = ((0, 1, "x [mm]", "y [mm]"), (0, 2, "x [mm]", "z [mm]"))
    for ax, (a, b, la, lb) in zip(axes, views, strict=True):
        for i, name in enumerate(log.arm_names):
            c = _colour(i)
            ax.plot(log.tip_desired_m[:, i, a] * 1e3, log.tip_desired_m[:, i, b] * 1e3,
                    color=c, ls="--", lw=1.0, alpha=0.7, label=f"{name} desired")
            ax.plot(log.tip_m[:, i, a] * 1e3, log.tip_m[:, i, b] * 1e3, color=c, lw=1.4,
                    label=f"{name} actual")
        for o, spec in enumerate(log.scenario.obstacles):
            centres = log.obstacle_m[:, o]
            if spec.motion != "static":
                ax.plot(centres[:, a] * 1e3, centres[:, b] * 1e3, color="tab:red", lw=0.8,
                        ls=":", label=f"{spec.name} centre path")
            # Obstacle at its closest approach to any tool.
            k = int(np.argmin(np.min(log.min_distance_m, axis=1)))
            circ = plt.Circle((centres[k, a] * 1e3, centres[k, b] * 1e3), spec.radius_m * 1e3,
                              color="tab:red", alpha=0.3, label=f"{spec.name} (closest approach)")
            ax.add_patch(circ)
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize=7)
    fig.suptitle(f"{log.scenario.name}: tool-tip paths")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_camera(log: RunLog, path: Path) -> Path:
    """Angle of each followed tip off the endoscope's optical axis over time [deg],
    with half the field of view, and the working distance [mm]."""
    from app.scenario.spec import CameraTarget

    assert log.camera_tip_angle_rad is not None and log.camera_distance_m is not None
    cam = log.camera_arms[0]
    target = log.scenario.arms[cam].target
    assert isinstance(target, CameraTarget)
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for k, name in enumerate(target.follow):
        i = log.arm_names.index(name)
        ax.plot(log.t_s, np.degrees(log.camera_tip_angle_rad[:, 0, k]), color=_colour(i),
                label=f"{name} tip")
    ax.axhline(np.degrees(0.5 * target.fov_rad), color="k", ls="--", lw=1,
               label="edge of the view")
    ax.axhline(np.degrees(0.5 * target.fov_rad - target.margin_rad), color="0.5", ls=":",
               lw=1, label="the camera follows beyond")
    ax.set_ylabel("angle off the axis [deg]")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(f"endoscope ({log.arm_names[cam]}): tips in view")
    bx.plot(log.t_s, log.camera_distance_m[:, 0] * 1e3, color=_colour(cam))
    lo, hi = target.distance_m
    bx.axhspan(lo * 1e3, hi * 1e3, color="0.9", label="working-distance band")
    bx.set_ylabel("working distance [mm]")
    bx.set_xlabel("t [s]")
    bx.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_organs(log: RunLog, path: Path) -> Path:
    """Smallest tool distance to each obstacle over time [mm], with its own safety
    distance."""
    assert log.obstacle_min_distance_m is not None
    fig, ax = plt.subplots(figsize=(7, 3.5))
    cycle = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for o, spec in enumerate(log.scenario.obstacles):
        c = cycle[o % len(cycle)]
        own = (spec.safety_distance_m if spec.safety_distance_m is not None
               else log.scenario.collision.safety_distance_m)
        ax.plot(log.t_s, log.obstacle_min_distance_m[:, o] * 1e3, color=c, label=spec.name)
        ax.axhline(own * 1e3, color=c, ls=":", lw=1)
    ax.set_ylabel("nearest tool [mm] (dotted: safety)")
    ax.set_xlabel("t [s]")
    ax.set_ylim(bottom=0.0)
    ax.legend(loc="upper right", fontsize=8, ncol=2)
    ax.set_title("distance to each obstacle")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_plots(log: RunLog, out_dir: Path, baseline: RunLog | None = None) -> list[Path]:
    """All figures of a run into ``out_dir``; returns their paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_errors(log, out_dir / "errors.png"),
        plot_manipulability(log, out_dir / "manipulability.png", baseline),
        plot_transition(log, out_dir / "transition.png"),
        plot_path(log, out_dir / "path.png"),
    ]
    if log.camera_arms and log.camera_tip_angle_rad is not None:
        paths.append(plot_camera(log, out_dir / "camera.png"))
    if log.scenario.obstacles and log.obstacle_min_distance_m is not None:
        paths.append(plot_organs(log, out_dir / "obstacles.png"))
    return paths
