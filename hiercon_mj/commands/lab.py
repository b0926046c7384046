"""``hiercon lab check [FILE] [--emulate]``, ``hiercon lab run FILE [--emulate]``, ``hiercon lab soak``.

``check`` finds the base station, pings every configured robot (acks, link quality, battery), and
checks that mocap sees every robot's rigid body; it prints one line per check and exits 0 when all pass,
1 otherwise. ``run`` runs an experiment through the hierarchy on the lab driver and prints the verdict.

The robots come from a ``[lab]`` table (``check FILE``; ``run FILE --lab LAB.toml``, or the experiment's
own ``[lab]`` section once experiments carry one) (``robots = [{ name, address, rigid_body }, ...]``, and
the ``radio``, ``mocap``, ``safety`` sub-tables of :class:`~hiercon_mj.drivers.lab.LabConfig`). With
``--emulate`` the emulated base station and NatNet server stand in for the hardware (MuJoCo robots
behind them), so the whole path can be tried without a lab. ``soak`` runs the emulated lab in real time
with CPU-burning processes alongside and reports deadline misses, watchdog trips and link statistics
(:mod:`hiercon_mj.drivers.emulators.soak`).
"""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path
from typing import Any

from hiercon_mj.config import from_mapping, read_toml
from hiercon_mj.errors import ConfigError, DriverError


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``hiercon lab check`` and ``hiercon lab run`` to the CLI."""
    p = sub.add_parser("lab", help="the real robots: check the radio and mocap, run an experiment")
    lab_sub = p.add_subparsers(dest="lab_command", metavar="ACTION")
    c = lab_sub.add_parser("check", help="find the dongle, ping the robots, check that mocap sees them")
    c.add_argument("file", nargs="?", help="experiment or lab TOML file with a [lab] table")
    c.add_argument("--emulate", action="store_true", help="check against the emulated base station and mocap")
    c.add_argument("--wait", type=float, default=1.0, help="seconds to listen to radio and mocap (default 1)")
    c.add_argument("--emulate-loss", type=float, default=0.0, help=argparse.SUPPRESS)  # tests: emulated packet loss
    c.set_defaults(func=check_main)
    r = lab_sub.add_parser("run", help="run an experiment on the lab driver")
    r.add_argument("file", help="experiment TOML file (with a [lab] table for real robots)")
    r.add_argument("--lab", help="TOML file with the [lab] table (default: the experiment's own [lab])")
    r.add_argument("--emulate", action="store_true", help="emulated base station + mocap in front of MuJoCo")
    r.add_argument("--realtime", action="store_true", help="emulate in real time with threads (not lock-step)")
    r.add_argument("--out", help="run directory (default: runs/<name>-<time>-s<seed>); must not exist")
    r.add_argument("--force", action="store_true", help="replace --out if it already holds a run")
    r.add_argument("--seed", type=int, help="seed (emulation: the simulated robots' noise)")
    r.add_argument("--no-figures", action="store_true", help="skip the matplotlib figures")
    r.add_argument("--quiet", action="store_true", help="no status lines")
    r.set_defaults(func=run_main)
    s = lab_sub.add_parser("soak", help="long emulated-lab run in real time under CPU load: deadlines, link, trips")
    s.add_argument("--duration", type=float, default=1800.0, help="wall seconds (default 1800 = 30 min)")
    s.add_argument("--robots", type=int, default=2, help="emulated robots (default 2)")
    s.add_argument("--hog", type=int, default=1, help="CPU-burning processes alongside (default 1)")
    s.add_argument("--hog-nice", type=int, default=0, help="niceness of the hog processes (default 0)")
    s.add_argument("--seed", type=int, default=0, help="seed of the simulated robots' noise")
    s.add_argument("--loss", type=float, default=0.0, help="probability the emulated radio loses a packet")
    s.add_argument("--json", action="store_true", help="print the report as JSON")
    s.set_defaults(func=soak_main)
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])


def udev_rule_path() -> str:
    """Where the packaged udev rule lives (to copy into /etc/udev/rules.d/)."""
    return str(resources.files("hiercon_mj.drivers") / "udev" / "99-elisa3.rules")


def load_lab_config(path: str | None) -> tuple[Any, list[str]]:
    """``(LabConfig, robot names)`` from a TOML file's ``[lab]`` table (names from ``[[robots]]`` too).

    Raises:
        ConfigError: unreadable file, bad TOML, or a bad ``[lab]`` table (the dotted key is named).
    """
    from hiercon_mj.drivers.lab import LabConfig

    if path is None:
        return LabConfig(), []
    data = read_toml(path, what="lab file")
    cfg = from_mapping(LabConfig, data.get("lab", {}), prefix="lab")
    names = [str(r.get("name")) for r in data.get("robots", []) if isinstance(r, dict)]
    return cfg, names


def _line(ok: bool, text: str) -> bool:
    print(f"[{'ok' if ok else 'FAIL'}] {text}")
    return ok


def check_main(args: argparse.Namespace) -> int:
    """``hiercon lab check``: dongle, robots (battery, link), mocap; exit status 0 when everything is ok."""
    from hiercon_mj.drivers.lab import LabDriver, LabRobotConfig

    cfg, names = load_lab_config(args.file)
    names = [r.name for r in cfg.robots] or names
    if not args.emulate and not cfg.robots:
        raise ConfigError("no robots to check: give a file whose [lab] table lists robots (name, address, rigid_body)")
    emulated = None
    if args.emulate:
        import dataclasses

        from hiercon_mj.drivers.emulators import emulated_lab
        from hiercon_mj.drivers.mujoco import MujocoDriver
        from hiercon_mj.planning.workspace import grid_workspace

        names = names or ["elisa1"]
        if not cfg.robots:
            cfg = dataclasses.replace(
                cfg, robots=tuple(LabRobotConfig(n, 3001 + i, 1 + i) for i, n in enumerate(names))
            )
        ws = grid_workspace(3, 3)
        emulated = emulated_lab(MujocoDriver(ws, names), workspace=ws, config=cfg, robot_names=names)
        emulated.base_station.loss_rate = args.emulate_loss
        driver = emulated.driver
        print("(emulated base station and NatNet server on 127.0.0.1)")
    else:
        try:
            driver = LabDriver(cfg, names)
        except DriverError as exc:
            _line(False, f"base station: {exc}")
            print(f"udev rule file: {udev_rule_path()}")
            return 1
    ok = _line(True, "base station found (USB 1915:0101)" if not args.emulate else "emulated base station")
    with driver:
        try:
            driver.start()
        except DriverError as exc:
            _line(False, str(exc))
            return 1
        # measure the link: the longest time between two acknowledgements of each robot while listening
        gap_ms = dict.fromkeys(names, 0.0)
        last_ack = {n: None for n in names}
        t_end = driver.clock() + max(0.1, args.wait)
        while driver.clock() < t_end:
            driver.pause(0.01)
            for n in names:
                t = driver.robot_state(n).last_ack_time
                if t is not None and last_ack[n] is not None and t > last_ack[n]:
                    gap_ms[n] = max(gap_ms[n], 1000.0 * (t - last_ack[n]))
                if t is not None:
                    last_ack[n] = t
        for n in names:
            r = cfg.robot(n)
            st, ls = driver.robot_state(n), driver.link_stats(n)
            answered = ls.acked > 0
            bat = "battery unknown" if st.battery is None else f"battery {st.battery:.0%} (ADC {st.battery_adc})"
            low = st.battery is not None and st.battery < cfg.battery_min
            weak = answered and ls.ack_ratio < cfg.safety.min_ack_ratio
            ok &= _line(
                answered and not low and not weak,
                f"robot {n} (address {r.address}): {ls.acked}/{ls.sent} packets acknowledged "
                f"({ls.ack_ratio:.0%} over the last {min(ls.sent, 50)}; {ls.no_ack} no ack, {ls.failed} failed, "
                f"{ls.empty_acks} empty), longest gap {gap_ms[n]:.0f} ms, {bat}"
                + (f" — below the {cfg.battery_min:.0%} minimum, charge it" if low else "")
                + (f" — link quality below the {cfg.safety.min_ack_ratio:.0%} minimum (safety.min_ack_ratio): "
                   "move the base station closer / change the radio channel" if weak else "")
                + ("" if answered else " — not answering: switched on? address = the number on the robot?"),
            )
        mocap = driver.mocap
        info = getattr(mocap, "server_info", None)
        version = getattr(mocap, "version", None)
        ok &= _line(
            info is not None or version is not None,
            f"mocap server: {info.name if info else 'no server info'}"
            + (f", NatNet {version[0]}.{version[1]}" if version else "")
            + f", {getattr(mocap, 'frames', 0)} frames",
        )
        for n in names:
            r = cfg.robot(n)
            s = mocap.latest(n)
            seen = s is not None and s.valid
            where = f"at ({s.pose[0]:.3f}, {s.pose[1]:.3f}) m, {s.pose[2]:.2f} rad" if seen else (
                "tracking lost" if s is not None else "never seen"
            )
            rb_id = mocap.rigid_body_id(n) if hasattr(mocap, "rigid_body_id") else r.rigid_body
            named = f" {r.rigid_body_name!r}" if r.rigid_body_name else ""
            if rb_id is None:
                where = f"no rigid body named {r.rigid_body_name!r} in the server's model definitions"
            ok &= _line(seen, f"mocap sees robot {n} (rigid body {rb_id}{named}): {where}")
    return 0 if ok else 1


def run_main(args: argparse.Namespace) -> int:
    """``hiercon lab run FILE``: the experiment on the lab driver; 0 when the spec was satisfied, else 3."""
    from hiercon_mj.commands.exitcodes import ExitCode
    from hiercon_mj.commands.run import build_or_no_plan
    from hiercon_mj.drivers.lab import make_lab_driver
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.runtime.log import default_run_dir
    from hiercon_mj.runtime.rundir import check_out
    from hiercon_mj.runtime.runner import run_experiment, with_run_options
    from hiercon_mj.viz.figures import write_figures

    path = Path(args.file)
    exp = with_run_options(load_experiment(path), driver="lab", seed=args.seed)
    if args.out:
        check_out(args.out, overwrite=args.force)  # before the robots are contacted
    if args.lab:
        lab_cfg, _ = load_lab_config(args.lab)
    elif getattr(exp, "lab", None) is not None:
        lab_cfg = exp.lab
    else:
        lab_cfg, _ = load_lab_config(None)
    out = Path(args.out) if args.out else default_run_dir("runs", exp.name, seed=exp.run.seed)
    comps = build_or_no_plan(exp, base_dir=path.parent, command="hiercon lab run", out=out)
    if comps is None:  # before the robots are contacted
        return ExitCode.STOPPED
    driver = make_lab_driver(exp, comps.workspace, lab=lab_cfg, emulate=args.emulate, lockstep=not args.realtime)
    if lab_cfg.compensation or lab_cfg.wheel_loop != "off":  # [lab] compensation presets (issue 19)
        from hiercon_mj.drivers.compensation import wrap_with_compensation

        try:
            driver = wrap_with_compensation(
                driver, lab_cfg.compensation, wheel_loop=lab_cfg.wheel_loop, speed_max=exp.tracking.wheel_speed_max,
                wheel_base=exp.tracking.wheel_base, addresses={r.name: r.address for r in lab_cfg.robots},
                base_dir=path.parent, predict=lab_cfg.compensation_predict)
        except Exception:
            driver.close()
            raise
    print(f"hiercon lab run: {exp.name} on the lab driver{' (emulated)' if args.emulate else ''} -> {out}",
          file=sys.stderr)
    try:
        res = run_experiment(
            exp, out_dir=out, components=comps, driver=driver, figures=None if args.no_figures else write_figures,
            base_dir=path.parent, overwrite=args.force,
            status=None if args.quiet else (lambda line: print(line, file=sys.stderr, flush=True)),
        )  # fmt: skip
    finally:
        for ev in driver.safety_events:
            print(f"safety: {ev.kind}: {ev.message}")
        for n in driver.possibly_moving():
            print(f"WARNING: robot {n} may still be moving: no acknowledged stop (the firmware keeps its last "
                  "speed when the radio is lost) — catch it or switch it off")
    s = res.summary
    print(f"verdict: {s['verdict']} - {s['message']}")
    from hiercon_mj.runtime.report import spec_status

    print(f"spec satisfied: {spec_status(s)[0]}  laps: {s['laps_completed']}")
    print(f"run directory: {res.run_dir}{res.committed.note(out) if res.committed is not None else ''}")
    from hiercon_mj.commands.exitcodes import for_summary

    return int(for_summary(s))


def soak_main(args: argparse.Namespace) -> int:
    """``hiercon lab soak``: the emulated lab on the wall clock under load; 0 when no watchdog tripped and no
    control deadline was missed, else 1."""
    import json

    from hiercon_mj.drivers.emulators.soak import run_soak

    report = run_soak(
        args.duration, robots=args.robots, hog=args.hog, hog_nice=args.hog_nice, seed=args.seed, loss_rate=args.loss,
        progress=None if args.json else (lambda line: print(line, file=sys.stderr, flush=True)),
    )  # fmt: skip
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        print("\n".join(report.lines()))
    return 0 if not report.watchdog_trips and report.deadline_misses == 0 else 1
