"""``hiercon bench NAME [--json] [--quick]``: run one benchmark, ours vs its baseline, same process."""

from __future__ import annotations

import argparse
import json

from hiercon_mj.bench import BENCHMARKS, run_benchmark
from hiercon_mj.commands.exitcodes import ExitCode


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark (ours vs a baseline in the same run)")
    p.add_argument("name", choices=BENCHMARKS)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--quick", action="store_true", help="few repetitions (smoke test)")
    p.add_argument("--figure", metavar="PATH", default=None,
                   help="also draw the benchmark's figure to PATH (PNG; benchmarks with a figure: fullstack)")
    p.set_defaults(func=_main)


def _main(args: argparse.Namespace) -> int:
    import importlib
    import sys

    draw = getattr(importlib.import_module(f"hiercon_mj.bench.{args.name}"), "figure", None)
    if args.figure and draw is None:
        print(f"hiercon bench: error: benchmark {args.name!r} has no figure (--figure)", file=sys.stderr)
        return ExitCode.USAGE
    result = run_benchmark(args.name, quick=args.quick)
    if args.figure:
        path = draw(result, args.figure)
        print(f"figure: {path}", file=sys.stderr)
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
        return 0
    print(f"benchmark {result.name}: ours {result.median_ms:.4g} ms median, "
          f"baseline ({result.baseline}) {result.baseline_median_ms:.4g} ms, speedup {result.speedup:.3g}x")
    for row in result.rows:
        print("  " + ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
    return 0
