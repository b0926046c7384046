"""End-to-end runs of the shipped scenarios through the whole hierarchy (the slow tests, bounded).

Each run is one lap (or less); the verdicts are read from the summary the run wrote, and the log is read
back with :func:`hiercon_mj.runtime.log.read_run`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.contracts.signals import eventify
from hiercon_mj.experiment import load_experiment
from hiercon_mj.runtime.hierarchy import Hierarchy
from hiercon_mj.runtime.log import read_run
from hiercon_mj.runtime.runner import run_experiment, with_run_options
from hiercon_mj.viz.figures import write_figures

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"status": lambda line: None}


def _exp(name: str, **run):
    return with_run_options(load_experiment(ROOT / "experiments" / f"{name}.toml"), **run)


@pytest.mark.slow
def test_thesis_ch7_ideal_one_lap_all_contracts_hold(tmp_path: Path) -> None:
    res = run_experiment(_exp("thesis_ch7", driver="ideal", laps=1), out_dir=tmp_path / "run", figures=False,
                         **QUIET)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["verdict"] == "completed" and s["laps_completed"] == 1 and s["spec_satisfied"]
    for k in ("P1", "P2", "P3"):
        assert s["contracts"][k]["holds"], s["contracts"][k]["detail"]
        assert s["contracts"][k]["margin"] > 0
    assert s["contracts"]["blame"] is None and not s["interrupted"]
    # the log holds what the summary says: the realised cell word is the planned lap
    run = read_run(tmp_path / "run")
    cells = [c for c in run.robot("elisa1", "cell")["cell"]]
    plan = res.components.plan.robots["elisa1"]
    assert eventify(cells) == eventify([*plan.prefix, *plan.suffix])
    assert len(run.robot("elisa1", "mpc")) == s["metrics"]["mpc_solve_ms"]["count"]
    assert (tmp_path / "run" / "report.md").read_text().startswith("# Run report: thesis_ch7")


@pytest.mark.slow
def test_thesis_ch7_mujoco_nominal_spec_and_honest_verdicts(tmp_path: Path) -> None:
    res = run_experiment(_exp("thesis_ch7", driver="mujoco", laps=1), out_dir=tmp_path / "run",
                         figures=write_figures, **QUIET)
    s = res.summary
    assert s["spec_satisfied"] and s["laps_completed"] == 1
    p1 = s["contracts"]["P1"]
    # honest: the verdict is what the truth signal says, and a broken P1 is blamed on the bottom layer
    errs = res.outcome.record.robots["elisa1"].arrays()
    assert p1["margin"] == pytest.approx(min(0.01 - p1["max_deviation"], 0.01 - p1["max_sample_deviation"]))
    assert p1["holds"] == (p1["margin"] >= 0)
    if not p1["holds"]:
        assert s["contracts"]["blame"]["layer"] in ("bottom", "plant")
        assert "P1" in (tmp_path / "run" / "report.md").read_text()
        # the live event (per MPC period, in the loop) and the end-of-run monitor agree on when P1 broke
        live = [m for m in read_run(tmp_path / "run").topic("/contracts").messages
                if m["contract"] == "P1" and m["robot"] == "elisa1"]
        assert live and live[0]["t"] == pytest.approx(p1["first_violation_s"])
    assert len(errs["plant_t"]) > 1000
    for fig in ("trajectory", "tracking_error", "solve_times"):
        assert (tmp_path / "run" / "figures" / f"{fig}.png").stat().st_size > 10_000


@pytest.mark.slow
def test_lab_case1_worn_robot_hardware_mode(tmp_path: Path) -> None:
    exp = _exp("lab_case1", driver="mujoco", laps=1)
    assert exp.tracking.mode == "hardware" and exp.sim.preset == "worn" and exp.mpc.period == 0.5
    res = run_experiment(exp, out_dir=None, figures=False, **QUIET)
    assert res.summary["spec_satisfied"], res.summary["message"]
    assert res.summary["metrics"]["pose_dropouts"] > 0  # the worn preset really is noisy


def _push_into_wrong_cell(h: Hierarchy) -> None:
    rob = h.robots["elisa1"]
    ci, cj = rob.command
    ws = h.ws
    here = ws.cell(rob.cell_true or ci)
    for c in ws.cells:
        shared_edge = np.sum(np.abs(c.center - here.center)) == pytest.approx(0.25)
        if c.name not in (ci, cj) and c.label != "d" and shared_edge:
            x, y = c.center
            h.driver.set_pose("elisa1", (float(x), float(y), float(rob.est[2])))
            h.pushed = c.name  # type: ignore[attr-defined]
            return
    raise AssertionError("no neighbouring cell to push into")


@pytest.mark.slow
def test_forced_deviation_triggers_a_replan_and_the_run_continues(tmp_path: Path) -> None:
    exp = _exp("thesis_ch7", driver="mujoco", laps=1)
    res = run_experiment(exp, out_dir=tmp_path / "run", events=[(12.0, _push_into_wrong_cell)], figures=False,
                         **QUIET)
    s = res.summary
    assert len(s["replans"]) >= 1 and "elisa1 entered" in s["replans"][0]["reason"]
    assert s["verdict"] == "completed" and s["laps_completed"] == 1
    assert not s["contracts"]["P3"]["holds"]  # the realised word did leave the plan: reported, not hidden
    run = read_run(tmp_path / "run")
    plans = run.topic("/plan")
    assert list(plans["event"]) == ["initial", *["replan"] * len(s["replans"])]
    assert all(plans["success"])
    live_p3 = [m for m in run.topic("/contracts").messages if m["contract"] == "P3" and m["robot"] == "elisa1"]
    assert live_p3 and live_p3[0]["t"] == pytest.approx(12.01, abs=0.02)


@pytest.mark.slow
def test_interrupted_run_leaves_a_readable_log_and_says_so(tmp_path: Path) -> None:
    def interrupt(h: Hierarchy) -> None:
        raise KeyboardInterrupt

    res = run_experiment(_exp("thesis_ch7", driver="ideal", laps=1), out_dir=tmp_path / "run",
                         events=[(5.0, interrupt)], figures=False, **QUIET)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["interrupted"] and s["verdict"] == "interrupted" and not s["spec_satisfied"]
    run = read_run(tmp_path / "run")
    assert not run.truncated and run.summary["interrupted"]
    assert run.robot("elisa1", "pose_true").t[-1] == pytest.approx(5.0, abs=0.06)
    assert run.topic("/status")["verdict"][-1] == "interrupted"
    assert res.outcome.t_end == pytest.approx(5.0)


@pytest.mark.slow
def test_team3_mujoco_projections_and_exclusive_cells(tmp_path: Path) -> None:
    res = run_experiment(_exp("team3", driver="mujoco", laps=1), out_dir=None, figures=False, **QUIET)
    s = res.summary
    assert s["spec_satisfied"] and s["laps_completed"] == 1 and not s["replans"]
    assert s["contracts"]["P3"]["holds"], s["contracts"]["P3"]["detail"]  # includes: no two robots in a cell
    rec = res.outcome.record
    for name, rp in res.components.plan.robots.items():
        realised = eventify([c for _, c in rec.robots[name].cells])
        planned = eventify([*rp.prefix, *rp.suffix])
        assert realised == planned[: len(realised)] and len(realised) >= len(planned) - 1, name
    # and directly: at no sample do two robots' true positions quantize to one cell
    from hiercon_mj.contracts.signals import quantize

    cells = [quantize(rec.robots[n].arrays()["plant_xy"], res.components.workspace) for n in rec.robots]
    for k in range(len(cells[0])):
        here = [c[k] for c in cells]
        assert len(set(here)) == len(here), (k, here)


def _push_into_danger(h: Hierarchy) -> None:
    ws = h.ws
    danger = next(c for c in ws.cells if c.label == "d")
    x, y = danger.center
    h.driver.set_pose("elisa1", (float(x), float(y), 0.0))


@pytest.mark.slow
def test_no_plan_after_entering_a_danger_cell_stops_the_robots(tmp_path: Path) -> None:
    exp = _exp("thesis_ch7", driver="mujoco", laps=1)
    res = run_experiment(exp, out_dir=tmp_path / "run", events=[(6.0, _push_into_danger)], figures=False, **QUIET)
    s = res.summary
    # G !d is violated by the history itself: no automaton state is left, so no plan can exist
    assert s["verdict"] == "no_plan" and not s["spec_satisfied"] and s["laps_completed"] == 0
    assert res.outcome.t_end < 8.0
    run = read_run(tmp_path / "run")
    plans = run.topic("/plan")
    assert list(plans["event"]) == ["initial", "replan"] and list(plans["success"]) == [True, False]
    assert "cannot satisfy" in plans["error"][-1] or "no automaton state" in plans["error"][-1]
    wheels = run.robot("elisa1", "wheels")
    assert wheels["left"][-1] == 0.0 and wheels["right"][-1] == 0.0  # stopped safely, and logged
    assert run.topic("/status")["verdict"][-1] == "no_plan"


@pytest.mark.slow
def test_same_seed_same_run_other_seed_other_noise() -> None:
    def plant(seed: int) -> np.ndarray:
        exp = _exp("lab_case1", driver="mujoco", duration=8.0, seed=seed)
        res = run_experiment(exp, out_dir=None, figures=False, **QUIET)
        return res.outcome.record.robots["elisa1"].arrays()["plant_xy"]

    a, b, c = plant(3), plant(3), plant(4)
    assert a.shape == b.shape and np.array_equal(a, b)  # bit for bit
    assert a.shape != c.shape or not np.array_equal(a, c)


@pytest.mark.slow
def test_an_exception_still_leaves_log_and_summary(tmp_path: Path) -> None:
    def boom(h: Hierarchy) -> None:
        raise RuntimeError("sensor on fire")

    with pytest.raises(RuntimeError, match="sensor on fire"):
        run_experiment(_exp("thesis_ch7", driver="ideal", laps=1), out_dir=tmp_path / "run",
                       events=[(2.0, boom)], figures=write_figures, **QUIET)
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["verdict"] == "error" and "sensor on fire" in s["message"] and not s["spec_satisfied"]
    run = read_run(tmp_path / "run")
    assert not run.truncated and run.topic("/status")["verdict"][-1] == "error"
    assert (tmp_path / "run" / "report.md").is_file() and (tmp_path / "run" / "figures" / "trajectory.png").is_file()
