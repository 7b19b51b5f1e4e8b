"""The per-cycle invariant monitor and a short soak of the live app.

The soak asserts the invariants and that the app kept running and serving; it
reports the achieved rate but never asserts it (no wall-clock assertions).
"""

from __future__ import annotations

import json
import math
import os
import pickle
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.control.controller import StepResult
from app.devtools.soak import SoakConfig, rss_kb, run_soak
from app.devtools.soak_landing import LAND_WITHIN_S
from app.limits.joint_limits import limit_excess
from app.runtime.control_loop import ControlLoop, load_scene
from app.runtime.control_process import _from_wire, _to_wire
from app.runtime.inputs import InputSlot
from app.runtime.invariants import LIMIT_TOL_RAD, RCM_LIMIT_M, InvariantMonitor
from tests.support import PANDA_DRIVEN, ROOT, scenario_path

SOAK_S = 12.0
"""Length of the in-suite soak [s] (the 20-minute one is run by hand)."""


_ENTRY = st.one_of(st.floats(allow_nan=True, allow_infinity=True, width=64),
                   st.sampled_from([0.0, -0.0, 1e300, -1e300, math.inf, -math.inf, math.nan]))


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(_ENTRY, st.floats(-1e6, 1e6), st.floats(0.0, 1e300)), min_size=1,
                max_size=40))
def test_the_compiled_limit_check_is_numpys(rows: list[tuple[float, float, float]]) -> None:
    """The monitor's fast path (:func:`limit_excess`) writes and returns what numpy's
    four calls did: ``|x - mid| - half`` and its maximum, NaN if any entry is NaN."""
    x, mid, half = (np.array(c, dtype=float) for c in zip(*rows, strict=True))
    with np.errstate(invalid="ignore", over="ignore"):
        want = np.abs(x - mid) - half
        want_max = float(np.maximum.reduce(want))
    got = x.copy()
    got_max = limit_excess(got, mid, half)
    np.testing.assert_array_equal(got, want)
    assert (math.isnan(got_max) and math.isnan(want_max)) or got_max == want_max


@pytest.fixture(scope="module")
def stepped() -> tuple[ControlLoop, list[np.ndarray], StepResult]:
    """A teleop control loop, its joint state and one step result at that state."""
    loop = ControlLoop(load_scene(scenario_path("teleop"), ()), InputSlot())
    c = loop.controller
    q = [qi.copy() for qi in loop.joints]
    res = c.step(q, loop.driver.targets(0.0), loop.driver.obstacle_samples())
    assert res.ok
    return loop, q, res


def monitor_for(loop: ControlLoop) -> InvariantMonitor:
    c = loop.controller
    return InvariantMonitor(loop.scene.arms, c.settings.safety_m, [p.label for p in c.pairs])


def with_arm(res: StepResult, i: int, **changes: float) -> StepResult:
    arms = list(res.arms)
    arms[i] = replace(arms[i], **changes)
    return replace(res, arms=arms)


def test_clean_cycles_hold(stepped: tuple[ControlLoop, list[np.ndarray], StepResult]) -> None:
    loop, q, res = stepped
    m = monitor_for(loop)
    for _ in range(5):
        assert m.observe(q, res)
    s = m.summary()
    assert s.ok and s.cycles == 5 and s.violations == 0 and s.first_violation == ""
    assert s.max_rcm_error_m == pytest.approx(max(a.rcm_error_m for a in res.arms))
    assert s.min_distance_m == pytest.approx(min(a.min_distance_m for a in res.arms))


