"""The live cycle under the soak's drags, headless: ``python -m app bench --drags``.

The soak (:mod:`app.devtools.soak`) measures the live app end to end, its web server and
clients on the same cores as the control loop, so its rates move with the
machine's load.  This runs the same simulated users without a server: each of
``draggers`` draws its drags with the soak's rules (:func:`app.devtools.soak.drag_goal`,
:func:`app.devtools.soak.drag_timing`, the same rates, lengths and pauses) and writes the
poses into the input slot of a :class:`~app.runtime.control_loop.ControlLoop`, which
runs back to back.  Time is counted in control cycles (a drag at 30 Hz updates
every 33rd cycle at 1 ms), so a seed gives the same cycles, the same QP calls
and the same result on every machine and in every version that computes the
same joint velocities: the cost of a cycle under hostile input can be compared
between two versions run one after the other.

Targets go through the same validation as a browser's gizmo
(:func:`app.runtime.inputs.validate_pose`; a target beyond
:data:`~app.runtime.inputs.MAX_TARGET_DISTANCE_M` from its trocar is rejected and
counted), obstacles through :func:`app.runtime.inputs.validate_point`; obstacles are
moved, not turned.

Reported: the cycle time (median, p99, max of the wall time from one cycle's
end to the next's, the CPU time per cycle), the QP calls per cycle in all and
per level, the failed solves, the drags by kind and the rejected inputs.  The
bench's own bookkeeping of a cycle (reading its levels and phases, ~25 us) and the
simulated users' inputs between cycles are left out of both times: before
2026-12-21 they were in them.  The timed cycles run with the heap frozen, as the
live loop runs (:func:`app.devtools.bench_env.frozen_heap`).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from app.devtools.bench_env import frozen_heap
from app.devtools.soak import PAUSE_S, DragLayout, drag_goal, drag_pose, drag_timing
from app.runtime.control_loop import ControlLoop, load_scene
from app.runtime.inputs import InputSlot, InvalidInput, validate_point, validate_pose

DEFAULT_DRAGGERS = 2
WARMUP_CYCLES = 500
"""Cycles run with the drags before the timed ones (caches, first QPs)."""


class _CycleDragger:
    """One simulated user, clocked by the control cycles (see the module docstring)."""

    def __init__(self, loop: ControlLoop, layout: DragLayout, rng: np.random.Generator,
                 dt_s: float) -> None:
        self.loop = loop
        self.layout = layout
        self.rng = rng
        self.dt_s = dt_s
        self.drags: dict[str, int] = {}
        self.updates = 0
        self.rejected = 0
        self._idle_until = 0
        self._drag: tuple[str, np.ndarray, pin.Quaternion, np.ndarray, pin.Quaternion] | None
        self._drag = None
        self._start = self._every = self._steps = self._k = 0

    def next_event(self) -> int:
        """The cycle of this user's next action."""
        if self._drag is None:
            return self._idle_until
        return self._start + self._k * self._every

    def act(self, cycle: int) -> None:
        """At ``cycle``: start a drag when idle long enough, send its next pose when due."""
        if self._drag is None:
            if cycle < self._idle_until:
                return
            name, kind, goal_p, goal_wxyz = drag_goal(self.rng, self.layout, self._pose_of)
            self.drags[kind] = self.drags.get(kind, 0) + 1
            T = self._pose_of(name)
            q1 = pin.Quaternion(*(float(v) for v in goal_wxyz))
            self._drag = (name, T.translation.copy(), pin.Quaternion(T.rotation), goal_p, q1)
            rate_hz, self._steps = drag_timing(self.rng)
            self._every = max(1, round(1.0 / (rate_hz * self.dt_s)))
            self._start, self._k = cycle, 0
        if cycle < self.next_event():
            return
        name, p0, q0, p1, q1 = self._drag
        self._k += 1
        p, wxyz = drag_pose(p0, q0, p1, q1, self._k / self._steps)
        self._send(name, p, wxyz)
        if self._k >= self._steps:
            self._drag = None
            pause_s = float(self.rng.uniform(*PAUSE_S))
            self._idle_until = cycle + max(1, round(pause_s / self.dt_s))

    def _pose_of(self, name: str) -> pin.SE3:
        snap = self.loop.snapshot
        lay = self.layout
        for i, arm in enumerate(lay.arms):
            if name == f"/{arm}/target":
                return snap.arms[i].T_world_target
            if name == f"/{arm}/tool_tip":
                return snap.arms[i].T_world_tip
        k = lay.obstacles.index(name)
        return pin.SE3(np.eye(3), np.asarray(snap.obstacle_centres_m[k], dtype=float))

    def _send(self, name: str, p: np.ndarray, wxyz: np.ndarray) -> None:
        self.updates += 1
        lay, slot = self.layout, self.loop.slot
        try:
            for i, arm in enumerate(lay.arms):
                if name == f"/{arm}/target":
                    slot.set_target(i, validate_pose(p, wxyz, lay.trocars_m[i]))
                    return
            slot.set_obstacle(lay.obstacles.index(name), validate_point(p))
        except InvalidInput:
            self.rejected += 1


