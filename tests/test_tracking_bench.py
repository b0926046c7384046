"""``hiercon bench tracker`` runs (quick) and compares two implementations of the same law."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_tracker_bench_quick():
    pytest.importorskip("sympy")
    from hiercon_mj.bench import run_benchmark

    result = run_benchmark("tracker", quick=True)
    assert result.name == "tracker" and result.median_ms > 0 and result.baseline_median_ms > 0
    # ours and the SymPy baseline implement one law: commands agree to rounding over the whole replay
    assert result.extra["max_command_difference"] < 1e-9
    assert {row["what"] for row in result.rows} >= {"ours: evaluate + law + extension", "sympy lambdify: same step"}
