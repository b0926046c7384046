"""``hiercon sweep FILE [--out DIR] [--workers N | --scheduler ADDRESS] [--retry-failed]``.

Runs a sweep file (grid or random search over dotted experiment keys and robot knobs; format in
:mod:`hiercon_mj.experiments.sweep`) headless, on a local process pool (default) or a Dask distributed
cluster, and writes ``results.parquet`` (or ``--table csv``), ``best.json``, ``report.md`` and ``figures/``.
Running it again with the same ``--out`` resumes: finished points are kept, the rest run. A
``kind = "wheel_step"`` file sweeps wheel knobs with batched speed-step responses (one ``mujoco.rollout``
call) instead of full runs.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="grid/random search over experiment parameters (resumable, local or Dask)")
    p.add_argument("file", help="sweep TOML file")
    p.add_argument("--out", help="output directory (default: runs/sweep-<name>); reuse it to resume")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local processes (default: CPU count; 0 = in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler address (tcp://host:8786)")
    p.add_argument("--table", choices=("parquet", "csv", "both"),
                   help="results table format (default: the file's `table`, else parquet)")
    p.add_argument("--max-runs", type=int, metavar="N",
                   help="run at most N of the points not yet done, then stop (run again to continue)")
    p.add_argument("--retry-failed", action="store_true", help="run again the points that ended in an error")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    import dataclasses

    from hiercon_mj.commands.progress import bars_enabled
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiments.sweep import load_sweep, run_sweep
    from hiercon_mj.experiments.sweep.report import best_line

    if args.workers is not None and args.workers < 0:
        raise ConfigError(f"`--workers` must be >= 0, got {args.workers!r}")
    if args.max_runs is not None and args.max_runs < 1:
        raise ConfigError(f"`--max-runs` must be at least 1, got {args.max_runs!r}")
    defn = load_sweep(args.file)
    if args.table:
        defn = dataclasses.replace(defn, table=args.table)
    out = Path(args.out) if args.out else Path("runs") / f"sweep-{defn.name}"
    res = run_sweep(defn, out, workers=args.workers, scheduler=args.scheduler,
                    progress=bars_enabled(quiet=args.no_progress), retry_failed=args.retry_failed,
                    max_runs=args.max_runs)
    errors = sum(r.get("status") != "ok" for r in res.rows)
    print(f"hiercon sweep: {sweep_tally(len(res.ran), len(res.skipped), errors, res.left)}, "
          f"{res.wall_s:.1f} s -> {res.table}", file=sys.stderr)
    for i, b in enumerate(res.best[:3], 1):
        print(f"  best {i}: {best_line(defn, b)}")
    if res.interrupted:
        print("hiercon sweep: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    if res.left:
        print(f"hiercon sweep: stopped at --max-runs {args.max_runs}; run the same command again to run the "
              f"{res.left} left", file=sys.stderr)
    return 0 if errors == 0 else 3


def sweep_tally(ran: int, resumed: int, failed: int, left: int = 0) -> str:
    """``"45 points run, 0 resumed, 0 failed"`` (singular for one; ``", 3 left"`` when capped)."""
    def n(k: int, what: str) -> str:
        return f"{k} {what}{'' if k == 1 else 's'}"

    return (f"{n(ran, 'point')} run, {resumed} resumed, {failed} failed"
            + (f", {n(left, 'point')} left (--max-runs)" if left else ""))
