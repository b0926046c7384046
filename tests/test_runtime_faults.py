"""Monitors judge faults right: pushes, truncated runs, replans (issue: contracts under faults).

Each verdict is checked against a recomputation from the run log (poses, MPC messages, references) that
does not call the monitor code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.experiments.config import load_experiment
from hiercon_mj.runtime.log import read_run
from hiercon_mj.runtime.runner import run_experiment, with_run_options

ROOT = Path(__file__).resolve().parents[1]
QUIET = {"status": lambda line: None}
DELTA = 0.01  # thesis_ch7's δ [m]
CELL = 0.25  # its grid's cell size [m]


def _exp(**run):
    return with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), **run)


def _box(name: str) -> tuple[float, float, float, float]:
    """(x0, y0, x1, y1) of grid cell c{row}{col} (rows from the bottom, 0.25 m cells) — from the file's grid."""
    r, c = int(name[1]), int(name[2])
    return (c - 1) * CELL, (r - 1) * CELL, c * CELL, r * CELL


def _mid_samples(run) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per MPC message: its time, x_m at that time and the successful prediction's x[1] (NaN when failed)."""
    mpc = run.robot("elisa1", "mpc")
    t = np.asarray(mpc.t, dtype=float)
    state = np.array([m["state"] for m in mpc.messages], dtype=float)
    nxt = np.array([m["states"][1] if m["success"] else [np.nan] * 4 for m in mpc.messages], dtype=float)
    return t, state, nxt


@pytest.mark.slow
def test_a_push_just_before_an_interrupt_is_judged(tmp_path: Path) -> None:
    """The run stops inside a period: P1 is still judged up to the last plant sample, against x_m's own
    prediction for the next boundary."""
    pushed: dict[str, float] = {}

    def push(h) -> None:
        s = h.robots["elisa1"]
        x, y = float(s.est[0]), float(s.est[1])
        pushed["t"] = float(h.driver.time)
        h.driver.set_pose("elisa1", (x + 0.06, y, float(s.est[2])))  # 6 cm sideways: 6 × δ

    def interrupt(h) -> None:
        raise KeyboardInterrupt

    res = run_experiment(_exp(driver="ideal", laps=1), out_dir=tmp_path / "run",
                         events=[(12.2, push), (12.6, interrupt)], figures=False, **QUIET)
    s = res.summary
    assert s["verdict"] == "interrupted"
    # recomputation from the log: plant (truth) vs the linear interpolation between x_m(12) and its x[1]
    run = read_run(tmp_path / "run")
    pose = run.robot("elisa1", "pose_true")
    pt, pxy = np.asarray(pose.t, dtype=float), pose.stack("x", "y")
    mt, state, nxt = _mid_samples(run)
    k = int(np.flatnonzero(mt <= 12.0 + 1e-9)[-1])
    assert mt[k] == pytest.approx(12.0)
    sel = (pt > mt[k]) & (pt <= pt[-1])
    u = ((pt[sel] - mt[k]) / 1.0)[:, None]
    lin = state[k, :2] + u * (nxt[k, :2] - state[k, :2])
    dev = np.max(np.abs(pxy[sel] - lin), axis=1)
    assert dev.max() > 0.05 and pt[-1] == pytest.approx(12.6, abs=0.03)
    first = float(pt[sel][np.flatnonzero(dev > DELTA)[0]])
    p1 = s["contracts"]["P1"]
    assert not p1["holds"], p1["detail"]
    # the log holds poses every tracker period, the monitor sees every estimator tick
    assert 12.2 - 1e-9 <= p1["first_violation_s"] <= first
    assert p1["max_deviation"] >= dev.max() - 1e-9
    assert s["contracts"]["blame"]["contract"] == "P1"


