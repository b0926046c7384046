"""Lassos whose accepting run settles after some passes: the optimum over team lassos, not product ones.

The engines of :mod:`hiercon_mj.planning.search` minimise ``cost(u) + β · cost(v)`` over *product*
lassos: the automaton state must be the same at the start of every lap of the team cycle ``v``. A team
lasso ``u · v^ω`` may satisfy the formula although the automaton's run on it changes state on the first
passes of ``v`` before it repeats, e.g. ``F a & GF b`` with the first ``a`` met on the cycle itself: the
product charges the walk to that ``a`` as prefix (1 + 0.5 · 6 = 4 on the corridor of the tests) while the
team lasso that starts its cycle at once costs 0.5 · 6 = 3.

This module searches the lassos whose run settles within ``laps`` passes. Its state is the team state
and one automaton state per pass, all reading the same moves (the *lap product*, the team with the
``laps + 1``-fold power of the automaton)::

    (x, q_0, q_1, ..., q_n)  ->  the team walks v once  ->  (x, q_1, ..., q_n, q_n),   n = laps

component ``i`` runs pass ``i`` of ``v`` from ``q_i`` to ``q_(i+1)`` (so pass ``i + 1`` starts where pass
``i`` ended), and the last component runs the periodic pass from ``q_n`` back to ``q_n`` collecting every
acceptance mark (a state-based automaton: entering an accepting state is its one mark). The least cost of
such a walk is a shortest path in the lap product, layered by the marks collected, from
``(0, x, q_0 .. q_n)`` to ``(full, x, q_1 .. q_n, q_n)``, and the plan's cost is ``d0(x, q_0) + β ·
cost(v)``, ``d0`` the least cost of a product prefix to ``(x, q_0)``.

Exactness: every such lasso is a team lasso whose word the automaton accepts (the run: prefix, passes
0 .. n-1, then the periodic pass forever), at the cost it is charged. Conversely, take a team lasso
``u·v^ω`` with an accepting run that is periodic from some pass on (the same edges on every later
pass), and let ``q_0, q_1, ..., q_k`` be its states at the starts of the passes up to the periodic one.
If two of them are equal, ``q_i = q_j`` with ``i < j``, the passes ``i .. j-1`` can be cut (the word is
the same on every pass), so some such run has distinct ``q_0 .. q_k``, ``k <= Q - 1``: with ``laps >=
Q - 1`` (``"auto"`` where the lap product fits, reported as ``complete``) every such lasso is found and
the result is the optimum over them; with ``laps = 0`` the search is the product one. Not covered: runs
whose periodic part spans several passes (an automaton counting laps modulo 2); the cycle ``v^2`` is
then found at twice the cost. Tests compare with a brute-force search over team lassos and the
automaton-free evaluator (150 random formulas, counting formulas needing 2 and 3 passes, teams).

Bounds keep it cheap: the periodic component alone is an accepting closed walk from ``(x, q_n)`` in the
plain product, so its least cost ``C(x, q_n)`` bounds ``cost(v)`` — exact where the engine computed it
for every state (the dense engine; the tensor engine's anchored search gives it, or a lower bound where it
stopped early: on the 2-robot 4 × 6 alternation spec of ``hiercon bench planning`` no tuple is left,
where the visit-order bound left 4 056 and took 21 s), else the visit-order bound of
:func:`hiercon_mj.planning.search._visit_order_bound`. Only start tuples with ``d0(x, q_0) + β · bound
<`` the engine's optimum are searched, in the order of that bound, in batches of one multi-source
Dijkstra limited by the best cost found. Tuples whose components are all equal are the engine's own
candidates and are skipped. On thesis_ch7 no tuple passes (planning 1.81 → 1.84 ms). The lap product is
built (sparse: per valuation, the tuple edges as products of the components' edges) only when some tuple
passes; above :data:`LAP_LIMIT` layered states (or :data:`EDGES_PER_STATE` times as many edges) it is
not built and the result says so (``"auto"`` first lowers the passes searched).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from hiercon_mj.planning.search import LassoSolution, ProductProblem, _path, _visit_order_bound

#: The largest lap product (layered states) that is built; above it the search reports ``skipped``.
LAP_LIMIT = 4_000_000
#: ... and its edges: at most this many per state of the limit.
EDGES_PER_STATE = 4


@dataclasses.dataclass
class LapReport:
    """What the lap search did.

    Attributes:
        laps: passes allowed before the run is periodic.
        complete: ``laps >= Q - 1``: every accepting run of one-lap period is covered (module doc).
        product_cost: the engine's (product-lasso) optimum the search started from.
        candidates: start tuples whose bound was below the product optimum.
        checked: tuples searched (in batches of multi-source Dijkstras, limited by the best cost found).
        improved: a cheaper lasso was found (its cost is below the product optimum).
        skipped: why the search did not run although candidates existed (``""``: it ran, or none existed).
    """

    laps: int
    complete: bool = True
    product_cost: float = float("nan")
    candidates: int = 0
    checked: int = 0
    improved: bool = False
    skipped: str = ""

    def to_json(self) -> dict[str, object]:
        return dataclasses.asdict(self)


def _marked(problem: ProductProblem) -> tuple[np.ndarray, int]:
    """``(V, Q, Q, J)`` marks and their number: the problem's, or one mark on entering an accepting state."""
    if problem.marks is not None:
        return problem.marks, problem.num_sets
    t = problem.table
    m = np.where(t, np.where(problem.accepting[None, None, :], 1, 0), -1)
    return m[..., None].astype(np.int64), 1