def _ms(values_s: np.ndarray) -> dict[str, float]:
    return {"median": float(np.median(values_s) * 1e3),
            "p99": float(np.percentile(values_s, 99) * 1e3),
            "max": float(values_s.max() * 1e3), "mean": float(values_s.mean() * 1e3)}


def run_drag_bench(scenario_path: str | Path, cycles: int, overrides: Sequence[str] = (),
                   seed: int = 0, draggers: int = DEFAULT_DRAGGERS,
                   warmup: int = WARMUP_CYCLES) -> dict[str, Any]:
    """Run ``warmup + cycles`` cycles under ``draggers`` simulated users; time the last
    ``cycles`` (see the module docstring).  Returns the figures as a JSON-ready dict."""
    if cycles < 1 or draggers < 1 or warmup < 0:
        raise ValueError(f"bench --drags needs cycles >= 1 and draggers >= 1, got "
                         f"{cycles} cycles and {draggers} draggers")
    scene = load_scene(Path(scenario_path), tuple(overrides))
    loop = ControlLoop(scene, InputSlot(), tuple(overrides))
    dt_s = float(scene.scenario.dt_s)
    layout = DragLayout(tuple(a.name for a in scene.arms),
                        tuple(np.asarray(a.trocar_m, float) for a in scene.scenario.arms),
                        tuple(f"/obstacles/{o.name}" for o in scene.scenario.obstacles))
    users = [_CycleDragger(loop, layout, np.random.default_rng([seed, k]), dt_s)
             for k in range(draggers)]
    names = [s.name for s in loop.controller.hqp.specs]
    qp_calls = np.zeros(len(names), dtype=np.int64)
    qp_time_us = np.zeros(len(names))
    phase_us: dict[str, float] = {}
    ends = np.zeros(cycles + 1)
    """When each timed cycle's own work ended (its ``on_cycle`` was entered) [s]."""
    resumed = np.zeros(cycles + 1)
    """When the loop's work went on after it: this bench's bookkeeping of the cycle
    and the simulated users' inputs (their drags are the server's work in the live
    app, not the loop's) are left out of the next cycle's time [s]."""
    timed = {"on": False, "k": 0, "failed": 0}

    def on_cycle(t_s: float, q: object, targets: object, obstacles: object, res: Any) -> None:
        if not timed["on"]:
            return
        k = timed["k"]
        ends[k] = time.perf_counter()
        timed["k"] = k + 1
        if k > 0:  # the first end only starts the clock
            for j, lv in enumerate(res.levels):
                if lv.qp:
                    qp_calls[j] += 1
                    qp_time_us[j] += lv.solve_time_us
            for name, us in res.phases_us.items():
                phase_us[name] = phase_us.get(name, 0.0) + us
            if not res.ok:
                timed["failed"] += 1
        resumed[k] = time.perf_counter()

    loop.on_cycle = on_cycle
    cycle = 0
    total = warmup + cycles + 1
    cpu0 = 0.0
    with contextlib.ExitStack() as timing:
        while cycle < total:
            if cycle == warmup:
                timed["on"] = True
                timing.enter_context(frozen_heap())  # as the live loop runs once built
                cpu0 = time.thread_time()
            for u in users:
                u.act(cycle)
            # Run up to the next drag event (at least one cycle), never across the warm-up's end.
            stop = min([u.next_event() for u in users] + [total])
            if cycle < warmup:
                stop = min(stop, warmup)
            n = max(1, stop - cycle)
            k = timed["k"]
            if timed["on"] and k > 0:  # the users' inputs are not the next cycle's work
                resumed[k - 1] = time.perf_counter()
            loop.run_cycles(n)
            cycle += n
    cpu_s = time.thread_time() - cpu0
    loop.on_cycle = None
    k = timed["k"]
    steps = ends[1:k] - resumed[:k - 1]
    # Their CPU time as well: the bench's bookkeeping and the users ran alone in this
    # thread, so their wall time is their CPU time.
    cpu_s -= float(np.sum(resumed[:k - 1] - ends[:k - 1]))
    n_timed = steps.size
    drags: dict[str, int] = {}
    for u in users:
        for kind, n in u.drags.items():
            drags[kind] = drags.get(kind, 0) + n
    # Per-cycle means of the controller's phases; "other" is the rest of the live cycle
    # (targets, integration, invariant checks, plots, snapshots).  The first timed
    # cycle only starts the clock, so its phases are left out too.
    phases_ms = {k: v * 1e-3 / max(n_timed, 1) for k, v in phase_us.items()}
    phases_ms["other"] = float(steps.mean() * 1e3 - sum(phases_ms.values())) if n_timed else 0.0
    return {
        "scenario": str(scenario_path),
        "cycles": int(n_timed),
        "seed": seed,
        "draggers": draggers,
        "cycle_ms": _ms(steps),
        "cpu_ms_per_cycle": cpu_s * 1e3 / max(n_timed + 1, 1),
        "qp_calls_per_cycle": float(qp_calls.sum() / max(n_timed, 1)),
        "qp_share_per_level": {nm: float(c / max(n_timed, 1))
                               for nm, c in zip(names, qp_calls, strict=True)},
        "qp_call_ms_mean_per_level": {nm: float(t * 1e-3 / c) if c else 0.0
                                      for nm, t, c in zip(names, qp_time_us, qp_calls,
                                                          strict=True)},
        "phases_ms_mean": phases_ms,
        "failed_solves": int(timed["failed"]),
        "drags": drags,
        "updates": sum(u.updates for u in users),
        "rejected_inputs": sum(u.rejected for u in users),
    }


