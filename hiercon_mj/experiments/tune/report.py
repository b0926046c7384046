"""``report.md`` of a study and the one-line summaries ``hiercon tune`` prints (rounded, with units)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from hiercon_mj.experiments.sweep import SweepDefinition
from hiercon_mj.experiments.sweep.units import fmt, fmt_params


def _units(defn: SweepDefinition) -> dict[str, str | None]:
    return {p.key: p.unit for p in defn.parameters if p.unit is not None}


def summary_lines(defn: SweepDefinition, result: Any) -> list[str]:
    """What the study found: best parameters and value, the fresh-seed re-run, counts."""
    s = result.settings
    n_pruned = sum(t["state"] == "PRUNED" for t in result.trials)
    n_feasible = sum(t["feasible"] and t["state"] == "COMPLETE" for t in result.trials)
    lines = [f"{len(result.trials)} trials ({n_feasible} feasible, {n_pruned} pruned), {result.runs_used} runs "
             f"on seeds {list(defn.seeds)}; sampler {s.sampler}, pruner {s.pruner}"]
    b = result.best
    if b is None:
        lines.append("no complete trial yet")
        return lines
    lines.append(f"best trial {b['number']}: {fmt_params(b['params'], _units(defn))}")
    lines.append(f"  worst margin over seeds {fmt(b['worst'], 'm')}"
                 + ("" if b["feasible"] else f" (infeasible: objective {fmt(b['value'], 'm')})"))
    f = result.fresh
    if f is not None and f.get("value") is not None:
        lines.append(f"  re-run on fresh seeds {f['seeds']}: worst margin {fmt(f['worst'], 'm')}, "
                     + ("feasible" if f["feasible"] else
                        f"infeasible ({f.get('unsatisfied', 0)} of {f['runs']} seeds violate φ, "
                        f"{f.get('failed', 0)} failed)"))
    return lines


def write_report(path: Path, defn: SweepDefinition, result: Any) -> None:
    """Write the study's ``report.md``."""
    s = result.settings
    head = [f"# Tuning `{defn.name}`", "",
            f"Base experiment `{defn.base.name if defn.base else '?'}`, Optuna {s.sampler} over "
            + ", ".join(f"`{k}`" for k in defn.keys)
            + f"; objective: the worst of {', '.join(f'`{m}`' for m in s.margins)} over the seeds [m], "
            + ("feasible only when every seed satisfies φ" if s.require_spec else "spec not required")
            + f" (an infeasible trial scores worst − {fmt(s.infeasible_penalty, 'm')})."
            + (" **Interrupted** (run again to resume)." if result.interrupted else ""), ""]
    body = ["```", *summary_lines(defn, result), "```", ""]
    trials = ["## Trials", "", "| trial | state | " + " | ".join(defn.keys) + " | worst margin | feasible | runs |",
              "|---|---|" + "---|" * len(defn.keys) + "---|---|---|"]
    for t in result.trials:
        vals = " | ".join(f"{v:.4g}" if isinstance(v, float) else str(v) for v in
                          (t["params"].get(k) for k in defn.keys))
        trials.append(f"| {t['number']} | {t['state'].lower()} | {vals} | {fmt(t['worst'], 'm')} | "
                      f"{'yes' if t['feasible'] else 'no'} | {t['runs']} |")
    figs = [f"![{name}]({p.relative_to(path.parent).as_posix()})" for name, p in result.figures.items()]
    path.write_text("\n".join([*head, *body, *trials, "", *figs, "",
                               "Study: `study.db` (SQLite, Optuna); runs: `results.parquet`; trials: "
                               "`trials.parquet`.", ""]), encoding="utf-8")
