"""Building the layers of one experiment: workspace, sets, planner, MPC, trackers, estimator, driver.

Everything here is construction (done once, before the loop); nothing runs the hierarchy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.drivers.base import Driver, check_rates
from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.config import Experiment
from hiercon_mj.planning.workspace import Workspace, workspace_from_config


@dataclasses.dataclass
class Components:
    """The layers of one experiment, built once (the driver is built separately: :func:`make_driver`).

    Attributes:
        workspace: the cell partition.
        sets: the middle layer's sets (``hiercon_mj.sets.WorkspaceSets``).
        transition_filter: the S3 filter built from ``sets`` (``None`` when ``planning.check_transitions``
            is off).
        planner: ``hiercon_mj.planning.Planner`` (plans and replans).
        plan: the initial plan.
        mpc_factory: ``() -> TransitionMpc`` (one MPC object per robot, so warm starts do not mix).
    """

    experiment: Experiment
    workspace: Workspace
    sets: Any
    transition_filter: Any
    planner: Any
    plan: Any
    start_cells: tuple[str, ...]
    build_time_s: Mapping[str, float]

    def make_mpc(self) -> Any:
        from hiercon_mj.mpc import TransitionMpc

        return TransitionMpc(self.workspace, self.sets, self.experiment.mpc)


def build_components(exp: Experiment, *, cache_dir: str | Path | None = None,
                     base_dir: str | Path | None = None) -> Components:
    """Workspace, sets (cached on disk), transition filter, planner and the initial plan of ``exp``.

    ``base_dir`` resolves a relative ``spec.hoa_file`` (the experiment file's directory).

    Raises:
        WorkspaceError / SpecError / PlanningError: from the layers, naming what is wrong.
    """
    import time

    from hiercon_mj.planning import Planner
    from hiercon_mj.sets import compute_sets

    times: dict[str, float] = {}
    t0 = time.perf_counter()
    ws = workspace_from_config(exp.workspace)
    t1 = time.perf_counter()
    sets = compute_sets(ws, exp.mpc, cache_dir=cache_dir)
    t2 = time.perf_counter()
    tf = _filter_from_sets(sets) if exp.planning.check_transitions else None
    planner = Planner.from_config(ws, exp.spec, exp.planning, [r.name for r in exp.robots],
                                  transition_filter=tf, base_dir=base_dir)
    start = planner.experiment_start(exp)
    t3 = time.perf_counter()
    plan = planner.plan(start)
    t4 = time.perf_counter()
    times.update(workspace=t1 - t0, sets=t2 - t1, planner=t3 - t2, plan=t4 - t3)
    return Components(exp, ws, sets, tf, planner, plan, tuple(start), times)


def _filter_from_sets(sets: Any) -> Any:
    from hiercon_mj.sets import TransitionFilter

    return TransitionFilter(sets)


def make_driver(exp: Experiment, workspace: Workspace, kind: str | None = None) -> Driver:
    """The driver named ``kind`` (default ``exp.run.driver``) for the experiment's robots.

    ``ideal``: exact unicycles with the tracking section's wheel base and wheel limit, the sim section's
    observation/command periods and timestep. ``mujoco``: the MuJoCo Elisa-3s with each robot's preset
    (``robots[].preset``, else ``sim.preset``).

    Raises:
        ConfigError: an unknown driver kind, or ``lab`` without robots in the ``[lab]`` section.
    """
    kind = kind or exp.run.driver
    names = [r.name for r in exp.robots]
    if kind == "ideal":
        from hiercon_mj.drivers.ideal import IdealDriver

        return IdealDriver(
            names,
            wheel_base=exp.tracking.wheel_base,
            wheel_speed_max=exp.tracking.wheel_speed_max,
            observation_period=exp.sim.observation_period,
            command_period=exp.sim.command_period,
            integration_step=exp.sim.timestep,
        )
    if kind == "mujoco":
        from hiercon_mj.drivers.mujoco import MujocoDriver
        from hiercon_mj.sim import resolve_preset

        knobs = {r.name: resolve_preset(r.preset) for r in exp.robots if r.preset is not None}
        return MujocoDriver(workspace, names, sim=exp.sim, knobs=knobs or None)
    if kind == "lab":  # the real robots: needs the [lab] section (`hiercon lab run --emulate` without hardware)
        from hiercon_mj.drivers.lab import make_lab_driver

        return make_lab_driver(exp, workspace)
    raise ConfigError(f"unknown driver {kind!r} (expected 'ideal', 'mujoco' or 'lab')")


def start_poses(exp: Experiment) -> dict[str, tuple[float, float, float]]:
    """robot → (x, y, θ) start pose of the experiment file."""
    return {r.name: (float(r.start[0]), float(r.start[1]), float(r.heading)) for r in exp.robots}


@dataclasses.dataclass(frozen=True)
class Rates:
    """The loop's periods [s] and their ratios (each a whole multiple of the one before)."""

    physics: float
    observation: float
    estimator: float
    tracker: float
    mpc: float
    command: float
    tracker_every: int
    mpc_every: int

    def to_json(self) -> dict[str, float]:
        return {k: v for k, v in dataclasses.asdict(self).items()}


def loop_rates(exp: Experiment, driver: Driver) -> Rates:
    """Check the layers' periods against each other and the driver's (fastest first).

    physics (``sim.timestep``) | observation (driver) | estimator | tracker | MPC period T, and the driver's
    command period | tracker period.

    Raises:
        RateError: a period that is not a whole multiple of the one below it (both named).
    """
    physics = float(getattr(driver, "timestep", None) or getattr(driver, "integration_step", None)
                    or exp.sim.timestep)
    obs = float(driver.observation_period)
    est = float(exp.run.estimator_period or obs)
    trk = float(exp.tracking.period)
    T = float(exp.mpc.period)
    ratios = check_rates(physics=physics, observation=obs, estimator=est, tracker=trk, mpc=T)
    check_rates(command=float(driver.command_period), tracker=trk)
    return Rates(physics, obs, est, trk, T, float(driver.command_period), ratios["tracker"],
                 ratios["tracker"] * ratios["mpc"])


def project_into(xy: np.ndarray, A: np.ndarray, b: np.ndarray, center: np.ndarray) -> np.ndarray:
    """``xy`` if it satisfies ``A x <= b``, else the point nearest to it on the segment to ``center``
    (inside the convex set ``{A x <= b}``, which must contain ``center``): bisection to 1e-9 m."""
    p = np.asarray(xy, dtype=float)
    if np.all(A @ p <= b + 1e-12):
        return p.copy()
    c = np.asarray(center, dtype=float)
    lo, hi = 0.0, 1.0  # fraction of the way from center to p that stays inside
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if np.all(A @ (c + mid * (p - c)) <= b):
            lo = mid
        else:
            hi = mid
        if (hi - lo) * float(np.linalg.norm(p - c)) < 1e-9:
            break
    return c + lo * (p - c)


def finite(x: float) -> float | None:
    """``x`` as a float, or None when not finite (for JSON)."""
    return float(x) if x is not None and math.isfinite(x) else None
