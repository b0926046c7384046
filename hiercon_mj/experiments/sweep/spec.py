"""Sweep files: the schema (:class:`Parameter`, :class:`SweepDefinition`) and the strict loader.

Sweep file (TOML)::

    name = "sweep_goto_gains"
    base = "lab_case1.toml"             # experiment file, relative to this file
    mode = "grid"                       # "grid" (Cartesian product) or "random"
    samples = 20                        # random mode: number of parameter points
    random_seed = 0                     # random mode: seed of the sampler
    seeds = [0, 1]                      # run seeds per point (or seeds = 3 → 0, 1, 2)
    driver = "mujoco"                   # optional: overrides the base's run.driver
    objective = "metrics.tracking_rms_m"   # table column that ranks the configurations
    maximize = false
    figures = false                     # per-run figures (the sweep's own figures are always drawn)
    table = "parquet"                   # results.parquet (units in its metadata), "csv", or "both"

    [fixed]                             # overrides applied to every point
    "run.duration" = 20.0

    [[parameters]]
    key = "tracking.goto_k_v"           # any dotted key of the experiment, or knobs.* (hiercon_mj.experiments.points)
    values = [1.0, 2.0, 4.0]            # explicit values (grid: all of them; random: uniform choice)

    [[parameters]]
    key = "knobs.asymmetry"
    low = 0.0                           # a range: grid → `num` points (linear or log scale);
    high = 0.2                          #          random → uniform (or log-uniform) draws
    num = 5
    scale = "linear"
    integer = false
    unit = "-"                          # optional: axis/table unit (default: the experiment field's doc)

    [tune]                              # optional: read only by `hiercon tune` (hiercon_mj.experiments.tune)

Wheel-level tuning: ``kind = "wheel_step"`` (no ``base``) sweeps wheel knobs (``knobs.asymmetry``,
``knobs.wheel_gain_left``/``_right``, ``knobs.deadband``, ``knobs.command_latency``) and the speed servo
gain ``servo.kv``; every point is a speed-step response and all of them roll out in ONE
``mujoco.rollout`` call (:mod:`hiercon_mj.experiments.wheels`); ``step = {left, right, duration,
threads}`` sets the step. Columns ``step.<wheel>_ratio``, ``step.<wheel>_onset_s``,
``step.<wheel>_rise_s``, ``step.heading_rate``.

The output directory and resuming are described in :mod:`hiercon_mj.experiments.sweep`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hiercon_mj.config import field, read_toml
from hiercon_mj.drivers.registry import driver_names
from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.points import canonical

#: Table formats ``results.parquet`` / ``results.csv`` (``table = "parquet" | "csv" | "both"``).
TABLE_FORMATS: tuple[str, ...] = ("parquet", "csv", "both")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One swept parameter: explicit ``values``, or a range ``low``..``high``."""

    key: str = field(doc="dotted experiment key (`tracking.kp`) or knob key (`knobs.asymmetry`)")
    values: tuple[Any, ...] | None = field(None, doc="explicit values")
    low: float | None = field(None, unit="key's unit", doc="range start")
    high: float | None = field(None, unit="key's unit", doc="range end (inclusive in grids)")
    num: int = field(3, unit="count", doc="grid mode: number of points in the range")
    scale: Literal["linear", "log"] = field("linear", doc="grid spacing / random distribution")
    integer: bool = field(False, doc="round range values to integers")
    unit: str | None = field(None, doc="unit shown on axes and tables (default: from the experiment schema's "
                             "field doc, e.g. `tracking.kp` → 1/s^2)")

    def __post_init__(self) -> None:
        if self.unit is not None and not isinstance(self.unit, str):
            raise ConfigError(f"sweep parameter {self.key!r}: `unit` must be a string, got {self.unit!r}")
        if not isinstance(self.key, str) or not self.key or self.key.startswith(".") or self.key.endswith("."):
            raise ConfigError(f"sweep parameter `key` must be a dotted key, got {self.key!r}")
        has_values = self.values is not None
        has_range = self.low is not None or self.high is not None
        if has_values == has_range:
            raise ConfigError(f"sweep parameter {self.key!r}: give either `values` or `low` and `high`")
        if has_values and not self.values:
            raise ConfigError(f"sweep parameter {self.key!r}: `values` is empty")
        if has_range:
            if self.low is None or self.high is None:
                raise ConfigError(f"sweep parameter {self.key!r}: a range needs both `low` and `high`")
            if not (math.isfinite(self.low) and math.isfinite(self.high) and self.low <= self.high):
                raise ConfigError(f"sweep parameter {self.key!r}: need finite low <= high, got "
                                  f"low={self.low!r}, high={self.high!r}")
            if self.scale not in ("linear", "log"):
                raise ConfigError(f"sweep parameter {self.key!r}: `scale` must be 'linear' or 'log', "
                                  f"got {self.scale!r}")
            if self.scale == "log" and self.low <= 0:
                raise ConfigError(f"sweep parameter {self.key!r}: a log range needs low > 0, got {self.low!r}")
            if not (isinstance(self.num, int) and self.num >= 1):
                raise ConfigError(f"sweep parameter {self.key!r}: `num` must be an integer >= 1, got {self.num!r}")

    def grid(self) -> list[Any]:
        """The grid values (explicit values, or ``num`` points from low to high)."""
        if self.values is not None:
            return [canonical(v) for v in self.values]
        assert self.low is not None and self.high is not None
        if self.num == 1:
            xs = np.array([self.low])
        elif self.scale == "log":
            xs = np.geomspace(self.low, self.high, self.num)
        else:
            xs = np.linspace(self.low, self.high, self.num)
        return self._finish(xs)

    def sample(self, rng: np.random.Generator, n: int) -> list[Any]:
        """``n`` random values: uniform choice among ``values``, or (log-)uniform in the range."""
        if self.values is not None:
            idx = rng.integers(0, len(self.values), size=n)
            return [canonical(self.values[i]) for i in idx]
        assert self.low is not None and self.high is not None
        if self.scale == "log":
            xs = np.exp(rng.uniform(math.log(self.low), math.log(self.high), size=n))
        else:
            xs = rng.uniform(self.low, self.high, size=n)
        return self._finish(xs)

    def _finish(self, xs: np.ndarray) -> list[Any]:
        if self.integer:
            return [int(round(float(x))) for x in xs]
        # 12 significant digits: 0.075, not 0.07500000000000001 (in tables, hashes and preset files)
        return [float(f"{float(x):.12g}") for x in xs]


