"""The control process on a CPU of its own, the server off it (app.runtime.cores), with
real processes and the kernel's own affinity masks."""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app.runtime import cores
from tests.support import poll, running_app

ROOT = Path(__file__).resolve().parents[2]
CPUS = frozenset(os.sched_getaffinity(0))
needs_two = pytest.mark.skipif(len(CPUS) < 2, reason="one CPU: nothing to split")


def _affinities(pid: int) -> dict[int, frozenset[int]]:
    """Every live thread of ``pid`` and its CPUs."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = frozenset(os.sched_getaffinity(int(tid)))
        except OSError:
            continue
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@needs_two
def test_the_split_gives_the_highest_cpu_to_control_and_the_rest_to_the_server() -> None:
    split = cores.split({})
    assert split is not None
    assert split.control == max(CPUS) and split.server == CPUS - {max(CPUS)}
    assert split.before == CPUS and split.control not in split.server
    assert f"CPU {split.control}" in split.text()
    for off in ("off", "OFF", "0", "false", " no "):
        assert cores.split({cores.PINNING_ENV: off}) is None


def test_a_control_process_without_a_chosen_cpu_stays_where_it_is() -> None:
    for env in ({}, {cores.CONTROL_CPU_ENV: ""}, {cores.CONTROL_CPU_ENV: "-1"},
                {cores.CONTROL_CPU_ENV: "one"}):
        assert cores.pin_control_process(env) is None
    assert frozenset(os.sched_getaffinity(0)) == CPUS


@needs_two
def test_a_live_app_pins_its_control_process_and_gives_its_cpus_back_when_it_stops() -> None:
    with running_app(pin_cpus=True) as app:
        split = app.cpu_split
        assert split is not None
        child = app.loop.pid  # type: ignore[union-attr]
        assert child is not None
        assert set(_affinities(child).values()) == {frozenset({split.control})}
        assert set(_affinities(os.getpid()).values()) == {split.server}
        # The loop runs there: its snapshots keep coming.
        t0 = app.loop.snapshot.sim_time_s  # type: ignore[union-attr]
        assert poll(lambda: app.loop.snapshot.sim_time_s > t0 + 0.1, 10.0)  # type: ignore[union-attr]
    assert set(_affinities(os.getpid()).values()) == {CPUS}


def test_a_live_app_without_pinning_leaves_every_cpu_to_everyone() -> None:
    with running_app() as app:
        assert app.cpu_split is None
        child = app.loop.pid  # type: ignore[union-attr]
        assert child is not None
        assert set(_affinities(child).values()) == {CPUS}
        assert set(_affinities(os.getpid()).values()) == {CPUS}


@needs_two
@pytest.mark.parametrize("pinning", ["", "off"])
def test_serve_splits_the_cpus_unless_turned_off(pinning: str, tmp_path: Path) -> None:
    port, log = _free_port(), tmp_path / "serve.log"
    env = {**os.environ, cores.PINNING_ENV: pinning}
    proc = subprocess.Popen([sys.executable, "-m", "app", "--port", str(port)], cwd=ROOT,
                            env=env, stdout=log.open("wb"), stderr=subprocess.STDOUT)
    try:
        assert poll(lambda: "serving " in log.read_text() or proc.poll() is not None, 120.0)
        assert proc.poll() is None, log.read_text()
        time.sleep(0.5)
        children = [int(p) for p in Path(f"/proc/{proc.pid}/task/{proc.pid}/children")
                    .read_text().split()]
        assert len(children) >= 1
        control = next(c for c in children if b"control_process" in
                       Path(f"/proc/{c}/cmdline").read_bytes())
        server_cpus = set(_affinities(proc.pid).values())
        control_cpus = set(_affinities(control).values())
        if pinning == "off":
            assert server_cpus == control_cpus == {CPUS}
            assert "control loop on CPU" not in log.read_text()
        else:
            top = max(CPUS)
            assert control_cpus == {frozenset({top})}
            assert server_cpus == {CPUS - {top}}
            assert f"control loop on CPU {top}" in log.read_text()
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def _realtime_permitted() -> bool:
    """Whether this machine lets a thread ask for SCHED_FIFO (root, CAP_SYS_NICE)."""
    import threading

    answer: list[bool] = []

    def probe() -> None:
        tid = threading.get_native_id()
        try:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(1))
            answer.append(True)
        except OSError:
            answer.append(False)

    t = threading.Thread(target=probe)  # a thread of its own: it ends with the probe
    t.start()
    t.join()
    return answer[0]


def _fifo_threads(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError):
            if os.sched_getscheduler(int(tid)) == os.SCHED_FIFO:
                out.append(int(tid))
    return out


def test_the_real_time_priority_comes_only_with_a_cpu_of_its_own() -> None:
    assert cores.realtime_priority(None, {}) is None
    assert cores.realtime_priority(1, {}) == cores.CONTROL_REALTIME_PRIORITY
    assert cores.realtime_priority(1, {cores.REALTIME_ENV: "off"}) is None
    assert cores.realtime_priority(1, {cores.REALTIME_ENV: " OFF "}) is None


@needs_two
@pytest.mark.parametrize(("pin", "realtime"), [(True, ""), (True, "off"), (False, "")])
def test_the_control_thread_runs_real_time_on_its_own_cpu(
        pin: bool, realtime: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Pinned, the control thread and its bridge are SCHED_FIFO where permitted and the
    loop's statistics say so; unpinned or turned off, no thread is."""
    monkeypatch.setenv(cores.REALTIME_ENV, realtime)  # the control process inherits it
    permitted = _realtime_permitted()
    with running_app(pin_cpus=pin) as app:
        child = app.loop.pid  # type: ignore[union-attr]
        assert child is not None
        assert poll(lambda: app.loop.snapshot.stats.priority != "", 10.0)  # type: ignore[union-attr]
        priority = app.loop.snapshot.stats.priority  # type: ignore[union-attr]
        fifo = _fifo_threads(child)
        assert not _fifo_threads(os.getpid())
        if pin and not realtime and permitted:
            assert priority == f"SCHED_FIFO {cores.CONTROL_REALTIME_PRIORITY}"
            # The control thread, and the bridge below it (it shares the GIL).
            assert sorted(os.sched_getparam(t).sched_priority for t in fifo) == [
                cores.BRIDGE_REALTIME_PRIORITY, cores.CONTROL_REALTIME_PRIORITY]
            assert child in fifo  # the bridge is the process's main thread
        else:
            assert not fifo and priority.startswith("nice"), priority


