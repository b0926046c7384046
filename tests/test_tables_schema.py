"""Issue 29 items 2-3: explicit Arrow schemas (two sweeps share one whatever their values) and units on every
column of every table the project writes and on every numeric config field."""

from __future__ import annotations

import dataclasses
import importlib
import json
import typing
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from hiercon_mj.experiments.sweep import read_rows, run_sweep, sweep_from_mapping, sweep_results
from hiercon_mj.experiments.sweep.table import write_tables

EXPERIMENTS = Path(__file__).resolve().parents[1] / "experiments"

#: Every module that declares config dataclasses with :func:`hiercon_mj.config.field`.
CONFIG_MODULES = ("hiercon_mj.mpc.config", "hiercon_mj.planning.config", "hiercon_mj.sim.knobs",
                  "hiercon_mj.sim.config", "hiercon_mj.experiment", "hiercon_mj.drivers.lab_config",
                  "hiercon_mj.experiments.tune.settings", "hiercon_mj.experiments.wheels",
                  "hiercon_mj.experiments.sweep.spec", "hiercon_mj.tracking.config")


def _sweep(name: str, seeds: list[int], k_v: float) -> object:
    return sweep_from_mapping({
        "name": name, "base": "lab_case1.toml", "driver": "ideal", "mode": "grid", "seeds": seeds,
        "fixed": {"run.duration": 20.0}, "objective": "contracts.P1.margin", "maximize": True,
        "parameters": [{"key": "tracking.goto_k_v", "values": [k_v]}, {"key": "mpc.horizon", "values": [15]}],
    }, base_dir=EXPERIMENTS)


