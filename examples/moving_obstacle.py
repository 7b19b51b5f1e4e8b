"""Two tools and a sphere that moves through the site at 2 cm/s (the paper's Case III):
run it headless and plot each tool's distance to the nearest obstacle or tool.

    python examples/moving_obstacle.py [OUT_DIR]

Writes ``OUT_DIR/moving_obstacle.png`` (default: the current folder) and prints the
closest approach against the safety distance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from app.resources import builtin_scenario  # noqa: E402
from app.scenario import load_scenario  # noqa: E402
from app.sim.runner import run_scenario  # noqa: E402


def main(out_dir: Path = Path(".")) -> dict[str, float]:
    """Run Case III, plot the distances; returns the closest approach and the safety
    distance [m] and the number of failed solves."""
    scenario = load_scenario(builtin_scenario("case3_dynamic_obstacle"))
    log = run_scenario(scenario)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for i, name in enumerate(log.arm_names):
        ax.plot(log.t_s, log.min_distance_m[:, i] * 1e3, label=name)
    safety_m = scenario.collision.safety_distance_m
    ax.axhline(safety_m * 1e3, color="red", linestyle="--", label="safety distance")
    ax.set(xlabel="t [s]", ylabel="nearest distance [mm]", title=scenario.name)
    ax.legend()
    fig.tight_layout()
    out_dir.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_dir / "moving_obstacle.png", dpi=100)
    plt.close(fig)
    return {"min_distance_m": float(log.min_distance_m.min()), "safety_distance_m": safety_m,
            "failed_solves": float((~log.ok).sum())}


if __name__ == "__main__":
    out = main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("."))
    print(f"closest approach {out['min_distance_m'] * 1e3:.2f} mm (safety "
          f"{out['safety_distance_m'] * 1e3:.1f} mm), failed solves {out['failed_solves']:.0f}")
