"""Synthetic recorded runs: a MuJoCo robot with known (hidden) knobs driven by an excitation sequence.

The log is written in the run-directory format of :mod:`hiercon_mj.runtime.log` (``config.toml``,
``log.mcap`` with ``/run/info``, ``/robot/{r}/wheels``, ``/robot/{r}/pose_observed``,
``/robot/{r}/pose_true``), exactly as a run of the hierarchy would write those topics, so calibration
and comparison can be validated against known answers.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.config import toml_dumps
from hiercon_mj.drivers.base import WheelSpeeds
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter


def excitation(duration: float, *, period: float = 0.05, hold: float = 0.5, rng: np.random.Generator,
               wheel_base: float = 0.041) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-constant wheel commands that excite gains, latency and deadband.

    Holds of ``hold`` seconds alternate between a random (v, ω) — forward speed in [0.03, 0.15] m/s,
    turn rate in [-3, 3] rad/s — and a slow probe of the deadband: both wheels at ±0.005·k m/s, k = 1..6
    in turn (one radio step more each time, so every level up to 30 mm/s is present after 12 holds).
    Returns ``(t (K,), wheels (K, 2))`` at the command ``period`` [s].

    Raises:
        ValueError: non-positive ``duration``, ``period`` or ``hold``.
    """
    for name, v in (("duration", duration), ("period", period), ("hold", hold)):
        if not v > 0:
            raise ValueError(f"`{name}` must be positive [s], got {v!r}")
    t = np.arange(0.0, duration - 1e-9, period)
    n_hold = max(1, int(round(hold / period)))
    out = np.zeros((len(t), 2))
    for i, k0 in enumerate(range(0, len(t), n_hold)):
        if i % 2:
            level = 0.005 * (1 + (i // 2) % 6)
            wl = wr = level if (i // 2) % 2 == 0 else -level
        else:
            v = rng.uniform(0.03, 0.15)
            w = rng.uniform(-3.0, 3.0)
            wl, wr = v - w * wheel_base / 2, v + w * wheel_base / 2
        out[k0: k0 + n_hold] = (wl, wr)
    return t, out


def synthetic_run(out_dir: str | Path, knobs: Any, *, duration: float = 10.0, seed: int = 0,
                  robot: str = "elisa1", start: tuple[float, float, float] = (0.375, 0.375, 0.0),
                  rows: int = 3, cols: int = 3, command_period: float = 0.05,
                  commands: tuple[np.ndarray, np.ndarray] | None = None) -> Path:
    """Drive a MuJoCo Elisa-3 with ``knobs`` (a :class:`~hiercon_mj.sim.RobotKnobs`) and log it.

    ``commands`` = (t, wheels) overrides the :func:`excitation` drawn from ``seed``. The driver's noise
    uses ``seed`` as well. Returns the run directory.
    """
    from hiercon_mj.drivers.mujoco import MujocoDriver
    from hiercon_mj.planning.workspace import grid_workspace
    from hiercon_mj.sim import SimConfig

    rng = np.random.default_rng(seed)
    t_cmd, wheels = commands if commands is not None else excitation(duration, period=command_period, rng=rng)
    rd = RunDirectory(Path(out_dir)).create()
    ws = grid_workspace(rows, cols, cell_size=0.25)
    sim = SimConfig()
    config = {
        "name": "synthetic",
        "description": "synthetic log for calibration (hidden knobs)",
        "workspace": {"type": "grid", "rows": rows, "cols": cols, "cell_size": 0.25},
        "robots": [{"name": robot, "start": [start[0], start[1]], "heading": start[2]}],
        "sim": {"timestep": sim.timestep, "observation_period": sim.observation_period,
                "command_period": sim.command_period, "preset": "nominal"},
    }
    rd.config.write_text(toml_dumps(config), encoding="utf-8")
    drv = MujocoDriver(ws, [robot], sim=sim, knobs={robot: knobs})
    obs_dt = sim.observation_period
    with RunLogWriter(rd.log) as log:
        log.write("/run/info", 0.0, {
            "experiment": "synthetic", "robots": [robot], "driver": "MujocoDriver", "seed": seed,
            "cells": [{"name": c.name, "vertices": c.vertices.tolist(), "label": c.label} for c in ws.cells],
            "start_poses": {robot: list(start)}, "truth": True,
        })
        ob = drv.reset(poses={robot: start}, seed=seed)
        log_open_loop(drv, robot, log, ob, n_obs=int(round(duration / obs_dt)), obs_dt=obs_dt, t_cmd=t_cmd,
                      wheels=wheels)
    drv.close()
    return rd.root


def log_open_loop(driver: Any, robot: str, log: Any, first: Any, *, n_obs: int, obs_dt: float, t_cmd: np.ndarray,
                  wheels: np.ndarray) -> None:
    """Drive ``robot`` open loop through the wheel schedule ``(t_cmd (K,), wheels (K, 2))`` [s, m/s] and log
    it as a run log does: ``pose_true`` (when the driver has truth), ``pose_observed`` at every observation
    ``k * obs_dt`` for ``k = 0 .. n_obs`` (``first``: the observation at t = 0), and each command on
    ``wheels`` at its own time."""
    ob = first
    k = 0
    for i in range(n_obs + 1):
        t = i * obs_dt
        if i:
            driver.wait_until(t)
            ob = driver.observe()
        ro = ob.robots[robot]
        p = ro.pose
        truth = driver.true_pose(robot)
        if truth is not None:
            log.write_robot(robot, "pose_true", t, {"x": truth[0], "y": truth[1], "theta": truth[2]})
        log.write_robot(robot, "pose_observed", t, {
            "valid": p is not None, "x": None if p is None else p[0], "y": None if p is None else p[1],
            "theta": None if p is None else p[2], "pose_time": ro.pose_time,
            "odom_x": ro.odometry[0], "odom_y": ro.odometry[1], "odom_theta": ro.odometry[2],
            "wheel_left": ro.wheel_speeds[0], "wheel_right": ro.wheel_speeds[1]})
        while k < len(t_cmd) and t_cmd[k] <= t + 1e-9:
            driver.command({robot: WheelSpeeds(float(wheels[k, 0]), float(wheels[k, 1]))})
            log.write_robot(robot, "wheels", float(t_cmd[k]), {"left": wheels[k, 0], "right": wheels[k, 1]})
            k += 1