@needs_two
def test_a_real_time_loop_whose_cycles_outlast_its_period_still_takes_the_inputs() -> None:
    """At the shortest accepted period (0.1 ms) every cycle overruns.  A real-time
    control thread that then ran its cycles back to back kept its bridge (a lower
    real-time priority on the same CPU) off the CPU: the control process never sent
    its first snapshot and the app did not start; in a soak, a dragged target reached
    the loop 10 s late.  After each overrun it rests (app.runtime.control_loop.
    OVERRUN_REST_FRACTION): the app starts and every drag reaches the loop."""
    from app.devtools.soak_users import server_client_id
    from tests.support import connect_client

    names = ("/left/target", "/right/target", "/left/tool_tip", "/right/tool_tip")
    with running_app(pin_cpus=True, overrides=("scenario.dt_s=0.0001",)) as app:
        loop = app.loop
        assert loop is not None
        assert poll(lambda: loop.snapshot.stats.cycles > 2000, 30.0)
        stats = loop.snapshot.stats
        assert stats.overruns > 0.9 * stats.cycles  # the loop is overloaded
        client = connect_client(app, names, 60.0,
                                ready=lambda c: server_client_id(c) is not None)
        try:
            name = "/right/target"
            wxyz = client.orientations[name]
            for k in range(5):
                p0 = client.world_pose(name).translation.copy()
                last = p0 + np.array([0.0, 0.004 if k % 2 == 0 else -0.004, 0.0])
                client.drag_start(name)
                for s in (0.25, 0.5, 0.75, 1.0):
                    client.drag_update(name, p0 + (last - p0) * s, wxyz)
                client.drag_end(name)
                assert poll(lambda last=last: float(np.linalg.norm(  # type: ignore[misc]
                    loop.snapshot.arms[1].T_world_target.translation - last)) < 1e-9, 10.0), k
        finally:
            client.close()
