"""Parameter sweeps: grid or random search over any experiment parameters, resumable, local or on Dask.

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

Wheel-level tuning: ``kind = "wheel_step"`` (no ``base``) sweeps wheel knobs (``knobs.asymmetry``,
``knobs.wheel_gain_left``/``_right``, ``knobs.deadband``, ``knobs.command_latency``) and the speed servo
gain ``servo.kv``; every point is a speed-step response and all of them roll out in ONE
``mujoco.rollout`` call (:mod:`hiercon_mj.experiments.wheels`); ``step = {left, right, duration,
threads}`` sets the step. Columns ``step.<wheel>_ratio``, ``step.<wheel>_onset_s``,
``step.<wheel>_rise_s``, ``step.heading_rate``.

Output directory::

    OUT/
      rows.jsonl      one JSON row per finished point, appended (and fsynced) as each point finishes;
                      the resume store, keyed by the point hash
      results.csv     the table (rewritten after every row): params, seed, status, verdicts,
                      contracts.P*.{holds,margin,first_violation_s}, metrics.*
      best.json       the best configurations (objective averaged over seeds)
      report.md       table of the best, the figures
      figures/        objective.png (heat map for two parameters, a line for one, parallel coordinates
                      otherwise), spec.png (fraction of seeds with the specification satisfied)
      runs/<hash>/    each point's run directory (config.toml, log.mcap, summary.json, report.md)

Resuming: running the same sweep into the same OUT skips every point whose hash already has a row;
a point whose run directory exists without a row (interrupted mid-run) is run again from scratch.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import os
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hiercon_mj.config import field, read_toml
from hiercon_mj.drivers.registry import driver_names
from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.points import TIMING_COLUMNS_PREFIXES, canonical, point_key, run_point

ROWS_NAME = "rows.jsonl"
TABLE_NAME = "results.csv"
BEST_NAME = "best.json"
REPORT_NAME = "report.md"

_LEAD_COLUMNS = ("point", "seed", "status", "error", "verdict", "spec_satisfied", "laps_completed")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One swept parameter: explicit ``values``, or a range ``low``..``high``."""

    key: str = field(doc="dotted experiment key (`tracking.kp`) or knob key (`knobs.asymmetry`)")
    values: tuple[Any, ...] | None = field(None, doc="explicit values")
    low: float | None = field(None, doc="range start")
    high: float | None = field(None, doc="range end (inclusive in grids)")
    num: int = field(3, doc="grid mode: number of points in the range")
    scale: Literal["linear", "log"] = field("linear", doc="grid spacing / random distribution")
    integer: bool = field(False, doc="round range values to integers")

    def __post_init__(self) -> None:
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
    samples: int = field(10, doc="random mode: number of points")
    random_seed: int = field(0, doc="random mode: seed of the sampler")
    seeds: tuple[int, ...] = field((0,), doc="run seeds of every point")
    driver: str | None = field(None, doc="driver override ('ideal' | 'mujoco')")
    fixed: Mapping[str, Any] = field(default_factory=dict, doc="overrides of every point")
    objective: str = field("metrics.tracking_rms_m", doc="table column that ranks configurations")
    maximize: bool = field(False, doc="rank by the largest objective")
    figures: bool = field(False, doc="draw each run's own figures")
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
        return [p.key for p in self.parameters]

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


# -- planning the tasks --------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SweepTask:
    """One (parameter point, seed) to run: its hash ``key`` and the plain-data task for :func:`run_point`."""

    key: str
    params: dict[str, Any]
    seed: int
    payload: dict[str, Any]


