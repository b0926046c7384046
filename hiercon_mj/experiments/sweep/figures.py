"""Figures of a sweep: heat map or scatter (two parameters), line with error bars (one), parallel
coordinates (more), and the ``plot`` section's line panels.

Conventions, on every figure: log-scaled parameters (``scale = "log"``, or explicit values spaced
geometrically over more than a decade) on log axes; every axis and colour bar labelled with its unit;
lengths shown in mm; colour bars span the data (fractions span [0, 1]); error bars are ±1 standard
deviation over a point's seeds and the figure says so; numeric axes use matplotlib's tick locators
(no label per value), categorical ones are thinned so labels never overlap.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.experiments.sweep.spec import SweepDefinition
from hiercon_mj.experiments.sweep.table import group_points, plot_series, pooled_over
from hiercon_mj.experiments.sweep.units import column_unit, label

_MAX_CATEGORY_TICKS = 12


def _num(v: Any) -> float:
    if isinstance(v, bool):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def aggregate(rows: Sequence[Mapping[str, Any]], keys: Sequence[str],
              column: str) -> tuple[list[dict[str, Any]], np.ndarray]:
    """(parameter points, mean of ``column`` over each point's successful seeds; NaN when none)."""
    points, stats = aggregate_stats(rows, keys, column)
    return points, stats[:, 0]


def aggregate_stats(rows: Sequence[Mapping[str, Any]], keys: Sequence[str],
                    column: str) -> tuple[list[dict[str, Any]], np.ndarray]:
    """(parameter points, array (n_points, 3) of mean, std and count of ``column`` over successful seeds)."""
    points, stats = [], []
    for params, rs in group_points(rows, keys):
        vals = np.array([_num(r.get(column)) for r in rs if r.get("status") == "ok"], float)
        vals = vals[np.isfinite(vals)]
        points.append(params)
        stats.append((vals.mean(), vals.std(), len(vals)) if len(vals) else (math.nan, math.nan, 0))
    return points, np.array(stats, float).reshape(-1, 3)


def _display(unit: str | None) -> tuple[float, str | None]:
    """(factor, shown unit): metres are shown in mm."""
    if unit == "m":
        return 1e3, "mm"
    if unit == "m/s":
        return 1e3, "mm/s"
    return 1.0, unit


def _param_unit(defn: SweepDefinition, key: str) -> str | None:
    p = defn.parameter(key)
    return p.unit if p.unit is not None else column_unit(f"param.{key}")


def is_log(defn: SweepDefinition, key: str, values: Sequence[float] | None = None) -> bool:
    """Whether ``key`` is drawn on a log axis: a log range, or positive values spaced geometrically over
    more than a decade."""
    p = defn.parameter(key)
    if p.values is None:
        return p.scale == "log"
    xs = np.array([_num(v) for v in (values if values is not None else p.values)], float)
    xs = np.unique(xs[np.isfinite(xs)])
    if len(xs) < 3 or xs[0] <= 0 or xs[-1] / xs[0] < 10:
        return False
    r = np.diff(np.log(xs))
    return bool(r.std() < 0.1 * r.mean())


def _coords(values: Sequence[Any]) -> tuple[np.ndarray, list[str] | None]:
    """Numeric positions of values and, when they are not numbers, the category names (position = index)."""
    nums = np.array([_num(v) for v in values], float)
    if len(nums) and np.all(np.isfinite(nums)) and not any(isinstance(v, bool | str) for v in values):
        return nums, None
    keyed = [v if isinstance(v, str) else json.dumps(v) for v in values]
    cats = sorted(set(keyed))
    pos = {c: float(i) for i, c in enumerate(cats)}
    return np.array([pos[k] for k in keyed], float), cats


def _category_ticks(ax: Any, axis: str, cats: list[str]) -> None:
    step = max(1, math.ceil(len(cats) / _MAX_CATEGORY_TICKS))
    idx = list(range(0, len(cats), step))
    if axis == "x":
        ax.set_xticks(idx, [cats[i] for i in idx], rotation=30, ha="right")
    else:
        ax.set_yticks(idx, [cats[i] for i in idx])


def _edges(centres: np.ndarray, log: bool) -> np.ndarray:
    """Cell edges around sorted cell centres (midpoints, geometric on a log axis)."""
    c = np.log(centres) if log else centres.astype(float)
    if len(c) == 1:
        e = np.array([c[0] - 0.5, c[0] + 0.5]) if not log else np.array([c[0] - 0.3, c[0] + 0.3])
    else:
        mid = (c[1:] + c[:-1]) / 2
        e = np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])
    return np.exp(e) if log else e


