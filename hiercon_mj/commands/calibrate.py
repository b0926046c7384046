"""``hiercon calibrate LOG [--robot R] [--out DIR] [--base PRESET] [--latency-max S] [--deadband-max V]``.

Fits the simulator's sim-to-real knobs (effective wheel gains, command latency, deadband, noise levels)
to a recorded run (a run directory or its ``log.mcap``) by replaying its wheel commands in MuJoCo and
minimising the pose error (:mod:`hiercon_mj.experiments.calibrate`): 95 % intervals for the gains,
effects that a test cannot tell from absent written as 0 (each noise tested against the fit's own
noise-free floor, not against zero), the deadband per wheel. Every knob written is reported as *fitted*
(value, interval, test), *not identifiable* from this log (why) or a *prior* (from the ``--base`` preset),
in ``report.md``, ``calibration.parquet`` (``status``, ``reason``), ``preset.toml``'s comment and
``calibration.json``. Refuses (exit status 1, with the reason) a
log it cannot calibrate: an ideal-driver run, a truncated log, too little excitation. Writes, per robot,
``preset.toml`` (use it as ``sim.preset`` or ``robots[].preset``), ``calibration.json``, ``report.md``
and ``figures/profiles.png`` into ``OUT/<robot>/``.

``hiercon calibrate --manoeuvre FILE [--driver mujoco|lab] [--robot R] [--out DIR]`` first drives the
documented excitation sequence (:mod:`hiercon_mj.experiments.manoeuvre`: straight segments, turns, speed
steps, a deadband probe) on each robot of the experiment, with compensation off, logs it, fits it, and
also writes ``compensation.toml`` (the wheel map; name it in ``[sim] compensation`` or
``[lab] compensation``). The manoeuvre fits what the compensation uses plus the pose noise and the
dropout fraction; the wheel-speed and odometry noise levels are priors from ``--base`` unless ``--noise``
fits them too (longer). The robot starts at the experiment's start pose (in the lab: place it there,
facing its heading, with 0.25 m free in front of it; every leg of the manoeuvre is retraced).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="fit MuJoCo robot knobs to a recorded run; writes a robot preset")
    p.add_argument("log", nargs="?", help="run directory or log.mcap (not with --manoeuvre)")
    p.add_argument("--manoeuvre", metavar="FILE", help="experiment file: drive the calibration manoeuvre on its "
                   "robots, then fit (writes compensation.toml too)")
    p.add_argument("--driver", help="with --manoeuvre: the driver (default: the experiment's run.driver)")
    p.add_argument("--robot", help="robot to calibrate (default: every robot of the run)")
    p.add_argument("--out", help="output directory (default: LOG_DIR/calibration)")
    p.add_argument("--base", default="nominal", help="preset the fit starts from (name or .toml; default nominal)")
    p.add_argument("--latency-max", type=float, default=0.06, help="largest command latency tried [s]")
    p.add_argument("--deadband-max", type=float, default=0.04, help="largest deadband tried [m/s]")
    p.add_argument("--segment", type=float, default=2.0, help="multiple-shooting segment length [s]")
    p.add_argument("--bootstrap", type=int, default=200, help="segment-bootstrap resamples (motor-noise test)")
    p.add_argument("--seed", type=int, default=0, help="seed of the bootstrap and the indirect-inference replays")
    p.add_argument("--noise", action="store_true", help="with --manoeuvre: also fit the motor, speed and odometry "
                   "noise (else they are priors from --base, and the report says so)")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from hiercon_mj.commands.progress import WORK_FORMAT, Ticker, bars_enabled
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiments.calibrate import calibrate, write_calibration
    from hiercon_mj.experiments.replay import load_replay_data
    from hiercon_mj.runtime.log import read_run
    from hiercon_mj.runtime.rundir import require_complete
    from hiercon_mj.sim import resolve_preset

    if args.noise and not args.manoeuvre:
        raise ConfigError("--noise belongs to --manoeuvre (a recorded run's calibration always fits the noise)")
    if args.manoeuvre:
        if args.log:
            raise ConfigError("give either a recorded run (LOG) or --manoeuvre FILE, not both")
        return _manoeuvre(args)
    if not args.log:
        raise ConfigError("nothing to calibrate: give a recorded run (LOG) or --manoeuvre FILE")
    run_dir = require_complete(args.log, what="hiercon calibrate")
    try:
        run = read_run(args.log)
    except FileNotFoundError as exc:
        raise ConfigError(str(exc)) from exc
    if run.truncated:
        raise ConfigError(f"hiercon calibrate: the log of {str(run.path)!r} is truncated (its process was killed); "
                          "record the run again")
    if not run.robots:
        raise ConfigError(f"run {str(run.path)!r} holds no robot data (a truncated log, or a run stopped before "
                          "its first message): nothing to calibrate")
    if args.robot and args.robot not in run.robots:
        raise ConfigError(f"robot {args.robot!r} is not in run {str(run.path)!r}; robots: {', '.join(run.robots)}")
    robots = [args.robot] if args.robot else run.robots
    if not robots:
        raise ConfigError(f"hiercon calibrate: the run {str(run_dir)!r} has no robots in its log")
    out = Path(args.out) if args.out else run.path / "calibration"
    base = resolve_preset(args.base)
    if run.summary is None or run.summary.get("interrupted"):
        print(f"  note: run {str(run.path)!r} did not end normally (no summary or interrupted); calibrating "
              "what its log holds", file=sys.stderr)
    results = []
    # one unit of work per robot, each advanced through the fit's stages (weighted by their typical cost)
    with Ticker("calibrate", total=len(robots), enabled=bars_enabled(), bar_format=WORK_FORMAT) as ticker:
        for i, robot in enumerate(robots):
            ticker.stage(i, f"robot {robot}")
            data = load_replay_data(run, robot)
            res = calibrate(data, base=base, base_name=args.base, latency_max=args.latency_max,
                            deadband_max=args.deadband_max,
                            segment_s=args.segment, bootstrap=args.bootstrap, seed=args.seed,
                            progress=_robot_stage(ticker, i, robot, len(robots)))
            results.append((robot, res, write_calibration(res, out / robot, source=str(args.log))))
        ticker.stage(len(robots), "done")
    for _robot, res, paths in results:
        print(format_result(res))
        print(f"  preset: {paths['preset']}", file=sys.stderr)
        for note in res.notes:
            print(f"  note: {note}", file=sys.stderr)
    return 0


def _robot_stage(ticker: Any, i: int, robot: str, n: int) -> Any:
    """The calibration's ``progress(fraction, stage)`` for robot ``i`` of ``n`` on ``ticker``."""
    return lambda fraction, text: ticker.stage(i + fraction, f"{robot} ({i + 1}/{n}): {text}")