@pytest.fixture(scope="module")
def one_sweep(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sweep")
    run_sweep(_sweep("schema-a", [0], 2.9), out, workers=0, progress=False)
    return out


def _units(schema: pa.Schema) -> dict[str, str | None]:
    return {f.name: None if f.metadata is None or b"unit" not in f.metadata else f.metadata[b"unit"].decode()
            for f in schema}


def test_two_sweeps_share_one_schema_whatever_is_null(one_sweep: Path, tmp_path: Path) -> None:
    # issue 29 item 2: a float column that happens to be all-null was stored as string, so two sweeps'
    # tables did not share a schema. The real sweep's row has all-null float columns (P2 holds: no first
    # violation; the A2 verdicts have no margin). The second "sweep" is the same rows with those cells set, as
    # a sweep where P2 is violated would have them.
    rows = read_rows(one_sweep)
    nulls = sorted(c for c in rows[0] if rows[0][c] is None)
    assert "contracts.P2.first_violation_s" in nulls and "contracts.A2.start.margin" in nulls
    filled = [{**r, **{c: 1.25 for c in nulls if c.endswith(("_s", ".margin"))},
               **{c: "x" for c in nulls if c.startswith("blame.")}} for r in rows]
    other = tmp_path / "b"
    other.mkdir()
    defn = _sweep("schema-a", [0], 2.9)
    write_tables(filled, other, dataclasses.replace(defn, table="parquet"))
    a = pq.read_schema(one_sweep / "results.parquet")
    b = pq.read_schema(other / "results.parquet")
    assert a.remove_metadata() == b.remove_metadata()  # names, order, types
    assert _units(a) == _units(b)
    # the types the issue names, with their units (runtime/summary.py: first_violation_s in seconds)
    assert a.field("contracts.P2.first_violation_s").type == pa.float64()
    assert a.field("contracts.A2.start.margin").type == pa.float64()
    assert _units(a)["contracts.P2.first_violation_s"] == "s"
    # the swept parameters keep their own types: a float gain, an integer horizon
    assert a.field("param.tracking.goto_k_v").type == pa.float64() and _units(a)["param.tracking.goto_k_v"] == "1/s"
    assert a.field("param.mpc.horizon").type == pa.int64() and _units(a)["param.mpc.horizon"] == "steps"
    # ... and a sweep of other seeds and values has the same schema too
    second = tmp_path / "c"
    run_sweep(_sweep("schema-a", [1], 3.5), second, workers=0, progress=False)
    assert pq.read_schema(second / "results.parquet").remove_metadata() == a.remove_metadata()
    # the DataFrame from rows.jsonl (no Parquet yet) has the Parquet table's dtypes
    (one_sweep / "results.parquet").rename(one_sweep / "hidden.parquet")
    try:
        from_rows = sweep_results(one_sweep)
    finally:
        (one_sweep / "hidden.parquet").rename(one_sweep / "results.parquet")
    from_pq = sweep_results(one_sweep)
    assert dict(from_rows.dtypes) == dict(from_pq.dtypes)
    assert from_pq["contracts.P2.first_violation_s"].dtype == "float64"


def test_a_value_of_the_wrong_type_is_named() -> None:
    from hiercon_mj.experiments.sweep.table import rows_table

    with pytest.raises(ValueError, match=r"contracts\.P1\.margin.*float.*'oops'"):
        rows_table([{"point": "p", "seed": 0, "status": "ok", "contracts.P1.margin": "oops"}])


def _assert_every_column_declared(path: Path) -> dict[str, str]:
    schema = pq.read_schema(path)
    units = _units(schema)
    undeclared = [c for c, u in units.items() if u is None]
    assert not undeclared, f"{path.name}: columns without a unit (or '' for text): {undeclared}"
    table_units = json.loads(schema.metadata[b"hiercon.units"])
    assert table_units == units, path.name  # the table-wide map says the same
    for f in schema:  # text columns say "" (no unit); a number has one, except the A2 margins (always null)
        if units[f.name] == "" and f.type != pa.string():
            assert f.name.startswith("contracts.A2.") and f.name.endswith(".margin"), f.name
    return units


def test_every_column_of_every_table_has_a_unit(one_sweep: Path, tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    # sweep results, and the per-run samples and mid tables of its run
    units = _assert_every_column_declared(one_sweep / "results.parquet")
    assert units["metrics.mpc_solve_ms.failures"] == "count"  # a count, not ms (issue 29 item 3)
    assert units["metrics.mpc_solve_ms.median"] == "ms" and units["metrics.tracking_rms_m"] == "m"
    assert units["seed"] == "-" and units["error"] == "" and units["spec_satisfied"] == "1"
    run_dir = Path(read_rows(one_sweep)[0]["run_dir"])
    for name in ("samples.parquet", "mid.parquet"):
        u = _assert_every_column_declared(run_dir / name)
        assert u["t"] == "s"
    # a tuning study's trials.parquet and results.parquet (runs faked: the tables are under test)
    from test_tune import _fake_run_point, tiny

    from hiercon_mj.experiments.tune import study as study_mod

    monkeypatch.setattr(study_mod, "run_point", _fake_run_point([]))
    out = tmp_path / "tune"
    study_mod.run_tune(tiny(), out, workers=0, progress=False, rerun_best=False, figures=False)
    tu = _assert_every_column_declared(out / "trials.parquet")
    trials = pq.read_table(out / "trials.parquet")
    assert "seed" not in trials.column_names and "error" not in trials.column_names  # no empty columns
    assert all(trials.column(c).null_count == 0 for c in trials.column_names if c != "value_m")
    assert tu["value_m"] == "m" and tu["param.tracking.goto_k_v"] == "1/s" and tu["runs"] == "runs"
    _assert_every_column_declared(out / "results.parquet")
    # a contract study's contracts.parquet (one generated scenario on the ideal plant)
    from hiercon_mj.experiments.scenarios.generate import scenario
    from hiercon_mj.experiments.scenarios.study import run_contract_study

    folder = tmp_path / "scen"
    folder.mkdir()
    scenario(5, 0).write(folder)
    res = run_contract_study(folder, tmp_path / "study", driver="ideal", workers=0, figure=False)
    su = _assert_every_column_declared(res.table)
    assert su["scenario.robots"] == "count" and su["failure.t_s"] == "s"


def _numeric(hint: object) -> bool:
    if hint in (int, float):
        return True
    return any(_numeric(a) for a in typing.get_args(hint) if a is not bool)


def test_every_numeric_config_field_has_a_unit() -> None:
    from hiercon_mj.config import field_unit

    checked, missing = 0, []
    for name in CONFIG_MODULES:
        mod = importlib.import_module(name)
        for cls in vars(mod).values():
            if not (isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__module__ == name):
                continue
            hints = typing.get_type_hints(cls)
            for f in dataclasses.fields(cls):
                if "doc" not in f.metadata or not _numeric(hints[f.name]):
                    continue
                checked += 1
                if not field_unit(f):
                    missing.append(f"{cls.__name__}.{f.name}")
    assert checked >= 130 and not missing, missing  # 135 numeric fields when this was written


@pytest.mark.parametrize("key, unit", [
    # feedback linearization: ddot(e) + kd dot(e) + kp e = 0, so kd is [1/s] and kp [1/s^2] (the damping ratio
    # kd / (2 sqrt(kp)) of hiercon_mj/tracking/config.py's kd doc is dimensionless)
    ("tracking.kd", "1/s"), ("tracking.kp", "1/s^2"),
    ("mpc.period", "s"), ("mpc.horizon", "steps"), ("run.seed", "-"), ("knobs.command_latency", "s"),
    ("knobs.asymmetry", "-"), ("tracking.alpha", "1"), ("tracking.mode", None), ("nope.nothing", None),
])
def test_parameter_unit_reads_the_field_metadata(key: str, unit: str | None) -> None:
    from hiercon_mj.experiments.sweep.units import parameter_unit

    assert parameter_unit(key) == unit


def test_field_refuses_a_bad_unit() -> None:
    from hiercon_mj.config import field

    with pytest.raises(TypeError, match=r"`unit`.*''"):
        field(1.0, doc="x", unit="")