def _norm_limits(values: np.ndarray, unit: str | None) -> tuple[float, float]:
    """Colour limits spanning the data (fractions: [0, 1])."""
    if unit == "1":
        return 0.0, 1.0
    finite = values[np.isfinite(values)]
    lo, hi = float(finite.min()), float(finite.max())
    if hi <= lo:
        pad = abs(lo) * 0.05 or 0.5
        lo, hi = lo - pad, hi + pad
    return lo, hi


def sweep_figures(rows: Sequence[Mapping[str, Any]], defn: SweepDefinition, out_dir: str | Path) -> dict[str, Path]:
    """Draw ``objective.png`` and ``spec.png`` (run sweeps) for the sweep's rows; returns name → path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs: dict[str, Path] = {}
    panels = [("objective", defn.objective, defn.objective)]
    if defn.kind == "run":
        panels.append(("spec", "spec_satisfied", "seeds with φ satisfied"))
    n_seeds = len(defn.seeds)
    for name, column, what in panels:
        points, stats = aggregate_stats(rows, defn.keys, column)
        if not points or not np.isfinite(stats[:, 0]).any():
            continue
        unit = column_unit(column)
        fig = _draw(plt, defn, points, stats, what, unit, n_seeds)
        path = out / f"{name}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        figs[name] = path
    return figs


def _seed_note(n_seeds: int, what: str) -> str:
    """``"what: mean over 3 seeds"``; with one seed nothing is averaged: ``"what: one run per point"``."""
    return f"{what}: mean over {n_seeds} seeds" if n_seeds > 1 else f"{what}: one run per point"


def _draw(plt: Any, defn: SweepDefinition, points: list[dict[str, Any]], stats: np.ndarray, what: str,
          unit: str | None, n_seeds: int) -> Any:
    keys = list(defn.keys)
    factor, shown = _display(unit)
    means = stats[:, 0] * factor
    cbar_label = label(what, shown) if unit != "1" else f"{what} [fraction]"
    if len(keys) == 2:
        return _draw_two(plt, defn, points, means, cbar_label, unit, n_seeds, what)
    if len(keys) == 1:
        key = keys[0]
        xs, cats = _coords([p[key] for p in points])
        order = np.argsort(xs)
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        err = stats[:, 1] * factor if n_seeds > 1 and unit != "1" else None
        ax.errorbar(xs[order], means[order], yerr=None if err is None else err[order], fmt="o-", capsize=3,
                    label="mean ± 1 std over seeds" if err is not None else
                    ("mean over seeds" if n_seeds > 1 else "one run per point"))
        if cats is not None:
            _category_ticks(ax, "x", cats)
        elif is_log(defn, key, list(xs)):
            ax.set_xscale("log")
        if unit in ("m", "m/s") and np.nanmin(means) < 0 < np.nanmax(means):
            ax.axhline(0.0, color="k", lw=0.8)
        ax.set_xlabel(label(key, _param_unit(defn, key)))
        ax.set_ylabel(cbar_label)
        ax.set_title(_seed_note(n_seeds, what) + (" (bars: ±1 std over seeds)" if err is not None else ""),
                     fontsize=10)
        if unit == "1":
            ax.set_ylim(-0.05, 1.05)
        ax.grid(True, alpha=0.3)
        return fig
    return _draw_parallel(plt, defn, points, means, cbar_label, unit, n_seeds, what)


def _draw_two(plt: Any, defn: SweepDefinition, points: list[dict[str, Any]], means: np.ndarray, cbar_label: str,
              unit: str | None, n_seeds: int, what: str) -> Any:
    kx, ky = defn.keys
    xs, xcats = _coords([p[kx] for p in points])
    ys, ycats = _coords([p[ky] for p in points])
    xlog = xcats is None and is_log(defn, kx, list(xs))
    ylog = ycats is None and is_log(defn, ky, list(ys))
    lo, hi = _norm_limits(means, unit)
    fig, ax = plt.subplots(figsize=(6.8, 4.8))
    ux, uy = np.unique(xs), np.unique(ys)
    gridded = defn.mode == "grid" and len(points) == len(ux) * len(uy)
    if gridded:
        grid = np.full((len(uy), len(ux)), np.nan)
        for x, y, m in zip(xs, ys, means, strict=True):
            grid[np.searchsorted(uy, y), np.searchsorted(ux, x)] = m
        mesh = ax.pcolormesh(_edges(ux, xlog), _edges(uy, ylog), np.ma.masked_invalid(grid), cmap="viridis",
                             vmin=lo, vmax=hi, shading="flat")
        if len(ux) * len(uy) <= 64:
            for i, y in enumerate(uy):
                for j, x in enumerate(ux):
                    if np.isfinite(grid[i, j]):
                        bright = (grid[i, j] - lo) / (hi - lo) > 0.6 if hi > lo else False
                        ax.text(x, y, f"{grid[i, j]:.3g}", ha="center", va="center", fontsize=8,
                                color="k" if bright else "w")
        sm = mesh
    else:
        sm = ax.scatter(xs, ys, c=means, cmap="viridis", vmin=lo, vmax=hi, s=60, edgecolors="k", linewidths=0.5)
    if xcats is not None:
        _category_ticks(ax, "x", xcats)
    elif xlog:
        ax.set_xscale("log")
    if ycats is not None:
        _category_ticks(ax, "y", ycats)
    elif ylog:
        ax.set_yscale("log")
    ax.set_xlabel(label(kx, _param_unit(defn, kx)))
    ax.set_ylabel(label(ky, _param_unit(defn, ky)))
    fig.colorbar(sm, ax=ax, label=cbar_label)
    ax.set_title(_seed_note(n_seeds, what), fontsize=10)
    return fig


def _draw_parallel(plt: Any, defn: SweepDefinition, points: list[dict[str, Any]], means: np.ndarray,
                   cbar_label: str, unit: str | None, n_seeds: int, what: str) -> Any:
    """Parallel coordinates: one vertical axis per parameter (log ones in log), coloured by the objective."""
    import matplotlib as mpl

    keys = list(defn.keys)
    cols, names, texts = [], [], []
    for k in keys:
        xs, cats = _coords([p[k] for p in points])
        log = cats is None and is_log(defn, k, list(xs))
        pos = np.log10(xs) if log else xs
        lo, hi = (float(np.nanmin(pos)), float(np.nanmax(pos))) if len(pos) else (0.0, 1.0)
        cols.append(pos)
        u = _param_unit(defn, k)
        names.append(label(k, u) + (" (log)" if log else ""))
        if cats is not None:
            texts.append((cats[0], cats[-1]))
        else:
            texts.append((f"{10 ** lo if log else lo:.3g}", f"{10 ** hi if log else hi:.3g}"))
    data = np.column_stack(cols) if cols else np.zeros((len(points), 0))
    lo, hi = np.nanmin(data, axis=0), np.nanmax(data, axis=0)
    scaled = (data - lo) / np.where(hi > lo, hi - lo, 1.0)
    vlo, vhi = _norm_limits(means, unit)
    norm = mpl.colors.Normalize(vlo, vhi)
    cmap = plt.get_cmap("viridis")
    fig, ax = plt.subplots(figsize=(1.9 * len(keys) + 3, 4.6))
    for i in np.argsort(np.nan_to_num(means, nan=-np.inf)):  # best drawn last, on top
        c = cmap(norm(means[i])) if np.isfinite(means[i]) else "0.75"
        ax.plot(range(len(keys)), scaled[i], color=c, alpha=0.85, lw=1.2)
    for j, (tlo, thi) in enumerate(texts):
        ax.axvline(j, color="k", lw=0.8)
        box = {"facecolor": "white", "edgecolor": "none", "pad": 1.0}
        ax.text(j, -0.05, tlo, ha="center", va="top", fontsize=7, bbox=box)
        ax.text(j, 1.05, thi, ha="center", va="bottom", fontsize=7, bbox=box)
    ax.set_xticks(range(len(keys)), names, rotation=20, ha="right", fontsize=8)
    ax.set_yticks([])
    ax.set_ylim(-0.18, 1.18)
    ax.set_xlim(-0.3, len(keys) - 0.7)
    fig.colorbar(mpl.cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, label=cbar_label)
    ax.set_title(f"parallel coordinates; colour: {_seed_note(n_seeds, what)} (grey: no successful run)",
                 fontsize=9)
    return fig


def line_panels(rows: Sequence[Mapping[str, Any]], defn: SweepDefinition, path: str | Path) -> Path:
    """One panel per ``plot.y`` column against ``plot.x``, one line per ``plot.group`` value; written to
    ``path``. See :func:`line_panels_fig`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = line_panels_fig(rows, defn)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


