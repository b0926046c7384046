r"""Which steps of a team plan must be synchronised: the coupling points (barriers) of asynchronous execution.

A team plan is a lasso of team configurations ``seq = prefix · suffix`` (:mod:`hiercon_mj.runtime.executor`
walks it in lock-step). Executed *asynchronously*, each robot r follows its own cell sequence
``seq[0][r], seq[1][r], ...`` and the team passes through *mixed* configurations
``(seq[k_1][1], ..., seq[k_N][N])`` that the plan never lists. A set of **barriers** B (plan indices)
restores enough synchrony: at a barrier b no robot leaves ``seq[b]`` before every robot has arrived there,
so the letter of ``seq[b]`` is realised jointly; between consecutive barriers b → b' every robot advances
on its own.

**The condition checked** (:func:`coupling_points`), exact for this execution model:

1. φ is stutter-invariant (``spot.is_stutter_invariant``): the realised word repeats each configuration
   for as long as the team stays in it, and the robots' timing decides how long; for a stutter-invariant φ
   only the sequence of *changes* matters.
2. Every word of the *asynchronous system* is accepted by φ: the ω-language
   ``seq[0] · S_0* · seq[b_1] · S_1* · seq[b_2] ...`` (barriers in walk order, cycling over the suffix's
   barriers), where ``S_i`` is the set of letters of every mixed configuration of segment i — each robot
   anywhere along its own cells of that segment (product set; a superset of the interleavings the robots
   can realise, so the check is sound but may ask for more barriers than needed). Checked with Spot:
   ``system.intersects(automaton(¬φ))`` must be False. Letters are valuations of the robot-indexed
   propositions ``x_i`` and the team-level ``x`` (some robot in an ``x`` cell) — the segment's letter set
   is one BDD, ``∃L. C(L) ∧ (x_i ↔ L_{i,x}) ∧ (x ↔ ∨_i L_{i,x})`` with L "robot i's label is x"
   (:class:`_Letters` computes the quantification).

The barriers are chosen greedily: every plan index a barrier (a step-wise interleaving; if even that fails
the plan runs in lock-step, whose order holds serialise the step), then each index, in walk order, is
removed if the condition still holds without it. Index 0 (the start: the team is there jointly) and the
last index (the lap's end, so a lap is the same event as in lock-step) always stay barriers. A plan of one
robot, a φ that is not stutter-invariant or has no formula, or no sound barrier set → lock-step, with the
reason (:attr:`Coupling.reason`).

Not modelled: two robots' cells changing within the same estimator tick (the realised word skips the
mixed letter between them); the same holds for lock-step today.

Cell exclusion is not a barrier: the runtime orders entries into a cell by plan time
(:meth:`hiercon_mj.runtime.executor.AsyncPlanExecutor.waits`).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import re
from collections.abc import Mapping, Sequence
from typing import Any

import spot
from spot import buddy

_INDEXED = re.compile(r"^(?P<label>[a-z][a-z0-9]*)_(?P<index>[0-9]+)$")

Config = tuple[str, ...]

#: a segment with at most this many position vectors is modelled exactly (else by its product set)
EXACT_STATES = 4096


@dataclasses.dataclass(frozen=True)
class Coupling:
    """The coupling points of one plan.

    Attributes:
        mode: ``"async"`` (barriers suffice) or ``"lockstep"`` (fall back; :attr:`reason` says why).
        barriers: plan indices (into ``prefix + suffix``) every robot must reach before any leaves.
        reason: one line: why lock-step, or what was checked.
        stutter_invariant: whether φ is stutter-invariant (None: no formula).
        checks: Spot intersection checks made.
        length: ``len(prefix + suffix)``.
    """

    mode: str
    barriers: frozenset[int]
    reason: str
    stutter_invariant: bool | None
    checks: int
    length: int

    def to_json(self) -> dict[str, Any]:
        """Plain form for summaries and logs."""
        return {"mode": self.mode, "barriers": sorted(self.barriers), "reason": self.reason,
                "stutter_invariant": self.stutter_invariant, "checks": self.checks, "length": self.length}


def lockstep(reason: str, length: int, stutter: bool | None = None, checks: int = 0) -> Coupling:
    """A lock-step coupling (every index a barrier) with its reason."""
    return Coupling("lockstep", frozenset(range(length)), reason, stutter, checks, length)


class _Letters:
    """Letter sets as BDDs over the automaton's propositions (module doc), for a team of ``n`` robots.

    ``∃L`` is computed without auxiliary variables (whose BDD order against the propositions' would make
    the link ``x_i ↔ L_{i,x}`` exponential): for each set τ of team-level propositions that are true, a
    dynamic programme over the robots keeps, per subset of τ already covered by some robot's label, the
    BDD of the robot-indexed letters so far; labels of false team-level propositions are excluded."""

    def __init__(self, neg: spot.twa_graph, n: int, labels: Sequence[str]) -> None:
        self.dict = neg.get_dict()
        self.n = n
        self.labels = tuple(labels)
        self.indexed: dict[tuple[int, str], Any] = {}
        self.team: dict[str, Any] = {}
        self.unknown = buddy.bddtrue  # propositions no cell makes true: always false
        for ap in neg.ap():
            name = str(ap)
            var = buddy.bdd_ithvar(self.dict.varnum(ap))
            m = _INDEXED.match(name)
            if m and 1 <= int(m["index"]) <= n and m["label"] in self.labels:
                self.indexed[(int(m["index"]) - 1, m["label"])] = var
            elif name in self.labels:
                self.team[name] = var
            else:
                self.unknown = self.unknown & buddy.bdd_not(var)
        self._cubes: dict[tuple[int, str | None], Any] = {}

    def _cube(self, i: int, lab: str | None) -> Any:
        """Robot i's indexed propositions when its cell's label is ``lab``."""
        key = (i, lab)
        c = self._cubes.get(key)
        if c is None:
            c = buddy.bddtrue
            for (j, x), var in self.indexed.items():
                if j == i:
                    c = c & (var if x == lab else buddy.bdd_not(var))
            self._cubes[key] = c
        return c

    def relevant(self, i: int, lab: str | None) -> str | None:
        """``lab`` if φ can see it for robot i (``lab_i`` or team-level ``lab`` is a proposition), else None."""
        return lab if lab is not None and ((i, lab) in self.indexed or lab in self.team) else None

    def of(self, per_robot: Sequence[set[str | None]]) -> Any:
        """The BDD of every letter in which robot i's label is one of ``per_robot[i]`` (None: unlabelled)."""
        team = sorted(self.team)
        out = buddy.bddfalse
        for bits in range(1 << len(team)):
            true = frozenset(x for k, x in enumerate(team) if bits >> k & 1)
            dp: dict[frozenset[str], Any] = {frozenset(): buddy.bddtrue}
            for i, labs in enumerate(per_robot):
                allowed = [lab for lab in labs if lab is None or lab not in self.team or lab in true]
                nxt: dict[frozenset[str], Any] = {}
                for covered, f in dp.items():
                    for lab in allowed:
                        key = covered | ({lab} if lab in true else set())
                        nxt[key] = nxt.get(key, buddy.bddfalse) | (f & self._cube(i, lab))
                dp = nxt
            g = dp.get(true, buddy.bddfalse)
            if g == buddy.bddfalse:
                continue
            for x in team:
                g = g & (self.team[x] if x in true else buddy.bdd_not(self.team[x]))
            out = out | g
        return out & self.unknown


