r"""The calibration manoeuvre: drive a documented excitation sequence on a robot, log it, fit, write presets.

``hiercon calibrate --manoeuvre FILE`` runs it on the experiment's driver (MuJoCo here, the lab there),
with compensation off. The sequence (:func:`manoeuvre_commands`, wheel rim speeds at 20 Hz; every pair
of legs retraces itself, so the robot ends near its start and stays within ≈ 0.2 m of it, mostly ahead):

====  =====================================================  =====================================
 leg  what                                                    excites
====  =====================================================  =====================================
 1    straight 0.10 m/s for 1.5 s, then −0.10 m/s for 1.5 s    both gains (sum), latency
 2    speed steps 0.05 → 0.15 m/s (1 s each), then back        gains at two speeds, latency (steps)
 3    spin in place ±3 rad/s, 1 s each way                     gain difference, wheel base
 4    arcs (0.08 m/s, ±2 rad/s) 1.5 s, each retraced           both wheels at unequal speeds
 5    deadband probe: both wheels ±5·k mm/s, k = 1..6, 0.5 s   the deadband (every radio level ≤ 30 mm/s)
====  =====================================================  =====================================

About 23 s, 20 s of it commanded motion. The log is a run directory in the format of
:mod:`hiercon_mj.runtime.log` (what :func:`hiercon_mj.experiments.calibrate.calibrate` reads). The fit
gives a robot preset (sim knobs, ``preset.toml``) and a compensation preset
(:mod:`hiercon_mj.drivers.compensation`, ``compensation.toml``), which the calibration's own refusals
and the preset's (gains outside 0.5–1.5, too little excitation, another robot / address) guard.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.config import to_mapping, toml_dumps
from hiercon_mj.drivers.base import Driver
from hiercon_mj.drivers.compensation import WheelMap, save_wheel_map
from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.synthetic import log_open_loop
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter

__all__ = ["calibrate_by_manoeuvre", "drive_and_log", "manoeuvre_commands", "moving_seconds",
           "resolve_manoeuvre_compensation", "wheel_map_from_calibration"]

#: The manoeuvre's drive as a share of :func:`calibrate_by_manoeuvre`'s work, for its progress (MuJoCo:
#: the drive takes a few per cent of the fit's time; in the lab it runs in real time, longer).
DRIVE_SHARE = 0.1

MANOEUVRE = "manoeuvre"  # the `compensation` value that asks a sweep point to calibrate first


def manoeuvre_commands(*, period: float = 0.05, wheel_base: float = 0.041) -> tuple[np.ndarray, np.ndarray]:
    """The excitation sequence of the module docstring: ``(t (K,) [s], wheels (K, 2) [m/s])``."""
    legs: list[tuple[float, float, float]] = []  # (v [m/s], ω [rad/s], duration [s])
    legs += [(0.10, 0.0, 1.5), (-0.10, 0.0, 1.5), (0.0, 0.0, 0.5)]
    legs += [(0.05, 0.0, 1.0), (0.15, 0.0, 1.0), (-0.15, 0.0, 1.0), (-0.05, 0.0, 1.0), (0.0, 0.0, 0.5)]
    legs += [(0.0, 3.0, 1.0), (0.0, -3.0, 1.0), (0.0, 0.0, 0.5)]
    for w in (2.0, -2.0):
        legs += [(0.08, w, 1.5), (-0.08, -w, 1.5)]
    legs += [(0.0, 0.0, 0.5)]
    rows: list[tuple[float, float]] = []
    for v, om, dur in legs:
        n = int(round(dur / period))
        rows += [(v - 0.5 * om * wheel_base, v + 0.5 * om * wheel_base)] * n
    for k in range(1, 7):
        level = 0.005 * k
        n = int(round(0.5 / period))
        rows += [(level, level)] * n + [(-level, -level)] * n
    rows += [(0.0, 0.0)] * int(round(0.5 / period))
    wheels = np.array(rows, float)
    return np.arange(len(wheels)) * period, wheels


def moving_seconds(t_cmd: np.ndarray, wheels: np.ndarray, duration: float) -> float:
    """Seconds of commanded motion (either wheel at >= 10 mm/s), the calibration's own measure."""
    dt = np.diff(np.append(t_cmd, duration))
    return float(np.sum(dt[np.any(np.abs(wheels) >= 0.01, axis=1)]))


