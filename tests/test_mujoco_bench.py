"""`hiercon bench physics` runs (quick) and reports the agreed rows; numbers are not asserted here."""

from __future__ import annotations

import pytest

from hiercon_mj.bench import run_benchmark


@pytest.mark.slow
def test_physics_bench_quick() -> None:
    res = run_benchmark("physics", quick=True)
    assert [r["robots"] for r in res.rows] == [1, 3, 10]
    for r in res.rows:
        assert r["rtf"] > 0 and r["overhead"] > 0 and r["bare_rtf"] > 0
    js = res.to_json()
    assert js["name"] == "physics" and {"robots", "rtf", "overhead"} <= set(js["rows"][0])
