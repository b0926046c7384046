"""Optimal accepting lassos in the product of a team transition system with a Büchi automaton.

Product states are pairs ``(t, q)`` of a team state and an automaton state, flattened as
``p = t · Q + q``. The automaton reads the valuation of every visited team state, the start included:
the initial product states are ``(t0, q)`` for ``q`` in the given automaton states (by default the
successors of the automaton's initial state on the start valuation), and ``(t, q) → (t', q')`` whenever
``t → t'`` is a team move and ``q'`` is a successor of ``q`` on the valuation of ``t'``.

Objective (exact): over every accepting product state ``a`` reachable from an initial state,

    cost(a) = d(init, a) + β · cyc(a),

where ``d`` is the least cost of a path (moves, or metres) and ``cyc(a)`` the least cost of a cycle of at
least one move from ``a`` back to ``a``; the plan minimises ``cost(a)`` over ``a``. This is the
prefix–suffix form of the thesis (algorithm 5.1) with both parts optimal jointly: the prefix ends where
the suffix starts, at an accepting state. Ties are broken by the candidate order (lower ``d(init, a)``,
then lower product index), so results are deterministic.

Three engines compute the same objective (tests check they agree, and agree with brute force):

* :func:`solve_dense` (small products, e.g. one robot): the product over all valid team states as a dense
  matrix, Floyd–Warshall all-pairs costs, then ``cost(a)`` for every accepting ``a`` at once;

* :func:`solve_explicit` builds the product's edge list with numpy (every valid team state) and runs
  scipy's Dijkstra from the initial states, with candidates pruned by
  ``d(init, a) + β · cyc_lb(a) >= best`` and each cycle search bounded by ``(best - d(init, a)) / β``.
* :func:`solve_tensor` (unit moves only) builds the product on the fly and never lists edges: breadth-first
  frontiers from the initial states are boolean tensors of shape ``(Q, n, ..., n)``, a team move is one
  matrix product per robot axis (collisions masked, swaps removed by inclusion–exclusion over matchings
  of robot pairs, exact because sources are collision-free), the automaton step is a per-valuation
  successor table indexed by the target's valuation id. The lower bound ``cyc_lb(a)`` = one move plus the
  backward-BFS distance to the accepting set prunes candidates; the first candidate is usually optimal.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from hiercon_mj.planning.team import TeamSystem

#: Added to every move's cost in metres mode so that zero-cost moves (a team that stays) remain edges for
#: scipy's Dijkstra (which drops explicit zeros); ties are then broken toward fewer moves. Reported costs
#: are recomputed without it.
_EPS = 1e-9


@dataclasses.dataclass
class LassoSolution:
    """An optimal lasso: ``prefix`` then ``cycle`` (repeated), each a list of ``(team state, q)``.

    ``cycle[0]`` is accepting; the move after ``cycle[-1]`` returns to ``cycle[0]``; the move after
    ``prefix[-1]`` (if any) enters ``cycle[0]``.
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


@dataclasses.dataclass
class NoLasso:
    """No accepting lasso: ``reachable_accepting`` says whether accepting states were reachable at all."""

    reachable_accepting: int
    product_states: int
    product_edges: int
    engine: str