def test_each_violation_is_counted(
        stepped: tuple[ControlLoop, list[np.ndarray], StepResult]) -> None:
    loop, q, res = stepped
    arm = loop.scene.arms[1]
    m = monitor_for(loop)

    bad_q = [qi.copy() for qi in q]
    bad_q[0][3] = np.nan
    assert not m.observe(bad_q, res)
    assert m.summary().non_finite == 1 and "non-finite q" in m.summary().first_violation

    bad_dq = replace(res, dq=[res.dq[0], np.full(PANDA_DRIVEN, np.inf)])
    assert not m.observe(q, bad_dq)
    assert m.summary().non_finite == 2

    beyond = [qi.copy() for qi in q]
    beyond[1][2] = arm.q_upper[2] + 1e-3
    assert not m.observe(beyond, res)
    s = m.summary()
    assert s.limit_violations == 1 and s.max_limit_excess_rad == pytest.approx(1e-3)
    at_limit = [qi.copy() for qi in q]
    at_limit[1][2] = arm.q_upper[2] + 0.5 * LIMIT_TOL_RAD  # rounding, not a violation
    assert m.observe(at_limit, res)

    assert not m.observe(q, with_arm(res, 0, rcm_error_m=2 * RCM_LIMIT_M))
    s = m.summary()
    assert s.rcm_violations == 1 and s.max_rcm_error_m == pytest.approx(2 * RCM_LIMIT_M)

    assert not m.observe(q, with_arm(res, 1, rcm_error_m=math.nan))
    assert m.summary().non_finite == 3

    failed = replace(res, ok=False, message="QP level 'rcm' failed: test")
    assert m.observe(q, failed)  # counted, not a violation
    assert m.summary().failed_solves == 1
    assert m.summary().first_failure == "cycle 7: QP level 'rcm' failed: test"

    s = m.summary()
    assert not s.ok and s.violations == 3 + 1 + 1
    assert s.first_violation.startswith("cycle 1: non-finite q")


def test_contacts_must_be_reported(
        stepped: tuple[ControlLoop, list[np.ndarray], StepResult]) -> None:
    loop, q, res = stepped
    m = monitor_for(loop)
    labels = [p.label for p in loop.controller.pairs]
    k = labels.index("left.jaw|ball")
    dist = res.batch.distance_m.copy()
    dist[k] = 0.001  # below the 5 mm safety distance
    close = with_arm(replace(res, batch=replace(res.batch, distance_m=dist)), 0,
                     min_distance_m=0.001)
    assert m.observe(q, replace(close, contacts=[labels[k]]))
    s = m.summary()
    assert s.ok and s.contact_cycles == 1 and s.min_distance_m == pytest.approx(0.001)
    assert not m.observe(q, replace(close, contacts=[]))
    s = m.summary()
    assert s.unreported_contacts == 1 and "left.jaw|ball" in s.first_violation


def test_contacts_are_judged_by_each_pairs_own_safety_distance() -> None:
    """The anatomy scene: a bowel loop's 3 mm and the vessel's 8 mm, beside the 5 mm of
    the rest.  4 mm from a bowel loop is no contact (the controller does not report
    one and the monitor must not ask for it); 6 mm from the vessel is one."""
    loop = ControlLoop(load_scene(scenario_path("anatomy"), ()), InputSlot())
    c = loop.controller
    q = [qi.copy() for qi in loop.joints]
    res = c.step(q, loop.driver.targets(0.0), loop.driver.obstacle_samples())
    labels = [p.label for p in c.pairs]
    m = monitor_for(loop)
    bowel, vessel = labels.index("left.jaw|bowel1"), labels.index("left.jaw|vessel")
    assert c.settings.safety_m[bowel] == pytest.approx(0.003)
    assert c.settings.safety_m[vessel] == pytest.approx(0.008)
    for k, d_m, contact in ((bowel, 0.004, False), (vessel, 0.006, True)):
        dist = np.full_like(res.batch.distance_m, 0.05)
        dist[k] = d_m
        near = with_arm(replace(res, batch=replace(res.batch, distance_m=dist)), 0,
                        min_distance_m=d_m)
        assert m.observe(q, replace(near, contacts=[])) is not contact
        assert m.observe(q, replace(near, contacts=[labels[k]]))
    s = m.summary()
    assert s.unreported_contacts == 1 and "left.jaw|vessel" in s.first_violation
    with pytest.raises(ValueError, match="safety distances for"):
        m.configure(loop.scene.arms, np.zeros(3), labels)


def test_configure_keeps_the_counters(
        stepped: tuple[ControlLoop, list[np.ndarray], StepResult]) -> None:
    loop, q, res = stepped
    m = monitor_for(loop)
    m.observe(q, with_arm(res, 0, rcm_error_m=2 * RCM_LIMIT_M))
    c = loop.controller
    m.configure(loop.scene.arms, 0.002, [p.label for p in c.pairs])
    assert m.observe(q, res)
    assert m.summary().cycles == 2 and m.summary().rcm_violations == 1


