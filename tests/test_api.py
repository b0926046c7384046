"""The notebook API (hiercon_mj.api, re-exported from hiercon_mj): each wrapper gives what the CLI gives,
and the example notebook script runs headless."""

from __future__ import annotations

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import hiercon_mj as hc
from hiercon_mj.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
CH7 = ROOT / "experiments" / "thesis_ch7.toml"


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> hc.Run:
    return hc.run(CH7, driver="ideal", duration=3.0, out=tmp_path_factory.mktemp("api") / "run", seed=2)


def test_load_experiment_with_overrides_and_errors() -> None:
    exp = hc.load_experiment(CH7, {"mpc.horizon": 12, "run.seed": 4})
    assert exp.mpc.horizon == 12 and exp.run.seed == 4
    with pytest.raises(ConfigError, match="nosuch"):
        hc.load_experiment(CH7, {"mpc.nosuch": 1})
    with pytest.raises(ConfigError, match="int 3"):
        hc.plan(3)  # type: ignore[arg-type]


def test_plan_equals_the_cli(capsys: pytest.CaptureFixture[str]) -> None:
    from hiercon_mj.cli import main

    assert main(["plan", str(CH7), "--json"]) == 0
    cli = json.loads(capsys.readouterr().out)
    p = hc.plan(CH7)
    mine = p.to_json()
    assert mine["robots"] == cli["robots"] and mine["cost"] == cli["cost"]
    assert p.robots["elisa1"].prefix == cli["robots"]["elisa1"]["prefix"]


def test_run_object(run: hc.Run) -> None:
    summary = json.loads((run.run_dir / "summary.json").read_text())
    assert run.summary == summary and run.verdict == "duration" and summary["seed"] == 2
    c = run.contracts.set_index("contract")
    assert list(c.index) == ["P1", "P2", "P3", *summary["contracts"]["assumptions"]]
    for k in ("P1", "P2", "P3"):
        assert bool(c.loc[k, "holds"]) == summary["contracts"][k]["holds"]
        assert c.loc[k, "margin"] == pytest.approx(summary["contracts"][k]["margin"])
    assert c.attrs["blame"] == summary["contracts"]["blame"]
    assert set(run.figures) == {p.stem for p in (run.run_dir / "figures").glob("*.png")} and run.figures
    dt = summary["rates"]["estimator"]
    assert len(run.samples) == round(3.0 / dt) + 1 and run.samples.attrs["units"]["x_true"] == "m"
    assert len(run.mid) >= 4 and run.log.robots == ["elisa1"]
    with pytest.raises(ConfigError, match="laps"):
        hc.run(CH7, laps=1, duration=2.0, out=run.run_dir.parent / "x")
    with pytest.raises(ConfigError, match="already holds a complete run"):
        hc.run(CH7, driver="ideal", duration=1.0, out=run.run_dir)


def test_compare_and_calibrate_wrappers(run: hc.Run, tmp_path: Path) -> None:
    comp = hc.compare(run.run_dir, out=tmp_path / "cmp", faces=("ideal",), closed_loop=False)
    assert set(comp.replay) == {"ideal"} and (tmp_path / "cmp" / "report.md").is_file()
    # the ideal driver replayed on the ideal model: the same trajectory
    assert comp.replay["ideal"]["elisa1"]["rms_m"] < 1e-9
    # an ideal-driver run has no physics to calibrate: the wrapper passes the calibrator's refusal on
    with pytest.raises(ConfigError, match="ideal"):
        hc.calibrate(run.run_dir, out=tmp_path / "cal", bootstrap=20)


def test_sweep_wrapper_runs_the_sweep_module(tmp_path: Path) -> None:
    from hiercon_mj.experiments.sweep import read_rows

    f = tmp_path / "s.toml"
    f.write_text(f'name = "tiny"\nbase = {json.dumps(str(CH7))}\nmode = "grid"\nseeds = [0]\ndriver = "ideal"\n'
                 'objective = "metrics.tracking_rms_m"\n[fixed]\n"run.duration" = 2.0\n'
                 '[[parameters]]\nkey = "mpc.horizon"\nvalues = [10, 12]\n', encoding="utf-8")
    with contextlib.redirect_stderr(io.StringIO()):
        sw = hc.sweep(f, out=tmp_path / "out", workers=0)
    rows = sw.rows
    assert len(rows) == 2 and len(read_rows(tmp_path / "out")) == 2
    assert sorted(rows["param.mpc.horizon"]) == [10, 12] and set(rows["status"]) == {"ok"}


