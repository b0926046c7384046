"""Optimal accepting lassos in the product of a team transition system with a Büchi automaton.

Product states are pairs ``(t, q)`` of a team state and an automaton state, flattened as
``p = t · Q + q``. The automaton reads the valuation of every visited team state, the start included:
the initial product states are ``(t0, q)`` for ``q`` in the given automaton states (by default the
successors of the automaton's initial state on the start valuation), and ``(t, q) → (t', q')`` whenever
``t → t'`` is a team move and ``q'`` is a successor of ``q`` on the valuation of ``t'``.

Let ``d`` be the least cost of a path (moves, or metres; a team that stays is a move of 0 m, a real
edge), ``d0(x)`` the least cost from an initial state to ``x`` and ``A`` the accepting product states.
Two objectives (``objective``):

* ``"lasso"`` (default; the spec's optimum over product lassos): the prefix may enter the cycle at any
  state ``x``, the cycle passes through ``x`` and some accepting state::

      cost = min over x of  d0(x) + β · C(x),   C(x) = least cost of a closed walk (≥ 1 move) from x
                                                        through some a ∈ A back to x.

  The cost no longer depends on where Spot's automaton puts its accepting states: for the equivalent
  pairs tested (``GF a & GF b`` / ``GF(a & XF b)`` / ``GF(b & F a)``, ``!FG!a`` / ``GFa``, ...,
  deterministic and not) the costs are equal, and equal to a brute-force search over *team* lassos with
  the automaton-free evaluator.

  **Generalized Büchi acceptance** (``marks``; the planner's default for formulas whose TGBA has two or
  more acceptance marks, e.g. one per GF goal). A state-based automaton for ``GF a & GF b & GF c``
  counts the goals in a fixed order, so a team cycle meeting them in another order closes a product
  cycle only after two laps (6 vs 7–9 in the tests), and an automaton read from the start may reach the
  state its cycle needs only part-way round (a shuttle starting at home: 7 vs 6). With marks on edges,
  ``C(x)`` is the least cost of a path from ``(x, ∅)`` to ``(x, all marks)`` in the layered product
  ``(product state, set of marks collected)``, ``2**k`` layers for ``k`` marks; an edge carrying marks
  ``m`` goes from layer ``M`` to ``M | m``. The prefix stays in the plain product, so it may still join
  the cycle anywhere.

  Exactness (the optimum over *physical* lassos ``u · v^ω ⊨ φ`` of ``cost(u) + β · cost(v)``): every
  product lasso projects to a physical lasso of the same cost whose word the automaton accepts, so the
  product optimum is never below it. Conversely, let ``u · v^ω`` be optimal and suppose the automaton
  has an accepting run on it of the form ``ρ_u · ρ_v^ω`` (*lap-periodic*: the same edges on every lap
  of ``v``, from a state ``q`` reached after ``u`` and the first letter of ``v``). Then ``(v_0, q)`` is
  reachable in the product at cost ``cost(u)``, and ``ρ_v`` is a closed walk through it carrying every
  mark (each mark occurs infinitely often, and every lap is ``ρ_v``), so the product optimum is at most
  ``cost(u) + β · cost(v)``: equal. Spot's TGBA for ``G p & GF g_1 & ... & GF g_k`` (``p``, ``g_i``
  propositional; also the forms Spot simplifies to it: ``GF(a & XF(b & XF c))``, ``G(F a & F b & F
  c)``, ...) is deterministic with one state, so the run on any word is lap-periodic: exact, for every
  start. (The tests also find the brute-force optimum with a nondeterministic 3-state TGBA of an
  equivalent formula.) Runs that are not lap-periodic from the first pass — a transient part of ``v``
  before the run settles (``F a & GF b``: the first ``a`` met on the cycle itself), a state-based
  automaton counting goals in a fixed order over two passes — are the planner's next step,
  :mod:`hiercon_mj.planning.laps`: it searches the team × ``Q^(n+1)`` lap product for lassos whose run
  settles within ``n`` passes (default ``Q - 1``: every run whose periodic part is one pass) and replaces
  the engine's lasso where that is cheaper. Left: runs whose periodic part spans several passes (an
  automaton that counts laps modulo 2), found at the cost of the repeated cycle. The ``"anchor"``
  objective keeps the state-based automaton and no lap search; the CP-SAT engine
  (:mod:`~hiercon_mj.planning.scale`) plans on the same TGBA, a mark per chosen edge of its cycle, with
  the lap search's passes as extra automaton tracks, and so reaches the same optimum.
* ``"anchor"`` (the literature's: P_MAS_TG, LOMAP, thesis algorithm 5.1): the prefix ends at an accepting
  state ``a`` and the cycle starts there, ``cost = min over a ∈ A of d0(a) + β · cyc(a)``. Kept for the
  comparison with the thesis; it is never below the ``"lasso"`` optimum.

Ties are broken by the candidate order (lower bound, then lower ``d0``, then lower product index), so
results are deterministic.

Three engines compute the same objective (tests check they agree, and agree with brute force), each
with state-based and with generalized acceptance:

* :func:`solve_dense` (small products, e.g. one robot): Floyd–Warshall all-pairs costs on the product
  (a sparse matrix, so that 0 m stays remain edges), then every candidate at once (generalized: one
  Dijkstra on the layered product from every entry ``(x, ∅)`` at once, no pruning);
* :func:`solve_explicit` builds the product's edge list with numpy and runs scipy's Dijkstra: ``d0``
  from the initial states, the distances to and from the accepting set (one multi-source search each)
  give the lower bound ``C(x) >= d(x, A) + d(A, x)``; candidates ``x`` are checked in the order of
  ``d0(x) + β · bound`` with one bounded search per candidate on a two-layer copy of the product (layer
  1 = an accepting state was visited), stopping when the bound reaches the best cost found
  (generalized: the layered product, and the bound of :func:`_visit_order_bound`);
* :func:`solve_tensor` (unit moves only) builds the product on the fly and never lists edges: breadth-first
  frontiers are boolean tensors of shape ``(Q, n, ..., n)``, a team move is one matrix product per robot
  axis (collisions masked, swaps removed by inclusion–exclusion over matchings of robot pairs, exact
  because sources are collision-free), the automaton step is a per-valuation successor table indexed by
  the target's valuation id; the same bounds and candidate order as the explicit engine (generalized:
  frontiers ``(2**k, Q, n, ..., n)``, one image per nonempty layer and automaton state).
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
from collections.abc import Callable

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from hiercon_mj.planning.team import TeamSystem

#: A map between sets of product states, as ``(Q, n, ..., n)`` bool tensors.
_SetMap = Callable[[np.ndarray], np.ndarray]

#: Objectives of the lasso search (see the module doc).
OBJECTIVES: tuple[str, ...] = ("lasso", "anchor")


@dataclasses.dataclass
class LassoSolution:
    """An optimal lasso: ``prefix`` then ``cycle`` (repeated), each a list of ``(team state, q)``.

    The move after ``prefix[-1]`` (if any) enters ``cycle[0]``; the move after ``cycle[-1]`` returns to
    ``cycle[0]``; some state of ``cycle`` is accepting (``cycle[0]`` with the ``"anchor"`` objective).
    With ``laps`` (a lasso of :mod:`hiercon_mj.planning.laps`) the team walks the cycle's team states
    from the first pass on, the automaton states of ``cycle`` hold from pass ``len(laps)`` on.
    """

    prefix: list[tuple[int, int]]
    cycle: list[tuple[int, int]]
    prefix_cost: float
    cycle_cost: float
    cost: float
    product_states: int
    product_edges: int
    candidates_checked: int
    engine: str
    #: automaton states on the passes of ``cycle`` before its run is periodic (:mod:`.laps`; empty: the
    #: run is periodic from the first pass), each a list as long as ``cycle``
    laps: list[list[int]] = dataclasses.field(default_factory=list)
    #: ``(d0, C)``, ``(T·Q,)`` each, where the engine computed them for every state (the dense engine, the
    #: anchored tensor search): least prefix cost to each product state and least cost of its accepting
    #: closed walk (inf: none), or a lower bound on it (the anchored search where it stopped early)
    costs: tuple[np.ndarray, np.ndarray] | None = dataclasses.field(default=None, repr=False)


@dataclasses.dataclass
class NoLasso:
    """No accepting lasso: ``reachable_accepting`` says whether accepting states were reachable at all."""

    reachable_accepting: int
    product_states: int
    product_edges: int
    engine: str


class ProductProblem:
    """The data the engines share.

    Args:
        team: the team transition system.
        table: ``(V, Q, Q)`` bool automaton transitions per team valuation id.
        accepting: ``(Q,)`` bool accepting automaton states.
        beta: weight of the cycle cost (> 0).
        cost: ``"moves"`` or ``"distance"`` (metres).
        objective: ``"lasso"`` or ``"anchor"`` (module doc).
        marks: ``(V, Q, Q, J)`` int, generalized acceptance (:meth:`BuchiAutomaton.mark_table`): the mark
            bitmasks of the edges ``q -> q2`` on entering a state of valuation ``v`` (-1: none); then
            ``accepting`` is ignored and a cycle must collect all ``num_sets`` marks (module doc).
        num_sets: the number of marks (with ``marks``).

    Raises:
        ValueError: a non-positive ``beta``, an unknown ``cost`` or ``objective`` (the value is named), or
            ``marks`` with the ``"anchor"`` objective (it needs state-based acceptance).
    """

    def __init__(
        self, team: TeamSystem, table: np.ndarray, accepting: np.ndarray, *, beta: float, cost: str,
        objective: str = "lasso", marks: np.ndarray | None = None, num_sets: int = 1,
    ) -> None:
        if not beta > 0:
            raise ValueError(f"`beta` must be positive, got {beta!r}")
        if cost not in ("moves", "distance"):
            raise ValueError(f"`cost` must be 'moves' or 'distance', got {cost!r}")
        if objective not in OBJECTIVES:
            raise ValueError(f"`objective` must be 'lasso' or 'anchor', got {objective!r}")
        self.team = team
        self.table = np.asarray(table, dtype=bool)
        self.Q = self.table.shape[1]
        self.accepting = np.asarray(accepting, dtype=bool)
        self.beta = float(beta)
        self.cost = cost
        self.objective = objective
        self._graph: csr_matrix | None = None
        self._graph_t: csr_matrix | None = None
        self._layered: csr_matrix | None = None
        self._team_edges: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.marks = None if marks is None else np.asarray(marks, dtype=np.int64)
        self.num_sets = int(num_sets)
        if self.marks is not None:
            if objective != "lasso":
                raise ValueError("the 'anchor' objective needs a state-based automaton (no marks)")
            if self.num_sets < 1:
                raise ValueError(f"`num_sets` must be >= 1 with marks, got {num_sets!r}")
            self.table = (self.marks >= 0).any(axis=-1)
        self._marked: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._gen_layered: csr_matrix | None = None
        #: structures other modules derive from this product, built once (e.g. the lap search's graphs)
        self.derived: dict[object, object] = {}

    @property
    def generalized(self) -> bool:
        """Whether acceptance is by marks on edges (generalized Büchi)."""
        return self.marks is not None

    @property
    def full_mask(self) -> int:
        return (1 << self.num_sets) - 1

    @property
    def accepting_flat(self) -> np.ndarray:
        """``(T·Q,)`` bool: accepting product states (flat index ``t · Q + q``)."""
        return np.tile(self.accepting, self.team.T)

    def initial_states(self, t0: int, automaton_states: set[int]) -> list[int]:
        """Flat product states ``(t0, q)`` for ``q`` in ``automaton_states`` (states *after* reading t0)."""
        return sorted(t0 * self.Q + q for q in automaton_states)

    def successors(self, p: int) -> list[tuple[int, float]]:
        """Explicit successors ``(p2, cost)`` of product state ``p`` (for checks and reconstruction)."""
        t, q = divmod(p, self.Q)
        out = []
        for t2 in self.team.moves_from(t):
            v = self.team.valuation_ids[t2]
            for q2 in np.flatnonzero(self.table[v, q]):
                out.append((t2 * self.Q + int(q2), self.team.move_cost(t, t2, cost=self.cost)))
        return out

    # -- explicit graphs ------------------------------------------------------------------------------------
    def team_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The team's moves ``(src, dst, cost)`` (built once)."""
        if self._team_edges is None:
            self._team_edges = self.team.edges(cost=self.cost)
        return self._team_edges

    def graph(self) -> csr_matrix:
        """The product's edge matrix (built once): ``(T·Q, T·Q)`` CSR, weights = move costs [moves or m].

        A move of cost 0 (the whole team stays, in metres) is an *explicitly stored* zero: scipy's csgraph
        routines treat stored zeros of sparse input as edges (dense input would drop them).
        """
        if self._graph is None:
            s, d, w = self.team_edges()
            vid = self.team.valuation_ids[d]
            rows, cols, data = [], [], []
            Q = self.Q
            for q in range(Q):
                for q2 in range(Q):
                    m = self.table[vid, q, q2]
                    if m.any():
                        rows.append(s[m] * Q + q)
                        cols.append(d[m] * Q + q2)
                        data.append(w[m])
            N = self.team.T * Q
            if rows:
                r, c, x = np.concatenate(rows), np.concatenate(cols), np.concatenate(data)
            else:
                r = c = np.zeros(0, dtype=np.int64)
                x = np.zeros(0)
            self._graph = csr_matrix((x, (r, c)), shape=(N, N))
        return self._graph

    def graph_t(self) -> csr_matrix:
        """The transposed edge matrix (CSR; row ``p`` lists the moves into ``p``)."""
        if self._graph_t is None:
            self._graph_t = self.graph().T.tocsr()
        return self._graph_t

    def layered(self) -> csr_matrix:
        """``(2N, 2N)`` CSR: layer 0 (no accepting state visited yet) and layer 1 (visited).

        A move into an accepting state goes from layer 0 to layer 1; layer 1 stays in layer 1. A closed walk
        from ``x`` through ``A`` back to ``x`` is a path from ``x`` (layer 0) to ``x + N`` (layer 1).
        """
        if self._layered is None:
            G = self.graph().tocoo()
            N = G.shape[0]
            acc = self.accepting_flat[G.col]
            r = np.concatenate([G.row, G.row + N])
            c = np.concatenate([np.where(acc, G.col + N, G.col), G.col + N])
            x = np.concatenate([G.data, G.data])
            self._layered = csr_matrix((x, (r, c)), shape=(2 * N, 2 * N))
        return self._layered


    # -- generalized acceptance ----------------------------------------------------------------------------
    def marked_edges(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Product edges with marks ``(src, dst, weight, mask)`` (flat product indices; built once).

        Parallel automaton edges with incomparable marks give parallel product edges.
        """
        if self._marked is None:
            if self.marks is None:
                raise ValueError("no marks: the automaton is state-based")
            s, d, w = self.team_edges()
            vid = self.team.valuation_ids[d]
            Q = self.Q
            out: list[list[np.ndarray]] = [[], [], [], []]
            for q in range(Q):
                for q2 in range(Q):
                    for j in range(self.marks.shape[-1]):
                        m = self.marks[vid, q, q2, j]
                        ok = m >= 0
                        if ok.any():
                            out[0].append(s[ok] * Q + q)
                            out[1].append(d[ok] * Q + q2)
                            out[2].append(w[ok])
                            out[3].append(m[ok])
            if out[0]:
                self._marked = tuple(np.concatenate(x) for x in out)  # type: ignore[assignment]
            else:
                z = np.zeros(0, dtype=np.int64)
                self._marked = (z, z, np.zeros(0), z)
        return self._marked  # type: ignore[return-value]

    def heads(self) -> np.ndarray:
        """``(num_sets, T·Q)`` bool: the product states entered by an edge carrying each mark."""
        _, d, _, m = self.marked_edges()
        out = np.zeros((self.num_sets, self.team.T * self.Q), dtype=bool)
        for i in range(self.num_sets):
            out[i, d[(m >> i) & 1 == 1]] = True
        return out

    def gen_layered(self) -> csr_matrix:
        """``(L·N, L·N)`` CSR, ``L = 2**num_sets`` layers: layer ``M`` = the marks collected so far.

        A product edge ``p -> p2`` with marks ``m`` goes from ``(M, p)`` to ``(M | m, p2)`` (index
        ``M · N + p``). A closed walk from ``x`` collecting every mark is a path from ``(0, x)`` to
        ``(full, x)``; it has at least one move.
        """
        if self._gen_layered is None:
            s, d, w, m = self.marked_edges()
            N = self.team.T * self.Q
            L = 1 << self.num_sets
            Ms = np.arange(L)
            r = (Ms[:, None] * N + s[None, :]).ravel()
            c = ((Ms[:, None] | m[None, :]) * N + d[None, :]).ravel()
            x = np.tile(w, L)
            if self.marks is not None and self.marks.shape[-1] > 1:
                # parallel edges may land on one layered edge: keep one (same team move, same weight), as
                # a COO -> CSR conversion would add duplicates up
                _, first = np.unique(r * (L * N) + c, return_index=True)
                r, c, x = r[first], c[first], x[first]
            self._gen_layered = csr_matrix((x, (r, c)), shape=(L * N, L * N))
        return self._gen_layered


def _path(pred: np.ndarray, target: int) -> list[int]:
    out = [target]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def _min_in_edge(GT: csr_matrix) -> np.ndarray:
    """``(N,)`` cheapest move into each state (inf where none)."""
    N = GT.shape[0]
    out = np.full(N, np.inf)
    nz = np.flatnonzero(np.diff(GT.indptr) > 0)
    if len(nz) and GT.data.size:
        out[nz] = np.minimum.reduceat(GT.data, GT.indptr[nz])
    return out


def solve_explicit(problem: ProductProblem, init: list[int]) -> LassoSolution | NoLasso:
    """Optimal lasso with scipy's Dijkstra on the explicit product (see the module doc for the objective)."""
    G = problem.graph()
    d0, pred0, _ = dijkstra(G, indices=init, min_only=True, return_predecessors=True)
    reach = np.isfinite(d0)
    A = problem.accepting_flat & reach
    n_states = int(reach.sum())
    n_edges = int(np.diff(G.indptr)[reach].sum())  # = G[reach].nnz, without the slice
    if problem.generalized:
        return _generalized_dijkstra(problem, d0, lambda x: _path(pred0, x)[:-1], reach, n_states, n_edges,
                                     "explicit")
    if not A.any():
        return NoLasso(0, n_states, n_edges, "explicit")
    if problem.objective == "anchor":
        return _explicit_anchor(problem, d0, pred0, A, n_states, n_edges)
    GT = problem.graph_t()
    N = G.shape[0]
    beta = problem.beta
    acc_idx = np.flatnonzero(A)
    # lower bounds on C(x): d(x, A) + d(A, x) (reachable A suffices: the cycle's accepting state is
    # reachable), and R(a) = min over moves a -> y of w + d(y, A) for the accepting a on the cycle
    to_acc = np.asarray(dijkstra(GT, indices=acc_idx, min_only=True))
    from_acc = np.asarray(dijkstra(G, indices=acc_idx, min_only=True))
    ret = np.full(N, np.inf)
    rows = np.flatnonzero(np.diff(G.indptr) > 0)
    if len(rows):
        ret[rows] = np.minimum.reduceat(G.data + to_acc[G.indices], G.indptr[rows])
    r_min = float(ret[A].min())
    cyc_lb = np.where(A, ret, np.maximum(to_acc + from_acc, r_min))
    lb = d0 + beta * cyc_lb
    cand = np.flatnonzero(reach & np.isfinite(lb))
    order = cand[np.lexsort((cand, d0[cand], lb[cand]))]
    L = problem.layered()
    best, best_x, checked = np.inf, -1, 0
    for x in order:
        x = int(x)
        if lb[x] >= best:
            break
        limit = (best - d0[x]) / beta if np.isfinite(best) else np.inf
        src = x + N if A[x] else x
        D = dijkstra(L, indices=src, limit=limit)
        checked += 1
        if A[x]:
            preds = GT.indices[GT.indptr[x] : GT.indptr[x + 1]]
            C = float((D[preds + N] + GT.data[GT.indptr[x] : GT.indptr[x + 1]]).min()) if len(preds) else np.inf
        else:
            C = float(D[x + N])
        total = d0[x] + beta * C
        if total < best:
            best, best_x = total, x
    if best_x < 0:
        return NoLasso(int(A.sum()), n_states, n_edges, "explicit")
    x = best_x
    prefix = _path(pred0, x)[:-1]
    src = x + N if A[x] else x
    D, P = dijkstra(L, indices=src, return_predecessors=True)
    if A[x]:
        preds = GT.indices[GT.indptr[x] : GT.indptr[x + 1]]
        vals = D[preds + N] + GT.data[GT.indptr[x] : GT.indptr[x + 1]]
        last = int(preds[int(np.argmin(vals))]) + N
        cycle = [x] if last == src else [v % N for v in _path(P, last)]
    else:
        cycle = [v % N for v in _path(P, x + N)][:-1]
    return _finish(problem, prefix, cycle, n_states, n_edges, checked, "explicit")


def _generalized_dijkstra(
    problem: ProductProblem, d0: np.ndarray, prefix_of: Callable[[int], list[int]], reach: np.ndarray,
    n_states: int, n_edges: int, engine: str,
) -> LassoSolution | NoLasso:
    """Generalized acceptance on the explicit product: ``min over x of d0(x) + β · C(x)`` where ``C(x)``
    is the least cost of a path ``(0, x) -> (full, x)`` in :meth:`ProductProblem.gen_layered`;
    ``prefix_of(x)``: the product states of a least-cost path from an initial state to ``x``, without ``x``.

    ``engine == "dense"``: one Dijkstra from every reachable ``(0, x)`` at once, every ``C(x)`` exactly.
    ``"explicit"``: candidates in the order of ``d0(x) + β · lb(x)`` (``lb``: :func:`_visit_order_bound`
    on the distances to and from the states ``H_i`` entered by an edge carrying mark ``i``), one bounded
    Dijkstra per candidate, stopping when the bound reaches the best.
    """
    N = problem.team.T * problem.Q
    beta = problem.beta
    full = problem.full_mask
    H = problem.heads() & reach[None, :]
    if not H.any(axis=1).all():
        return NoLasso(0, n_states, n_edges, engine)
    n_acc = int(H.any(axis=0).sum())
    L = problem.gen_layered()
    checked = 0
    if engine == "dense":
        xs = np.flatnonzero(reach)
        C = np.full(N, np.inf)
        chunk = max(1, 4_000_000 // L.shape[0])  # rows of distances held at once
        for k in range(0, len(xs), chunk):
            part = xs[k : k + chunk]
            D = np.asarray(dijkstra(L, indices=part)).reshape(len(part), -1)
            C[part] = D[np.arange(len(part)), full * N + part]
        total = np.where(reach, d0 + beta * C, np.inf)
        checked = len(xs)
        if not np.isfinite(total).any():
            return NoLasso(n_acc, n_states, n_edges, engine)
        idx = np.arange(N)
        best_x = int(idx[np.lexsort((idx, d0, total))][0])
        costs = (d0, np.where(reach, C, np.inf))
    else:
        costs = None
        G = problem.graph()
        GT = problem.graph_t()
        to = np.array([dijkstra(GT, indices=np.flatnonzero(h), min_only=True) for h in H])
        frm = np.array([dijkstra(G, indices=np.flatnonzero(h), min_only=True) for h in H])
        lb = d0 + beta * _visit_order_bound(to, frm, H)
        cand = np.flatnonzero(reach & np.isfinite(lb))
        order = cand[np.lexsort((cand, d0[cand], lb[cand]))]
        best, best_x = np.inf, -1
        for x in order:
            x = int(x)
            if lb[x] >= best:
                break
            limit = (best - d0[x]) / beta if np.isfinite(best) else np.inf
            D = dijkstra(L, indices=x, limit=limit)
            checked += 1
            total_x = d0[x] + beta * float(D[full * N + x])
            if total_x < best:
                best, best_x = total_x, x
        if best_x < 0:
            return NoLasso(n_acc, n_states, n_edges, engine)
    x = best_x
    prefix = prefix_of(x)
    _, P = dijkstra(L, indices=x, return_predecessors=True)
    cycle = [v % N for v in _path(P, full * N + x)][:-1]
    out = _finish(problem, prefix, cycle, n_states, n_edges, checked, engine)
    out.costs = costs
    return out


def _visit_order_bound(to: np.ndarray, frm: np.ndarray, H: np.ndarray) -> np.ndarray:
    """A lower bound on the closed walks from each state collecting every mark.

    ``to[i]``/``frm[i]``: ``(N,)`` distances to / from ``H[i]`` (the states entered by an edge carrying mark
    ``i``). Such a walk from ``x`` first enters ``H_i`` for each ``i`` in some order ``π``; the parts between
    these first entries are disjoint, so its cost is at least ``d(x, H_π1) + Σ d(H_πj, H_πj+1) +
    d(H_πk, x)``, with ``d(H_i, H_j) = min over H_j of frm[i]``; the minimum over orders by dynamic
    programming over the sets of marks met (Held–Karp, vectorised over ``x``).
    """
    K = to.shape[0]
    if K > 8:  # 2^K · K^2 · N gets large: the best single mark instead
        return (to + frm).max(axis=0)
    D = np.array([[frm[i][H[j]].min() if H[j].any() else np.inf for j in range(K)] for i in range(K)])
    f: dict[tuple[int, int], np.ndarray] = {(1 << j, j): to[j] for j in range(K)}
    for S in range(1, 1 << K):
        for j in range(K):
            cur = f.get((S, j))
            if cur is None:
                continue
            for m in range(K):
                if not (S >> m) & 1:
                    key = (S | 1 << m, m)
                    val = cur + D[j, m]
                    f[key] = np.minimum(f[key], val) if key in f else val
    full = (1 << K) - 1
    return np.min([f[(full, j)] + frm[j] for j in range(K)], axis=0)


def _explicit_anchor(
    problem: ProductProblem, d0: np.ndarray, pred0: np.ndarray, A: np.ndarray, n_states: int, n_edges: int
) -> LassoSolution | NoLasso:
    """The ``"anchor"`` objective: prefix to an accepting ``a``, the cheapest cycle through ``a``."""
    G = problem.graph()
    GT = problem.graph_t()
    cand = np.flatnonzero(A)
    lb = _min_in_edge(GT)[cand]  # cyc(a) >= the cheapest move into a
    key = d0[cand] + problem.beta * lb
    order = np.lexsort((cand, d0[cand], key))
    best = np.inf
    best_a = -1
    checked = 0
    for idx in order:
        a = int(cand[idx])
        if key[idx] >= best:
            break
        if not np.isfinite(lb[idx]):
            continue
        limit = (best - d0[a]) / problem.beta if np.isfinite(best) else np.inf
        da = dijkstra(G, indices=a, limit=limit)
        checked += 1
        preds = GT.indices[GT.indptr[a] : GT.indptr[a + 1]]
        cyc = float((da[preds] + GT.data[GT.indptr[a] : GT.indptr[a + 1]]).min())
        total = d0[a] + problem.beta * cyc
        if total < best:
            best, best_a = total, a
    if best_a < 0:
        return NoLasso(len(cand), n_states, n_edges, "explicit")
    prefix = _path(pred0, best_a)[:-1]
    da, preda = dijkstra(G, indices=best_a, return_predecessors=True)
    preds = GT.indices[GT.indptr[best_a] : GT.indptr[best_a + 1]]
    vals = da[preds] + GT.data[GT.indptr[best_a] : GT.indptr[best_a + 1]]
    p_last = int(preds[int(np.argmin(vals))])
    cycle = [best_a] if p_last == best_a else _path(preda, p_last)
    return _finish(problem, prefix, cycle, n_states, n_edges, checked, "explicit")


def _finish(
    problem: ProductProblem, prefix: list[int], cycle: list[int], n_states: int, n_edges: int, checked: int,
    engine: str,
) -> LassoSolution:
    Q = problem.Q
    team = problem.team
    seq = prefix + cycle + [cycle[0]]
    costs = [team.move_cost(seq[k] // Q, seq[k + 1] // Q, cost=problem.cost) for k in range(len(seq) - 1)]
    pc = float(sum(costs[: len(prefix)]))
    cc = float(sum(costs[len(prefix) :]))
    return LassoSolution(
        prefix=[divmod(p, Q) for p in prefix],
        cycle=[divmod(p, Q) for p in cycle],
        prefix_cost=pc,
        cycle_cost=cc,
        cost=pc + problem.beta * cc,
        product_states=n_states,
        product_edges=n_edges,
        candidates_checked=checked,
        engine=engine,
    )


# -- tensor engine (unit moves) -------------------------------------------------------------------------------
class TensorMoves:
    """Images and pre-images of sets of team states under one team move, as boolean tensors ``(n,)*N``.

    The methods also take a stack of sets, ``B + (n,)*N`` (leading batch axes): every set is mapped at
    once.

    With ``forbid_swaps`` the rotation rule (:mod:`hiercon_mj.planning.team`) is applied by
    inclusion–exclusion over the permutations ``σ ≠ id`` of the robots: the event "robots ``i`` of a
    non-trivial cycle of ``σ`` each enter the start cell of ``σ(i)``" (a following cycle) has, for a
    collision-free source, at most one cycle through each robot (a robot enters one cell, held by at most
    one robot), so two events are compatible only when their cycles are disjoint, and the collections of
    disjoint cycles are exactly the permutations. The moves with at least one following cycle are
    ``Σ_σ (-1)^(c(σ)+1) · |moves with σ's cycles|`` (``c``: its non-trivial cycles), and a term is a
    permutation of the source's axes times the off-diagonal adjacency on consecutive members, the other
    robots moving freely. ``R! - 1`` terms at most (3 robots: 5; 4 robots: 23), fewer where S3 cannot close
    a cycle of some length (on a grid, no odd one: 3 robots 3 terms, 4 robots 15); swaps alone are the
    transpositions and their products.
    """

    def __init__(self, team: TeamSystem) -> None:
        self.team = team
        self.A = team.adj.astype(np.float32)
        self.shape = team.shape
        self.valid = team.valid.reshape(self.shape)
        R = team.R
        W = team.adj.copy()
        np.fill_diagonal(W, False)
        self.W = W.astype(np.float32)  # W[a, b]: a move a -> b between different cells
        #: (σ, sign): every permutation of the robots but the identity, with (-1)^(cycles + 1)
        self.terms: list[tuple[tuple[int, ...], float]] = []
        if team.forbid_swaps:
            # a following cycle of k robots needs a closed walk of k moves between different cells: drop the
            # permutations with a cycle length S3 cannot close (trace(W^k) = 0; a grid has no odd cycles)
            Wk = np.eye(team.n)
            closes = {}
            for k in range(1, R + 1):
                Wk = Wk @ W
                closes[k] = float(np.trace(Wk)) > 0.5
            for perm in itertools.permutations(range(R)):
                lengths = _cycle_lengths(perm)
                if not lengths or not all(closes[k] for k in lengths):
                    continue
                self.terms.append((perm, 1.0 if len(lengths) % 2 == 1 else -1.0))

    def _dilate(self, X: np.ndarray, axes: list[int], M: np.ndarray) -> np.ndarray:
        if not axes:
            return X
        n = self.team.n
        R = self.team.R
        sel = set(axes)
        shape = X.shape
        nb = X.ndim - R  # leading batch axes
        lead = int(np.prod(shape[:nb], dtype=np.int64)) if nb else 1
        # Rotate the team axes: the first one is multiplied (one GEMM (n, n) x (n, rest) per leading entry),
        # then moved last; after N rotations every axis is back in place
        X = np.ascontiguousarray(X)
        for ax in range(R):
            if ax in sel:
                X = np.matmul(M, X.reshape(lead, n, -1)).reshape(shape)
            if R > 1:
                X = np.ascontiguousarray(np.moveaxis(X, nb, -1))
        return X

    def _cycle_term(self, X: np.ndarray, perm: tuple[int, ...], F: np.ndarray, M: np.ndarray) -> np.ndarray:
        """Moves with the cycles of ``perm``: member ``k`` enters the start cell of robot ``perm[k]``.

        Image (``F = W``, ``M = A.T``): out[dst] = X[src] with ``src[perm[k]] = dst[k]`` for the members,
        times ``W[dst[k], dst[perm[k]]]`` (robot ``perm[k]`` moves from ``dst[k]`` to ``dst[perm[k]]``);
        pre-image (``F = W.T``, ``M = A``): the inverse permutation's term, the same set of terms. The other
        robots move freely (``M`` on their axes).
        """
        R = self.team.R
        n = self.team.n
        nb = X.ndim - R
        Z = np.transpose(X, [*range(nb), *(nb + p for p in perm)])
        for k in range(R):
            j = perm[k]
            if j == k:
                continue
            shape = [1] * R
            shape[k] = shape[j] = n
            f = F if k < j else F.T
            Z = Z * f.reshape(shape)
        others = [k for k in range(R) if perm[k] == k]
        return self._dilate(Z, others, M)

    def _count(self, X: np.ndarray, M: np.ndarray, F: np.ndarray) -> np.ndarray:
        """Number of allowed moves from (``M = A.T``) or into (``M = A``) the valid states of ``X``."""
        Xf = (X & self.valid).astype(np.float32)
        total = self._dilate(Xf, list(range(self.team.R)), M)
        for perm, sign in self.terms:
            total = total - sign * self._cycle_term(Xf, perm, F, M)
        return np.where(self.valid, total, 0.0)

    def moves_into(self, X: np.ndarray) -> np.ndarray:
        """``(n,)*N`` float: for each team state, the number of allowed moves into it from the set ``X``."""
        return self._count(X, self.A.T, self.W)

    def image(self, X: np.ndarray) -> np.ndarray:
        """Team states reachable in one move from the set ``X`` (bool ``(n,)*N``, or a stack ``B + (n,)*N``)."""
        return self._count(X, self.A.T, self.W) > 0.5

    def preimage(self, Y: np.ndarray) -> np.ndarray:
        """Team states with a move into the set ``Y`` (bool ``(n,)*N``, or a stack ``B + (n,)*N``)."""
        return self._count(Y, self.A, self.W.T) > 0.5


def _cycle_lengths(perm: tuple[int, ...]) -> list[int]:
    """Lengths of the non-trivial cycles of a permutation (tuple: ``i -> perm[i]``)."""
    seen = [False] * len(perm)
    out = []
    for i in range(len(perm)):
        if seen[i] or perm[i] == i:
            continue
        k, j = 0, i
        while not seen[j]:
            seen[j] = True
            j = perm[j]
            k += 1
        out.append(k)
    return out


def solve_tensor(problem: ProductProblem, init: list[int]) -> LassoSolution | NoLasso:
    """Optimal lasso for unit move costs by breadth-first search on boolean tensors (no edge lists).

    Runs with one BLAS thread: its GEMMs are small ((n, n) by (n, rest)), and a threaded BLAS on a busy
    machine spins (on 2 loaded cores, a 100 x 100 float32 product took 49 ms with 2 OpenBLAS threads and
    0.024 ms with one; the 2-robot 10 x 10 bench row 12.9 s against 0.11 s).
    """
    with _one_blas_thread():
        return _solve_tensor(problem, init)


def _one_blas_thread() -> contextlib.AbstractContextManager[object]:
    """BLAS limited to one thread where ``threadpoolctl`` is installed (a project dependency), else a no-op."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - an environment installed before the dependency
        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def _solve_tensor(problem: ProductProblem, init: list[int]) -> LassoSolution | NoLasso:
    if problem.cost != "moves":
        raise ValueError("the tensor engine needs cost = 'moves'")
    if problem.team.forbid_swaps and not problem.team.forbid_collisions:
        raise ValueError("the tensor engine needs forbid_collisions when swaps are forbidden; use 'explicit'")
    team = problem.team
    Q = problem.Q
    mv = TensorMoves(team)
    vid = team.valuation_ids.reshape(team.shape)
    SQ = problem.table[vid]  # (n,)*N + (Q, Q)
    SQ = np.moveaxis(np.moveaxis(SQ, -2, 0), -1, 1)  # (Q, Q, (n,)*N)
    acc = problem.accepting
    accmask = acc.reshape((Q,) + (1,) * team.R)

    def step(F: np.ndarray) -> np.ndarray:
        out = np.zeros_like(F)
        for q in range(Q):
            if not F[q].any():
                continue
            img = mv.image(F[q])
            for q2 in range(Q):
                out[q2] |= img & SQ[q, q2]
        return out

    def back(F: np.ndarray) -> np.ndarray:
        out = np.zeros_like(F)
        for q2 in range(Q):
            if not F[q2].any():
                continue
            for q in range(Q):
                m = F[q2] & SQ[q, q2]
                if m.any():
                    out[q] |= mv.preimage(m)
        return out

    def bfs(sources: np.ndarray, fn: _SetMap = step) -> np.ndarray:
        """Distances ``(Q, (n,)*N)`` (-1 unreached) from the set ``sources`` under ``fn`` (step or back)."""
        dist = np.full(sources.shape, -1, dtype=np.int32)
        dist[sources] = 0
        F = sources.copy()
        k = 0
        while F.any():
            k += 1
            F = fn(F) & (dist < 0)
            dist[F] = k
        return dist

    def one(p: int) -> np.ndarray:
        X = np.zeros((Q, *team.shape), dtype=bool)
        X.reshape(Q, -1)[p % Q, p // Q] = True
        return X

    src = np.zeros((Q, *team.shape), dtype=bool)
    for p in init:
        src.reshape(Q, -1)[p % Q, p // Q] = True
    d0 = bfs(src)
    d0f = d0.reshape(Q, -1)
    reach = d0 >= 0
    n_states = int(reach.sum())
    n_edges = 0
    for q in range(Q):
        if reach[q].any():
            cnt = mv.moves_into(reach[q])
            for q2 in range(Q):
                n_edges += int(round(float(cnt[SQ[q, q2]].sum())))
    if problem.generalized:
        return _tensor_generalized(problem, mv, step, back, bfs, one, d0f, reach, n_states, n_edges)
    A = reach & accmask
    if not A.any():
        return NoLasso(0, n_states, n_edges, "tensor")
    if problem.objective == "anchor":
        return _tensor_anchor(problem, step, back, bfs, one, d0f, A, n_states, n_edges)

    beta = problem.beta
    to_acc, ret = _back_levels(back, A)
    from_acc = bfs(A, step).reshape(Q, -1).astype(float)
    from_acc[from_acc < 0] = np.inf
    Af = A.reshape(Q, -1)
    # C(x) >= R(a) for the accepting a on the cycle (R = one move, then back to A), so >= min R over A
    r_min = float(ret[Af].min())
    cyc_lb = np.where(Af, ret, np.maximum(to_acc + from_acc, r_min))
    lb = np.where(d0f >= 0, d0f + beta * cyc_lb, np.inf)
    qs, ts = np.nonzero(np.isfinite(lb))
    prod = ts * Q + qs
    order = np.lexsort((prod, d0f[qs, ts], lb[qs, ts]))

    def layered(x: int, limit: float) -> tuple[int, np.ndarray, np.ndarray]:
        """BFS from ``x`` on the two layers; the depth at which ``(layer 1, x)`` is reached (-1: not)."""
        F1 = one(x) if acc[x % Q] else np.zeros((Q, *team.shape), dtype=bool)
        F0 = np.zeros_like(F1) if acc[x % Q] else one(x)
        dist0 = np.where(F0, 0, -1).astype(np.int32)
        dist1 = np.where(F1, 0, -1).astype(np.int32)
        k = 0
        while (F0.any() or F1.any()) and k < limit:
            k += 1
            I0 = step(F0) if F0.any() else np.zeros_like(F0)
            I1 = step(F1) if F1.any() else np.zeros_like(F1)
            N1 = (I0 & accmask) | I1
            N0 = I0 & ~accmask
            if N1.reshape(Q, -1)[x % Q, x // Q]:
                return k, dist0, dist1
            N0 &= dist0 < 0
            N1 &= dist1 < 0
            dist0[N0] = k
            dist1[N1] = k
            F0, F1 = N0, N1
        return -1, dist0, dist1

    best, best_x, checked, best_k = np.inf, -1, 0, -1
    for idx in order:
        q, t = int(qs[idx]), int(ts[idx])
        if lb[q, t] >= best:
            break
        x = t * Q + q
        limit = np.floor((best - d0f[q, t]) / beta - 1e-9) if np.isfinite(best) else np.inf
        hit, _, _ = layered(x, limit)
        checked += 1
        if hit > 0:
            total = d0f[q, t] + beta * hit
            if total < best:
                best, best_x, best_k = total, x, hit
    if best_x < 0:
        return NoLasso(int(A.sum()), n_states, n_edges, "tensor")
    x = best_x
    prefix = _walk_back(problem, d0f, x)
    _, dist0, dist1 = layered(x, best_k)
    cycle = _walk_back_layered(problem, dist0.reshape(Q, -1), dist1.reshape(Q, -1), x, best_k)
    return _finish(problem, prefix, cycle, n_states, n_edges, checked, "tensor")


def _tensor_generalized(
    problem: ProductProblem, mv: TensorMoves, step: _SetMap, back: _SetMap, bfs: Callable[..., np.ndarray],
    one: Callable[[int], np.ndarray], d0f: np.ndarray, reach: np.ndarray, n_states: int, n_edges: int,
) -> LassoSolution | NoLasso:
    """Generalized acceptance on tensors: a breadth-first search per candidate entry ``x`` over the layers
    ``M`` (marks collected), frontiers ``(L, Q, (n,)*N)``; one image per nonempty ``(M, q)``, split by the
    marks of the automaton edge. Bounds and candidate order as in :func:`_generalized_dijkstra`."""
    team = problem.team
    Q = problem.Q
    K = problem.num_sets
    full = problem.full_mask
    beta = problem.beta
    vid = team.valuation_ids.reshape(team.shape)
    marks = problem.marks[vid]  # (n,)*N + (Q, Q, J)
    # out[q] = [(q2, mask, targets)]: team states entered by an edge q -> q2 carrying exactly ``mask``
    out: list[list[tuple[int, int, np.ndarray]]] = [[] for _ in range(Q)]
    heads = np.zeros((K, Q, *team.shape), dtype=bool)
    for q in range(Q):
        for q2 in range(Q):
            mq = marks[..., q, q2, :]
            for m in np.unique(mq[mq >= 0]):
                tgt = (mq == m).any(axis=-1)
                out[q].append((q2, int(m), tgt))
                for i in range(K):
                    if (int(m) >> i) & 1:
                        heads[i, q2] |= tgt
    heads &= reach[None]
    if not heads.reshape(K, -1).any(axis=1).all():
        return NoLasso(0, n_states, n_edges, "tensor")
    n_acc = int(heads.any(axis=0).sum())
    sizes = heads.reshape(K, -1).sum(axis=1)
    n_anchors = int(sizes.min()) if int(sizes.min()) <= ANCHOR_LIMIT else -1
    to = np.array([bfs(heads[i], back).reshape(-1) for i in range(K)], dtype=float)
    frm = np.array([bfs(heads[i], step).reshape(-1) for i in range(K)], dtype=float)
    to[to < 0] = np.inf
    frm[frm < 0] = np.inf
    # flat index q · T + t here (the tensors' order); a cycle has at least one move
    lb_c = np.maximum(_visit_order_bound(to, frm, heads.reshape(K, -1)), 1.0).reshape(Q, team.T)
    lb = np.where(d0f >= 0, d0f + beta * lb_c, np.inf)
    qs, ts = np.nonzero(np.isfinite(lb))
    prod = ts * Q + qs
    order = np.lexsort((prod, d0f[qs, ts], lb[qs, ts]))
    L = 1 << K

    def layered(x: int, limit: float) -> tuple[int, np.ndarray]:
        """BFS from ``(0, x)``; the depth at which ``(full, x)`` is reached (-1: not), and the distances."""
        F = np.zeros((L, Q, *team.shape), dtype=bool)
        F[0] = one(x)
        dist = np.where(F, 0, -1).astype(np.int32)
        k = 0
        while F.any() and k < limit:
            k += 1
            NF = np.zeros_like(F)
            for M in range(L):
                for q in range(Q):
                    if not F[M, q].any():
                        continue
                    img = mv.image(F[M, q])
                    for q2, m, tgt in out[q]:
                        NF[M | m, q2] |= img & tgt
            if NF[full].reshape(Q, -1)[x % Q, x // Q]:
                return k, dist
            NF &= dist < 0
            dist[NF] = k
            F = NF
        return -1, dist

    best, best_x, checked, best_k = np.inf, -1, 0, -1
    for idx in order:
        q, t = int(qs[idx]), int(ts[idx])
        if lb[q, t] >= best:
            break
        x = t * Q + q
        limit = np.floor((best - d0f[q, t]) / beta - 1e-9) if np.isfinite(best) else np.inf
        hit, _ = layered(x, limit)
        checked += 1
        if hit > 0:
            total = d0f[q, t] + beta * hit
            if total < best:
                best, best_x, best_k = total, x, hit
        if checked == 1 and n_anchors > 0:
            # more candidates left below the first lasso's cost than anchors: the anchored search does
            # every candidate at once (one batched BFS level per anchor batch, not one per candidate)
            left = int((lb[qs[order], ts[order]] < best).sum()) - 1
            if left > ANCHOR_FACTOR * n_anchors:
                return _tensor_anchored(problem, mv, out, heads[int(np.argmin(sizes))], d0f, n_states, n_edges,
                                        ub=best)
    if best_x < 0:
        return NoLasso(n_acc, n_states, n_edges, "tensor")
    x = best_x
    prefix = _walk_back(problem, d0f, x)
    _, dist = layered(x, best_k)
    dist = dist.reshape(L, Q, -1)
    # walk back from (full, x) at depth best_k along layered edges to (0, x) at depth 0
    path: list[int] = []
    M, p, want = full, x, best_k - 1
    while want >= 0:
        found = None
        for p0, m in sorted(_marked_predecessors(problem, p)):
            for M0 in range(L):
                if M0 | m == M and dist[M0, p0 % Q, p0 // Q] == want:
                    found = (M0, p0)
                    break
            if found is not None:
                break
        if found is None:  # pragma: no cover - BFS layers guarantee a predecessor
            raise RuntimeError("broken BFS layers")
        M, p = found
        path.append(p)
        want -= 1
    path.reverse()
    return _finish(problem, prefix, path, n_states, n_edges, checked, "tensor")


#: The generalized tensor search may anchor its cycles at the states entered by the rarest mark's edges
#: when there are at most this many of them (:func:`_tensor_anchored`); else one search per candidate entry.
ANCHOR_LIMIT = 4096
#: ... and does once more than this many anchors' worth of candidates are left after the first candidate.
ANCHOR_FACTOR = 1.0
#: Frontier cells (team states × layers × automaton states × anchors) one anchored batch holds.
ANCHOR_BATCH_CELLS = 1 << 23



def _descend(neighbours: Callable[[ProductProblem, int], list[tuple[int, int]]], problem: ProductProblem,
             dist: np.ndarray, M: int, p: int, L: int, Q: int, what: str) -> list[int]:
    """Walk down the layered BFS distances ``dist (L, Q, T)`` from (mask ``M``, state ``p``) to distance 0:
    each step takes the first (sorted) marked neighbour ``(p2, m)`` and mask ``M0`` with ``M0 | m == M`` one
    layer lower. Returns the states entered, in order (the last is the layer-0 state)."""
    out: list[int] = []
    want = int(dist[M, p % Q, p // Q])
    while want > 0:
        found = next(((M0, p2) for p2, m in sorted(neighbours(problem, p)) for M0 in range(L)
                      if M0 | m == M and dist[M0, p2 % Q, p2 // Q] == want - 1), None)
        if found is None:  # pragma: no cover - BFS layers guarantee a neighbour
            raise RuntimeError(f"broken {what} BFS layers")
        M, p = found
        out.append(p)
        want -= 1
    return out

def _tensor_anchored(
    problem: ProductProblem, mv: TensorMoves, out: list[list[tuple[int, int, np.ndarray]]], anchors: np.ndarray,
    d0f: np.ndarray, n_states: int, n_edges: int, *, ub: float = np.inf,
) -> LassoSolution | NoLasso:
    r"""Generalized acceptance on tensors, every candidate entry at once, by anchoring the cycles.

    Every accepting closed walk collects mark ``s`` (the mark whose edges enter the fewest reachable
    states, ``anchors``: ``(Q, (n,)*N)`` bool), so it passes through an anchor ``h``; cut there and at its
    entry ``x``, it is a walk ``x -> h`` collecting marks ``M1`` and a walk ``h -> x`` collecting ``M2``
    with ``M1 | M2 = full``. Hence (exact, unit moves)::

        C(x) = min over anchors h, M1 of  B_h(M1, x) + min over M2 ⊇ full \ M1 of D_h(M2, x)

    ``D_h(M, y)``: the least moves from ``(0, h)`` to ``(M, y)`` in the layered product (forward BFS);
    ``B_h(M, y)``: the least moves of a walk ``y -> h`` whose marks are ``M`` (backward BFS from
    ``(0, h)``, a reversed edge with marks ``m`` going from layer ``M'`` to ``M' | m``: the union of a
    walk's marks does not depend on the order). ``x = h`` is the walk ``D_h(full, h)`` (at least one
    move). All anchors of a batch are searched at once: frontiers ``(L, Q, B) + (n,)*N``, one batched image
    (forward) and pre-image (backward) per level (pre-images of unions: the masked states of every edge
    into the same layer and automaton state are joined first). A lasso through an anchor ``h``, ``x = h``,
    bounds the optimum from above as soon as ``(full, h)`` is reached (``ub``: a lasso's cost known before,
    e.g. the per-candidate search's first); a pair not seen by level ``k`` of both searches costs at least
    ``β · (k + 1)``, so the search stops once that exceeds the bound. Ties: the least total, then the least
    prefix, then the lowest product index ``x``, then the lowest anchor. :func:`_tensor_generalized` hands
    over to it when, after its first candidate, more candidates than anchors are left below that cost.
    """
    team = problem.team
    Q = problem.Q
    K = problem.num_sets
    L = 1 << K
    full = problem.full_mask
    beta = problem.beta
    T = team.T
    shape = team.shape
    qs, ts = np.nonzero(anchors.reshape(Q, -1))
    aidx = np.sort(ts * Q + qs)  # anchors by product index
    d0 = np.where(d0f >= 0, d0f, np.inf).astype(float)  # (Q, T)
    chunk = max(1, ANCHOR_BATCH_CELLS // (T * L * Q))
    lb_cycle = np.full((Q, T), np.inf)  # a lower bound on every state's C(x), over all batches
    best: tuple[float, float, int, int] | None = None
    best_dist: tuple[np.ndarray, np.ndarray] | None = None

    def mapped(X: np.ndarray, fn: _SetMap) -> np.ndarray:
        """``fn`` on every nonempty set of the stack ``X`` (``(L, Q, B) + (n,)*N``), at once."""
        flat = X.reshape(-1, T)
        nz = np.flatnonzero(flat.any(axis=1))
        outp = np.zeros_like(flat)
        if len(nz):
            outp[nz] = fn(flat[nz].reshape(len(nz), *shape)).reshape(len(nz), T)
        return outp.reshape(X.shape)

    def forward(F: np.ndarray) -> np.ndarray:
        img = mapped(F, mv.image)
        NF = np.zeros_like(F)
        for q in range(Q):
            for q2, m, tgt in out[q]:
                for M in range(L):
                    NF[M | m, q2] |= img[M, q] & tgt
        return NF

    def backward(G: np.ndarray) -> np.ndarray:
        U = np.zeros_like(G)
        for q in range(Q):
            for q2, m, tgt in out[q]:
                for M in range(L):
                    U[M | m, q] |= G[M, q2] & tgt
        return mapped(U, mv.preimage)

    for lo in range(0, len(aidx), chunk):
        part = aidx[lo : lo + chunk]
        B = len(part)
        cols = np.arange(B)
        F = np.zeros((L, Q, B, T), dtype=bool)
        F[0, part % Q, cols, part // Q] = True
        F = F.reshape(L, Q, B, *shape)
        G = F.copy()
        df = np.where(F, 0, -1).astype(np.int32)
        db = df.copy()
        k = 0
        while (F.any() or G.any()) and beta * (k + 1) <= ub + 1e-9:
            k += 1
            if F.any():
                F = forward(F) & (df < 0)
                df[F] = k
            if G.any():
                G = backward(G) & (db < 0)
                db[G] = k
            back_home = df.reshape(L, Q, B, T)[full, part % Q, cols, part // Q]
            hit = back_home > 0
            if hit.any():
                ub = min(ub, float((d0[part % Q, part // Q] + beta * back_home)[hit].min()))
        Dn = np.where(df >= 0, df, np.inf).reshape(L, Q, B, T)
        Bn = np.where(db >= 0, db, np.inf).reshape(L, Q, B, T)
        for i in range(K):  # superset closure: Dn[M] = least moves collecting at least M
            for M in range(L):
                if not (M >> i) & 1:
                    np.minimum(Dn[M], Dn[M | 1 << i], out=Dn[M])
        C = np.min([Bn[M1] + Dn[full & ~M1] for M1 in range(L)], axis=0)  # (Q, B, T)
        b_of = np.argmin(C, axis=1)  # (Q, T): the first (lowest) anchor among ties
        Cx = np.take_along_axis(C, b_of[:, None, :], axis=1)[:, 0, :]  # (Q, T)
        # exact where both searches ran out; else a pair not seen has at least k + 1 moves
        np.minimum(lb_cycle, Cx if not (F.any() or G.any()) else np.minimum(Cx, k + 1), out=lb_cycle)
        total = d0 + beta * Cx
        if not np.isfinite(total).any():
            continue
        x_all = np.arange(T)[None, :] * Q + np.arange(Q)[:, None]  # (Q, T) product indices
        order = np.lexsort((x_all.ravel(), d0.ravel(), total.ravel()))
        q, t = divmod(int(order[0]), T)
        cand = (float(total[q, t]), float(d0[q, t]), t * Q + q, lo + int(b_of[q, t]))
        if best is None or cand < best:
            best = cand
            b = int(b_of[q, t])
            best_dist = (df.reshape(L, Q, B, T)[:, :, b, :].copy(), db.reshape(L, Q, B, T)[:, :, b, :].copy())
    if best is None or best_dist is None:
        return NoLasso(int(anchors.sum()), n_states, n_edges, "tensor")
    x = best[2]
    df1, db1 = best_dist  # (L, Q, T) each
    Dn = np.where(df1 >= 0, df1, np.inf)
    Bn = np.where(db1 >= 0, db1, np.inf)
    tx, qx = divmod(x, Q)
    # the split: M1 (walk x -> h) and M2 ⊇ full \ M1 (walk h -> x), least sum, lowest masks on ties
    pairs = [(Bn[M1, qx, tx] + Dn[M2, qx, tx], M1, M2) for M1 in range(L) for M2 in range(L) if full == M1 | M2]
    _, M1, M2 = min(pairs)
    # walk x -> h along the backward distances (down to (0, h)); then h -> x back along the forward ones
    down = _descend(_marked_successors, problem, db1, M1, x, L, Q, "backward")
    part1 = [x, *down][:len(down)]  # x, ..., the state before h (empty when x is h)
    part2 = _descend(_marked_predecessors, problem, df1, M2, x, L, Q, "forward")[::-1]  # h, ..., before x
    prefix = _walk_back(problem, d0f, x)
    sol = _finish(problem, prefix, part1 + part2, n_states, n_edges, len(aidx), "tensor")
    sol.costs = (d0.T.ravel(), np.maximum(lb_cycle, 1.0).T.ravel())  # flat t · Q + q, for the lap search
    return sol


def _marked_successors(problem: ProductProblem, p: int) -> list[tuple[int, int]]:
    """``(p2, mask)`` for every product edge ``p -> p2`` (generalized acceptance)."""
    Q = problem.Q
    t, q = divmod(p, Q)
    out = []
    for t2 in problem.team.moves_from(t):
        v = problem.team.valuation_ids[t2]
        for q2 in range(Q):
            for m in problem.marks[v, q, q2]:
                if m >= 0:
                    out.append((t2 * Q + q2, int(m)))
    return out


def _marked_predecessors(problem: ProductProblem, p: int) -> list[tuple[int, int]]:
    """``(p0, mask)`` for every product edge ``p0 -> p`` (generalized acceptance)."""
    Q = problem.Q
    t, q = divmod(p, Q)
    v = problem.team.valuation_ids[t]
    out = []
    for t0 in problem.team.moves_to(t):
        for q0 in range(Q):
            for m in problem.marks[v, q0, q]:
                if m >= 0:
                    out.append((t0 * Q + q0, int(m)))
    return out


def _back_levels(back: _SetMap, A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Backward BFS from the set ``A`` (``(Q, (n,)*N)`` bool): ``(d(x, A), R(x))`` as ``(Q, T)`` floats.

    ``R(x)`` = one move, then the distance to ``A``: ``1 + min over successors y of d(y, A)``, a lower
    bound on any cycle through an accepting ``x`` (inf where none). The pre-image of the states at
    distance ``k - 1`` holds every state with a successor there, so a state first found in it has
    ``R = k``.
    """
    Q = A.shape[0]
    dist = np.full(A.shape, np.inf)
    dist[A] = 0.0
    ret = np.full(A.shape, np.inf)
    F = A.copy()
    k = 0
    while F.any():
        k += 1
        P = back(F)
        ret[P & np.isinf(ret)] = k
        F = P & np.isinf(dist)
        dist[F] = k
    return dist.reshape(Q, -1), ret.reshape(Q, -1)


def _walk_back_layered(problem: ProductProblem, dist0: np.ndarray, dist1: np.ndarray, x: int, k: int) -> list[int]:
    """The cycle ``x, ...`` of ``k`` moves found by the two-layer BFS (without the final return to ``x``)."""
    Q = problem.Q
    acc = problem.accepting
    path: list[int] = []
    lay, p, want = 1, x, k - 1
    while True:
        found = None
        for p0 in sorted(_predecessors(problem, p)):
            options = []
            if lay == 1:
                options.append((1, p0))
                if acc[p % Q]:
                    options.append((0, p0))
            elif not acc[p % Q]:
                options.append((0, p0))
            for l0, pp in options:
                d = (dist1 if l0 else dist0)[pp % Q, pp // Q]
                if d == want:
                    found = (l0, pp)
                    break
            if found is not None:
                break
        if found is None:  # pragma: no cover - BFS layers guarantee a predecessor
            raise RuntimeError("broken BFS layers")
        lay, p = found
        path.append(p)
        if want == 0:
            break
        want -= 1
    path.reverse()
    return path


def _tensor_anchor(
    problem: ProductProblem, step: _SetMap, back: _SetMap, bfs: Callable[[np.ndarray], np.ndarray],
    one: Callable[[int], np.ndarray], d0f: np.ndarray, A: np.ndarray, n_states: int, n_edges: int,
) -> LassoSolution | NoLasso:
    """The ``"anchor"`` objective on tensors: prefix to an accepting ``a``, the shortest cycle through ``a``."""
    team = problem.team
    Q = problem.Q
    acc_reach = A.reshape(Q, -1)
    qs, ts = np.nonzero(acc_reach)
    # lower bound on cyc(a): one move to a successor, then the distance h to the nearest accepting state.
    # Backward BFS from all accepting states; the pre-image of layer h = k-1 holds every state with a
    # successor at h = k-1, so an accepting state first seen there has lb = k.
    F = np.zeros((Q, *team.shape), dtype=bool)
    F[problem.accepting] = team.valid.reshape(team.shape)
    seen = F.copy()
    lb_arr = np.full((Q, team.T), np.inf)
    pending = acc_reach.copy()
    k = 0
    while F.any() and pending.any():
        k += 1
        P = back(F).reshape(Q, -1)
        hit = P & pending
        lb_arr[hit] = k
        pending &= ~hit
        F = (P & ~seen.reshape(Q, -1)).reshape(F.shape)
        seen |= F
    lb = lb_arr[qs, ts]
    dcand = d0f[qs, ts].astype(float)
    prod = ts * Q + qs
    key = dcand + problem.beta * lb
    order = np.lexsort((prod, dcand, key))

    def depth_to(a: int, limit: float) -> int:
        F = one(a)
        dist = np.where(F, 0, -1).astype(np.int32)
        k = 0
        while F.any() and k < limit:
            k += 1
            F = step(F)
            if F.reshape(Q, -1)[a % Q, a // Q]:
                return k
            F &= dist < 0
            dist[F] = k
        return -1

    best, best_a, checked = np.inf, -1, 0
    for idx in order:
        if key[idx] >= best:
            break
        if not np.isfinite(lb[idx]):
            continue
        a = int(prod[idx])
        limit = np.floor((best - dcand[idx]) / problem.beta - 1e-9) if np.isfinite(best) else np.inf
        hit = depth_to(a, limit)
        checked += 1
        if hit > 0:
            total = dcand[idx] + problem.beta * hit
            if total < best:
                best, best_a = total, a
    if best_a < 0:
        return NoLasso(len(ts), n_states, n_edges, "tensor")
    prefix = _walk_back(problem, d0f, best_a)
    daf = bfs(one(best_a)).reshape(Q, -1)
    # the cycle's last state p has a move into best_a and the least distance from best_a
    last, last_d = -1, None
    for p in sorted(_predecessors(problem, best_a)):
        dp = int(daf[p % Q, p // Q])
        if dp >= 0 and (last_d is None or dp < last_d):
            last, last_d = p, dp
    cycle = [*_walk_back(problem, daf, last), last]
    return _finish(problem, prefix, cycle, n_states, n_edges, checked, "tensor")


def _predecessors(problem: ProductProblem, p: int) -> list[int]:
    Q = problem.Q
    t, q = divmod(p, Q)
    out = []
    for t0 in problem.team.moves_to(t):
        v = problem.team.valuation_ids[t]
        for q0 in range(Q):
            if problem.table[v, q0, q]:
                out.append(t0 * Q + q0)
    return out


def _walk_back(problem: ProductProblem, distf: np.ndarray, target: int) -> list[int]:
    """States from a source to just before ``target`` along strictly decreasing BFS distance."""
    Q = problem.Q
    path = [target]
    while distf[path[-1] % Q, path[-1] // Q] > 0:
        p = path[-1]
        dp = distf[p % Q, p // Q]
        for p0 in sorted(_predecessors(problem, p)):
            if distf[p0 % Q, p0 // Q] == dp - 1:
                path.append(p0)
                break
        else:  # pragma: no cover - BFS layers guarantee a predecessor
            raise RuntimeError("broken BFS layers")
    path.reverse()
    return path[:-1]


# -- dense engine (small products) ----------------------------------------------------------------------------
#: The dense engine is used up to this many product states (valid team states × automaton states).
DENSE_LIMIT = 240


def solve_dense(problem: ProductProblem, init: list[int]) -> LassoSolution | NoLasso:
    """Optimal lasso by all-pairs shortest paths (Floyd–Warshall) on the product; small products only."""
    from scipy.sparse.csgraph import floyd_warshall

    team = problem.team
    Q = problem.Q
    states = np.flatnonzero(team.valid)
    S = len(states)
    if S * Q > 4 * DENSE_LIMIT:
        raise ValueError(f"product too large for the dense engine: {S * Q} states")
    if problem.generalized:
        # the layered product only: every product path lifts to one from layer 0, so d0 is the least
        # distance over the layers from (0, init), and its predecessors project onto product paths
        L = problem.gen_layered()
        N = team.T * Q
        DL, PL, _ = dijkstra(L, indices=init, min_only=True, return_predecessors=True)
        DL = DL.reshape(-1, N)
        layer = np.argmin(DL, axis=0)
        d0 = DL[layer, np.arange(N)]
        reach = np.isfinite(d0)
        cnt = np.diff(L.indptr[: N + 1])  # layer 0 holds one copy of every product edge
        if problem.marks is not None and problem.marks.shape[-1] > 1:  # parallel edges: count pairs once
            rows = np.repeat(np.arange(N), cnt)
            pairs = np.unique(rows * N + L.indices[: L.indptr[N]] % N)
            n_edges = int(reach[pairs // N].sum())
        else:
            n_edges = int(cnt[reach].sum())

        def prefix_dense(x: int) -> list[int]:
            return [v % N for v in _path(PL, int(layer[x]) * N + x)][:-1]

        return _generalized_dijkstra(problem, d0, prefix_dense, reach, int(reach.sum()), n_edges, "dense")
    src, dst, w = team.edges(cost=problem.cost)
    pos = np.full(team.T, -1)
    pos[states] = np.arange(S)
    Tm = problem.table[team.valuation_ids[states]]  # (S, Q, Q): automaton moves on entering each state
    ls, ld = pos[src], pos[dst]
    # product edges (s, q) -> (s2, q2) for every team move s -> s2 and q2 in delta(q, val(s2))
    e, q, q2 = np.nonzero(Tm[ld])  # over team edges e
    N = S * Q
    r = ls[e] * Q + q
    c = ld[e] * Q + q2
    Wsp = csr_matrix((w[e], (r, c)), shape=(N, N))  # stored zeros are edges (0 m stays)
    Wd = np.full((N, N), np.inf)
    Wd[r, c] = w[e]
    D, pred = floyd_warshall(Wsp, directed=True, return_predecessors=True)
    init_local = [int(pos[p // Q]) * Q + p % Q for p in init if pos[p // Q] >= 0]
    Dinit = D[init_local]  # Floyd–Warshall leaves 0 on the diagonal
    d0 = Dinit.min(axis=0)
    src_of = np.asarray(init_local)[np.argmin(Dinit, axis=0)]
    reach = np.isfinite(d0)
    A = np.tile(problem.accepting, S) & reach
    n_states = int(reach.sum())
    n_edges = int(np.isfinite(Wd[reach]).sum())
    if not A.any():
        return NoLasso(0, n_states, n_edges, "dense")
    # cyc(x) = min over p with an edge p -> x of D[x, p] + W[p, x]  (D[x, x] = 0: the self-loop)
    cyc_via = D + Wd.T  # (N, N): [x, p]
    cyc = cyc_via.min(axis=1)
    acc_idx = np.flatnonzero(A)
    if problem.objective == "anchor":
        C = np.where(A, cyc, np.inf)
        via = np.full(N, -1)
    else:
        through = D[:, acc_idx] + D[acc_idx, :].T  # (N, K): x -> a -> x
        k_best = np.argmin(through, axis=1)
        C = np.where(A, cyc, through[np.arange(N), k_best])
        via = np.where(A, -1, acc_idx[k_best])
    total = np.where(reach, d0 + problem.beta * C, np.inf)
    if not np.isfinite(total).any():
        return NoLasso(int(A.sum()), n_states, n_edges, "dense")
    idx = np.arange(N)
    x = int(idx[np.lexsort((idx, d0, total))][0])

    def walk(i: int, j: int) -> list[int]:
        """Local states of the shortest path i → j, without j."""
        out = []
        while j != i:
            j = int(pred[i, j])
            out.append(j)
        return out[::-1]

    s0 = int(src_of[x])
    prefix_local = walk(s0, x) if x != s0 else []
    if via[x] < 0:
        p_last = int(np.argmin(cyc_via[x]))
        cycle_local = [x] if p_last == x else [*walk(x, p_last), p_last]
    else:
        a = int(via[x])
        cycle_local = [*walk(x, a), *walk(a, x)]
    to_global = lambda v: int(states[v // Q]) * Q + v % Q  # noqa: E731
    out = _finish(problem, [to_global(v) for v in prefix_local], [to_global(v) for v in cycle_local],
                  n_states, n_edges, len(acc_idx), "dense")
    if problem.objective == "lasso":  # for the lap search
        flat = (states[:, None] * Q + np.arange(Q)).ravel()  # local -> flat product index
        d0g, Cg = np.full(team.T * Q, np.inf), np.full(team.T * Q, np.inf)
        d0g[flat], Cg[flat] = d0, np.where(reach, C, np.inf)
        out.costs = (d0g, Cg)
    return out
