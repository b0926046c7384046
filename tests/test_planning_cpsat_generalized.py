"""The CP-SAT engine on Spot's generalized Büchi automaton (TGBA, marks on edges): the same optimum as the
exact engines for GF-goal formulas and their equivalent forms, one robot and coupled teams.

A state-based automaton counts ``GF a & GF b & GF c``'s goals in a fixed order, so its optimum depends on
the automaton (6 vs 7–9 in ``test_planning_objective``). With marks, the CP-SAT lasso model requires, for
every mark, a cycle step whose chosen edge carries it; its cost must equal the exact engines' (dense,
explicit) and, where a brute force over *team* lassos is cheap (no automaton, the independent evaluator),
that optimum. Every plan is checked by the evaluator, Spot's own word check, S3 moves, the automaton run
and (teams) collisions and swaps.
"""

from __future__ import annotations

import pytest
from test_planning_objective import (
    GRID3,
    GRID4,
    TEAM3,
    TEAM3_WS,
    THREE_GOALS,
    _check_spec_plan,
    brute_force_lasso,
)
from test_planning_scale import _check

from hiercon_mj.planning import Planner, build_s3, grid_workspace
from hiercon_mj.planning.config import PlanningConfig
from hiercon_mj.planning.scale import guard_cubes, solve_cpsat
from hiercon_mj.spec.automaton import automaton_from_hoa

_BRUTE: dict = {}


def _brute(grid, formula, start, beta, max_len) -> float:
    key = (tuple(sorted(grid["labels"].items())), grid["rows"], grid["cols"], formula, start, beta)
    if key not in _BRUTE:
        planner = Planner(grid_workspace(**grid), [f"r{i}" for i in range(len(start))], formula,
                          config=PlanningConfig(beta=beta))
        _BRUTE[key] = brute_force_lasso(planner, start, max_len=max_len)
    return _BRUTE[key]


def _cpsat_vs_exact(ws, names, f, start, *, det=False, beta=1.0) -> float:
    """CP-SAT's plan on the TGBA (validated, proved optimal) equals dense and explicit; returns its cost."""
    cfg = PlanningConfig(beta=beta)
    planner = Planner(ws, names, f, engine="cpsat", deterministic=det, config=cfg, cpsat_time_limit_s=60)
    assert planner.automaton.generalized and planner.automaton.num_sets >= 2, f
    plan = planner.plan(start)
    _check_spec_plan(planner, plan)
    if len(names) > 1:
        _check(planner, plan)
    assert plan.stats["engine"] == "cpsat" and plan.stats["optimal"], (f, det)
    assert plan.stats["lower_bound"] == pytest.approx(plan.cost) and plan.stats["gap"] == 0.0
    for engine in ("dense", "explicit"):
        exact = Planner(ws, names, f, engine=engine, deterministic=det, config=cfg).plan(start)
        assert plan.cost == pytest.approx(exact.cost), (f, det, engine)
    return plan.cost


@pytest.mark.parametrize(("start", "beta"), [(("c21",), 1.0), (("c12",), 2.0), (("c23",), 0.5)])
@pytest.mark.slow
def test_three_goals_equivalent_formulas_one_robot(start, beta):
    """Every equivalent form of GF a & GF b & GF c (one-state TGBAs and a nondeterministic 3-state one with
    4 marks), deterministic or not: CP-SAT = dense = explicit = the brute-force physical optimum."""
    expected = _brute(GRID3, THREE_GOALS[0], start, beta, 7)
    ws = grid_workspace(**GRID3)
    for f in THREE_GOALS:
        for det in (False, True):
            assert _cpsat_vs_exact(ws, ["r"], f, start, det=det, beta=beta) == pytest.approx(expected), (f, det)


@pytest.mark.slow
def test_three_goals_closed_form_and_the_state_based_cpsat_overestimate():
    """c21 c11 c12 c13 c23 c22 (6 moves) meets a, c, b: CP-SAT on the TGBA finds 6 (closed form); on the
    state-based automaton with product lassos only (``laps = 0``) it keeps that automaton's product
    optimum (as the exact engines do), above 6; its lap tracks (default) reach 6 as the lap search does."""
    ws = grid_workspace(**GRID3)
    f = THREE_GOALS[0]
    plan = Planner(ws, ["r"], f, engine="cpsat").plan(("c21",))
    assert plan.cost == 6.0 and plan.team_prefix == [] and len(plan.team_suffix) == 6
    for det in (False, True):
        for laps in (0, "auto"):
            cfg = PlanningConfig(laps=laps)
            old = Planner(ws, ["r"], f, engine="cpsat", generalized=False, deterministic=det, cpsat_time_limit_s=60,
                          config=cfg)
            assert not old.automaton.generalized
            sba = old.plan(("c21",))
            _check_spec_plan(old, sba)
            exact = Planner(ws, ["r"], f, engine="dense", generalized=False, deterministic=det, config=cfg).plan(
                ("c21",))
            assert sba.cost == exact.cost and sba.stats["optimal"]
            assert sba.cost > 6.0 if laps == 0 else sba.cost == 6.0


@pytest.mark.slow
def test_four_goals_equivalent_formulas_one_robot():
    start = ("c12",)
    expected = _brute(GRID4, "G F a & G F b & G F c & G F d", start, 1.0, 8)
    ws = grid_workspace(**GRID4)
    for f in ("G F a & G F b & G F c & G F d", "G F (d & X F (c & X F (b & X F a)))",
              "G F a & G (F b & F c & F d) & (F G e | G F ! e)"):
        assert _cpsat_vs_exact(ws, ["r"], f, start) == expected, f


