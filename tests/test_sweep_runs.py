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
    assert (tmp_path / "pool" / "results.csv").read_text().count("\n") == 5
    assert (tmp_path / "pool" / "figures" / "objective.png").stat().st_size > 1000
    assert pool.best[0]["objective"] == min(b["objective"] for b in pool.best)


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


def test_cli_sweep(tmp_path: Path) -> None:
    from hiercon_mj.cli import main

    f = tmp_path / "s.toml"
    f.write_text(
        f'name = "cli"\nbase = "{(EXPERIMENTS / "lab_case1.toml").as_posix()}"\ndriver = "ideal"\n'
        '[fixed]\n"run.duration" = 1.0\n"tracking.mode" = "hardware"\n'
        '[[parameters]]\nkey = "tracking.goto_k_v"\nvalues = [1.0, 2.0]\n', encoding="utf-8")
    assert main(["sweep", str(f), "--out", str(tmp_path / "o"), "--workers", "0", "--no-progress"]) == 0
    assert (tmp_path / "o" / "results.csv").read_text().count("\n") == 3
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 1
