"""Tuning on Optuna over a sweep file's parameters (``hiercon tune FILE``).

* :mod:`~hiercon_mj.experiments.tune.settings` — the ``[tune]`` section.
* :mod:`~hiercon_mj.experiments.tune.objective` — worst contract margin over seeds, subject to φ.
* :mod:`~hiercon_mj.experiments.tune.study` — :func:`run_tune` (ask-and-tell on the sweeps' executors,
  SQLite storage, pruning), the output directory.
* :mod:`~hiercon_mj.experiments.tune.figures`, :mod:`~hiercon_mj.experiments.tune.report`.

Importing :mod:`~hiercon_mj.experiments.tune.study` needs Optuna (the ``sweep`` extra).
"""

from __future__ import annotations

from hiercon_mj.experiments.tune.objective import Score, score, score_points
from hiercon_mj.experiments.tune.settings import TuneSettings, tune_settings

__all__ = ["Score", "TuneSettings", "score", "score_points", "tune_settings"]
