"""``hiercon study contracts``: the mechanism classes from a run's log, the study's table / report / figure,
resuming, the CLI, and (slow) a fixed-seed sample of generated scenarios that must keep every contract.

The mechanism tests build a log by hand (hiercon_mj.runtime.log.Topic, the reader's own type) whose
numbers have closed forms: a plant that covered 1 mm in the last 0.05 s pose period rolls at 20 mm/s
(> tracking.v_min = 10 mm/s, hiercon_mj/tracking/config.py `v_min` default 0.01); a robot at heading π
whose MPC plans motion along +x has heading error π (> π/2: facing away).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest

from hiercon_mj.experiments.scenarios.mechanism import classify, move_features
from hiercon_mj.runtime.log import Topic

# -- mechanism classes on a hand-made log -------------------------------------------------------------------


class _Log:
    """The part of hiercon_mj.runtime.log.RunLog that move_features reads."""

    def __init__(self, topics: dict[str, list[dict]]) -> None:
        self.topics = {k: Topic(k, v) for k, v in topics.items()}

    def topic(self, name: str) -> Topic:
        return self.topics.get(name) or Topic(name, [])

    def robot(self, robot: str, kind: str) -> Topic:
        return self.topic(f"/robot/{robot}/{kind}")


def _mpc(t: float, tr: tuple[str, str], *, ok: bool = True, direction=(1.0, 0.0), v=(0.0, 0.0)) -> dict:
    dx, dy = direction
    states = [[0.1 + k * 0.01 * dx, 0.1 + k * 0.01 * dy, 0.0, 0.0] for k in range(4)] if ok else []
    return {"t": t, "success": ok, "transition": list(tr), "state": [0.1, 0.1, *v], "states": states}


def _log(*, speed: float, theta: float, direction=(1.0, 0.0), fail: bool = False, replan_at: float | None = None):
    """Robot r1: move c11->c11 at t = 0..4, then c11->c12 from t = 5 (the move under test); the plant
    moves at ``speed`` [m/s] along +x in the pose period before t = 5 with heading ``theta``."""
    mpc = [_mpc(float(t), ("c11", "c11")) for t in range(5)]
    mpc += [_mpc(5.0, ("c11", "c12"), ok=not fail, direction=direction)]
    if fail:
        mpc += [_mpc(5.0, ("c11", "c12"), direction=direction)]
    mpc += [_mpc(float(t), ("c11", "c12"), direction=direction) for t in (6, 7)]
    pose = [{"t": 4.95, "x": 0.1, "y": 0.1, "theta": theta},
            {"t": 5.0, "x": 0.1 + speed * 0.05, "y": 0.1, "theta": theta},
            {"t": 5.05, "x": 0.1 + speed * 0.1, "y": 0.1, "theta": theta}]
    plan = [{"t": 0.0, "event": "initial"}] + ([{"t": replan_at, "event": "replan"}] if replan_at is not None else [])
    return _Log({"/robot/r1/mpc": mpc, "/robot/r1/pose_true": pose, "/plan": plan})


def test_rolling_start_from_the_plant_speed_at_the_move_start() -> None:
    f = move_features(_log(speed=0.02, theta=0.0), "r1", 6.5, period=1.0)
    assert f["move"] == "c11->c12" and f["move_start_s"] == 5.0
    assert f["plant_speed_m_s"] == pytest.approx(0.02)  # 1 mm in 0.05 s
    assert f["heading_error_rad"] == pytest.approx(0.0)
    assert f["mpc_failures"] == 0 and f["since_replan_s"] is None
    assert classify(f, v_min=0.01) == "rolling_start"
    slow = move_features(_log(speed=0.005, theta=0.0), "r1", 6.5, period=1.0)
    assert classify(slow, v_min=0.01) == "other"


def test_facing_away_from_the_heading_against_the_planned_motion() -> None:
    f = move_features(_log(speed=0.0, theta=math.pi, direction=(1.0, 0.0)), "r1", 6.5, period=1.0)
    assert f["heading_error_rad"] == pytest.approx(math.pi)
    assert classify(f, v_min=0.01) == "facing_away"
    # motion along +y, robot at heading 3π/4: 45° off, not away
    g = move_features(_log(speed=0.0, theta=0.75 * math.pi, direction=(0.0, 1.0)), "r1", 6.5, period=1.0)
    assert g["heading_error_rad"] == pytest.approx(0.25 * math.pi)
    assert classify(g, v_min=0.01) == "other"


def test_mpc_infeasible_and_reinit_take_precedence() -> None:
    f = move_features(_log(speed=0.05, theta=math.pi, fail=True), "r1", 6.5, period=1.0)
    assert f["mpc_failures"] == 1
    assert classify(f, v_min=0.01) == "mpc_infeasible"
    g = move_features(_log(speed=0.05, theta=math.pi, replan_at=4.5), "r1", 6.5, period=1.0)
    assert g["since_replan_s"] == pytest.approx(0.5)
    assert classify(g, v_min=0.01) == "reinit_after_replan"
    # a replan long before the move is no re-initialisation of this move
    h = move_features(_log(speed=0.05, theta=0.0, replan_at=1.0), "r1", 6.5, period=1.0)
    assert classify(h, v_min=0.01) == "rolling_start"


# -- the study on a tiny sample -----------------------------------------------------------------------------

#: The tiny sample: scenarios 0 and 1 of seed 5 (a robot in a room with a Dwyer pattern; a team with a
#: joint goal), each a few seconds on the ideal plant.
TINY = ((5, 0), (5, 1))


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    from hiercon_mj.experiments.scenarios.generate import scenario

    d = tmp_path_factory.mktemp("tiny")
    for seed, i in TINY:
        scenario(seed, i).write(d)
    return d


@pytest.fixture(scope="module")
def tiny_study(tiny, tmp_path_factory):
    from hiercon_mj.experiments.scenarios.study import run_contract_study

    out = tmp_path_factory.mktemp("tiny-out")
    return run_contract_study(tiny, out, driver="ideal", workers=0)


@pytest.mark.slow
def test_study_table_has_one_row_per_scenario_with_units(tiny, tiny_study) -> None:
    import pyarrow.parquet as pq

    res = tiny_study
    assert res.ran == 2 and res.skipped == 0
    table = pq.read_table(res.table)
    assert table.num_rows == 2
    names = table.column("scenario").to_pylist()
    assert names == sorted(p.name for p in tiny.glob("*.toml"))
    units = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in table.schema}
    for c in ("P1", "P2", "P3"):
        assert units[f"contracts.{c}.margin"] == "m"
        assert units[f"contracts.{c}.first_violation_s"] == "s"
        assert units[f"contracts.{c}.holds"] == "1"
    assert units["contracts.A1.reference.margin"] == "m/s"
    assert units["contracts.A2.start.margin"] == ""  # no margin, no unit
    assert units["failure.plant_speed_m_s"] == "m/s" and units["failure.heading_error_rad"] == "rad"
    assert units["scenario.robots"] == "count" and units["failure.t_s"] == "s"
    schema_units = json.loads(table.schema.metadata[b"hiercon.units"])
    assert schema_units["contracts.P1.margin"] == "m"
    # the table's margins are each run's own summary.json verdicts (read here from the run directory)
    for row in table.to_pylist():
        summary = json.loads((Path(row["run_dir"]) / "summary.json").read_text())
        assert row["contracts.P1.margin"] == pytest.approx(summary["contracts"]["P1"]["margin"])
        assert row["contracts.P2.holds"] == summary["contracts"]["P2"]["holds"]
        assert row["verdict"] == summary["verdict"]
        assert row["n_failures"] == len(json.loads(row["failures"]))


@pytest.mark.slow
def test_study_report_and_figure(tiny_study) -> None:
    res = tiny_study
    text = res.report.read_text(encoding="utf-8")
    for c in ("P1", "P2", "P3", "A1.reference", "A1.actuation", "A2.start", "A2.transitions"):
        assert f"| {c} | 2 |" in text
    p1 = next(s for s in res.stats if s["contract"] == "P1")
    margins = sorted(r["contracts.P1.margin"] for r in res.rows)
    assert p1["min"] == pytest.approx(margins[0])
    # p5 of two values, linear interpolation: m0 + 0.05 (m1 - m0); the median is their mean
    assert p1["p5"] == pytest.approx(margins[0] + 0.05 * (margins[1] - margins[0]))
    assert p1["median"] == pytest.approx(0.5 * (margins[0] + margins[1]))
    assert f"{p1['min'] * 1e3:+.2f} mm" in text
    assert res.figure is not None and res.figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_study_resumes_and_reruns_an_edited_file(tiny, tiny_study, tmp_path) -> None:
    from hiercon_mj.experiments.scenarios.study import run_contract_study

    out = tmp_path / "out"
    shutil.copytree(tiny_study.out_dir, out)
    again = run_contract_study(tiny, out, driver="ideal", workers=0)
    assert again.ran == 0 and again.skipped == 2
    assert [r["point"] for r in again.rows] == [r["point"] for r in tiny_study.rows]
    # --reclassify recomputes the failures from the run directories: stored rows with stale failures get
    # their runs' own back, and nothing runs
    rows_path = out / "rows.jsonl"
    stored = [json.loads(x) for x in rows_path.read_text(encoding="utf-8").splitlines()]
    for r in stored:
        r["failures"], r["n_failures"] = [{"failure": "P1", "mechanism": "stale"}], 1
    rows_path.write_text("".join(json.dumps(r) + "\n" for r in stored), encoding="utf-8")
    re = run_contract_study(tiny, out, driver="ideal", workers=0, reclassify=True)
    assert re.ran == 0
    assert [r["failures"] for r in re.rows] == [r["failures"] for r in tiny_study.rows]
    assert all(f["mechanism"] != "stale" for r in re.rows for f in r["failures"])
    assert len(rows_path.read_text(encoding="utf-8").splitlines()) == 2
    # an edited file is a new point: it runs again, the other one stays resumed
    folder = tmp_path / "scen"
    shutil.copytree(tiny, folder)
    first = sorted(folder.glob("*.toml"))[0]
    first.write_text(first.read_text(encoding="utf-8").replace("max_time = ", "max_time = 1"), encoding="utf-8")
    edited = run_contract_study(folder, out, driver="ideal", workers=0)
    assert edited.ran == 1 and edited.skipped == 1


@pytest.mark.slow
def test_study_cli(tiny, tiny_study, tmp_path, capsys) -> None:
    from hiercon_mj.cli import main

    out = tmp_path / "cli"
    shutil.copytree(tiny_study.out_dir, out)  # resumed: the CLI prints the same numbers without rerunning
    code = main(["study", "contracts", str(tiny), "--workers", "0", "--out", str(out), "--no-progress"])
    clean = all(not r["n_failures"] for r in tiny_study.rows)
    assert code == (0 if clean else 4)
    printed = capsys.readouterr().out
    assert "P1: " in printed and "violation(s) in 2 runs" in printed
    assert main(["study", "contracts", str(tmp_path / "nope"), "--workers", "0"]) == 2
    assert "is not a directory" in capsys.readouterr().err


# -- the sample that must keep every contract ---------------------------------------------------------------

#: The fixed sample CI runs: seed and count (hiercon scenarios generate --n 20 --seed 24).
SAMPLE_SEED, SAMPLE_N = 24, 20


@pytest.mark.slow
def test_generated_sample_keeps_every_contract(tmp_path) -> None:
    from hiercon_mj.experiments.scenarios.generate import generate
    from hiercon_mj.experiments.scenarios.study import run_contract_study, spec_stats

    folder = tmp_path / "scen"
    generate(SAMPLE_N, SAMPLE_SEED, folder)
    res = run_contract_study(folder, tmp_path / "out", driver="ideal", workers=2)
    assert len(res.rows) == SAMPLE_N
    failures = [(r["scenario"], f["failure"], f["mechanism"], f.get("t_s"), f.get("detail"))
                for r in res.rows for f in r["failures"]]
    stats = {s["contract"]: (s["violations"], s["min"]) for s in res.stats}
    assert {"P1", "P2", "P3", "A2.start"} <= set(stats)
    assert all(v == 0 for v, _ in stats.values()), f"violations {stats}; failures {failures}"
    spec = spec_stats(res.rows)
    assert spec["no_plan"] == 0 and spec["errors"] == 0, failures
    assert spec["satisfied"] == spec["with_plan"] == SAMPLE_N, failures
    assert not failures


def test_shared_cell_from_the_cell_topics() -> None:
    from hiercon_mj.experiments.scenarios.mechanism import shared_cells

    log = _Log({"/robot/r1/cell": [{"t": 0.0, "cell": "c11"}, {"t": 3.0, "cell": "c12"}],
                "/robot/r2/cell": [{"t": 0.0, "cell": "c12"}, {"t": 4.0, "cell": "c13"}],
                "/robot/r3/cell": [{"t": 0.0, "cell": "c21"}]})
    assert shared_cells(log, 2.0, ["r1", "r2", "r3"]) == []
    assert shared_cells(log, 3.5, ["r1", "r2", "r3"]) == ["r1", "r2"]  # r1 entered c12 before r2 left it
    assert shared_cells(log, 4.0, ["r1", "r2", "r3"]) == []


@pytest.mark.parametrize("argv", [["study", "contracts", "--help"], ["scenarios", "generate", "--help"]])
@pytest.mark.slow
def test_help_of_the_new_commands_imports_nothing_heavy(argv) -> None:
    import subprocess
    import sys

    code = ("import sys\nfrom hiercon_mj.cli import main\n"
            f"try:\n    main({argv!r})\nexcept SystemExit:\n    pass\n"
            "print(sorted({m.split('.')[0] for m in sys.modules} & {'numpy', 'pandas', 'pyarrow', 'mujoco', "
            "'scipy', 'matplotlib'}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "[]"


def test_interleaving_finds_the_letter_no_plan_has() -> None:
    """Two robots take turns in g (c11, c12 labelled g) under G !(g_1 & g_2): the plan's letters are {g_1}
    (c11, c22), {} (c21, c22), {g_2} (c21, c12). Robot 2 enters c12 before robot 1 has left c11: the team
    passes through (c11, c12) = {g_1, g_2}, a letter no planned configuration has."""
    from hiercon_mj.experiments.scenarios.mechanism import unplanned_configuration

    log = _Log({"/plan": [{"t": 0.0, "event": "initial", "success": True, "team_prefix": [],
                           "team_suffix": [["c11", "c22"], ["c21", "c22"], ["c21", "c12"]]}],
                "/robot/r1/cell": [{"t": 0.0, "cell": "c11"}, {"t": 2.5, "cell": "c21"}],
                "/robot/r2/cell": [{"t": 0.0, "cell": "c22"}, {"t": 2.0, "cell": "c12"}]})
    log.info = {"formula": "G F g_1 & G F g_2 & G !(g_1 & g_2)",
                "cells": [{"name": "c11", "label": "g"}, {"name": "c12", "label": "g"},
                          {"name": "c21", "label": "k"}, {"name": "c22", "label": None}]}
    t, cfg, letter = unplanned_configuration(log, ["r1", "r2"])
    assert (t, cfg, letter) == (2.0, ("c11", "c12"), frozenset({"g_1", "g_2"}))
    # robot 1 leaves first: every letter on the way is a planned one
    log.topics["/robot/r1/cell"] = Topic("/robot/r1/cell", [{"t": 0.0, "cell": "c11"}, {"t": 1.5, "cell": "c21"}])
    assert unplanned_configuration(log, ["r1", "r2"]) is None
