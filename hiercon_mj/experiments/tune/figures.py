"""The trial-history figure of a study: each trial's objective against the runs used, best so far, and
optionally a sweep over the same file scored the same way."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.experiments.tune.settings import TuneSettings


def _best_so_far(history: Sequence[Mapping[str, Any]]) -> tuple[np.ndarray, np.ndarray]:
    xs, ys, best = [], [], -np.inf
    for h in history:
        if h["state"] == "COMPLETE" and h["value"] is not None:
            best = max(best, float(h["value"]))
        xs.append(int(h["runs_before"]) + int(h["runs"]))
        ys.append(best)
    return np.array(xs, float), np.array(ys, float)


def history_figure(trials: Sequence[Mapping[str, Any]], path: str | Path, *, settings: TuneSettings,
                   against: Sequence[Mapping[str, Any]] | None = None, title: str = "",
                   label: str | None = None, against_label: str = "random sweep") -> Path:
    """Draw the history: x = runs used (trial × seed) when the trial ended, y = objective [mm].

    Feasible complete trials are dots, pruned ones crosses (at their value when stopped, an upper bound);
    the axis spans the best-so-far lines, and trials below it (infeasible ones: triangles; feasible ones:
    open circles; pruned ones: crosses) sit on its bottom edge; lines are the best value so far.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9.6, 4.4))
    label = label or f"{settings.sampler} (Optuna)"
    series = [(trials, label, "C0")] + ([(against, against_label, "C1")] if against else [])
    feasible_vals = [1e3 * float(h["value"]) for s, _, _ in series for h in s
                     if h["value"] is not None and h["feasible"] and h["state"] == "COMPLETE"]
    if feasible_vals:
        # focus on where the best-so-far lines run: from the first trial's value up to the best one
        firsts = [1e3 * _best_so_far(h)[1][0] for h, _, _ in series if h and np.isfinite(_best_so_far(h)[1][0])]
        hi = max(feasible_vals)
        lo = min([*firsts, hi - 1.0]) if firsts else min(feasible_vals)
        span = max(hi - lo, 0.5)
        ylo, yhi = lo - 0.8 * span, hi + 0.3 * span
    else:
        ylo, yhi = -1e3 * settings.infeasible_penalty, 0.0
    for hist, name, colour in series:
        end = np.array([int(h["runs_before"]) + int(h["runs"]) for h in hist], float)
        vals = np.array([np.nan if h["value"] is None else 1e3 * float(h["value"]) for h in hist])
        feas = np.array([bool(h["feasible"]) for h in hist])
        pruned = np.array([h["state"] == "PRUNED" for h in hist])
        ok = feas & ~pruned
        inside = ok & (vals >= ylo)
        ax.plot(end[inside], vals[inside], "o", color=colour, ms=5, alpha=0.8, label=f"{name}: feasible trial")
        if pruned.any():
            ax.plot(end[pruned], np.clip(vals[pruned], ylo, yhi), "x", color=colour, ms=6, clip_on=False,
                    label=f"{name}: pruned (value when stopped)")
        below = ok & (vals < ylo)
        if below.any():
            ax.plot(end[below], np.full(below.sum(), ylo), "o", color=colour, ms=5, mfc="none", clip_on=False,
                    label=f"{name}: feasible, below the axis")
        bad = ~feas & ~pruned
        if bad.any():
            ax.plot(end[bad], np.full(bad.sum(), ylo), "v", color=colour, ms=6, alpha=0.6, clip_on=False,
                    label=f"{name}: infeasible (φ violated or failed)")
        bx, by = _best_so_far(hist)
        shown = np.where(np.isfinite(by), np.clip(1e3 * by, ylo, yhi), np.nan)
        ax.step(bx, shown, where="post", color=colour, lw=1.8, label=f"{name}: best so far")
    ax.set_ylim(ylo, yhi)
    ax.axhline(0.0, color="k", lw=0.7)
    ax.set_xlabel("runs used (trials × seeds) [runs]")
    ax.set_ylabel(f"worst {', '.join(m.split('.')[-2] if m.count('.') >= 2 else m for m in settings.margins)} "
                  "margin over seeds [mm]")
    ax.set_title(title or "trial history", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path
