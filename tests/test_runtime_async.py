"""Asynchronous team execution on the ideal plant (issue 31): a decoupled pair finishes earlier by the
closed form, a coupled pair waits at the coupling point and realises the joint letter, every contract holds
and no two robots share a cell at any instant.

Grid 2 x 5 of 0.25 m cells (rows along y): robot 1 (elisa1) on row 1, robot 2 (elisa2) on row 2.
"""

from __future__ import annotations

import dataclasses

import pytest

from hiercon_mj.experiment import experiment_from_dict
from hiercon_mj.planning.plan import Plan, RobotPlan, Word
from hiercon_mj.runtime.runner import run_experiment
from hiercon_mj.runtime.setup import build_components

T = 1.0  # the middle-layer period [s] (completion is decided at its boundaries)


def _exp(formula: str, labels: dict[str, str], execution: str, starts=((0.125, 0.125), (1.125, 0.375))):
    return experiment_from_dict({
        "name": f"async-{execution}",
        "workspace": {"type": "grid", "rows": 2, "cols": 5, "cell_size": 0.25, "labels": labels},
        "spec": {"formula": formula},
        "planning": {"cost": "moves", "forbid_collisions": True, "forbid_swaps": True, "check_transitions": True},
        "robots": [{"name": "elisa1", "start": list(starts[0])}, {"name": "elisa2", "start": list(starts[1])}],
        "mpc": {"period": T, "horizon": 15},
        "tracking": {"mode": "thesis", "period": 0.05},
        "run": {"driver": "ideal", "laps": 1, "exclusive_cells": True, "team_execution": execution,
                "status_period": 0.0},
    })


def _contracts_hold(summary: dict) -> None:
    c = summary["contracts"]
    assert summary["verdict"] == "completed", summary["message"]
    assert summary["spec_satisfied"] is True, summary["spec_detail"]
    for name in ("P1", "P2", "P3"):
        assert c[name]["holds"], (name, c[name]["detail"])
    for name, v in c["assumptions"].items():
        assert v["holds"], (name, v["detail"])


def _exclusive_at_every_instant(record) -> None:
    for t, cells in record.team_cells:
        present = [c for c in cells if c is not None]
        assert len(present) == len(set(present)), f"two robots in one cell at t = {t:.2f} s: {cells}"


# Serialised plan: robot 2 goes c25 -> c24 -> c25 while robot 1 stays, then robot 1 goes c11 -> c14 and back
# while robot 2 stays. φ = G F a_1 & G F c_2 does not couple them.
SERIAL = [("c11", "c25"), ("c11", "c24"), ("c11", "c25"), ("c12", "c25"), ("c13", "c25"), ("c14", "c25"),
          ("c13", "c25"), ("c12", "c25"), ("c11", "c25")]
SERIAL_LABELS = {"c14": "a", "c24": "c"}


def _serial_run(execution: str):
    exp = _exp("G F a_1 & G F c_2", SERIAL_LABELS, execution)
    comp = build_components(exp)
    val = comp.planner.valuation
    prefix, suffix = SERIAL[:1], SERIAL[1:]
    plan = Plan(robots={n: RobotPlan(n, [c[i] for c in prefix], [c[i] for c in suffix])
                        for i, n in enumerate(("elisa1", "elisa2"))},
                team_prefix=prefix, team_suffix=suffix, automaton_prefix=[], automaton_suffix=[],
                word=Word([val(c) for c in prefix], [val(c) for c in suffix]), cost=8.0, prefix_cost=0.0,
                suffix_cost=8.0, beta=1.0, cost_kind="moves", formula=comp.plan.formula, stats={})
    comp = dataclasses.replace(comp, plan=plan)
    return run_experiment(exp, out_dir=None, components=comp, figures=False, status=lambda line: None)


