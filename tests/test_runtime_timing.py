"""The loop timer (``hiercon bench fullstack``'s time breakdown): stages, shares, nothing wrapped when off."""

from __future__ import annotations

from pathlib import Path

import pytest

from hiercon_mj.experiments.config import load_experiment
from hiercon_mj.runtime.runner import run_experiment, with_run_options
from hiercon_mj.runtime.setup import build_components, make_driver
from hiercon_mj.runtime.timing import STAGES, LoopTimer

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_timed_logged_run_splits_its_loop_time_into_the_stages(tmp_path: Path) -> None:
    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="mujoco", duration=3.0)
    timer = LoopTimer()
    res = run_experiment(exp, out_dir=tmp_path / "run", figures=None, status=lambda line: None, timer=timer)
    frac = timer.fractions()
    assert list(frac) == list(STAGES)
    assert timer.wall == pytest.approx(res.outcome.wall_s)
    assert sum(frac.values()) == pytest.approx(1.0, abs=1e-6)
    for stage in ("physics", "driver", "sense", "middle", "bottom", "monitors", "log"):
        assert frac[stage] > 0, stage
    assert timer.calls["middle"] >= 2 * 3  # advance_model + solve every T = 1 s
    assert timer.calls["log"] > 0


@pytest.mark.slow
def test_an_untimed_run_wraps_nothing() -> None:
    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal", duration=1.0)
    comps = build_components(exp)
    driver = make_driver(exp, comps.workspace, "ideal")
    res = run_experiment(exp, out_dir=None, components=comps, driver=driver, status=lambda line: None)
    assert res.outcome.t_end == pytest.approx(1.0)
    assert not {"observe", "command", "wait_until"} & set(vars(driver))  # the class's methods, unwrapped


def test_the_fullstack_figure_draws_rtf_against_robots(tmp_path: Path) -> None:
    from hiercon_mj.bench.fullstack import figure

    rows = [{"scenario": s, "robots": n, "sim_s": 10.0, "rtf": 70.0 / n, "rtf_logged": 60.0 / n,
             "bare_rtf": 150.0 / n} for s, n in (("thesis_ch7", 1), ("team3", 3), ("team5", 5), ("team10", 10))]
    rows.append({**rows[0], "scenario": "thesis_ch7/est20Hz"})  # not a point of the curve
    out = figure({"rows": rows, "load_average": [[0.5, 0.4, 0.3], [0.6, 0.4, 0.3]]}, tmp_path / "f" / "rtf.png")
    assert out.is_file() and out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_fullstack_tick_budget_gives_the_floor_in_microseconds_per_tick() -> None:
    from hiercon_mj.bench.fullstack import LAYER_STAGES, tick_budget

    stages = dict.fromkeys(STAGES, 0.0)
    stages.update(physics=0.6, driver=0.2, sense=0.1, middle=0.05, bottom=0.05, monitors=0.1, log=0.3)
    out = tick_budget(period=0.01, bare=(0.5, 10.0), floor=(0.8, 0.6, 10.0), stack=(1.2, 10.0),
                      stack_logged=(1.5, 10.0), stages=(stages, 5.0))
    us = out["tick_us"]  # 1000 ticks over 10 s (500 over the timed run's 5 s)
    assert us["bare"] == pytest.approx(500.0) and us["floor"] == pytest.approx(800.0)
    assert us["floor_physics"] == pytest.approx(600.0) and us["floor_python"] == pytest.approx(200.0)
    assert us["stack"] == pytest.approx(1200.0) and us["stack_logged"] == pytest.approx(1500.0)
    assert list(out["stage_us"]) == list(STAGES) and out["stage_us"]["log"] == pytest.approx(600.0)
    assert out["floor_overhead"] == pytest.approx(1.6)
    assert out["floor_physics_overhead"] == pytest.approx(1.2)
    assert out["run_physics_overhead"] == pytest.approx(2.4)  # 0.6 s over the timed run's 500 ticks / 500 µs
    layers = sum(stages[k] for k in LAYER_STAGES) / 500 * 1e6  # monitors and log left out
    assert out["floor_layers_overhead"] == pytest.approx(layers / 500.0)
