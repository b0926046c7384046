"""The CP-SAT engine's lap tracks: team lassos whose accepting run settles only after some passes of the
cycle, at the same cost as the exact engines' lap search (:mod:`hiercon_mj.planning.laps`).

With ``laps = n`` the model carries ``n`` automaton tracks over the cycle steps besides the prefix one:
track ``i`` runs pass ``i`` from the state track ``i - 1`` ends in, the last track returns to its own
start and carries the acceptance. ``F a & GF b`` on the corridor (first ``a`` met on the cycle itself)
then plans at the team-lasso optimum 3 where product lassos give 4, and the certified lower bound is a
bound over team lassos (``"auto"``: ``Q - 1`` tracks), not only over product lassos. Every plan is
checked by the evaluator, Spot's word check, S3 moves and the automaton run over every pass
(``automaton_laps``); teams also for collisions and swaps.
"""

from __future__ import annotations

import pytest
from test_planning_objective import TRANSIENTS, _check_spec_plan, brute_force_lasso
from test_planning_scale import CASES, _check

from hiercon_mj.planning import Planner, build_s3, grid_workspace
from hiercon_mj.planning.config import PlanningConfig
from hiercon_mj.planning.scale import CPSAT_MAX_LAPS, cpsat_lap_count, solve_cpsat

CORRIDOR = dict(rows=1, cols=4, labels={"c11": "a", "c14": "b"})

_BRUTE: dict = {}


def _optimum(formula: str) -> float:
    """The brute-force team-lasso optimum on the corridor from c12, β = 0.5 (no automaton)."""
    if formula not in _BRUTE:
        planner = Planner(grid_workspace(**CORRIDOR), ["r"], formula, config=PlanningConfig(beta=0.5))
        _BRUTE[formula] = brute_force_lasso(planner, ("c12",), max_len=8)
    return _BRUTE[formula]


def _check_report(planner: Planner, plan, laps) -> None:
    report = plan.stats["lap_search"]
    Q = planner.automaton.num_states
    assert report["complete"] == (Q == 1 or laps == "auto" or laps >= Q - 1), report
    assert report["laps"] == (laps if laps != "auto" else (0 if Q == 1 else min(Q - 1, CPSAT_MAX_LAPS)))
    over = "team lassos" if report["complete"] else f"lassos settling within {report['laps']} passes"
    assert report["lower_bound_over"] == over
    assert report["passes"] == len(plan.automaton_laps) <= report["laps"]


@pytest.mark.parametrize(("formula", "by_laps"), TRANSIENTS)
@pytest.mark.slow
def test_transient_runs_cpsat_equals_dense_for_every_lap_budget(formula, by_laps):
    """For each lap budget CP-SAT's proved optimum is the dense engine's (and the closed form of
    ``TRANSIENTS``; ``laps = 0``: the product optimum the engine gave before its lap tracks); with
    ``"auto"`` it is the brute-force team-lasso optimum (the dense engine's ``"auto"`` is not run: its lap
    product for the 5-state automaton, 5^5 tuples, takes it about a minute)."""
    ws = grid_workspace(**CORRIDOR)
    start = ("c12",)
    optimum = _optimum(formula)
    assert optimum == min(by_laps.values())
    for laps in [*by_laps, "auto"]:
        cfg = PlanningConfig(beta=0.5, laps=laps)
        planner = Planner(ws, ["r"], formula, engine="cpsat", config=cfg, cpsat_time_limit_s=60)
        plan = planner.plan(start)
        _check_spec_plan(planner, plan)
        if laps == "auto":
            assert plan.cost == optimum
        else:
            dense = Planner(ws, ["r"], formula, engine="dense", config=cfg).plan(start)
            assert plan.cost == dense.cost == by_laps[laps], (laps, plan.cost, dense.cost)
        assert plan.stats["optimal"] and plan.stats["lower_bound"] == plan.cost and plan.stats["gap"] == 0.0
        assert plan.prefix_cost + 0.5 * plan.suffix_cost == plan.cost
        _check_report(planner, plan, laps)
        if plan.cost > optimum:  # a budget too small: the bound holds only for lassos settling within it
            assert not plan.stats["lap_search"]["complete"]


def test_the_first_a_on_the_cycle_itself():
    """``F a & GF b``, the task's instance: 4 with product lassos (the walk to c11 is prefix), 3 with one
    lap track: the lap c12 c11 c12 c13 c14 c13 from the start, the first pass in ``automaton_laps``."""
    ws = grid_workspace(**CORRIDOR)
    costs = {}
    for laps in (0, 1, "auto"):
        planner = Planner(ws, ["r"], "F a & G F b", engine="cpsat", config=PlanningConfig(beta=0.5, laps=laps))
        plan = planner.plan(("c12",))
        _check_spec_plan(planner, plan)
        costs[laps] = plan.cost
        if laps != 0:
            assert plan.team_prefix == [] and len(plan.automaton_laps) == 1
            assert plan.automaton_laps[0] != plan.automaton_suffix
        else:
            assert plan.automaton_laps == [] and not plan.stats["lap_search"]["complete"]
    assert costs == {0: 4.0, 1: 3.0, "auto": 3.0}


