"""Figures of a sweep: heat map (two parameters), line (one), parallel coordinates (more)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np


def _num(v: Any) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _axis_values(values: Sequence[Any]) -> tuple[np.ndarray, dict[float, str]]:
    """Numeric positions of a parameter's values and position → tick label (categorical when not numeric)."""
    nums = np.array([_num(v) for v in values], float)
    if len(nums) and np.all(np.isfinite(nums)):
        return nums, {float(v): f"{v:g}" for v in nums}
    keyed = [json.dumps(v) if not isinstance(v, str) else v for v in values]
    cats = sorted(set(keyed))
    pos = {c: float(i) for i, c in enumerate(cats)}
    return np.array([pos[k] for k in keyed], float), {p: c for c, p in pos.items()}


def aggregate(rows: Sequence[Mapping[str, Any]], keys: Sequence[str],
              column: str) -> tuple[list[dict[str, Any]], np.ndarray]:
    """(parameter points, mean of ``column`` over each point's successful seeds; NaN when none)."""
    from hiercon_mj.experiments.sweep import group_points

    points, means = [], []
    for params, rs in group_points(rows, keys):
        vals = np.array([_num(r.get(column)) for r in rs if r.get("status") == "ok"], float)
        vals = vals[np.isfinite(vals)]
        points.append(params)
        means.append(vals.mean() if len(vals) else math.nan)
    return points, np.array(means, float)


def sweep_figures(rows: Sequence[Mapping[str, Any]], defn: Any, out_dir: str | Path) -> dict[str, Path]:
    """Draw ``objective.png`` and ``spec.png`` for the sweep's rows; returns name → path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Path] = {}
    for name, column, label in (("objective", defn.objective, defn.objective),
                                ("spec", "spec_satisfied", "fraction of seeds with φ satisfied")):
        points, means = aggregate(rows, defn.keys, column)
        if not points or not np.isfinite(means).any():
            continue
        fig = _draw(plt, points, means, list(defn.keys), label)
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        figs[name] = path
    return figs


def _draw(plt: Any, points: list[dict[str, Any]], means: np.ndarray, keys: list[str], label: str) -> Any:
    if len(keys) == 2:
        xs, xl = _axis_values([p[keys[0]] for p in points])
        ys, yl = _axis_values([p[keys[1]] for p in points])
        ux, uy = np.unique(xs), np.unique(ys)
        grid = np.full((len(uy), len(ux)), np.nan)
        for x, y, m in zip(xs, ys, means, strict=True):
            grid[np.searchsorted(uy, y), np.searchsorted(ux, x)] = m
        fig, ax = plt.subplots(figsize=(1.2 * len(ux) + 2.5, 0.9 * len(uy) + 2.0))
        im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
        ax.set_xticks(range(len(ux)), [xl[float(v)] for v in ux], rotation=45)
        ax.set_yticks(range(len(uy)), [yl[float(v)] for v in uy])
        for i in range(len(uy)):
            for j in range(len(ux)):
                if np.isfinite(grid[i, j]):
                    ax.text(j, i, f"{grid[i, j]:.3g}", ha="center", va="center", color="w", fontsize=8)
        ax.set_xlabel(keys[0])
        ax.set_ylabel(keys[1])
        fig.colorbar(im, ax=ax, label=label)
        ax.set_title(label)
        return fig
    if len(keys) == 1:
        xs, xl = _axis_values([p[keys[0]] for p in points])
        order = np.argsort(xs)
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(xs[order], means[order], "o-")
        ux = np.unique(xs)
        ax.set_xticks(ux, [xl[float(v)] for v in ux])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        return fig
    # parallel coordinates: one vertical axis per parameter plus the objective, each scaled to [0, 1]
    cols = [_axis_values([p[k] for p in points])[0] for k in keys] + [means]
    names = [*keys, label]
    data = np.column_stack(cols)
    lo, hi = np.nanmin(data, axis=0), np.nanmax(data, axis=0)
    span = np.where(hi > lo, hi - lo, 1.0)
    scaled = (data - lo) / span
    fig, ax = plt.subplots(figsize=(1.6 * len(names) + 2, 4.5))
    finite = np.isfinite(means)
    cmap = plt.get_cmap("viridis")
    mlo, mhi = (np.nanmin(means), np.nanmax(means)) if finite.any() else (0.0, 1.0)
    for i in range(len(points)):
        c = cmap((means[i] - mlo) / (mhi - mlo) if finite[i] and mhi > mlo else 0.5) if finite[i] else "0.7"
        ax.plot(range(len(names)), scaled[i], color=c, alpha=0.8)
    for j in range(len(names)):
        ax.axvline(j, color="k", lw=0.8)
        ax.text(j, -0.06, f"{lo[j]:.3g}", ha="center", va="top", fontsize=7)
        ax.text(j, 1.04, f"{hi[j]:.3g}", ha="center", va="bottom", fontsize=7)
    ax.set_xticks(range(len(names)), names, rotation=20)
    ax.set_yticks([])
    ax.set_ylim(-0.15, 1.15)
    ax.set_title(f"parallel coordinates (colour: {label})")
    return fig


def line_panels(rows: Sequence[Mapping[str, Any]], defn: Any, path: str | Path) -> Path:
    """One panel per ``plot.y`` column against ``plot.x``, one line per ``plot.group`` value (mean ± std
    over seeds); written to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hiercon_mj.experiments.sweep import plot_series

    series = plot_series(rows, defn)
    ys = list(defn.plot["y"])
    fig, axes = plt.subplots(1, len(ys), figsize=(4.2 * len(ys), 3.8), squeeze=False)
    for ax, c in zip(axes[0], ys, strict=True):
        for gv, s in series.items():
            xs = np.array([_num(v) for v in s["x"]], float)
            mean, std, _ = s[c]
            ax.errorbar(xs, mean, yerr=std, marker="o", capsize=3, label=str(gv))
        if "margin" in c:
            ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(defn.plot["x"])
        ax.set_title(c, fontsize=10)
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(title=defn.plot.get("group") or None)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
