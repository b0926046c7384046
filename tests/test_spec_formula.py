"""Formula parsing: Spot syntax, errors with column and offending text, propositions."""

from __future__ import annotations

import pytest
import spot

from hiercon_mj.errors import SpecError
from hiercon_mj.spec import atomic_propositions, format_formula, parse_formula

THESIS = "G F b & G(b -> X !b U F g) & G !(b & g) & G !d"


def test_thesis_formula_parses_as_spot_reads_it():
    f = parse_formula(THESIS)
    assert isinstance(f, spot.formula)
    # Spot's precedence: X !b U F g == (X !b) U (F g)
    assert f == spot.formula("G F b & G(b -> ((X !b) U (F g))) & G !(b & g) & G !d")
    assert f != spot.formula("G F b & G(b -> X(!b U g)) & G !(b & g) & G !d")
    assert atomic_propositions(f) == ("b", "d", "g")


def test_box_diamond_and_words():
    assert parse_formula("[]<> a") == parse_formula("G F a")
    assert format_formula("[]<> a") == "GFa"


@pytest.mark.parametrize(
    ("text", "column", "near"),
    [
        ("G F b & (G(b -> X !b U F g)", 9, "(G(b"),
        ("a U U b", 5, "U"),
        ("F(a", 2, "(a"),
        ("a & & b", 5, "&"),
    ],
)
def test_syntax_error_names_column_and_text(text, column, near):
    with pytest.raises(SpecError) as err:
        parse_formula(text)
    msg = str(err.value)
    assert f"column {column}" in msg
    assert near in msg
    assert text in msg


@pytest.mark.parametrize("bad", ["", "   ", None, 3])
def test_empty_or_non_string(bad):
    with pytest.raises(SpecError):
        parse_formula(bad)
