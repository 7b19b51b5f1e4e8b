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
