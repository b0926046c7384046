"""The contract envelope: bisection against a known edge, and a real MuJoCo envelope checked by direct runs."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.envelope import (
    CONTRACTS,
    Edge,
    Envelope,
    EnvelopeError,
    _bisect,
    _bisect_all,
    _Evaluator,
    contract_envelope,
    rounds,
)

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


@pytest.mark.parametrize("edge", [0.0, 0.0007, 0.0227, 0.08, 0.1311, 0.159])
def test_latency_is_bisected_on_the_physics_step(edge: float) -> None:
    """A latency must be a whole number of physics steps (the MuJoCo driver refuses 0.01875 s): every
    value tried lies on the grid, and the round count of the progress's total is exact."""
    calls: list[float] = []

    def holds(x: float) -> bool:
        calls.append(x)
        return x <= edge

    up, fail = _bisect(holds, 0.0, 0.16, 0.005, grid=0.001)
    assert all(abs(x * 1000 - round(x * 1000)) < 1e-9 for x in calls), calls
    assert up is not None and fail is not None and up <= edge < fail and fail - up <= 0.005 + 1e-12
    assert len(calls) == 2 + rounds(0.0, 0.16, 0.005, 0.001) == 7
    # a grid coarser than tol: the bracket ends one step wide
    up, fail = _bisect(lambda x: x <= 0.0227, 0.0, 0.16, 0.0001, grid=0.001)
    assert (up, fail) == (0.022, 0.023)


def test_contracts_are_bisected_together_and_share_their_midpoints() -> None:
    edges = {"P1": 0.1, "P2": 0.1, "P3": 0.2, "spec": 0.5}
    batches: list[list[float]] = []
    seen: dict[float, dict[str, bool]] = {}

    def prefetch(xs: list[float]) -> None:
        batches.append(sorted(set(xs)))
        for x in xs:
            seen[x] = {c: x <= e for c, e in edges.items()}

    out = _bisect_all(lambda x: seen[x], prefetch, CONTRACTS, 0.0, 0.3, 0.0125)
    assert out["spec"] == (0.3, None)
    for c in ("P1", "P2", "P3"):
        up, fail = out[c]
        assert up is not None and fail is not None and up <= edges[c] < fail
    assert len(batches) == 1 + rounds(0.0, 0.3, 0.0125) and batches[0] == [0.0, 0.3]
    assert all(len(b) <= 2 for b in batches[1:])  # P1 and P2 share every midpoint


def test_a_crashed_run_is_no_verdict(tmp_path: Path) -> None:
    ev = _Evaluator({}, None, "thesis", "knobs.command_latency", (0,), {}, "mujoco", tmp_path, executor=None)
    with pytest.raises(EnvelopeError, match=r"knobs.command_latency = 0.01875 \(seed 0\) failed: RateError: no"):
        ev._done({"status": "error", "seed": 0, "param.knobs.command_latency": 0.01875,
                  "error": "Traceback ...\nRateError: not a whole multiple"})


def test_the_result_says_what_fails_first() -> None:
    edges = {"P1": Edge("P1", 0.15, 0.1875, True), "P2": Edge("P2", 0.3, None, True),
             "P3": Edge("P3", 0.15, 0.1875, True), "spec": Edge("spec", 0.3, None, True)}
    env = Envelope("ch7", "thesis", "knobs.asymmetry", 0.0, 0.3, 0.0125, (0,), edges, {})
    j = env.to_json()
    assert j["first_to_fail"] == ["P1", "P3"] and j["first_failure_at"] == 0.1875
    none = Envelope("ch7", "thesis", "knobs.asymmetry", 0.0, 0.3, 0.0125, (0,),
                    {"P2": Edge("P2", 0.3, None, True)}, {})
    assert none.to_json()["first_to_fail"] == [] and none.first_failure_at is None
    from hiercon_mj.commands.envelope import format_envelope
    from hiercon_mj.experiments.envelope_table import markdown_table

    assert "  first to fail: P1, P3 at 0.1875" in format_envelope(j)
    hw = {**j, "mode": "hardware"}
    assert "  P1.hw  holds up to 0.15, fails at 0.1875" in format_envelope(hw)
    table = markdown_table([j, hw]).splitlines()
    assert table[2] == ("| ch7 | thesis | asymmetry | 15 % (fails 18.75 %) | ≥ 30 % | 15 % (fails 18.75 %) | ≥ 30 % "
                        "| P1, P3 at 18.75 % |")
    assert table[3].endswith("| P1.hw, P3 at 18.75 % |")


