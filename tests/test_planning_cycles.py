"""The rotation rule: no robots follow each other around a cycle in one team move, in every engine.

Issue 24's contract study (``experiments/contract_study/ideal_300/report.md``, row ``scen-s1-0019.toml``,
P3 ``shared_cell``) found a team step in which four robots each entered the cell of the next (a 4-cycle):
lock-step execution with cell exclusion cannot run it head first, the runtime releases the wait cycle and
two robots share a cell. The rule (:mod:`hiercon_mj.planning.team`, module doc) forbids every such cycle;
swaps are the 2-cycles.

The expected numbers come from a brute force written here: the team graph built with ``itertools`` and
``networkx`` (the moves filtered by this file's own rule check, which walks the follow chains) and the
closed form of ``G F P & G F Q`` for propositional ``P``, ``Q``: a lasso ``u v^ω`` satisfies it iff its
cycle visits a ``P`` state and a ``Q`` state, so the optimum is ``min over x of d(s, x) + β · C(x)`` with
``C(x) = min over p ∈ P, q ∈ Q of min(d(x,p) + d(p,q) + d(q,x), d(x,q) + d(q,p) + d(p,x))``.
"""

from __future__ import annotations

import itertools

import networkx as nx
import numpy as np
import pytest

from hiercon_mj.planning import Planner, grid_workspace
from hiercon_mj.planning.team import TeamSystem, following_cycles

# -- the test's own rule and brute force -----------------------------------------------------------------------


def _has_cycle(src: tuple, dst: tuple) -> bool:
    """Robots following each other around a cycle: walk from each robot to the one whose cell it enters."""
    R = len(src)
    for i in range(R):
        k, steps = i, 0
        while steps <= R:
            if dst[k] == src[k] or dst[k] not in src:
                break  # k stays, or enters a free cell: the chain from i has a head
            k = src.index(dst[k])
            steps += 1
            if k == i:
                return True
    return False


def _swaps_only(src: tuple, dst: tuple) -> bool:
    return any(src[i] == dst[j] and src[j] == dst[i] and src[i] != src[j]
               for i, j in itertools.combinations(range(len(src)), 2))


def _follows(src: tuple, dst: tuple) -> bool:
    return any(dst[i] != src[i] and dst[i] in src for i in range(len(src)))


RULES = {"swaps": _swaps_only, "cycles": _has_cycle, "follow": _follows}


def _grid_moves(rows: int, cols: int) -> dict[str, list[str]]:
    """4-neighbourhood plus stays on ``c{i}{j}`` cells (what ``build_s3`` makes of an open grid)."""
    out = {}
    for i in range(1, rows + 1):
        for j in range(1, cols + 1):
            out[f"c{i}{j}"] = [f"c{i}{j}"] + [f"c{a}{b}" for a, b in ((i + 1, j), (i - 1, j), (i, j + 1), (i, j - 1))
                                              if 1 <= a <= rows and 1 <= b <= cols]
    return out


def _team_graph(nb: dict[str, list[str]], start: tuple[str, ...], rule: str) -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_node(start)
    todo = [start]
    while todo:
        s = todo.pop()
        for d in itertools.product(*(nb[c] for c in s)):
            if len(set(d)) < len(d) or RULES[rule](s, d):
                continue
            if d not in g:
                todo.append(d)
            g.add_edge(s, d)
    return g


def brute_force_gfgf(nb, start, P, Q, rule: str, beta: float = 1.0) -> float:
    """The optimum of ``G F P & G F Q`` (module doc) on the team graph under ``rule`` (inf: none)."""
    g = _team_graph(nb, tuple(start), rule)
    rev = g.reverse(copy=False)
    d0 = nx.single_source_shortest_path_length(g, tuple(start))
    Ps, Qs = [x for x in g if P(x)], [x for x in g if Q(x)]
    fwd = {y: nx.single_source_shortest_path_length(g, y) for y in Ps + Qs}
    back = {y: nx.single_source_shortest_path_length(rev, y) for y in Ps + Qs}  # back[y][x] = d(x, y)
    inf = float("inf")
    best = inf
    for x, dx in d0.items():
        C = inf
        for p in Ps:
            for q in Qs:
                a = back[p].get(x, inf) + fwd[p].get(q, inf) + fwd[q].get(x, inf)
                b = back[q].get(x, inf) + fwd[q].get(p, inf) + fwd[p].get(x, inf)
                C = min(C, a, b)
        best = min(best, dx + beta * C)
    return best


def _check(plan, nb) -> None:
    """Legal moves, no shared cell, no following cycle in any step (the lasso's closing move included)."""
    seq = [*plan.team_prefix, *plan.team_suffix, plan.team_suffix[0]]
    for a, b in itertools.pairwise(seq):
        assert all(y in nb[x] for x, y in zip(a, b, strict=True)), (a, b)
        assert len(set(b)) == len(b), b
        assert not _has_cycle(tuple(a), tuple(b)), f"following cycle in {a} -> {b}"


