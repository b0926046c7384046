"""``hiercon compare LOG [--preset NAME] [--out DIR] [--faces ideal,nominal,calibrated] [--no-closed-loop]``.

Compares a recorded run (a run directory) with simulation (:mod:`hiercon_mj.experiments.compare`): the
recorded wheel commands replayed open loop on the ideal model, the nominal MuJoCo robot and the calibrated
one (pose error over time), and the recorded experiment re-run closed loop on each (contract verdicts and
margins, spec, completion time). ``--preset`` names the calibrated robot (a preset name or TOML file);
without it the run's ``calibration/<robot>/preset.toml`` is used, or a calibration is made now.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("compare", help="sim-to-real gap of a recorded run: replay on ideal/nominal/calibrated sims")
    p.add_argument("log", help="recorded run directory (or its log.mcap)")
    p.add_argument("--preset", help="calibrated face's robot preset (name or .toml; default: calibrate)")
    p.add_argument("--out", help="output directory (default: LOG_DIR/compare)")
    p.add_argument("--faces", default="ideal,nominal,calibrated", help="comma-separated faces to compare")
    p.add_argument("--no-closed-loop", action="store_true", help="only the open-loop command replay")
    p.add_argument("--segment", type=float, default=2.0, help="re-anchored replay segment [s] (0: skip)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.commands.progress import WORK_FORMAT, Ticker, bars_enabled
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.runtime.rundir import require_complete

    run_dir = require_complete(args.log, what="hiercon compare")
    from hiercon_mj.experiments.compare import compare_run

    faces = [f.strip() for f in args.faces.split(",") if f.strip()]
    if not faces:
        raise ConfigError(f"--faces must name at least one of ideal, nominal, calibrated, got {args.faces!r}")
    out = Path(args.out) if args.out else run_dir / "compare"
    # the work is counted in simulated seconds (replays, calibration, closed-loop re-runs), total known up front
    enabled = bars_enabled()
    with Ticker("compare", total=1.0, enabled=enabled, bar_format=WORK_FORMAT) as ticker:

        def progress(done: float, total: float, stage: str) -> None:
            if total != ticker.total:
                ticker.set_total(total)
            ticker.stage(done, stage)

        comp = compare_run(run_dir, out, preset=args.preset, faces=faces, closed_loop=not args.no_closed_loop,
                           segment_s=args.segment if args.segment > 0 else None,
                           progress=progress if enabled else None)
    for line in format_comparison(comp):
        print(line)
    print(f"report: {out / 'report.md'}")
    return 0


def _mm(v: Any) -> str:
    return "–" if not isinstance(v, int | float) or isinstance(v, bool) else f"{v * 1e3:+.2f} mm"


def _s(v: Any) -> str:
    return "–" if not isinstance(v, int | float) or isinstance(v, bool) else f"{v:.2f} s"


def format_comparison(comp: Any) -> list[str]:
    """The printed lines of a :class:`~hiercon_mj.experiments.compare.Comparison`: lengths in mm with two
    decimals, times in s with two decimals, margins signed (< 0: violated)."""
    lines = []
    for face, per in comp.replay.items():
        for robot, st in per.items():
            seg = st.get("segment_rms_m")
            lines.append(f"{face:>10} {robot}: open-loop pose error RMS {st['rms_m'] * 1e3:.2f} mm, final "
                         f"{st['final_m'] * 1e3:.2f} mm" + ("" if seg is None else f", re-anchored RMS "
                                                              f"{seg * 1e3:.2f} mm"))
    rows = ([("recorded", comp.recorded)] if comp.recorded else []) + list(comp.closed_loop.items())
    for face, d in rows:
        lines.append(f"{face:>10} closed loop: {d.get('verdict')}, spec {d.get('spec_satisfied')}, completion "
                     f"{_s(d.get('completion_s'))}; margins P1 {_mm(d.get('P1.margin'))}, P2 "
                     f"{_mm(d.get('P2.margin'))}, P3 {_mm(d.get('P3.margin'))}")
    lines += [f"  note: {n}" for n in comp.notes]
    return lines