def coupling_points(team_prefix: Sequence[Sequence[str]], team_suffix: Sequence[Sequence[str]],
                    formula: str | spot.formula | None, labels: Mapping[str, str | None]) -> Coupling:
    """The barriers of asynchronous execution of the lasso ``team_prefix · team_suffix^ω`` (module doc).

    Args:
        team_prefix: configurations ``(cell of robot 1, ...)``, starting at the team's start cells.
        team_suffix: the cycle (non-empty).
        formula: φ over ``x_i`` / ``x`` propositions (None: no formula, lock-step).
        labels: cell → its label (None: unlabelled); every cell of the plan must be a key.

    Raises:
        ValueError: an empty suffix, configurations of different sizes, or a cell missing from ``labels``.
    """
    prefix = [tuple(c) for c in team_prefix]
    suffix = [tuple(c) for c in team_suffix]
    if not suffix:
        raise ValueError("a plan needs a non-empty suffix (the cycle)")
    seq = prefix + suffix
    n = len(seq[0])
    if any(len(c) != n for c in seq):
        raise ValueError(f"team configurations of different sizes in the plan: {sorted({len(c) for c in seq})}")
    missing = sorted({x for c in seq for x in c if x not in labels})
    if missing:
        raise ValueError(f"cells {missing} of the plan have no entry in `labels`")
    length = len(seq)
    if n < 2:
        return lockstep("one robot: nothing to run asynchronously", length)
    if formula is None or (isinstance(formula, str) and not formula.strip()):
        return lockstep("no formula text (HOA input): stutter-invariance cannot be checked", length)
    f = spot.formula(formula) if isinstance(formula, str) else formula
    stutter = bool(spot.is_stutter_invariant(f))
    if not stutter:
        return lockstep("φ is not stutter-invariant (it uses X): the robots' timing would change its verdict",
                        length, stutter)
    neg = spot.translate(spot.formula.Not(f))
    letters = _Letters(neg, n, sorted({lab for lab in labels.values() if lab is not None}))
    p = len(prefix)
    checks = 0

    def sound(barriers: set[int]) -> bool:
        nonlocal checks
        checks += 1
        return _sound(seq, p, sorted(barriers), letters, labels, neg)

    barriers = set(range(length))
    if not sound(barriers):
        return lockstep("even with a barrier at every step, an interleaving of one step's moves gives a "
                        "word that violates φ (lock-step's order holds serialise such a step)",
                        length, stutter, checks)
    for b in range(length):  # walk order: the prefix, then the suffix
        if b in (0, length - 1):
            continue
        trial = barriers - {b}
        if sound(trial):
            barriers = trial
    return Coupling("async", frozenset(barriers),
                    f"φ stutter-invariant; {len(barriers)} of {length} plan indices are barriers "
                    f"(every interleaving between them satisfies φ, {checks} Spot checks)",
                    stutter, checks, length)