# -- the rule itself ----------------------------------------------------------------------------------------------


def test_following_cycles_matches_the_chain_walk_on_random_moves():
    rng = np.random.default_rng(3)
    for R in (2, 3, 4, 5):
        src = np.array([rng.choice(8, size=R, replace=False) for _ in range(400)])
        dst = np.where(rng.random((400, R)) < 0.7, np.take_along_axis(src, rng.integers(0, R, (400, R)), 1),
                       rng.integers(0, 8, (400, R)))
        got = following_cycles(src, dst)
        want = [_has_cycle(tuple(s), tuple(d)) for s, d in zip(src.tolist(), dst.tolist(), strict=True)]
        assert got.tolist() == want
        assert any(want) and not all(want)
    # the step from scen-s1-0019 (robots 1 -> 5 -> 6 -> 3 -> 1 around c21 c22 c12 c11) is one
    cells = {c: i for i, c in enumerate(["c21", "c34", "c11", "c33", "c22", "c12", "c32"])}
    a = [cells[c] for c in ("c21", "c34", "c11", "c33", "c22", "c12")]
    b = [cells[c] for c in ("c22", "c33", "c21", "c32", "c12", "c11")]
    assert following_cycles(np.array([a]), np.array([b])).tolist() == [True]
    with pytest.raises(ValueError, match=r"`src` and `dst`.*\(2, 3\)"):
        following_cycles(np.zeros((2, 3), dtype=int), np.zeros((2, 2), dtype=int))


def test_tensor_images_equal_the_explicit_moves_on_a_directed_s3():
    """The inclusion–exclusion over permutations (4 robots: 23 terms) against the explicit enumeration,
    on a random directed cell graph (a transition filter makes S3 directed)."""
    from hiercon_mj.planning.search import TensorMoves

    rng = np.random.default_rng(1)
    g = nx.DiGraph()
    for c in range(6):
        g.add_node(f"c{c}", label=None)
        g.add_edge(f"c{c}", f"c{c}")
    for a, b in itertools.permutations(range(6), 2):
        if rng.random() < 0.5:
            g.add_edge(f"c{a}", f"c{b}")
    team = TeamSystem(g, 4)
    mv = TensorMoves(team)
    assert len(mv.terms) == 23
    names = team.cells
    for t in rng.choice(np.flatnonzero(team.valid), size=25, replace=False):
        src = team.names_of(int(t))
        want = {team.encode(d) for d in itertools.product(*(list(g.successors(c)) for c in src))
                if len(set(d)) == 4 and not _has_cycle(src, d)}
        X = np.zeros(team.T, dtype=bool)
        X[t] = True
        assert set(np.flatnonzero(mv.image(X.reshape(team.shape)).reshape(-1))) == want
        pre = {team.encode(s) for s in itertools.product(*(list(g.predecessors(c)) for c in src))
               if len(set(s)) == 4 and not _has_cycle(s, src)}
        assert set(np.flatnonzero(mv.preimage(X.reshape(team.shape)).reshape(-1))) == pre
    assert names  # cells are named c0..c5


# -- every engine under the rule ------------------------------------------------------------------------------------

#: Four robots on the left 2 × 2 square of a 2 × 3 grid; P: the square rotated by one cell, Q: the start.
ROT_LABELS = {"c11": "a", "c12": "b", "c22": "c", "c21": "d"}
ROT_START = ("c11", "c12", "c22", "c21")
ROT_TURNED = ("c12", "c22", "c21", "c11")
ROT_FORMULA = "G F (b_1 & c_2 & d_3 & a_4) & G F (a_1 & b_2 & c_3 & d_4)"


def test_the_rotation_instance_needs_the_rule():
    """Without the rule the optimum (2: turn the square, turn it back) is two 4-cycles; with it 6; with no
    following at all 10 (what forbidding following altogether costs here)."""
    nb = _grid_moves(2, 3)
    costs = {r: brute_force_gfgf(nb, ROT_START, lambda x: x == ROT_TURNED, lambda x: x == ROT_START, r)
             for r in RULES}
    assert costs == {"swaps": 2.0, "cycles": 6.0, "follow": 10.0}
    # the only 1-move way from the start to the turned square is the 4-cycle itself
    assert _has_cycle(ROT_START, ROT_TURNED) and not _swaps_only(ROT_START, ROT_TURNED)


