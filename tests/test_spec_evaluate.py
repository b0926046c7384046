"""The independent lasso-word evaluator: hand cases from the definition, and agreement with Spot."""

from __future__ import annotations

import random

import pytest
import spot
from hypothesis import given, settings
from hypothesis import strategies as st

from hiercon_mj.errors import SpecError
from hiercon_mj.spec import evaluate, parse_ltl

A, B, E = frozenset({"a"}), frozenset({"b"}), frozenset()
AB = frozenset({"a", "b"})


@pytest.mark.parametrize(
    ("formula", "prefix", "cycle", "expected"),
    [
        ("a", [A], [E], True),
        ("a", [], [E], False),
        ("X a", [E], [A], True),
        ("F a", [E, E], [E, A], True),
        ("G F a", [A], [E], False),
        ("F G a", [E], [A], True),
        ("a U b", [A, A], [B], True),
        ("a U b", [A, E], [B], False),
        ("a U b", [], [A], False),  # b never comes
        ("a W b", [], [A], True),  # weak until: a forever is enough
        ("a R b", [], [B], True),  # b forever
        ("a R b", [B], [AB, E], True),  # released by a & b
        ("a R b", [B, E], [AB], False),
        ("a M b", [], [B], False),  # strong release needs a & b once
        ("a M b", [B], [AB], True),
        ("G(a -> X b)", [], [A, B], True),
        ("G(a -> X b)", [], [A, A], False),
        ("a xor b", [AB], [E], False),
        ("a <-> b", [AB], [E], True),
        ("true", [], [E], True),
        ("false", [], [E], False),
        ("GFb & G(b -> (X!b U Fg))", [], [frozenset({"b"}), frozenset({"g"})], True),
    ],
)
def test_definition_cases(formula, prefix, cycle, expected):
    assert evaluate(formula, prefix, cycle) is expected


def test_own_parser_agrees_with_spot_precedence():
    for text in ["a U b & c", "a & b U c", "a -> b -> c", "a xor b | c", "a <-> b -> c", "X a U b", "G a U b",
                 "a U b R c", "!a & b", "GFb", "a & b xor c"]:
        tree = parse_ltl(text)
        assert spot.formula(_print(tree)) == spot.formula(text), text


def _print(node):
    op = node[0]
    if op == "ap":
        return node[1]
    if op in ("true", "false"):
        return op
    if op == "not":
        return f"!({_print(node[1])})"
    if op in ("X", "F", "G"):
        return f"{op}({_print(node[1])})"
    sym = {"and": "&", "or": "|", "implies": "->", "equiv": "<->", "xor": "xor"}.get(op, op)
    return f"(({_print(node[1])}) {sym} ({_print(node[2])}))"


def test_empty_cycle_rejected():
    with pytest.raises(SpecError, match="cycle"):
        evaluate("a", [A], [])


def _spot_accepts(f, prefix, cycle, aps):
    def lit(letter):
        return " & ".join(x if x in letter else f"!{x}" for x in aps)

    text = "".join(f"{lit(x)}; " for x in prefix) + "cycle{" + "; ".join(lit(x) for x in cycle) + "}"
    aut = spot.translate(f)
    word = spot.parse_word(text, aut.get_dict())
    return aut.intersects(word.as_automaton())


APS = ["a", "b", "c"]
FORMULAS = [spot.formula(str(f)) for f in spot.randltl(APS, 60, seed=5, tree_size=14)]
letter = st.frozensets(st.sampled_from(APS))


@settings(max_examples=60, deadline=None)
@given(
    k=st.integers(0, len(FORMULAS) - 1),
    prefix=st.lists(letter, max_size=3),
    cycle=st.lists(letter, min_size=1, max_size=3),
)
def test_agrees_with_spot_on_random_formulas_and_words(k, prefix, cycle):
    f = FORMULAS[k]
    assert evaluate(f, prefix, cycle) == _spot_accepts(f, prefix, cycle, APS)


def test_agrees_with_spot_exhaustively_small():
    rng = random.Random(3)
    for f in spot.randltl(["a", "b"], 40, seed=9, tree_size=10):
        for _ in range(5):
            u = [frozenset(x for x in "ab" if rng.random() < 0.5) for _ in range(rng.randint(0, 2))]
            v = [frozenset(x for x in "ab" if rng.random() < 0.5) for _ in range(rng.randint(1, 3))]
            assert evaluate(f, u, v) == _spot_accepts(f, u, v, ["a", "b"])
