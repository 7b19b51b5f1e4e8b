"""Deadline pacing and the rate meter, on a simulated clock (no wall-clock asserts)."""

from __future__ import annotations

import time

import pytest

from app.runtime.pacing import Pacer, RateMeter


class FakeClock:
    """A clock that moves only when told; ``sleep`` advances it (plus a lateness)."""

    def __init__(self, wake_late_s: float = 0.0) -> None:
        self.t = 100.0
        self.wake_late_s = wake_late_s
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        return self.t

    def sleep(self, s: float) -> None:
        self.sleeps.append(s)
        self.t += s + self.wake_late_s


def run(pacer: Pacer, clock: FakeClock, work_s: list[float]) -> None:
    for w in work_s:
        clock.t += w
        pacer.wait()


def test_sleeps_until_absolute_deadlines() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep)
    run(pacer, clock, [0.0004] * 10)
    assert pacer.overruns == 0 and pacer.dropped == 0
    assert clock.sleeps == pytest.approx([0.0006] * 10)
    assert clock.t == pytest.approx(100.010)


def test_wake_lateness_does_not_accumulate() -> None:
    clock = FakeClock(wake_late_s=0.0001)
    pacer = Pacer(0.001, clock, clock.sleep)
    run(pacer, clock, [0.0004] * 100)
    # Each cycle wakes 0.1 ms late but the next sleep is shorter: 100 cycles take 100 ms.
    assert clock.t == pytest.approx(100.1 + 0.0001, abs=1e-9)
    assert pacer.wake_late_max_s == pytest.approx(0.0001)
    assert pacer.overruns == 0


def test_small_overrun_keeps_schedule_without_bursts() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep)
    run(pacer, clock, [0.0015, 0.0004, 0.0004])
    # The 1.5 ms cycle overran by 0.5 ms; the next starts at once and the schedule
    # is kept: cycle 2 ends at 1.9 ms and sleeps to its 2 ms deadline.
    assert pacer.overruns == 1 and pacer.dropped == 0
    assert clock.sleeps[0] == pytest.approx(0.0001)
    assert clock.t == pytest.approx(100.003)


def test_large_overrun_resets_schedule_and_counts_dropped_slots() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep)
    run(pacer, clock, [0.0055])
    assert pacer.overruns == 1 and pacer.dropped == 4
    run(pacer, clock, [0.0004])
    # New schedule from the end of the long cycle: a full period for the next one.
    assert clock.sleeps[-1] == pytest.approx(0.0006)


def test_persistent_overrun_runs_back_to_back_never_faster() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep)
    run(pacer, clock, [0.0013] * 100)
    assert clock.sleeps == []
    assert clock.t == pytest.approx(100.0 + 0.13)
    assert pacer.overruns == 100


@pytest.mark.parametrize("fraction", [0.05, 0.1, 0.5])
def test_an_overrun_cycle_is_followed_by_a_rest_of_its_fraction(fraction: float) -> None:
    """With a rest fraction, a loop whose cycles outlast the period sleeps after each
    (a real-time thread would otherwise keep its CPU from every other thread): its
    share of the time is 1 / (1 + fraction), whatever the cycles cost."""
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep, max_lag_periods=5,
                  overrun_rest_fraction=fraction)
    work = [0.0013, 0.0021, 0.0035, 0.0013] * 25
    run(pacer, clock, work)
    assert pacer.overruns == pacer.rests == len(work)
    assert clock.sleeps == pytest.approx([fraction * w for w in work])
    assert sum(work) / (clock.t - 100.0) == pytest.approx(1.0 / (1.0 + fraction))


def test_a_rest_follows_only_an_overrun() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep, overrun_rest_fraction=0.1)
    run(pacer, clock, [0.0004, 0.0015, 0.0002, 0.0004])
    # Cycle 1 sleeps 0.6 ms to its deadline; cycle 2 (1.5 ms) ends at 2.5 ms, past
    # its 2 ms deadline: it rests 0.15 ms and keeps the schedule; cycle 3 ends at
    # 2.85 ms and sleeps to 3 ms, cycle 4 to 4 ms.
    assert pacer.overruns == pacer.rests == 1
    assert clock.sleeps == pytest.approx([0.0006, 0.00015, 0.00015, 0.0006])
    assert clock.t == pytest.approx(100.004)