#: A panel's y-range spans at least this fraction of its largest |value| (a 0.8988-0.9005 range of
#: values all near 0.9 would make noise of 0.2 % look like an effect).
MIN_RELATIVE_SPAN = 0.1


def honest_ylim(lo: float, hi: float) -> tuple[float, float] | None:
    """Limits that widen the data range ``[lo, hi]`` to :data:`MIN_RELATIVE_SPAN` of its largest |value|
    (about its middle); None when it is wide enough already (or not finite)."""
    if not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    need = MIN_RELATIVE_SPAN * max(abs(lo), abs(hi))
    if hi - lo >= need or need == 0.0:
        return None
    mid = 0.5 * (lo + hi)
    return mid - 0.5 * need, mid + 0.5 * need


def line_panels_fig(rows: Sequence[Mapping[str, Any]], defn: SweepDefinition) -> Any:
    """The figure of :func:`line_panels` (not saved): each point is the mean over the runs it pools
    (:func:`~hiercon_mj.experiments.sweep.table.pooled_over`: the other swept keys and the seeds), with
    ±1 std bars where it pools more than one run (not for fractions). Each group has its own palette
    colour, marker and line style, open markers shrinking from group to group and a small sideways offset,
    so lines that coincide stay visible; the y-range is never narrower than :data:`MIN_RELATIVE_SPAN`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hiercon_mj import palette

    series = plot_series(rows, defn)
    ys = list(defn.plot["y"])
    kx = defn.plot["x"]
    log_x = is_log(defn, kx)
    pooled = pooled_over(defn)
    fig, axes = plt.subplots(1, len(ys), figsize=(4.4 * len(ys), 3.9), squeeze=False)
    n_groups = len(series)
    for ax, c in zip(axes[0], ys, strict=True):
        factor, shown = _display(column_unit(c))
        fraction = column_unit(c) == "1"  # a fraction: no ±std bars (they would leave [0, 1])
        lo, hi = math.inf, -math.inf
        for k, (gv, s) in enumerate(series.items()):
            xs = np.array([_num(v) for v in s["x"]], float)
            shift = (k - (n_groups - 1) / 2) * 0.012  # of a decade (log x) or of the x range (linear)
            if log_x:
                xs = xs * 10.0 ** shift
            elif len(xs) > 1:
                xs = xs + shift * (np.nanmax(xs) - np.nanmin(xs))
            mean, std, count = s[c]
            err = np.where(count > 1, std, np.nan) * factor if not fraction and np.any(count > 1) else None
            style = palette.series_style(k)
            ax.errorbar(xs, mean * factor, yerr=err, marker=style["marker"], ls=style["ls"], color=style["color"],
                        mfc="none", ms=max(9.0 - 1.5 * k, 4.0), mew=1.3, capsize=3, label=str(gv), zorder=3 + k)
            band = np.nan_to_num(err, nan=0.0) if err is not None else 0.0
            lo = min(lo, float(np.nanmin(mean * factor - band)))
            hi = max(hi, float(np.nanmax(mean * factor + band)))
        if fraction:
            ax.set_ylim(-0.05, 1.05)
        elif (lim := honest_ylim(lo, hi)) is not None:
            ax.set_ylim(*lim)
        if "margin" in c:
            ax.axhline(0.0, color="k", lw=0.8)
        if log_x:
            ax.set_xscale("log")
        ax.set_xlabel(label(kx, _param_unit(defn, kx)))
        ax.set_ylabel(label(c, shown) if not fraction else f"{c} [fraction of runs]")
        ax.set_title(c, fontsize=10)
        ax.grid(True, alpha=0.3)
    axes[0][0].legend(title=defn.plot.get("group") or None, fontsize=8)
    fig.suptitle(f"each point: mean over {pooled}, bars ±1 std over them" if pooled else "each point: one run",
                 fontsize=9)
    fig.tight_layout()
    return fig