@pytest.mark.slow
def test_a_push_into_another_cell_replans_once_and_the_reference_restarts(tmp_path: Path) -> None:
    """After a replan re-initialises x_m: one replan, the reference does not sweep from the old x_m to the
    new one (A1.reference holds; recomputed from /reference), and the aborted P2 episode keeps its own
    states (every logged x_m lies in its transition's (p_i ∪ p_j) ⊖ B_δ; recomputed from /mpc)."""

    def push(h) -> None:
        s = h.robots["elisa1"]
        ci, cj = s.command
        here = h.ws.cell(s.cell_true or ci)
        for c in h.ws.cells:
            neighbour = np.sum(np.abs(c.center - here.center)) == pytest.approx(CELL)
            if c.name not in (ci, cj) and c.label != "d" and neighbour:
                h.driver.set_pose("elisa1", (float(c.center[0]), float(c.center[1]), float(s.est[2])))
                return
        raise AssertionError("no neighbouring cell to push into")

    res = run_experiment(_exp(driver="ideal", laps=1), out_dir=tmp_path / "run", events=[(12.0, push)],
                         figures=False, **QUIET)
    s = res.summary
    assert len(s["replans"]) == 1, s["replans"]
    assert s["verdict"] == "completed" and s["laps_completed"] == 1
    # the fault this test names happened: the robot braked in the pushed cell (run.brake_on_stray), so at the
    # replan x_m was re-initialised there: the mid-level signal has a second piece from the replan on
    import pandas as pd

    mid = pd.read_parquet(tmp_path / "run" / "mid.parquet")
    mid = mid[mid["robot"] == "elisa1"]
    assert s["metrics"]["stray_brakes"] > 0
    assert set(mid["piece"]) == {0, 1}, sorted(set(mid["piece"]))
    assert float(mid[mid["piece"] == 1]["t"].min()) == pytest.approx(float(s["replans"][0]["t"]))
    run = read_run(tmp_path / "run")
    ref = run.robot("elisa1", "reference")
    speed = np.hypot(np.asarray(ref["vx"], dtype=float), np.asarray(ref["vy"], dtype=float))
    v_max = 0.5  # the MPC's |vx| + |vy| <= v_max bounds the mid-level speed; the interpolator adds ≤ 10 %
    assert speed.max() <= 1.1 * v_max, speed.max()
    assert s["contracts"]["assumptions"]["A1.reference"]["holds"]
    # the reference restarts at the re-initialised x_m, at rest: no sweep from the old x_m to the new one
    t_r = float(s["replans"][0]["t"])
    mpc_t = np.asarray(run.robot("elisa1", "mpc").t, dtype=float)
    x_new = np.array(run.robot("elisa1", "mpc").messages[int(np.flatnonzero(mpc_t >= t_r - 1e-9)[0])]
                     ["state"], dtype=float)
    rt = np.asarray(ref.t, dtype=float)
    k = int(np.flatnonzero(rt >= t_r - 1e-9)[0])
    assert np.allclose([ref["px"][k], ref["py"][k]], x_new[:2], atol=1e-9)
    after = (rt >= t_r - 1e-9) & (rt <= t_r + 0.5)
    # from rest the mid-level speed is at most √2·dv_max = 0.071 m/s in the first period
    assert speed[after].max() <= 0.1, speed[after].max()
    _, state, _ = _mid_samples(run)
    mpc = run.robot("elisa1", "mpc")
    for m, x in zip(mpc.messages, state, strict=True):
        ci, cj = m["transition"]
        boxes = [_box(ci), _box(cj)]
        # L∞ depth of x_m in the union of the two boxes (an eroded union of boxes = points δ inside)
        depth = max(min(x[0] - b[0], b[2] - x[0], x[1] - b[1], b[3] - x[1]) for b in boxes)
        union_ok = depth >= DELTA - 1e-6 or any(
            b[0] + DELTA - 1e-6 <= x[0] <= b[2] - DELTA + 1e-6 for b in boxes)  # the shared edge's strip
        assert union_ok, (m["t"], ci, cj, x)
    assert s["contracts"]["P2"]["holds"], s["contracts"]["P2"]["detail"]


