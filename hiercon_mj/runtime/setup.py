"""Building the layers of one experiment: workspace, sets, planner, MPC, trackers, estimator, driver.

Everything here is construction (done once, before the loop); nothing runs the hierarchy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hiercon_mj.drivers.base import Driver, check_rates
from hiercon_mj.experiment import Experiment
from hiercon_mj.planning.workspace import Workspace, workspace_from_config
from hiercon_mj.runtime.cells import project_into  # noqa: F401 - re-exported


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

    :meth:`make_mpc` gives every MPC it builds one shared cache of the constraint rows per (transition,
    window) (pure data of ``workspace``, ``sets`` and ``experiment.mpc``): a run, a sweep or a benchmark
    that reuses these components builds each row block once, not once per robot and run.
    """

    experiment: Experiment
    workspace: Workspace
    sets: Any
    transition_filter: Any
    planner: Any
    plan: Any
    start_cells: tuple[str, ...]
    build_time_s: Mapping[str, float]
    _mpc_rows: dict[Any, Any] = dataclasses.field(default_factory=dict, init=False, repr=False, compare=False)

    def make_mpc(self) -> Any:
        from hiercon_mj.mpc import TransitionMpc

        return TransitionMpc(self.workspace, self.sets, self.experiment.mpc, row_cache=self._mpc_rows)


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


def planner_for(exp: Experiment, *, transition_filter: Any = None, base_dir: str | Path | None = None) -> Any:
    """The :class:`~hiercon_mj.planning.Planner` of an experiment, with the transition filter of the N-step
    reachability check (:func:`hiercon_mj.sets.transition_filter_for` on the experiment's MPC parameters)
    when ``planning.check_transitions`` is on and no ``transition_filter`` is given. The runtime is where
    sets and planning meet: planning takes the allowed transitions as an input. ``base_dir`` resolves a
    relative ``spec.hoa_file``.

    Raises:
        WorkspaceError / SpecError / PlanningError: from the layers, naming what is wrong.
    """
    from hiercon_mj.planning import Planner

    ws = workspace_from_config(exp.workspace)
    if transition_filter is None and exp.planning.check_transitions:
        from hiercon_mj.sets import transition_filter_for

        transition_filter = transition_filter_for(ws, exp.mpc)
    return Planner.from_config(ws, exp.spec, exp.planning, [r.name for r in exp.robots],
                               transition_filter=transition_filter, base_dir=base_dir)


def plan_experiment(exp: Experiment, *, transition_filter: Any = None, base_dir: str | Path | None = None) -> Any:
    """The optimal plan of an experiment from its robots' start positions (:func:`planner_for`)."""
    planner = planner_for(exp, transition_filter=transition_filter, base_dir=base_dir)
    return planner.plan(planner.experiment_start(exp))


def _filter_from_sets(sets: Any) -> Any:
    from hiercon_mj.sets import TransitionFilter

    return TransitionFilter(sets)


def make_driver(exp: Experiment, workspace: Workspace, kind: str | None = None) -> Driver:
    """The driver named ``kind`` (default ``exp.run.driver``) for the experiment's robots, from the driver
    registry (:func:`hiercon_mj.drivers.registry.make_driver`; the built-in kinds are documented there).

    Raises:
        ConfigError: an unknown driver kind (the registered ones are named), or ``lab`` without robots in
            the ``[lab]`` section.
    """
    from hiercon_mj.drivers.registry import make_driver as make_registered

    return make_registered(kind or exp.run.driver, exp, workspace)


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

    physics (``driver.physics_period``, else ``sim.timestep``) | observation (driver) | estimator |
    tracker | MPC period T, and the driver's command period | tracker period.

    Raises:
        RateError: a period that is not a whole multiple of the one below it (both named).
    """
    physics = float(driver.physics_period or exp.sim.timestep)
    obs = float(driver.observation_period)
    est = float(exp.run.estimator_period or obs)
    trk = float(exp.tracking.period)
    T = float(exp.mpc.period)
    ratios = check_rates(physics=physics, observation=obs, estimator=est, tracker=trk, mpc=T)
    check_rates(command=float(driver.command_period), tracker=trk)
    return Rates(physics, obs, est, trk, T, float(driver.command_period), ratios["tracker"],
                 ratios["tracker"] * ratios["mpc"])


def start_condition(exp: Experiment) -> Any:
    """The bottom layer's start assumption ``A1.start`` for this experiment
    (:class:`~hiercon_mj.tracking.start.StartCondition`), or ``None`` in hardware mode (the go-to-point
    controller has its own contract, P1.hw)."""
    if exp.tracking.mode != "thesis":
        return None
    from hiercon_mj.runtime.stack import RobotStack
    from hiercon_mj.tracking.start import StartCondition

    trk = exp.tracking
    return StartCondition.derive(kp=trk.kp, kd=trk.kd, delta=float(exp.mpc.delta), alpha=trk.alpha,
                                 period=float(exp.mpc.period), dv_max=float(exp.mpc.dv_max), v_rest=trk.v_min,
                                 rest_speed_mid=RobotStack.REST_SPEED, slow_speed_mid=RobotStack.SLOW_SPEED,
                                 max_turn=math.radians(exp.run.handover_max_turn_deg))


def finite(x: float) -> float | None:
    """``x`` as a float, or None when not finite (for JSON)."""
    return float(x) if x is not None and math.isfinite(x) else None