def test_an_incomplete_lap_budget_bounds_only_the_lassos_settling_within_it():
    """``F(a & X F a) & GF b`` needs two passes: with one lap track CP-SAT proves 3.5, a bound over the
    lassos settling within one pass only, above the team-lasso optimum 3 (``"auto"`` finds it)."""
    f = "F(a & X F a) & G F b"
    ws = grid_workspace(**CORRIDOR)
    one = Planner(ws, ["r"], f, engine="cpsat", config=PlanningConfig(beta=0.5, laps=1)).plan(("c12",))
    assert one.cost == one.stats["lower_bound"] == 3.5 > _optimum(f) == 3.0
    assert one.stats["lap_search"]["lower_bound_over"] == "lassos settling within 1 passes"
    auto = Planner(ws, ["r"], f, engine="cpsat", config=PlanningConfig(beta=0.5)).plan(("c12",))
    assert auto.cost == auto.stats["lower_bound"] == 3.0 and auto.stats["lap_search"]["complete"]
    assert len(auto.automaton_laps) == 2


#: two robots, coupled: robot 1 must reach a once, robot 2 shuttle between b and a forever. From c13 /
#: c21 the product charges robot 1's walk to c11 as prefix (8); with lap tracks the team cycle starts at
#: once and robot 1 meets a on its first pass (6)
TEAM_WS = dict(rows=2, cols=3, labels={"c11": "a", "c23": "b"})
TEAM_F = "F a_1 & G F b_2 & G F a_2"
TEAM_START = ("c13", "c21")


@pytest.mark.parametrize("generalized", [True, False])
def test_coupled_team_transient_equals_the_exact_engines(generalized):
    ws = grid_workspace(**TEAM_WS)
    names = ["r1", "r2"]
    costs = {}
    for laps in (0, 1, "auto"):
        cfg = PlanningConfig(laps=laps)
        planner = Planner(ws, names, TEAM_F, engine="cpsat", config=cfg, generalized=generalized,
                          cpsat_time_limit_s=60)
        assert planner.automaton.generalized == generalized
        plan = planner.plan(TEAM_START)
        _check_spec_plan(planner, plan)
        _check(planner, plan)  # collisions, swaps
        assert plan.stats["optimal"] and plan.stats["lower_bound"] == plan.cost
        _check_report(planner, plan, laps)
        for engine in ("dense", "explicit"):
            exact = Planner(ws, names, TEAM_F, engine=engine, config=cfg, generalized=generalized).plan(TEAM_START)
            assert plan.cost == exact.cost, (laps, engine, plan.cost, exact.cost)
        costs[laps] = plan.cost
    assert costs[0] > costs["auto"]  # the lap tracks matter here
    assert costs == {0: 8.0, 1: 6.0, "auto": 6.0}


@pytest.mark.parametrize(("rows", "cols", "labels", "formula", "start"), CASES[:3])
def test_gf_formulas_lose_nothing_and_product_lassos_remain(rows, cols, labels, formula, start):
    """GF formulas whose optimal run is periodic from the first pass: every lap budget gives the product
    optimum (the exact engines' with ``laps = 0``), proved optimal."""
    ws = grid_workspace(rows, cols, labels=labels)
    names = [f"r{i}" for i in range(len(start))]
    product = Planner(ws, names, formula, engine="explicit", config=PlanningConfig(laps=0)).plan(start).cost
    for laps in (0, "auto"):
        planner = Planner(ws, names, formula, engine="cpsat", config=PlanningConfig(laps=laps), cpsat_time_limit_s=60)
        plan = planner.plan(start)
        _check_spec_plan(planner, plan)
        assert plan.cost == product and plan.stats["optimal"]


def test_lap_count_and_bad_values():
    assert cpsat_lap_count(1, 10, "auto") == 0  # one state: its run repeats after one pass
    assert cpsat_lap_count(3, 10, "auto") == 2
    assert cpsat_lap_count(20, 10, "auto") == CPSAT_MAX_LAPS
    assert cpsat_lap_count(20, 100, "auto") == 1  # the model-size cap, at least one track
    assert cpsat_lap_count(3, 10, 7) == 7
    ws = grid_workspace(**CORRIDOR)
    planner = Planner(ws, ["r"], "F a & G F b")
    for bad in (-1, 1.5, True, "all"):
        with pytest.raises(ValueError, match="laps"):
            solve_cpsat(build_s3(ws), planner.automaton, ("c12",), planner.initial_automaton_states(("c12",)),
                        laps=bad)
