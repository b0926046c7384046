"""An independent evaluator of LTL on ultimately periodic words u·v^ω, written from the definition.

It does not use Spot: it has its own parser for Spot's infix syntax (the syntax :func:`str` of a
``spot.formula`` prints), and evaluates each subformula at the ``|u| + |v|`` positions of the lasso,
where the successor of the last position is the first position of ``v``. On such a finite, deterministic
structure the temporal operators are fixpoints of their one-step unfoldings, iterated to convergence
(at most ``|u| + |v|`` rounds each):

* ``a U b`` = least fixpoint of ``b | (a & X Z)``,   ``a M b`` = least fixpoint of ``b & (a | X Z)``;
* ``a R b`` = greatest fixpoint of ``b & (a | X Z)``, ``a W b`` = greatest fixpoint of ``b | (a & X Z)``;
* ``F a`` = ``true U a``, ``G a`` = ``false R a``.

Used as the oracle for plans in tests and as the run-time check of property P3.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from functools import lru_cache
from typing import Any

import numpy as np

from hiercon_mj.errors import SpecError

Node = tuple[Any, ...]

_TOKEN = re.compile(
    r"\s*(?:(?P<op><->|<=>|->|=>|\[\]|<>|&&|\|\||/\\|\\/|[!~&|^()])|(?P<quoted>\"[^\"]*\")|(?P<word>[A-Za-z_][A-Za-z0-9_.]*|[01]))"
)
_BINARY_TEMPORAL = {"U": "U", "R": "R", "V": "R", "W": "W", "M": "M"}


def _tokenize(text: str) -> list[str]:
    out: list[str] = []
    pos = 0
    text = text.rstrip()
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None or m.end() == pos:
            raise SpecError(f"evaluator: cannot read formula {text!r} at column {pos + 1} ({text[pos:pos + 10]!r})")
        pos = m.end()
        if m.group("op"):
            out.append(m.group("op"))
        elif m.group("quoted"):
            out.append("ap:" + m.group("quoted")[1:-1])
        else:
            w = m.group("word")
            if w in ("true", "1"):
                out.append("true")
            elif w in ("false", "0"):
                out.append("false")
            elif w == "xor":
                out.append("^")
            elif w in _BINARY_TEMPORAL:
                out.append(_BINARY_TEMPORAL[w])
            else:
                # Spot reads a run of F/G/X before a name as unary operators: "GFb" = G F b.
                k = 0
                while k < len(w) and w[k] in "FGX":
                    k += 1
                out.extend(w[:k])
                if k < len(w):
                    out.append("ap:" + w[k:])
    return out


class _Parser:
    """Precedence climbing, low to high: (-> <->, right) < | < xor < & < (U R W M, right) < unary."""

    def __init__(self, tokens: list[str], text: str) -> None:
        self.toks = tokens
        self.i = 0
        self.text = text

    def peek(self) -> str | None:
        return self.toks[self.i] if self.i < len(self.toks) else None

    def take(self) -> str:
        t = self.peek()
        if t is None:
            raise SpecError(f"evaluator: formula {self.text!r} ends early")
        self.i += 1
        return t

    def parse(self) -> Node:
        node = self.implication()
        if self.peek() is not None:
            raise SpecError(f"evaluator: unexpected {self.peek()!r} in formula {self.text!r}")
        return node

    def implication(self) -> Node:
        left = self.disjunction()
        t = self.peek()
        if t in ("->", "=>", "<->", "<=>"):
            self.take()
            right = self.implication()
            return ("implies" if t in ("->", "=>") else "equiv", left, right)
        return left

    def _chain(self, ops: tuple[str, ...], name: str, sub: Any) -> Node:
        node = sub()
        while self.peek() in ops:
            self.take()
            node = (name, node, sub())
        return node

    def disjunction(self) -> Node:
        return self._chain(("|", "||", "\\/"), "or", self.exclusive)

    def exclusive(self) -> Node:
        return self._chain(("^",), "xor", self.conjunction)

    def conjunction(self) -> Node:
        return self._chain(("&", "&&", "/\\"), "and", self.temporal)

    def temporal(self) -> Node:
        left = self.unary()
        t = self.peek()
        if t in ("U", "R", "W", "M"):
            self.take()
            return (t, left, self.temporal())
        return left

    def unary(self) -> Node:
        t = self.take()
        if t in ("!", "~"):
            return ("not", self.unary())
        if t in ("X", "F", "G"):
            return (t, self.unary())
        if t == "[]":
            return ("G", self.unary())
        if t == "<>":
            return ("F", self.unary())
        if t == "(":
            node = self.implication()
            if self.take() != ")":
                raise SpecError(f"evaluator: missing ')' in formula {self.text!r}")
            return node
        if t == "true":
            return ("true",)
        if t == "false":
            return ("false",)
        if t.startswith("ap:"):
            return ("ap", t[3:])
        raise SpecError(f"evaluator: unexpected {t!r} in formula {self.text!r}")


@lru_cache(maxsize=256)
def parse_ltl(text: str) -> Node:
    """The evaluator's own syntax tree of ``text`` (nested tuples ``(op, *children)``)."""
    return _Parser(_tokenize(text), text).parse()