@dataclasses.dataclass(frozen=True)
class SweepDefinition:
    """A parsed sweep file (see the module docstring)."""

    name: str = field(doc="sweep name")
    base: Path | None = field(doc="base experiment file (kind 'run'; unused by 'wheel_step')")
    parameters: tuple[Parameter, ...] = field(doc="swept parameters")
    kind: Literal["run", "wheel_step"] = field(
        "run", doc="'run': each point runs the hierarchy headless; 'wheel_step': each point is a wheel "
        "speed-step response, all points in one mujoco.rollout call (hiercon_mj.experiments.wheels)")
    step: Mapping[str, Any] = field(
        default_factory=dict, doc="wheel_step: {left = m/s, right = m/s, duration = s, threads = n}")
    mode: Literal["grid", "random"] = field("grid", doc="grid (Cartesian product) or random search")
    samples: int = field(10, unit="count", doc="random mode: number of points")
    random_seed: int = field(0, unit="-", doc="random mode: seed of the sampler")
    seeds: tuple[int, ...] = field((0,), unit="-", doc="run seeds of every point")
    driver: str | None = field(None, doc="driver override ('ideal' | 'mujoco')")
    fixed: Mapping[str, Any] = field(default_factory=dict, doc="overrides of every point")
    objective: str = field("metrics.tracking_rms_m", doc="table column that ranks configurations")
    maximize: bool = field(False, doc="rank by the largest objective")
    figures: bool = field(False, doc="draw each run's own figures")
    table: Literal["parquet", "csv", "both"] = field(
        "parquet", doc="results table format: results.parquet (units in its metadata), results.csv, or both")
    tune: Mapping[str, Any] = field(
        default_factory=dict, doc="the [tune] section read by `hiercon tune` (hiercon_mj.experiments.tune); "
        "ignored by `hiercon sweep`")
    plot: Mapping[str, Any] = field(
        default_factory=dict,
        doc="optional line plot: {x = swept key, group = swept key or absent, y = [table columns]}; one panel "
        "per y column, mean over seeds with ±1 std bars, one line per group value (figures/lines.png)",
    )

    def __post_init__(self) -> None:
        if self.kind not in ("run", "wheel_step"):
            raise ConfigError(f"sweep `kind` must be 'run' or 'wheel_step', got {self.kind!r}")
        if self.kind == "run" and self.base is None:
            raise ConfigError("a sweep of kind 'run' needs `base` (the experiment file)")
        if self.kind == "wheel_step":
            from hiercon_mj.experiments.wheels import STEP_KEYS

            keys = {p.key for p in self.parameters} | set(self.fixed)
            bad = sorted(keys - set(STEP_KEYS))
            if bad:
                raise ConfigError(f"wheel_step sweep key {bad[0]!r} is not a wheel knob; keys: {', '.join(STEP_KEYS)}")
            unknown = sorted(set(self.step) - {"left", "right", "duration", "threads"})
            if unknown:
                raise ConfigError(f"sweep `step` has unknown key {unknown[0]!r} "
                                  "(known: left, right, duration, threads)")
        if self.table not in TABLE_FORMATS:
            raise ConfigError(f"sweep `table` must be one of {', '.join(TABLE_FORMATS)}, got {self.table!r}")
        if not isinstance(self.tune, Mapping):
            raise ConfigError(f"sweep `tune` must be a table ([tune]), got {self.tune!r}")
        if self.mode not in ("grid", "random"):
            raise ConfigError(f"sweep `mode` must be 'grid' or 'random', got {self.mode!r}")
        if not self.parameters:
            raise ConfigError("a sweep needs at least one [[parameters]] table")
        keys = [p.key for p in self.parameters]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise ConfigError(f"sweep parameter {dup[0]!r} appears twice")
        clash = sorted(set(keys) & set(self.fixed))
        if clash:
            raise ConfigError(f"sweep key {clash[0]!r} is both swept and fixed")
        if not self.seeds or not all(isinstance(s, int) and not isinstance(s, bool) for s in self.seeds):
            raise ConfigError(f"sweep `seeds` must be a non-empty list of integers, got {self.seeds!r}")
        if self.mode == "random" and not (isinstance(self.samples, int) and self.samples >= 1):
            raise ConfigError(f"sweep `samples` must be an integer >= 1, got {self.samples!r}")
        if self.driver is not None and self.driver not in driver_names(simulated=True):
            known = list(driver_names(simulated=True))
            raise ConfigError(f"sweep `driver` must be one of {known}, got {self.driver!r}")
        if self.plot:
            bad = sorted(set(self.plot) - {"x", "group", "y"})
            if bad:
                raise ConfigError(f"sweep `plot` has unknown key {bad[0]!r} (known: x, group, y)")
            if self.plot.get("x") not in keys:
                raise ConfigError(f"sweep `plot.x` must be a swept key ({', '.join(keys)}), got {self.plot.get('x')!r}")
            g = self.plot.get("group")
            if g is not None and (g not in keys or g == self.plot["x"]):
                raise ConfigError(f"sweep `plot.group` must be another swept key, got {g!r}")
            y = self.plot.get("y")
            if not (isinstance(y, list | tuple) and y and all(isinstance(c, str) for c in y)):
                raise ConfigError(f"sweep `plot.y` must be a non-empty list of table columns, got {y!r}")

    @property
    def keys(self) -> list[str]:
        """The swept dotted keys, in file order."""
        return [p.key for p in self.parameters]

    def parameter(self, key: str) -> Parameter:
        """The swept parameter named ``key``.

        Raises:
            KeyError: ``key`` is not swept.
        """
        for p in self.parameters:
            if p.key == key:
                return p
        raise KeyError(f"{key!r} is not a swept key of sweep {self.name!r} (swept: {', '.join(self.keys)})")

    def parameter_points(self) -> list[dict[str, Any]]:
        """The parameter combinations (without seeds), in a fixed order."""
        if self.mode == "grid":
            grids = [p.grid() for p in self.parameters]
            return [dict(zip(self.keys, combo, strict=True)) for combo in itertools.product(*grids)]
        rng = np.random.default_rng(self.random_seed)
        cols = [p.sample(rng, self.samples) for p in self.parameters]
        return [dict(zip(self.keys, combo, strict=True)) for combo in zip(*cols, strict=True)]


