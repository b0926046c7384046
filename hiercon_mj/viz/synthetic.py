"""A small synthetic run directory, written with the runtime's own log writer, for the viewers' tests.

It is *not* a simulation: the robots follow closed-form paths (robot k drives from the centre of cell k
to the centre of its next cell along a straight line at constant speed, then stops), so a test knows
exactly where each robot is at every time. The log has the topics and fields of a real run
(:mod:`hiercon_mj.runtime.log`): ``/run/info``, ``/plan``, ``pose_true``, ``pose_observed``,
``estimate``, ``reference``, ``mpc``.

:class:`RecordingWindow` is a meshcat window that records the commands instead of sending them (scene
code can be tested without a server).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.planning.workspace import Workspace, grid_workspace
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter


def synthetic_path(workspace: Workspace, cells: Sequence[str], t: float, *, duration: float) -> np.ndarray:
    """Pose (x, y, θ) at time ``t`` [s] of a robot driving from ``cells[0]``'s centre to ``cells[1]``'s.

    Constant speed over ``[0, duration]``, heading along the segment, at rest at the ends.
    """
    a, b = workspace.cell(cells[0]).center, workspace.cell(cells[1]).center
    s = min(max(t / duration, 0.0), 1.0)
    p = a + s * (b - a)
    return np.array([p[0], p[1], math.atan2(b[1] - a[1], b[0] - a[0])])


def write_synthetic_run(root: str | Path, *, workspace: Workspace | None = None,
                        robots: Sequence[str] = ("elisa1", "elisa2"), duration: float = 2.0,
                        pose_period: float = 0.01, mpc_period: float = 0.5, horizon: int = 5) -> Path:
    """Write a run directory at ``root`` (see the module docstring); returns its path.

    Robot k (0-based) drives from cell k to cell k + 1 (of ``workspace.names``) in ``duration`` seconds.
    Defaults: a 2 × 3 grid of 0.25 m cells with labels a (c11), b (c23), two robots.
    """
    ws = workspace or grid_workspace(2, 3, labels={"c11": "a", "c23": "b"})
    names = ws.names
    routes = {r: [names[k % len(names)], names[(k + 1) % len(names)]] for k, r in enumerate(robots)}
    run = RunDirectory(Path(root)).create()
    with RunLogWriter(run.log) as log:
        log.write("/run/info", 0.0, {
            "experiment": "synthetic", "robots": list(robots), "driver": "synthetic", "mode": "thesis",
            "seed": 0, "cells": [{"name": c.name, "vertices": c.vertices.tolist(), "label": c.label}
                                 for c in ws.cells],
            "start_poses": {r: synthetic_path(ws, routes[r], 0.0, duration=duration).tolist() for r in robots},
            "formula": "F b", "wheel_base": 0.041, "delta": 0.02, "horizon": horizon, "truth": True,
        })
        log.write("/plan", 0.0, {"event": "initial", "reason": "start", "success": True,
                                 "start_cells": [routes[r][0] for r in robots], "automaton_states": [0],
                                 "robots": {r: {"prefix": routes[r][:1], "suffix": routes[r][1:]} for r in robots},
                                 "team_prefix": [], "team_suffix": [], "cost": 1.0, "error": None})
        n_pose = int(round(duration / pose_period))
        n_mpc = int(round(mpc_period / pose_period))
        for i in range(n_pose + 1):
            t = i * pose_period
            for r in robots:
                x, y, th = synthetic_path(ws, routes[r], t, duration=duration)
                log.write_robot(r, "pose_true", t, {"x": x, "y": y, "theta": th})
                log.write_robot(r, "pose_observed", t, {
                    "valid": True, "x": x, "y": y, "theta": th, "pose_time": t, "odom_x": x, "odom_y": y,
                    "odom_theta": th, "wheel_left": 0.0, "wheel_right": 0.0})
                log.write_robot(r, "estimate", t, {"x": x, "y": y, "theta": th, "v": 0.0, "omega": 0.0})
                ahead = synthetic_path(ws, routes[r], t + 0.1, duration=duration)
                log.write_robot(r, "reference", t, {"px": ahead[0], "py": ahead[1], "vx": 0.0, "vy": 0.0,
                                                     "ax": 0.0, "ay": 0.0})
                if i % n_mpc == 0:
                    pts = [synthetic_path(ws, routes[r], t + k * mpc_period, duration=duration)[:2]
                           for k in range(horizon + 1)]
                    states = [[p[0], p[1], 0.0, 0.0] for p in pts]
                    log.write_robot(r, "mpc", t, {
                        "success": True, "solve_time_s": 0.001, "transition": routes[r], "n": horizon,
                        "cost": 0.0, "reason": "", "state": states[0], "states": states,
                        "inputs": [[0.0, 0.0]] * horizon})
    return run.root


class RecordingWindow:
    """A stand-in for a meshcat window (``meshcat.Visualizer(window=RecordingWindow())``): keeps the
    lowered commands in :attr:`commands` instead of sending them."""

    def __init__(self) -> None:
        self.commands: list[dict[str, Any]] = []

    def send(self, command: Any) -> None:
        self.commands.append(command.lower())
