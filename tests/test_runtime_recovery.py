"""Recovery that respects the plant (issue: contracts on scenarios nobody shipped, item 2).

A push that provably forces a re-initialisation: the test first shows the fault (the estimate entered an
uncommanded cell, the replan found x_m outside C_p of the robot's cell, a second mid-level piece started),
then judges it from the raw samples by box arithmetic on the 0.25 m grid (no monitor code): the robot brakes
where it was pushed instead of chasing the stale reference across cells, x_m is placed strictly inside the
eroded cell (a positive P2 margin from the first sample of the new episode), and no danger cell is entered.

The re-initialisation itself (:meth:`Hierarchy._replan`, :meth:`RobotStack.reinit`), with and without the
braking: the aborted P2 episode is closed at the replan with the pre-reinit x_m — the model's own step from
the previous sample, p(t_r) = p(t_r - T) + T v(t_r - T) (``hiercon_mj/sets/dynamics.py``, line 5: A = [[I,
T I], [0, I]], B = [[0], [I]]) — the next episode starts at the new x_m, and the reference restarts there
(the first tracker tick at t_r reads it, not the stale prediction).
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import numpy as np
import pytest

from hiercon_mj.experiments.config import load_experiment
from hiercon_mj.runtime.runner import run_experiment, with_run_options

ROOT = Path(__file__).resolve().parents[1]
DELTA, CELL = 0.01, 0.25  # thesis_ch7's δ and cell size [m]
DANGER = ("c22", "c33")  # thesis_ch7's d cells
T_PUSH = 13.0
#: The unbraked push: at 13.0 s the unbraked robot happens to be back in C_p of its cell by the replan (x_m
#: stays valid, no re-initialisation); at 12.0 s it is not, so the re-initialisation really happens (asserted).
T_PUSH_UNBRAKED = 12.0


def _box_depth(xy: np.ndarray, name: str) -> float:
    """L∞ depth [m] of ``xy`` in grid cell c{row}{col} (rows along y from the bottom)."""
    r, c = int(name[1]), int(name[2])
    x0, y0 = (c - 1) * CELL, (r - 1) * CELL
    return float(min(xy[0] - x0, x0 + CELL - xy[0], xy[1] - y0, y0 + CELL - xy[1]))


def _cell_of(xy: np.ndarray) -> str:
    return f"c{int(xy[1] // CELL) + 1}{int(xy[0] // CELL) + 1}"


@functools.cache
def _pushed_run(t_push: float = T_PUSH, **run: object):
    """thesis_ch7 on the ideal driver, one lap, elisa1 pushed at ``t_push`` [s] into a free neighbouring cell
    (cached: two tests read each run)."""
    exp = with_run_options(load_experiment(ROOT / "experiments" / "thesis_ch7.toml"), driver="ideal", laps=1)
    exp = exp.replace(run=dataclasses.replace(exp.run, status_period=0.0, **run))
    info: dict[str, object] = {}

    def push(h) -> None:
        s = h.robots["elisa1"]
        ci, cj = s.command
        here = h.ws.cell(s.cell_true or ci)
        for c in h.ws.cells:
            if c.name in (ci, cj) or c.label == "d" or np.sum(np.abs(c.center - here.center)) != pytest.approx(CELL):
                continue
            x, y = 0.6 * c.center + 0.4 * here.center  # 5 cm past the shared edge
            info.update(into=c.name, command=(ci, cj))
            h.driver.set_pose("elisa1", (float(x), float(y), float(s.est[2])))
            return
        raise AssertionError("no neighbouring cell to push into")

    res = run_experiment(exp, out_dir=None, events=[(t_push, push)], figures=False, status=lambda line: None)
    return res, info


@pytest.mark.slow
def test_a_push_that_forces_reinit_brakes_and_restarts_inside_the_cell() -> None:
    res, info = _pushed_run()
    s = res.summary
    rec = res.outcome.record.robots["elisa1"]
    a = rec.arrays()
    # the fault: one replan, triggered by the push, and a re-initialisation (a second mid-level piece)
    assert len(s["replans"]) == 1 and info["into"] in s["replans"][0]["reason"], s["replans"]
    t_r = float(s["replans"][0]["t"])
    assert T_PUSH < t_r <= T_PUSH + 1.0 + 1e-9
    assert sorted(set(a["mid_piece"].tolist())) == [0, 1]
    assert s["metrics"]["stray_brakes"] == 1  # the stray braked the robot
    # braking: from the push to the replan the plant stays in the cell it was pushed into
    sel = (a["plant_t"] > T_PUSH + 0.02) & (a["plant_t"] < t_r)
    assert {_cell_of(p) for p in a["plant_xy"][sel]} == {info["into"]}
    # x_m after the re-initialisation: strictly inside the eroded cell (depth - δ ≥ the reinit depth 0.25 δ)
    k = int(np.flatnonzero((a["mid_t"] >= t_r - 1e-9) & (a["mid_piece"] == 1))[0])
    x_new = a["mid_state"][k]
    assert _box_depth(x_new[:2], str(info["into"])) - DELTA >= 0.25 * DELTA - 1e-9
    assert s["contracts"]["P2"]["holds"] and s["contracts"]["P2"]["margin"] > 0
    # no danger cell, ever (truth at every estimator tick)
    assert not {_cell_of(p) for p in a["plant_xy"]} & set(DANGER)
    assert s["verdict"] == "completed" and s["spec_satisfied"]


@pytest.mark.slow
def test_without_braking_the_pushed_robot_chases_the_stale_reference_out_of_the_cell() -> None:
    """The planted old behaviour: it leaves the cell it was pushed into before the replan (so the replan
    starts from another cell than the one the stray named)."""
    res, info = _pushed_run(T_PUSH_UNBRAKED, brake_on_stray=False, reinit_depth_fraction=0.0)
    assert len(res.summary["replans"]) == 1 and info["into"] in res.summary["replans"][0]["reason"]
    assert res.summary["metrics"]["stray_brakes"] == 0
    s = res.summary
    a = res.outcome.record.robots["elisa1"].arrays()
    t_r = float(s["replans"][0]["t"])
    sel = (a["plant_t"] > T_PUSH_UNBRAKED + 0.02) & (a["plant_t"] < t_r)
    assert len({_cell_of(p) for p in a["plant_xy"][sel]}) > 1


def _assert_reinit_at_the_replan(res, info) -> np.ndarray:
    """The replan at t_r re-initialised x_m: returns the new x_m ``(4,)`` after checking the aborted episode,
    the two pieces, the new episode and the reference restart (module docstring)."""
    s = res.summary
    rec = res.outcome.record.robots["elisa1"]
    a = rec.arrays()
    t_r = float(s["replans"][0]["t"])
    T = 1.0  # thesis_ch7's middle-layer period [s]
    assert sorted(set(a["mid_piece"].tolist())) == [0, 1]
    at_r = np.flatnonzero(np.abs(a["mid_t"] - t_r) < 1e-9)
    assert a["mid_piece"][at_r].tolist() == [0, 1]  # piece 0 closes at t_r, piece 1 starts there
    prev = int(np.flatnonzero(np.abs(a["mid_t"] - (t_r - T)) < 1e-9)[-1])
    x_prev = a["mid_state"][prev]
    x_before = np.r_[x_prev[:2] + T * x_prev[2:], np.nan, np.nan]  # the model's step to t_r (position)
    x_new = a["mid_state"][at_r[1]]
    assert np.max(np.abs(x_new[:2] - x_before[:2])) > 5e-3  # a real re-initialisation, not a no-op
    # the aborted episode: the command the push interrupted, closed at t_r with the pre-reinit x_m
    aborted = [ep for ep in rec.episodes if ep.end == "aborted"]
    assert len(aborted) == 1, [(ep.source, ep.target, ep.end) for ep in rec.episodes]
    ep = aborted[0]
    assert (ep.source, ep.target) == info["command"]
    assert ep.t[-1] == pytest.approx(t_r)
    np.testing.assert_allclose(ep.states[-1][:2], x_before[:2], atol=1e-9)
    np.testing.assert_allclose(a["mid_state"][at_r[0]][:2], x_before[:2], atol=1e-9)  # piece 0's closing sample
    # the next episode starts at t_r from the new x_m, under the replan's command
    nxt = rec.episodes[rec.episodes.index(ep) + 1]
    assert nxt.t[0] == pytest.approx(t_r)
    np.testing.assert_allclose(nxt.states[0], x_new, atol=1e-12)
    assert any(c.t == pytest.approx(t_r) and (c.source, c.target) == (nxt.source, nxt.target) for c in rec.commands)
    # x_new is the estimate at t_r (inside the cell by more than δ + the reinit depth, so the projection is
    # the identity) ...
    k_est = int(np.flatnonzero(np.abs(a["plant_t"] - t_r) < 1e-9)[-1])
    cell = str(nxt.source)
    if _box_depth(a["est_xy"][k_est], cell) > DELTA * 1.25 + 1e-6:
        np.testing.assert_allclose(x_new[:2], a["est_xy"][k_est], atol=1e-9)
    # ... and the reference restarts there: the first tracker tick at t_r reads x_new
    k_trk = int(np.flatnonzero(a["trk_t"] >= t_r - 1e-9)[0])
    assert a["trk_t"][k_trk] == pytest.approx(t_r)
    np.testing.assert_allclose(a["ref_p"][k_trk], x_new[:2], atol=1e-9)
    return x_new


@pytest.mark.slow
def test_the_braked_push_reinitialises_at_the_replan() -> None:
    res, info = _pushed_run()
    x_new = _assert_reinit_at_the_replan(res, info)
    assert _cell_of(x_new[:2]) == info["into"]  # x_m moved into the cell the robot was pushed into


@pytest.mark.slow
def test_the_unbraked_push_reinitialises_at_the_replan_and_the_reference_jumps_to_it() -> None:
    """Without braking the robot chases its stale reference back into c_i before the replan; x_m (moving too
    fast for C_p there) is still re-initialised, and the reference jumps from the stale prediction to the new
    x_m at t_r (a restart, no handover from the old curve)."""
    res, info = _pushed_run(T_PUSH_UNBRAKED, brake_on_stray=False, reinit_depth_fraction=0.0)
    x_new = _assert_reinit_at_the_replan(res, info)
    a = res.outcome.record.robots["elisa1"].arrays()
    t_r = float(res.summary["replans"][0]["t"])
    k = int(np.flatnonzero(a["trk_t"] >= t_r - 1e-9)[0])
    assert np.max(np.abs(a["ref_p"][k - 1] - x_new[:2])) > 5e-3  # the tick before read the stale reference
