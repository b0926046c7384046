"""The team transition system: N robots on one S3, synchronous moves, robot-indexed propositions.

Team states are tuples of cell indices ``(c_1, ..., c_N)``, flattened C-order into ``t = Σ c_i n^(N-i)``
over ``n`` cells. Every robot takes one S3 transition per team move (staying is the self-loop). With
``forbid_collisions`` no two robots share a cell; with ``forbid_swaps`` no robots *follow each other
around a cycle* in one move (:func:`following_cycles`; a swap is the 2-cycle).

**The rotation rule.** Robot ``i`` *follows* robot ``j`` in a move when it enters the cell ``j`` occupies
at the move's start (``dst_i = src_j ≠ src_i``). A move is forbidden when some robots ``i_1, ..., i_k``
(``k >= 2``) follow each other around a cycle: ``i_1`` enters ``i_2``'s cell, ``i_2`` enters ``i_3``'s,
..., ``i_k`` enters ``i_1``'s (``k = 2``: a swap). Chains of followers stay allowed. Why this suffices for
lock-step execution with cell exclusion (``run.exclusive_cells``: a robot does not enter a cell another
robot still occupies, :func:`hiercon_mj.runtime.executor.hold_decisions`): with no shared cell at the start
and none at the end, every robot that enters an occupied cell follows exactly one robot, and that one
moves too (else two robots share its cell at the end). The follow relation is then a function on the
moving robots whose graph is a set of disjoint chains ``i_1 -> i_2 -> ... -> i_k -> (an empty cell)``
— no cycles by the rule. Executed head first (``i_k`` moves into the empty cell, then ``i_(k-1)`` into the
cell ``i_k`` left, ...: what the runtime's holds do, a follower waits until its leader's cell is free), no
two robots ever share a cell during the step. A cycle has no head: every robot waits for another, the
runtime can only release them together (``deadlocks_released``) and two robots share a cell on the way,
which the lock-step word (and P3) does not allow. Forbidding following altogether (no robot enters a cell
occupied at the step's start) would be simpler to encode but costs moves: a team in a corridor must then
open gaps before it can advance (``tests/test_planning_cycles.py`` measures it).

Propositions of a team configuration (its *valuation*):

* ``b_i`` — robot ``i`` (1-based, in team order) is in a cell labelled ``b``;
* ``b`` — team level: at least one robot is in a ``b`` cell (for one robot, the same as ``b_1``).
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Sequence
from functools import cached_property

import networkx as nx
import numpy as np

from hiercon_mj.errors import PlanningError, SpecError

_INDEXED = re.compile(r"^(?P<label>[a-z][a-z0-9]*)_(?P<index>[0-9]+)$")


def robot_ap(label: str, robot: int) -> str:
    """The robot-indexed proposition of ``label`` for robot number ``robot`` (1-based): ``b_1``."""
    return f"{label}_{robot}"


def following_cycles(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Which team moves have robots following each other around a cycle (the rotation rule, module doc).

    Args:
        src: ``(M, N)`` int, each move's start cells (cell indices, robot order).
        dst: ``(M, N)`` int, its end cells.

    Returns:
        ``(M,)`` bool: some robots ``i_1 .. i_k`` (``k >= 2``) with ``dst[i_j] = src[i_(j+1)] ≠ src[i_j]``
        cyclically. With shared start cells (collisions allowed) this is a directed cycle of the cells the
        moving robots join (``c -> c'`` for a robot moving ``c`` to ``c'``), the same statement.

    Raises:
        ValueError: ``src`` and ``dst`` of different shapes (both are named with their shapes).
    """
    src = np.asarray(src)
    dst = np.asarray(dst)
    if src.shape != dst.shape or src.ndim != 2:
        raise ValueError(f"`src` and `dst` must both be (M, N), got {src.shape} and {dst.shape}")
    R = src.shape[1]
    if R < 2 or len(src) == 0:
        return np.zeros(len(src), dtype=bool)
    # rel[m, i, j]: robot i follows robot j (enters the cell j starts in, and i moves)
    rel = (dst[:, :, None] == src[:, None, :]) & (src[:, :, None] != src[:, None, :])
    reach = rel.copy()
    span = 1
    while span < R:  # transitive closure by squaring: paths of up to 2 * span follow steps
        reach |= np.matmul(reach, reach)
        span *= 2
    return np.diagonal(reach, axis1=1, axis2=2).any(axis=1)