class ProductProblem:
    """The data both engines share.

    Args:
        team: the team transition system.
        table: ``(V, Q, Q)`` bool automaton transitions per team valuation id.
        accepting: ``(Q,)`` bool accepting automaton states.
        beta: weight of the cycle cost (> 0).
        cost: ``"moves"`` or ``"distance"`` (metres).
    """

    def __init__(
        self, team: TeamSystem, table: np.ndarray, accepting: np.ndarray, *, beta: float, cost: str
    ) -> None:
        if not beta > 0:
            raise ValueError(f"`beta` must be positive, got {beta!r}")
        if cost not in ("moves", "distance"):
            raise ValueError(f"`cost` must be 'moves' or 'distance', got {cost!r}")
        self.team = team
        self.table = np.asarray(table, dtype=bool)
        self.Q = self.table.shape[1]
        self.accepting = np.asarray(accepting, dtype=bool)
        self.beta = float(beta)
        self.cost = cost
        self._graph: csr_matrix | None = None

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

    # -- explicit engine ------------------------------------------------------------------------------------
    def graph(self) -> csr_matrix:
        """The product's edge matrix (built once): ``(T·Q, T·Q)`` CSR, weights = move costs (+ ε in metres)."""
        if self._graph is None:
            s, d, w = self.team.edges(cost=self.cost)
            vid = self.team.valuation_ids[d]
            rows, cols, data = [], [], []
            Q = self.Q
            for q in range(Q):
                for q2 in range(Q):
                    m = self.table[vid, q, q2]
                    if m.any():
                        rows.append(s[m] * Q + q)
                        cols.append(d[m] * Q + q2)
                        data.append(w[m] + (_EPS if self.cost == "distance" else 0.0))
            N = self.team.T * Q
            if rows:
                r, c, x = np.concatenate(rows), np.concatenate(cols), np.concatenate(data)
            else:
                r = c = np.zeros(0, dtype=np.int64)
                x = np.zeros(0)
            self._graph = csr_matrix((x, (r, c)), shape=(N, N))
        return self._graph


def _path(pred: np.ndarray, target: int) -> list[int]:
    out = [target]
    while pred[out[-1]] >= 0:
        out.append(int(pred[out[-1]]))
    return out[::-1]