def drive_and_log(driver: Driver, robot: str, workspace: Any, start: tuple[float, float, float],
                  commands: tuple[np.ndarray, np.ndarray], out_dir: str | Path, *, seed: int = 0,
                  config: dict[str, Any] | None = None) -> Path:
    """Drive ``robot`` with ``commands`` = (t, wheels) on ``driver`` and log it as a run directory.

    The other robots of the driver are held at zero. Returns the run directory.
    """
    t_cmd, wheels = commands
    rd = RunDirectory(Path(out_dir)).create()
    rd.config.write_text(toml_dumps(config or {"name": "manoeuvre"}), encoding="utf-8")
    obs_dt = float(driver.observation_period)
    duration = float(t_cmd[-1]) + 0.5
    ob = driver.reset(poses={robot: start}, seed=seed)
    with RunLogWriter(rd.log) as log:
        log.write("/run/info", 0.0, {
            "experiment": "manoeuvre", "robots": [robot], "driver": type(driver).__name__, "seed": seed,
            "cells": [{"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in workspace.cells],
            "start_poses": {robot: list(start)}, "truth": driver.true_pose(robot) is not None,
        })
        log_open_loop(driver, robot, log, ob, n_obs=int(round(duration / obs_dt)), obs_dt=obs_dt, t_cmd=t_cmd,
                      wheels=wheels)
        driver.stop()
    return rd.root


def wheel_map_from_calibration(res: Any, *, excitation_s: float, address: int | None = None,
                               source: str = "") -> WheelMap:
    """The compensation preset of a :class:`~hiercon_mj.experiments.calibrate.CalibrationResult`
    (refused by :class:`WheelMap` when its gains are implausible or the excitation too short)."""
    g = res.wheel_gain
    db = res.deadband if isinstance(res.deadband, tuple | list) else (res.deadband, res.deadband)
    return WheelMap(robot=res.robot, wheel_gain=(float(g[0]), float(g[1])), deadband=(float(db[0]), float(db[1])),
                    command_latency=float(res.command_latency), pose_latency=float(res.pose_latency),
                    excitation_s=float(excitation_s), address=address,
                    wheel_gain_ci95=tuple(tuple(float(v) for v in p) for p in res.wheel_gain_ci95),  # type: ignore[arg-type]
                    source=source)


def calibrate_by_manoeuvre(driver: Driver, robot: str, workspace: Any, start: tuple[float, float, float],
                           out_dir: str | Path, *, seed: int = 0, base: Any = None, address: int | None = None,
                           noise: bool = False, bootstrap: int = 200, base_name: str = "nominal",
                           latency_max: float = 0.06,
                           progress: Callable[[float, str], None] | None = None,
                           ) -> tuple[WheelMap, Any, dict[str, Path]]:
    """Manoeuvre, fit, write: ``out_dir/log`` (the run), ``out_dir/preset.toml`` + report
    (:func:`~hiercon_mj.experiments.calibrate.write_calibration`) and ``out_dir/compensation.toml``.

    ``noise=False`` skips the wheel-speed and odometry noise levels (the compensation does not use them;
    the preset takes them from the base preset ``base_name`` and the report says so); the pose noise and
    the dropout fraction are fitted either way. ``progress(fraction, stage)`` as in
    :func:`~hiercon_mj.experiments.calibrate.calibrate`, the drive counted as the first :data:`DRIVE_SHARE`
    of the work. Returns (wheel map, calibration result, paths).

    Raises:
        ConfigError: the calibration's refusals, or the wheel map's (implausible gains, excitation).
    """
    from hiercon_mj.experiments.calibrate import calibrate, write_calibration
    from hiercon_mj.experiments.replay import load_replay_data

    out = Path(out_dir)
    t_cmd, wheels = manoeuvre_commands()
    if progress is not None:
        progress(0.0, "driving the manoeuvre")
    run = drive_and_log(driver, robot, workspace, start, (t_cmd, wheels), out / "log", seed=seed)
    data = load_replay_data(run, robot)
    fit_progress = (None if progress is None else
                    lambda f, text: progress(DRIVE_SHARE + (1.0 - DRIVE_SHARE) * f, text))
    res = calibrate(data, base=base, base_name=base_name, noise=noise, bootstrap=bootstrap, seed=seed,
                    progress=fit_progress, latency_max=latency_max)
    # the wheel map's refusals (implausible gains, excitation, deadband) come before anything is written: a
    # refused fit leaves no preset.toml, report.md, calibration.json or compensation.toml behind
    m = wheel_map_from_calibration(res, excitation_s=moving_seconds(data.t_cmd, data.cmd, data.duration),
                                   address=address, source=f"manoeuvre {run}")
    paths = write_calibration(res, out, source=str(run))
    paths["compensation"] = save_wheel_map(m, out / "compensation.toml")
    return m, res, paths


def resolve_manoeuvre_compensation(exp: Any, run_dir: Path, *, seed_offset: int = 1000) -> Any:
    """``exp`` with ``sim.compensation = ["manoeuvre"]`` replaced by presets fitted on a manoeuvre run of each
    robot's own (hidden) knobs with seed ``exp.run.seed + seed_offset`` (fitted on one run, evaluated on
    another); other experiments unchanged.

    Fits are cached next to ``run_dir`` (``../_calibrations/<hash of knobs, seed>``), so the sweep
    points of one robot share one fit (one writer at a time: two sweep workers that need the same fit
    at once collide, and the later point fails as an error row that a resumed sweep retries).
    """
    if tuple(exp.sim.compensation) != (MANOEUVRE,):
        if MANOEUVRE in exp.sim.compensation:
            raise ConfigError(f"`sim.compensation` = {MANOEUVRE!r} must be its only entry")
        return exp
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.planning.workspace import workspace_from_config
    from hiercon_mj.sim import resolve_preset

    if exp.run.driver != "mujoco":
        raise ConfigError(f"`sim.compensation` = {MANOEUVRE!r} calibrates a MuJoCo robot; driver is "
                          f"{exp.run.driver!r} (run `hiercon calibrate --manoeuvre` on the lab robots)")
    ws = workspace_from_config(exp.workspace)
    seed = int(exp.run.seed or 0) + seed_offset
    paths = []
    for r in exp.robots:
        knobs = resolve_preset(r.preset or exp.sim.preset)
        key = hashlib.sha256(json.dumps({"knobs": to_mapping(knobs), "seed": seed, "robot": r.name,
                                         "v": 1}, sort_keys=True, default=str).encode()).hexdigest()[:16]
        cache = run_dir.parent / "_calibrations" / key
        comp = cache / "compensation.toml"
        if not comp.exists():
            shutil.rmtree(cache / "tmp", ignore_errors=True)  # a fit interrupted before it wrote its preset
            sim = dataclasses.replace(exp.sim, compensation=(), wheel_loop="off")
            drv = MujocoDriver(ws, [r.name], sim=sim, knobs={r.name: knobs})
            try:
                start = (float(r.start[0]), float(r.start[1]), float(r.heading))
                calibrate_by_manoeuvre(drv, r.name, ws, _central(ws, start), cache / "tmp", seed=seed)
            finally:
                drv.close()
            (cache / "tmp" / "compensation.toml").replace(comp)
        paths.append(str(comp.resolve()))
    return exp.replace(sim=dataclasses.replace(exp.sim, compensation=tuple(paths)))


def _central(ws: Any, start: tuple[float, float, float]) -> tuple[float, float, float]:
    """A start pose for the manoeuvre: the workspace's centre (room for ≈ 0.15 m each way), heading kept."""
    x0, y0, x1, y1 = ws.bounds
    return (0.5 * (x0 + x1), 0.5 * (y0 + y1), start[2])
