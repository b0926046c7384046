"""The ch. 8 asymmetry study's columns side by side (issue 19): the asymmetry up to which P1 holds and the
spec is kept, per bottom layer, from the sweeps' ``results.csv``.

A column is a bottom-layer configuration: ``tracking.mode`` (hardware = the go-to-point fallback, thesis =
interpolator + feedback linearization), compensation (``sim.compensation`` = manoeuvre-fitted presets),
``sim.compensation_predict`` and ``sim.wheel_loop``. Every thesis-mode column is labelled with the law it
runs (:func:`law_of`): the 1/v near v = 0 (``tracking.low_speed``: the smooth C¹ inverse or the thesis's
floor), Kd (``tracking.kd``: this project's 4 or the thesis's 1.6) and the additions to the thesis's law
that are on (``tracking.align``: the heading gate before a move from rest; ``tracking.align_start``: the
restart that starts the law before x_m moves; ``park``; ``reverse``). ``experiments/ch8_thesis_law.toml``
runs the thesis's own law (floor, Kd = 1.6, none of the additions) as a column of its own.
"Holds up to a" means every seed of every swept asymmetry a' <= a holds (P1 for thesis mode; P1.hw, the
governing bottom contract, for the fallback).

    python -m hiercon_mj.experiments.ch8_columns OUT_DIR RESULTS.csv [RESULTS.csv ...]

writes ``OUT_DIR/columns.md`` (the table) and ``OUT_DIR/columns.png`` (P1 margin against a per column).
"""

from __future__ import annotations

import csv
import math
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

__all__ = ["column_of", "law_of", "main", "summarize", "write_columns"]

#: The thesis-mode law's switches (``tracking.*``) with this project's defaults (hiercon_mj/tracking/config.py)
#: and how a column label names them when on.
_LAW_DEFAULTS: dict[str, Any] = {"low_speed": "smooth", "kd": 4.0, "align": True, "align_start": True,
                                 "park": True, "reverse": True}
_ADDITIONS = (("align", "heading gate"), ("align_start", "restart"), ("park", "park"), ("reverse", "reverse"))


def _truthy(v: Any) -> bool:
    return str(v).strip().lower() in ("true", "1")


def _setting(row: dict[str, str], fixed: dict[str, Any], key: str) -> Any:
    v = row.get(f"param.tracking.{key}")
    if v is None or v == "":
        v = fixed.get(f"tracking.{key}", _LAW_DEFAULTS[key])
    return v


def law_of(row: dict[str, str], fixed: dict[str, Any]) -> str:
    """The thesis-mode law a results row ran, e.g. "smooth 1/v, Kd 4, heading gate, restart, park, reverse"
    or "floor 1/v, Kd 1.6" (module docstring)."""
    low = str(_setting(row, fixed, "low_speed"))
    kd = float(_setting(row, fixed, "kd"))
    parts = [f"{low} 1/v", f"Kd {kd:g}"]
    parts += [name for key, name in _ADDITIONS if _truthy(_setting(row, fixed, key))]
    return ", ".join(parts)


def column_of(row: dict[str, str], fixed: dict[str, Any]) -> str:
    """The column label of one results row (``fixed`` = the sweep's fixed overrides): the bottom layer and,
    in thesis mode, the law it runs in brackets."""
    mode = row.get("param.tracking.mode") or str(fixed.get("tracking.mode", "thesis"))
    if mode == "hardware":
        return "go-to-point fallback"
    law = f" [{law_of(row, fixed)}]"
    comp = fixed.get("sim.compensation") or []
    if not comp:
        return "thesis mode" + law
    label = "thesis + compensation"
    if _truthy(row.get("param.sim.compensation_predict", fixed.get("sim.compensation_predict", False))):
        label += " (latency-aware)"
    loop = row.get("param.sim.wheel_loop") or fixed.get("sim.wheel_loop", "off")
    if loop != "off":
        label += f" + {loop.upper()} wheel loop"
    return label + law


