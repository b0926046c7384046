"""Optimality and soundness of the lasso search.

* brute force: on tiny instances, enumerate every simple path from the initial states to an accepting
  product state and every simple cycle through it (networkx enumerations on a product built here, with
  guards evaluated by the independent evaluator), and compare the minimum with every engine;
* property tests (hypothesis + Spot's randltl): every returned plan satisfies the formula (independent
  evaluator); when no plan is returned, Spot's emptiness check on the product of the automaton with the
  team transition system agrees.
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest
import spot
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hiercon_mj.errors import PlanningError
from hiercon_mj.planning import Planner, build_s3, grid_workspace
from hiercon_mj.planning.config import PlanningConfig
from hiercon_mj.spec import evaluate

ENGINES = ("dense", "explicit", "tensor")


def _product_here(planner: Planner, start):
    """Product graph built independently: itertools moves, guards through the evaluator on the letter."""
    s3, aut = planner.s3, planner.automaton
    R = len(start)
    cfg = planner.config
    d = aut.aut.get_dict()
    guards = {q: [(spot.bdd_to_formula(e.cond, d), e.dst) for e in aut.aut.out(q)] for q in range(aut.num_states)}

    def val(cells):
        props = set()
        for i, c in enumerate(cells):
            lab = s3.nodes[c]["label"]
            if lab:
                props |= {lab, f"{lab}_{i + 1}"}
        return frozenset(props)

    def succ_q(q, letter):
        return sorted({dst for g, dst in guards[q] if evaluate(g, [], [letter])})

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

    def cost(a, b):
        if cfg.cost == "moves":
            return 1.0
        return sum(
            float(np.linalg.norm(s3.nodes[x]["center"] - s3.nodes[y]["center"])) for x, y in zip(a, b, strict=True)
        )

    g = nx.DiGraph()
    init = [(tuple(start), q) for q in succ_q(aut.initial, val(start))]
    todo = list(init)
    seen = set(init)
    g.add_nodes_from(init)
    while todo:
        cells, q = todo.pop()
        for dst in moves(cells):
            for q2 in succ_q(q, val(dst)):
                node = (dst, q2)
                g.add_edge((cells, q), node, w=cost(cells, dst))
                if node not in seen:
                    seen.add(node)
                    todo.append(node)
    return g, init


def brute_force_cost(planner: Planner, start) -> float:
    """The planner's objective by enumeration on a product built here (no shortest-path algorithm).

    ``anchor``: min over accepting a, simple paths init → a and simple cycles through a of prefix + β·cycle.
    ``lasso``: min over entries x, accepting a, simple paths init → x, x → a and a → x of
    prefix + β·(x → a → x) (for x = a: the cheapest simple cycle through a).
    """
    g, init = _product_here(planner, start)
    beta = planner.config.beta
    acc = [n for n in g if planner.automaton.accepting(n[1])]

    def wsum(path):
        return sum(g.edges[u, v]["w"] for u, v in itertools.pairwise(path))

    def least_path(s, t):
        if s == t:
            return 0.0
        return min((wsum(p) for p in nx.all_simple_paths(g, s, t)), default=np.inf)

    cycles_through: dict = {n: [] for n in g}
    for cyc in nx.simple_cycles(g):
        c = sum(g.edges[u, v]["w"] for u, v in zip(cyc, [*cyc[1:], cyc[0]], strict=False))
        for n in cyc:
            cycles_through[n].append(c)
    best = np.inf
    if planner.config.objective == "anchor":
        for a in acc:
            if not cycles_through[a]:
                continue
            cyc = min(cycles_through[a])
            for s in init:
                best = min(best, least_path(s, a) + beta * cyc)
        return best
    d0 = {x: min(least_path(s, x) for s in init) for x in g}
    for x in g:
        if not np.isfinite(d0[x]):
            continue
        for a in acc:
            loop = min(cycles_through[a], default=np.inf) if a == x else least_path(x, a) + least_path(a, x)
            best = min(best, d0[x] + beta * loop)
    return best


def _check_plan(planner: Planner, plan, formula: str) -> None:
    assert evaluate(formula, plan.word.prefix, plan.word.cycle), (formula, plan.team_prefix, plan.team_suffix)
    # the run only uses S3 transitions, the word is the run's valuations, automaton states follow the run
    run = [*plan.team_prefix, *plan.team_suffix, plan.team_suffix[0]]
    for a, b in itertools.pairwise(run):
        for x, y in zip(a, b, strict=True):
            assert planner.s3.has_edge(x, y)
    assert [planner.valuation(c) for c in plan.team_suffix] == plan.word.cycle
    if planner.config.objective == "anchor":
        assert planner.automaton.accepting(plan.automaton_suffix[0])
    else:
        assert planner.automaton.accepting_cycle(plan.automaton_suffix, plan.word.cycle)
    # the automaton's run: prefix, the suffix's first passes (automaton_laps, the lap search), periodic pass
    passes = [*plan.automaton_laps, plan.automaton_suffix]
    run = [*plan.team_prefix, *plan.team_suffix * len(passes), plan.team_suffix[0]]
    qs = [*plan.automaton_prefix, *itertools.chain(*passes), plan.automaton_suffix[0]]
    for k, (c, q) in enumerate(zip(run[1:], qs[1:], strict=True)):
        assert q in planner.automaton.successors(qs[k], planner.valuation(c))


TINY = [
    (1, 3, {"c11": "a", "c13": "b"}),
    (2, 2, {"c11": "a", "c22": "b"}),
    (2, 3, {"c11": "a", "c23": "b", "c12": "c"}),
]
FORMULAS_1 = ["G F a & G F b", "G F a & G(a -> X(!a U b))", "F G b", "G(a -> X !a) & G F a", "a U b & G F a"]
FORMULAS_2 = ["G F (a_1 & b_2) & G F (b_1 & a_2)", "G F a_1 & G F b_2 & G !(a_1 & b_2)", "G F b & F G !a_2"]


# The tensor engine is for unit moves only, so it is not paired with metre costs.
ENGINE_COSTS = [
    (engine, beta, cost)
    for engine in ENGINES
    for beta, cost in [(1.0, "moves"), (2.5, "moves"), (0.5, "distance")]
    if not (engine == "tensor" and cost != "moves")
]


@pytest.mark.parametrize("objective", ["lasso", "anchor"])
@pytest.mark.parametrize(("engine", "beta", "cost"), ENGINE_COSTS)
@pytest.mark.parametrize(("rows", "cols", "labels"), TINY)
@pytest.mark.parametrize("formula", FORMULAS_1)
def test_single_robot_optimal_against_brute_force(engine, rows, cols, labels, formula, beta, cost, objective):
    ws = grid_workspace(rows, cols, labels=labels)
    # the oracle's product, and its product lassos (laps = 0: no lap search; test_planning_objective.py
    # checks the lap search against team lassos)
    cfg = PlanningConfig(beta=beta, cost=cost, objective=objective, laps=0)
    planner = Planner(ws, ["r"], formula, config=cfg, engine=engine, generalized=False)
    start = ("c12",)
    expected = brute_force_cost(planner, start)
    if not np.isfinite(expected):
        with pytest.raises(PlanningError):
            planner.plan(start)
        return
    plan = planner.plan(start)
    _check_plan(planner, plan, formula)
    assert plan.cost == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("formula", FORMULAS_2)
@pytest.mark.parametrize("swaps", [True, False])
@pytest.mark.parametrize("objective", ["lasso", "anchor"])
def test_two_robots_optimal_against_brute_force(engine, formula, swaps, objective):
    ws = grid_workspace(1, 3, labels={"c11": "a", "c13": "b"})
    cfg = PlanningConfig(forbid_swaps=swaps, check_transitions=False, objective=objective, laps=0)
    planner = Planner(ws, ["r1", "r2"], formula, config=cfg, engine=engine, generalized=False)
    start = ("c12", "c13")
    expected = brute_force_cost(planner, start)
    if not np.isfinite(expected):
        with pytest.raises(PlanningError):
            planner.plan(start)
        return
    plan = planner.plan(start)
    _check_plan(planner, plan, formula)
    assert plan.cost == pytest.approx(expected)


def _spot_product_empty(planner: Planner, start) -> bool:
    """Spot's emptiness check on (Büchi automaton) × (team transition system as an automaton)."""
    aut = planner.automaton
    team = planner.team
    ts = spot.make_twa_graph(aut.aut.get_dict())
    for ap in aut.aps:
        ts.register_ap(ap)
    valid = [int(t) for t in np.flatnonzero(team.valid)]
    idx = {t: k + 1 for k, t in enumerate(valid)}
    ts.new_states(len(valid) + 1)
    ts.set_init_state(0)

    def cube(t):
        return aut.cube(team.valuations[team.valuation_ids[t]])

    t0 = team.encode(start)
    ts.new_edge(0, idx[t0], cube(t0))
    for t in valid:
        for t2 in team.moves_from(t):
            ts.new_edge(idx[t], idx[t2], cube(t2))
    ts.set_acceptance(0, spot.acc_code("t"))
    return bool(spot.product(aut.aut, ts).is_empty())


