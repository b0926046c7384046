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
import spot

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
    assert planner.automaton.accepting_cycle(plan.automaton_suffix, plan.word.cycle)
    # the automaton's run: prefix, the first passes of the suffix (automaton_laps), then the periodic pass
    passes = [*plan.automaton_laps, plan.automaton_suffix]
    run = [*plan.team_prefix, *plan.team_suffix * len(passes), plan.team_suffix[0]]
    qs = [*plan.automaton_prefix, *itertools.chain(*passes), plan.automaton_suffix[0]]
    assert all(len(p) == len(plan.team_suffix) for p in passes)
    if not plan.team_prefix:
        assert qs[0] in planner.initial_automaton_states(run[0])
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


def spot_accepts(formula: str, prefix, cycle) -> bool:
    """Spot's own check that the lasso word is in the language of ``formula`` and not of its negation
    (a fresh translation and Spot's product with the word's automaton; no code of the project's)."""
    import spot

    f = spot.formula(formula)
    aps = sorted(str(a) for a in spot.atomic_prop_collect(f))

    def letter(val):
        return " & ".join(a if a in val else f"!{a}" for a in aps) if aps else "1"

    text = "; ".join([*(letter(v) for v in prefix), "cycle{" + "; ".join(letter(v) for v in cycle) + "}"])
    word = spot.parse_word(text).as_automaton()
    return bool(spot.translate(f).intersects(word)) and not spot.translate(spot.formula.Not(f)).intersects(word)


# -- 3. three or more GF goals: the generalized Büchi product ---------------------------------------------
#: Equivalent to ``G F a & G F b & G F c`` (Spot confirms), written so that Spot's automata differ: the
#: state-based ones count the goals in different orders, the last is a nondeterministic 3-state TGBA.
THREE_GOALS = [
    "G F a & G F b & G F c",
    "G F (a & X F (b & X F c))",
    "G F (c & X F (a & X F b))",
    "G (F a & F b & F c)",
    "G F a & G F b & G F c & (F G e | G F ! e)",
]
GRID3 = dict(rows=2, cols=3, labels={"c11": "a", "c23": "b", "c13": "c", "c22": "e"})
GRID4 = dict(rows=2, cols=4, labels={"c11": "a", "c24": "b", "c14": "c", "c21": "d", "c13": "e"})


@pytest.fixture(scope="module")
def goal_optima():
    """Brute-force physical-lasso optima (independent evaluator), per (grid, formula, start, beta)."""
    cache: dict = {}

    def get(grid, formula, start, beta, max_len):
        key = (id(grid), formula, start, beta)
        if key not in cache:
            planner = Planner(grid_workspace(**grid), ["r" + str(i) for i in range(len(start))], formula,
                              config=PlanningConfig(beta=beta))
            cache[key] = brute_force_lasso(planner, start, max_len=max_len)
        return cache[key]

    return get


def _check_spec_plan(planner: Planner, plan) -> None:
    _check_plan(planner, plan)
    assert spot_accepts(planner.formula_text, plan.word.prefix, plan.word.cycle)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize(("start", "beta"), [(("c21",), 1.0), (("c12",), 2.0), (("c23",), 0.5)])
@pytest.mark.slow
def test_three_goals_equivalent_formulas_reach_the_physical_optimum(engine, start, beta, goal_optima):
    """Every equivalent form, deterministic or not, gives the brute-force physical-lasso optimum (the
    state-based product gave 7–9 where the optimum is 6, and differed between the forms)."""
    expected = goal_optima(GRID3, THREE_GOALS[0], start, beta, 7)
    ws = grid_workspace(**GRID3)
    for f in THREE_GOALS:
        for det in (False, True):
            planner = Planner(ws, ["r"], f, engine=engine, deterministic=det, config=PlanningConfig(beta=beta))
            assert planner.automaton.generalized and planner.automaton.num_sets >= 3
            plan = planner.plan(start)
            _check_spec_plan(planner, plan)
            assert plan.cost == pytest.approx(expected), (f, det)


