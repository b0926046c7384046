"""Sweeps: definitions, the same results on a process pool and on a Dask LocalCluster, resuming."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.points import apply_knob_overrides, point_key
from hiercon_mj.experiments.sweep import (
    ROWS_NAME,
    comparable_columns,
    read_rows,
    run_sweep,
    sweep_from_mapping,
    sweep_results,
)
from hiercon_mj.sim import RobotKnobs

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"


def small_sweep(**extra) -> object:
    data = {
        "name": "tiny",
        "base": "lab_case1.toml",
        "driver": "mujoco",
        "seeds": [0],
        "fixed": {"run.duration": 1.5, "tracking.mode": "hardware"},
        "parameters": [
            {"key": "tracking.goto_k_v", "values": [1.0, 3.0]},
            {"key": "knobs.asymmetry", "values": [0.0, 0.2]},
        ],
        "objective": "metrics.reference_rms_m",
    }
    data.update(extra)
    return sweep_from_mapping(data, base_dir=EXPERIMENTS)


def test_grid_random_and_log_ranges() -> None:
    d = sweep_from_mapping({"name": "g", "base": "x.toml", "parameters": [
        {"key": "tracking.kp", "low": 1.0, "high": 100.0, "num": 3, "scale": "log"},
        {"key": "mpc.horizon", "values": [10, 15]}]})
    pts = d.parameter_points()
    assert len(pts) == 6
    np.testing.assert_allclose(sorted({p["tracking.kp"] for p in pts}), [1.0, 10.0, 100.0], rtol=1e-12)
    r = sweep_from_mapping({"name": "r", "base": "x.toml", "mode": "random", "samples": 50, "random_seed": 3,
                            "parameters": [{"key": "tracking.kp", "low": 2.0, "high": 5.0},
                                           {"key": "tracking.sigma", "low": 1.0, "high": 4.0, "integer": True}]})
    a, b = r.parameter_points(), r.parameter_points()
    assert a == b and len(a) == 50
    kps = np.array([p["tracking.kp"] for p in a])
    assert kps.min() >= 2.0 and kps.max() <= 5.0 and kps.std() > 0.5
    assert {p["tracking.sigma"] for p in a} <= {1, 2, 3, 4}


@pytest.mark.parametrize("bad, match", [
    ({"parameters": [{"key": "tracking.kp"}]}, "either `values` or `low` and `high`"),
    ({"parameters": [{"key": "tracking.kp", "values": [1], "low": 0.0, "high": 1.0}]}, "either"),
    ({"parameters": [{"key": "tracking.kp", "low": 2.0, "high": 1.0}]}, "low <= high"),
    ({"parameters": [{"key": "tracking.kp", "values": [1]}], "colour": 1}, "unknown key 'colour'"),
    ({"parameters": [{"key": "tracking.kp", "values": [1]}], "mode": "bayes"}, "mode"),
    ({"parameters": [{"key": "tracking.kp", "values": [1]}], "fixed": {"tracking.kp": 3}}, "both swept and fixed"),
])
def test_bad_definitions_name_the_problem(bad: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        sweep_from_mapping({"name": "b", "base": "x.toml", **bad})


@pytest.mark.slow
def test_bad_point_fails_before_running(tmp_path: Path) -> None:
    d = small_sweep(parameters=[{"key": "tracking.no_such_gain", "values": [1.0]}])
    with pytest.raises(ConfigError, match="no_such_gain"):
        run_sweep(d, tmp_path, workers=0, progress=False)
    assert not (tmp_path / ROWS_NAME).exists()


def test_knob_overrides() -> None:
    base = RobotKnobs(wheel_gain=(0.9, 1.1))
    k = apply_knob_overrides(base, {"asymmetry": 0.2, "motor_noise": 0.01})
    assert k.wheel_gain == pytest.approx((0.72, 1.1)) and k.motor_noise == 0.01
    with pytest.raises(ConfigError, match=r"knobs\.wheel_radius"):
        apply_knob_overrides(base, {"wheel_radius": 1.0})
    with pytest.raises(ConfigError, match="asymmetry"):
        apply_knob_overrides(base, {"asymmetry": 1.5})


def test_point_key_is_stable_and_sensitive() -> None:
    k = point_key({"a": 1.0, "b": [1, 2]}, 0, context={"x": 1})
    assert k == point_key({"b": (1, 2), "a": 1.0}, 0, context={"x": 1})
    assert k != point_key({"a": 1.0, "b": [1, 2]}, 1, context={"x": 1})
    assert k != point_key({"a": 1.0, "b": [1, 2]}, 0, context={"x": 2})


def _same(rows_a: list[dict], rows_b: list[dict]) -> None:
    assert [r["point"] for r in rows_a] == [r["point"] for r in rows_b]
    cols = comparable_columns(rows_a)
    assert "contracts.P1.margin" in cols and "metrics.tracking_rms_m" in cols
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for c in cols:
            va, vb = ra.get(c), rb.get(c)
            if isinstance(va, float) and isinstance(vb, float) and math.isnan(va):
                assert math.isnan(vb), c
            else:
                assert va == vb, (c, va, vb)


@pytest.mark.slow
def test_process_pool_and_dask_give_the_same_table(tmp_path: Path) -> None:
    distributed = pytest.importorskip("distributed")
    d = small_sweep()
    pool = run_sweep(d, tmp_path / "pool", workers=2, progress=False)
    assert len(pool.rows) == 4 and all(r["status"] == "ok" for r in pool.rows), [r.get("error") for r in pool.rows]
    # the knob is really applied: asymmetry changes the run
    by = {(r["param.tracking.goto_k_v"], r["param.knobs.asymmetry"]): r for r in pool.rows}
    assert by[(1.0, 0.0)]["metrics.reference_rms_m"] != by[(1.0, 0.2)]["metrics.reference_rms_m"]
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                                  dashboard_address=None) as cluster:
        dask = run_sweep(d, tmp_path / "dask", scheduler=cluster.scheduler_address, progress=False)
    _same(pool.rows, dask.rows)
    assert not (tmp_path / "pool" / "results.csv").exists()  # Parquet is the default table
    df = sweep_results(tmp_path / "pool")
    assert len(df) == 4 and sorted(df["point"]) == sorted(r["point"] for r in pool.rows)
    assert (tmp_path / "pool" / "figures" / "objective.png").stat().st_size > 1000
    assert pool.best[0]["objective"] == min(b["objective"] for b in pool.best)


@pytest.mark.slow
def test_interrupted_sweep_resumes_without_redoing_points(tmp_path: Path) -> None:
    d = small_sweep(parameters=[{"key": "tracking.goto_k_v", "values": [1.0, 2.0, 3.0]}])
    seen: list[str] = []

    def stop_after_two(row: dict) -> None:
        seen.append(row["point"])
        if len(seen) == 2:
            raise KeyboardInterrupt

    first = run_sweep(d, tmp_path, workers=0, progress=False, on_row=stop_after_two)
    assert first.interrupted and len(first.rows) == 2
    done = {r["point"]: Path(r["run_dir"]) / "log.mcap" for r in first.rows}
    stamps = {k: p.stat().st_mtime_ns for k, p in done.items()}
    # the third point was interrupted mid-run: a run directory without a row
    third = [t for t in (Path(tmp_path) / "runs").iterdir()]
    assert len(third) == 2
    second = run_sweep(d, tmp_path, workers=0, progress=False)
    assert not second.interrupted
    assert sorted(second.skipped) == sorted(done) and len(second.ran) == 1
    assert second.ran[0] not in done
    assert {k: p.stat().st_mtime_ns for k, p in done.items()} == stamps
    assert len(read_rows(tmp_path)) == 3
    third = run_sweep(d, tmp_path, workers=0, progress=False)
    assert third.ran == [] and len(third.skipped) == 3


@pytest.mark.parametrize("path", [*sorted(EXPERIMENTS.glob("sweep_*.toml")), *sorted(EXPERIMENTS.glob("ch8_*.toml"))],
                         ids=lambda p: p.name)
def test_shipped_sweep_files_validate_every_point(path: Path, tmp_path: Path) -> None:
    from hiercon_mj.experiments.sweep import load_sweep, plan_tasks

    d = load_sweep(path)
    tasks = plan_tasks(d, tmp_path)
    assert len(tasks) == len(d.parameter_points()) * len(d.seeds)
    assert not list(tmp_path.iterdir())  # planning writes nothing


@pytest.mark.slow
def test_a_failing_run_is_a_row_and_can_be_retried(tmp_path: Path) -> None:
    # 0.5 ms latency is a valid knob but not a whole number of 1 ms physics steps: the driver refuses it
    d = small_sweep(parameters=[{"key": "knobs.command_latency", "values": [0.0005, 0.01]}])
    res = run_sweep(d, tmp_path, workers=0, progress=False)
    bad, good = res.rows
    assert bad["status"] == "error" and "command_latency" in bad["error"], bad["error"]
    assert good["status"] == "ok"
    again = run_sweep(d, tmp_path, workers=0, progress=False)
    assert again.ran == []
    retried = run_sweep(d, tmp_path, workers=0, progress=False, retry_failed=True)
    assert retried.ran == [bad["point"]]


@pytest.mark.slow
def test_cli_sweep(tmp_path: Path) -> None:
    from hiercon_mj.cli import main

    f = tmp_path / "s.toml"
    f.write_text(
        f'name = "cli"\nbase = "{(EXPERIMENTS / "lab_case1.toml").as_posix()}"\ndriver = "ideal"\n'
        '[fixed]\n"run.duration" = 1.0\n"tracking.mode" = "hardware"\n'
        '[[parameters]]\nkey = "tracking.goto_k_v"\nvalues = [1.0, 2.0]\n', encoding="utf-8")
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "0", "--no-progress",
                 "--table", "both"]) == 0
    assert (tmp_path / "o" / "results.csv").read_text().count("\n") == 3
    assert len(sweep_results(tmp_path / "o")) == 2
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2


@pytest.mark.parametrize("where", ["pool", "dask"])
@pytest.mark.slow
def test_ctrl_c_starts_nothing_more_and_keeps_the_running_points(where: str, tmp_path: Path) -> None:
    d = small_sweep(parameters=[{"key": "tracking.goto_k_v", "values": [1.0, 1.5, 2.0, 2.5, 3.0, 3.5]}])

    def ctrl_c_at_first_row(row: dict) -> None:
        raise KeyboardInterrupt  # as if Ctrl-C landed in the parent while it stored the first row

    if where == "pool":
        res = run_sweep(d, tmp_path, workers=2, progress=False, on_row=ctrl_c_at_first_row)
    else:
        distributed = pytest.importorskip("distributed")
        with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                      dashboard_address=None) as cluster:
            res = run_sweep(d, tmp_path, scheduler=cluster.scheduler_address, progress=False,
                            on_row=ctrl_c_at_first_row)
    assert res.interrupted
    # two points were running (capacity 2): both finished and were kept, none other started
    assert len(res.rows) == 2 and all(r["status"] == "ok" for r in res.rows)
    assert {p.name for p in (tmp_path / "runs").iterdir()} == {r["point"] for r in res.rows}
    again = run_sweep(d, tmp_path, workers=0, progress=False)
    assert sorted(again.skipped) == sorted(r["point"] for r in res.rows) and len(again.ran) == 4


def test_parquet_table_has_units_and_matches_the_rows(tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    from hiercon_mj.experiments.sweep import write_parquet

    rows = [{"point": "a", "seed": 0, "status": "ok", "param.tracking.kp": 12.0, "param.mpc.q": "[1, 2]",
             "contracts.P1.margin": 0.002, "spec_satisfied": True, "metrics.wall_s": 1.5, "laps_completed": 1},
            {"point": "b", "seed": 1, "status": "error", "param.tracking.kp": 3.0, "param.mpc.q": "[3, 4]",
             "contracts.P1.margin": float("nan"), "spec_satisfied": None, "metrics.wall_s": 0.1}]
    path = tmp_path / "t.parquet"
    write_parquet(rows, path, units={"tracking.kp": "1/s^2"})
    table = pq.read_table(path)
    unit = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in table.schema}
    # units from the tracking config's field docs and the summary's naming, written by hand here
    assert unit["param.tracking.kp"] == "1/s^2" and unit["contracts.P1.margin"] == "m"
    assert unit["metrics.wall_s"] == "s" and unit["spec_satisfied"] == "1" and unit["point"] == ""
    df = table.to_pandas()
    assert list(df["point"]) == ["a", "b"] and df["contracts.P1.margin"].iloc[0] == 0.002
    assert df["contracts.P1.margin"].isna().iloc[1] and df["spec_satisfied"].iloc[0] == True  # noqa: E712
    assert str(df["laps_completed"].dtype) in ("Int64", "float64", "int64") and df["param.mpc.q"].iloc[1] == "[3, 4]"


@pytest.mark.slow
def test_sweep_json_base_is_null_for_wheel_steps_and_numbers_are_rounded(tmp_path: Path) -> None:
    import json

    from hiercon_mj.experiments.sweep.report import best_line
    from hiercon_mj.experiments.sweep.units import fmt

    d = sweep_from_mapping({"name": "w", "kind": "wheel_step", "objective": "step.left_ratio",
                            "parameters": [{"key": "knobs.asymmetry", "values": [0.0, 0.1]}]})
    run_sweep(d, tmp_path, workers=0, progress=False, figures=False)
    assert json.loads((tmp_path / "sweep.json").read_text())["base"] is None
    assert fmt(0.028000000000000004, "m") == "28 mm" and fmt(4.6000000000000005, "s") == "4.6 s"
    line = best_line(d, {"params": {"knobs.asymmetry": 0.30000000000000004}, "objective": 0.028000000000000004,
                         "objective_std": 0.0, "runs": 1})
    assert "0.3," not in line and "knobs.asymmetry = 0.3 " in line + " " and "0.028" in line
    assert "000000" not in line


def test_an_experiment_file_is_named_as_such() -> None:
    from hiercon_mj.experiments.sweep import load_sweep

    with pytest.raises(ConfigError, match=r"is an experiment file .*it is not a sweep file"):
        load_sweep(EXPERIMENTS / "thesis_ch7.toml")


@pytest.mark.slow
def test_sweep_bench_runs_quick() -> None:
    from hiercon_mj.bench.sweep import run

    r = run(quick=True)
    assert [row["executor"] for row in r.rows][:4] == ["python loop", "run_sweep in-process", "process pool",
                                                       "process pool"]
    assert all(row["runs_per_min"] > 0 for row in r.rows)


def test_sweep_and_tune_packages_have_no_import_cycle() -> None:
    import ast

    import networkx as nx

    pkg_root = Path(__file__).resolve().parents[1] / "hiercon_mj" / "experiments"
    graph = nx.DiGraph()
    for pkg in ("sweep", "tune"):
        for f in (pkg_root / pkg).glob("*.py"):
            mod = f"hiercon_mj.experiments.{pkg}.{f.stem}".removesuffix(".__init__")
            graph.add_node(mod)
            for node in ast.walk(ast.parse(f.read_text(encoding="utf-8"))):  # function-level imports too
                if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith(
                        ("hiercon_mj.experiments.sweep", "hiercon_mj.experiments.tune")):
                    graph.add_edge(mod, node.module)
    cycles = list(nx.simple_cycles(graph))  # an edge into a package is one into its __init__, which imports all
    assert not cycles, cycles
    assert not any(graph.has_edge(f"hiercon_mj.experiments.sweep.{m}", "hiercon_mj.experiments.sweep.run")
                   for m in ("spec", "units", "table", "figures", "report", "tasks", "executors"))
    assert not any(n.startswith("hiercon_mj.experiments.tune") for n in graph.successors(
        "hiercon_mj.experiments.sweep.run"))
