"""Per-run sample tables: units in the Parquet metadata, and every value equal to a recomputation from the
run's MCAP log (the project's own topics, read with the mcap library's reader: poses, references, the MPC's
start states, the plan's commands and the cells' vertices)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader

from hiercon_mj.experiments.config import load_experiment

ROOT = Path(__file__).resolve().parents[1]
DELTA = 0.01  # thesis_ch7: mpc.delta = 10 mm

#: The units a reader expects, written down here from the quantities' meaning (not from the code).
EXPECTED_UNITS = {
    "samples": {"t": "s", "robot": "", "x_true": "m", "y_true": "m", "theta_true": "rad", "x_est": "m",
                "y_est": "m", "theta_est": "rad", "ref_px": "m", "ref_py": "m", "ref_vx": "m/s", "ref_vy": "m/s",
                "xm_px": "m", "xm_py": "m", "xm_vx": "m/s", "xm_vy": "m/s", "p1_deviation": "m",
                "p1_margin": "m", "p3_margin": "m", "command_source": "", "command_target": ""},
    "mid": {"t": "s", "robot": "", "px": "m", "py": "m", "vx": "m/s", "vy": "m/s", "piece": "-",
            "command_source": "", "command_target": "", "p2_margin": "m"},
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal", duration=9.0)
    assert exp.mpc.delta == DELTA
    out = tmp_path_factory.mktemp("tables") / "run"
    run_experiment(exp, out_dir=out, figures=False, status=lambda line: None)
    return out


@pytest.fixture(scope="module")
def log(run_dir: Path) -> dict[str, list[dict[str, Any]]]:
    out: dict[str, list[dict[str, Any]]] = defaultdict(list)
    with open(run_dir / "log.mcap", "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages():
            out[channel.topic].append(json.loads(msg.data))
    return dict(out)


def test_units_in_the_parquet_metadata(run_dir: Path) -> None:
    import pyarrow.parquet as pq

    from hiercon_mj.runtime.tables import mid_states, samples

    for name, expected in EXPECTED_UNITS.items():
        schema = pq.read_schema(run_dir / f"{name}.parquet")
        assert schema.names == list(expected)
        assert {f.name: f.metadata[b"unit"].decode() for f in schema} == expected
        assert json.loads(schema.metadata[b"hiercon.units"]) == expected
        assert all(f.metadata[b"description"] for f in schema)
    assert samples(run_dir).attrs["units"] == EXPECTED_UNITS["samples"]
    assert mid_states(run_dir).attrs["units"] == EXPECTED_UNITS["mid"]
    index = json.loads((run_dir / "tables.json").read_text())
    assert {c: v["unit"] for c, v in index["samples"]["columns"].items()} == EXPECTED_UNITS["samples"]


def _at(df: Any, t: np.ndarray) -> Any:
    """Rows of ``df`` at the times ``t`` (each must be there exactly once, to 1e-9 s)."""
    tt = df["t"].to_numpy()
    k = np.searchsorted(tt, t - 1e-9)
    assert np.all(np.abs(tt[k] - t) < 1e-9)
    return df.iloc[k]


def test_sample_values_equal_a_recomputation_from_the_log(run_dir: Path, log: dict[str, Any]) -> None:
    from hiercon_mj.runtime.tables import samples

    df = samples(run_dir)
    assert set(df["robot"]) == {"elisa1"}
    info = log["/run/info"][0]
    dt = info["periods"]["estimator"]
    assert np.allclose(np.diff(df["t"]), dt)  # the monitors' rate: every estimator tick
    # poses: the table at every logged pose time equals the logged pose
    for topic, cols in (("pose_true", ("x_true", "y_true", "theta_true")), ("estimate", ("x_est", "y_est",
                                                                                         "theta_est"))):
        msgs = log[f"/robot/elisa1/{topic}"]
        t = np.array([m["t"] for m in msgs])
        rows = _at(df, t)
        for col, key in zip(cols, ("x", "y", "theta"), strict=True):
            np.testing.assert_allclose(rows[col].to_numpy(), [m[key] for m in msgs], atol=1e-12)
    # reference: logged every tracker tick; the table holds it until the next one
    refs = log["/robot/elisa1/reference"]
    t_ref = np.array([m["t"] for m in refs])
    rows = _at(df, t_ref)
    for col, key in (("ref_px", "px"), ("ref_py", "py"), ("ref_vx", "vx"), ("ref_vy", "vy")):
        np.testing.assert_allclose(rows[col].to_numpy(), [m[key] for m in refs], atol=1e-12)
    between = df[(df["t"] > t_ref[3]) & (df["t"] < t_ref[4])]
    assert len(between) and np.all(between["ref_px"].to_numpy() == refs[3]["px"])
    # T_T(x_m) and P1: linear interpolation of the MPC's start states (one piece: no replan in this run)
    mpc = log["/robot/elisa1/mpc"]
    assert not log.get("/plan", [{}])[1:]  # only the initial plan
    tm = np.array([m["t"] for m in mpc])
    xm = np.array([m["state"] for m in mpc])
    inside = df[(df["t"] >= tm[0]) & (df["t"] <= tm[-1])]
    t = inside["t"].to_numpy()
    interp = np.column_stack([np.interp(t, tm, xm[:, j]) for j in range(4)])
    np.testing.assert_allclose(inside[["xm_px", "xm_py", "xm_vx", "xm_vy"]].to_numpy(), interp, atol=1e-12)
    truth = log["/robot/elisa1/pose_true"]
    tt = np.array([m["t"] for m in truth])
    tt = tt[tt <= tm[-1]]
    p = np.array([[m["x"], m["y"]] for m in truth])[: len(tt)]
    dev = np.max(np.abs(p - np.column_stack([np.interp(tt, tm, xm[:, j]) for j in range(2)])), axis=1)
    rows = _at(df, tt)
    np.testing.assert_allclose(rows["p1_deviation"].to_numpy(), dev, atol=1e-12)
    np.testing.assert_allclose(rows["p1_margin"].to_numpy(), DELTA - dev, atol=1e-12)
    # the summary's P1 margin is the table's worst (this run has no sample-point ε violation larger)
    summary = json.loads((run_dir / "summary.json").read_text())
    assert summary["contracts"]["P1"]["margin"] == pytest.approx(np.nanmin(df["p1_margin"]), abs=1e-12)


def _commands(log: dict[str, Any]) -> list[tuple[float, str, str]]:
    """(t, c_i, c_j) of elisa1 from the log: the initial plan's first move, then every /plan/step's target."""
    rp = log["/plan"][0]["robots"]["elisa1"]
    cells = [*rp["prefix"], *rp["suffix"]]
    out = [(0.0, cells[0], cells[1])]
    out += [(m["t"], *m["targets"]["elisa1"]) for m in log.get("/plan/step", [])]
    return out


def _box_depth(xy: np.ndarray, boxes: list[np.ndarray]) -> np.ndarray:
    """L-inf depth of points inside the rectangle that the union of adjacent grid boxes forms."""
    v = np.vstack(boxes)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return np.min(np.column_stack([xy - lo, hi - xy]), axis=1)


def test_margins_equal_a_recomputation_from_the_log(run_dir: Path, log: dict[str, Any]) -> None:
    from hiercon_mj.runtime.tables import mid_states, samples

    info = log["/run/info"][0]
    verts = {c["name"]: np.asarray(c["vertices"], dtype=float) for c in info["cells"]}
    cmds = _commands(log)
    assert len(cmds) >= 3
    df, mid = samples(run_dir), mid_states(run_dir)
    starts = np.array([c[0] for c in cmds])
    for table, x, y, offset in ((df, "x_true", "y_true", 0.0), (mid, "px", "py", DELTA)):
        t = table["t"].to_numpy()
        k = np.searchsorted(starts, t + 1e-9, side="right") - 1
        for i, (_, ci, cj) in enumerate(cmds):
            sel = k == i
            if not sel.any():
                continue
            rows = table[sel]
            assert set(rows["command_source"]) == {ci} and set(rows["command_target"]) == {cj}
            depth = _box_depth(rows[[x, y]].to_numpy(), [verts[ci], verts[cj]])
            col = "p3_margin" if table is df else "p2_margin"
            np.testing.assert_allclose(rows[col].to_numpy(), depth - offset, atol=1e-12)
    # mid table: x_m at each period = the state the MPC started from (plus the closing prediction)
    mpc = log["/robot/elisa1/mpc"]
    m = _at(mid, np.array([s["t"] for s in mpc]))
    np.testing.assert_allclose(m[["px", "py", "vx", "vy"]].to_numpy(), [s["state"] for s in mpc], atol=1e-12)


def test_csv_option_round_trip_and_errors(run_dir: Path, tmp_path: Path) -> None:
    from hiercon_mj.runtime.tables import read_table, write_tables

    frames = {n: read_table(run_dir, n) for n in ("samples", "mid")}
    paths = write_tables(tmp_path, frames, "csv")
    assert {p.name for p in paths.values()} == {"samples.csv", "mid.csv"}
    for name, df in frames.items():
        back = read_table(tmp_path, name)
        assert back.attrs["units"] == EXPECTED_UNITS[name]
        num = df.select_dtypes("number").columns
        np.testing.assert_allclose(back[num].to_numpy(float), df[num].to_numpy(float), rtol=1e-15, equal_nan=True)
        assert list(back["command_source"]) == list(df["command_source"])
    with pytest.raises(KeyError, match="'poses'"):
        read_table(run_dir, "poses")
    with pytest.raises(FileNotFoundError, match="empty"):
        read_table(tmp_path / "empty", "samples")
    with pytest.raises(ValueError, match="'xlsx'"):
        write_tables(tmp_path, frames, "xlsx")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="columns"):
        write_tables(tmp_path, {"mid": frames["mid"].drop(columns=["piece"])})


def test_a_run_without_ground_truth(tmp_path: Path) -> None:
    """The emulated lab (radio + mocap in front of MuJoCo) has no ground truth: the truth columns are NaN,
    the plant is the estimate (P3's depth from it), and Foxglove's robot frames follow the estimate."""
    from hiercon_mj.cli import main
    from hiercon_mj.runtime.tables import samples

    out = tmp_path / "lab"
    assert main(["lab", "run", str(ROOT / "experiments" / "lab_case1.toml"), "--emulate", "--out", str(out),
                 "--no-figures", "--quiet"]) == 0
    log: dict[str, list[dict[str, Any]]] = defaultdict(list)
    with open(out / "log.mcap", "rb") as f:
        for _, channel, msg in make_reader(f).iter_messages():
            log[channel.topic].append(json.loads(msg.data))
    df = samples(out)
    assert len(df) > 100 and df["x_true"].isna().all() and df["theta_true"].isna().all()
    robot = log["/run/info"][0]["robots"][0]
    est = log[f"/robot/{robot}/estimate"]
    rows = _at(df, np.array([m["t"] for m in est]))
    np.testing.assert_allclose(rows[["x_est", "y_est"]].to_numpy(), [[m["x"], m["y"]] for m in est], atol=1e-12)
    tf = [next(x for x in m["transforms"] if x["child_frame_id"] == robot) for m in log["/foxglove/tf"]]
    np.testing.assert_allclose([[x["translation"]["x"], x["translation"]["y"]] for x in tf],
                               [[m["x"], m["y"]] for m in est], atol=1e-12)
    assert f"/robot/{robot}/pose_true" not in log and np.isfinite(df["p3_margin"]).all()