def test_bounded_catch_up_keeps_every_slot_of_a_short_hiccup() -> None:
    """With max_lag_periods=5 a 3.5 ms cycle is made up by back-to-back cycles:
    no slot is dropped and the loop is back on its 1 ms schedule."""
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep, max_lag_periods=5)
    run(pacer, clock, [0.0035] + [0.0004] * 10)
    assert pacer.dropped == 0
    # 11 cycles take 11 ms: the hiccup's 2.5 ms of lag were absorbed by the short cycles.
    assert clock.t == pytest.approx(100.011)
    # Catching up never runs ahead of the schedule: 4 back-to-back cycles, then sleeps.
    assert pacer.overruns == 5
    assert clock.sleeps[-1] == pytest.approx(0.0006)


def test_bounded_catch_up_drops_slots_beyond_its_bound() -> None:
    clock = FakeClock()
    pacer = Pacer(0.001, clock, clock.sleep, max_lag_periods=5)
    run(pacer, clock, [0.0085])
    assert pacer.overruns == 1 and pacer.dropped == 7
    run(pacer, clock, [0.0004])
    assert clock.sleeps[-1] == pytest.approx(0.0006)


def test_rate_meter_over_window() -> None:
    clock = FakeClock()
    meter = RateMeter(10, clock)
    assert meter.rate_hz() == 0.0
    for _ in range(25):
        clock.t += 0.002
        meter.tick()
    assert meter.rate_hz() == pytest.approx(500.0)
    assert meter.window_s() == pytest.approx(0.018)
    meter.reset()
    assert meter.rate_hz() == 0.0


def test_invalid_arguments() -> None:
    with pytest.raises(ValueError):
        Pacer(0.0)
    with pytest.raises(ValueError):
        Pacer(0.001, max_lag_periods=0.5)
    with pytest.raises(ValueError):
        RateMeter(1)
    for fraction in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError):
            Pacer(0.001, overrun_rest_fraction=fraction)


def test_freeze_heap_freezes_what_lives_and_collects_a_replaced_scenes_garbage() -> None:
    """Objects alive at the freeze leave the collector's scans; a cycle that was frozen
    and has become garbage since (a replaced scene) is collected by the next freeze."""
    import gc
    import weakref

    from app.runtime.pacing import freeze_heap

    class Node:
        pass

    a, b = Node(), Node()
    a.other, b.other = b, a  # a reference cycle: only the collector frees it
    gone: list[bool] = []
    ref = weakref.ref(a, lambda _: gone.append(True))
    try:
        assert freeze_heap() > 0
        assert len(gc.get_objects()) < 100  # everything alive is in the permanent generation
        del a, b
        gc.collect()
        assert ref() is not None and not gone  # frozen: not collected
        freeze_heap()
        assert ref() is None and gone
    finally:
        gc.unfreeze()


def test_the_live_loop_freezes_the_heap_before_it_runs() -> None:
    import gc

    from app.resources import builtin_scenario
    from app.runtime.control_loop import ControlLoop, load_scene
    from app.runtime.inputs import InputSlot

    gc.unfreeze()
    loop = ControlLoop(load_scene(builtin_scenario("teleop"), ()), InputSlot())
    try:
        loop.start()
        deadline = time.monotonic() + 30.0
        while loop.cycles_run < 50 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert loop.cycles_run >= 50
        assert gc.get_freeze_count() > 10_000  # the models and the scene
    finally:
        loop.stop()
        gc.unfreeze()


@pytest.mark.parametrize("chunk_s", [0.0001, 0.00025, 0.0007])
def test_a_chunked_wait_sleeps_in_pieces_no_longer_than_its_chunk_and_keeps_the_deadlines(
        chunk_s: float) -> None:
    clock = FakeClock(wake_late_s=0.00001)
    pacer = Pacer(0.001, clock, clock.sleep, sleep_chunk_s=chunk_s)
    run(pacer, clock, [0.0003] * 50)
    assert max(clock.sleeps) <= chunk_s
    # 0.7 ms of wait a cycle, each piece woken 10 us late: the pieces end at the
    # deadline (the last one shorter), so 50 cycles take 50 ms plus one lateness.
    assert len(clock.sleeps) >= 50 * int(0.0007 / (chunk_s + 0.00001))
    assert clock.t == pytest.approx(100.05 + 0.00001, abs=1e-9)
    assert pacer.overruns == 0


def test_a_chunk_must_be_positive() -> None:
    for bad in (0.0, -1e-4, float("nan")):
        with pytest.raises(ValueError):
            Pacer(0.001, sleep_chunk_s=bad)
