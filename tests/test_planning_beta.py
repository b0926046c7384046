"""β decides which lasso is optimal, in every engine and both acceptance conditions.

The objective (``hiercon_mj/planning/search.py``, module docstring, "cost = min over x of d0(x) + β · C(x)")
trades the prefix against the cycle. The instances below have two candidate lassos whose order flips at a
β computed by hand, so an engine that drops or misplaces β (``d0 + C``) picks the wrong one at a β on the
far side of the flip from 1 and reports a cost above the optimum:

* a 1 × 9 corridor, closed form: the long cycle through the start (prefix 0, cycle 12) against the short
  cycle far away (prefix 6, cycle 2): ``12 β`` vs ``6 + 2 β``, equal at β = 3/5;
* a 1 × 5 corridor, checked against the brute-force team-lasso search of ``tests/test_planning_objective.py``
  (no automaton, no product): the cycle through the start (prefix 0, cycle 4) against a short one
  (prefix 3, cycle 2): ``4 β`` vs ``3 + 2 β``, equal at β = 3/2.

Each engine is run with the lap search off (``laps = 0``: the engine's own lasso) and on (the planner's
answer), with state-based (``generalized=False``) and with generalized acceptance.
"""

from __future__ import annotations

import pytest
from test_planning_objective import brute_force_lasso

from hiercon_mj.planning import Planner, grid_workspace
from hiercon_mj.planning.config import PlanningConfig

ENGINES = ("dense", "explicit", "tensor", "decompose", "cpsat")
FORMULA = "G F a_1 & G F b_1"  # robot 1 in an a cell, in a b cell (the decomposition engine's form)

# 1 × 9: a at c11 and c18, b at c17; from c11 the long cycle c11 ↔ c17 (6 moves each way) starts at the start,
# the short one c17 ↔ c18 is six moves away.
LONG = dict(rows=1, cols=9, labels={"c11": "a", "c17": "b", "c18": "a"})
# 1 × 5: a at c11 and c15, b at c13 and c14; from c11 the cycle c11 ↔ c13 starts at the start, the short one
# c14 ↔ c15 is three moves away.
SHORT = dict(rows=1, cols=5, labels={"c11": "a", "c13": "b", "c14": "b", "c15": "a"})


def _plan(grid: dict, engine: str, beta: float, *, generalized: bool, laps: int | str):
    planner = Planner(grid_workspace(**grid), ["r"], FORMULA, engine=engine, generalized=generalized,
                      config=PlanningConfig(beta=beta, laps=laps))
    return planner, planner.plan(("c11",))


def _cells(plan) -> tuple[list[str], list[str]]:
    return [c[0] for c in plan.team_prefix], [c[0] for c in plan.team_suffix]


def _exact(engine: str, generalized: bool, laps: int | str) -> bool:
    """Whether the setting promises the team-lasso optimum: the exact engines with generalized acceptance,
    or with the lap search (state-based product lassos alone may take an extra move: ``laps`` in
    ``hiercon_mj/planning/config.py``); ``decompose`` is an upper bound with a certified gap."""
    return engine != "decompose" and (generalized or laps != 0)


def _check(plan, beta: float, optimum: float, suffix: set[str], exact: bool) -> None:
    """The cost is the objective of the lasso returned; where the setting is exact, the lasso is on β's side
    of the flip (its cycle covers ``suffix``) at cost ``optimum``, else its cost lies in [optimum, optimum + 2 β)
    (a product lasso may tie across the flip)."""
    assert plan.cost == pytest.approx(plan.prefix_cost + beta * plan.suffix_cost)
    if exact:
        assert set(_cells(plan)[1]) == suffix, (beta, _cells(plan))
        assert plan.cost == pytest.approx(optimum), (beta, _cells(plan))
    else:
        assert plan.cost >= optimum - 1e-9 and plan.cost < optimum + beta * 2, (beta, _cells(plan))


@pytest.mark.parametrize("laps", [0, "auto"])
@pytest.mark.parametrize("generalized", [False, True])
@pytest.mark.parametrize("engine", ENGINES)
def test_beta_flips_the_optimal_lasso_on_the_long_corridor(engine: str, generalized: bool, laps: int | str) -> None:
    exact = _exact(engine, generalized, laps)
    # β = 1/2 < 3/5: the long cycle, cost 12 β = 6 (the short one costs 6 + 2 β = 7)
    _, low = _plan(LONG, engine, 0.5, generalized=generalized, laps=laps)
    _check(low, 0.5, 6.0, {f"c1{j}" for j in range(1, 8)}, exact)
    if exact:
        assert (low.prefix_cost, low.suffix_cost) == (0.0, 12.0)
    # β = 2 > 3/5: the short cycle, cost 6 + 2 β = 10 (the long one costs 12 β = 24)
    _, high = _plan(LONG, engine, 2.0, generalized=generalized, laps=laps)
    _check(high, 2.0, 10.0, {"c17", "c18"}, exact)
    if exact:
        assert (high.prefix_cost, high.suffix_cost) == (6.0, 2.0)


_ORACLE: dict[float, float] = {}


def _oracle(beta: float) -> float:
    """The brute-force team-lasso optimum on SHORT from c11 (every walk of ≤ 6 moves, evaluator-checked)."""
    if beta not in _ORACLE:
        planner = Planner(grid_workspace(**SHORT), ["r"], FORMULA, config=PlanningConfig(beta=beta))
        _ORACLE[beta] = brute_force_lasso(planner, ("c11",), max_len=6)
    return _ORACLE[beta]


def test_the_short_corridor_oracle_flips_at_three_halves() -> None:
    """The oracle itself: 4 β below 3/2, 3 + 2 β above (so the instance really is β-sensitive)."""
    assert _oracle(1.0) == pytest.approx(4.0)
    assert _oracle(3.0) == pytest.approx(9.0)


@pytest.mark.parametrize("laps", [0, "auto"])
@pytest.mark.parametrize("generalized", [False, True])
@pytest.mark.parametrize("engine", ENGINES)
def test_every_engine_meets_the_brute_force_optimum_on_both_sides_of_the_flip(
    engine: str, generalized: bool, laps: int | str
) -> None:
    exact = _exact(engine, generalized, laps)
    for beta, suffix in ((1.0, {"c11", "c12", "c13"}), (3.0, {"c14", "c15"})):
        _, plan = _plan(SHORT, engine, beta, generalized=generalized, laps=laps)
        _check(plan, beta, _oracle(beta), suffix, exact)
