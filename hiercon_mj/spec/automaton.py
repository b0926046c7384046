"""State-based Büchi automata from Spot, with guards evaluated as BDDs of valuation cubes.

A *valuation* is the ``frozenset`` of atomic propositions that are true; propositions the automaton does
not mention are ignored, propositions it mentions but the valuation lacks are false. A guard ``cond`` is
enabled by a valuation iff ``(cond & cube) != bddfalse`` where ``cube`` is the conjunction of every
automaton proposition with its polarity (the cube is cached per valuation). Guards are never compared as
strings.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import spot
from spot import buddy

from hiercon_mj.errors import SpecError
from hiercon_mj.spec.formula import as_formula


class BuchiAutomaton:
    """A state-based Büchi automaton (one initial state) over the propositions :attr:`aps`.

    Args:
        aut: a ``spot.twa_graph`` with state-based Büchi acceptance (``Inf(0)``, or ``t``/``f``).
        formula: the formula it was made from, if any (kept for messages).

    Raises:
        SpecError: alternating (universal) edges, or an acceptance condition other than Büchi.
    """

    def __init__(self, aut: spot.twa_graph, *, formula: spot.formula | None = None) -> None:
        if not aut.is_existential():
            raise SpecError("alternating automata (universal edges) are not supported")
        if not (aut.acc().is_buchi() or aut.acc().is_t() or aut.acc().is_f()) or not aut.prop_state_acc().is_true():
            aut = spot.postprocess(aut, "Buchi", "SBAcc")
        self.aut: spot.twa_graph = aut
        self.formula = formula
        self._dict = aut.get_dict()
        self.aps: tuple[str, ...] = tuple(str(ap) for ap in aut.ap())
        self._vars = [self._dict.varnum(spot.formula.ap(ap)) for ap in self.aps]
        self.initial: int = int(aut.get_init_state_number())
        self.num_states: int = int(aut.num_states())
        acc_all = aut.acc().is_t()
        self._accepting = np.array(
            [acc_all or (not aut.acc().is_f() and aut.state_is_accepting(q)) for q in range(self.num_states)],
            dtype=bool,
        )
        self._edges: list[list[tuple[object, int]]] = [
            [(e.cond, int(e.dst)) for e in aut.out(q)] for q in range(self.num_states)
        ]
        self._cubes: dict[frozenset[str], object] = {}
        self._apset = frozenset(self.aps)

    # -- structure ------------------------------------------------------------------------------------
    @property
    def accepting_states(self) -> np.ndarray:
        """``(num_states,)`` bool: which states are accepting."""
        return self._accepting.copy()

    def accepting(self, q: int) -> bool:
        """Whether state ``q`` is accepting."""
        return bool(self._accepting[q])

    def is_empty(self) -> bool:
        """Whether the automaton accepts no word at all (Spot's emptiness check)."""
        return bool(self.aut.is_empty())

    # -- guards ---------------------------------------------------------------------------------------
    def cube(self, valuation: Iterable[str]) -> object:
        """The BDD cube of ``valuation`` over :attr:`aps` (cached)."""
        key = frozenset(valuation) & self._apset
        c = self._cubes.get(key)
        if c is None:
            c = buddy.bddtrue
            for ap, var in zip(self.aps, self._vars, strict=True):
                c = c & (buddy.bdd_ithvar(var) if ap in key else buddy.bdd_nithvar(var))
            self._cubes[key] = c
        return c

    def successors(self, q: int, valuation: Iterable[str]) -> list[int]:
        """States reached from ``q`` reading ``valuation`` (sorted, no repeats)."""
        cube = self.cube(valuation)
        return sorted({dst for cond, dst in self._edges[q] if (cond & cube) != buddy.bddfalse})

    def step(self, states: Iterable[int], valuation: Iterable[str]) -> set[int]:
        """The set of states reached from any of ``states`` reading ``valuation``."""
        val = frozenset(valuation)
        out: set[int] = set()
        for q in states:
            out.update(self.successors(q, val))
        return out

    def run_states(self, word: Sequence[Iterable[str]]) -> list[set[int]]:
        """State sets after each letter of ``word``, starting from ``{initial}``; ``len(word)`` entries."""
        cur = {self.initial}
        out = []
        for letter in word:
            cur = self.step(cur, letter)
            out.append(cur)
        return out

    def transition_table(self, valuations: Sequence[Iterable[str]]) -> np.ndarray:
        """``(V, Q, Q)`` bool: ``T[v, q, q2]`` iff ``q2`` is a successor of ``q`` under ``valuations[v]``."""
        table = np.zeros((len(valuations), self.num_states, self.num_states), dtype=bool)
        for v, val in enumerate(valuations):
            cube = self.cube(val)
            for q in range(self.num_states):
                for cond, dst in self._edges[q]:
                    if (cond & cube) != buddy.bddfalse:
                        table[v, q, dst] = True
        return table

    # -- HOA ------------------------------------------------------------------------------------------
    def to_hoa(self) -> str:
        """The automaton in HOA format (text)."""
        return str(self.aut.to_str("hoa"))

    def __repr__(self) -> str:
        return f"BuchiAutomaton({self.num_states} states, aps={list(self.aps)})"


def translate(formula: str | spot.formula, *, deterministic: bool = False) -> BuchiAutomaton:
    """Translate ``formula`` with ``spot.translate(f, 'Buchi', 'SBAcc'[, 'deterministic'])``.

    Raises:
        SpecError: the formula text does not parse.
    """
    f = as_formula(formula)
    opts = ("Buchi", "SBAcc", "deterministic") if deterministic else ("Buchi", "SBAcc")
    return BuchiAutomaton(spot.translate(f, *opts), formula=f)


def automaton_from_hoa(text: str) -> BuchiAutomaton:
    """An automaton from HOA text (any acceptance Spot can turn into state-based Büchi).

    Raises:
        SpecError: the text is not valid HOA (Spot's message included).
    """
    try:
        aut = spot.automaton(text if text.endswith("\n") else text + "\n")
    except (RuntimeError, SyntaxError) as exc:
        raise SpecError(f"invalid HOA automaton: {str(exc).strip()}") from None
    return BuchiAutomaton(aut)


def load_hoa(path: str | Path) -> BuchiAutomaton:
    """:func:`automaton_from_hoa` of a file; missing files are :class:`SpecError` naming the path."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise SpecError(f"cannot read HOA file {str(path)!r}: {exc.strerror}") from None
    return automaton_from_hoa(text)


def save_hoa(automaton: BuchiAutomaton, path: str | Path) -> None:
    """Write ``automaton`` to ``path`` in HOA format."""
    Path(path).write_text(automaton.to_hoa(), encoding="utf-8")