def test_shuttle_starts_its_lap_at_once():
    """Home <-> goal on a 1 x 4 corridor from home: 6 on the TGBA (closed form); the state-based automaton,
    read from the start, needs one move more (7) with product lassos only (``laps = 0``), in CP-SAT as in
    the exact engines; its lap tracks (default) start the lap at once (6)."""
    ws = grid_workspace(1, 4, labels={"c11": "b", "c14": "g"})
    f = "G F b & G F g"
    assert _cpsat_vs_exact(ws, ["r"], f, ("c11",)) == 6.0
    product = PlanningConfig(laps=0)
    assert Planner(ws, ["r"], f, engine="cpsat", generalized=False, config=product).plan(("c11",)).cost == 7.0
    assert Planner(ws, ["r"], f, engine="cpsat", generalized=False).plan(("c11",)).cost == 6.0


@pytest.mark.slow
def test_team_of_two_coupled_three_goals():
    """Two robots, three coupled goals in three equivalent forms: CP-SAT = exact engines = brute force."""
    start = ("c21", "c12")
    expected = _brute(TEAM3_WS, TEAM3[0], start, 1.0, 6)
    ws = grid_workspace(**TEAM3_WS)
    for f in TEAM3:
        for det in (False, True):
            assert _cpsat_vs_exact(ws, ["r1", "r2"], f, start, det=det) == expected, (f, det)


TEAM_OF_3 = dict(rows=2, cols=3, labels={"c11": "a", "c13": "b", "c23": "c"})
TEAM_OF_3_FORMULAS = [
    "G F (a_1 & b_2) & G F (b_1 & c_3) & G F (c_1 & a_2)",
    "G F ((a_1 & b_2) & X F ((b_1 & c_3) & X F (c_1 & a_2)))",
    "G ((F (a_1 & b_2)) & F (b_1 & c_3) & F (c_1 & a_2))",
]


def test_team_of_three_coupled_goals():
    """Three robots on 2 x 3 (collisions and swaps forbidden), three coupled goals: CP-SAT equals the
    exact engines for every equivalent form (brute force over 3-robot walks is too slow here)."""
    ws = grid_workspace(**TEAM_OF_3)
    start = ("c12", "c21", "c22")
    costs = {f: _cpsat_vs_exact(ws, ["r1", "r2", "r3"], f, start) for f in TEAM_OF_3_FORMULAS}
    assert len(set(costs.values())) == 1, costs


def test_parallel_edges_with_different_marks_stay_distinct_choices():
    """A hand-written TGBA with two parallel a-edges, one per mark: the cycle needs two a-steps (a stay in
    the a-cell: 2), as the exact engines find; marks that one edge covers are not split (1)."""
    head = ('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "a"\nacc-name: generalized-Buchi 2\n'
            "Acceptance: 2 Inf(0)&Inf(1)\nproperties: trans-labels explicit-labels trans-acc\n--BODY--\nState: 0\n")
    split = automaton_from_hoa(head + "[0] 0 {0}\n[0] 0 {1}\n[!0] 0\n--END--\n", generalized=True)
    assert sorted(m for *_, m in guard_cubes(split)) == [0, 1, 2]
    covered = automaton_from_hoa(head + "[0] 0 {0}\n[0] 0 {0 1}\n[!0] 0\n--END--\n", generalized=True)
    ws = grid_workspace(1, 3, labels={"c11": "a"})
    for aut, cost in ((split, 3.0), (covered, 2.0)):  # one move to c11, then the cycle
        plans = [Planner(ws, ["r"], aut, engine=e, cpsat_time_limit_s=60).plan(("c12",))
                 for e in ("cpsat", "dense", "explicit")]
        assert [p.cost for p in plans] == [cost] * 3
        assert aut.accepting_cycle(plans[0].automaton_suffix, plans[0].word.cycle)


def test_no_marks_accepts_every_cycle_and_the_auto_engine_keeps_the_tgba():
    """A TGBA with acceptance ``t`` (a HOA file for ``G !d``: no marks) plans the cheapest safe cycle; a
    large team on ``auto`` hands the TGBA (not a state-based automaton) to CP-SAT."""
    ws = grid_workspace(1, 3, labels={"c12": "d"})
    aut = automaton_from_hoa('HOA: v1\nStates: 1\nStart: 0\nAP: 1 "d"\nAcceptance: 0 t\n--BODY--\nState: 0\n'
                             "[!0] 0\n--END--\n", generalized=True)
    assert aut.generalized and aut.num_sets == 0
    sol = solve_cpsat(build_s3(ws), aut, ("c11",), aut.step({aut.initial}, frozenset()), time_limit_s=30)
    assert sol.cost == 1.0 and sol.optimal  # stay in c11
    big = grid_workspace(10, 10, labels={"c1_1": "a", "c10_10": "b", "c1_10": "c"})
    planner = Planner(big, [f"r{i}" for i in range(6)], "G F a_1 & G F b_2 & G F c_3", s3=build_s3(big))
    assert planner.engine_used == "cpsat" and planner.automaton.generalized and planner.automaton.num_sets == 3