def summarize(rows: list[dict[str, str]], fixed: dict[str, Any]) -> dict[str, dict[float, dict[str, Any]]]:
    """column → asymmetry → {p1_holds (all seeds), spec (all seeds), margin (worst over seeds) [m], n}."""
    out: dict[str, dict[float, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        if r.get("status") != "ok":
            continue
        col = column_of(r, fixed)
        a = round(float(r["param.knobs.asymmetry"]), 6)
        hw = col == "go-to-point fallback"
        key = "contracts.P1.hw" if hw else "contracts.P1"
        holds = _truthy(r.get(f"{key}.holds"))
        margin = float(r.get(f"{key}.margin") or "nan")
        cell = out[col].setdefault(a, {"p1_holds": True, "spec": True, "margin": math.inf, "n": 0})
        cell["p1_holds"] &= holds
        cell["spec"] &= _truthy(r.get("spec_satisfied"))
        cell["margin"] = min(cell["margin"], margin)
        cell["n"] += 1
    return out


def _holds_up_to(cells: dict[float, dict[str, Any]], what: str) -> float | None:
    best = None
    for a in sorted(cells):
        if not cells[a][what]:
            break
        best = a
    return best


def _fmt(v: float | None) -> str:
    return "never" if v is None else f"{v:.3g}"


def write_columns(out_dir: Path, results: list[Path]) -> Path:
    """Table and figure of the columns in ``results`` (module docstring). Returns the table's path."""
    import json

    merged: dict[str, dict[float, dict[str, Any]]] = {}
    presets: dict[str, str] = {}
    for path in results:
        sweep = json.loads((path.parent / "sweep.json").read_text()) if (path.parent / "sweep.json").exists() else {}
        fixed = dict(sweep.get("fixed") or sweep.get("spec", {}).get("fixed") or {})
        with path.open() as f:
            rows = list(csv.DictReader(f))
        preset = str(fixed.get("sim.preset", "?"))
        for col, cells in summarize(rows, fixed).items():
            label = f"{col} @ {preset}"
            merged[label] = cells
            presets[label] = preset
    out_dir.mkdir(parents=True, exist_ok=True)
    lines = ["| preset | bottom layer | P1 holds up to a = | spec kept up to a = | worst P1 margin per a [mm] |",
             "|---|---|---|---|---|"]
    for label in sorted(merged, key=lambda s: (presets[s], s)):
        cells = merged[label]
        p1, spec = _holds_up_to(cells, "p1_holds"), _holds_up_to(cells, "spec")
        margins = ", ".join(f"{cells[a]['margin'] * 1e3:+.1f}" for a in sorted(cells))
        lines.append(f"| {presets[label]} | {label.rsplit(' @ ', 1)[0]} | {_fmt(p1)} | {_fmt(spec)} | {margins} |")
    table = out_dir / "columns.md"
    table.write_text("\n".join(lines) + "\n", encoding="utf-8")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({k.rsplit(" @ ", 1)[0] for k in merged})
    colour = {n: plt.get_cmap("tab10")(i % 10) for i, n in enumerate(names)}  # one colour per column, all panels
    fig, axes = plt.subplots(1, len(set(presets.values())), figsize=(12, 4.5), squeeze=False, sharey=True)
    for ax, preset in zip(axes[0], sorted(set(presets.values())), strict=True):
        for label in sorted(k for k in merged if presets[k] == preset):
            cells = merged[label]
            a = sorted(cells)
            name = label.rsplit(" @ ", 1)[0]
            ax.plot([100 * x for x in a], [cells[x]["margin"] * 1e3 for x in a], marker="o", color=colour[name],
                    label=name)
        ax.axhline(0.0, color="k", lw=0.8)
        ax.set_title(f"{preset} preset: worst P1 margin over seeds")
        ax.set_xlabel("wheel asymmetry a [%]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("P1 margin [mm] (< 0: violated; fallback: P1.hw)")
    fig.tight_layout()
    fig.savefig(out_dir / "columns.png", dpi=110)
    plt.close(fig)
    return table


def main(argv: list[str] | None = None) -> int:
    """Command line: ``OUT_DIR RESULTS.csv [RESULTS.csv ...]``; prints the table."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m hiercon_mj.experiments.ch8_columns",
                                 description="The ch. 8 study's columns (table + figure) from sweep results.")
    ap.add_argument("out_dir", type=Path, help="where columns.md and columns.png are written")
    ap.add_argument("results", type=Path, nargs="+", help="the sweeps' results.csv files")
    args = ap.parse_args(argv)
    missing = [str(r) for r in args.results if not r.is_file()]
    if missing:
        ap.error(f"no such results file: {', '.join(missing)}")
    args.out_dir.mkdir(parents=True, exist_ok=True)
    print(write_columns(args.out_dir, list(args.results)).read_text())
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