def test_notebook_example_runs_headless(tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(ROOT / "experiments" / "notebook_example.py"), str(tmp_path)],
                          capture_output=True, text=True, env=env, timeout=300, stdin=subprocess.DEVNULL)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "worst P1 margin" in proc.stdout and "suffix ['c31', 'c21'" in proc.stdout
    assert (tmp_path / "margins.png").stat().st_size > 1000
    assert (tmp_path / "run" / "samples.parquet").is_file() and (tmp_path / "run" / "log.mcap").is_file()


def test_tune_wrapper_runs_a_tiny_study(tmp_path: Path) -> None:
    """hc.tune on a 2-trial, 1-seed study (ideal driver): the same trials the tuner's own result records,
    and the study file that lets it resume."""
    f = tmp_path / "t.toml"
    f.write_text(
        f'name = "tiny-api"\nbase = {json.dumps(str(ROOT / "experiments" / "lab_case1.toml"))}\n'
        'driver = "ideal"\nseeds = [0]\nobjective = "contracts.P1.margin"\nmaximize = true\n'
        '[fixed]\n"run.duration" = 10.0\n'
        '[[parameters]]\nkey = "tracking.goto_k_v"\nlow = 1.0\nhigh = 4.0\n'
        '[tune]\ntrials = 2\nstartup_trials = 2\nsampler_seed = 1\n', encoding="utf-8")
    with contextlib.redirect_stderr(io.StringIO()):
        res = hc.tune(f, out=tmp_path / "out", workers=0)
    assert len(res.trials) == 2 and (tmp_path / "out" / "study.db").is_file()
    assert all(1.0 <= t["params"]["tracking.goto_k_v"] <= 4.0 for t in res.result.trials)
    # the trials as a DataFrame: the tuner's own records, the dtypes and units of trials.parquet
    df = res.trials
    assert list(df["number"]) == [t["number"] for t in res.result.trials]
    assert list(df["param.tracking.goto_k_v"]) == [t["params"]["tracking.goto_k_v"] for t in res.result.trials]
    assert df["value_m"].dtype == "float64" and df.attrs["units"]["value_m"] == "m"
    assert df.attrs["units"]["param.tracking.goto_k_v"] == "1/s"
    import pyarrow.parquet as pq

    assert list(df.columns) == pq.read_schema(tmp_path / "out" / "trials.parquet").names