def _manoeuvre(args: argparse.Namespace) -> int:
    """Drive the manoeuvre on each robot of the experiment (compensation off), fit, write presets."""
    import dataclasses

    from hiercon_mj.commands.progress import WORK_FORMAT, Ticker, bars_enabled
    from hiercon_mj.errors import ConfigError
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.experiments.manoeuvre import calibrate_by_manoeuvre
    from hiercon_mj.planning.workspace import workspace_from_config
    from hiercon_mj.runtime.setup import make_driver
    from hiercon_mj.sim import resolve_preset

    exp = load_experiment(args.manoeuvre)
    exp = exp.replace(sim=dataclasses.replace(exp.sim, compensation=(), wheel_loop="off"))
    if exp.lab is not None:
        exp = exp.replace(lab=dataclasses.replace(exp.lab, compensation=(), wheel_loop="off"))
    kind = args.driver or exp.run.driver
    names = [r.name for r in exp.robots]
    if args.robot and args.robot not in names:
        raise ConfigError(f"robot {args.robot!r} is not in {args.manoeuvre!r}; robots: {', '.join(names)}")
    ws = workspace_from_config(exp.workspace)
    out = Path(args.out) if args.out else Path("runs") / f"calibration_{exp.name}"
    base = resolve_preset(args.base)
    todo = [r for r in exp.robots if not args.robot or r.name == args.robot]
    lines: list[tuple[Any, Any, Any]] = []
    with Ticker("calibrate", total=len(todo), enabled=bars_enabled(), bar_format=WORK_FORMAT) as ticker:
        for i, r in enumerate(todo):
            drv = make_driver(exp, ws, kind)
            try:
                # the experiment's start pose: the lab user places the robot there, as for the run itself
                start = (float(r.start[0]), float(r.start[1]), float(r.heading))
                address = exp.lab.robot(r.name).address if (kind == "lab" and exp.lab is not None) else None
                lines.append(calibrate_by_manoeuvre(drv, r.name, ws, start, out / r.name, seed=exp.run.seed,
                                                    base=base, base_name=args.base, address=address,
                                                    bootstrap=args.bootstrap, noise=args.noise,
                                                    progress=_robot_stage(ticker, i, r.name, len(todo))))
            finally:
                drv.close()
    for m, res, paths in lines:
        print(format_result(res))
        print(f"  preset: {paths['preset']}\n  compensation: {paths['compensation']} (wheel gains "
              f"{m.wheel_gain[0]:.4f}, {m.wheel_gain[1]:.4f}; {m.excitation_s:.1f} s of excitation)", file=sys.stderr)
        for note in res.notes:
            print(f"  note: {note}", file=sys.stderr)
    return 0