def plan_tasks(defn: SweepDefinition, out_dir: str | Path) -> list[SweepTask]:
    """Every (point, seed) of ``defn`` with its hash, validated up front.

    Each point's experiment is built once here (without running), so a bad key or value fails before
    anything runs, naming the point.

    Raises:
        ConfigError: the base experiment cannot be read, or a point's overrides are invalid.
    """
    from hiercon_mj.experiment import load_experiment
    from hiercon_mj.experiments.points import build_point_experiment, split_overrides

    out = Path(out_dir).resolve()
    if defn.kind == "wheel_step":
        from hiercon_mj.experiments.wheels import step_point

        context = {"kind": "wheel_step", "step": dict(defn.step), "fixed": dict(defn.fixed)}
        wtasks = []
        for params in defn.parameter_points():
            try:
                step_point({**defn.fixed, **params})
            except (ConfigError, ValueError) as exc:
                raise ConfigError(f"sweep point {params!r}: {exc}") from exc
            for seed in defn.seeds:
                key = point_key(params, seed, context=context)
                wtasks.append(SweepTask(key, params, int(seed), {"key": key, "params": params, "seed": int(seed)}))
        return wtasks
    assert defn.base is not None
    base_exp = load_experiment(defn.base)
    base = base_exp.to_dict()
    context = {"base": base, "fixed": dict(defn.fixed), "driver": defn.driver}
    base_dir = str(defn.base.parent.resolve())
    tasks: list[SweepTask] = []
    for params in defn.parameter_points():
        overrides = {**defn.fixed, **params}
        exp_o, knob_o = split_overrides(overrides)
        try:  # validation only: the knob part is checked without writing files
            build_point_experiment(base, exp_o, seed=defn.seeds[0], run_dir=None, driver=defn.driver)
            if knob_o:
                from hiercon_mj.experiments.points import apply_knob_overrides
                from hiercon_mj.sim import resolve_preset

                for r in base_exp.robots:
                    apply_knob_overrides(resolve_preset(r.preset or base_exp.sim.preset), knob_o)
        except (ConfigError, ValueError) as exc:
            raise ConfigError(f"sweep point {params!r}: {exc}") from exc
        for seed in defn.seeds:
            key = point_key(params, seed, context=context)
            payload = {"key": key, "params": params, "fixed": dict(defn.fixed), "seed": int(seed), "base": base,
                       "run_dir": str(out / "runs" / key), "driver": defn.driver, "figures": defn.figures,
                       "base_dir": base_dir}
            tasks.append(SweepTask(key, params, int(seed), payload))
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        raise ConfigError("the sweep has duplicate points (the same parameter values twice)")
    return tasks


# -- the row store ----------------------------------------------------------------------------------


