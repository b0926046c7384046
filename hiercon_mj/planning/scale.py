"""Teams at scale: a bounded-horizon lasso encoding solved with OR-Tools CP-SAT, with a certified bound.

The exact engines (:mod:`hiercon_mj.planning.search`) enumerate team states, ``n^N`` of them: 10 robots
on a 10 × 10 grid are 10^20. This engine never does. It encodes "a lasso of at most ``H + 1`` team moves
whose word the Büchi automaton accepts" as a CP-SAT model and lets CP-SAT minimise the same objective as
the exact engines (``"lasso"``: the prefix may enter the cycle anywhere, unit moves), on a state-based or
on a transition-based generalized Büchi automaton (Spot's TGBA, the planner's default for formulas with two
or more acceptance marks, e.g. one per GF goal; :mod:`hiercon_mj.planning.search`)::

    x[r, t, c]   robot r in cell c at step t = 0 .. H + 1 (one-hot; only cells within t moves of its start)
    moves        x[r, t+1, c'] -> OR of x[r, t, c] over the S3 predecessors c of c' (and the converse)
    collisions   at most one robot per cell and step; swaps and rotations: no robots following each other around
                 a cycle (ranks on the cells, :func:`add_cycle_exclusion`)
    automaton    z[t, q] one-hot; for an active step t (t <= j) exactly one (edge, cube of its guard) whose
                 literals hold on the valuation of step t + 1, from z[t] to z[t + 1]; z[0] in the given states.
                 Parallel edges q -> q2 with different marks are separate choices (an entry whose marks
                 another entry with the same edge ends and cube covers is dropped: never better)
    lasso        loop start k, last step j (k <= j), the configuration at j + 1 equals that at k
    lap tracks   laps = n >= 0 (``laps``): z is track 0 (prefix and the first pass of the cycle); tracks
                 z_1 .. z_n (one-hot like z) choose an edge on the cycle steps k <= t <= j only; track i
                 starts at k in the state track i - 1 has at j + 1 (one integer per track, equal to the
                 track's state at k under L[k] and to the previous track's at j + 1 under E[j]); the last
                 track z_n is the periodic pass: its state at j + 1 equals its own at k. n = 0: the
                 automaton state at j + 1 equals that at k (product lassos: the model without lap tracks)
    acceptance   on the cycle steps k <= t <= j of the last track:
                 state-based: some z_n[t] accepting;
                 generalized: for every mark i in 0 .. num_sets - 1 some step t whose chosen edge carries i
                 (no marks, acceptance ``t``: every cycle)
    cost         k + β (j + 1 - k)  (prefix moves + β · cycle moves; the passes are the same moves)

Every solve goes through :class:`~hiercon_mj.planning.budget.CpsatBudget` (fixed seed, deterministic
search, a budget in CP-SAT deterministic time that the horizon search decides on), so the plan is a
function of the model: the same in every process and under any machine load.

Guards come from Spot's BDDs as sums of cubes over robot-indexed (``b_i``) and team-level (``b``)
propositions; ``b_i`` is the sum of x over robot i's b-cells, ``b`` the OR over robots.

A solution is a team lasso ``u · v^ω`` with the automaton's run on it: the prefix, passes 0 .. n - 1 of
``v`` (``ScaleSolution.lap_states``), then the periodic pass forever, which meets the acceptance
condition; its word is accepted, at the cost it is charged. Conversely every team lasso of at most
``H + 1`` moves whose accepting run settles within ``n`` passes (the lap-start states are constant from
pass ``n`` on, with the same edges on every later pass; :mod:`hiercon_mj.planning.laps`) is a solution
(a run settling earlier repeats its periodic pass on the remaining tracks). So the optimum over all
horizons is the exact engines' with the same ``laps`` on the same automaton (with the TGBA, the
equivalent forms of ``GF a & GF b & GF c`` get the same cost, as there): ``laps = 0`` is the product
optimum (``F a & GF b`` on the tests' corridor: 4), ``laps >= Q - 1`` the optimum over every team lasso
whose run is periodic per lap once settled (a run settling later repeats a lap-start state, and the
passes in between can be cut: 3 there). ``"auto"`` (:func:`cpsat_lap_count`) takes ``Q - 1`` tracks,
capped at :data:`CPSAT_MAX_LAPS` and at :data:`CPSAT_LAP_ENTRIES` edge choices per step over all
tracks (each track adds ``(H + 1) · |guard cubes|`` Booleans); a one-state automaton (Spot's TGBA of
G/GF formulas) needs none, so the bench's team models are the former ones.

**The bound.** CP-SAT reports a lower bound on the objective *within the horizon*. Every lasso longer
than the horizon has ``j + 1 >= H + 2`` moves and so costs at least ``min(1, β) · (H + 2)`` (whatever the
acceptance and the laps: the argument counts moves only). The bound reported for *all* plans is the
smaller of the two, so it is valid for every plan the model describes: every team lasso settling within
``laps`` passes (every team lasso, in the sense above, when ``laps >= Q - 1``: ``laps_complete``; with
fewer tracks a team lasso settling later may cost less, ``stats["lap_search"]`` says which); the engine chooses
``H`` such that the second term is not the smaller one whenever it can (a horizon that cannot hold any
lasso proves ``cost >= min(1, β) · (H + 2)`` and the horizon grows).
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Sequence
from fractions import Fraction

import networkx as nx
import numpy as np

from hiercon_mj.errors import NoPlanError
from hiercon_mj.planning.budget import CPSAT_WORKERS, CpsatBudget
from hiercon_mj.spec.automaton import BuchiAutomaton

_INDEXED = re.compile(r"^(?P<label>[a-z][a-z0-9]*)_(?P<index>[0-9]+)$")


@dataclasses.dataclass
class ScaleSolution:
    """A lasso found by :func:`solve_cpsat` with its certificate.

    Attributes:
        prefix, cycle: team configurations (cell indices per robot); the move after ``cycle[-1]``
            returns to ``cycle[0]``.
        prefix_states, cycle_states: automaton states after reading each configuration; ``cycle_states``
            are those of the periodic pass (every pass from ``len(lap_states)`` on).
        lap_states: automaton states of the passes of ``cycle`` before the periodic one (each as long as
            ``cycle``; empty: the run is periodic from the first pass). Passes equal to the periodic one
            at the end are dropped.
        cost: ``len(prefix) + β · len(cycle)`` [moves].
        lower_bound: a lower bound on the cost of every team lasso whose accepting run settles within
            ``laps`` passes of its cycle (module doc) [moves]; with ``laps_complete`` (``laps >= Q - 1``,
            or one automaton state) that is every team lasso with an accepting run of one-lap period once
            settled (:mod:`hiercon_mj.planning.laps`: ``Q - 1`` passes cover all of them), otherwise only
            those settling within ``laps`` passes (``laps = 0``: product lassos only).
        laps: the lap tracks of the model (passes the run may take before it is periodic).
        laps_complete: ``laps`` covers every settling time (``laps >= Q - 1``).
        optimal: CP-SAT proved the optimum within the horizon and the horizon bound is not smaller.
        horizon: ``H`` of the last model (configurations 0 .. H + 1).
        solve_ms: wall time of the CP-SAT solves; ``build_ms``: of building the models.
        deterministic_time: CP-SAT deterministic time of the solves (the budget's unit, about seconds).
        wall_stopped: the wall-clock safety stop ended a solve (the plan may depend on the machine).
    """

    prefix: list[tuple[int, ...]]
    cycle: list[tuple[int, ...]]
    prefix_states: list[int]
    cycle_states: list[int]
    cost: float
    lower_bound: float
    optimal: bool
    horizon: int
    solve_ms: float
    build_ms: float
    status: str
    lap_states: list[list[int]] = dataclasses.field(default_factory=list)
    laps: int = 0
    laps_complete: bool = True
    deterministic_time: float = 0.0
    wall_stopped: bool = False

    @property
    def gap(self) -> float:
        """``cost / lower_bound - 1`` (0 when proved optimal)."""
        if self.cost <= self.lower_bound + 1e-9:
            return 0.0
        return self.cost / self.lower_bound - 1.0 if self.lower_bound > 0 else math.inf


def guard_cubes(automaton: BuchiAutomaton) -> list[tuple[int, int, list[tuple[str, bool]], int]]:
    """Every automaton edge as ``(src, dst, cube, marks)`` with one entry per cube of its guard (sum of products).

    A cube is a list of ``(proposition, polarity)``; an empty cube is ``true``. ``marks`` is the bitmask of
    the edge's acceptance marks (Spot's ``e.acc``; used with generalized acceptance). Parallel edges
    ``q -> q2`` with different marks stay separate entries, so a model may choose between them.

    The list is canonical: the cover is :meth:`BuchiAutomaton.guard_cover` (propositions in name order, not
    Spot's BDD variable order or formula ids, which depend on what the process translated before) and the
    entries are sorted, so the CP-SAT model, hence its deterministic search, is the same in every process.
    """
    aut = automaton.aut
    out = []
    for q in range(aut.num_states()):
        for e in aut.out(q):
            marks = sum(1 << int(m) for m in e.acc.sets())
            out.extend((q, int(e.dst), cube, marks) for cube in automaton.guard_cover(e.cond))
    return sorted(out, key=lambda entry: (entry[0], entry[1], entry[3], entry[2]))


def _drop_dominated(
    cubes: list[tuple[int, int, list[tuple[str, bool]], int]],
) -> list[tuple[int, int, list[tuple[str, bool]], int]]:
    """Without the entries another entry with the same ``(src, dst, cube)`` and a superset of marks covers
    (never a better choice), and without repeats; the order is kept."""
    best: dict[tuple, list[int]] = {}
    for q, q2, cube, m in cubes:
        best.setdefault((q, q2, tuple(sorted(cube))), []).append(m)
    out, seen = [], set()
    for q, q2, cube, m in cubes:
        key = (q, q2, tuple(sorted(cube)))
        if any(m2 != m and m2 & m == m for m2 in best[key]) or (key, m) in seen:
            continue
        seen.add((key, m))
        out.append((q, q2, cube, m))
    return out


def _possible(cube: list[tuple[str, bool]], labels: set[str], num_robots: int) -> bool:
    """False for cubes no configuration meets: a robot with two labels, a label no cell carries."""
    pos: dict[int, str] = {}
    for ap, val in cube:
        m = _INDEXED.match(ap)
        label, idx = (m.group("label"), int(m.group("index"))) if m else (ap, 0)
        if val and (label not in labels or idx > num_robots):
            return False
        if val and idx:
            if idx in pos and pos[idx] != label:
                return False
            pos[idx] = label
    return True


@dataclasses.dataclass
class _Encoding:
    """One CP-SAT model of horizon ``H`` and the variables needed to read a solution."""

    model: object
    X: list[list[dict[int, object]]]
    Z: list[list[object]]
    L: list[object]
    E: list[object]
    den: int
    #: the automaton tracks: ``tracks[0]`` is ``Z`` (prefix and first pass), ``tracks[i]`` pass ``i``
    tracks: list[list[list[object]]] = dataclasses.field(default_factory=list)


def _encode(
    H: int, *, R: int, n: int, s: list[int], hop: np.ndarray, succ: list[list[int]], pred: list[list[int]],
    label_of: list[str | None], cubes: list[tuple[int, int, list[tuple[str, bool]], int]], Q: int, acc: np.ndarray,
    num_sets: int | None, initial_states: set[int], frac: Fraction, forbid_collisions: bool, forbid_swaps: bool,
    best_cost: float | None, laps: int = 0,
) -> _Encoding:
    """The model of the module doc for horizon ``H`` (configurations 0 .. H + 1).

    ``num_sets``: ``None`` for state-based acceptance (``acc``: the accepting states), else the number of
    acceptance marks of a generalized automaton (the bitmask in each entry of ``cubes``). ``laps``: the
    lap tracks over the cycle steps (0: product lassos, the automaton state repeats after one pass).
    """
    from ortools.sat.python import cp_model

    model = cp_model.CpModel()
    T = H + 2  # configurations 0 .. H + 1
    X: list[list[dict[int, object]]] = []
    for r in range(R):
        rows = []
        for t in range(T):
            dom = np.flatnonzero(hop[s[r]] <= t)
            row = {int(c): model.NewBoolVar("") for c in dom}
            model.AddExactlyOne(row.values())
            rows.append(row)
        X.append(rows)
    for r in range(R):
        model.Add(X[r][0][s[r]] == 1)
        for t in range(T - 1):
            a, b = X[r][t], X[r][t + 1]
            for c2, v in b.items():
                model.AddBoolOr([v.Not(), *[a[c] for c in pred[c2] if c in a]])
            for c, v in a.items():
                model.AddBoolOr([v.Not(), *[b[c2] for c2 in succ[c] if c2 in b]])
    if forbid_collisions and R > 1:
        for t in range(T):
            for c in range(n):
                vs = [X[r][t][c] for r in range(R) if c in X[r][t]]
                if len(vs) > 1:
                    model.AddAtMostOne(vs)
    if forbid_swaps and R > 1:
        add_cycle_exclusion(model, X, succ, steps=T - 1)
    # propositions, made on demand
    props: dict[tuple[str, int], object] = {}

    def prop(ap: str, t: int) -> object:
        key = (ap, t)
        if key in props:
            return props[key]
        m = _INDEXED.match(ap)
        if m is not None:
            label, r = m.group("label"), int(m.group("index")) - 1
            terms = [v for c, v in X[r][t].items() if label_of[c] == label]
            v = model.NewBoolVar("")
            model.Add(v == sum(terms)) if terms else model.Add(v == 0)
        else:
            per = [prop(f"{ap}_{r + 1}", t) for r in range(R)]
            v = model.NewBoolVar("")
            model.AddMaxEquality(v, per)
        props[key] = v
        return v

    def track() -> list[list[object]]:
        zs = [[model.NewBoolVar("") for _ in range(Q)] for _ in range(T)]
        for t in range(T):
            model.AddExactlyOne(zs[t])
        return zs

    Z = track()
    for q in range(Q):
        if q not in initial_states:
            model.Add(Z[0][q] == 0)
    L = [model.NewBoolVar("") for _ in range(H + 1)]  # loop start k
    E = [model.NewBoolVar("") for _ in range(H + 1)]  # last step j
    model.AddExactlyOne(L)
    model.AddExactlyOne(E)
    kk = sum(k * L[k] for k in range(H + 1))
    jj = sum(j * E[j] for j in range(H + 1))
    model.Add(kk <= jj)

    def steps(zs: list[list[object]], active: list[object]) -> list[list[object]]:
        """SEL[t][e]: step t -> t + 1 of the track ``zs`` takes entry e of ``cubes`` (one iff ``active[t]``)."""
        out = []
        for t in range(H + 1):
            sel = [model.NewBoolVar("") for _ in cubes]
            model.Add(sum(sel) == active[t])
            out.append(sel)
            for v, (q, q2, cube, _) in zip(sel, cubes, strict=True):
                model.AddImplication(v, zs[t][q])
                model.AddImplication(v, zs[t + 1][q2])
                for ap, val in cube:
                    p = prop(ap, t + 1)
                    model.AddImplication(v, p if val else p.Not())
        return out

    SEL = steps(Z, [sum(E[t:]) for t in range(H + 1)])  # track 0: every step t <= j (prefix and pass 0)
    tracks, sels = [Z], [SEL]
    for _ in range(laps):  # track i: pass i, the cycle steps k <= t <= j
        tracks.append(track())
        sels.append(steps(tracks[-1], [sum(L[: t + 1]) - sum(E[:t]) for t in range(H + 1)]))
    Zc, SELc = tracks[-1], sels[-1]  # the periodic pass: it closes and carries the acceptance
    # closing: the configuration at j + 1 equals that at k; track i starts at k in the state track i - 1
    # has at j + 1, the last track's state at j + 1 equals its own at k (laps = 0: Z's at k)
    pos = [[sum(c * v for c, v in X[r][t].items()) for t in range(T)] for r in range(R)]
    zints = [[sum(q * zs[t][q] for q in range(Q)) for t in range(T)] for zs in tracks]
    loop_pos = [model.NewIntVar(0, n - 1, "") for _ in range(R)]
    loop_qs = [model.NewIntVar(0, Q - 1, "") for _ in tracks]  # each track's state at k
    for k in range(H + 1):
        for r in range(R):
            model.Add(pos[r][k] == loop_pos[r]).OnlyEnforceIf(L[k])
            model.Add(pos[r][k + 1] == loop_pos[r]).OnlyEnforceIf(E[k])
        for i, zint in enumerate(zints):
            model.Add(zint[k] == loop_qs[i]).OnlyEnforceIf(L[k])
            model.Add(zint[k + 1] == loop_qs[min(i + 1, laps)]).OnlyEnforceIf(E[k])
    if num_sets is None:
        # acceptance: an accepting automaton state of the periodic pass at some t in [k, j]
        W = []
        for t in range(H + 1):
            w = model.NewBoolVar("")
            model.Add(sum(L[: t + 1]) - sum(E[:t]) >= 1).OnlyEnforceIf(w)
            model.Add(sum(Zc[t][q] for q in range(Q) if acc[q]) >= 1).OnlyEnforceIf(w)
            W.append(w)
        model.AddBoolOr(W)
    else:
        # generalized acceptance: for every mark i, some cycle step t in [k, j] takes an edge carrying i
        cyc = []  # cyc[t] -> k <= t <= j
        for t in range(H + 1):
            c = model.NewBoolVar("")
            model.Add(sum(L[: t + 1]) - sum(E[:t]) >= 1).OnlyEnforceIf(c)
            cyc.append(c)
        for i in range(num_sets):
            carriers = [e for e, entry in enumerate(cubes) if entry[3] >> i & 1]
            W = []
            for t in range(H + 1):
                if not carriers:
                    break
                w = model.NewBoolVar("")
                model.AddImplication(w, cyc[t])
                model.AddBoolOr([SELc[t][e] for e in carriers]).OnlyEnforceIf(w)
                W.append(w)
            model.AddBoolOr(W)  # no edge carries mark i: infeasible (an empty clause)
    # cost · denominator: β (j + 1) + (1 - β) k
    num, den = frac.numerator, frac.denominator
    model.Minimize(num * (jj + 1) + (den - num) * kk)
    if best_cost is not None:  # only a cheaper lasso is of interest
        model.Add(num * (jj + 1) + (den - num) * kk <= int(round(best_cost * den)) - 1)
    return _Encoding(model, X, Z, L, E, den, tracks)


#: ``"auto"`` lap tracks: at most this many (the CP-SAT model grows by one automaton track per lap) ...
CPSAT_MAX_LAPS = 4
#: ... and at most this many edge choices per step over all tracks (``(laps + 1) · |guard cubes|``).
CPSAT_LAP_ENTRIES = 240


def cpsat_lap_count(Q: int, entries: int, laps: int | str) -> int:
    """The lap tracks of the CP-SAT model: ``laps``, or for ``"auto"`` ``Q - 1`` (every settling time, as
    :func:`hiercon_mj.planning.laps.lap_count`) capped at :data:`CPSAT_MAX_LAPS` and at the most whose
    ``(laps + 1) · entries`` edge choices per step fit :data:`CPSAT_LAP_ENTRIES` (at least 1 where
    ``Q > 1``); 0 for a one-state automaton (its run repeats after one pass anyway).

    Raises:
        ValueError: ``laps`` neither ``"auto"`` nor an integer >= 0.
    """
    if laps == "auto":
        if Q <= 1:
            return 0
        n = min(Q - 1, CPSAT_MAX_LAPS)
        while n > 1 and (n + 1) * entries > CPSAT_LAP_ENTRIES:
            n -= 1
        return n
    if isinstance(laps, bool) or not isinstance(laps, int) or laps < 0:
        raise ValueError(f"`laps` must be 'auto' or an integer >= 0, got {laps!r}")
    return laps


def solve_cpsat(
    s3: nx.DiGraph,
    automaton: BuchiAutomaton,
    start: Sequence[str],
    initial_states: set[int],
    *,
    beta: float = 1.0,
    forbid_collisions: bool = True,
    forbid_swaps: bool = True,
    time_limit_s: float = 10.0,
    horizon: int | None = None,
    workers: int = CPSAT_WORKERS,
    gap_goal: float = 0.0,
    laps: int | str = "auto",
    wall_stop_s: float | None = None,
) -> ScaleSolution:
    """The team's cheapest accepted lasso (unit moves) by CP-SAT, with a lower bound valid for all plans.

    Args:
        s3: the cell graph (nodes with ``label``; self-loops = stays).
        automaton: the Büchi automaton over robot-indexed and team-level propositions: state-based, or
            transition-based generalized (``automaton.generalized``: marks on edges, module doc).
        start: one cell name per robot.
        initial_states: automaton states after reading the start configuration.
        beta: weight of the cycle (> 0).
        time_limit_s: budget of all solves in CP-SAT deterministic time (about seconds of one core on
            CP-SAT's reference machine; :mod:`~hiercon_mj.planning.budget`): the horizon search and every
            solve decide on it, so the plan does not depend on the machine or its load.
        horizon: first horizon ``H`` to try; default: from the start's distances to the labelled cells.
        workers: CP-SAT search workers (deterministic search, ``interleave_search``: the plan does not
            depend on this number).
        gap_goal: stop once ``cost / bound - 1 <= gap_goal`` (0: prove optimality or run out of time).
        laps: lap tracks (passes of the cycle the automaton's run may take before it is periodic; 0:
            product lassos only), or ``"auto"`` (:func:`cpsat_lap_count`: ``Q - 1`` up to a cap on the
            model's size).
        wall_stop_s: the wall-clock safety stop [s] (default :func:`~hiercon_mj.planning.budget.wall_stop_for`);
            when it ends a solve, ``ScaleSolution.wall_stopped`` says so (the plan may depend on the machine).

    Raises:
        NoPlanError: no lasso found within the time limit (the bound is in the message), or a proof
            that none exists within any horizon tried and the time ran out.
        ValueError: a bad ``beta`` or ``laps``.
    """
    from ortools.sat.python import cp_model

    if not beta > 0:
        raise ValueError(f"`beta` must be positive, got {beta!r}")
    budget = CpsatBudget(time_limit_s, workers=workers, wall_stop_s=wall_stop_s)
    cells = list(s3.nodes)
    n = len(cells)
    index = {c: i for i, c in enumerate(cells)}
    R = len(start)
    s = [index[c] for c in start]
    succ = [sorted(index[v] for v in s3.successors(c)) for c in cells]
    pred = [sorted(index[u] for u in s3.predecessors(c)) for c in cells]
    label_of = [s3.nodes[c].get("label") for c in cells]
    labels = {lab for lab in label_of if lab is not None}
    generalized = bool(getattr(automaton, "generalized", False))
    cubes = [(q, q2, cube, m if generalized else 0) for q, q2, cube, m in guard_cubes(automaton)
             if _possible(cube, labels, R)]
    if generalized:
        cubes = _drop_dominated(cubes)
    num_sets = int(automaton.num_sets) if generalized else None
    Q = automaton.num_states
    n_laps = cpsat_lap_count(Q, len(cubes), laps)
    acc = automaton.accepting_states
    dist = nx.all_pairs_shortest_path_length(nx.DiGraph(s3))
    hop = np.full((n, n), n + 1, dtype=np.int64)
    for c, dd in dist:
        for c2, k in dd.items():
            hop[index[c], index[c2]] = k
    frac = Fraction(beta).limit_denominator(1000)
    m_beta = min(1.0, float(beta))
    if horizon is None:  # a short first horizon: proving it empty is quick and already bounds the cost
        near = [int(hop[s[r], [i for i, lab in enumerate(label_of) if lab is not None]].min()) for r in range(R)]
        horizon = max(2, max(near, default=2))
    H = int(horizon)
    solve_ms = build_ms = 0.0
    bound_all = 0.0  # from horizons proved empty: every lasso costs at least this
    lo: int | None = None  # largest horizon proved to hold no lasso
    best: ScaleSolution | None = None
    status_name = "UNKNOWN"
    while True:
        if budget.spent():
            break
        t0 = time.perf_counter()
        enc = _encode(H, R=R, n=n, s=s, hop=hop, succ=succ, pred=pred, label_of=label_of, cubes=cubes, Q=Q,
                      acc=acc, num_sets=num_sets, initial_states=initial_states, frac=frac,
                      forbid_collisions=forbid_collisions, forbid_swaps=forbid_swaps,
                      best_cost=None if best is None else best.cost, laps=n_laps)
        model, X, L, E, den = enc.model, enc.X, enc.L, enc.E, enc.den
        build_ms += (time.perf_counter() - t0) * 1e3
        t1 = time.perf_counter()
        # the horizon search does the minimising
        solver, st = budget.solve(model, stop_after_first_solution=True)
        solve_ms += (time.perf_counter() - t1) * 1e3
        status_name = solver.StatusName(st)
        if st == cp_model.INFEASIBLE:
            # no lasso of at most H + 1 moves (with a best one known: none cheaper); longer ones cost more
            beyond = m_beta * (H + 2)
            bound_all = max(bound_all, beyond if best is None else min(best.cost, beyond))
            lo = H
            if best is None:
                H = int(math.ceil(H * 1.5)) + 1
                continue
        elif st in (cp_model.OPTIMAL, cp_model.FEASIBLE):
            cost = solver.ObjectiveValue() / den
            k = int(round(sum(k * solver.Value(L[k]) for k in range(H + 1))))
            j = int(round(sum(j * solver.Value(E[j]) for j in range(H + 1))))
            confs = [tuple(next(c for c, v in X[r][t].items() if solver.Value(v)) for r in range(R))
                     for t in range(j + 1)]
            qs = [[next(q for q in range(Q) if solver.Value(zs[t][q])) for t in range(j + 1)] for zs in enc.tracks]
            passes = [zq[k:] for zq in qs]  # pass i: track i on the cycle steps
            while len(passes) > 1 and passes[-2] == passes[-1]:  # equal to the periodic pass: periodic
                passes.pop(-2)
            if best is None or cost < best.cost:
                best = ScaleSolution(
                    prefix=confs[:k], cycle=confs[k:], prefix_states=qs[0][:k], cycle_states=passes[-1], cost=cost,
                    lower_bound=0.0, optimal=False, horizon=H, solve_ms=0.0, build_ms=0.0, status=status_name,
                    lap_states=passes[:-1], laps=n_laps, laps_complete=Q == 1 or n_laps >= Q - 1,
                )
        else:
            break
        if best is None:
            break
        best.lower_bound = min(best.cost, bound_all)
        if best.gap <= gap_goal:
            break
        # the next horizon: halfway between the last empty one and the shortest that can beat the best
        top = int(math.ceil(best.cost / m_beta)) - 2  # a cheaper lasso has at most this many moves - 1
        bottom = lo if lo is not None else -1
        if top <= bottom:
            best.lower_bound = best.cost  # every horizon that could hold a cheaper lasso is empty
            break
        H = max(bottom + 1, (bottom + top + 1) // 2)
    if best is None:
        why = (f"the wall-clock safety stop ({budget.wall_stop_s:g} s) ended the search" if budget.wall_stopped
               else f"its budget of {time_limit_s:g} deterministic s was spent")
        raise NoPlanError(
            f"the CP-SAT engine found no lasso: {why} (status {status_name}, horizon {H});"
            f" every lasso costs at least {bound_all:g} moves"
        )
    best.solve_ms, best.build_ms, best.status = solve_ms, build_ms, status_name
    best.deterministic_time, best.wall_stopped = budget.used, budget.wall_stopped
    best.optimal = best.lower_bound >= best.cost - 1e-9
    return best


def add_cycle_exclusion(model: object, X: Sequence[Sequence[dict[int, object]]], succ: Sequence[Sequence[int]], *,
                        steps: int) -> None:
    """CP-SAT constraints: no robots follow each other around a cycle between t and t + 1, for t < ``steps``
    (the rotation rule of :mod:`hiercon_mj.planning.team`; a swap is the 2-cycle).

    ``X[r][t]``: robot r's cell → Boolean "r is in that cell at t"; ``succ[c]``: the cells reachable from c.
    For each S3 edge ``c -> c2`` (``c ≠ c2``) one literal says "some robot goes c → c2 at t"; a cycle of
    followers is a directed cycle of such edges over the cells. Each cell gets an integer rank at t in
    ``0 .. R`` and an active edge ``c -> c2`` forces ``rank(c) > rank(c2)``: satisfiable exactly when the
    active edges have no cycle (they then form paths of at most R edges, one robot each, ranked down to
    the path's head; a cycle would need a rank above itself).
    """
    R = len(X)
    for t in range(steps):
        rank: dict[int, object] = {}
        for c in range(len(succ)):
            for c2 in succ[c]:
                if c2 == c:
                    continue
                fwd = [(X[r][t][c], X[r][t + 1][c2]) for r in range(R) if c in X[r][t] and c2 in X[r][t + 1]]
                if not fwd or not any(c2 in X[r][t] for r in range(R)):
                    continue  # nobody takes this edge, or nobody can be in c2 to be followed
                m = model.NewBoolVar("")  # type: ignore[attr-defined]
                for u, v in fwd:
                    model.AddBoolOr([u.Not(), v.Not(), m])  # type: ignore[attr-defined]
                for x in (c, c2):
                    if x not in rank:
                        rank[x] = model.NewIntVar(0, R, "")  # type: ignore[attr-defined]
                model.Add(rank[c] > rank[c2]).OnlyEnforceIf(m)  # type: ignore[attr-defined]