def _sound(seq: list[Config], p: int, barriers: list[int], letters: _Letters, labels: Mapping[str, str | None],
           neg: spot.twa_graph) -> bool:
    """Whether no word of the asynchronous system with these barriers satisfies ¬φ (module doc).

    One state per barrier (the team there jointly, after its letter) and a start state. A segment whose
    interleavings number at most :data:`EXACT_STATES` (per robot its labels along the segment, repeats
    merged: the lattice of position vectors) is modelled exactly — every robot passes each of its labels in
    order, one robot's label changing per letter; a larger one by the product set with a self-loop (a
    superset). Edges into a suffix barrier carry the acceptance mark (Büchi: every infinite execution
    passes the suffix's barriers infinitely often)."""
    length = len(seq)
    n = len(seq[0])
    sysa = spot.make_twa_graph(letters.dict)
    for ap in neg.ap():
        sysa.register_ap(ap)
    sysa.set_buchi()
    at = {b: sysa.new_state() for b in [-1, *barriers]}
    cache: dict[tuple[str | None, ...], Any] = {}

    def letter(labs: tuple[str | None, ...]) -> Any:
        if labs not in cache:
            cache[labs] = letters.of([{x} for x in labs])
        return cache[labs]

    def nxt(k: int) -> int:
        return k + 1 if k + 1 < length else p

    def projected(k: int) -> tuple[str | None, ...]:
        return tuple(letters.relevant(i, labels[seq[k][i]]) for i in range(n))

    sysa.set_init_state(at[-1])
    sysa.new_edge(at[-1], at[0], letter(projected(0)), [0] if p <= 0 else [])
    for b in barriers:
        # the next barrier along the walk (after the last one, the first of the suffix)
        k, segment = b, [b]
        while True:
            k = nxt(k)
            segment.append(k)
            if k in at:
                break
        b2 = k
        mark = [0] if b2 >= p else []
        word = [projected(j) for j in segment]
        tracks = []
        for i in range(n):
            track = [word[0][i]]
            for w in word[1:]:
                if w[i] != track[-1]:
                    track.append(w[i])
            tracks.append(track)
        size = math.prod(len(tr) for tr in tracks)
        if size <= EXACT_STATES:
            _lattice(sysa, tracks, at[b], at[b2], letter, mark)
            continue
        s_letters = letters.of([set(tr) for tr in tracks])
        inside = sysa.new_state()
        sysa.new_edge(at[b], inside, s_letters)
        sysa.new_edge(inside, inside, s_letters)
        sysa.new_edge(inside, at[b2], letter(word[-1]), mark)
        sysa.new_edge(at[b], at[b2], letter(word[-1]), mark)
    return not sysa.intersects(neg)


def _lattice(sysa: spot.twa_graph, tracks: list[list[str | None]], start: int, end: int, letter: Any,
             mark: list[int]) -> None:
    """The exact interleavings of one segment: states are position vectors (robot i at ``tracks[i][v_i]``),
    from all zeros (``start``) to all last (``end``); each edge advances one robot and reads the letter of
    the vector it enters."""
    shape = [len(tr) for tr in tracks]
    last = tuple(m - 1 for m in shape)
    origin = tuple(0 for _ in shape)
    if origin == last:  # nobody's label changes: the barrier's letter repeats (a stutter)
        sysa.new_edge(start, end, letter(tuple(tr[0] for tr in tracks)), mark)
        return
    ids: dict[tuple[int, ...], int] = {origin: start, last: end}
    for v in itertools.product(*(range(m) for m in shape)):
        if v not in ids:
            ids[v] = sysa.new_state()
    for v, src in ids.items():
        if v == last:
            continue
        for i, m in enumerate(shape):
            if v[i] + 1 < m:
                w = (*v[:i], v[i] + 1, *v[i + 1:])
                labs = tuple(tracks[r][w[r]] for r in range(len(tracks)))
                sysa.new_edge(src, ids[w], letter(labs), mark if w == last else [])
