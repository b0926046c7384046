"""LTL specifications: parsing (Spot), Büchi automata (Spot, HOA in/out), and an independent evaluator.

Public API::

    parse_formula(text) -> spot.formula          # SpecError with column and offending text
    translate(formula, *, deterministic=False, generalized=False) -> BuchiAutomaton  # generalized: TGBA, marks
    BuchiAutomaton: .initial .num_states .aps .accepting(q) .successors(q, valuation) .step(states, valuation)
        .generalized .num_sets .edge_marks(q, valuation, q2) .accepting_cycle(states, valuations)
    automaton_from_hoa(text) / load_hoa(path) / save_hoa(aut, path) / aut.to_hoa()
    evaluate(formula, prefix, cycle) -> bool     # u·v^ω semantics, no Spot
"""

from hiercon_mj.spec.automaton import BuchiAutomaton, automaton_from_hoa, load_hoa, save_hoa, translate
from hiercon_mj.spec.evaluate import evaluate, parse_ltl
from hiercon_mj.spec.formula import as_formula, atomic_propositions, format_formula, parse_formula

__all__ = [
    "BuchiAutomaton",
    "as_formula",
    "atomic_propositions",
    "automaton_from_hoa",
    "evaluate",
    "format_formula",
    "load_hoa",
    "parse_formula",
    "parse_ltl",
    "save_hoa",
    "translate",
]
