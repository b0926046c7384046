"""The spec's optimum (prefix may enter the cycle anywhere) and 0 m stays as real edges, in every engine.

Oracle: a brute-force search over *team* lassos (no automaton, no product): every walk of the team
transition system from the start (itertools over S3 successors, collisions and swaps excluded here) that
closes a loop, each split into prefix and cycle, cost from the cells' centres, kept if the independent
evaluator (no Spot) says the lasso word satisfies the formula. Its minimum does not depend on any
automaton, so equivalent formulas must get the same optimum from the planner.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hiercon_mj.errors import PlanningError
from hiercon_mj.planning import Planner, grid_workspace
from hiercon_mj.planning.config import PlanningConfig
from hiercon_mj.spec import evaluate

ENGINES = ("dense", "explicit", "tensor")


def brute_force_lasso(planner: Planner, start, *, max_len: int) -> float:
    """min over team lassos (u, v) with |u| + |v| <= max_len and u·v^ω ⊨ φ of cost(u) + β·cost(v)."""
    s3 = planner.s3
    cfg = planner.config
    R = len(start)
    formula = planner.formula_text

    def val(cells):
        props = set()
        for i, c in enumerate(cells):
            lab = s3.nodes[c]["label"]
            if lab:
                props |= {lab, f"{lab}_{i + 1}"}
        return frozenset(props)

    def moves(cells):
        for dst in itertools.product(*(list(s3.successors(c)) for c in cells)):
            if R > 1 and cfg.forbid_collisions and len(set(dst)) < R:
                continue
            if R > 1 and cfg.forbid_swaps and any(
                cells[i] == dst[j] and cells[j] == dst[i] and cells[i] != cells[j]
                for i, j in itertools.combinations(range(R), 2)
            ):
                continue
            yield dst

    def step_cost(a, b):
        if cfg.cost == "moves":
            return 1.0
        centre = s3.nodes
        return sum(float(np.linalg.norm(centre[x]["center"] - centre[y]["center"])) for x, y in zip(a, b, strict=True))

    candidates = []
    walks = [[tuple(start)]]
    for _ in range(max_len):
        nxt = []
        for w in walks:
            for d in moves(w[-1]):
                w2 = [*w, d]
                nxt.append(w2)
                for k in range(len(w)):
                    if w[k] == d:  # closes a loop: prefix w[:k], cycle w[k:]
                        costs = [step_cost(a, b) for a, b in itertools.pairwise(w2)]
                        c = sum(costs[:k]) + cfg.beta * sum(costs[k:])
                        candidates.append((c, tuple(w[:k]), tuple(w[k:])))
        walks = nxt
    candidates.sort(key=lambda x: x[0])
    seen = {}
    for c, u, v in candidates:
        key = (tuple(val(x) for x in u), tuple(val(x) for x in v))
        if key not in seen:
            seen[key] = evaluate(formula, list(key[0]), list(key[1]))
        if seen[key]:
            return c
    return np.inf


def _check_plan(planner: Planner, plan) -> None:
    assert evaluate(planner.formula_text, plan.word.prefix, plan.word.cycle)
    run = [*plan.team_prefix, *plan.team_suffix, plan.team_suffix[0]]
    for a, b in itertools.pairwise(run):
        for x, y in zip(a, b, strict=True):
            assert planner.s3.has_edge(x, y)
    assert any(planner.automaton.accepting(q) for q in plan.automaton_suffix)
    qs = [*plan.automaton_prefix, *plan.automaton_suffix, plan.automaton_suffix[0]]
    for k, (c, q) in enumerate(zip(run[1:], qs[1:], strict=True)):
        assert q in planner.automaton.successors(qs[k], planner.valuation(c))


# -- 1. stays ---------------------------------------------------------------------------------------------
STAY_WS = dict(rows=1, cols=3, labels={"c11": "a", "c13": "b"})
STAY_F = "G F (a & X a) & G F b"  # reading a twice in a row needs a stay in c11


@pytest.mark.parametrize("engine", ["dense", "explicit"])
def test_distance_cost_keeps_stays_as_edges(engine):
    ws = grid_workspace(**STAY_WS)
    planner = Planner(ws, ["r"], STAY_F, config=PlanningConfig(cost="distance"), engine=engine)
    plan = planner.plan(("c12",))
    _check_plan(planner, plan)
    # closed form: the closed walk c12 -> c11 -> c11 (stay, 0 m) -> c12 -> c13 -> c12, four moves of 0.25 m
    assert plan.cost == pytest.approx(4 * 0.25)
    assert plan.cost == pytest.approx(brute_force_lasso(planner, ("c12",), max_len=6))
    assert ("c11",) in [c for c, n in itertools.pairwise(plan.team_suffix + plan.team_suffix[:1]) if c == n]


@pytest.mark.parametrize("engine", ENGINES)
def test_stay_needed_in_moves_mode(engine):
    ws = grid_workspace(**STAY_WS)
    planner = Planner(ws, ["r"], STAY_F, engine=engine)
    plan = planner.plan(("c12",))
    _check_plan(planner, plan)
    assert plan.cost == 5.0  # the four moves of the closed walk c12 c11 c12 c13 c12, plus the stay in c11
    assert plan.cost == brute_force_lasso(planner, ("c12",), max_len=6)


def test_team_stay_in_metres_counts_product_states_like_moves_mode():
    """A whole-team stay costs 0 m; the explicit product must hold the same states as in moves mode."""
    ws = grid_workspace(1, 3, labels={"c11": "a", "c13": "b"})
    f = "G F (a_1 & X a_1) & G F b_2"
    start = ("c11", "c13")
    by_cost = {}
    for cost in ("moves", "distance"):
        planner = Planner(ws, ["r1", "r2"], f, config=PlanningConfig(cost=cost), engine="explicit")
        plan = planner.plan(start)
        _check_plan(planner, plan)
        by_cost[cost] = plan
        assert plan.cost == pytest.approx(brute_force_lasso(planner, start, max_len=4))
    assert by_cost["distance"].cost == 0.0  # both robots stay where the formula holds forever
    assert by_cost["distance"].stats["product_states"] == by_cost["moves"].stats["product_states"]
    dense = Planner(ws, ["r1", "r2"], f, config=PlanningConfig(cost="distance"), engine="dense").plan(start)
    assert dense.cost == 0.0
    assert dense.stats["product_states"] == by_cost["moves"].stats["product_states"]


# -- 2. equivalent formulas, the spec's optimum ------------------------------------------------------------
GRID = dict(rows=2, cols=3, labels={"c11": "a", "c23": "b", "c13": "c"})
EQUIVALENT = [
    ("G F a & G F b", "G F (a & X F b)"),
    ("G F a & G F b", "G F (b & F a)"),
    ("! F G ! a", "G F a"),
    ("G (a -> F b) & G F a", "G F a & G F b & G (a -> F b)"),
]


@pytest.mark.parametrize(("f1", "f2"), EQUIVALENT)
@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("beta", [1.0, 2.0])
def test_equivalent_formulas_have_equal_optimal_costs(f1, f2, engine, beta):
    ws = grid_workspace(**GRID)
    start = ("c21",)
    cfg = PlanningConfig(beta=beta)
    costs = []
    for f, det in ((f1, False), (f1, True), (f2, False), (f2, True)):
        planner = Planner(ws, ["r"], f, config=cfg, engine=engine, deterministic=det)
        plan = planner.plan(start)
        _check_plan(planner, plan)
        costs.append(plan.cost)
    expected = brute_force_lasso(Planner(ws, ["r"], f1, config=cfg), start, max_len=7)
    assert costs == [expected] * 4


TEAM_WS = dict(rows=2, cols=2, labels={"c11": "a", "c22": "b"})
TEAM_START = ("c12", "c21")
TEAM_PAIR = ("G F (a_1 & b_2) & G F (b_1 & a_2)", "G F ((a_1 & b_2) & X F (b_1 & a_2))")


@pytest.fixture(scope="module")
def team_brute_force():
    return brute_force_lasso(Planner(grid_workspace(**TEAM_WS), ["r1", "r2"], TEAM_PAIR[0]), TEAM_START, max_len=6)


@pytest.mark.parametrize("engine", ENGINES)
def test_three_goals_a_known_limit_of_product_lassos(engine):
    """Spot's automata for three GF goals count the goals in a fixed order; the team's cheapest lasso here
    (c21 c11 c12 c13 c23 c22, 6 moves) meets them in another order, and a product cycle would need it
    twice. The product optimum is then above the team-lasso optimum and differs between equivalent forms:
    what is asserted is what holds, valid plans never below the brute-force team optimum."""
    ws = grid_workspace(**GRID)
    start = ("c21",)
    team_optimum = brute_force_lasso(Planner(ws, ["r"], "G F a & G F b & G F c"), start, max_len=7)
    assert team_optimum == 6.0
    for f, det in (("G F a & G F b & G F c", False), ("G F a & G F b & G F c", True),
                   ("G F (a & F (b & F c))", False)):
        planner = Planner(ws, ["r"], f, engine=engine, deterministic=det)
        plan = planner.plan(start)
        _check_plan(planner, plan)
        assert team_optimum <= plan.cost <= 2 * team_optimum


@pytest.mark.parametrize("engine", ENGINES)
def test_team_equivalent_formulas(engine, team_brute_force):
    ws = grid_workspace(**TEAM_WS)
    start, pair = TEAM_START, TEAM_PAIR
    costs = []
    for f in pair:
        for det in (False, True):
            planner = Planner(ws, ["r1", "r2"], f, engine=engine, deterministic=det)
            plan = planner.plan(start)
            _check_plan(planner, plan)
            costs.append(plan.cost)
    assert costs == [team_brute_force] * 4


@pytest.mark.parametrize("engine", ENGINES)
def test_anchor_objective_stays_selectable_and_is_never_cheaper(engine):
    """The literature's objective depends on the automaton: here it differs between two equivalent forms."""
    ws = grid_workspace(4, 5, labels={"c11": "a", "c45": "b"})
    start = ("c21",)
    anchor = {}
    for f, det in (("G F a & G F b", False), ("G F a & G F b", True), ("G F (a & X F b)", False)):
        lasso = Planner(ws, ["r"], f, engine=engine, deterministic=det).plan(start)
        planner = Planner(ws, ["r"], f, engine=engine, deterministic=det, config=PlanningConfig(objective="anchor"))
        plan = planner.plan(start)
        assert planner.automaton.accepting(plan.automaton_suffix[0])  # the cycle starts at its anchor
        assert lasso.cost <= plan.cost
        assert lasso.cost == 14.0  # c21 lies on a shortest c11 -> c45 path: the cycle c11 <-> c45, 7 each way
        anchor[(f, det)] = plan.cost
    assert len(set(anchor.values())) > 1  # the anchor optimum is a property of the automaton
    assert anchor[("G F a & G F b", False)] == 27.0 and anchor[("G F a & G F b", True)] == 22.0  # the issue's


def test_unknown_objective_is_named():
    from hiercon_mj.planning.search import ProductProblem

    planner = Planner(grid_workspace(1, 2), ["r"], "true")
    with pytest.raises(ValueError, match=r"objective.*'best'"):
        ProductProblem(planner.team, np.zeros((1, 1, 1), bool), np.ones(1, bool), beta=1, cost="moves",
                       objective="best")


def test_no_plan_is_still_an_error_under_both_objectives():
    ws = grid_workspace(1, 3, labels={"c11": "a", "c13": "b"})
    for obj in ("lasso", "anchor"):
        with pytest.raises(PlanningError, match="cannot satisfy"):
            Planner(ws, ["r"], "G a & F b", config=PlanningConfig(objective=obj)).plan(("c11",))
