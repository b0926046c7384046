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
    # the automaton's run: prefix, the first passes of the suffix (automaton_laps, the lap tracks), then
    # the periodic pass
    passes = [*plan.automaton_laps, plan.automaton_suffix]
    run = [*plan.team_prefix, *plan.team_suffix * len(passes), plan.team_suffix[0]]
    qs = [*plan.automaton_prefix, *itertools.chain(*passes), plan.automaton_suffix[0]]
    for k, (c, q) in enumerate(zip(run[1:], qs[1:], strict=True)):
        assert q in planner.automaton.successors(qs[k], planner.valuation(c))
    assert planner.automaton.accepting_cycle(plan.automaton_suffix, plan.word.cycle)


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


# -- the decomposition engine -----------------------------------------------------------------------------
DEC_CASES = [
    # rows, cols, labels, robots, start
    (3, 4, {"c11": "b", "c12": "b", "c33": "g", "c34": "g", "c23": "d"}, 2, ("c11", "c12")),
    (3, 4, {"c11": "b", "c12": "b", "c33": "g", "c34": "g", "c23": "d"}, 2, ("c21", "c31")),
    (3, 3, {"c11": "b", "c12": "b", "c13": "b", "c31": "g", "c32": "g", "c33": "g"}, 3, ("c21", "c22", "c23")),
    (2, 4, {"c11": "b", "c12": "b", "c23": "g", "c24": "g", "c14": "k", "c21": "k"}, 2, ("c13", "c22")),
]


def _goal_formula(labels, n):
    goals = sorted({lab for lab in labels.values() if lab != "d"})
    parts = [f"G F ({' & '.join(f'{g}_{i}' for i in range(1, n + 1))})" for g in goals]
    if "d" in labels.values():
        parts.append("G !d")
    return " & ".join(parts)


@pytest.mark.parametrize(("rows", "cols", "labels", "n", "start"), DEC_CASES)
def test_decomposition_bound_is_below_the_exact_optimum_and_the_plan_is_valid(rows, cols, labels, n, start):
    ws = grid_workspace(rows, cols, labels=labels)
    f = _goal_formula(labels, n)
    names = [f"r{i}" for i in range(n)]
    exact = Planner(ws, names, f, engine="explicit").plan(start)
    planner = Planner(ws, names, f, engine="decompose", cpsat_time_limit_s=60)
    plan = planner.plan(start)
    _check(planner, plan)
    assert plan.stats["lower_bound"] <= exact.cost <= plan.cost
    if plan.stats["optimal"]:
        assert plan.cost == exact.cost


def test_decomposition_plan_and_bound_on_a_shuttle():
    """Home and goal columns of an open 3 x 4 room: the pair shuttles in lockstep, 6 moves a lap; the bound
    is 2 M = 2 * 3 (closed form). On Spot's generalized Büchi automaton (one state, a mark per goal) the
    lap starts at once: exact engine, decomposition and bound all 6. The state-based automaton, read from
    the start at home, needs one move of prefix before a product lasso's accepting cycle (7); with the
    run over passes of the same lap, 6 in every engine."""
    labels = {"c11": "b", "c21": "b", "c14": "g", "c24": "g"}
    ws = grid_workspace(3, 4, labels=labels)
    f = _goal_formula(labels, 2)
    exact = Planner(ws, ["a", "b"], f, engine="explicit").plan(("c11", "c21"))
    plan = Planner(ws, ["a", "b"], f, engine="decompose").plan(("c11", "c21"))
    assert exact.cost == 6.0 and plan.cost == exact.cost
    assert plan.stats["lower_bound"] == 6.0 and plan.stats["gap"] == 0.0 and plan.stats["optimal"]
    assert len(plan.team_suffix) == 6  # the lockstep lap
    # the state-based automaton, read from the start at home, needs one pass of the lap before its run is
    # periodic: the decomposition keeps its lasso and runs the automaton over passes (lasso_run), 6, gap 0
    # (as a product lasso it was 7, gap 1/6)
    planner = Planner(ws, ["a", "b"], f, engine="decompose", generalized=False)
    sba = planner.plan(("c11", "c21"))
    _check(planner, sba)
    assert sba.cost == 6.0 and sba.stats["gap"] == 0.0 and sba.automaton_laps
    # the exact engines' product optimum on that automaton (``laps = 0``); their lap search (the default)
    # starts the lap at once, the first pass of the run in ``automaton_laps``
    product = PlanningConfig(laps=0)
    assert Planner(ws, ["a", "b"], f, engine="explicit", generalized=False, config=product).plan(
        ("c11", "c21")).cost == 7.0
    assert Planner(ws, ["a", "b"], f, engine="explicit", generalized=False).plan(("c11", "c21")).cost == 6.0


def test_decomposition_refuses_other_formulas_and_auto_falls_back_to_cpsat():
    ws = grid_workspace(10, 10, labels={"c1_1": "b", "c1_2": "b", "c10_10": "g", "c10_9": "g"})
    with pytest.raises(PlanningError, match="decomposition engine needs"):
        Planner(ws, ["a", "b"], "G F b_1 & F G g_2", engine="decompose")
    big = [f"r{i}" for i in range(5)]
    assert Planner(ws, big, "G F b_1 & G (b_1 -> F g_2)").engine_used == "cpsat"
    home = " & ".join(f"b_{i}" for i in range(1, 6))
    ws2 = grid_workspace(10, 10, labels={f"c1_{j}": "b" for j in range(1, 6)} | {f"c10_{j}": "g" for j in range(1, 6)})
    assert Planner(ws2, big, f"G F ({home}) & G F ({home.replace('b', 'g')})").engine_used == "decompose"
