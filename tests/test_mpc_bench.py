"""``hiercon bench mpc`` runs (quick) and reports ours, the CVXPY baseline and the set timings."""

from __future__ import annotations

import numpy as np
import pytest

from hiercon_mj.bench import run_benchmark


@pytest.mark.slow
def test_bench_mpc_quick_runs_and_agrees_with_the_baseline():
    result = run_benchmark("mpc", quick=True)
    data = result.to_json()
    assert data["name"] == "mpc"
    assert result.median_ms > 0 and result.baseline_median_ms > 0
    assert data["calls"] >= 40  # one lap of the thesis run
    agreement = next(r for r in result.rows if r["what"].startswith("cost agreement"))
    assert np.isfinite(agreement["max"]) and agreement["max"] < 1e-3  # OSQP's default tolerances
    assert data["sets_precompute_s"] > 0 and data["sets_cache_load_s"] > 0
