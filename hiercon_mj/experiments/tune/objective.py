"""The tuning objective: the worst contract margin over a point's seeds, subject to the spec being satisfied.

For the rows (one per seed) of one parameter point::

    worst    = min over seeds and over the ``margins`` columns       [m]
               (a failed run, or a missing margin, counts as −infeasible_penalty)
    feasible = every run ok, every margin present, and (require_spec) every seed satisfies φ
    value    = worst                           if feasible
               worst − infeasible_penalty      otherwise

``value`` is maximised. Every feasible point ranks above every infeasible one whose worst margin is above
−penalty, and adding a seed can only lower ``value`` — which is what makes the *hopeless* pruner exact: a
trial whose value after k seeds is already below the best finished trial's can never become the best.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any

from hiercon_mj.experiments.sweep import group_points
from hiercon_mj.experiments.tune.settings import TuneSettings


@dataclasses.dataclass(frozen=True)
class Score:
    """The objective of one parameter point over the seeds it has run.

    Attributes:
        value: the objective [m] (maximised).
        worst: the worst margin over seeds and margin columns [m], before any penalty.
        feasible: every run ok with its margins, and the spec satisfied where required.
        runs: rows scored; failed: runs that errored; unsatisfied: runs whose spec was not satisfied.
        per_margin: margin column → its worst over the seeds [m] (None when no run has it).
    """

    value: float
    worst: float
    feasible: bool
    runs: int
    failed: int
    unsatisfied: int
    per_margin: dict[str, float | None]


def _finite(v: Any) -> float | None:
    if isinstance(v, bool) or not isinstance(v, int | float):
        return None
    return float(v) if math.isfinite(v) else None


def score(rows: Sequence[Mapping[str, Any]], settings: TuneSettings) -> Score:
    """The objective of one point from its rows (any number of seeds, at least one).

    Raises:
        ValueError: no rows.
    """
    if not rows:
        raise ValueError("cannot score a point without runs")
    p = float(settings.infeasible_penalty)
    failed = sum(r.get("status") != "ok" for r in rows)
    unsatisfied = sum(r.get("status") == "ok" and r.get("spec_satisfied") is not True for r in rows)
    worst = math.inf
    missing = False
    per: dict[str, float | None] = {}
    for col in settings.margins:
        vals = [_finite(r.get(col)) if r.get("status") == "ok" else None for r in rows]
        got = [v for v in vals if v is not None]
        per[col] = min(got) if got else None
        if len(got) < len(vals):
            missing = True
        worst = min(worst, *(got or [math.inf]))
    if missing:
        worst = min(worst, -p)
    feasible = failed == 0 and not missing and (unsatisfied == 0 or not settings.require_spec)
    value = worst if feasible else worst - p
    return Score(value, worst, feasible, len(rows), failed, unsatisfied, per)


def score_points(rows: Sequence[Mapping[str, Any]], keys: Sequence[str],
                 settings: TuneSettings) -> list[tuple[dict[str, Any], Score]]:
    """Every parameter point of a sweep's rows with its :class:`Score`, in first-seen order."""
    return [(params, score(rs, settings)) for params, rs in group_points(rows, keys)]
