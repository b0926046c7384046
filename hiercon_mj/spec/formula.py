"""LTL formulas in Spot's syntax: parsing with positions in errors, proposition lists.

Accepted syntax is Spot's infix LTL: ``G F X U R W M ! & | -> <-> xor true false`` plus ``[]`` (G) and
``<>`` (F). A syntax error is a :class:`~hiercon_mj.errors.SpecError` naming the column (1-based), the
offending text and Spot's diagnosis.
"""

from __future__ import annotations

import re

import spot

from hiercon_mj.errors import SpecError

_CARET = re.compile(r"\^+")


def _first_error(text: str, message: str) -> tuple[int, str, str]:
    """(column 1-based, offending text, reason) from Spot's caret-style error message."""
    lines = message.strip("\n").splitlines()
    for i, line in enumerate(lines):
        if line.startswith(">>> ") and i + 1 < len(lines):
            m = _CARET.search(lines[i + 1])
            if m is None:
                continue
            start = max(0, m.start() - 4)
            end = max(start + 1, m.end() - 4)
            reason = lines[i + 2].strip() if i + 2 < len(lines) else "syntax error"
            return start + 1, text[start:end], reason
    return 1, text, message.strip() or "syntax error"


def parse_formula(text: str) -> spot.formula:
    """Parse ``text`` (Spot's LTL syntax) into a ``spot.formula``.

    Raises:
        SpecError: not a string, empty, or a syntax error (column, offending text and reason named).
    """
    if not isinstance(text, str):
        raise SpecError(f"formula must be a string, got {text!r}")
    if not text.strip():
        raise SpecError("formula is empty")
    try:
        return spot.formula(text)
    except SyntaxError as exc:
        col, bad, reason = _first_error(text, str(exc))
        raise SpecError(f"syntax error in formula {text!r} at column {col} (near {bad!r}): {reason}") from None


def as_formula(f: str | spot.formula) -> spot.formula:
    """``f`` itself if already a ``spot.formula``, else :func:`parse_formula` of it."""
    return f if isinstance(f, spot.formula) else parse_formula(f)


def atomic_propositions(f: str | spot.formula) -> tuple[str, ...]:
    """Sorted names of the atomic propositions of ``f``."""
    return tuple(sorted(str(ap) for ap in spot.atomic_prop_collect(as_formula(f))))


def format_formula(f: str | spot.formula) -> str:
    """``f`` printed in Spot's syntax (as parsed, e.g. ``GFb & G!d``)."""
    return str(as_formula(f))