def _tuple_edges(table: np.ndarray, marks: np.ndarray, laps: int) -> list[tuple[np.ndarray, ...]]:
    """Per valuation ``v``: the lap product automaton's edges ``(src, dst, mask)`` between tuples.

    A tuple ``(q_0 .. q_n)`` (index ``Σ q_i · Q^(n - i)``, ``q_0`` most significant) moves when every
    component moves on ``v``; the mask is the last component's edge's (parallel edges kept apart).
    """
    Q = table.shape[1]
    out = []
    for v in range(table.shape[0]):
        q, q2, j = np.nonzero(marks[v] >= 0)
        src, dst, msk = q, q2, marks[v][q, q2, j]
        a, a2 = np.nonzero(table[v])
        S = Q
        for _ in range(laps):  # prepend an approach component: every pair of its edge and a tuple edge
            k = len(src)
            src = np.repeat(a, k) * S + np.tile(src, len(a))
            dst = np.repeat(a2, k) * S + np.tile(dst, len(a))
            msk = np.tile(msk, len(a))
            S *= Q
        out.append((src.astype(np.int64), dst.astype(np.int64), msk.astype(np.int64)))
    return out


def lap_edges(problem: ProductProblem, marks: np.ndarray, laps: int) -> int:
    """Edges of one layer of the lap product: team moves times the tuple edges of the target's valuation."""
    _, d, _ = problem.team_edges()
    V = problem.table.shape[0]
    per_v = np.bincount(problem.team.valuation_ids[d], minlength=V).astype(float)
    approach = problem.table.reshape(V, -1).sum(axis=1).astype(float)
    last = (marks >= 0).reshape(V, -1).sum(axis=1).astype(float)
    return int((per_v * approach**laps * last).sum())


def _lap_graph(problem: ProductProblem, marks: np.ndarray, K: int, laps: int) -> csr_matrix:
    """The lap product layered by the marks collected, ``(2^K · T · S, same)`` CSR (built once per problem).

    Index ``M · N + t · S + s`` for layer ``M``, team state ``t`` and tuple ``s``, ``N = T · S``; an edge
    with mask ``m`` goes from layer ``M`` to ``M | m``. 0 m stays are stored zeros (edges for scipy).
    """
    key = ("lap graph", laps)
    if key in problem.derived:
        return problem.derived[key]  # type: ignore[return-value]
    S = problem.Q ** (laps + 1)
    N = problem.team.T * S
    Lk = 1 << K
    ts, td, tw = problem.team_edges()
    vid = problem.team.valuation_ids[td]
    rows, cols, data, masks = [], [], [], []
    for v, (src, dst, msk) in enumerate(_tuple_edges(problem.table, marks, laps)):
        e = np.flatnonzero(vid == v)
        if not len(e) or not len(src):
            continue
        k = len(src)
        rows.append(np.repeat(ts[e], k) * S + np.tile(src, len(e)))
        cols.append(np.repeat(td[e], k) * S + np.tile(dst, len(e)))
        data.append(np.repeat(tw[e], k))
        masks.append(np.tile(msk, len(e)))
    if rows:
        r, c, w, m = (np.concatenate(x) for x in (rows, cols, data, masks))
    else:
        r = c = m = np.zeros(0, dtype=np.int64)
        w = np.zeros(0)
    M = np.arange(Lk)[:, None]
    R = (M * N + r[None, :]).ravel()
    C = ((M | m[None, :]) * N + c[None, :]).ravel()
    W = np.tile(w, Lk)
    _, first = np.unique(R * (Lk * N) + C, return_index=True)  # parallel edges: one (same move, same cost)
    graph = csr_matrix((W[first], (R[first], C[first])), shape=(Lk * N, Lk * N))
    problem.derived[key] = graph
    return graph


