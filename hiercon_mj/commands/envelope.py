"""``hiercon envelope FILE [--mode thesis|hardware|both] [--key KNOB] [--low --high --tol] [--seeds ...]``.

The largest wheel-gain asymmetry (or command latency) at which each contract still holds on every seed,
per tracking mode, by bisection over seeded MuJoCo runs (:mod:`hiercon_mj.experiments.envelope`), and
which contract fails first. A progress bar over the runs (with an ETA: the bisection's rounds are known up
front) on a terminal. ``python -m hiercon_mj.experiments.envelope_table`` runs the documentation's whole table
(contracts.md).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("envelope", help="largest wheel asymmetry / latency at which each contract still holds")
    p.add_argument("file", help="experiment file (TOML)")
    p.add_argument("--mode", choices=("thesis", "hardware", "both"), default="both", help="tracking mode(s)")
    p.add_argument("--key", default="knobs.asymmetry", choices=("knobs.asymmetry", "knobs.command_latency"),
                   help="the robot knob to bisect over")
    p.add_argument("--low", type=float, help="lower end of the interval (default 0)")
    p.add_argument("--high", type=float,
                   help="upper end of the interval (default: 0.3 for the asymmetry, 0.16 s for the latency)")
    p.add_argument("--tol", type=float,
                   help="width of the bracket around each edge (default: 0.0125; 0.005 s for the latency, "
                        "which is bisected on the physics step)")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds every value must hold on")
    p.add_argument("--preset", help="robot preset for every run (sim.preset; default: the experiment's)")
    p.add_argument("--workers", type=int, default=1, help="processes for the runs of one bisection round")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", help="write envelope.json here (a file or a directory)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.commands.progress import Ticker, bars_enabled
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiments.envelope import contract_envelope

    if args.workers < 1:
        raise ConfigError(f"`--workers` must be >= 1, got {args.workers!r}")
    modes = ("thesis", "hardware") if args.mode == "both" else (args.mode,)
    fixed: dict[str, Any] = {"run.laps": 1}
    if args.preset:
        fixed["sim.preset"] = args.preset
    results = []
    enabled = bars_enabled(quiet=args.quiet)
    for mode in modes:
        with Ticker(f"envelope {mode}", total=1, enabled=enabled, unit="run") as bar:

            def run_progress(done: int, total: int, text: str, bar: Any = bar) -> None:
                if total != bar.total:
                    bar.set_total(total)
                bar.stage(done, text)

            env = contract_envelope(args.file, mode=mode, key=args.key, low=args.low, high=args.high, tol=args.tol,
                                    seeds=args.seeds, fixed=fixed, workers=args.workers,
                                    run_progress=run_progress if enabled else None)
        results.append(env.to_json())
    if args.out:
        out = Path(args.out)
        if out.suffix != ".json":
            out.mkdir(parents=True, exist_ok=True)
            out = out / "envelope.json"
        out.write_text(json.dumps(results, indent=2), encoding="utf-8")
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for r in results:
        for line in format_envelope(r):
            print(line)
    return 0


def _label(contract: str, mode: str) -> str:
    return "P1.hw" if contract == "P1" and mode == "hardware" else contract


def format_envelope(r: dict[str, Any]) -> list[str]:
    """The printed lines of one :meth:`Envelope.to_json`: per contract its edge, then what fails first."""
    unit = " s" if r["key"].endswith("latency") else ""
    preset = r.get("fixed", {}).get("sim.preset")
    lines = [f"{r['scenario']} ({r['mode']} mode, {r['key']} in [{r['low']:g}, {r['high']:g}]{unit}, seeds "
             f"{r['seeds']}" + (f", preset {preset}" if preset else "") + f", {r.get('runs', '?')} runs):"]
    for c, e in r["edges"].items():
        up, fail = e["holds_up_to"], e["fails_at"]
        if up is None:
            text = f"fails already at {fail:g}{unit}"
        elif fail is None:
            text = f"holds up to {up:g}{unit} (the whole interval)"
        else:
            text = f"holds up to {up:g}{unit}, fails at {fail:g}{unit}"
        warn = "" if e["monotone"] else f"  (not monotone: {e['disagreeing']})"
        lines.append(f"  {_label(c, r['mode']):6s} {text}{warn}")
    first = r.get("first_to_fail") or []
    if first:
        lines.append(f"  first to fail: {', '.join(_label(c, r['mode']) for c in first)} at "
                     f"{r['first_failure_at']:g}{unit}")
    else:
        lines.append("  first to fail: none in the interval")
    return lines