def _bad_inputs(run: hc.Run, tmp: Path) -> list[tuple[str, object, str]]:
    """(label, call, argument the message must name): every bad input to the API (issue 29 item 4)."""
    sweep_file = tmp / "s.toml"
    sweep_file.write_text(f'name = "bad"\nbase = {json.dumps(str(CH7))}\nmode = "grid"\nseeds = [0]\n'
                          'objective = "metrics.tracking_rms_m"\n[[parameters]]\nkey = "mpc.horizon"\n'
                          'values = [10]\n[tune]\ntrials = 1\n', encoding="utf-8")
    return [
        ("unknown driver", lambda: hc.run(CH7, driver="warp"), "driver"),
        ("zero duration", lambda: hc.run(CH7, duration=0), "duration"),
        ("negative duration", lambda: hc.run(CH7, duration=-2.0), "duration"),
        ("duration as text", lambda: hc.run(CH7, duration="10"), "duration"),
        ("infinite duration", lambda: hc.run(CH7, duration=float("inf")), "duration"),
        ("zero laps", lambda: hc.run(CH7, laps=0), "laps"),
        ("fractional laps", lambda: hc.run(CH7, laps=1.5), "laps"),
        ("laps and duration", lambda: hc.run(CH7, laps=1, duration=2.0), "laps"),
        ("bool seed", lambda: hc.run(CH7, seed=True), "seed"),
        ("negative seed", lambda: hc.run(CH7, seed=-1), "seed"),
        ("overrides not a mapping", lambda: hc.run(CH7, overrides=[("run.seed", 1)]), "overrides"),
        ("figures not a bool", lambda: hc.run(CH7, figures="yes"), "figures"),
        ("typo in a run keyword", lambda: hc.run(CH7, trails=3), "trails"),
        ("exp of a wrong type", lambda: hc.run(42), "exp"),
        ("missing experiment file", lambda: hc.run(tmp / "nope.toml"), "exp"),
        ("out holds a run, no force", lambda: hc.run(CH7, driver="ideal", duration=1.0, out=run.run_dir), "force"),
        ("out of a wrong type", lambda: hc.run(CH7, out=3), "out"),
        ("missing base_dir", lambda: hc.run(CH7, base_dir=tmp / "nowhere"), "base_dir"),
        ("typo in a tune setting", lambda: hc.tune(sweep_file, trails=3), "trails"),
        ("negative workers", lambda: hc.tune(sweep_file, workers=-1), "workers"),
        ("workers and scheduler", lambda: hc.sweep(sweep_file, workers=1, scheduler="tcp://h:8786"), "scheduler"),
        ("workers as text", lambda: hc.sweep(sweep_file, workers="2"), "workers"),
        ("missing sweep file", lambda: hc.sweep(tmp / "missing.toml"), "file"),
        ("load: overrides not a mapping", lambda: hc.load_experiment(CH7, 5), "overrides"),
        ("load: missing file", lambda: hc.load_experiment(tmp / "nope.toml"), "path"),
        ("plan: unknown keyword", lambda: hc.plan(CH7, base="x"), "base"),
        ("compare: unknown face", lambda: hc.compare(run.run_dir, faces=("warp",)), "faces"),
        ("compare: zero segment", lambda: hc.compare(run.run_dir, segment_s=0.0), "segment_s"),
        ("calibrate: missing run", lambda: hc.calibrate(tmp / "norun"), "run_dir"),
        ("calibrate: unknown robot", lambda: hc.calibrate(run.run_dir, robots=["elisa9"]), "robots"),
    ]


def test_every_bad_input_is_a_typed_error_naming_the_argument(run: hc.Run, tmp_path: Path) -> None:
    from hiercon_mj.errors import ArgumentError, HierconError

    cases = _bad_inputs(run, tmp_path)
    assert len(cases) >= 15
    for label, call, name in cases:
        with pytest.raises(HierconError) as info:
            call()
        assert isinstance(info.value, ArgumentError), (label, type(info.value), info.value)
        assert f"`{name}`" in str(info.value) or f"{name}=" in str(info.value), (label, str(info.value))
    typo = pytest.raises(TypeError)  # an unknown keyword is a TypeError too, as Python's own is
    with typo:
        hc.run(CH7, trails=3)
    with pytest.raises(ArgumentError, match="did you mean `trials`"):
        hc.tune(tmp_path / "s.toml", trails=3)
    assert not (tmp_path / "runs").exists()  # nothing ran


def test_force_replaces_a_run_and_types_and_paths(run: hc.Run, tmp_path: Path) -> None:
    out = tmp_path / "r"
    first = hc.run(CH7, driver="ideal", duration=1.0, out=out, figures=False)
    again = hc.run(CH7, driver="ideal", duration=1.0, out=out, figures=False, force=True, seed=5)
    assert first.summary["seed"] != again.summary["seed"] == json.loads((out / "summary.json").read_text())["seed"]
    c = run.contracts
    assert c["first_violation_s"].dtype == "float64" and c["margin"].dtype == "float64"
    assert c.attrs["units"]["first_violation_s"] == "s"
    exp = hc.load_experiment(CH7)
    assert hc.source_dir(exp) == CH7.parent  # relative paths of exp resolve against its file's folder
    assert hc.source_dir(exp.replace(name="x")) is None