def _costs(problem: ProductProblem, init: list[int]) -> tuple[np.ndarray, np.ndarray | None]:
    """``(d0, lb)``: least prefix costs and a lower bound on each state's accepting closed walk (the
    visit-order bound on the marks' heads); ``lb`` None where some mark is on no edge."""
    G = problem.graph()
    d0 = np.asarray(dijkstra(G, indices=init, min_only=True))
    # the states entered by an edge carrying each mark; state-based: the accepting states (a superset of
    # those entered by a move, so the bound stays a lower bound)
    H = problem.heads() if problem.marks is not None else problem.accepting_flat[None, :]
    if not H.any(axis=1).all():
        return d0, None
    GT = problem.graph_t()
    to = np.array([dijkstra(GT, indices=np.flatnonzero(h), min_only=True) for h in H])
    frm = np.array([dijkstra(G, indices=np.flatnonzero(h), min_only=True) for h in H])
    return d0, np.maximum(_visit_order_bound(to, frm, H), 0.0)


def lap_size(problem: ProductProblem, marks: np.ndarray, K: int, laps: int) -> tuple[int, int]:
    """``(states, edges)`` of the layered lap product for ``laps`` passes (``2^K`` layers)."""
    return (1 << K) * problem.team.T * problem.Q ** (laps + 1), (1 << K) * lap_edges(problem, marks, laps)


def lap_count(problem: ProductProblem, marks: np.ndarray, K: int, laps: int | str, limit: int = LAP_LIMIT) -> int:
    """The passes searched: ``laps``, or for ``"auto"`` the most up to ``Q - 1`` whose lap product fits
    ``limit`` (:func:`lap_size`: states, and edges / :data:`EDGES_PER_STATE`), at least 1.

    Raises:
        ValueError: ``laps`` neither ``"auto"`` nor an integer >= 0.
    """
    if laps == "auto":
        n = max(problem.Q - 1, 1)
        while n > 1 and not _fits(lap_size(problem, marks, K, n), limit):
            n -= 1
        return n
    if isinstance(laps, bool) or not isinstance(laps, int) or laps < 0:
        raise ValueError(f"`laps` must be 'auto' or an integer >= 0, got {laps!r}")
    return laps


def _fits(size: tuple[int, int], limit: int) -> bool:
    return size[0] <= limit and size[1] <= EDGES_PER_STATE * limit


