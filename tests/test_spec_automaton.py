"""Büchi automata from Spot: state-based acceptance, BDD guards, HOA round trip."""

from __future__ import annotations

import itertools

import pytest
import spot

from hiercon_mj.errors import SpecError
from hiercon_mj.spec import BuchiAutomaton, automaton_from_hoa, evaluate, load_hoa, save_hoa, translate

THESIS = "G F b & G(b -> X !b U F g) & G !(b & g) & G !d"


def _letters(aps):
    for bits in itertools.product([False, True], repeat=len(aps)):
        yield frozenset(a for a, on in zip(aps, bits, strict=True) if on)


def test_thesis_automaton_has_three_states_and_one_accepting():
    a = translate(THESIS, deterministic=True)
    assert a.num_states == 3
    assert sum(a.accepting(q) for q in range(3)) == 1
    assert set(a.aps) == {"b", "d", "g"}
    # deterministic: at most one successor for every state and letter
    for q in range(3):
        for letter in _letters(a.aps):
            assert len(a.successors(q, letter)) <= 1
    # danger kills every run
    for q in range(3):
        assert a.successors(q, {"d"}) == []


def test_guards_match_spot_formula_semantics():
    """successors(q, v) agrees with evaluating each edge's guard (printed by Spot) on the letter v."""
    for f in spot.randltl(["a", "b", "c"], 15, seed=11, tree_size=12):
        a = translate(f)
        d = a.aut.get_dict()
        for q in range(a.num_states):
            edges = [(spot.bdd_to_formula(e.cond, d), e.dst) for e in a.aut.out(q)]
            for letter in _letters(a.aps):
                # a propositional guard holds on a letter iff it holds at position 0 of letter^ω
                expected = sorted({dst for g, dst in edges if evaluate(g, [], [letter])})
                assert a.successors(q, letter) == expected


def test_step_is_union_of_successors():
    a = translate("GFa & GFb")
    for letter in _letters(a.aps):
        states = set(range(a.num_states))
        assert a.step(states, letter) == set().union(*(a.successors(q, letter) for q in states))


def test_unknown_propositions_in_valuation_are_ignored():
    a = translate("GFa")
    assert a.successors(a.initial, {"a", "zzz"}) == a.successors(a.initial, {"a"})


def test_hoa_round_trip(tmp_path):
    a = translate(THESIS, deterministic=True)
    path = tmp_path / "thesis.hoa"
    save_hoa(a, path)
    b = load_hoa(path)
    assert b.num_states == a.num_states
    assert spot.are_equivalent(a.aut, b.aut)


def test_transition_based_hoa_is_converted_to_state_based():
    tba = spot.translate("GFa & GFb", "BA")  # transition-based Büchi in Spot 2.13
    b = automaton_from_hoa(tba.to_str("hoa"))
    assert b.aut.prop_state_acc().is_true()
    assert spot.are_equivalent(b.aut, tba)


def test_bad_hoa_is_spec_error(tmp_path):
    with pytest.raises(SpecError, match="invalid HOA"):
        automaton_from_hoa("HOA: v1\nnonsense")
    with pytest.raises(SpecError, match="cannot read HOA file"):
        load_hoa(tmp_path / "missing.hoa")


def test_empty_automaton_detected():
    assert translate("F a & G !a").is_empty()
    assert not translate(THESIS).is_empty()


def test_wrapper_rejects_alternating():
    aut = spot.automaton("""HOA: v1
States: 2
Start: 0&1
AP: 1 "a"
Acceptance: 1 Inf(0)
--BODY--
State: 0 {0}
[0] 0
State: 1 {0}
[t] 1
--END--
""")
    with pytest.raises(SpecError, match="alternating"):
        BuchiAutomaton(aut)
