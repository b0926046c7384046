"""The thesis ch. 8 asymmetry study (experiments/ch8_asymmetry.toml), in a tiny version, and the rollout bench."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.sweep import Parameter, load_sweep, plot_series, run_sweep, sweep_from_mapping

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def test_ch8_study_file_is_valid_and_sized() -> None:
    d = load_sweep(EXPERIMENTS / "ch8_asymmetry.toml")
    pts = d.parameter_points()
    assert {p["tracking.mode"] for p in pts} == {"thesis", "hardware"}
    assert sorted({p["knobs.asymmetry"] for p in pts}) == [0.0, 0.025, 0.05, 0.075, 0.1, 0.125, 0.15, 0.175, 0.2]
    assert len(pts) * len(d.seeds) == 36


@pytest.mark.slow
def test_ch8_tiny(tmp_path: Path) -> None:
    d = load_sweep(EXPERIMENTS / "ch8_asymmetry.toml")
    d = dataclasses.replace(d, seeds=(0,), fixed={**d.fixed, "run.laps": None, "run.duration": 3.0},
                            parameters=(d.parameters[0], Parameter(key="knobs.asymmetry", values=(0.0, 0.2))))
    res = run_sweep(d, tmp_path, workers=0, progress=False)
    assert len(res.rows) == 4 and all(r["status"] == "ok" for r in res.rows), [r.get("error") for r in res.rows]
    series = plot_series(res.rows, d)
    assert set(series) == {"thesis", "hardware"}
    for s in series.values():
        assert s["x"] == [0.0, 0.2]
        _mean, _, count = s["contracts.P1.margin"]
        assert list(count) == [1, 1]
        # 20 % asymmetry makes both bottom layers track worse than the symmetric robot
        assert s["metrics.tracking_rms_m"][0][1] > s["metrics.tracking_rms_m"][0][0]
    report = (tmp_path / "report.md").read_text()
    assert "Results by knobs.asymmetry" in report and "figures/lines.png" in report
    assert (tmp_path / "figures" / "lines.png").stat().st_size > 1000


def test_plot_section_is_checked() -> None:
    base = {"name": "p", "base": "x.toml", "parameters": [{"key": "tracking.kp", "values": [1.0]}]}
    with pytest.raises(ConfigError, match=r"plot\.x"):
        sweep_from_mapping({**base, "plot": {"x": "tracking.kd", "y": ["spec_satisfied"]}})
    with pytest.raises(ConfigError, match=r"plot\.y"):
        sweep_from_mapping({**base, "plot": {"x": "tracking.kp", "y": []}})


def test_rollout_bench_runs_quick() -> None:
    from hiercon_mj.bench.rollout import run

    r = run(quick=True)
    assert r.name == "rollout" and [row["threads"] for row in r.rows] == [0, 1, 2]
    assert all(row["ms"] > 0 for row in r.rows)


@pytest.mark.slow
def test_figures_for_one_two_and_many_parameters(tmp_path: Path) -> None:
    from hiercon_mj.experiments.sweep import best_configurations
    from hiercon_mj.experiments.sweep.figures import aggregate, sweep_figures

    params = [{"key": "a", "values": [1.0, 2.0]}, {"key": "b", "values": ["x", "y"]},
              {"key": "c", "values": [[1, 2], [3, 4]]}]
    rows = []
    for i, (a, b, c) in enumerate([(1.0, "x", "[1, 2]"), (2.0, "y", "[3, 4]"), (2.0, "x", "[1, 2]")]):
        for seed in (0, 1):
            rows.append({"point": f"{i}{seed}", "seed": seed, "status": "ok", "param.a": a, "param.b": b,
                         "param.c": c, "obj": a + seed, "spec_satisfied": seed == 0})
    rows.append({"point": "bad", "seed": 0, "status": "error", "param.a": 1.0, "param.b": "y", "param.c": "[3, 4]"})
    for n in (1, 2, 3):
        d = sweep_from_mapping({"name": "f", "base": "x.toml", "parameters": params[:n], "objective": "obj"})
        figs = sweep_figures(rows, d, tmp_path / str(n))
        assert figs["objective"].stat().st_size > 1000 and figs["spec"].stat().st_size > 1000
    d = sweep_from_mapping({"name": "f", "base": "x.toml", "parameters": params, "objective": "obj"})
    points, means = aggregate(rows, d.keys, "obj")
    assert len(points) == 4 and list(means[:3]) == [1.5, 2.5, 2.5] and np.isnan(means[3])
    best = best_configurations(rows, d)
    assert best[0]["params"]["a"] == 1.0 and best[0]["objective"] == 1.5 and best[-1]["objective"] is None
    assert best[0]["spec_satisfied"] == 0.5
