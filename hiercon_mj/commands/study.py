"""``hiercon study contracts DIR [--driver ideal|mujoco] [--workers N | --scheduler ADDR] [--out OUT]
[--preset NAME] [--reclassify]``: run every experiment file of DIR, report each contract's margins and
failures.

The runs go through the sweep machinery (local process pool or Dask, resumable: the same ``--out``
continues); outputs ``contracts.parquet`` (one row per scenario, units in the Parquet metadata),
``report.md`` and ``margins.png`` (:mod:`hiercon_mj.experiments.scenarios.study`). Exit status 0 when every
contract and assumption held and the specification was satisfied in every run that had a plan, 4
otherwise, 130 when interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("study", help="contract study over a folder of experiment files (margins, failures)")
    ssub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    c = ssub.add_parser("contracts", help="run every scenario; margin distribution per contract, failures, "
                        "mechanism classes")
    c.add_argument("folder", help="folder of experiment TOML files (e.g. from `hiercon scenarios generate`)")
    c.add_argument("--driver", choices=("ideal", "mujoco"), default="ideal", help="driver (default: ideal)")
    g = c.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local processes (default: CPU count; 0 = in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler address (tcp://host:8786)")
    c.add_argument("--out", help="output folder (default: <folder>-study-<driver>); reuse it to resume")
    c.add_argument("--preset", help="robot preset of every scenario (sim.preset: nominal, lab, worn, or a file)")
    c.add_argument("--reclassify", action="store_true",
                   help="recompute the stored runs' failure mechanisms from their run directories")
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    r = ssub.add_parser("sim2real", help="held-out robots: draw N robots, calibrate each on one seed, run every "
                        "compensation variant on another (interval coverage, P1-P3 per variant)")
    r.add_argument("--robots", type=int, required=True, help="number of drawn robots N")
    r.add_argument("--seed", type=int, default=0,
                   help="seed S of the draw; robot k is calibrated on seed 1000 S + 2k and run on the next")
    r.add_argument("--out", help="output folder (default: runs/sim2real-s<S>)")
    r.add_argument("--bootstrap", type=int, default=100, help="segment-bootstrap resamples of each fit")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.commands.exitcodes import ExitCode

    if args.action == "sim2real":
        from hiercon_mj.experiments.sim2real import run_sim2real

        out = Path(args.out) if args.out else Path("runs") / f"sim2real-s{args.seed}"
        res = run_sim2real(args.robots, args.seed, out, bootstrap=args.bootstrap,
                           progress=lambda line: print(f"  {line}", file=sys.stderr, flush=True))
        print(res.report.read_text())
        return ExitCode.OK
    from hiercon_mj.commands.progress import bars_enabled
    from hiercon_mj.experiments.scenarios.study import run_contract_study, spec_stats

    folder = Path(args.folder)
    out = Path(args.out) if args.out else folder.with_name(f"{folder.name}-study-{args.driver}")
    res = run_contract_study(folder, out, driver=args.driver, workers=args.workers, scheduler=args.scheduler,
                             preset=args.preset, progress=bars_enabled(quiet=args.no_progress),
                             reclassify=args.reclassify)
    for s in res.stats:
        unit = s["unit"]
        scale, shown = (1e3, "mm") if unit == "m" else (1.0, unit)
        if s["min"] is None:
            margins = ""
        else:
            margins = (f"  min {s['min'] * scale:+.3g} {shown}, p5 {s['p5'] * scale:+.3g} {shown}, "
                       f"median {s['median'] * scale:+.3g} {shown}")
        print(f"{s['contract']:>15}: {s['violations']} violation(s) in {s['runs']} runs{margins}")
    spec = spec_stats(res.rows)
    print(f"specification satisfied in {spec['satisfied']}/{spec['with_plan']} runs with a plan; "
          f"no plan {spec['no_plan']}; failures: {sum(r.get('n_failures') or 0 for r in res.rows)}")
    print(f"hiercon study: {res.ran} run, {res.skipped} resumed, {res.wall_s:.1f} s -> {res.report}",
          file=sys.stderr)
    if res.interrupted:
        print("hiercon study: interrupted; run the same command again to resume", file=sys.stderr)
        return ExitCode.INTERRUPTED
    clean = all(not r.get("n_failures") for r in res.rows)
    return ExitCode.OK if clean else ExitCode.CONTRACT_VIOLATED