def refine_laps(
    problem: ProductProblem, init: list[int], sol: LassoSolution, *, laps: int | str = "auto",
    limit: int = LAP_LIMIT,
) -> tuple[LassoSolution, LapReport]:
    """The cheapest team lasso whose accepting run settles within ``laps`` passes, if below ``sol``.

    Args:
        problem: the product data the engine solved (``"lasso"`` objective).
        init: initial product states (flat indices, as given to the engine).
        sol: the engine's optimal product lasso.
        laps: passes of the cycle before the run is periodic (>= 0; 0 returns ``sol``), or ``"auto"``
            (:func:`lap_count`: ``Q - 1`` where it fits, which covers every run of one-lap period).
        limit: the largest lap product built (layered states).

    Returns:
        ``(solution, report)``: ``sol`` itself when nothing cheaper exists, else a :class:`LassoSolution`
        with ``laps`` set (the automaton states on the passes before the periodic one).

    Raises:
        ValueError: a bad ``laps``, or the problem's objective is not ``"lasso"``.
    """
    if problem.objective != "lasso":
        raise ValueError(f"the lap search needs the 'lasso' objective, got {problem.objective!r}")
    Q, T = problem.Q, problem.team.T
    marks, K = _marked(problem)
    n = lap_count(problem, marks, K, laps, limit)
    report = LapReport(laps=n, complete=Q == 1 or n >= Q - 1, product_cost=float(sol.cost))
    if n == 0 or Q == 1:
        return sol, report
    S = Q ** (n + 1)
    N = T * S
    size = lap_size(problem, marks, K, n)
    if not _fits(size, limit):
        report.skipped = f"the lap product would have {size[0]} states and {size[1]} edges (limit {limit} states)"
        report.complete = False
        return sol, report
    beta, best = problem.beta, sol.cost
    if sol.costs is not None:  # the engine's exact d0 and cycle costs (the periodic pass is such a cycle)
        d0, cyc = sol.costs
    else:
        d0, cyc = _costs(problem, init)
        if cyc is None:
            return sol, report
    LB = cyc.reshape(T, Q)
    D0 = d0.reshape(T, Q)
    reach = np.isfinite(D0)
    chains = np.array(list(itertools.product(range(Q), repeat=n + 1)))  # (C, n + 1) start tuples
    chains = chains[(chains != chains[:, :1]).any(axis=1)]  # all equal: the engine's own candidates
    bound = D0[:, chains[:, 0]] + beta * LB[:, chains[:, -1]]  # (T, C)
    xs, cs = np.nonzero(reach[:, chains].all(axis=2) & (bound < best - 1e-9))
    report.candidates = len(xs)
    if not len(xs):
        return sol, report
    order = np.lexsort((cs, xs, D0[xs, chains[cs, 0]], bound[xs, cs]))
    xs, cs = xs[order], cs[order]
    lb, dx = bound[xs, cs], D0[xs, chains[cs, 0]]
    weights = Q ** np.arange(n, -1, -1)
    L = _lap_graph(problem, marks, K, n)
    full = (1 << K) - 1
    src = xs * S + chains[cs] @ weights
    dst = full * N + xs * S + np.concatenate([chains[cs, 1:], chains[cs, -1:]], axis=1) @ weights
    found = -1
    chunk = max(1, 4_000_000 // L.shape[0])  # rows of distances held at once
    k = 0
    while k < len(src) and lb[k] < best - 1e-9:
        part = np.arange(k, min(k + chunk, len(src)))
        part = part[lb[part] < best - 1e-9]
        D = np.asarray(dijkstra(L, indices=src[part], limit=float((best - dx[part].min()) / beta)))
        total = dx[part] + beta * D.reshape(len(part), -1)[np.arange(len(part)), dst[part]]
        report.checked += len(part)
        j = int(np.argmin(total))
        if total[j] < best - 1e-9:
            best, found = float(total[j]), int(part[j])
        k += chunk
    if found < 0:
        return sol, report
    x, chain = int(xs[found]), [int(q) for q in chains[cs[found]]]
    _, P = dijkstra(L, indices=int(src[found]), return_predecessors=True)
    walk = [v % N for v in _path(P, int(dst[found]))][:-1]
    team_states = [v // S for v in walk]
    comps = [[(v % S) // int(weights[i]) % Q for v in walk] for i in range(n + 1)]
    while len(comps) > 1 and comps[-2] == comps[-1]:  # passes equal to the periodic one are periodic
        comps.pop(-2)
    _, pred0, _ = dijkstra(problem.graph(), indices=init, min_only=True, return_predecessors=True)
    prefix = [divmod(p, Q) for p in _path(pred0, x * Q + chain[0])[:-1]]
    team = problem.team
    seq = [t for t, _ in prefix] + team_states + [team_states[0]]
    costs = [team.move_cost(seq[i], seq[i + 1], cost=problem.cost) for i in range(len(seq) - 1)]
    pc, cc = float(sum(costs[: len(prefix)])), float(sum(costs[len(prefix) :]))
    report.improved = True
    refined = LassoSolution(
        prefix=prefix, cycle=list(zip(team_states, comps[-1], strict=True)), prefix_cost=pc, cycle_cost=cc,
        cost=pc + beta * cc, product_states=sol.product_states, product_edges=sol.product_edges,
        candidates_checked=sol.candidates_checked + report.checked, engine=sol.engine,
        laps=[[int(q) for q in c] for c in comps[:-1]],
    )
    return refined, report
