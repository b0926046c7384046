"""The CP-SAT team engine: exact optimum (equal to the exact engines) where it proves it, valid plans
(independent evaluator, S3 moves, no collisions or swaps), and a lower bound that is never above the
true optimum."""

from __future__ import annotations

import itertools

import pytest

from hiercon_mj.errors import PlanningError
from hiercon_mj.planning import Planner, build_s3, grid_workspace
from hiercon_mj.planning.config import PlanningConfig
from hiercon_mj.planning.scale import solve_cpsat
from hiercon_mj.spec import evaluate

CASES = [
    # rows, cols, labels, formula, start
    (2, 3, {"c11": "a", "c23": "b"}, "G F (a_1 & b_2) & G F (b_1 & a_2)", ("c12", "c22")),
    (3, 3, {"c11": "b", "c12": "b", "c33": "g", "c32": "g", "c22": "d"}, "G F (b_1 & b_2) & G F (g_1 & g_2) & G !d",
     ("c13", "c31")),
    (2, 3, {"c11": "a", "c13": "b"}, "G F (a & X a) & G F b_2", ("c12", "c22")),  # needs a stay
    (3, 3, {"c11": "b", "c12": "b", "c13": "b", "c31": "g", "c32": "g", "c33": "g"},
     "G F (b_1 & b_2 & b_3) & G F (g_1 & g_2 & g_3)", ("c21", "c22", "c23")),
]


def _check(planner: Planner, plan) -> None:
    assert evaluate(planner.formula_text, plan.word.prefix, plan.word.cycle)
    run = [*plan.team_prefix, *plan.team_suffix, plan.team_suffix[0]]
    for a, b in itertools.pairwise(run):
        assert len(set(b)) == len(b)  # no collisions
        for x, y in zip(a, b, strict=True):
            assert planner.s3.has_edge(x, y)
        for i, j in itertools.combinations(range(len(a)), 2):
            assert not (a[i] == b[j] and a[j] == b[i] and a[i] != a[j])  # no swaps
    assert [planner.valuation(c) for c in plan.team_suffix] == plan.word.cycle
    qs = [*plan.automaton_prefix, *plan.automaton_suffix, plan.automaton_suffix[0]]
    for k, (c, q) in enumerate(zip(run[1:], qs[1:], strict=True)):
        assert q in planner.automaton.successors(qs[k], planner.valuation(c))
    assert any(planner.automaton.accepting(q) for q in plan.automaton_suffix)


@pytest.mark.parametrize(("rows", "cols", "labels", "formula", "start"), CASES)
def test_cpsat_equals_the_exact_optimum_on_small_teams(rows, cols, labels, formula, start):
    ws = grid_workspace(rows, cols, labels=labels)
    names = [f"r{i}" for i in range(len(start))]
    exact = Planner(ws, names, formula, engine="explicit").plan(start)
    planner = Planner(ws, names, formula, engine="cpsat", cpsat_time_limit_s=60)
    plan = planner.plan(start)
    _check(planner, plan)
    assert plan.cost == exact.cost
    assert plan.stats["optimal"] and plan.stats["lower_bound"] == exact.cost and plan.stats["gap"] == 0.0


def test_cpsat_lower_bound_is_valid_when_time_runs_out():
    """With a tiny budget the engine may stop early; whatever it reports, the bound is below the optimum."""
    rows, cols, labels, formula, start = CASES[3]
    ws = grid_workspace(rows, cols, labels=labels)
    optimum = Planner(ws, ["a", "b", "c"], formula, engine="explicit").plan(start).cost
    planner = Planner(ws, ["a", "b", "c"], formula, engine="cpsat")
    for budget in (0.3, 1.0):
        try:
            sol = solve_cpsat(planner.s3, planner.automaton, start, planner.initial_automaton_states(start),
                              time_limit_s=budget)
        except PlanningError as exc:
            assert "costs at least" in str(exc)
            continue
        assert sol.lower_bound <= optimum <= sol.cost


def test_cpsat_respects_beta_and_refuses_metres():
    ws = grid_workspace(1, 4, labels={"c11": "a", "c14": "b"})
    for beta in (0.5, 2.0):
        exact = Planner(ws, ["r"], "G F a & G F b", config=PlanningConfig(beta=beta), engine="dense").plan(("c12",))
        plan = Planner(ws, ["r"], "G F a & G F b", config=PlanningConfig(beta=beta), engine="cpsat",
                       cpsat_time_limit_s=60).plan(("c12",))
        assert plan.cost == pytest.approx(exact.cost)
        assert plan.stats["lower_bound"] == pytest.approx(exact.cost)
    with pytest.raises(PlanningError, match="cost = 'moves'"):
        Planner(ws, ["r"], "G F a", config=PlanningConfig(cost="distance"), engine="cpsat")


def test_auto_hands_large_teams_to_cpsat_without_tables():
    """10 robots on 10 x 10: 10^20 team states; the planner is built without any per-state table."""
    ws = grid_workspace(10, 10, labels={"c1_1": "b", "c10_10": "g"})
    planner = Planner(ws, [f"r{i}" for i in range(10)], "G F b & G F g", s3=build_s3(ws))
    assert planner.engine_used == "cpsat"
    cells = [f"c5_{j}" for j in range(1, 11)]
    assert planner.valuation(cells) == frozenset()
    assert planner.valuation(["c1_1", *cells[1:]]) == {"b", "b_1"}