def test_three_goals_closed_form_and_the_state_based_overestimate():
    """c21 c11 c12 c13 c23 c22 (6 moves) meets a, c, b; a state-based automaton counting a, b, c needs two
    laps of some product cycle: its optimum is above 6 (a known property of the literature's product)."""
    ws = grid_workspace(**GRID3)
    f = THREE_GOALS[0]
    plan = Planner(ws, ["r"], f).plan(("c21",))
    assert plan.cost == 6.0 and plan.team_prefix == [] and len(plan.team_suffix) == 6
    old = Planner(ws, ["r"], f, generalized=False, config=PlanningConfig(laps=0)).plan(("c21",))
    assert old.cost > 6.0
    # the lap search finds the optimum with the state-based automaton too: its run counts the goals over
    # two passes of the same team cycle before it repeats
    planner = Planner(ws, ["r"], f, generalized=False)
    sba = planner.plan(("c21",))
    _check_spec_plan(planner, sba)
    assert sba.cost == 6.0 and sba.automaton_laps and sba.stats["lap_search"]["improved"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.slow
def test_four_goals_equivalent_formulas(engine, goal_optima):
    start = ("c12",)
    expected = goal_optima(GRID4, "G F a & G F b & G F c & G F d", start, 1.0, 8)
    ws = grid_workspace(**GRID4)
    for f in ("G F a & G F b & G F c & G F d", "G F (d & X F (c & X F (b & X F a)))",
              "G F a & G (F b & F c & F d) & (F G e | G F ! e)"):
        for det in (False, True):
            planner = Planner(ws, ["r"], f, engine=engine, deterministic=det)
            plan = planner.plan(start)
            _check_spec_plan(planner, plan)
            assert plan.cost == expected, (f, det)


@pytest.mark.parametrize("engine", ENGINES)
def test_start_in_the_right_automaton_state(engine):
    """A robot at home shuttling home <-> goal on a 1 x 4 corridor: the lap c11 c12 c13 c14 c13 c12 is 6
    moves and starts at once (closed form); the state-based automaton, read from the start, needed one more
    move (7)."""
    ws = grid_workspace(1, 4, labels={"c11": "b", "c14": "g"})
    f = "G F b & G F g"
    planner = Planner(ws, ["r"], f, engine=engine)
    plan = planner.plan(("c11",))
    _check_spec_plan(planner, plan)
    assert plan.cost == 6.0 and plan.team_prefix == []
    assert plan.cost == brute_force_lasso(planner, ("c11",), max_len=7)
    assert Planner(ws, ["r"], f, engine=engine, generalized=False, config=PlanningConfig(laps=0)).plan(
        ("c11",)).cost == 7.0
    assert Planner(ws, ["r"], f, engine=engine, generalized=False).plan(("c11",)).cost == 6.0


TEAM3_WS = dict(rows=2, cols=2, labels={"c11": "a", "c22": "b", "c12": "c"})
TEAM3 = ["G F (a_1 & b_2) & G F (b_1 & a_2) & G F c_1",
         "G F ((a_1 & b_2) & X F ((b_1 & a_2) & X F c_1))",
         "G F (c_1 & X F ((b_1 & a_2) & X F (a_1 & b_2)))"]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.slow
def test_team_three_goals_equivalent_formulas(engine, goal_optima):
    start = ("c21", "c12")
    expected = goal_optima(TEAM3_WS, TEAM3[0], start, 1.0, 6)
    ws = grid_workspace(**TEAM3_WS)
    for f in TEAM3:
        for det in (False, True):
            planner = Planner(ws, ["r1", "r2"], f, engine=engine, deterministic=det)
            plan = planner.plan(start)
            _check_spec_plan(planner, plan)
            assert plan.cost == expected, (f, det)


def test_replanning_with_the_generalized_automaton_history():
    """The runtime tracks the planner's automaton (here the TGBA) along the run and replans from its
    states: every replan continues an accepting run and is no costlier than following the old plan."""
    ws = grid_workspace(**GRID3)
    f = THREE_GOALS[1]
    planner = Planner(ws, ["r"], f)
    plan = planner.plan(("c22",))
    run = [*plan.team_prefix, *plan.team_suffix, *plan.team_suffix]
    states = {planner.automaton.initial}
    for k, cells in enumerate(run):
        states = planner.automaton.step(states, planner.valuation(cells))
        again = planner.plan(cells, states)
        hist = [planner.valuation(c) for c in run[:k]]
        assert evaluate(f, hist + again.word.prefix, again.word.cycle)
        n_pre, n_suf = len(plan.team_prefix), len(plan.team_suffix)
        j = (k - n_pre) % n_suf
        cont = (n_pre - k) + plan.beta * n_suf if k < n_pre else (n_suf - j if j else 0) + plan.beta * n_suf
        assert again.cost <= cont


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


def _random_goal_instances(n: int):
    rng = np.random.default_rng(7)
    out = []
    for _ in range(n):
        rows, cols = int(rng.integers(2, 4)), int(rng.integers(3, 5))
        cells = [f"c{i}{j}" for i in range(1, rows + 1) for j in range(1, cols + 1)]
        picks = rng.choice(len(cells), size=4, replace=False)
        labels = {cells[picks[k]]: lab for k, lab in enumerate("abc")}
        out.append((rows, cols, labels, (cells[picks[3]],), float(rng.choice([0.5, 1.0, 2.0, 3.0]))))
    return out


@pytest.mark.parametrize(("rows", "cols", "labels", "start", "beta"), _random_goal_instances(12))
def test_bounded_engines_agree_with_the_unbounded_dense_search(rows, cols, labels, start, beta):
    """The explicit and tensor engines prune candidates with a visit-order lower bound; the dense engine
    computes every entry's cycle exactly. Equal costs on random three-goal instances (an invalid bound would
    prune the optimum), each plan checked by the evaluator and Spot."""
    ws = grid_workspace(rows, cols, labels=labels)
    cfg = PlanningConfig(beta=beta)
    costs = {}
    for engine in ENGINES:
        planner = Planner(ws, ["r"], THREE_GOALS[0], engine=engine, config=cfg)
        plan = planner.plan(start)
        _check_spec_plan(planner, plan)
        costs[engine] = plan.cost
    assert costs["explicit"] == pytest.approx(costs["dense"]) and costs["tensor"] == pytest.approx(costs["dense"])


@pytest.mark.parametrize("formula", [THREE_GOALS[0], THREE_GOALS[4], "G F a & G F b & G F c & G F d"])
def test_visit_order_bound_is_below_every_closed_walk(formula):
    """The pruning bound against exact cycles computed here: a product built from S3 moves and the
    automaton's edges (networkx), breadth-first search over (state, marks collected) from every entry."""
    import networkx as nx

    from hiercon_mj.planning.search import _visit_order_bound

    labels = {"c11": "a", "c24": "b", "c14": "c", "c21": "d", "c13": "e"}
    ws = grid_workspace(2, 4, labels=labels)
    planner = Planner(ws, ["r"], formula)
    aut, team = planner.automaton, planner.team
    K, full = aut.num_sets, aut.full_mask
    nodes = [(int(t), q) for t in np.flatnonzero(team.valid) for q in range(aut.num_states)]
    succ = {}
    for t, q in nodes:
        out = []
        for t2 in team.moves_from(t):
            val = team.valuations[team.valuation_ids[t2]]
            out += [((int(t2), q2), m) for q2 in aut.successors(q, val) for m in aut.edge_marks(q, val, q2)]
        succ[(t, q)] = out
    g = nx.DiGraph([(v, w) for v in nodes for w, _ in succ[v]])
    g.add_nodes_from(nodes)
    heads = [{w for v in nodes for w, m in succ[v] if (m >> i) & 1} for i in range(K)]
    index = {v: k for k, v in enumerate(nodes)}
    to = np.full((K, len(nodes)), np.inf)
    frm = np.full((K, len(nodes)), np.inf)
    for i in range(K):
        for v, d in nx.multi_source_dijkstra_path_length(g.reverse(), heads[i]).items():
            to[i, index[v]] = d
        for v, d in nx.multi_source_dijkstra_path_length(g, heads[i]).items():
            frm[i, index[v]] = d
    H = np.array([[v in heads[i] for v in nodes] for i in range(K)])
    bound = _visit_order_bound(to, frm, H)
    tight = 0
    for x in nodes:
        dist, frontier, k, cyc = {(x, 0)}, [(x, 0)], 0, np.inf
        while frontier and not np.isfinite(cyc):
            k += 1
            nxt = []
            for v, M in frontier:
                for w, m in succ[v]:
                    if (w, M | m) == (x, full):
                        cyc = k
                    elif (w, M | m) not in dist:
                        dist.add((w, M | m))
                        nxt.append((w, M | m))
            frontier = nxt
        assert bound[index[x]] <= cyc, (x, bound[index[x]], cyc)
        tight += bool(bound[index[x]] == cyc)
    assert tight > 0


@pytest.mark.parametrize("engine", ENGINES)
def test_a_transient_part_of_the_run_is_walked_on_the_cycle(engine):
    """``F a & GF b`` with β = 0.5 on a 1 x 4 corridor from c12: the physical optimum is the lap c12 c11
    c12 c13 c14 c13 from the start (6 moves · 0.5 = 3), its first a met on the way. A product lasso needs
    the automaton state after a on every lap, so the walk to c11 counts as prefix: 1 + 3 = 4 (``laps =
    0``, the literature's product). The lap search plans the team lasso at 3 with the first pass's
    automaton states in ``automaton_laps``."""
    ws = grid_workspace(1, 4, labels={"c11": "a", "c14": "b"})
    oracle = Planner(ws, ["r"], "F a & G F b", config=PlanningConfig(beta=0.5))
    assert brute_force_lasso(oracle, ("c12",), max_len=7) == 3.0
    product = Planner(ws, ["r"], "F a & G F b", engine=engine, config=PlanningConfig(beta=0.5, laps=0))
    assert product.plan(("c12",)).cost == 4.0
    for laps in (1, 2, "auto"):
        planner = Planner(ws, ["r"], "F a & G F b", engine=engine, config=PlanningConfig(beta=0.5, laps=laps))
        plan = planner.plan(("c12",))
        _check_spec_plan(planner, plan)
        assert plan.cost == 3.0 and plan.team_prefix == [] and len(plan.automaton_laps) == 1, laps
        assert plan.prefix_cost + 0.5 * plan.suffix_cost == plan.cost


# formulas whose accepting run needs k passes of the cycle before it repeats, with their closed-form
# optimum on the corridor of the test above (β = 0.5, start c12: the lap c12 c11 c12 c13 c14 c13, cost 3)
# and the product optimum for each lap budget (reading a once more per lap costs a prefix move otherwise)
TRANSIENTS = [
    ("F a & G F b", {0: 4.0, 1: 3.0}),
    ("(!b U a) & G F b", {0: 4.0, 1: 3.0}),
    ("F G !a & G F b", {0: 2.5, 1: 2.0}),  # never a again: the lap c12 c13 c14 c13, 4 · 0.5
    ("F(a & X F a) & G F b", {0: 5.0, 1: 3.5, 2: 3.0}),
    ("F(a & X F(a & X F a)) & G F b", {0: 6.0, 1: 4.0, 2: 3.5, 3: 3.0}),
]


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize(("formula", "by_laps"), TRANSIENTS)
def test_runs_that_settle_after_k_passes(engine, formula, by_laps):
    """Each extra pass allowed removes the prefix moves the product charged; ``"auto"`` (Q - 1 passes)
    reaches the brute-force optimum over team lassos (no automaton)."""
    ws = grid_workspace(1, 4, labels={"c11": "a", "c14": "b"})
    start = ("c12",)
    optimum = brute_force_lasso(Planner(ws, ["r"], formula, config=PlanningConfig(beta=0.5)), start, max_len=8)
    assert optimum == min(by_laps.values())
    for laps, cost in [*by_laps.items(), ("auto", optimum)]:
        planner = Planner(ws, ["r"], formula, engine=engine, config=PlanningConfig(beta=0.5, laps=laps))
        plan = planner.plan(start)
        _check_spec_plan(planner, plan)
        assert plan.cost == cost, (laps, plan.cost)
        report = plan.stats["lap_search"]
        assert report["complete"] == (laps == "auto" or laps >= planner.automaton.num_states - 1)


def test_a_generalized_hoa_file_keeps_its_marks(tmp_path):
    """A TGBA written as HOA (Spot's, for GF a & GF b & GF c) plans at the physical optimum 6 of the
    closed form above, like the formula, through an experiment's ``spec.hoa_file``; the same automaton
    saved state-based (degeneralized) gets there by the lap search, and the anchor objective (the
    literature's, no lap search) plans on the file's state-based form above it."""
    from hiercon_mj.experiment import experiment_from_dict
    from hiercon_mj.runtime.setup import plan_experiment
    from hiercon_mj.spec.automaton import load_hoa, save_hoa, translate

    tgba = tmp_path / "tgba.hoa"
    save_hoa(translate(THREE_GOALS[0], generalized=True), tgba)
    sba = tmp_path / "sba.hoa"
    save_hoa(translate(THREE_GOALS[0]), sba)
    aut = load_hoa(tgba, generalized=True)
    assert aut.generalized and aut.num_sets == 3

    def plan(path, objective="lasso"):
        return plan_experiment(experiment_from_dict({
            "name": "hoa3", "workspace": {"rows": 2, "cols": 3, "labels": GRID3["labels"]},
            "spec": {"hoa_file": str(path)}, "planning": {"check_transitions": False, "objective": objective},
            "robots": [{"name": "r", "start": [0.125, 0.125]}],
        }))

    p = plan(tgba)
    assert p.cost == 6.0 and evaluate(THREE_GOALS[0], p.word.prefix, p.word.cycle), p.robots["r"].run
    assert plan(sba).cost == 6.0  # its run settles after two passes: the lap search finds the optimum
    anchor = plan(tgba, "anchor")
    assert anchor.cost > 6.0 and evaluate(THREE_GOALS[0], anchor.word.prefix, anchor.word.cycle)


def _random_instance(seed: int):
    rng = np.random.default_rng(seed)
    rows, cols = [(1, 3), (1, 4), (2, 2), (2, 3)][seed % 4]
    names = [f"c{i}{j}" for i in range(1, rows + 1) for j in range(1, cols + 1)]
    a, b = rng.choice(names, 2, replace=False)
    start = (str(rng.choice(names)),)
    formula = str(next(iter(spot.randltl(["a", "b"], 1, seed=seed, tree_size=12))))
    return grid_workspace(rows, cols, labels={str(a): "a", str(b): "b"}), start, formula, [0.5, 1.0, 2.0][seed % 3]


@pytest.mark.slow
def test_random_formulas_reach_the_team_lasso_optimum():
    """Spot's random formulas over a and b on 1 x 3 ... 2 x 3 grids: the plan (lap search on, the default)
    costs what the brute-force search over team lassos finds (no automaton), never more than the product
    lasso (laps = 0), and on several of them less (the transient parts of random formulas)."""
    improved = checked = 0
    for seed in range(150):
        ws, start, formula, beta = _random_instance(seed)
        planner = Planner(ws, ["r"], formula, config=PlanningConfig(beta=beta, check_transitions=False))
        try:
            plan = planner.plan(start)
        except PlanningError:
            continue
        _check_spec_plan(planner, plan)
        product = Planner(ws, ["r"], formula, config=PlanningConfig(beta=beta, check_transitions=False, laps=0))
        p0 = product.plan(start)
        assert plan.cost <= p0.cost + 1e-9, (seed, formula)
        improved += plan.cost < p0.cost - 1e-9
        if len(plan.team_prefix) + len(plan.team_suffix) <= 7:
            assert plan.cost == pytest.approx(brute_force_lasso(planner, start, max_len=7)), (seed, formula)
            checked += 1
    assert checked >= 80 and improved >= 8, (checked, improved)


TEAM_TRANSIENTS = [  # 2 robots on 2 x 3 (a at c11, b at c23) from c12, c22, β = 0.5: product / team lasso
    ("F a_1 & G F b_2", 1.5, 1.0),
    ("(!b_1 U a_2) & G F b_1", 2.5, 2.0),
    ("F a_1 & F a_2 & G F b_2", 5.0, 3.0),  # 5 automaton states: up to 4 passes
    ("F G !a_2 & G F a & G F b_1", 4.0, 3.0),
]


@pytest.mark.parametrize(("formula", "product_cost", "team_cost"), TEAM_TRANSIENTS)
@pytest.mark.slow
def test_team_transients_reach_the_team_lasso_optimum(formula, product_cost, team_cost):
    ws = grid_workspace(2, 3, labels={"c11": "a", "c23": "b"})
    start = ("c12", "c22")
    for engine in ENGINES:
        costs = {}
        for laps in (0, "auto"):
            planner = Planner(ws, ["r1", "r2"], formula, engine=engine, config=PlanningConfig(beta=0.5, laps=laps))
            plan = planner.plan(start)
            _check_spec_plan(planner, plan)
            costs[laps] = plan.cost
        assert costs == {0: product_cost, "auto": team_cost}, engine
    assert brute_force_lasso(planner, start, max_len=6) == team_cost


@pytest.mark.parametrize("engine", ENGINES)
def test_equivalent_transient_formulas_get_equal_costs(engine):
    """Equivalent forms of ``F a & GF b`` (Spot builds different automata for them, deterministic or not)
    plan at the same team-lasso optimum 3 of the corridor; with product lassos only (laps = 0) the form
    can matter."""
    ws = grid_workspace(1, 4, labels={"c11": "a", "c14": "b"})
    forms = ["F a & G F b", "G F b & F a", "F (a & G F b)", "(!a U a) & G F b", "F a & G F (b & (a | !a))"]
    product = set()
    for f in forms:
        for det in (False, True):
            for laps in (0, "auto"):
                planner = Planner(ws, ["r"], f, engine=engine, deterministic=det,
                                  config=PlanningConfig(beta=0.5, laps=laps))
                plan = planner.plan(("c12",))
                _check_spec_plan(planner, plan)
                if laps == "auto":
                    assert plan.cost == 3.0, (f, det)
                else:
                    product.add((planner.automaton.num_states, plan.cost))
    assert all(c >= 3.0 for _, c in product)


def test_lasso_run_keeps_the_team_lasso_and_runs_the_automaton_over_passes():
    """The decomposition engine's run of the automaton along a given team lasso: ``F a & GF b`` along the
    corridor's lap from c12 takes one pass before it is periodic (the first a is met on the lap), the
    lasso itself unchanged; with a prefix the prefix states follow; a lap without b violates the formula."""
    from hiercon_mj.planning.decompose import lasso_run

    ws = grid_workspace(1, 4, labels={"c11": "a", "c14": "b"})
    planner = Planner(ws, ["r"], "F a & G F b")
    aut = planner.automaton
    lap = [("c12",), ("c11",), ("c12",), ("c13",), ("c14",), ("c13",)]
    qp, laps, qs = lasso_run(aut, planner.valuation, [], lap, planner.initial_automaton_states(lap[0]))
    vals = [planner.valuation(c) for c in lap]
    assert qp == [] and len(laps) == 1 and len(laps[0]) == len(lap) and laps[0] != qs
    assert aut.accepting_cycle(qs, vals)
    run = [*laps[0], *qs, qs[0]]
    assert run[0] in planner.initial_automaton_states(lap[0])
    for k, q in enumerate(run[1:]):
        assert q in aut.successors(run[k], vals[(k + 1) % len(lap)])
    prefix = [("c13",)]
    qp, laps, qs = lasso_run(aut, planner.valuation, prefix, lap, planner.initial_automaton_states(prefix[0]))
    assert len(qp) == 1 and len(laps) == 1 and aut.accepting_cycle(qs, vals)
    with pytest.raises(PlanningError, match="accepts no run"):
        lasso_run(aut, planner.valuation, [], lap[:3], planner.initial_automaton_states(lap[0]))