@pytest.mark.slow
def test_decoupled_pair_finishes_by_the_longer_path_not_the_sum() -> None:
    """Closed form. Lock-step realises the serialised plan one step at a time: its lap is the sum of the 8
    steps' durations d_k (robot 2's moves are steps 1-2, robot 1's steps 3-8). Asynchronously nothing
    couples them (barriers only at the start and the lap's end), so robot 1 starts at once and the lap is
    max(d_1 + d_2, d_3 + ... + d_8) — each move at most as long as it took in lock-step (an async move may
    hand over moving instead of from rest), plus at most one period for the lap's barrier to be seen."""
    lock = _serial_run("lockstep")
    asyn = _serial_run("async")
    for res in (lock, asyn):
        _contracts_hold(res.summary)
        _exclusive_at_every_instant(res.outcome.record)
    te = asyn.summary["metrics"]["team_execution"]
    assert te["asynchronous"] is True and te["couplings"][0]["barriers"] == [0, 8]
    steps = [t for t, _, _ in lock.outcome.record.steps]
    assert len(steps) == 8
    d = [b - a for a, b in zip([0.0, *steps[:-1]], steps, strict=True)]
    lap_lock = lock.summary["metrics"]["lap_times_s"][0]
    lap_async = asyn.summary["metrics"]["lap_times_s"][0]
    assert lap_lock == pytest.approx(sum(d))
    bound = max(d[0] + d[1], sum(d[2:]))
    assert lap_async <= bound + T + 1e-9
    assert lap_async < lap_lock - (d[0] + d[1]) + T + 1e-9  # robot 2's two moves no longer add to the lap
    # robot 2 idles most of the asynchronous lap (it is done after 2 of its moves); in lock-step both idle
    idle_l, idle_a = (r.summary["metrics"]["idle_fraction_robots"] for r in (lock, asyn))
    assert idle_a["elisa1"] < idle_l["elisa1"]


@pytest.mark.slow
def test_coupled_pair_waits_at_the_coupling_point_and_meets() -> None:
    """G F (a_1 & a_2) with a-cells c14 (row 1) and c24 (row 2): robot 2 starts next to its a-cell, robot 1
    three cells from its one, so robot 2 arrives first and must wait there (a barrier) until robot 1 comes:
    the letter a_1 & a_2 is realised jointly."""
    labels = {"c14": "a", "c24": "a", "c11": "b", "c25": "b"}
    exp = _exp("G F (a_1 & a_2) & G F b_1 & G F b_2", labels, "async")
    res = run_experiment(exp, out_dir=None, figures=False, status=lambda line: None)
    _contracts_hold(res.summary)
    te = res.summary["metrics"]["team_execution"]
    assert te["asynchronous"] is True, te
    assert te["wait_periods"]["barrier"] > 0
    record = res.outcome.record
    _exclusive_at_every_instant(record)
    joint = [t for t, cells in record.team_cells if cells == ("c14", "c24")]
    assert joint, "the team never was in (c14, c24) at one instant"
    # robot 2 was in c24 before robot 1 reached c14: it waited there
    first_in = {n: next(t for t, c in record.robots[n].cells if c == cell)
                for n, cell in (("elisa1", "c14"), ("elisa2", "c24"))}
    assert first_in["elisa2"] < first_in["elisa1"] - T


@pytest.mark.slow
def test_replan_after_a_push_continues_asynchronously() -> None:
    """A robot pushed into an uncommanded cell mid-run: the top layer replans from the team's actual
    (asynchronous) cells and automaton states, the new plan gets its own coupling check and the run
    completes its lap asynchronously, cells exclusive at every instant."""
    exp = _exp("G F a_1 & G F c_2", SERIAL_LABELS, "async")
    pushed: dict[str, str] = {}

    def push(h) -> None:
        s = h.robots["elisa1"]
        here = h.ws.cell(s.cell_true or s.command[0])
        for c in h.ws.cells:
            far = abs(c.center[0] - here.center[0]) + abs(c.center[1] - here.center[1])
            others = {o.cell_true for o in h.robots.values() if o.name != "elisa1"}
            if c.name in s.command or c.name in others or abs(far - 0.25) > 1e-9:
                continue
            x, y = 0.6 * c.center + 0.4 * here.center
            pushed["into"] = c.name
            h.driver.set_pose("elisa1", (float(x), float(y), float(s.est[2])))
            return
        raise AssertionError("no free neighbouring cell to push into")

    res = run_experiment(exp, out_dir=None, events=[(4.0, push)], figures=False, status=lambda line: None)
    s = res.summary
    assert pushed, "the push did not happen"
    assert s["verdict"] == "completed", s["message"]
    assert s["spec_satisfied"] is True, s["spec_detail"]
    assert len(s["replans"]) >= 1
    te = s["metrics"]["team_execution"]
    assert len(te["couplings"]) == 1 + len(s["replans"])  # every plan of the run was checked
    assert te["asynchronous"] is True
    _exclusive_at_every_instant(res.outcome.record)