def test_the_loop_checks_every_cycle() -> None:
    loop = ControlLoop(load_scene(scenario_path("teleop"), ()), InputSlot())
    loop.run_cycles(30)
    s = loop.invariants
    assert s.cycles == 30 and s.ok
    assert 0.0 < s.max_rcm_error_m < RCM_LIMIT_M


def test_short_soak_holds_the_invariants() -> None:
    report = run_soak(SoakConfig(SOAK_S, clients=3, draggers=2, seed=7))
    print("\n".join(report.lines()))
    inv = report.invariants
    assert inv is not None
    assert report.problems == [], report.problems
    assert inv.ok, inv.first_violation
    assert inv.non_finite == 0 and inv.limit_violations == 0
    assert inv.rcm_violations == 0 and inv.max_rcm_error_m < RCM_LIMIT_M
    assert inv.unreported_contacts == 0
    assert inv.cycles > 0 and report.windows > 0  # the loop kept running
    assert sum(report.drags.values()) > 0 and report.updates_sent > 0
    assert report.client_non_finite == 0 and report.client_disconnects == 0
    assert report.rss_server_kb[0] > 0 and report.rss_control_kb[1] > 0
    assert report.control_pid > 0 and rss_kb(report.control_pid) == 0  # it has exited
    # the clients ran in a process of their own, which has exited too; the server's
    # memory was sampled with every rate window
    assert report.config.clients_process
    assert report.clients_pids and os.getpid() not in report.clients_pids
    assert all(p > 0 and rss_kb(p) == 0 for p in report.clients_pids)
    assert len(report.memory_trace) >= report.windows
    assert all(row[1] > 0 and row[2] > 0 for row in report.memory_trace)
    assert report.rss_server_warm_kb > 0 and report.to_dict()["rss_kb"]["server"]["flat"] in (
        True, False)
    assert report.ok and report.lines()[-1].startswith("result: PASS")
    # every loaded window is traced, in time order, with its largest step
    trace = report.window_trace
    assert len(trace) == report.windows
    assert all(a[0] < b[0] for a, b in zip(trace, trace[1:], strict=False))
    assert min(w[1] for w in trace) == pytest.approx(report.rate_min_hz, abs=0.1)
    assert max(w[2] for w in trace) == pytest.approx(report.step_ms_max, abs=1e-3)
    # the host's steal share of each window, from /proc/stat: a fraction
    assert all(0.0 <= w[3] <= 1.0 for w in trace)
    low = [w[1] for w in trace if w[3] < 0.1]
    if low:
        assert report.min_low_steal_hz == pytest.approx(min(low))
    else:  # the host took 10 % or more of every window (CI saw 17.9 % over a run)
        assert math.isnan(report.min_low_steal_hz) and not report.rate_held
    assert len(report.high_steal_windows) + len(low) == len(trace)
    floor = 0.9 * report.target_hz
    assert report.slow_windows == sum(1 for w in trace if w[1] < floor)
    assert report.to_dict()["rate_hz"]["below_90_percent_of_target"] == report.slow_windows
    assert json.loads(json.dumps(report.to_dict()))["ok"] is True
    # CPU accounting: the control process computes every cycle, so each costs CPU,
    # at most the wall time of a window per its cycles (plus the bridge thread's
    # share, bounded by the 2 cores); the server works in both phases.
    idle, loaded = report.control_cpu_ms_per_cycle
    for per_cycle in (idle, loaded):
        assert 0.0 < per_cycle < 2.0 * 1e3 / min(w[1] for w in trace)
    assert all(0.0 < c <= os.cpu_count() for c in report.server_cpu_cores)
    assert report.to_dict()["cpu"]["control_ms_per_cycle"]["loaded"] == pytest.approx(loaded)
    assert any(line.startswith("CPU: control process") for line in report.lines())
    # the loop's work besides the step: positive, and below the whole cycle's wall time
    for around in report.loop_around_us:
        assert 0.0 < around < 1e6 / min(w[1] for w in trace)
    assert report.to_dict()["cpu"]["loop_besides_step_us"]["idle"] == pytest.approx(
        report.loop_around_us[0])
    if report.cpu_split:
        assert "control loop on CPU" in report.lines()[0]


