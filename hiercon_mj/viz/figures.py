"""Matplotlib report figures of one run (headless, Agg backend).

* ``trajectory.png`` — the labelled workspace (b / g / d cells coloured, cell names), the planned cells
  outlined, the mid-level trajectory x_m (dots at t = kT) and the plant's path with direction arrows, one
  colour per robot (like the thesis's figures 7-7, 7-9, 8-4 and 8-6).
* ``tracking_error.png`` — the P1 signal: L∞ distance of the plant to the linear interpolation T_T(x_m)
  over time against δ, and the distance to the tracker's own reference.
* ``solve_times.png`` — histogram of MPC solve times [ms].
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

LABEL_COLOURS = {"b": "#4c78a8", "g": "#54a24b", "d": "#e45756"}
ROBOT_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def draw_workspace(ax: Any, workspace: Any, *, planned: set[str] | None = None) -> None:
    """Cells (label colours, names) on ``ax``; ``planned`` cells get a thick outline."""
    from matplotlib.patches import Polygon

    planned = planned or set()
    for c in workspace.cells:
        colour = LABEL_COLOURS.get(c.label or "", "#f2f2f2")
        alpha = 0.35 if c.label else 1.0
        ax.add_patch(Polygon(c.vertices, closed=True, facecolor=colour, alpha=alpha, edgecolor="none"))
        ax.add_patch(Polygon(c.vertices, closed=True, fill=False, edgecolor="#999999", lw=0.8))
        if c.name in planned:
            ax.add_patch(Polygon(c.vertices, closed=True, fill=False, edgecolor="#333333", lw=2.0, ls="--"))
        cx, cy = c.center
        text = c.name + (f" [{c.label}]" if c.label else "")
        ax.text(cx, cy, text, ha="center", va="center", fontsize=7, color="#555555")
    x0, y0, x1, y1 = workspace.bounds
    pad = 0.02
    ax.set_xlim(x0 - pad, x1 + pad)
    ax.set_ylim(y0 - pad, y1 + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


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
    ws = components.workspace
    out: dict[str, Path] = {}
    planned: set[str] = set()
    for p in outcome.record.plans:
        for cfg in p.get("team_prefix", []) + p.get("team_suffix", []):
            planned.update(cfg)

    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    draw_workspace(ax, ws, planned=planned)
    for i, (name, r) in enumerate(outcome.record.robots.items()):
        col = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
        a = r.arrays()
        if len(a["mid_state"]):
            m = a["mid_state"][:, :2]
            ax.plot(m[:, 0], m[:, 1], "o--", color=col, ms=2.5, lw=0.8, alpha=0.7, label=f"{name}: mid-level x_m")
        if len(a["plant_xy"]):
            ax.plot(a["plant_xy"][:, 0], a["plant_xy"][:, 1], "-", color=col, lw=1.4,
                    label=f"{name}: plant ({'truth' if outcome.truth else 'estimate'})")
            _arrows(ax, a["plant_xy"], col)
            ax.plot(*a["plant_xy"][0], "s", color=col, ms=6)
    for t, _why in outcome.record.replans:
        ax.plot([], [], " ", label=f"replan at t = {t:.1f} s")
    ax.set_title(f"{exp.name}: {outcome.verdict}, {outcome.laps} lap(s), mode {exp.tracking.mode}")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    out["trajectory"] = d / "trajectory.png"
    fig.savefig(out["trajectory"], dpi=120)
    plt.close(fig)

    errs = tracking_errors(outcome, components)
    fig, ax = plt.subplots(figsize=(7.5, 3.5))
    for i, (name, e) in enumerate(errs.items()):
        col = ROBOT_COLOURS[i % len(ROBOT_COLOURS)]
        ax.plot(e["t"], 1e3 * e["deviation"], color=col, lw=1.0, label=f"{name}: |p - T_T(x_m)|∞")
        if len(e["trk_t"]):
            ax.plot(e["trk_t"], 1e3 * e["ref_error"], color=col, lw=0.8, ls=":", label=f"{name}: |p - ref|₂")
    ax.axhline(1e3 * exp.mpc.delta, color="k", ls="--", lw=1.0, label="δ")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("error [mm]")
    ax.set_yscale("symlog", linthresh=1.0)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title("P1: plant vs the interpolated mid-level trajectory")
    fig.tight_layout()
    out["tracking_error"] = d / "tracking_error.png"
    fig.savefig(out["tracking_error"], dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    solves = [1e3 * np.asarray(r.solve_s) for r in outcome.record.robots.values()]
    allv = np.concatenate(solves) if solves else np.zeros(0)
    if len(allv):
        ax.hist(allv, bins=min(40, max(5, len(allv) // 3)), color="#4c78a8")
        ax.axvline(float(np.median(allv)), color="k", ls="--", lw=1.0, label=f"median {np.median(allv):.2f} ms")
        ax.legend(fontsize=8)
    ax.set_xlabel("MPC solve time [ms]")
    ax.set_ylabel("solves")
    ax.set_title(f"middle layer: {len(allv)} solves ({exp.mpc.solver})")
    fig.tight_layout()
    out["solve_times"] = d / "solve_times.png"
    fig.savefig(out["solve_times"], dpi=120)
    plt.close(fig)
    return out