def sweep_from_mapping(data: Mapping[str, Any], *, base_dir: Path | None = None,
                       source: str = "sweep") -> SweepDefinition:
    """Build a :class:`SweepDefinition` from a parsed TOML document (``base`` relative to ``base_dir``).

    Raises:
        ConfigError: unknown keys, missing keys, bad values (named with ``source``).
    """
    data = dict(data)
    if "parameters" not in data and ({"robots", "workspace", "spec"} & set(data)):
        raise ConfigError(f"{source}: this is an experiment file, not a sweep file (a sweep file has `base` "
                          "naming an experiment and [[parameters]] tables; run experiments with `hiercon run`)")
    known = {f.name for f in dataclasses.fields(SweepDefinition)}
    unknown = sorted(set(data) - known)
    if unknown:
        raise ConfigError(f"{source}: unknown key {unknown[0]!r}; known: {', '.join(sorted(known))}")
    for req in ("name", "parameters"):
        if req not in data:
            raise ConfigError(f"{source}: missing key {req!r}")
    params = []
    pknown = {f.name for f in dataclasses.fields(Parameter)}
    raw_params = data.pop("parameters")
    if not isinstance(raw_params, list):
        raise ConfigError(f"{source}: `parameters` must be an array of tables ([[parameters]])")
    for i, p in enumerate(raw_params):
        if not isinstance(p, Mapping):
            raise ConfigError(f"{source}: parameters[{i}] must be a table")
        bad = sorted(set(p) - pknown)
        if bad:
            raise ConfigError(f"{source}: parameters[{i}]: unknown key {bad[0]!r}; known: {', '.join(sorted(pknown))}")
        if "key" not in p:
            raise ConfigError(f"{source}: parameters[{i}] needs a `key`")
        p = dict(p)
        if "values" in p:
            if not isinstance(p["values"], list):
                raise ConfigError(f"{source}: parameters[{i}].values must be an array, got {p['values']!r}")
            p["values"] = tuple(p["values"])
        for f in ("low", "high"):
            if f in p and not isinstance(p[f], int | float):
                raise ConfigError(f"{source}: parameters[{i}].{f} must be a number, got {p[f]!r}")
            if f in p:
                p[f] = float(p[f])
        try:
            params.append(Parameter(**p))
        except ConfigError as exc:
            raise ConfigError(f"{source}: {exc}") from exc
    seeds = data.pop("seeds", [0])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        if seeds < 1:
            raise ConfigError(f"{source}: `seeds` as a count must be >= 1, got {seeds!r}")
        seeds = list(range(seeds))
    if not isinstance(seeds, list):
        raise ConfigError(f"{source}: `seeds` must be a count or a list of integers, got {seeds!r}")
    base = Path(data.pop("base")) if "base" in data else None
    if base is not None and not base.is_absolute() and base_dir is not None:
        base = base_dir / base
    fixed = data.pop("fixed", {})
    if not isinstance(fixed, Mapping):
        raise ConfigError(f"{source}: `fixed` must be a table of dotted keys")
    try:
        return SweepDefinition(base=base, parameters=tuple(params), seeds=tuple(seeds), fixed=dict(fixed), **data)
    except (ConfigError, TypeError) as exc:
        raise ConfigError(f"{source}: {exc}") from exc


def load_sweep(path: str | Path) -> SweepDefinition:
    """Read a sweep TOML file (see the module docstring).

    Raises:
        ConfigError: missing file, invalid TOML, or a bad definition (file and key named).
    """
    path = Path(path)
    data = read_toml(path, what="sweep file")
    return sweep_from_mapping(data, base_dir=path.parent, source=str(path))