def summary(r: dict[str, Any]) -> str:
    """The human-readable report of :func:`run_drag_bench`."""
    c = r["cycle_ms"]
    share = ", ".join(f"{k} {100 * v:.0f} %" for k, v in r["qp_share_per_level"].items())
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(r["drags"].items()))
    phases = ", ".join(f"{k} {v:.3f}" for k, v in r["phases_ms_mean"].items())
    per_call = ", ".join(f"{k} {v:.3f}" for k, v in r["qp_call_ms_mean_per_level"].items()
                         if r["qp_share_per_level"][k] > 0.0) or "none"
    cpu = r["cpu_ms_per_cycle"]
    return "\n".join([
        f"Bench under drags: {Path(r['scenario']).name}, {r['draggers']} simulated users "
        f"(seed {r['seed']}), {r['cycles']} cycles back to back, no server",
        f"  cycle: median {c['median']:.3f}  p99 {c['p99']:.3f}  max {c['max']:.3f}  "
        f"mean {c['mean']:.3f} ms; CPU {cpu:.3f} ms a cycle"
        + ("" if math.isfinite(cpu) else " (unknown)"),
        f"  phases (mean ms a cycle): {phases}",
        f"  QP calls: {r['qp_calls_per_cycle']:.2f} a cycle; cycles with a QP call per "
        f"level: {share}",
        f"  one QP call (mean ms): {per_call}",
        f"  failed solves {r['failed_solves']}; drags {kinds}; updates {r['updates']}, "
        f"rejected {r['rejected_inputs']}",
    ])
