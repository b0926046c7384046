"""``report.md``: a short human-readable report of one run, from its summary (figures linked)."""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any


def _mm(x: float | None) -> str:
    return "n/a" if x is None else f"{x * 1e3:.2f} mm"


def _fmt_t(x: float | None) -> str:
    return "—" if x is None else f"{x:.2f} s"


def spec_status(summary: Mapping[str, Any]) -> tuple[str, str]:
    """``(answer, explanation)`` for "specification satisfied": ``"yes"``, ``"no"`` or ``"not judged"``.

    An interrupted or faulted run (verdict ``"interrupted"`` / ``"error"``) is not judged: only its prefix
    so far is known (``spec_detail``: the realised word continued by the plan). A run that ended without
    completing a lap, or stopped early, is ``"no"`` with that reason, even where the word so far continued
    by the plan satisfies φ.
    """
    detail = str(summary.get("spec_detail", "") or "")
    verdict = summary.get("verdict")
    if verdict in ("interrupted", "error") or summary.get("interrupted"):
        why = "interrupted" if verdict != "error" else "ended by an error"
        return "not judged", f"the run was {why}; the prefix so far: {detail}" if detail else f"the run was {why}"
    if summary.get("spec_satisfied"):
        return "yes", detail
    if summary.get("spec_lasso_satisfied"):
        reason = ("no lap completed" if (summary.get("laps_completed") or 0) < 1
                  else f"the run stopped early ({verdict})")
        return "no", f"{reason}; the word so far, continued by the plan: {detail}"
    return "no", detail


def render_report(summary: Mapping[str, Any], figures: Mapping[str, Path], root: Path) -> str:
    """The Markdown text of the report (figure paths relative to ``root``)."""
    m = summary["metrics"]
    c = summary["contracts"]
    lines = [
        f"# Run report: {summary['experiment']}",
        "",
        f"- driver **{summary['driver']}**, bottom layer mode **{summary['mode']}**, seed {summary['seed']}",
        f"- verdict **{summary['verdict']}** — {summary['message']}",
        "- specification satisfied: **{}** ({})".format(*spec_status(summary)),
        f"- laps completed: {summary['laps_completed']}, plan steps: {summary['steps_completed']}, "
        f"replans: {len(summary['replans'])}",
        f"- simulated {m['sim_s']:.1f} s in {m['wall_s']:.2f} s wall (real-time factor {m['rtf'] or 0:.0f}×)",
        "",
        "## Contracts",
        "",
        "| contract | layer | holds | worst margin | first violation | detail |",
        "|---|---|---|---|---|---|",
    ]
    rows = [(k, c[k]) for k in ("P1", "P1.hw", "P2", "P3") if k in c] + list(c["assumptions"].items())
    for name, v in rows:
        if v.get("governing") is False:
            name = f"{name} (thesis; not judged in hardware mode)"
        unit = v.get("unit", "m")
        if v["margin"] is None:
            margin = "—"
        elif unit == "m":
            margin = _mm(v["margin"])
        else:
            margin = f"{v['margin']:.4g} {unit}"
        detail = str(v.get("detail", "")).replace("|", "\\|")
        lines.append(f"| {name} | {v['layer']} | {'yes' if v['holds'] else '**no**'} | {margin} | "
                     f"{_fmt_t(v['first_violation_s'])} | {detail} |")
    b = c.get("blame")
    lines += ["", (f"**Blame:** {b['contract']} broke first (layer *{b['layer']}*, t = {_fmt_t(b['t'])})."
                   if b else "**Blame:** none — every guarantee and assumption held."), ""]
    solve = m["mpc_solve_ms"]
    lines += [
        "## Metrics",
        "",
        f"- tracking (L∞ to the interpolated mid-level trajectory): RMS {_mm(m['tracking_rms_m'])}, "
        f"max {_mm(m['tracking_max_m'])}",
        f"- distance to the tracker's reference: RMS {_mm(m['reference_rms_m'])}, max {_mm(m['reference_max_m'])}",
        f"- MPC: {solve['count']} solves, median {solve['median'] or 0:.2f} ms, p95 {solve['p95'] or 0:.2f} ms, "
        f"max {solve['max'] or 0:.2f} ms, failures {solve.get('failures', 0)}",
        f"- pose dropouts {m['pose_dropouts']}/{m['pose_samples']}, singular tracker steps {m['singular_steps']}, "
        f"team holds {m['holds']}; monitors read the plant's {m['monitor_source']}",
        "",
    ]
    if summary["replans"]:
        lines += ["## Replans", ""] + [f"- t = {r['t']:.2f} s: {r['reason']}" for r in summary["replans"]] + [""]
    plan = summary["plan"]
    lines += ["## Plan", "", f"formula `{plan['formula']}`, cost {plan['cost']:g}", ""]
    for name, rp in plan["robots"].items():
        lines.append(f"- {name}: prefix {' → '.join(rp['prefix']) or '(empty)'}; suffix {' → '.join(rp['suffix'])}")
    lines.append("")
    if figures:
        lines += ["## Figures", ""]
        for name, path in figures.items():
            rel = os.path.relpath(path, root)
            lines.append(f"![{name}]({rel})")
            lines.append("")
    return "\n".join(lines)


def write_report(path: str | Path, summary: Mapping[str, Any], figures: Mapping[str, Path], root: Path) -> None:
    """Write :func:`render_report` to ``path``."""
    Path(path).write_text(render_report(summary, figures, Path(root)), encoding="utf-8")