def test_envelope_command_draws_a_bar_only_on_a_terminal(monkeypatch: pytest.MonkeyPatch,
                                                          capsys: pytest.CaptureFixture[str]) -> None:
    import hiercon_mj.experiments.envelope as envelope
    from hiercon_mj.cli import main

    def fake(_file: str, *, mode: str, run_progress: object = None, **_k: object) -> Envelope:
        if run_progress is not None:
            run_progress(0, 14, "start")  # type: ignore[operator]
            run_progress(4, 10, "knobs.asymmetry = 0.15, seed 0")  # type: ignore[operator]
        return Envelope("ch7", mode, "knobs.asymmetry", 0.0, 0.3, 0.0125, (0,),
                        {"P2": Edge("P2", 0.3, None, True)}, {})

    monkeypatch.setattr(envelope, "contract_envelope", fake)
    argv = ["envelope", str(ROOT / "experiments" / "thesis_ch7.toml"), "--mode", "thesis"]
    monkeypatch.setenv("HIERCON_PROGRESS", "1")  # stands for a terminal
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "envelope thesis:" in err and "4/10" in err and "<" in err
    monkeypatch.delenv("HIERCON_PROGRESS")  # pytest's stderr is not a terminal
    assert main(argv) == 0
    out = capsys.readouterr()
    assert out.err == "" and "first to fail: none in the interval" in out.out


def test_a_contract_broken_at_low_has_no_lower_edge() -> None:
    assert _bisect(lambda x: False, 0.0, 0.3, 0.01) == (None, 0.0)


def test_bad_requests_are_named() -> None:
    with pytest.raises(ConfigError, match="mode"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="fast")
    with pytest.raises(ConfigError, match="key"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", key="tracking.kp")
    with pytest.raises(ConfigError, match="low"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", low=0.3, high=0.1)
    with pytest.raises(ConfigError, match="high < 1"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", high=1.0)
    with pytest.raises(ConfigError, match="workers"):
        contract_envelope(ROOT / "experiments" / "thesis_ch7.toml", mode="thesis", workers=0)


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


def test_envelope_table_writes_json_and_markdown_and_reuses_them(tmp_path: Path,
                                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    import json

    import hiercon_mj.experiments.envelope as envelope
    from hiercon_mj.experiments.envelope_table import INTERVALS, TABLE_NAME, run_table

    calls: list[tuple[str, str, str, float]] = []

    def fake(file: Path, *, mode: str, key: str, low: float, high: float, tol: float, seeds: tuple[int, ...],
             fixed: dict[str, object], workers: int) -> Envelope:
        calls.append((Path(file).stem, mode, key, high))
        edges = {c: Edge(c, high, None, True) for c in CONTRACTS}
        return Envelope(Path(file).stem, mode, key, low, high, tol, tuple(seeds), edges, {}, None, dict(fixed), 3)

    monkeypatch.setattr(envelope, "contract_envelope", fake)
    first = run_table(tmp_path, scenarios=("thesis_ch7",), seeds=(0, 1))
    assert len(first) == len(calls) == 4 and {c[3] for c in calls} == {INTERVALS[k][1] for k in INTERVALS}
    saved = json.loads((tmp_path / "thesis_ch7_hardware_command_latency.json").read_text())
    assert saved["mode"] == "hardware" and saved["commit"] and saved["seeds"] == [0, 1]
    table = (tmp_path / TABLE_NAME).read_text()
    assert "| thesis_ch7 | hardware | command_latency | ≥ 160 ms |" in table and "measured on commit" in table
    calls.clear()
    assert run_table(tmp_path, scenarios=("thesis_ch7",), seeds=(0, 1)) == first and calls == []  # reused
    run_table(tmp_path, scenarios=("thesis_ch7",), seeds=(0,))  # other seeds: measured again
    assert len(calls) == 4
