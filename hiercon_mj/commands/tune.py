"""``hiercon tune FILE [--out DIR] [--trials N] [--runs N] [--sampler S] [--pruner P] [--workers N | --scheduler
ADDRESS] [--against SWEEP_DIR]``.

Tunes a sweep file's parameters with Optuna (format of the ``[tune]`` section in
:mod:`hiercon_mj.experiments.tune.settings`): maximises the worst contract margin over the file's seeds,
subject to the specification being satisfied, re-runs the best trial on fresh seeds, and writes
``study.db`` (SQLite; the same ``--out`` resumes the study), ``trials.parquet``, ``results.parquet``,
``best.json``, ``report.md`` and ``figures/history.png``. ``--against`` draws a sweep of the same file
(``hiercon sweep FILE --out SWEEP_DIR``), scored the same way, into the history figure.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("tune", help="Optuna tuning over a sweep file's parameters (resumable, local or Dask)")
    p.add_argument("file", help="sweep TOML file (its [tune] section sets the search)")
    p.add_argument("--out", help="output directory (default: runs/tune-<name>); reuse it to resume")
    p.add_argument("--trials", type=int, help="trials to finish (overrides [tune] trials)")
    p.add_argument("--runs", type=int, help="budget of runs, trial × seed (overrides [tune] runs)")
    p.add_argument("--sampler", choices=("tpe", "random", "cmaes", "gp", "qmc"), help="Optuna sampler")
    p.add_argument("--pruner", choices=("hopeless", "median", "none"), help="pruning of hopeless trials")
    p.add_argument("--sampler-seed", type=int, help="seed of the sampler")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, help="local processes (default: CPU count; 0 = in this process)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="Dask distributed scheduler address (tcp://host:8786)")
    p.add_argument("--against", metavar="SWEEP_DIR", help="a sweep of the same file to compare with")
    p.add_argument("--no-rerun", action="store_true", help="skip the re-run of the best trial on fresh seeds")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.commands.progress import bars_enabled
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiments.sweep import load_sweep, read_rows
    from hiercon_mj.experiments.tune import tune_settings

    try:
        from hiercon_mj.experiments.tune.report import summary_lines
        from hiercon_mj.experiments.tune.study import run_tune
    except ModuleNotFoundError as exc:
        if exc.name != "optuna":
            raise
        raise ConfigError("`hiercon tune` needs Optuna (pip install 'hiercon_mj[sweep]')") from exc
    if args.workers is not None and args.workers < 0:
        raise ConfigError(f"`--workers` must be >= 0, got {args.workers!r}")
    defn = load_sweep(args.file)
    settings = tune_settings(defn.tune, source=args.file, trials=args.trials, runs=args.runs,
                             sampler=args.sampler, pruner=args.pruner, sampler_seed=args.sampler_seed)
    against = None
    if args.against:
        against = read_rows(args.against)
        if not against:
            raise ConfigError(f"`--against`: no sweep rows in {args.against!r}")
    out = Path(args.out) if args.out else Path("runs") / f"tune-{defn.name}"
    res = run_tune(defn, out, settings=settings, workers=args.workers, scheduler=args.scheduler,
                   progress=bars_enabled(quiet=args.no_progress), rerun_best=not args.no_rerun, against=against)
    print(f"hiercon tune: {res.ran} runs in this call, {res.wall_s:.1f} s -> {out / 'report.md'}", file=sys.stderr)
    for line in summary_lines(defn, res):
        print("  " + line)
    if against:
        from hiercon_mj.experiments.sweep.units import fmt
        from hiercon_mj.experiments.tune.study import score_sweep

        hist = score_sweep(against, defn, settings)
        feas = [h for h in hist if h["feasible"]]
        best = max(feas or hist, key=lambda h: h["value"])
        print(f"  against {args.against}: {len(hist)} points, {sum(h['runs'] for h in hist)} runs, best worst margin "
              f"{fmt(best['worst'], 'm')}" + ("" if best["feasible"] else " (infeasible)"))
    if res.interrupted:
        print("hiercon tune: interrupted; run the same command again to resume", file=sys.stderr)
        return 130
    return 0