def read_rows(out_dir: str | Path) -> list[dict[str, Any]]:
    """Rows of ``OUT/rows.jsonl`` (a torn last line from a killed process is ignored)."""
    path = Path(out_dir) / ROWS_NAME
    if not path.is_file():
        return []
    rows = []
    for line in path.read_text(encoding="utf-8").splitlines():
        line = line.strip()
        if not line:
            continue
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _append_row(out_dir: Path, row: Mapping[str, Any]) -> None:
    with open(out_dir / ROWS_NAME, "a", encoding="utf-8") as f:
        f.write(json.dumps(_json_safe(row), separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _json_safe(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Mapping):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_json_safe(x) for x in v]
    return v


def write_table(rows: Sequence[Mapping[str, Any]], path: str | Path) -> list[str]:
    """Write ``rows`` as CSV (union of columns: lead columns, parameters, then the rest sorted)."""
    cols: dict[str, None] = {}
    present = {k for r in rows for k in r}
    for c in _LEAD_COLUMNS:
        if c in ("point", "seed", "status", "error") or c in present:
            cols[c] = None
    for r in rows:
        for k in r:
            if k.startswith("param."):
                cols[k] = None
    rest = sorted({k for r in rows for k in r if k not in cols and k != "traceback"})
    columns = list(cols) + rest
    tmp = Path(str(path) + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    os.replace(tmp, path)
    return columns


# -- running ------------------------------------------------------------------------------------------


@dataclasses.dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        rows: every row of the sweep (old and new), in task order.
        ran: hashes of the points run in this call.
        skipped: hashes of the points found finished (resumed).
        interrupted: the call was stopped (Ctrl-C) before every point ran.
        best: the ranked configurations (:func:`best_configurations`).
        wall_s: wall time of this call [s].
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    ran: list[str]
    skipped: list[str]
    interrupted: bool
    best: list[dict[str, Any]]
    figures: dict[str, Path]
    wall_s: float

    @property
    def table(self) -> Path:
        return self.out_dir / TABLE_NAME


def run_sweep(
    defn: SweepDefinition,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    on_row: Callable[[dict[str, Any]], None] | None = None,
    retry_failed: bool = False,
    figures: bool = True,
) -> SweepResult:
    """Run every point of ``defn`` not yet in ``out_dir`` and write the table, figures and best configurations.

    Args:
        workers: local process pool size (default: ``os.cpu_count()``, at most the number of points);
            ``0`` runs the points one after another in this process.
        scheduler: a Dask distributed scheduler address (``tcp://host:8786``, or a LocalCluster's
            ``scheduler_address``); the points run there instead of the local pool. Each worker writes its
            point's run directory under ``out_dir``, so remote workers need it on a shared filesystem and
            the hiercon_mj package installed; the rows come back to this process, which stores them.
        progress: show a tqdm progress bar on stderr.
        on_row: called in this process with each new row, after it is stored.
        retry_failed: run again the points whose stored row has ``status = "error"``.

    Ctrl-C stops submitting, keeps every finished row, writes the table and returns with
    ``interrupted=True`` (the next call resumes). The local pool starts its workers with ``spawn``
    (clean interpreters: no inherited MuJoCo/CasADi threads), so a script calling this must guard its
    entry point with ``if __name__ == "__main__":``.

    Raises:
        ConfigError: a bad sweep (before anything runs); ValueError: a bad ``workers``.
    """
    if workers is not None and (not isinstance(workers, int) or workers < 0):
        raise ValueError(f"`workers` must be an integer >= 0, got {workers!r}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = plan_tasks(defn, out)
    stored = {r["point"]: r for r in read_rows(out) if "point" in r and r.get("status") in ("ok", "error")}
    if retry_failed:
        stored = {k: r for k, r in stored.items() if r.get("status") == "ok"}
    todo = [t for t in tasks if t.key not in stored]
    skipped = [t.key for t in tasks if t.key in stored]
    (out / "sweep.json").write_text(json.dumps(
        {"name": defn.name, "kind": defn.kind, "base": str(defn.base), "mode": defn.mode, "keys": defn.keys,
         "seeds": list(defn.seeds), "fixed": canonical(dict(defn.fixed)), "objective": defn.objective,
         "maximize": defn.maximize, "points": len(tasks)}, indent=2), encoding="utf-8")

    new_rows: dict[str, dict[str, Any]] = {}
    ran: list[str] = []
    interrupted = False

    def store(row: dict[str, Any]) -> None:
        if row.get("status") == "interrupted":
            raise KeyboardInterrupt  # a worker saw the Ctrl-C first: keep the row out, stop like the user asked
        _append_row(out, row)
        new_rows[row["point"]] = row
        ran.append(row["point"])
        write_table(_ordered(tasks, {**stored, **new_rows}), out / TABLE_NAME)
        if on_row is not None:
            on_row(row)

    bar = _progress(len(tasks), len(skipped), progress, defn.name)
    try:
        if todo and defn.kind == "wheel_step":
            from hiercon_mj.experiments.wheels import run_step_points

            for row in run_step_points(todo, defn):
                store(row)
                bar.update(1)
        elif todo:
            if scheduler is not None:
                _run_dask(todo, scheduler, store, bar)
            elif workers == 0 or (workers is None and len(todo) == 1):
                for t in todo:
                    store(run_point(t.payload))
                    bar.update(1)
            else:
                _run_pool(todo, workers or min(os.cpu_count() or 1, len(todo)), store, bar)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    rows = _ordered(tasks, {**stored, **new_rows})
    write_table(rows, out / TABLE_NAME)
    best = best_configurations(rows, defn)
    (out / BEST_NAME).write_text(json.dumps(_json_safe(best), indent=2), encoding="utf-8")
    figs: dict[str, Path] = {}
    if figures and rows:
        from hiercon_mj.experiments.sweep_figures import sweep_figures

        figs = sweep_figures(rows, defn, out / "figures")
        if defn.plot:
            from hiercon_mj.experiments.sweep_figures import line_panels

            figs["lines"] = line_panels(rows, defn, out / "figures" / "lines.png")
    _write_report(out / REPORT_NAME, defn, rows, best, figs, interrupted=interrupted)
    return SweepResult(out, rows, ran, skipped, interrupted, best, figs, time.perf_counter() - t0)


def _ordered(tasks: Sequence[SweepTask], rows: Mapping[str, dict[str, Any]]) -> list[dict[str, Any]]:
    return [rows[t.key] for t in tasks if t.key in rows]


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _progress(total: int, done: int, enabled: bool, name: str) -> Any:
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=f"sweep {name}", unit="run", dynamic_ncols=True)


def _run_pool(todo: Sequence[SweepTask], workers: int, store: Callable[[dict[str, Any]], None], bar: Any) -> None:
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    # spawn: workers start clean (no inherited MuJoCo/CasADi threads or open log files from the parent)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending = {pool.submit(run_point, t.payload) for t in todo}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    store(fut.result())
                    bar.update(1)
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


def _run_dask(todo: Sequence[SweepTask], address: str, store: Callable[[dict[str, Any]], None], bar: Any) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError as exc:  # pragma: no cover - the sweep extra
        raise ConfigError("`--scheduler` needs dask distributed (pip install 'hiercon_mj[sweep]')") from exc
    try:
        client = Client(address, timeout=30)
    except OSError as exc:
        raise ConfigError(f"cannot reach the Dask scheduler at {address!r}: {exc}") from exc
    try:
        futures = [client.submit(run_point, t.payload, key=f"hiercon-point-{t.key}", pure=False) for t in todo]
        try:
            for fut in as_completed(futures):
                store(fut.result())
                bar.update(1)
        except BaseException:
            client.cancel(futures)
            raise
    finally:
        client.close()


# -- analysis -----------------------------------------------------------------------------------------


def _num(v: Any) -> float:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, int | float):
        return float(v)
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def group_points(rows: Iterable[Mapping[str, Any]],
                 keys: Sequence[str]) -> list[tuple[dict[str, Any], list[Mapping[str, Any]]]]:
    """Rows grouped by their parameter values (seeds pooled), in first-seen order."""
    groups: dict[str, tuple[dict[str, Any], list[Mapping[str, Any]]]] = {}
    for r in rows:
        params = {k: r.get(f"param.{k}") for k in keys}
        gk = json.dumps(params, sort_keys=True, default=str)
        groups.setdefault(gk, (params, []))[1].append(r)
    return list(groups.values())


def best_configurations(rows: Sequence[Mapping[str, Any]], defn: SweepDefinition, *,
                        top: int = 5) -> list[dict[str, Any]]:
    """The ``top`` parameter points by the objective averaged over seeds (failed runs excluded).

    Each entry: ``params``, ``objective`` (mean), ``objective_std``, ``runs``, ``spec_satisfied``
    (fraction), ``contracts_hold`` (fraction of runs where P1, P2 and P3 all held), ``errors``.
    Points without a finite objective rank last.
    """
    out = []
    for params, rs in group_points(rows, defn.keys):
        ok = [r for r in rs if r.get("status") == "ok"]
        vals = np.array([_num(r.get(defn.objective)) for r in ok], float)
        vals = vals[np.isfinite(vals)]
        runs = defn.kind == "run"
        spec = [bool(r.get("spec_satisfied")) for r in ok] if runs else []
        hold = [all(r.get(f"contracts.{c}.holds") is True for c in ("P1", "P2", "P3")) for r in ok] if runs else []
        out.append({
            "params": params,
            "objective": float(vals.mean()) if len(vals) else None,
            "objective_std": float(vals.std()) if len(vals) > 1 else (0.0 if len(vals) else None),
            "runs": len(rs),
            "spec_satisfied": float(np.mean(spec)) if spec else None,
            "contracts_hold": float(np.mean(hold)) if hold else None,
            "errors": len(rs) - len(ok),
        })
    sign = -1.0 if defn.maximize else 1.0
    out.sort(key=lambda e: (e["objective"] is None, sign * e["objective"] if e["objective"] is not None else 0.0))
    return out[:top]


def comparable_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """Columns that do not depend on wall-clock time or the output location (for comparing two sweeps)."""
    cols = sorted({k for r in rows for k in r})
    return [c for c in cols if c not in ("run_dir", "traceback")
            and not any(c == p or c.startswith(p + ".") for p in TIMING_COLUMNS_PREFIXES)]


def _write_report(path: Path, defn: SweepDefinition, rows: Sequence[Mapping[str, Any]],
                  best: Sequence[Mapping[str, Any]],
                  figs: Mapping[str, Path], *, interrupted: bool) -> None:
    n_ok = sum(r.get("status") == "ok" for r in rows)
    what = (f"Base experiment `{defn.base.name}`" if defn.base is not None
            else "Wheel speed-step responses (mujoco.rollout)")
    lines = [f"# Sweep `{defn.name}`", "",
             f"{what}, {defn.mode} over {', '.join(f'`{k}`' for k in defn.keys)}; "
             f"seeds {list(defn.seeds)}; {len(rows)} runs ({n_ok} ok, {len(rows) - n_ok} failed)"
             + (" — **interrupted** (run again to resume)" if interrupted else "") + ".", "",
             f"Objective: `{defn.objective}` ({'max' if defn.maximize else 'min'}), averaged over seeds.", "",
             "## Best configurations", "",
             "| rank | " + " | ".join(defn.keys) + " | objective | std | spec satisfied | P1–P3 hold | runs |",
             "|---|" + "---|" * len(defn.keys) + "---|---|---|---|---|"]
    for i, b in enumerate(best, 1):
        vals = " | ".join(str(b["params"][k]) for k in defn.keys)
        lines.append(f"| {i} | {vals} | {_fmt(b['objective'])} | {_fmt(b['objective_std'])} | "
                     f"{_fmt(b['spec_satisfied'])} | {_fmt(b['contracts_hold'])} | {b['runs']} |")
    if defn.plot:
        lines += ["", _plot_table(defn, rows)]
    if figs:
        lines += ["", "## Figures", ""]
        for name, p in figs.items():
            lines.append(f"![{name}]({p.relative_to(path.parent).as_posix()})")
    lines += ["", f"Full table: `{TABLE_NAME}`.", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def plot_series(rows: Sequence[Mapping[str, Any]], defn: SweepDefinition) -> dict[Any, dict[str, Any]]:
    """The data of the ``plot`` section: group value → {x: sorted x values, column → (mean (n,), std (n,),
    count (n,))}, over successful runs (booleans count as 0/1, so a mean is a fraction)."""
    x, g, ys = defn.plot["x"], defn.plot.get("group"), list(defn.plot["y"])
    out: dict[Any, dict[str, Any]] = {}
    by: dict[Any, dict[Any, list[Mapping[str, Any]]]] = {}
    for r in rows:
        if r.get("status") != "ok":
            continue
        gv = r.get(f"param.{g}") if g else "all"
        by.setdefault(gv, {}).setdefault(r.get(f"param.{x}"), []).append(r)
    for gv, per_x in by.items():
        xs = sorted(per_x, key=_num)
        series: dict[str, Any] = {"x": xs}
        for c in ys:
            vals = [np.array([_num(r.get(c)) for r in per_x[xv]], float) for xv in xs]
            vals = [v[np.isfinite(v)] for v in vals]
            series[c] = (np.array([v.mean() if len(v) else np.nan for v in vals]),
                         np.array([v.std() if len(v) else np.nan for v in vals]),
                         np.array([len(v) for v in vals]))
        out[gv] = series
    return out


def _plot_table(defn: SweepDefinition, rows: Sequence[Mapping[str, Any]]) -> str:
    series = plot_series(rows, defn)
    ys = list(defn.plot["y"])
    head = (f"| {defn.plot.get('group') or ''} | {defn.plot['x']} | "
            + " | ".join(f"{c} (mean ± std)" for c in ys) + " | runs |")
    lines = ["## Results by " + defn.plot["x"], "", head, "|---|---|" + "---|" * len(ys) + "---|"]
    for gv, s in series.items():
        for i, xv in enumerate(s["x"]):
            cells = [f"{_fmt(float(s[c][0][i]))} ± {_fmt(float(s[c][1][i]))}" for c in ys]
            lines.append(f"| {gv} | {xv} | " + " | ".join(cells) + f" | {int(s[ys[0]][2][i])} |")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)
