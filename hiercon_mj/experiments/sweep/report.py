"""The sweep's ``report.md`` and its one-line summaries of the best configurations (rounded, with units)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from hiercon_mj.experiments.sweep.spec import SweepDefinition
from hiercon_mj.experiments.sweep.table import plot_series, pooled_over
from hiercon_mj.experiments.sweep.units import column_unit, fmt, fmt_params, fmt_spread, label


def _units(defn: SweepDefinition) -> dict[str, str | None]:
    return {p.key: p.unit for p in defn.parameters if p.unit is not None}


def _param_cell(value: Any) -> str:
    """A parameter value in a table cell whose header carries the unit (4 significant digits)."""
    return f"{float(value):.4g}" if isinstance(value, int | float) and not isinstance(value, bool) else str(value)


def best_line(defn: SweepDefinition, entry: Mapping[str, Any]) -> str:
    """One best configuration as text: parameters, objective mean ± std over seeds (with units), fractions,
    e.g. ``tracking.kp = 12.5 1/s^2  contracts.P1.margin = 2.1 mm ± 0.3 mm (std over 3 seeds)  (...)``."""
    u = column_unit(defn.objective)
    obj = fmt(entry.get("objective"), u)
    std = entry.get("objective_std")
    n = entry.get("runs", 0)
    spread = f" ± {fmt(std, u)} (std over {n} seed{'s' if n != 1 else ''})" if std is not None and n > 1 else ""
    text = f"{fmt_params(entry['params'], _units(defn))}  {defn.objective} = {obj}{spread}"
    if defn.kind == "run":
        text += (f"  (spec satisfied in {fmt(entry.get('spec_satisfied'), '1')} of runs, "
                 f"P1-P3 hold in {fmt(entry.get('contracts_hold'), '1')})")
    return text


def write_report(path: Path, defn: SweepDefinition, rows: Sequence[Mapping[str, Any]],
                 best: Sequence[Mapping[str, Any]], figs: Mapping[str, Path], *, interrupted: bool,
                 table_name: str, left: int = 0) -> None:
    """Write ``report.md``: what ran, the best configurations (rounded, with units), figures. ``left``:
    points not run yet (``--max-runs``, or an interruption)."""
    n_ok = sum(r.get("status") == "ok" for r in rows)
    seeds = len(defn.seeds)
    what = (f"Base experiment `{defn.base.name}`" if defn.base is not None
            else "Wheel speed-step responses (mujoco.rollout)")
    u = column_unit(defn.objective)
    keys = [label(k, _units(defn).get(k) or column_unit(f"param.{k}")) for k in defn.keys]
    lines = [f"# Sweep `{defn.name}`", "",
             f"{what}, {defn.mode} over {', '.join(f'`{k}`' for k in defn.keys)}; "
             f"seeds {list(defn.seeds)}; {len(rows)} run{'s' if len(rows) != 1 else ''} ({n_ok} ok, "
             f"{len(rows) - n_ok} failed)"
             + (" — **interrupted** (run again to resume)" if interrupted else "")
             + (f" — {left} point{'s' if left != 1 else ''} not run yet (run again to continue)"
                if left and not interrupted else "") + ".", "",
             f"Objective: `{label(defn.objective, u)}` ({'max' if defn.maximize else 'min'}), "
             + (f"mean over the {seeds} seeds of each configuration (std over seeds beside it)." if seeds > 1
                else "one run per configuration (one seed: no spread over seeds, the std column is empty)."), "",
             "## Best configurations", "",
             "| rank | " + " | ".join(keys) + " | objective | std | spec satisfied | P1–P3 hold | runs |",
             "|---|" + "---|" * len(defn.keys) + "---|---|---|---|---|"]
    for i, b in enumerate(best, 1):
        vals = " | ".join(_param_cell(b["params"][k]) for k in defn.keys)
        std = fmt(b["objective_std"], u) if b.get("runs", 0) > 1 else "–"
        lines.append(f"| {i} | {vals} | {fmt(b['objective'], u)} | {std} | "
                     f"{fmt(b['spec_satisfied'], '1')} | {fmt(b['contracts_hold'], '1')} | {b['runs']} |")
    if defn.plot:
        lines += ["", plot_table(defn, rows)]
    if figs:
        lines += ["", "## Figures", ""]
        for name, p in figs.items():
            lines.append(f"![{name}]({p.relative_to(path.parent).as_posix()})")
    lines += ["", f"Full table: `{table_name}`.", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def plot_table(defn: SweepDefinition, rows: Sequence[Mapping[str, Any]]) -> str:
    """The ``plot`` section's data as a markdown table: mean ± std over the runs each row pools
    (:func:`pooled_over`), with units; one run per row: the value alone."""
    series = plot_series(rows, defn)
    ys = list(defn.plot["y"])
    pooled = pooled_over(defn)
    what = "mean ± std" if pooled else "one run"
    head = (f"| {defn.plot.get('group') or ''} | {defn.plot['x']} | "
            + " | ".join(f"{c} ({what})" for c in ys) + " | runs |")
    note = (f"Each row pools the runs over {pooled}: mean ± std over them." if pooled
            else "One run per row (nothing pooled): the values alone.")
    lines = ["## Results by " + defn.plot["x"], "", note, "", head, "|---|---|" + "---|" * len(ys) + "---|"]
    for gv, s in series.items():
        for i, xv in enumerate(s["x"]):
            n = int(s[ys[0]][2][i])
            cells = [fmt_spread(float(s[c][0][i]), float(s[c][1][i]) if n > 1 else None, column_unit(c))
                     for c in ys]
            lines.append(f"| {gv} | {_param_cell(xv)} | " + " | ".join(cells) + f" | {n} |")
    return "\n".join(lines)
