"""The contract envelope: bisection against a known edge, and a real MuJoCo envelope checked by direct runs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.envelope import _bisect, contract_envelope

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("edge", [0.0, 0.013, 0.1, 0.2999, 0.31])
def test_bisection_brackets_a_known_edge(edge: float) -> None:
    calls: list[float] = []

    def holds(x: float) -> bool:
        calls.append(x)
        return x <= edge

    up, fail = _bisect(holds, 0.0, 0.3, 0.01)
    if edge >= 0.3:
        assert (up, fail) == (0.3, None)
        return
    assert up is not None and fail is not None
    assert up <= edge < fail and fail - up <= 0.01
    assert len(calls) <= 2 + math.ceil(math.log2(0.3 / 0.01))


def test_a_contract_broken_at_low_has_no_lower_edge() -> None:
    assert _bisect(lambda x: False, 0.0, 0.3, 0.01) == (None, 0.0)


def test_bad_requests_are_named() -> None:
    with pytest.raises(ConfigError, match="mode"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="fast")
    with pytest.raises(ConfigError, match="key"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", key="tracking.kp")
    with pytest.raises(ConfigError, match="low"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", low=0.3, high=0.1)


@pytest.mark.slow
def test_thesis_ch7_p1_envelope_on_mujoco_agrees_with_direct_runs(tmp_path: Path) -> None:
    from hiercon_mj.experiments.config import load_experiment
    from hiercon_mj.experiments.points import run_point

    env = contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", high=0.3, tol=0.1,
                            seeds=(0,))
    e = env.edges["P1"]
    assert e.monotone and e.holds_up_to is not None and e.fails_at is not None, e
    assert 0.0 <= e.holds_up_to < e.fails_at <= 0.3 and e.fails_at - e.holds_up_to <= 0.1
    base = load_experiment(ROOT / "experiments" / "thesis_ch7.toml").to_dict()
    for x, expect in ((e.holds_up_to, True), (e.fails_at, False)):
        row = run_point({"key": f"check-{x}", "params": {"knobs.asymmetry": x}, "seed": 0, "base": base,
                         "fixed": {"run.laps": 1}, "driver": "mujoco", "run_dir": str(tmp_path / f"p{x}"),
                         "base_dir": str(ROOT / "experiments")})
        assert row["status"] == "ok" and bool(row["contracts.P1.holds"]) is expect, (x, row["contracts.P1.margin"])
