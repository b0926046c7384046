"""Matplotlib report figures of one run (headless, Agg backend).

* ``trajectory.png`` — the labelled workspace (cells coloured by :mod:`hiercon_mj.palette`, cell names),
  the planned cells outlined (dashed, in the legend), the mid-level trajectory x_m (dots at t = kT) and
  the plant's path with direction arrows, one colour per robot (like the thesis's figures 7-7, 7-9, 8-4
  and 8-6).
* ``tracking_error.png`` — the P1 signal, one panel per robot on a linear axis in mm: the L∞ distance of
  the plant to the linear interpolation T_T(x_m) against δ, the distance at the samples t = kT against
  ε, the distance to the tracker's own reference, and the robot's worst P1 margin marked where it occurs.
* ``solve_times.png`` — histogram of MPC solve times [ms] (integer count ticks).

Cell names sit in each cell's upper-left corner, above the paths (which mostly run through the centres);
legends are below the workspace (the figure takes the workspace's aspect ratio: no empty quarter) and
show each line in its own colour; verdict marks are neutral (:data:`hiercon_mj.palette.VERDICT_COLOUR`),
never the goal green / danger red of the cells.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj import palette

#: Fill opacity of labelled cells (the palette's colours over white).
CELL_ALPHA = 0.35
#: Style of the planned cells' outline.
PLANNED_STYLE = {"edgecolor": "#333333", "lw": 2.0, "ls": "--"}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def draw_workspace(ax: Any, workspace: Any, *, planned: set[str] | None = None) -> list[Any]:
    """Cells (palette colours, names) on ``ax``; ``planned`` cells get a thick dashed outline.

    Returns legend handles: one patch per label present, and the planned-cell outline if any.
    """
    from matplotlib.patches import Patch, Polygon

    planned = planned or set()
    colours = palette.label_colours(workspace.labels)
    for c in workspace.cells:
        colour = colours[c.label]
        alpha = CELL_ALPHA if c.label else 1.0
        ax.add_patch(Polygon(c.vertices, closed=True, facecolor=colour, alpha=alpha, edgecolor="none"))
        ax.add_patch(Polygon(c.vertices, closed=True, fill=False, edgecolor="#999999", lw=0.8))
        if c.name in planned:
            ax.add_patch(Polygon(c.vertices, closed=True, fill=False, **PLANNED_STYLE))
        vx, vy = np.asarray(c.vertices, float)[:, 0], np.asarray(c.vertices, float)[:, 1]
        inset = 0.04 * min(vx.max() - vx.min(), vy.max() - vy.min())
        text = c.name + (f" [{c.label}]" if c.label else "")
        # the upper-left corner, over the paths (they run through the centres), on a light box
        ax.text(vx.min() + inset, vy.max() - inset, text, ha="left", va="top", fontsize=6.5, color="#444444",
                zorder=6, bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.7})
    x0, y0, x1, y1 = workspace.bounds
    pad = 0.02
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    handles = [Patch(facecolor=colours[lab], alpha=CELL_ALPHA, label=f"cell label {palette.label_text(lab)}")
               for lab in sorted(workspace.labels)]
    if planned & {c.name for c in workspace.cells}:
        handles.append(Patch(fill=False, label="planned cells", **PLANNED_STYLE))
    return handles


def _arrows(ax: Any, xy: np.ndarray, colour: str, every: float = 0.12) -> None:
    """Direction arrows along a path, about every ``every`` metres."""
    if len(xy) < 2:
        return
    seg = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    for target in np.arange(every / 2, s[-1], every):
        i = int(np.searchsorted(s, target))
        if 0 < i < len(xy):
            p, q = xy[i - 1], xy[i]
            if np.linalg.norm(q - p) > 1e-9:
                ax.annotate("", xy=q, xytext=p, arrowprops={"arrowstyle": "->", "color": colour, "lw": 1.2})


def write_figures(outcome: Any, components: Any, directory: str | Path) -> dict[str, Path]:
    """Write the three report figures of a run into ``directory``; returns name → path."""
    from hiercon_mj.runtime.summary import tracking_errors

    plt = _plt()
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    exp = components.experiment
    out: dict[str, Path] = {}
    planned: set[str] = set()
    for p in outcome.record.plans:
        for cfg in p.get("team_prefix", []) + p.get("team_suffix", []):
            planned.update(cfg)

    fig = trajectory_fig(outcome, components, planned=planned)
    out["trajectory"] = d / "trajectory.png"
    fig.savefig(out["trajectory"], dpi=120, bbox_inches="tight")
    plt.close(fig)

    out["tracking_error"] = d / "tracking_error.png"
    tracking_error_figure(tracking_errors(outcome, components), out["tracking_error"])

    solves = [1e3 * np.asarray(r.solve_s) for r in outcome.record.robots.values()]
    fig = solve_times_fig(np.concatenate(solves) if solves else np.zeros(0), solver=exp.mpc.solver)
    out["solve_times"] = d / "solve_times.png"
    fig.savefig(out["solve_times"], dpi=120)
    plt.close(fig)
    return out


def trajectory_fig(outcome: Any, components: Any, *, planned: set[str]) -> Any:
    """``trajectory.png``'s figure (not saved, not closed): the workspace, the ``planned`` cells, and per
    robot its mid-level states and plant path (one palette colour each) with its start marked."""
    from matplotlib.lines import Line2D

    plt = _plt()
    exp = components.experiment
    ws = components.workspace
    fig, ax = trajectory_axes(plt, ws)
    cell_handles = draw_workspace(ax, ws, planned=planned)
    start_handle = None
    for i, (name, r) in enumerate(outcome.record.robots.items()):
        col = palette.robot_colour(i)
        a = r.arrays()
        if len(a["mid_state"]):
            m = a["mid_state"][:, :2]
            ax.plot(m[:, 0], m[:, 1], "o--", color=col, ms=2.5, lw=0.8, alpha=0.7, label=f"{name}: mid-level x_m")
        if len(a["plant_xy"]):
            ax.plot(a["plant_xy"][:, 0], a["plant_xy"][:, 1], "-", color=col, lw=1.4,
                    label=f"{name}: plant ({'truth' if outcome.truth else 'estimate'})")
            _arrows(ax, a["plant_xy"], col)
            ax.plot(*a["plant_xy"][0], "s", color=col, ms=6, mec="white", mew=0.8, zorder=5)
            start_handle = start_handle or Line2D([], [], marker="s", ls="none", color="#555555", ms=6,
                                                  label="start (in the robot's colour)")
    for t, _why in outcome.record.replans:
        ax.plot([], [], " ", label=f"replan at t = {t:.1f} s")
    laps = f"{outcome.laps} lap{'s' if outcome.laps != 1 else ''}"
    ax.set_title(f"{exp.name}: robot paths, {outcome.verdict} after {laps} ({exp.tracking.mode} tracker)",
                 fontsize=10)
    handles, _labels = ax.get_legend_handles_labels()
    handles += ([start_handle] if start_handle is not None else []) + cell_handles
    ax.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=7, frameon=False,
              ncol=2 if len(handles) > 4 else 1)
    return fig


def trajectory_axes(plt: Any, workspace: Any, *, width_in: float = 6.4) -> tuple[Any, Any]:
    """A figure and axes sized to the workspace's aspect ratio (``width_in`` inches wide; the height
    follows, 2.5-9 in), so the drawing fills it; the legend goes below (saved with a tight box)."""
    x0, y0, x1, y1 = workspace.bounds
    height = float(np.clip(width_in * (y1 - y0) / max(x1 - x0, 1e-9), 2.5, 9.0))
    return plt.subplots(figsize=(width_in, height))


def solve_times_fig(solve_ms: np.ndarray, *, solver: str) -> Any:
    """``solve_times.png``'s figure (not saved): a histogram of the MPC solve times ``solve_ms`` [ms],
    shape (n,), with the median marked; the count axis has integer ticks (counts are whole numbers)."""
    from matplotlib.ticker import MaxNLocator

    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    allv = np.asarray(solve_ms, dtype=float)
    if len(allv):
        ax.hist(allv, bins=min(40, max(5, len(allv) // 3)), color="#888888")
        ax.axvline(float(np.median(allv)), color="k", ls="--", lw=1.0, label=f"median {np.median(allv):.2f} ms")
        ax.legend(fontsize=8)
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("MPC solve time [ms]")
    ax.set_ylabel("solves (count)")
    ax.set_title(f"middle layer: how long each of the {len(allv)} MPC solves took ({solver})", fontsize=10)
    fig.tight_layout()
    return fig


def tracking_error_figure(errors: dict[str, dict[str, Any]], path: str | Path) -> Path:
    """``tracking_error.png``: one panel per robot (see the module docstring); ``errors`` as returned by
    :func:`hiercon_mj.runtime.summary.tracking_errors`. Returns ``path``.

    Raises:
        ValueError: no robots in ``errors``.
    """
    fig = tracking_error_fig(errors)
    fig.savefig(path, dpi=120)
    _plt().close(fig)
    return Path(path)


def tracking_error_fig(errors: dict[str, dict[str, Any]]) -> Any:
    """The matplotlib figure of :func:`tracking_error_figure` (not saved, not closed).

    Raises:
        ValueError: no robots in ``errors``.
    """
    if not errors:
        raise ValueError("`errors` names no robots: nothing to draw")
    plt = _plt()

    n = len(errors)
    fig, axes = plt.subplots(n, 1, figsize=(10.0, 1.1 + 2.0 * n), sharex=True, squeeze=False)
    for i, (ax, (name, e)) in enumerate(zip(axes[:, 0], errors.items(), strict=True)):
        col = palette.robot_colour(i)
        delta, eps = 1e3 * float(e["delta"]), 1e3 * float(e["epsilon"])
        dev = 1e3 * np.asarray(e["deviation"], dtype=float)
        # the legend's handles are the drawn lines themselves: a swatch has its line's colour and style
        handles = [ax.plot(e["t"], dev, color=col, lw=1.0, label="|p − T_T(x_m)|∞ (vs δ)")[0]]
        if len(e["trk_t"]):
            handles.append(ax.plot(e["trk_t"], 1e3 * np.asarray(e["ref_error"]), color=col, alpha=0.55, lw=0.7,
                                   ls=":", label="|p − ref|₂ (tracker's own reference)")[0])
        if len(e["sample_t"]):
            handles.append(ax.plot(e["sample_t"], 1e3 * np.asarray(e["sample_dev"]), "o", color=col, ms=2.5,
                                   mfc="none", mew=0.8, label="|p − x_m|∞ at t = kT (vs ε)")[0])
        if abs(eps - delta) < 1e-9:
            handles.append(ax.axhline(delta, color="k", ls="--", lw=1.0, label=f"δ = ε = {delta:.3g} mm"))
        else:
            handles.append(ax.axhline(delta, color="k", ls="--", lw=1.0, label=f"δ = {delta:.3g} mm"))
            handles.append(ax.axhline(eps, color="k", ls="-.", lw=1.0, label=f"ε = {eps:.3g} mm"))
        finite = dev[np.isfinite(dev)]
        top = max(delta, eps, float(finite.max()) if len(finite) else 0.0,
                  1e3 * float(np.max(e["sample_dev"])) if len(e["sample_dev"]) else 0.0)
        ax.set_ylim(0.0, 1.2 * top)
        ax.set_ylabel(f"{name}\nerror [mm]")
        ax.grid(True, alpha=0.3)
        margin, tw, worst = e.get("margin"), e.get("t_worst"), e.get("worst")
        if margin is not None and tw is not None and worst is not None:
            word = "holds" if margin >= 0 else "VIOLATED"
            ax.plot([tw], [1e3 * worst], "v", color=palette.VERDICT_COLOUR, ms=7, zorder=5)
            ax.text(0.01, 0.95, f"▼ worst P1 margin {1e3 * margin:+.2f} mm at t = {tw:.1f} s ({word})",
                    transform=ax.transAxes, va="top", fontsize=8, color=palette.VERDICT_COLOUR,
                    fontweight="normal" if margin >= 0 else "bold",
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8})
        elif margin is None:
            ax.text(0.02, 0.93, "P1: nothing checked", transform=ax.transAxes, va="top", fontsize=8)
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, frameon=False)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("P1 (tracking): distance of each robot to its interpolated mid-level trajectory", fontsize=11)
    fig.tight_layout()
    return fig
