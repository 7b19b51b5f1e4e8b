"""The soak's memory verdict, read from a report's samples (no server is started):
the warm-up, the figure after it, the growth, the tolerance and the slope."""

from __future__ import annotations

import json
import math

import pytest

from app.devtools.soak_report import (
    MEMORY_TOLERANCE,
    MEMORY_TOLERANCE_MIN_KB,
    WARMUP_FRACTION,
    WARMUP_MAX_S,
    SoakConfig,
    SoakReport,
)


def report_with(server_kb: list[int], loaded_from_s: float = 10.0) -> SoakReport:
    """A report whose server memory was ``server_kb[k]`` at ``loaded_from_s + k`` s."""
    r = SoakReport(SoakConfig(60.0 + len(server_kb)))
    r.loaded_from_s = loaded_from_s
    r.loaded_until_s = loaded_from_s + len(server_kb) - 1
    r.memory_trace = [(loaded_from_s + k, kb, 200_000, 300_000) for k, kb in enumerate(server_kb)]
    r.rss_server_kb = (server_kb[0], server_kb[-1])
    return r


def test_flat_after_a_warm_up_that_grew() -> None:
    # 121 samples: 30 s of warm-up (a quarter), then a constant figure
    kb = [400_000 + 4_000 * min(k, 30) for k in range(121)]
    r = report_with(kb)
    assert r.warmup_s == pytest.approx(min(WARMUP_MAX_S, WARMUP_FRACTION * 120.0))
    assert r.rss_server_warm_kb == 520_000
    assert r.memory_growth_kb == 0 and r.memory_flat
    assert r.memory_slope_kb_min == pytest.approx(0.0, abs=1e-6)
    server = json.loads(json.dumps(r.to_dict()))["rss_kb"]["server"]
    assert server["after_warmup"] == 520_000 and server["flat"] is True
    assert any("flat (+0.0 MB after the warm-up" in line for line in r.lines())


def test_growth_beyond_the_tolerance_is_not_flat() -> None:
    kb = [500_000 + 1_000 * k for k in range(121)]  # 1 MB a second, all along
    r = report_with(kb)
    assert r.memory_growth_kb == kb[-1] - r.rss_server_warm_kb == 90_000
    assert r.memory_tolerance_kb == max(MEMORY_TOLERANCE_MIN_KB,
                                        MEMORY_TOLERANCE * r.rss_server_warm_kb)
    assert not r.memory_flat
    assert r.memory_slope_kb_min == pytest.approx(60_000.0)
    assert any("NOT flat" in line for line in r.lines())


def test_small_growth_is_within_the_tolerance() -> None:
    kb = [600_000] * 60 + [600_000 + MEMORY_TOLERANCE_MIN_KB // 2] * 61
    assert report_with(kb).memory_flat


def test_no_samples_no_verdict() -> None:
    r = SoakReport(SoakConfig(10.0))
    assert math.isnan(r.warmup_s) and r.rss_server_warm_kb == 0 and not r.memory_flat
    assert math.isnan(r.memory_slope_kb_min)
    assert json.loads(json.dumps(r.to_dict()))["rss_kb"]["server"]["flat"] is False


def test_the_verdict_states_slope_rate_and_drags() -> None:
    kb = [400_000 + 4_000 * min(k, 30) for k in range(121)]
    r = report_with(kb)
    r.target_hz = 1000.0
    rates = [1000.0] * 100 + [850.0] * 20
    steal = [0.0] * 100 + [0.0] * 15 + [0.3] * 5  # the host's: 5 slow windows apart
    r.window_trace = [(10.0 + k, hz, 0.5, st) for k, (hz, st) in enumerate(
        zip(rates, steal, strict=True))]
    r.rate_min_hz = min(rates)
    r.free_drags, r.free_drags_landed, r.free_drags_contested = 40, 39, 2
    r.land_latency_max_s = 0.25
    v = json.loads(json.dumps(r.to_dict()))["verdict"]
    assert v["memory"]["flat"] is True and v["memory"]["slope_mb_per_min"] == pytest.approx(0.0)
    assert v["rate"] == {"held": False, "windows": 120, "at_or_above": 100,
                         "low_steal_windows": 115, "low_steal_at_or_above": 100,
                         "min_low_steal_hz": 850.0, "floor_hz": 900.0,
                         "min_hz": 850.0, "p5_hz": pytest.approx(850.0),
                         "median_hz": pytest.approx(1000.0)}
    assert v["free_tool_drags"] == {"all_landed": False, "sent": 40, "landed": 39,
                                    "contested": 2, "latency_max_s": 0.25}
    line = r.verdict_line()
    assert line in r.lines()
    assert ("rate NOT held (100 of 115 low-steal 1 s windows at >= 900 Hz, slowest "
            "850.0; all 120 windows: 100 at >= 900 Hz, min 850.0") in line
    assert "memory flat after the warm-up (" in line and "0.00 MB/min, +0.0 MB)" in line
    assert "drags of a free tool: 39 of 40 landed (slowest 0.25 s after its end; " \
        "2 contested, taken first by another user)" in line


@pytest.mark.parametrize(("rates", "steal", "held"), [
    ([950.0] * 5, [0.0] * 5, True), ([950.0, 899.9], [0.0, 0.0], False), ([], [], False),
    ([950.0, 899.9], [0.0, 0.1], True), ([950.0, 899.9], [0.0, 0.0999], False),
    ([899.9, 899.9], [0.2, 0.5], False)])
def test_the_rate_holds_when_no_low_steal_window_is_slow(
        rates: list[float], steal: list[float], held: bool) -> None:
    """Slow windows in which the host took 10 % or more are reported apart; with no
    low-steal window at all there is nothing to hold."""
    r = report_with([500_000] * 121)
    r.target_hz = 1000.0
    r.window_trace = [(float(k), hz, 0.1, st) for k, (hz, st) in enumerate(
        zip(rates, steal, strict=True))]
    assert r.rate_held is held and r.verdict()["rate"]["held"] is held


def test_no_drag_of_a_free_tool_is_not_all_landed() -> None:
    r = report_with([500_000] * 121)
    assert not r.all_free_drags_landed
    r.free_drags = r.free_drags_landed = 3
    assert r.all_free_drags_landed


def test_server_peaks_after_the_warm_up() -> None:
    r = report_with([500_000] * 121)
    # (t, broadcast, pages, fullest page, arenas, free, mapped): a replay's peak during
    # the warm-up, steady figures after it
    r.server_trace = [(10.0 + k, 900 if k < 5 else 358, 40 if k < 5 else 3, 20 if k < 5 else 1,
                       90_000, 20_000, 60_000 + k) for k in range(121)]
    peaks = r.server_peaks()
    assert peaks == {"broadcast_messages": 358, "page_messages": 3,
                     "fullest_page_messages": 1, "heap_arenas_kb": 90_000,
                     "heap_free_kb": 20_000, "heap_mapped_kb": 60_120}
    assert json.loads(json.dumps(r.to_dict()))["server"]["after_warmup_max"] == peaks
    assert any("358 messages in viser's broadcast buffer" in line for line in r.lines())
