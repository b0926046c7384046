"""Matplotlib report figures of one run (headless, Agg backend).

* ``trajectory.png`` — the labelled workspace (cells coloured by :mod:`hiercon_mj.palette`, cell names),
  the planned cells outlined (dashed, in the legend), the mid-level trajectory x_m (dots at t = kT) and
  the plant's path with direction arrows, one colour per robot (like the thesis's figures 7-7, 7-9, 8-4
  and 8-6).
* ``tracking_error.png`` — the P1 signal, one panel per robot on a linear axis in mm: the L∞ distance of
  the plant to the linear interpolation T_T(x_m) against δ, the distance at the samples t = kT against
  ε, the distance to the tracker's own reference, and the robot's worst P1 margin marked where it occurs.
* ``solve_times.png`` — histogram of MPC solve times [ms].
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
    ws = components.workspace
    out: dict[str, Path] = {}
    planned: set[str] = set()
    for p in outcome.record.plans:
        for cfg in p.get("team_prefix", []) + p.get("team_suffix", []):
            planned.update(cfg)

    fig, ax = plt.subplots(figsize=(7.5, 6.0))
    cell_handles = draw_workspace(ax, ws, planned=planned)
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
            ax.plot(*a["plant_xy"][0], "s", color=col, ms=6)
    for t, _why in outcome.record.replans:
        ax.plot([], [], " ", label=f"replan at t = {t:.1f} s")
    ax.set_title(f"{exp.name}: {outcome.verdict}, {outcome.laps} lap(s), mode {exp.tracking.mode}")
    handles, _labels = ax.get_legend_handles_labels()
    ax.legend(handles=handles + cell_handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7)
    fig.tight_layout()
    out["trajectory"] = d / "trajectory.png"
    fig.savefig(out["trajectory"], dpi=120)
    plt.close(fig)

    out["tracking_error"] = d / "tracking_error.png"
    tracking_error_figure(tracking_errors(outcome, components), out["tracking_error"])

    fig, ax = plt.subplots(figsize=(5.5, 3.5))
    solves = [1e3 * np.asarray(r.solve_s) for r in outcome.record.robots.values()]
    allv = np.concatenate(solves) if solves else np.zeros(0)
    if len(allv):
        ax.hist(allv, bins=min(40, max(5, len(allv) // 3)), color="#888888")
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
    from matplotlib.lines import Line2D

    n = len(errors)
    fig, axes = plt.subplots(n, 1, figsize=(8.5, 1.1 + 2.0 * n), sharex=True, squeeze=False)
    handles: dict[str, Any] = {}
    for i, (ax, (name, e)) in enumerate(zip(axes[:, 0], errors.items(), strict=True)):
        col = palette.robot_colour(i)
        delta, eps = 1e3 * float(e["delta"]), 1e3 * float(e["epsilon"])
        dev = 1e3 * np.asarray(e["deviation"], dtype=float)
        ax.plot(e["t"], dev, color=col, lw=1.0)
        handles["|p − T_T(x_m)|∞ (vs δ)"] = Line2D([], [], color="#444444", lw=1.0)
        if len(e["trk_t"]):
            (h,) = ax.plot(e["trk_t"], 1e3 * np.asarray(e["ref_error"]), color="#777777", lw=0.7, ls=":")
            handles["|p − ref|₂ (tracker's own reference)"] = h
        if len(e["sample_t"]):
            ax.plot(e["sample_t"], 1e3 * np.asarray(e["sample_dev"]), "o", color=col, ms=2.5, mfc="none", mew=0.8)
            handles["|p − x_m|∞ at t = kT (vs ε)"] = Line2D([], [], color="#444444", marker="o", ls="none", ms=2.5,
                                                           mfc="none", mew=0.8)
        h = ax.axhline(delta, color="k", ls="--", lw=1.0)
        if abs(eps - delta) < 1e-9:
            handles[f"δ = ε = {delta:.3g} mm"] = h
        else:
            handles[f"δ = {delta:.3g} mm"] = h
            handles[f"ε = {eps:.3g} mm"] = ax.axhline(eps, color="k", ls="-.", lw=1.0)
        finite = dev[np.isfinite(dev)]
        top = max(delta, eps, float(finite.max()) if len(finite) else 0.0,
                  1e3 * float(np.max(e["sample_dev"])) if len(e["sample_dev"]) else 0.0)
        ax.set_ylim(0.0, 1.2 * top)
        ax.set_ylabel(f"{name}\nerror [mm]")
        ax.grid(True, alpha=0.3)
        margin, tw, worst = e.get("margin"), e.get("t_worst"), e.get("worst")
        if margin is not None and tw is not None and worst is not None:
            ok = margin >= 0
            tone = "#1a7f37" if ok else "#b00020"
            ax.plot([tw], [1e3 * worst], "v", color=tone, ms=7, zorder=5)
            ax.text(0.01, 0.95, f"▼ worst P1 margin {1e3 * margin:+.2f} mm at t = {tw:.1f} s", transform=ax.transAxes,
                    va="top", fontsize=8, color=tone,
                    bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none", "alpha": 0.8})
        elif margin is None:
            ax.text(0.02, 0.93, "P1: nothing checked", transform=ax.transAxes, va="top", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle("P1: plant vs the interpolated mid-level trajectory", fontsize=11)
    fig.legend(list(handles.values()), list(handles), loc="lower center", ncol=min(4, len(handles)), fontsize=7,
               frameon=False, bbox_to_anchor=(0.5, 0.0))
    fig.tight_layout(rect=(0.0, 0.06 if n > 1 else 0.1, 1.0, 1.0))
    return fig