def _sat(node: Node, letters: Sequence[frozenset[str]], succ: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: where ``node`` holds on the lasso."""
    op = node[0]
    n = len(letters)
    if op == "true":
        return np.ones(n, dtype=bool)
    if op == "false":
        return np.zeros(n, dtype=bool)
    if op == "ap":
        return np.array([node[1] in letter for letter in letters], dtype=bool)
    if op == "not":
        return ~_sat(node[1], letters, succ)
    if op == "X":
        return _sat(node[1], letters, succ)[succ]
    if op in ("F", "G"):
        a = _sat(node[1], letters, succ)
        return _fixpoint(op == "G", lambda z: a & z[succ] if op == "G" else a | z[succ], n)
    a = _sat(node[1], letters, succ)
    b = _sat(node[2], letters, succ)
    if op == "and":
        return a & b
    if op == "or":
        return a | b
    if op == "implies":
        return ~a | b
    if op == "equiv":
        return a == b
    if op == "xor":
        return a != b
    if op == "U":
        return _fixpoint(False, lambda z: b | (a & z[succ]), n)
    if op == "M":
        return _fixpoint(False, lambda z: b & (a | z[succ]), n)
    if op == "R":
        return _fixpoint(True, lambda z: b & (a | z[succ]), n)
    if op == "W":
        return _fixpoint(True, lambda z: b | (a & z[succ]), n)
    raise SpecError(f"evaluator: unknown operator {op!r}")


def _fixpoint(greatest: bool, f: Any, n: int) -> np.ndarray:
    z = np.full(n, greatest, dtype=bool)
    for _ in range(n + 1):
        nz = f(z)
        if np.array_equal(nz, z):
            return z
        z = nz
    return z


def evaluate(
    formula: Any,
    prefix: Sequence[Iterable[str]],
    cycle: Sequence[Iterable[str]],
) -> bool:
    """Whether the word ``prefix · cycle^ω`` satisfies ``formula``.

    Args:
        formula: formula text in Spot's syntax, or a ``spot.formula`` (printed, then parsed here).
        prefix: letters of u (each the set of true propositions); may be empty.
        cycle: letters of v; must not be empty.

    Raises:
        SpecError: empty cycle, or a formula the evaluator cannot read.
    """
    if len(cycle) == 0:
        raise SpecError("evaluate: the cycle of a lasso word must not be empty")
    node = parse_ltl(str(formula))
    letters = [frozenset(x) for x in prefix] + [frozenset(x) for x in cycle]
    n = len(letters)
    succ = np.arange(1, n + 1)
    succ[-1] = len(prefix)
    return bool(_sat(node, letters, succ)[0])