def solve_explicit(problem: ProductProblem, init: list[int]) -> LassoSolution | NoLasso:
    """Optimal lasso with scipy's Dijkstra on the explicit product (see the module doc for the objective)."""
    G = problem.graph()
    GT = G.T.tocsr()
    d0, pred0, _ = dijkstra(G, indices=init, min_only=True, return_predecessors=True)
    reach = np.isfinite(d0)
    acc_mask = np.tile(problem.accepting, problem.team.T) & reach
    cand = np.flatnonzero(acc_mask)
    n_states = int(reach.sum())
    n_edges = int(G[reach].nnz)
    if len(cand) == 0:
        return NoLasso(0, n_states, n_edges, "explicit")
    # lower bound on cyc(a): the cheapest edge into a
    lb = np.array([GT.data[GT.indptr[a] : GT.indptr[a + 1]].min() if GT.indptr[a + 1] > GT.indptr[a] else np.inf
                   for a in cand])
    key = d0[cand] + problem.beta * lb
    order = np.lexsort((cand, d0[cand], key))
    best = np.inf
    best_a = -1
    checked = 0
    for idx in order:
        a = int(cand[idx])
        if not np.isfinite(lb[idx]) or key[idx] >= best:
            if key[idx] >= best:
                break
            continue
        limit = (best - d0[a]) / problem.beta if np.isfinite(best) else np.inf
        da = dijkstra(G, indices=a, limit=limit)
        checked += 1
        preds = GT.indices[GT.indptr[a] : GT.indptr[a + 1]]
        if len(preds) == 0:
            continue
        cyc_vals = da[preds] + GT.data[GT.indptr[a] : GT.indptr[a + 1]]
        cyc = float(cyc_vals.min())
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
    """Images and pre-images of sets of team states under one team move, as boolean tensors ``(n,)*N``."""

    def __init__(self, team: TeamSystem) -> None:
        self.team = team
        self.A = team.adj.astype(np.float32)
        self.shape = team.shape
        self.valid = team.valid.reshape(self.shape)
        R = team.R
        W = team.adj & team.adj.T
        np.fill_diagonal(W, False)
        self.W = W.astype(np.float32)
        pairs = list(itertools.combinations(range(R), 2))
        self.matchings: list[tuple[tuple[int, int], ...]] = []
        if team.forbid_swaps:
            for k in range(1, R // 2 + 1):
                for m in itertools.combinations(pairs, k):
                    if len({x for p in m for x in p}) == 2 * k:
                        self.matchings.append(m)

    def _dilate(self, X: np.ndarray, axes: list[int], M: np.ndarray) -> np.ndarray:
        if X.ndim == 1:
            return M @ X if axes else X
        n = self.team.n
        sel = set(axes)
        # Rotate the axes: the leading axis is multiplied with one contiguous GEMM (n, n) x (n, rest) and
        # then moved last; after N rotations every axis is back in place.
        X = np.ascontiguousarray(X)
        for ax in range(self.team.R):
            if ax in sel:
                X = (M @ X.reshape(n, -1)).reshape(self.shape)
            X = np.ascontiguousarray(np.moveaxis(X, 0, -1))
        return X

    def _swap_term(self, X: np.ndarray, m: tuple[tuple[int, int], ...], M: np.ndarray) -> np.ndarray:
        R = self.team.R
        perm = list(range(R))
        for i, j in m:
            perm[i], perm[j] = j, i
        Z = np.transpose(X, perm)
        for i, j in m:
            shape = [1] * R
            shape[i] = shape[j] = self.team.n
            Z = Z * self.W.reshape(shape)
        others = [k for k in range(R) if all(k not in p for p in m)]
        return self._dilate(Z, others, M)

    def _count(self, X: np.ndarray, M: np.ndarray) -> np.ndarray:
        """Number of allowed moves from (``M = A.T``) or into (``M = A``) the valid states of ``X``."""
        Xf = (X & self.valid).astype(np.float32)
        total = self._dilate(Xf, list(range(self.team.R)), M)
        for m in self.matchings:
            sign = -1.0 if len(m) % 2 == 1 else 1.0
            total = total + sign * self._swap_term(Xf, m, M)
        return np.where(self.valid, total, 0.0)

    def _apply(self, X: np.ndarray, M: np.ndarray) -> np.ndarray:
        return self._count(X, M) > 0.5

    def moves_into(self, X: np.ndarray) -> np.ndarray:
        """``(n,)*N`` float: for each team state, the number of allowed moves into it from the set ``X``."""
        return self._count(X, self.A.T)

    def image(self, X: np.ndarray) -> np.ndarray:
        """Team states reachable in one move from the set ``X`` (bool ``(n,)*N``)."""
        return self._apply(X, self.A.T)

    def preimage(self, Y: np.ndarray) -> np.ndarray:
        """Team states with a move into the set ``Y``."""
        return self._apply(Y, self.A)


def solve_tensor(problem: ProductProblem, init: list[int]) -> LassoSolution | NoLasso:
    """Optimal lasso for unit move costs by breadth-first search on boolean tensors (no edge lists)."""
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

    def bfs(sources: np.ndarray, limit: float = np.inf, target: int | None = None) -> tuple[np.ndarray, int]:
        """Distances (Q, (n,)*N) (-1 unreached) from the set ``sources``; returns (dist, hit depth)."""
        dist = np.full(sources.shape, -1, dtype=np.int32)
        dist[sources] = 0
        F = sources.copy()
        k = 0
        while F.any() and k < limit:
            k += 1
            F = step(F)
            if target is not None and F.reshape(-1)[target]:
                return dist, k
            F &= dist < 0
            dist[F] = k
        return dist, -1

    def flat(p: int) -> int:
        t, q = divmod(p, Q)
        return q * team.T + t  # index into arrays of shape (Q, T)

    src = np.zeros((Q, *team.shape), dtype=bool)
    for p in init:
        src.reshape(Q, -1)[p % Q, p // Q] = True
    d0, _ = bfs(src)
    d0f = d0.reshape(Q, -1)
    acc_reach = (d0f >= 0) & acc[:, None]
    qs, ts = np.nonzero(acc_reach)
    n_states = int((d0f >= 0).sum())
    reach = (d0 >= 0)
    n_edges = 0
    for q in range(Q):
        if reach[q].any():
            cnt = mv.moves_into(reach[q])
            for q2 in range(Q):
                n_edges += int(round(float(cnt[SQ[q, q2]].sum())))
    if len(ts) == 0:
        return NoLasso(0, n_states, n_edges, "tensor")
    # lower bound on cyc(a): one move to a successor, then the distance h to the nearest accepting state.
    # Backward BFS from all accepting states; the pre-image of layer h = k-1 holds every state with a
    # successor at h = k-1, so an accepting state first seen there has lb = k.
    F = np.zeros((Q, *team.shape), dtype=bool)
    F[acc] = team.valid.reshape(team.shape)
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
    best, best_a, checked = np.inf, -1, 0
    for idx in order:
        if key[idx] >= best:
            break
        if not np.isfinite(lb[idx]):
            continue
        a = int(prod[idx])
        limit = np.floor((best - dcand[idx]) / problem.beta - 1e-9) if np.isfinite(best) else np.inf
        one = np.zeros((Q, *team.shape), dtype=bool)
        one.reshape(Q, -1)[a % Q, a // Q] = True
        _, hit = bfs(one, limit=limit, target=flat(a))
        checked += 1
        if hit > 0:
            total = dcand[idx] + problem.beta * hit
            if total < best:
                best, best_a = total, a
    if best_a < 0:
        return NoLasso(len(ts), n_states, n_edges, "tensor")
    # reconstruct: prefix by walking d0 backwards, cycle by a BFS from best_a and walking back
    prefix = _walk_back(problem, d0f, best_a)
    one = np.zeros((Q, *team.shape), dtype=bool)
    one.reshape(Q, -1)[best_a % Q, best_a // Q] = True
    da, _ = bfs(one)
    daf = da.reshape(Q, -1)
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
    """Optimal lasso by all-pairs shortest paths (Floyd–Warshall) on the dense product; small products only."""
    from scipy.sparse.csgraph import floyd_warshall

    team = problem.team
    Q = problem.Q
    states = np.flatnonzero(team.valid)
    S = len(states)
    if S * Q > 4 * DENSE_LIMIT:
        raise ValueError(f"product too large for the dense engine: {S * Q} states")
    # team moves among valid states, with costs
    src, dst, w = team.edges(cost=problem.cost)
    pos = np.full(team.T, -1)
    pos[states] = np.arange(S)
    M = np.zeros((S, S))
    M[pos[src], pos[dst]] = w + (_EPS if problem.cost == "distance" else 0.0)
    Tm = problem.table[team.valuation_ids[states]]  # (S, Q, Q): automaton moves on entering each state
    # W[s, q, s2, q2] = M[s, s2] if q2 in delta(q, val(s2))
    W = M[:, None, :, None] * np.moveaxis(Tm, 0, 1)[None, :, :, :]
    N = S * Q
    W = W.reshape(N, N)
    D, pred = floyd_warshall(W, directed=True, return_predecessors=True)
    # flat index here: s * Q + q over valid states; map the caller's init (t * Q + q)
    init_local = [int(pos[p // Q]) * Q + p % Q for p in init if pos[p // Q] >= 0]
    Dinit = D[init_local]  # Floyd–Warshall leaves 0 on the diagonal
    d0 = Dinit.min(axis=0)
    src_of = np.asarray(init_local)[np.argmin(Dinit, axis=0)]
    reach = np.isfinite(d0)
    acc = np.tile(problem.accepting, S) & reach
    n_states = int(reach.sum())
    n_edges = int((W[reach] > 0).sum())
    cand = np.flatnonzero(acc)
    if len(cand) == 0:
        return NoLasso(0, n_states, n_edges, "dense")
    # cyc(a) = min over p with an edge p -> a of D[a, p] + W[p, a]   (D[a, a] = 0 for the self-loop)
    Daa = D.copy()
    np.fill_diagonal(Daa, 0.0)
    edge = W > 0
    cyc_mat = np.where(edge.T[cand], Daa[cand] + W.T[cand], np.inf)  # (K, N): via predecessor p
    cyc = cyc_mat.min(axis=1)
    total = d0[cand] + problem.beta * cyc
    if not np.isfinite(total).any():
        return NoLasso(len(cand), n_states, n_edges, "dense")
    order = np.lexsort((cand, d0[cand], total))
    k = int(order[0])
    a = int(cand[k])
    p_last = int(np.argmin(cyc_mat[k]))

    def walk(i: int, j: int) -> list[int]:
        """Local states of the shortest path i → j, without j."""
        out = []
        while j != i:
            j = int(pred[i, j])
            out.append(j)
        return out[::-1]

    s0 = int(src_of[a])
    prefix_local = walk(s0, a) if a != s0 else []
    cycle_local = [a] if p_last == a else [*walk(a, p_last), p_last]
    to_global = lambda x: int(states[x // Q]) * Q + x % Q  # noqa: E731
    return _finish(problem, [to_global(x) for x in prefix_local], [to_global(x) for x in cycle_local],
                   n_states, n_edges, len(cand), "dense")
