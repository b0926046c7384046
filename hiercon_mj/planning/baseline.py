"""The thesis-style planner, kept as the benchmark's baseline and as a slow cross-check.

As in thesis ch. 5/7: translate with Spot, build the *whole* product of S3 (or the team product) with the
automaton as a ``networkx.DiGraph`` (guards tested per edge with the valuation's BDD cube), then
``networkx`` shortest paths: from the initial states to each accepting state, and from each accepting
state's successors back to it. It minimises the same objective as :mod:`hiercon_mj.planning.search`
(``d(init, a) + β · cyc(a)``, unit moves), so its cost must equal ours.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import networkx as nx
import numpy as np

from hiercon_mj.planning.team import following_cycles, robot_ap
from hiercon_mj.spec.automaton import BuchiAutomaton, translate


def team_valuation(s3: nx.DiGraph, cells: Sequence[str]) -> frozenset[str]:
    """Robot-indexed and team-level propositions of a team configuration (same naming as TeamSystem)."""
    props: set[str] = set()
    for i, c in enumerate(cells):
        lab = s3.nodes[c].get("label")
        if lab is not None:
            props.update((lab, robot_ap(lab, i + 1)))
    return frozenset(props)


def team_moves(s3: nx.DiGraph, cells: tuple[str, ...], *, collisions: bool, swaps: bool) -> list[tuple[str, ...]]:
    """Allowed synchronous moves of a team configuration (itertools over each robot's S3 successors)."""
    out = []
    index = {c: i for i, c in enumerate(s3.nodes)}
    for dst in itertools.product(*(list(s3.successors(c)) for c in cells)):
        if collisions and len(set(dst)) < len(dst):
            continue
        if swaps and following_cycles(np.array([[index[c] for c in cells]]), np.array([[index[c] for c in dst]]))[0]:
            continue
        out.append(dst)
    return out


def full_product(
    s3: nx.DiGraph, aut: BuchiAutomaton, num_robots: int, *, collisions: bool = True, swaps: bool = True
) -> nx.DiGraph:
    """Every product state ``((cells...), q)`` and edge, as a ``networkx.DiGraph`` (no reachability pruning)."""
    g = nx.DiGraph()
    configs = [
        c for c in itertools.product(s3.nodes, repeat=num_robots) if not collisions or len(set(c)) == len(c)
    ]
    for c in configs:
        for c2 in team_moves(s3, c, collisions=collisions and num_robots > 1, swaps=swaps and num_robots > 1):
            val = team_valuation(s3, c2)
            for q in range(aut.num_states):
                for q2 in aut.successors(q, val):
                    g.add_edge((c, q), (c2, q2))
    return g


def baseline_plan(
    s3: nx.DiGraph, formula: str, start: Sequence[str], *, deterministic: bool = False, beta: float = 1.0,
    collisions: bool = True, swaps: bool = True,
) -> tuple[float, list, list]:
    """Optimal lasso the thesis way. Returns ``(cost, prefix, cycle)`` of product states; cost inf if none."""
    aut = translate(formula, deterministic=deterministic)
    start = tuple(start)
    g = full_product(s3, aut, len(start), collisions=collisions, swaps=swaps)
    init = [(start, q) for q in aut.successors(aut.initial, team_valuation(s3, start))]
    g.add_node("init")
    for p in init:
        g.add_edge("init", p)
    dist, paths = nx.single_source_dijkstra(g, "init")
    best = (float("inf"), [], [])
    for node, d in sorted(dist.items(), key=lambda kv: (kv[1], str(kv[0]))):
        if node == "init" or not aut.accepting(node[1]):
            continue
        d = d - 1  # the edge from the virtual init node
        if d + beta >= best[0]:
            break
        for s in g.successors(node):
            try:
                back = nx.shortest_path(g, s, node)
            except nx.NetworkXNoPath:
                continue
            total = d + beta * len(back)
            if total < best[0]:
                best = (total, paths[node][1:-1], [node, *back[:-1]] if s != node else [node])
    return best
