"""``hiercon envelope FILE [--mode thesis|hardware|both] [--key KNOB] [--low --high --tol] [--seeds ...]``.

The largest wheel-gain asymmetry (or command latency) at which each contract still holds on every seed,
per tracking mode, by bisection over seeded MuJoCo runs (:mod:`hiercon_mj.experiments.envelope`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("envelope", help="largest wheel asymmetry / latency at which each contract still holds")
    p.add_argument("file", help="experiment file (TOML)")
    p.add_argument("--mode", choices=("thesis", "hardware", "both"), default="both", help="tracking mode(s)")
    p.add_argument("--key", default="knobs.asymmetry", choices=("knobs.asymmetry", "knobs.command_latency"),
                   help="the robot knob to bisect over")
    p.add_argument("--low", type=float, default=0.0, help="lower end of the interval")
    p.add_argument("--high", type=float, default=0.3, help="upper end of the interval")
    p.add_argument("--tol", type=float, default=0.0125, help="width of the bracket around each edge")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds every value must hold on")
    p.add_argument("--workers", type=int, default=1, help="processes for the runs at one value")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--out", help="write envelope.json here (a file or a directory)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.experiments.envelope import contract_envelope

    modes = ("thesis", "hardware") if args.mode == "both" else (args.mode,)
    quiet = args.json or not sys.stderr.isatty()
    results = []
    for mode in modes:
        env = contract_envelope(args.file, mode=mode, key=args.key, low=args.low, high=args.high, tol=args.tol,
                                seeds=args.seeds, workers=args.workers,
                                progress=None if quiet else lambda line: print(line, file=sys.stderr))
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
    unit = " s" if args.key.endswith("latency") else ""
    for r in results:
        print(f"{r['scenario']} ({r['mode']} mode, {args.key}, seeds {r['seeds']}):")
        for c, e in r["edges"].items():
            up, fail = e["holds_up_to"], e["fails_at"]
            label = "P1.hw" if c == "P1" and r["mode"] == "hardware" else c
            if up is None:
                text = f"fails already at {fail:g}{unit}"
            elif fail is None:
                text = f"holds up to {up:g}{unit} (the whole interval)"
            else:
                text = f"holds up to {up:g}{unit}, fails at {fail:g}{unit}"
            warn = "" if e["monotone"] else f"  (not monotone: {e['disagreeing']})"
            print(f"  {label:6s} {text}{warn}")
    return 0
