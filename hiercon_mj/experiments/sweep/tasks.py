"""Sweep tasks: one (parameter point, seed) with its hash and the plain-data payload of
:func:`hiercon_mj.experiments.points.run_point`, validated before anything runs."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.points import point_key
from hiercon_mj.experiments.sweep.spec import SweepDefinition


@dataclasses.dataclass(frozen=True)
class SweepTask:
    """One (parameter point, seed) to run: its hash ``key`` and the plain-data task for :func:`run_point`."""

    key: str
    params: dict[str, Any]
    seed: int
    payload: dict[str, Any]


class TaskBuilder:
    """Builds the tasks of any parameter point of a sweep (the grid's, or an optimizer's suggestions).

    The base experiment is read once; :meth:`tasks` validates a point by building its experiment
    (without running it or writing files), so a bad key or value fails naming the point. A point's hash
    depends on its parameters, seed, the resolved base experiment, the fixed overrides and the driver —
    not on how the point was chosen, so a sweep and a tuning study over the same file share rows.

    Raises:
        ConfigError: the base experiment cannot be read.
    """

    def __init__(self, defn: SweepDefinition, out_dir: str | Path) -> None:
        self.defn = defn
        self.out = Path(out_dir).resolve()
        if defn.kind == "wheel_step":
            self._context: dict[str, Any] = {"kind": "wheel_step", "step": dict(defn.step),
                                             "fixed": dict(defn.fixed)}
            return
        from hiercon_mj.experiments.config import load_experiment

        assert defn.base is not None
        self._base_exp = load_experiment(defn.base)
        self._base = self._base_exp.to_dict()
        self._base_dir = str(defn.base.parent.resolve())
        self._context = {"base": self._base, "fixed": dict(defn.fixed), "driver": defn.driver}

    @property
    def context(self) -> dict[str, Any]:
        """Everything besides (parameters, seed) that decides a run (hashed into every point key)."""
        return dict(self._context)

    def validate(self, params: Mapping[str, Any]) -> None:
        """Build the point's experiment (or wheel step) without running it.

        Raises:
            ConfigError: an unknown key or a bad value, naming the point.
        """
        defn = self.defn
        overrides = {**defn.fixed, **params}
        try:
            if defn.kind == "wheel_step":
                from hiercon_mj.experiments.wheels import step_point

                step_point(overrides)
                return
            from hiercon_mj.experiments.points import (
                apply_knob_overrides,
                build_point_experiment,
                split_overrides,
            )
            from hiercon_mj.sim import resolve_preset

            exp_o, knob_o = split_overrides(overrides)
            build_point_experiment(self._base, exp_o, seed=defn.seeds[0], run_dir=None, driver=defn.driver)
            for r in self._base_exp.robots if knob_o else ():
                apply_knob_overrides(resolve_preset(r.preset or self._base_exp.sim.preset), knob_o)
        except (ConfigError, ValueError) as exc:
            raise ConfigError(f"sweep point {dict(params)!r}: {exc}") from exc

    def task(self, params: Mapping[str, Any], seed: int) -> SweepTask:
        """The task of one (point, seed) (not validated: call :meth:`validate` once per point)."""
        params = dict(params)
        key = point_key(params, seed, context=self._context)
        if self.defn.kind == "wheel_step":
            return SweepTask(key, params, int(seed), {"key": key, "params": params, "seed": int(seed)})
        payload = {"key": key, "params": params, "fixed": dict(self.defn.fixed), "seed": int(seed),
                   "base": self._base, "run_dir": str(self.out / "runs" / key), "driver": self.defn.driver,
                   "figures": self.defn.figures, "base_dir": self._base_dir}
        return SweepTask(key, params, int(seed), payload)

    def tasks(self, params: Mapping[str, Any], seeds: tuple[int, ...] | None = None) -> list[SweepTask]:
        """The validated tasks of one point, one per seed (default: the sweep's seeds)."""
        self.validate(params)
        return [self.task(params, s) for s in (self.defn.seeds if seeds is None else seeds)]


def plan_tasks(defn: SweepDefinition, out_dir: str | Path) -> list[SweepTask]:
    """Every (point, seed) of ``defn`` with its hash, validated up front (nothing is written).

    Raises:
        ConfigError: the base experiment cannot be read, a point's overrides are invalid, or two points
            are the same.
    """
    builder = TaskBuilder(defn, out_dir)
    tasks = [t for params in defn.parameter_points() for t in builder.tasks(params)]
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ConfigError("the sweep has duplicate points (the same parameter values twice)")
    return tasks
