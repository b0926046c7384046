"""``hiercon bench liveview`` runs (quick mode); its numbers are reported, never asserted."""

from __future__ import annotations

import math

import pytest

from hiercon_mj.bench import run_benchmark


@pytest.mark.slow
def test_liveview_bench_runs_quick():
    res = run_benchmark("liveview", quick=True)
    (row,) = res.rows
    assert row["experiment"] == "thesis_ch7.toml" and row["draws"] >= 1
    for key in ("ours_ms", "baseline_ms", "view_cost_pct", "view_ms", "cpu_overhead_pct"):
        assert math.isfinite(row[key]), key
    assert res.extra["server_start_ms"] > 0
