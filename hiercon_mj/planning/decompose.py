"""Teams at scale by decomposing the formula: joint goals visited forever, forbidden cells avoided.

For formulas of the class ::

    φ = G !d_1 & ... & G !d_m  &  GF γ_1 & ... & GF γ_K,     γ_k = (l_k)_1 & (l_k)_2 & ... & (l_k)_N

(every robot in an ``l_k`` cell at the same time, for each goal k; ``d`` labels never entered by any
robot), a lasso ``u v^ω`` satisfies φ iff no configuration has a robot on a ``d`` cell and each goal
holds at some configuration of the cycle. No automaton product is needed:

* **Plan (upper bound).** A cycle through goal configurations ``X_1 → X_2 → ... → X_1`` built leg by leg:
  each leg is a multi-robot path problem (collisions, swaps and rotation cycles excluded, stays allowed) from one
  configuration to *any* configuration with every robot in the next goal's cells, solved with CP-SAT at
  the least makespan it finds (horizons from the leg's lower bound upward); the way back from the last
  goal to ``X_1`` is the first legs reversed when S3 is symmetric. The prefix is the leg from the start to
  the first goal, or empty when the start already meets it.
* **Lower bound (valid for every plan).** Any cycle holds configurations ``X ⊨ γ_a`` and ``Y ⊨ γ_b``; each
  robot walks from its cell in X to its cell in Y (distinct cells), so going there and back takes at least
  ``2 M`` moves with ``M`` the bottleneck matching distance between the two label areas (robots →
  distinct cells, in S3 without the ``d`` cells; threshold + bipartite matching, exact). With the start
  s: ``cost >= max(2 β M, min(1, β) · B(s) + β M)`` where ``B(s)`` is the bottleneck assignment of the
  start cells to the nearest goal area (K = 1: ``cost >= β · 1`` and the prefix bound).

The plan's automaton states come from the lasso's own small product with the Büchi automaton (so the
plan is checked against Spot's automaton too); :func:`solve_decomposed` raises when the formula is not of
the class, and the caller falls back to another engine.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Sequence

import networkx as nx
import numpy as np
import spot
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching

from hiercon_mj.errors import NoPlanError, PlanningError
from hiercon_mj.planning.budget import CpsatBudget
from hiercon_mj.planning.scale import add_cycle_exclusion

_INDEXED = re.compile(r"^(?P<label>[a-z][a-z0-9]*)_(?P<index>[0-9]+)$")


@dataclasses.dataclass
class GoalFormula:
    """The class of the module doc: ``goals`` (one label per goal k, all robots), ``forbidden`` labels."""

    goals: tuple[str, ...]
    forbidden: tuple[str, ...]


def match_goal_formula(formula: spot.formula, num_robots: int) -> GoalFormula | None:
    """The goals and forbidden labels of ``formula`` if it is of the class, else ``None``."""
    parts = list(formula) if formula.kind() == spot.op_And else [formula]
    bodies = []
    for p in parts:  # G(a & F b) is G a & G F b: distribute G over a conjunction
        if p.kind() != spot.op_G:
            return None
        bodies.extend(list(p[0]) if p[0].kind() == spot.op_And else [p[0]])
    goals, forbidden = [], []
    for body in bodies:
        if body.kind() == spot.op_F:
            inner = body[0]
            lits = list(inner) if inner.kind() == spot.op_And else [inner]
            labels = set()
            robots = set()
            for lit in lits:
                m = _INDEXED.match(lit.ap_name()) if lit.kind() == spot.op_ap else None
                if m is None:
                    return None
                labels.add(m.group("label"))
                robots.add(int(m.group("index")))
            if len(labels) != 1 or robots != set(range(1, num_robots + 1)):
                return None
            goals.append(labels.pop())
        elif body.kind() == spot.op_Not and body[0].kind() == spot.op_ap and not _INDEXED.match(body[0].ap_name()):
            forbidden.append(body[0].ap_name())
        else:
            return None
    if not goals:
        return None
    return GoalFormula(tuple(goals), tuple(forbidden))


@dataclasses.dataclass
class DecomposedPlan:
    """A lasso of team configurations (cell names per robot) with its certificate [moves]."""

    prefix: list[tuple[str, ...]]
    cycle: list[tuple[str, ...]]
    cost: float
    lower_bound: float
    legs_ms: float
    #: CP-SAT deterministic time of the legs; the wall-clock safety stop fired
    deterministic_time: float = 0.0
    wall_stopped: bool = False


def _bottleneck(dist: np.ndarray, rows: Sequence[int], cols: Sequence[int], need: int) -> float:
    """Least τ such that ``need`` rows can be matched to distinct cols with ``dist[row, col] <= τ``."""
    sub = dist[np.ix_(list(rows), list(cols))]
    values = np.unique(sub[np.isfinite(sub)])
    lo, hi = 0, len(values) - 1
    if hi < 0:
        return math.inf

    def ok(tau: float) -> bool:
        m = maximum_bipartite_matching(csr_matrix(sub <= tau), perm_type="column")
        return int((m >= 0).sum()) >= need

    if not ok(values[hi]):
        return math.inf
    while lo < hi:
        mid = (lo + hi) // 2
        if ok(values[mid]):
            hi = mid
        else:
            lo = mid + 1
    return float(values[lo])


def _leg(
    succ: list[list[int]], dist: np.ndarray, start: Sequence[int], goals: Sequence[set[int]], *, t_min: int,
    t_max: int, forbid_swaps: bool, budget: CpsatBudget,
) -> list[tuple[int, ...]] | None:
    """Configurations from ``start`` to one with robot r in ``goals[r]``, least makespan found in
    ``t_min .. t_max`` (CP-SAT feasibility per makespan; collisions, swaps and rotation cycles excluded),
    within ``budget`` (deterministic time, shared by all legs)."""
    from ortools.sat.python import cp_model

    R = len(start)
    n = len(succ)
    to_goal = [dist[:, sorted(g)].min(axis=1) if g else np.full(n, np.inf) for g in goals]
    for T in range(t_min, t_max + 1):
        if budget.spent():
            return None
        model = cp_model.CpModel()
        X = []
        for r in range(R):
            rows = []
            for t in range(T + 1):
                dom = np.flatnonzero((dist[start[r]] <= t) & (to_goal[r] <= T - t))
                row = {int(c): model.NewBoolVar("") for c in dom}
                if not row:
                    break
                model.AddExactlyOne(row.values())
                rows.append(row)
            X.append(rows)
        if any(len(rows) < T + 1 for rows in X):
            continue
        for r in range(R):
            for t in range(T):
                a, b = X[r][t], X[r][t + 1]
                for c, v in a.items():
                    model.AddBoolOr([v.Not(), *[b[c2] for c2 in succ[c] if c2 in b]])
        for t in range(T + 1):
            occ: dict[int, list] = {}
            for r in range(R):
                for c, v in X[r][t].items():
                    occ.setdefault(c, []).append(v)
            for vs in occ.values():
                if len(vs) > 1:
                    model.AddAtMostOne(vs)
        if forbid_swaps:
            add_cycle_exclusion(model, X, succ, steps=T)
        solver, st = budget.solve(model)
        if st in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            return [tuple(next(c for c, v in X[r][t].items() if solver.Value(v)) for r in range(R))
                    for t in range(T + 1)]
        if st != cp_model.INFEASIBLE:
            return None
    return None


def solve_decomposed(
    s3: nx.DiGraph, goal: GoalFormula, start: Sequence[str], *, beta: float = 1.0, forbid_swaps: bool = True,
    time_limit_s: float = 10.0, gap_goal: float = 0.0, wall_stop_s: float | None = None,
) -> DecomposedPlan:
    """A lasso for a formula of the class (module doc) with a lower bound valid for every plan.

    Lasso shapes are tried in turn (a prefix to each goal first, the way back the way there reversed; then
    the start on the cycle); the search stops early once ``cost <= (1 + gap_goal) · lower bound``.
    ``time_limit_s`` is the budget of all legs in CP-SAT deterministic time (about seconds on CP-SAT's
    reference machine, :mod:`~hiercon_mj.planning.budget`), so the plan does not depend on the machine;
    ``wall_stop_s`` the wall-clock safety stop [s] (``DecomposedPlan.wall_stopped`` when it fired).

    Raises:
        PlanningError: a goal area with fewer cells than robots, a start on a forbidden cell, or no leg
            found within the time limit.
    """
    import time

    t0 = time.perf_counter()
    budget = CpsatBudget(time_limit_s, wall_stop_s=wall_stop_s)
    cells = list(s3.nodes)
    index = {c: i for i, c in enumerate(cells)}
    label_of = [s3.nodes[c].get("label") for c in cells]
    banned = {i for i, lab in enumerate(label_of) if lab in goal.forbidden}
    R = len(start)
    s = [index[c] for c in start]
    if banned & set(s):
        raise PlanningError(f"start cells {list(start)} include a forbidden cell ({', '.join(goal.forbidden)})")
    g = nx.DiGraph()
    g.add_nodes_from(i for i in range(len(cells)) if i not in banned)
    g.add_edges_from((index[u], index[v]) for u, v in s3.edges if index[u] not in banned and index[v] not in banned)
    succ = [sorted(g.successors(i)) if i in g else [] for i in range(len(cells))]
    n = len(cells)
    dist = np.full((n, n), np.inf)
    for i, dd in nx.all_pairs_shortest_path_length(g):
        for j, k in dd.items():
            dist[i, j] = k
    areas = [{i for i, lab in enumerate(label_of) if lab == lab_k and i not in banned} for lab_k in goal.goals]
    for lab_k, area in zip(goal.goals, areas, strict=True):
        if len(area) < R:
            raise PlanningError(f"goal area {lab_k!r} has {len(area)} cells for {R} robots")
    m_beta = min(1.0, beta)
    K = len(areas)
    # lower bound
    reach_first = [_bottleneck(dist, s, sorted(a), R) for a in areas]
    symmetric = all(s3.has_edge(v, u) for u, v in s3.edges)
    if K >= 2:
        M = min(_bottleneck(dist, sorted(a), sorted(b), R) for a, b in itertools.combinations(areas, 2))
        lower = max(2 * beta * M, m_beta * min(reach_first) + beta * M)
        if symmetric:  # plans reverse in time: p + c >= max over the goal areas of B(s, area) + M
            lower = max(lower, m_beta * (max(reach_first) + M))
    else:
        lower = m_beta * reach_first[0] + beta * 1.0
    best: DecomposedPlan | None = None

    def consider(prefix: list[tuple[int, ...]], cycle: list[tuple[int, ...]]) -> None:
        nonlocal best
        if len(cycle) > 1 and cycle[-1] == cycle[0]:
            cycle = cycle[:-1]
        cost = len(prefix) + beta * len(cycle)
        if best is None or cost < best.cost:
            best = DecomposedPlan([tuple(cells[c] for c in x) for x in prefix],
                                  [tuple(cells[c] for c in x) for x in cycle], cost, lower, 0.0)

    def good_enough() -> bool:
        return best is not None and best.cost <= lower * (1 + gap_goal) + 1e-9

    for order in itertools.permutations(range(K)):
        if budget.spent() or good_enough():
            break
        in_first = all(c in areas[order[0]] for c in s)
        prefix: list[tuple[int, ...]] = []
        here = tuple(s)
        if not in_first:
            leg = _leg(succ, dist, here, [areas[order[0]]] * R, t_min=int(reach_first[order[0]]), t_max=4 * n,
                       forbid_swaps=forbid_swaps, budget=budget)
            if leg is None:
                continue
            prefix, here = leg[:-1], leg[-1]
        cycle: list[tuple[int, ...]] = [here]
        ok = True
        for k in (*order[1:], order[0]) if K > 1 else ():
            if k == order[0] and symmetric and K == 2:
                cycle = cycle + cycle[-2:0:-1]  # back along the same way (S3 symmetric): X ... Y ... X
                break
            t_lb = int(_bottleneck(dist, list(cycle[-1]), sorted(areas[k]), R)) if k != order[0] else 1
            if k == order[0]:  # back to the cycle's first configuration, each robot to its own cell
                t_cfg = int(max(dist[a, b] for a, b in zip(cycle[-1], cycle[0], strict=True)))
                leg = _leg(succ, dist, cycle[-1], [{c} for c in cycle[0]], t_min=max(1, t_cfg), t_max=t_cfg + 4 * R,
                           forbid_swaps=forbid_swaps, budget=budget)
            else:
                leg = _leg(succ, dist, cycle[-1], [areas[k]] * R, t_min=t_lb, t_max=4 * n, forbid_swaps=forbid_swaps,
                           budget=budget)
            if leg is None:
                ok = False
                break
            cycle = cycle + leg[1:]
        if not ok:
            continue
        if K == 1:
            cycle = [here]  # stay: the goal holds at every configuration of the cycle
        consider(prefix, cycle)
    # the start on the cycle: s -> goal areas in order -> back to s (each robot to its own cell)
    if K >= 2:
        for order in itertools.permutations(range(K)):
            if good_enough():
                break
            cycle = [tuple(s)]
            for k in order:
                t_lb = int(_bottleneck(dist, list(cycle[-1]), sorted(areas[k]), R))
                leg = _leg(succ, dist, cycle[-1], [areas[k]] * R, t_min=t_lb, t_max=4 * n,
                           forbid_swaps=forbid_swaps, budget=budget)
                if leg is None:
                    break
                cycle = cycle + leg[1:]
            else:
                t_cfg = int(max(dist[a, b] for a, b in zip(cycle[-1], s, strict=True)))
                back = _leg(succ, dist, cycle[-1], [{c} for c in s], t_min=max(1, t_cfg), t_max=t_cfg + 4 * R,
                            forbid_swaps=forbid_swaps, budget=budget)
                if back is not None:
                    consider([], cycle + back[1:])
    if best is None:
        why = "its wall-clock safety stop fired" if budget.wall_stopped else f"{time_limit_s:g} deterministic s"
        raise NoPlanError(f"the decomposition found no plan within {why} (lower bound {lower:g})")
    best.legs_ms = (time.perf_counter() - t0) * 1e3
    best.deterministic_time, best.wall_stopped = budget.used, budget.wall_stopped
    return best



def lasso_run(
    automaton: object, valuation: object, prefix: list[tuple[str, ...]], cycle: list[tuple[str, ...]],
    initial_states: set[int],
) -> tuple[list[int], list[list[int]], list[int]]:
    """An accepting run of ``automaton`` along the team lasso ``prefix · cycle^ω``, in the fewest passes.

    The run reads the prefix, then passes of the cycle (each from the state after its first configuration
    to the state after the next pass's first configuration) until it repeats one pass forever that meets
    the acceptance condition (state-based: an accepting state; generalized: every mark on its edges), as
    in :mod:`hiercon_mj.planning.laps`: the team lasso is not changed, so its cost is ``len(prefix) + β ·
    len(cycle)``. Breadth first over the passes: the first periodic pass reachable, at most ``Q - 1``
    passes before it (a state repeated at two pass starts can be cut).

    Args:
        initial_states: automaton states after reading the first configuration (``prefix[0]``, or
            ``cycle[0]`` with no prefix).

    Returns:
        ``(prefix states, pass states, cycle states)``: after reading each prefix configuration; for each
        pass before the periodic one, the states after each cycle configuration; those of the periodic pass.

    Raises:
        PlanningError: the automaton accepts no run along the lasso (the lasso violates the formula).
    """
    aut = automaton
    Q = aut.num_states  # type: ignore[attr-defined]
    generalized = getattr(aut, "generalized", False)
    full = aut.full_mask if generalized else 1  # type: ignore[attr-defined]
    vals = [valuation(c) for c in [*prefix, *cycle]]  # type: ignore[operator]
    P, C = len(prefix), len(cycle)

    def moves(q: int, val: object) -> list[tuple[int, int]]:
        """``(q2, marks)`` of the edges from ``q`` reading ``val`` (state-based: mark 1 on an accepting q2)."""
        if generalized:
            return [(q2, m) for q2 in aut.successors(q, val)  # type: ignore[attr-defined]
                    for m in aut.edge_marks(q, val, q2)]  # type: ignore[attr-defined]
        return [(q2, int(aut.accepting(q2))) for q2 in aut.successors(q, val)]  # type: ignore[attr-defined]

    # the prefix: state sets after each configuration, with a parent per state
    layer: dict[int, int | None] = {q: None for q in sorted(initial_states)}
    layers = [layer]
    for i in range(1, P + 1):  # position P is cycle[0]
        nxt: dict[int, int | None] = {}
        for q in layer:
            for q2, _ in moves(q, vals[i]):
                nxt.setdefault(q2, q)
        layers.append(nxt)
        layer = nxt

    def one_pass(q: int) -> dict[tuple[int, int], list[int]]:
        """(end state, marks) -> the states after cycle[0 .. C-1] of one pass from ``q`` (first found)."""
        cur: dict[tuple[int, int], list[int]] = {(q, 0): [q]}
        for k in range(1, C + 1):
            val = vals[P + k % C]
            nxt: dict[tuple[int, int], list[int]] = {}
            for (s, M), states in cur.items():
                for s2, m in moves(s, val):
                    nxt.setdefault((s2, M | m), [*states, s2] if k < C else states)
            cur = nxt
        return cur

    passes = {q: one_pass(q) for q in range(Q)}
    periodic = {q for q in range(Q) if (q, full) in passes[q]}
    # breadth first over pass starts from the states after the prefix
    parent: dict[int, int | None] = {q: None for q in layers[P]}
    frontier, goal = list(layers[P]), None
    while frontier and goal is None:
        goal = next((q for q in frontier if q in periodic), None)
        if goal is None:
            nxt_f = []
            for q in frontier:
                for e, _ in passes[q]:
                    if e not in parent:
                        parent[e] = q
                        nxt_f.append(e)
            frontier = nxt_f
    if goal is None:
        raise PlanningError("the automaton accepts no run along the decomposed lasso (it violates the formula)")
    chain = [goal]
    while parent[chain[-1]] is not None:
        chain.append(parent[chain[-1]])  # type: ignore[arg-type]
    chain.reverse()
    laps = [next(st for (e, _), st in passes[q].items() if e == q2) for q, q2 in itertools.pairwise(chain)]
    cyc = passes[goal][(goal, full)]
    pre = [chain[0]]
    for i in range(P, 0, -1):
        pre.append(layers[i][pre[-1]])  # type: ignore[arg-type]
    pre = pre[::-1][:-1] if P else []
    return [int(q) for q in pre], [[int(q) for q in st] for st in laps], [int(q) for q in cyc]