def test_soak_command_prints_one_json_object() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "app", "soak", "--minutes", "0.1", "--clients", "2",
         "--draggers", "1", "--seed", "3", "--json"],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    out = json.loads(proc.stdout)
    assert out["ok"] is True and out["clients"] == 2 and out["draggers"] == 1
    assert out["cycles"] > 0 and out["invariants"]["non_finite"] == 0
    assert set(out["rate_hz"]) >= {"mean", "min", "baseline_one_idle_client"}
    assert out["rss_kb"]["control"]["start"] > 0
    per = out["rate_hz"]["per_window"]
    assert per["columns"] == ["t_s", "rate_hz", "step_ms_max", "steal"]
    assert len(per["rows"]) == out["rate_hz"]["windows"]
    assert "min_low_steal" in out["rate_hz"] and 0.0 <= out["steal"]["mean"] <= 1.0


@pytest.mark.parametrize("args", [["--minutes", "0"], ["--clients", "2", "--draggers", "3"],
                                  ["--minutes", "nan"]])
def test_soak_command_rejects_bad_arguments(args: list[str]) -> None:
    proc = subprocess.run([sys.executable, "-m", "app", "soak", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "error" in proc.stderr


def test_snapshot_wire_form_round_trips_exactly(
        stepped: tuple[ControlLoop, list[np.ndarray], StepResult]) -> None:
    """Snapshots cross the process boundary with their poses as float lists (no
    ``pin.SE3`` is unpickled: that leaks in pinocchio 4.1, which the soak's memory
    figures showed), and come back identical."""
    loop, _, _ = stepped
    snap = loop.snapshot
    wire = pickle.loads(pickle.dumps(_to_wire(snap)))
    assert wire.scene is None
    assert all(isinstance(a.T_world_tip, list) for a in wire.arms)
    back = _from_wire(wire)
    for a, b in zip(back.arms, snap.arms, strict=True):
        assert isinstance(a.T_world_tip, pin.SE3)
        assert np.array_equal(a.T_world_tip.homogeneous, b.T_world_tip.homogeneous)
        assert np.array_equal(a.T_world_target.homogeneous, b.T_world_target.homogeneous)
        assert np.array_equal(a.q, b.q)


def test_reloading_clients_and_free_tool_drags() -> None:
    """Clients that reload in a loop beside draggers: every drag of a free tool lands,
    the reloads happen, the invariants hold."""
    from app.resources import builtin_scenario

    report = run_soak(SoakConfig(20.0, clients=8, draggers=2, seed=3, reloaders=3,
                                 scenario=builtin_scenario("three_arms")))
    assert report.ok, report.lines()
    assert report.reloads >= 3
    assert report.free_drags >= 1 and report.free_drags_landed == report.free_drags
    data = report.to_dict()
    assert data["free_tool_drags"] == {"started": report.free_drags,
                                       "landed": report.free_drags_landed,
                                       "contested": report.free_drags_contested,
                                       "latency_max_s": pytest.approx(
                                           report.land_latency_max_s)}
    assert 0.0 <= report.land_latency_max_s <= LAND_WITHIN_S
    assert data["verdict"]["free_tool_drags"]["all_landed"] is True


def test_soak_refuses_more_reloaders_than_idle_clients() -> None:
    with pytest.raises(ValueError, match="reloaders"):
        SoakConfig(10.0, clients=4, draggers=3, reloaders=2)


def test_soak_with_the_clients_in_the_server_process() -> None:
    """``clients_process=False``: the same run with the clients on the server's threads."""
    report = run_soak(SoakConfig(SOAK_S, clients=3, draggers=1, seed=5, reloaders=1,
                                 clients_process=False))
    assert report.ok, report.lines()
    assert report.clients_pids == (os.getpid(),)
    assert sum(report.drags.values()) > 0 and report.reloads >= 1
    assert any("with the simulated clients in it" in line for line in report.lines())
