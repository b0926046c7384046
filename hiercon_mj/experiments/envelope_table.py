"""The documentation's contract-envelope table (contracts.md), reproduced by one command.

``python -m hiercon_mj.experiments.envelope_table [--out experiments/envelope] [--seeds 0 1] [--workers 2]
[--scenario thesis_ch7 team3] [--preset NAME] [--force]`` runs
:func:`~hiercon_mj.experiments.envelope.contract_envelope` for every scenario × tracking mode (thesis,
hardware) × knob (wheel asymmetry, command latency), writes each result as
``OUT/<scenario>_<mode>_<knob>.json`` (with the commit it was measured on) and the Markdown table
``OUT/envelope.md``. A result already in ``OUT`` with the same settings is reused (so an interrupted
table resumes); ``--force`` measures again.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS: tuple[str, ...] = ("thesis_ch7", "team3")
MODES: tuple[str, ...] = ("thesis", "hardware")
KEYS: tuple[str, ...] = ("knobs.asymmetry", "knobs.command_latency")
TABLE_NAME = "envelope.md"
#: The table's intervals, key → (low, high, tol): wider than the envelope command's default for the
#: asymmetry, since the go-to-point fallback (hardware mode) holds beyond 30 %.
INTERVALS: dict[str, tuple[float, float, float]] = {
    "knobs.asymmetry": (0.0, 0.5, 0.0125),
    "knobs.command_latency": (0.0, 0.16, 0.005),
}


def commit() -> str:
    """The checkout's commit (``+dirty`` when tracked files differ from it), or ``unknown``."""
    try:
        head = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _short(key: str) -> str:
    return key.removeprefix("knobs.")


def result_path(out: Path, scenario: str, mode: str, key: str) -> Path:
    return out / f"{scenario}_{mode}_{_short(key)}.json"


def _fmt(x: float | None, key: str) -> str:
    if x is None:
        return "–"
    return f"{x * 1e3:.4g} ms" if key.endswith("latency") else f"{x * 100:.4g} %"


def _edge(e: Mapping[str, Any], key: str, high: float) -> str:
    up, fail = e["holds_up_to"], e["fails_at"]
    if up is None:
        text = f"never (fails at {_fmt(fail, key)})"
    elif fail is None:
        text = f"≥ {_fmt(high, key)}"
    else:
        text = f"{_fmt(up, key)} (fails {_fmt(fail, key)})"
    return text + ("" if e["monotone"] else " ⚠ not monotone")


def markdown_table(results: Sequence[Mapping[str, Any]]) -> str:
    """One row per scenario × mode × knob: the largest value at which each contract holds on every seed
    (and the value it failed at), and which contract fails first."""
    head = ("| scenario | mode | knob | P1 (hardware: P1.hw) holds up to | P2 | P3 | spec | first to fail |\n"
            "|---|---|---|---|---|---|---|---|")
    rows = [head]
    for r in results:
        k = r["key"]
        first = r.get("first_to_fail") or []
        names = ["P1.hw" if c == "P1" and r["mode"] == "hardware" else c for c in first]
        first_text = f"{', '.join(names)} at {_fmt(r['first_failure_at'], k)}" if names else "none"
        cells = [_edge(r["edges"][c], k, r["high"]) for c in ("P1", "P2", "P3", "spec")]
        rows.append(f"| {r['scenario']} | {r['mode']} | {_short(k)} | " + " | ".join(cells) + f" | {first_text} |")
    return "\n".join(rows) + "\n"


def run_table(out: Path, *, scenarios: Sequence[str] = SCENARIOS, modes: Sequence[str] = MODES,
              keys: Sequence[str] = KEYS, seeds: Sequence[int] = (0, 1), workers: int = 1,
              preset: str | None = None, force: bool = False, experiments: Path = ROOT / "experiments",
              log: Any = None) -> list[dict[str, Any]]:
    """Measure (or reuse) every envelope of the table; write the JSON files and ``envelope.md``."""
    from hiercon_mj.experiments.envelope import contract_envelope

    out.mkdir(parents=True, exist_ok=True)
    measured_on = commit()  # once, at the start: the code that runs (later edits do not change it)
    fixed: dict[str, Any] = {"run.laps": 1, **({"sim.preset": preset} if preset else {})}
    results = []
    for scenario in scenarios:
        for key in keys:
            for mode in modes:
                path = result_path(out, scenario, mode, key)
                low, high, tol = INTERVALS[key]
                if path.is_file() and not force:
                    old = json.loads(path.read_text(encoding="utf-8"))
                    if (old.get("seeds") == list(seeds) and old.get("fixed") == fixed
                            and (old.get("low"), old.get("high"), old.get("tol")) == (low, high, tol)):
                        results.append(old)
                        continue
                t0 = time.perf_counter()
                env = contract_envelope(experiments / f"{scenario}.toml", mode=mode, key=key, low=low, high=high,
                                        tol=tol, seeds=seeds, fixed=fixed, workers=workers)
                r = {**env.to_json(), "commit": measured_on, "wall_s": round(time.perf_counter() - t0, 1),
                     "measured": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}
                r = json.loads(json.dumps(r))  # as read back: lists, not tuples
                path.write_text(json.dumps(r, indent=2) + "\n", encoding="utf-8")
                if log is not None:
                    first = ", ".join(r["first_to_fail"]) or "none"
                    print(f"{scenario} {mode} {_short(key)}: {r['runs']} runs, {r['wall_s']:.0f} s; first to fail "
                          f"{first} at {r['first_failure_at']}", file=log, flush=True)
                results.append(r)
    commits = sorted({r.get("commit", "unknown") for r in results})
    text = (markdown_table(results) + f"\nSeeds {list(seeds)}; one lap each"
            + (f"; robot preset {preset}" if preset else "") + f"; measured on commit {', '.join(commits)}.\n")
    (out / TABLE_NAME).write_text(text, encoding="utf-8")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m hiercon_mj.experiments.envelope_table", description=__doc__)
    p.add_argument("--out", default=str(ROOT / "experiments" / "envelope"), help="directory of the results")
    p.add_argument("--scenario", nargs="+", default=list(SCENARIOS), help="experiments/<name>.toml files")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    p.add_argument("--workers", type=int, default=1)
    p.add_argument("--preset", help="robot preset for every run (sim.preset)")
    p.add_argument("--force", action="store_true", help="measure again what OUT already holds")
    args = p.parse_args(argv)
    results = run_table(Path(args.out), scenarios=args.scenario, seeds=args.seeds, workers=args.workers,
                        preset=args.preset, force=args.force, log=sys.stderr)
    print(markdown_table(results), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