@st.composite
def _instance(draw):
    rows = draw(st.integers(1, 3))
    cols = draw(st.integers(2, 3))
    names = [f"c{i}{j}" for i in range(1, rows + 1) for j in range(1, cols + 1)]
    robots = draw(st.integers(1, 2))
    labels = {}
    for lab in ("a", "b"):
        labels.update({c: lab for c in draw(st.lists(st.sampled_from(names), min_size=1, max_size=2, unique=True))
                       if c not in labels})
    starts = draw(st.lists(st.sampled_from(names), min_size=robots, max_size=robots, unique=True))
    seed = draw(st.integers(0, 10_000))
    return rows, cols, labels, robots, tuple(starts), seed


def _random_formula(aps, seed):
    return str(next(iter(spot.randltl(aps, 1, seed=seed, tree_size=10))))


@settings(max_examples=50, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(_instance())
@pytest.mark.slow
def test_random_formulas_plans_satisfy_or_spot_agrees_empty(inst):
    rows, cols, labels, robots, starts, seed = inst
    ws = grid_workspace(rows, cols, labels=labels)
    present = sorted(set(labels.values()))
    aps = present if robots == 1 else [f"{lab}_{i}" for lab in present for i in range(1, robots + 1)]
    formula = _random_formula(aps, seed)
    planner = Planner(ws, [f"r{i}" for i in range(robots)], formula, config=PlanningConfig(check_transitions=False))
    try:
        plan = planner.plan(starts)
    except PlanningError:
        assert _spot_product_empty(planner, starts), formula
        return
    assert not _spot_product_empty(planner, starts)
    _check_plan(planner, plan, formula)
    # every engine finds the same optimum
    for engine in ENGINES:
        other = Planner(ws, [f"r{i}" for i in range(robots)], formula, s3=planner.s3, engine=engine)
        assert other.plan(starts).cost == pytest.approx(plan.cost)


@pytest.mark.parametrize(
    ("rows", "cols", "labels", "starts"),
    [
        (3, 3, {"c11": "b", "c12": "b", "c21": "b", "c33": "g", "c32": "g", "c23": "g"}, ("c13", "c22", "c31")),
        (2, 3, {"c11": "b", "c12": "b", "c21": "b", "c22": "b", "c13": "g", "c23": "g"}, ("c11", "c12", "c22", "c23")),
    ],
)
def test_engines_agree_on_larger_teams_with_swaps_and_edge_counts(rows, cols, labels, starts):
    """3 and 4 robots (4: swaps of two disjoint pairs at once exercise the inclusion–exclusion)."""
    ws = grid_workspace(rows, cols, labels=labels)
    s3 = build_s3(ws)
    n = len(starts)
    names = [f"r{i}" for i in range(n)]
    if n == 3:
        f = "G F (b_1 & b_2 & b_3) & G F (g_1 & g_2 & g_3)"
    else:
        f = "G F (g_1 & g_4) & G F (g_2 & g_3) & G F (b_1 & b_2 & b_3 & b_4)"
    plans = {e: Planner(ws, names, f, s3=s3, engine=e).plan(starts) for e in ENGINES[1:]}
    assert plans["explicit"].cost == plans["tensor"].cost
    assert plans["explicit"].stats["product_states"] == plans["tensor"].stats["product_states"]
    assert plans["explicit"].stats["product_edges"] == plans["tensor"].stats["product_edges"]
    planner = Planner(ws, names, f, s3=s3)
    for p in plans.values():
        _check_plan(planner, p, f)
    # tensor one-move images equal the explicit enumeration, swaps of disjoint pairs included
    from hiercon_mj.planning.search import TensorMoves

    team = planner.team
    mv = TensorMoves(team)
    rng = np.random.default_rng(0)
    for t in rng.choice(np.flatnonzero(team.valid), size=10, replace=False):
        X = np.zeros(team.T, dtype=bool)
        X[t] = True
        img = np.flatnonzero(mv.image(X.reshape(team.shape)).reshape(-1))
        assert sorted(img) == sorted(set(team.moves_from(int(t))))
        pre = np.flatnonzero(mv.preimage(X.reshape(team.shape)).reshape(-1))
        assert sorted(pre) == sorted(set(team.moves_to(int(t))))


@pytest.mark.slow
def test_swaps_forbidden_collisions_allowed_uses_a_correct_engine():
    ws = grid_workspace(1, 3, labels={"c11": "a", "c13": "b"})
    cfg = PlanningConfig(forbid_collisions=False, forbid_swaps=True, laps=0)
    f = "G F (a_1 & b_2) & G F (b_1 & a_2)"
    start = ("c12", "c12")
    for engine in ("auto", "explicit", "dense"):
        planner = Planner(ws, ["r1", "r2"], f, config=cfg, engine=engine, generalized=False)
        plan = planner.plan(start)
        _check_plan(planner, plan, f)
        assert plan.cost == pytest.approx(brute_force_cost(planner, start))
    with pytest.raises(ValueError, match="forbid_collisions"):
        Planner(ws, ["r1", "r2"], f, config=cfg, engine="tensor").plan(start)