@pytest.mark.parametrize("engine", ["dense", "explicit", "tensor", "cpsat", "auto"])
def test_every_engine_plans_the_rotation_without_cycles_at_the_brute_force_cost(engine):
    nb = _grid_moves(2, 3)
    want = brute_force_gfgf(nb, ROT_START, lambda x: x == ROT_TURNED, lambda x: x == ROT_START, "cycles")
    ws = grid_workspace(2, 3, labels=ROT_LABELS)
    plan = Planner(ws, ["r1", "r2", "r3", "r4"], ROT_FORMULA, engine=engine).plan(ROT_START)
    assert plan.cost == pytest.approx(want)
    _check(plan, nb)


def test_decompose_plans_without_cycles_at_the_brute_force_cost():
    """The decomposition engine's legs (CP-SAT, :func:`~hiercon_mj.planning.scale.add_cycle_exclusion`) on a
    joint-goal formula: four robots shuttle between the left and right halves of a 2 × 4 grid."""
    labels = {"c11": "a", "c12": "a", "c21": "a", "c22": "a", "c13": "b", "c14": "b", "c23": "b", "c24": "b"}
    start = ("c12", "c22", "c11", "c21")
    a = {c for c, v in labels.items() if v == "a"}
    b = {c for c, v in labels.items() if v == "b"}
    nb = _grid_moves(2, 4)
    want = brute_force_gfgf(nb, start, lambda x: set(x) <= a, lambda x: set(x) <= b, "cycles")
    ws = grid_workspace(2, 4, labels=labels)
    f = "G F (a_1 & a_2 & a_3 & a_4) & G F (b_1 & b_2 & b_3 & b_4)"
    plan = Planner(ws, ["r1", "r2", "r3", "r4"], f, engine="decompose").plan(start)
    assert plan.stats["optimal"]
    assert plan.cost == pytest.approx(want)
    _check(plan, nb)


# -- the anchored generalized tensor search ----------------------------------------------------------------------


def test_anchored_tensor_search_equals_the_per_candidate_search_and_the_explicit_engine(monkeypatch):
    """The anchored search (every candidate's cycle cost at once) against the per-candidate search it
    replaces (forced with ``ANCHOR_LIMIT = 0``) and the explicit engine (scipy Dijkstra per candidate), on
    coupled formulas with one-state and multi-state TGBAs (the last one with the lap search, which takes
    the anchored search's cycle costs as its bound)."""
    import hiercon_mj.planning.search as search

    cases = [
        # one robot in a corridor a - c - b from b: both halves of the cycle pass c (a mark met twice; with
        # the anchor at a the split needs the superset closure, with the anchor at b it does not)
        (1, 3, (), {"c11": "a", "c12": "c", "c13": "b"}, "G F a_1 & G F b_1 & G F c_1", ("c13",)),
        (3, 3, ("c22",), {"c11": "a", "c13": "b", "c33": "c"}, "G F (a_1 & b_2) & G F (b_1 & a_2) & G F c_3",
         ("c12", "c21", "c32")),
        (3, 4, (), {"c11": "a", "c12": "a", "c34": "b", "c23": "d"},
         "G F a_1 & G F a_2 & G(a_1 -> (a_1 U (!a_1 U a_2))) & G(a_2 -> (a_2 U (!a_2 U a_1))) & G F b_1 & G !d",
         ("c33", "c13")),
        (2, 4, (), {"c11": "a", "c24": "b", "c14": "c"}, "G F (a_1 & b_2) & G F (b_1 & a_2) & F G !c_1",
         ("c12", "c23")),
    ]
    for rows, cols, obstacles, labels, f, start in cases:
        ws = grid_workspace(rows, cols, labels=labels, obstacles=obstacles)
        names = [f"r{i + 1}" for i in range(len(start))]
        with monkeypatch.context() as m:
            m.setattr(search, "ANCHOR_FACTOR", -1.0)  # hand over after the first candidate, always
            anchored = Planner(ws, names, f, engine="tensor").plan(start)
            again = Planner(ws, names, f, engine="tensor").plan(start)
        default = Planner(ws, names, f, engine="tensor").plan(start)
        explicit = Planner(ws, names, f, engine="explicit").plan(start)
        with monkeypatch.context() as m:
            m.setattr(search, "ANCHOR_LIMIT", 0)
            per_candidate = Planner(ws, names, f, engine="tensor").plan(start)
        assert anchored.cost == per_candidate.cost == explicit.cost == default.cost, f
        assert anchored.stats["lap_search"] == {**per_candidate.stats["lap_search"],
                                                "candidates": anchored.stats["lap_search"]["candidates"],
                                                "checked": anchored.stats["lap_search"]["checked"]}
        nb = {c: [c, *ws_neighbours] for c, ws_neighbours in _neighbours(Planner(ws, names, f)).items()}
        _check(anchored, nb)
        assert (again.team_prefix, again.team_suffix) == (anchored.team_prefix, anchored.team_suffix)


def _neighbours(planner) -> dict[str, list[str]]:
    return {c: [d for d in planner.s3.successors(c) if d != c] for c in planner.s3.nodes}