@pytest.mark.slow
def test_leaving_the_workspace_names_the_robot_and_where(tmp_path: Path) -> None:
    def push_out(h) -> None:
        h.driver.set_pose("elisa1", (-0.4, 0.3, 0.0))

    res = run_experiment(_exp(driver="ideal", laps=1), out_dir=None, events=[(5.3, push_out)], figures=False,
                         **QUIET)
    s = res.summary
    assert s["verdict"] == "no_plan"
    import re

    m = re.search(r"outside the workspace \(elisa1 at \((-?[0-9.]+), (-?[0-9.]+)\) m\)", s["message"])
    assert m, s["message"]
    assert float(m.group(1)) < 0.0  # where it is at the boundary (the grid starts at x = 0), not a stale cell


def test_a_sample_cut_in_half_by_ctrl_c_is_dropped_not_misaligned() -> None:
    """Ctrl-C can land between the appends of one sample: the arrays the monitors read stay aligned."""
    from hiercon_mj.runtime.record import RobotRecord

    r = RobotRecord("elisa1")
    r.plant_t += [0.0, 0.01, 0.02]
    r.plant_xy += [(0.0, 0.0), (0.1, 0.0)]  # the third sample's position never arrived
    r.est_xy += [(0.0, 0.0), (0.1, 0.0)]
    r.mid_t += [0.0, 1.0]
    r.mid_state += [np.zeros(4)]
    r.mid_piece += [0, 0]
    a = r.arrays()
    assert len(a["plant_t"]) == len(a["plant_xy"]) == len(a["est_xy"]) == 2
    assert len(a["mid_t"]) == len(a["mid_state"]) == len(a["mid_piece"]) == 1
    assert a["plant_t"].tolist() == [0.0, 0.01]


@pytest.mark.slow
def test_a_push_into_a_danger_cell_ends_with_no_plan_naming_the_push_not_the_start(tmp_path: Path) -> None:
    """Issue 24 item 5: the robot is pushed into the danger cell c22 (``G !d``); the replan finds no
    automaton state consistent with the run so far, and the end message names the trigger (the robot
    entered c22 at its time), not "the start valuation ... already violates it" (the planner's message
    for a start, which the former code gave because the history was empty)."""
    pushed: dict[str, float] = {}

    def push(h) -> None:
        x0, y0, x1, y1 = _box("c22")
        pushed["t"] = float(h.driver.time)
        h.driver.set_pose("elisa1", ((x0 + x1) / 2, (y0 + y1) / 2, float(h.robots["elisa1"].est[2])))

    res = run_experiment(_exp(driver="ideal", laps=1), out_dir=tmp_path / "run", events=[(13.0, push)],
                         figures=False, **QUIET)
    s = res.summary
    run = read_run(tmp_path / "run")
    # the fault really happened: the plant's true position is inside c22 after the push (from the log)
    pose = run.robot("elisa1", "pose_true")
    pt, pxy = np.asarray(pose.t, dtype=float), pose.stack("x", "y")
    x0, y0, x1, y1 = _box("c22")
    inside = (pxy[:, 0] > x0) & (pxy[:, 0] < x1) & (pxy[:, 1] > y0) & (pxy[:, 1] < y1)
    # ... and a replan was tried and failed (the /plan topic), with the robot still in c22
    plans = run.topic("/plan")
    assert list(plans["event"]) == ["initial", "replan"] and list(plans["success"]) == [True, False]
    t_replan = float(np.asarray(plans.t, dtype=float)[-1])
    assert pushed["t"] < t_replan
    after = (pt > pushed["t"] + 1e-9) & (pt <= pushed["t"] + 0.2)  # the robot is in c22 right after the push
    assert not inside[pt < pushed["t"] - 1e-9].any() and after.any() and inside[after].all()
    assert s["verdict"] == "no_plan", s["message"]
    msg = s["message"]
    assert "elisa1 entered c22 at t = " in msg, msg
    t_entered = float(msg.split("entered c22 at t = ")[1].split(" s")[0])
    assert pushed["t"] - 1e-9 <= t_entered <= pushed["t"] + 0.1, (t_entered, pushed)
    assert "no automaton state is consistent with the run so far" in msg, msg
    assert "start valuation" not in msg and "start cells" not in msg, msg
