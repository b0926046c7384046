"""``hiercon run FILE [--driver ideal|mujoco|lab] [--out DIR] [--laps K | --duration S] [--seed N] [--view]``.

Runs one experiment file through the whole hierarchy and writes a run directory (config.toml, log.mcap,
summary.json, report.md, figures/; see :mod:`hiercon_mj.runtime.log`). Prints a status line every few
wall seconds; Ctrl-C ends the run cleanly (log closed, summary says ``"interrupted": true``). Exit status:
0 when the run completed with the specification satisfied, 3 when it ran but the specification was not
satisfied (or it was interrupted / stopped early), 5 when it stopped early (no plan at the start or during
the run, unrecoverable, stalled, timed out), 1 on an error (the README's "Exit codes").
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from hiercon_mj.commands.exitcodes import EPILOG, ExitCode, for_summary
from hiercon_mj.drivers.registry import driver_names
from hiercon_mj.errors import ConfigError, NoPlanError

if TYPE_CHECKING:
    from hiercon_mj.experiment import Experiment
    from hiercon_mj.runtime.rundir import Committed
    from hiercon_mj.runtime.setup import Components


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("run", help="run an experiment file through the hierarchy and write a run directory",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("file", help="experiment TOML file")
    p.add_argument("--driver", choices=driver_names(), help="driver (default: the file's run.driver)")
    p.add_argument("--out", help="run directory (default: runs/<name>-<time>-s<seed>); must not exist")
    p.add_argument("--force", action="store_true", help="replace --out if it already holds a run")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--laps", type=int, help="stop after K completed suffix cycles")
    g.add_argument("--duration", type=float, help="stop after S seconds of driver time")
    p.add_argument("--seed", type=int, help="seed of every random process (default: the file's run.seed)")
    p.add_argument("--no-figures", action="store_true", help="skip the matplotlib figures")
    p.add_argument("--quiet", action="store_true", help="no status lines or progress bar")
    p.add_argument("--view", action="store_true",
                   help="live meshcat view of the run (prints its URL); in a terminal the view stays up after "
                        "the run until Ctrl-C")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.log import default_run_dir
    from hiercon_mj.runtime.runner import with_run_options

    check_run_options(laps=args.laps, duration=args.duration)
    path = Path(args.file)
    exp = load_experiment(path)
    exp = with_run_options(exp, driver=args.driver, laps=args.laps, duration=args.duration, seed=args.seed)
    out = Path(args.out) if args.out else default_run_dir("runs", exp.name, seed=exp.run.seed)
    return execute(exp, out, figures=not args.no_figures, quiet=args.quiet, base_dir=path.parent, view=args.view,
                   force=args.force)


def check_run_options(*, laps: int | None, duration: float | None) -> None:
    """``--laps`` and ``--duration`` checks shared by ``run`` and ``demo``.

    Raises:
        ConfigError: ``laps`` < 1 (a run of no lap is vacuous) or ``duration`` not a positive finite number.
    """
    import math

    if laps is not None and laps < 1:
        raise ConfigError(f"`--laps` must be at least 1, got {laps!r}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ConfigError(f"`--duration` must be a positive number of seconds, got {duration!r}")


def execute(exp: Experiment, out: Path, *, figures: bool = True, quiet: bool = False,
            base_dir: Path | None = None, view: bool = False, force: bool = False) -> int:
    """Run and print the outcome; shared by ``run`` and ``demo``. ``view``: a live meshcat view;
    ``force``: replace ``out`` if it holds a run."""
    from hiercon_mj.commands.progress import RunProgress, bars_enabled
    from hiercon_mj.runtime.rundir import check_out

    if exp.run.laps is not None and exp.run.laps < 1 and exp.run.duration is None:
        raise ConfigError(f"experiment {exp.name!r}: `run.laps` must be at least 1 (a run of no lap is vacuous), "
                          f"got {exp.run.laps!r}")
    check_out(out, overwrite=force)  # refuse before anything is built
    try:
        from hiercon_mj.runtime.runner import run_experiment

        comps = build_or_no_plan(exp, base_dir=base_dir, command="hiercon run", out=out)
    except KeyboardInterrupt:
        print(f"hiercon run: interrupted while setting up; nothing written to {out}", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if comps is None:
        return ExitCode.STOPPED
    live = None
    wrapper = None
    if view:
        from hiercon_mj.viz.live import LiveView, LogTee

        live = LiveView(comps.workspace, [r.name for r in exp.robots])
        wrapper = lambda writer: LogTee(writer, live)  # noqa: E731

    bar = RunProgress(exp.name, enabled=bars_enabled(quiet=quiet))
    if bar.enabled and exp.run.status_period > 0.5:  # a bar redrawn every 2 s would look stuck
        import dataclasses

        exp = exp.replace(run=dataclasses.replace(exp.run, status_period=0.5))
    placed: list[tuple[Committed, bool]] = []  # where the run directory went (set once it is there)

    def status(line: str) -> None:
        if not quiet and not bar.enabled:
            print(line, file=sys.stderr, flush=True)

    print(f"hiercon run: {exp.name} on {exp.run.driver} ({exp.tracking.mode} mode) -> {out}", file=sys.stderr,
          flush=True)
    bar.start()
    try:
        from hiercon_mj.viz.figures import write_figures

        res = run_experiment(exp, out_dir=out, components=comps, status=status,
                             figures=write_figures if figures else None, base_dir=base_dir,
                             log_wrapper=wrapper, progress=bar, overwrite=force,
                             on_commit=lambda c, missing: placed.append((c, missing)))
    except KeyboardInterrupt:  # before the loop started (nothing written), during the figures or at the end
        bar.close()
        if placed:
            committed, missing = placed[0]
            done = ("the run directory is complete but some figures are missing" if missing
                    else "the run directory is complete")
            print(f"hiercon run: interrupted; {done}: {committed.path}{committed.note(out)}", file=sys.stderr)
        else:
            print(f"hiercon run: interrupted; nothing written: {out}", file=sys.stderr)
        if live is not None:
            live.close()
        return ExitCode.INTERRUPTED
    except BaseException:
        bar.close()
        if live is not None:
            live.close()
        raise
    bar.close()
    s = res.summary
    c = s["contracts"]
    m = s["metrics"]

    def fmt(v: dict) -> str:
        margin = v["margin"]
        mm = "n/a" if margin is None else f"{margin * 1e3:+.2f} mm"
        return f"{'holds' if v['holds'] else 'VIOLATED'} (margin {mm})"

    print(f"verdict: {s['verdict']} - {s['message']}")
    from hiercon_mj.runtime.report import spec_status

    print(f"spec satisfied: {spec_status(s)[0]}  laps: {s['laps_completed']}  replans: {len(s['replans'])}")
    if "P1.hw" in c:
        print(f"P1.hw {fmt(c['P1.hw'])}  P2 {fmt(c['P2'])}  P3 {fmt(c['P3'])}  (thesis P1 {fmt(c['P1'])})")
    else:
        print(f"P1 {fmt(c['P1'])}  P2 {fmt(c['P2'])}  P3 {fmt(c['P3'])}")
    if c["blame"]:
        print(f"blame: {c['blame']['contract']} (layer {c['blame']['layer']}) at t = {c['blame']['t']}")
    rms = m["tracking_rms_m"]
    print(f"tracking RMS {rms * 1e3 if rms is not None else float('nan'):.2f} mm, "
          f"MPC median {m['mpc_solve_ms']['median'] or 0:.2f} ms, rtf {m['rtf'] or 0:.0f}x, wall {m['wall_s']:.2f} s")
    note = res.committed.note(out) if res.committed is not None else ""
    print(f"run directory: {res.run_dir}{note}", flush=True)
    if live is not None:
        # A simulated run is over long before anyone opens the page: keep the scene up for an
        # interactive user (never in scripts, CI or tests, where stdin is not a terminal).
        if sys.stdin is not None and sys.stdin.isatty() and s["verdict"] != "interrupted":
            live.hold()
        live.close()
    return for_summary(s)


def build_or_no_plan(exp: Experiment, *, base_dir: Path | None, command: str, out: Path) -> Components | None:
    """:func:`~hiercon_mj.runtime.setup.build_components`, or ``None`` after printing the ``no_plan`` verdict
    when no accepting run exists from the start (:class:`~hiercon_mj.errors.NoPlanError`): the caller exits
    :data:`ExitCode.STOPPED` (5), as a run that loses its plan does. Other errors propagate."""
    from hiercon_mj.runtime.setup import build_components

    try:
        return build_components(exp, base_dir=base_dir)
    except NoPlanError as exc:
        print(f"verdict: no_plan - no plan at the start: {exc}", flush=True)
        print(f"{command}: no plan at the start; nothing written to {out}", file=sys.stderr, flush=True)
        return None