def format_result(res: Any) -> str:
    """A few lines of a :class:`~hiercon_mj.experiments.calibrate.CalibrationResult`, rounded, with units;
    each noise level with what it is (fitted, not identifiable, prior)."""
    g, ci = res.wheel_gain, res.wheel_gain_ci95
    fits = res.knob_fits
    dbs = []
    for w, side in enumerate(("left", "right")):
        f = fits.get(f"deadband.{side}")
        v, iv = res.deadband[w], res.deadband_interval[w]
        if f is not None and f.status != "fitted":
            dbs.append(f"{side} not identifiable ({v * 1e3:.1f} mm/s kept from the base)")
        else:
            dbs.append(f"{side} {v * 1e3:.1f} mm/s (in ({iv[0] * 1e3:g}, {iv[1] * 1e3:g}] mm/s)" if v > 0
                       else f"{side} 0 (no evidence of one; < {iv[1] * 1e3:g} mm/s)")
    db = ", ".join(dbs)

    def noise(key: str, scale: float, fmt: str, unit: str) -> str:
        f = fits.get(key)
        v = getattr(res, key) if (f is None or f.value is None) else f.value
        text = f"{v * scale:{fmt}}{unit}"
        if f is None or f.status == "fitted":
            hi = "" if f is None or f.ci95 is None else f" (<= {f.ci95[1] * scale:{fmt}})"
            return text + (hi if v == 0 else "")
        return f"{text} [{f.status}{': ' + f.reason.split(':')[0] if f.status == 'prior' else ''}]"

    return (f"{res.robot}: wheel_gain {g[0]:.4f} [{ci[0][0]:.4f}, {ci[0][1]:.4f}], {g[1]:.4f} "
            f"[{ci[1][0]:.4f}, {ci[1][1]:.4f}] (95 %); command latency {res.command_latency * 1e3:.0f} ms, "
            f"pose latency {res.pose_latency * 1e3:.0f} ms; deadband {db}\n"
            f"  noise: pose {noise('pose_noise', 1e3, '.2f', ' mm')}, heading "
            f"{noise('pose_heading_noise', 1.0, '.4f', ' rad')}, dropout {noise('pose_dropout', 1.0, '.4f', '')}, "
            f"motor {noise('motor_noise', 1.0, '.3f', '')}, speed {noise('speed_noise', 1e3, '.2f', ' mm/s')}, "
            f"odometry {noise('odometry_noise', 1.0, '.3f', '')}; pose RMS "
            f"{res.rms_nominal * 1e3:.2f} mm (base) -> {res.rms_fit * 1e3:.2f} mm (fit)")