class TeamSystem:
    """N copies of one S3 moving synchronously.

    Args:
        s3: the cell graph (:func:`~hiercon_mj.planning.s3.build_s3`): nodes with ``label``, edges with
            ``distance`` [m].
        num_robots: team size N >= 1.
        forbid_collisions: no two robots in one cell.
        forbid_swaps: no robots following each other around a cycle in one move (a swap, or a rotation
            of 3 or more; module doc).
    """

    def __init__(
        self, s3: nx.DiGraph, num_robots: int, *, forbid_collisions: bool = True, forbid_swaps: bool = True
    ) -> None:
        if num_robots < 1:
            raise ValueError(f"`num_robots` must be at least 1, got {num_robots!r}")
        self.cells: tuple[str, ...] = tuple(s3.nodes)
        self.n = len(self.cells)
        self.R = int(num_robots)
        self.forbid_collisions = bool(forbid_collisions) and self.R > 1
        self.forbid_swaps = bool(forbid_swaps) and self.R > 1
        if self.forbid_collisions and self.n < self.R:
            raise PlanningError(f"{self.R} robots cannot occupy {self.n} cells without sharing one")
        self.index = {c: i for i, c in enumerate(self.cells)}
        self.adj = np.zeros((self.n, self.n), dtype=bool)
        self.dist = np.full((self.n, self.n), np.inf)
        for u, v, data in s3.edges(data=True):
            self.adj[self.index[u], self.index[v]] = True
            self.dist[self.index[u], self.index[v]] = float(data.get("distance", 1.0))
        labels = sorted({lab for _, lab in s3.nodes(data="label") if lab is not None})
        self.labels: tuple[str, ...] = tuple(labels)
        lab_idx = {lab: k + 1 for k, lab in enumerate(labels)}
        self.cell_label = np.array([lab_idx.get(s3.nodes[c].get("label"), 0) for c in self.cells], dtype=np.int64)
        self.T = self.n**self.R
        self.shape = (self.n,) * self.R

    # -- indexing ---------------------------------------------------------------------------------------
    def encode(self, cells: Sequence[str | int]) -> int:
        """Flat team-state index of a tuple of cell names (or indices)."""
        if len(cells) != self.R:
            raise PlanningError(f"a team state needs {self.R} cells, got {len(cells)}: {list(cells)!r}")
        t = 0
        for c in cells:
            if isinstance(c, str):
                if c not in self.index:
                    raise PlanningError(f"unknown cell {c!r}; cells: {', '.join(self.cells)}")
                c = self.index[c]
            t = t * self.n + int(c)
        return t

    def decode(self, t: int) -> tuple[int, ...]:
        """Cell indices of flat team state ``t``."""
        return tuple(int(x) for x in np.unravel_index(int(t), self.shape))

    def names_of(self, t: int) -> tuple[str, ...]:
        """Cell names of flat team state ``t``."""
        return tuple(self.cells[c] for c in self.decode(t))

    @cached_property
    def coords(self) -> np.ndarray:
        """``(T, N)`` cell index of each robot in each team state."""
        return np.stack(np.unravel_index(np.arange(self.T), self.shape), axis=1)

    @cached_property
    def valid(self) -> np.ndarray:
        """``(T,)`` bool: team states allowed (no shared cell when collisions are forbidden)."""
        if not self.forbid_collisions:
            return np.ones(self.T, dtype=bool)
        c = self.coords
        ok = np.ones(self.T, dtype=bool)
        for i, j in itertools.combinations(range(self.R), 2):
            ok &= c[:, i] != c[:, j]
        return ok

    # -- valuations ---------------------------------------------------------------------------------------
    @cached_property
    def valuation_ids(self) -> np.ndarray:
        """``(T,)`` index into :attr:`valuations` of each team state (mixed radix over cell labels)."""
        base = len(self.labels) + 1
        lab = self.cell_label[self.coords]  # (T, N)
        weights = base ** np.arange(self.R - 1, -1, -1)
        return lab @ weights

    @cached_property
    def valuations(self) -> list[frozenset[str]]:
        """Every possible team valuation, indexed by :attr:`valuation_ids`."""
        base = len(self.labels) + 1
        out = []
        for combo in itertools.product(range(base), repeat=self.R):
            props: set[str] = set()
            for i, k in enumerate(combo):
                if k:
                    props.add(robot_ap(self.labels[k - 1], i + 1))
                    props.add(self.labels[k - 1])
            out.append(frozenset(props))
        return out

    def valuation(self, cells: Sequence[str | int]) -> frozenset[str]:
        """Propositions true in a team configuration (cell names or indices, team order).

        Computed from the cells' labels (no table over all team states, so it works for any team size).
        """
        if len(cells) != self.R:
            raise PlanningError(f"a team state needs {self.R} cells, got {len(cells)}: {list(cells)!r}")
        props: set[str] = set()
        for i, c in enumerate(cells):
            if isinstance(c, str):
                if c not in self.index:
                    raise PlanningError(f"unknown cell {c!r}; cells: {', '.join(self.cells)}")
                c = self.index[c]
            k = int(self.cell_label[int(c)])
            if k:
                props.update((self.labels[k - 1], robot_ap(self.labels[k - 1], i + 1)))
        return frozenset(props)

    @property
    def size(self) -> int:
        """``n^N``: the number of team states (a Python int; it may exceed any array size)."""
        return self.n**self.R

    def check_propositions(self, aps: Sequence[str], *, formula: str = "") -> None:
        """Raise :class:`SpecError` naming the first proposition no cell (or no robot) can make true."""
        for ap in aps:
            m = _INDEXED.match(ap)
            if m is not None:
                label, idx = m.group("label"), int(m.group("index"))
                if label not in self.labels:
                    raise SpecError(
                        f"proposition {ap!r} of formula {formula!r}: no cell carries label {label!r}"
                        f" (labels: {', '.join(self.labels) or 'none'})"
                    )
                if not 1 <= idx <= self.R:
                    raise SpecError(
                        f"proposition {ap!r} of formula {formula!r}: robot index {idx} is outside 1..{self.R}"
                    )
            elif ap not in self.labels:
                raise SpecError(
                    f"proposition {ap!r} of formula {formula!r} is carried by no cell"
                    f" (labels: {', '.join(self.labels) or 'none'}; robot-indexed form: label_i)"
                )

    # -- explicit moves -----------------------------------------------------------------------------------
    def moves_from(self, t: int) -> list[int]:
        """Team states reachable from ``t`` in one move (explicit enumeration; for single states)."""
        src = self.decode(t)
        options = [np.flatnonzero(self.adj[c]) for c in src]
        out = []
        for dst in itertools.product(*options):
            if self._allowed(src, dst):
                out.append(self.encode(dst))
        return out

    def moves_to(self, t: int) -> list[int]:
        """Team states with a move into ``t`` (explicit enumeration)."""
        dst = self.decode(t)
        options = [np.flatnonzero(self.adj[:, c]) for c in dst]
        out = []
        for src in itertools.product(*options):
            if self._allowed(src, dst):
                out.append(self.encode(src))
        return out

    def _allowed(self, src: Sequence[int], dst: Sequence[int]) -> bool:
        if self.forbid_collisions and (len(set(dst)) < self.R or len(set(src)) < self.R):
            return False
        return not (self.forbid_swaps and following_cycles(np.asarray([src]), np.asarray([dst]))[0])

    def move_cost(self, t: int, t2: int, *, cost: str) -> float:
        """Cost of the move ``t → t2``: 1 (``moves``) or the metres all robots travel (``distance``)."""
        if cost == "moves":
            return 1.0
        a, b = self.decode(t), self.decode(t2)
        return float(sum(self.dist[x, y] for x, y in zip(a, b, strict=True) if x != y))

    def edges(self, *, cost: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All allowed team moves between valid states: ``(src (E,), dst (E,), cost (E,))``, vectorised."""
        nbr = [np.flatnonzero(self.adj[c]) for c in range(self.n)]
        k = max(len(x) for x in nbr)
        table = np.full((self.n, k), -1, dtype=np.int64)
        for c, x in enumerate(nbr):
            table[c, : len(x)] = x
        src_states = np.flatnonzero(self.valid)
        coords = self.coords[src_states]  # (S, N)
        opts = table[coords]  # (S, N, k)
        grids = np.meshgrid(*([np.arange(k)] * self.R), indexing="ij")
        choice = np.stack([g.ravel() for g in grids], axis=1)  # (k^N, N)
        dst = np.take_along_axis(opts[:, None, :, :], choice[None, :, :, None], axis=3)[..., 0]  # (S, k^N, N)
        src = np.broadcast_to(coords[:, None, :], dst.shape)
        ok = np.all(dst >= 0, axis=2)
        if self.forbid_collisions:
            for i, j in itertools.combinations(range(self.R), 2):
                ok &= dst[..., i] != dst[..., j]
        dst_c = dst[ok]
        src_c = src[ok]
        if self.forbid_swaps:
            keep = ~following_cycles(src_c, dst_c)
            dst_c, src_c = dst_c[keep], src_c[keep]
        weights = self.n ** np.arange(self.R - 1, -1, -1)
        s_flat = src_c @ weights
        d_flat = dst_c @ weights
        if cost == "moves":
            w = np.ones(len(s_flat))
        else:
            d = self.dist[src_c, dst_c]
            d[src_c == dst_c] = 0.0
            w = d.sum(axis=1)
        return s_flat, d_flat, w
