"""The notebook API: the CLI's commands as Python functions returning objects and pandas DataFrames.

Thin wrappers over the functions the CLI calls (nothing here has logic of its own but the argument checks)::

    import hiercon_mj as hc

    exp = hc.load_experiment("experiments/thesis_ch7.toml", {"mpc.horizon": 12})   # hiercon run's input
    plan = hc.plan(exp)                          # hiercon plan: plan.robots["elisa1"].prefix / .suffix
    run = hc.run(exp, driver="ideal", duration=10.0, out="runs/nb")               # hiercon run
    run.summary["verdict"], run.contracts        # summary dict; contracts as a DataFrame (one row each)
    run.samples, run.mid                         # DataFrames (hiercon_mj.runtime.tables), units in .attrs
    run.figures                                  # figure name → PNG path
    hc.sweep("experiments/sweep_goto_gains.toml", out="runs/sw", workers=0).rows    # hiercon sweep: DataFrame
    hc.tune("experiments/tune_thesis_gains.toml", out="runs/tune").trials           # hiercon tune: DataFrame

Every argument is checked first: a bad one (an unknown keyword such as ``trails=3``, a wrong type,
``driver="warp"``, ``duration=0``, an ``out`` that holds a run without ``force=True``) raises
:class:`~hiercon_mj.errors.ArgumentError` naming the argument and the value. Results are DataFrames with
units in ``df.attrs["units"]``; an experiment's relative paths resolve against its file's folder.
    hc.calibrate(run.run_dir)                    # hiercon calibrate: robot → CalibrationResult
    hc.compare(run.run_dir)                      # hiercon compare: a Comparison

Sweeps and tuning are reached through lazy imports of :data:`SWEEP_MODULE` and :data:`TUNE_MODULE`, so a
rename of those packages is a one-line change here.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import importlib
import inspect
import math
import weakref
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any, TypeVar

from hiercon_mj.errors import ArgumentError, ConfigError
from hiercon_mj.experiments.config import Experiment

#: Where the sweeps live (``load_sweep``, ``run_sweep``).
SWEEP_MODULE = "hiercon_mj.experiments.sweep"
#: Where the Optuna tuner lives (``run_tune``), and its ``[tune]`` section reader (``tune_settings``).
TUNE_MODULE = "hiercon_mj.experiments.tune.study"
TUNE_SETTINGS_MODULE = "hiercon_mj.experiments.tune"

ExperimentLike = Experiment | str | Path
F = TypeVar("F", bound=Callable[..., Any])


# -- argument checks: each names the argument and the value, and raises ArgumentError ----------------------


def _checked(fn: F) -> F:
    """``fn`` with its call bound to its signature first: an unknown keyword (``trails=3``) or a missing
    argument is an :class:`~hiercon_mj.errors.ArgumentError` naming it (with the closest known name)."""
    sig = inspect.signature(fn)
    known = [n for n, p in sig.parameters.items() if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)]
    open_kw = any(p.kind == p.VAR_KEYWORD for p in sig.parameters.values())

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        if not open_kw:
            for k in kwargs:
                if k not in known:
                    raise ArgumentError(f"{fn.__name__}() has no argument `{k}` (got {k}={kwargs[k]!r})"
                                        f"{_did_you_mean(k, known)}; its arguments: {', '.join(known)}")
        try:
            sig.bind(*args, **kwargs)
        except TypeError as exc:
            raise ArgumentError(f"{fn.__name__}(): {exc}") from None
        return fn(*args, **kwargs)

    return wrapper  # type: ignore[return-value]


def _did_you_mean(name: str, known: Iterable[str]) -> str:
    close = difflib.get_close_matches(name, list(known), n=1)
    return f" (did you mean `{close[0]}`?)" if close else ""


def _check_keys(what: str, given: Mapping[str, Any], known: Iterable[str]) -> None:
    """Every key of ``given`` (keyword arguments collected by ``**what``) is one of ``known``."""
    known = sorted(known)
    for k, v in given.items():
        if k not in known:
            raise ArgumentError(f"unknown {what} `{k}` (got {k}={v!r}){_did_you_mean(k, known)}; "
                                f"known: {', '.join(known)}")


def _check_type(name: str, value: Any, types: type | tuple[type, ...], expected: str) -> None:
    if isinstance(value, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ArgumentError(f"`{name}` must be {expected}, got {value!r} (bool)")
    if not isinstance(value, types):
        raise ArgumentError(f"`{name}` must be {expected}, got {value!r} ({type(value).__name__})")


def _check_bool(name: str, value: Any) -> bool:
    _check_type(name, value, bool, "True or False")
    return bool(value)


def _check_number(name: str, value: Any, *, integer: bool = False, minimum: float | None = None,
                  positive: bool = False, optional: bool = True) -> Any:
    """``value`` if it is a finite number (an int where ``integer``), above 0 (``positive``) or at least
    ``minimum``; None passes where ``optional``."""
    if value is None and optional:
        return None
    _check_type(name, value, int if integer else (int, float), "an integer" if integer else "a number")
    if not math.isfinite(value):
        raise ArgumentError(f"`{name}` must be finite, got {value!r}")
    if positive and not value > 0:
        raise ArgumentError(f"`{name}` must be > 0, got {value!r}")
    if minimum is not None and value < minimum:
        raise ArgumentError(f"`{name}` must be >= {minimum:g}, got {value!r}")
    return value


def _check_choice(name: str, value: Any, choices: Sequence[str]) -> Any:
    if value is None:
        return None
    _check_type(name, value, str, f"one of {list(choices)}")
    if value not in choices:
        raise ArgumentError(f"`{name}` must be one of {list(choices)}, got {value!r}"
                            f"{_did_you_mean(value, choices)}")
    return value


def _check_path(name: str, value: Any, *, exists: str | None = None, optional: bool = True) -> Path | None:
    """``value`` as a Path (str or path-like); ``exists`` = ``"file"`` or ``"dir"`` must be there."""
    if value is None and optional:
        return None
    _check_type(name, value, (str, Path), "a path (str or pathlib.Path)")
    p = Path(value)
    if exists == "file" and not p.is_file():
        raise ArgumentError(f"`{name}`: no file at {str(p)!r}")
    if exists == "dir" and not p.is_dir():
        raise ArgumentError(f"`{name}`: no directory at {str(p)!r}")
    return p


def _check_mapping(name: str, value: Any) -> dict[str, Any] | None:
    if value is None:
        return None
    _check_type(name, value, Mapping, "a mapping of dotted keys to values")
    for k in value:
        _check_type(f"{name} key", k, str, "a dotted key (str)")
    return dict(value)


def _check_workers(workers: Any, scheduler: Any) -> None:
    _check_number("workers", workers, integer=True, minimum=0)
    if scheduler is not None:
        _check_type("scheduler", scheduler, str, "a Dask scheduler address (str)")
        if workers is not None:
            raise ArgumentError(f"give `workers` or `scheduler`, not both (got workers={workers!r}, "
                                f"scheduler={scheduler!r})")


# -- experiments and where their relative paths resolve ----------------------------------------------------

#: id(experiment) → (weak reference, the folder of the file it was read from): an Experiment read by
#: :func:`load_experiment` resolves its relative paths against its file's folder, as the CLI does.
_SOURCE_DIRS: dict[int, tuple[weakref.ReferenceType[Experiment], Path]] = {}


def _remember(exp: Experiment, folder: Path) -> Experiment:
    key = id(exp)
    _SOURCE_DIRS[key] = (weakref.ref(exp, lambda _r: _SOURCE_DIRS.pop(key, None)), folder)
    return exp


def source_dir(exp: Experiment) -> Path | None:
    """The folder of the file :func:`load_experiment` read ``exp`` from (None for an experiment built
    otherwise, or changed since: ``exp.replace(...)`` is a new object)."""
    entry = _SOURCE_DIRS.get(id(exp))
    return entry[1] if entry is not None and entry[0]() is exp else None


@_checked
def load_experiment(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Experiment:
    """An experiment file (strict TOML: an unknown key or a wrong type is an error naming it), with
    optional dotted-key overrides (``{"tracking.goto_k_v": 2.0, "run.seed": 3}``), as ``hiercon run`` reads it.
    The result remembers the file's folder (:func:`source_dir`): :func:`run` and :func:`plan` resolve its
    relative paths (presets, models) against it, not against the working directory.

    Raises:
        ArgumentError: ``path`` is not a path to a file, ``overrides`` not a mapping.
        ConfigError: the file is invalid, or an override names an unknown key or a bad value.
    """
    from hiercon_mj.experiments.config import apply_overrides
    from hiercon_mj.experiments.config import load_experiment as _load

    p = _check_path("path", path, exists="file", optional=False)
    assert p is not None
    ov = _check_mapping("overrides", overrides)
    exp = _load(p)
    exp = apply_overrides(exp, ov) if ov else exp
    return _remember(exp, p.resolve().parent)


def _resolve(exp: ExperimentLike, base_dir: str | Path | None = None) -> tuple[Experiment, Path | None]:
    """The experiment and the folder its relative paths resolve against: ``base_dir`` if given, else the
    experiment file's folder (a path, or an Experiment from :func:`load_experiment`), else None (the
    working directory)."""
    base = _check_path("base_dir", base_dir, exists="dir")
    if isinstance(exp, Experiment):
        return exp, base or source_dir(exp)
    if isinstance(exp, str | Path):
        if not Path(exp).is_file():
            raise ArgumentError(f"`exp`: no experiment file at {str(exp)!r}")
        e = load_experiment(exp)
        return e, base or source_dir(e)
    raise ArgumentError(f"`exp` must be an Experiment or an experiment file path, got {type(exp).__name__} "
                        f"{exp!r}")


@_checked
def plan(exp: ExperimentLike, *, base_dir: str | Path | None = None) -> Any:
    """The optimal accepting run of an experiment (``hiercon plan``): a :class:`hiercon_mj.planning.Plan`
    (``.robots[name].prefix/.suffix``, ``.cost``, ``.stats``, ``.to_json()``). ``base_dir``: where relative
    paths resolve (default: the experiment file's folder)."""
    from hiercon_mj.runtime.setup import planner_for

    e, base = _resolve(exp, base_dir)
    planner = planner_for(e, base_dir=base)
    return planner.plan(planner.experiment_start(e))


@dataclasses.dataclass
class Run:
    """One finished run (what :func:`run` returns).

    Attributes:
        run_dir: the run directory (config.toml, log.mcap, summary.json, samples.parquet, mid.parquet, ...).
        summary: the parsed ``summary.json`` (verdict, spec_satisfied, contracts, metrics, ...).
        result: the runtime's :class:`~hiercon_mj.runtime.runner.RunResult` (outcome, components, verdicts).
    """

    run_dir: Path
    summary: dict[str, Any]
    result: Any

    @property
    def verdict(self) -> str:
        return str(self.summary["verdict"])

    @cached_property
    def contracts(self) -> Any:
        """DataFrame, one row per contract and assumption (P1, P2, P3, A1.*, A2.*): ``holds``, ``margin``
        (in ``unit``), ``first_violation_s`` [s], ``layer``, ``unit``, ``detail``; the blame in ``.attrs``."""
        import pandas as pd

        c = self.summary["contracts"]
        rows = [{"contract": k, **c[k]} for k in ("P1", "P2", "P3")]
        rows += [{"contract": k, **v} for k, v in c.get("assumptions", {}).items()]
        cols = ["contract", "holds", "margin", "unit", "first_violation_s", "layer", "detail"]
        df = pd.DataFrame([{k: r.get(k) for k in cols} for r in rows], columns=cols)
        # typed whatever is missing: a margin or a first violation that none has is a NaN column, not object
        df = df.astype({"holds": "boolean", "margin": "float64", "first_violation_s": "float64"})
        df.attrs["blame"] = c.get("blame")
        df.attrs["units"] = {"contract": "", "holds": "1", "margin": "see `unit`", "unit": "",
                             "first_violation_s": "s", "layer": "", "detail": ""}
        return df

    @cached_property
    def samples(self) -> Any:
        """The per-sample table (:func:`hiercon_mj.runtime.tables.samples`)."""
        from hiercon_mj.runtime.tables import samples

        return samples(self.run_dir)

    @cached_property
    def mid(self) -> Any:
        """The mid-level table (:func:`hiercon_mj.runtime.tables.mid_states`)."""
        from hiercon_mj.runtime.tables import mid_states

        return mid_states(self.run_dir)

    @property
    def figures(self) -> dict[str, Path]:
        """Figure name → PNG path (``trajectory``, ``tracking_error``, ``solve_times``; none with
        ``figures=False``)."""
        return {p.stem: p for p in sorted((self.run_dir / "figures").glob("*.png"))}

    @cached_property
    def log(self) -> Any:
        """The run log read back (:func:`hiercon_mj.runtime.log.read_run`)."""
        from hiercon_mj.runtime.log import read_run

        return read_run(self.run_dir)


@_checked
def run(exp: ExperimentLike, *, out: str | Path | None = None, driver: str | None = None, laps: int | None = None,
        duration: float | None = None, seed: int | None = None, overrides: Mapping[str, Any] | None = None,
        figures: bool = True, quiet: bool = True, force: bool = False, base_dir: str | Path | None = None) -> Run:
    """One run into a run directory (``hiercon run``), returned as a :class:`Run`.

    Args:
        exp: an :class:`Experiment` or an experiment file.
        out: the run directory (default: ``runs/<name>-<time>-s<seed>``, as the CLI); replaced only with
            ``force``.
        driver: a registered driver (``"mujoco"``, ``"ideal"``, ``"lab"``, ...), as ``--driver`` (default:
            the file's ``run.driver``).
        laps: stop after this many (>= 1) completed suffix cycles, as ``--laps`` (excludes ``duration``).
        duration: stop after this much driver time [s] (> 0), as ``--duration`` (excludes ``laps``).
        seed: seed of every random process, as ``--seed``.
        overrides: dotted-key overrides applied first.
        figures: draw the report figures.
        quiet: no status lines (else printed to stderr).
        force: replace ``out`` if it already holds a run (the CLI's ``--force``).
        base_dir: where the experiment's relative paths resolve (default: the experiment file's folder).

    Raises:
        ArgumentError: a bad argument (named, with its value), or ``out`` already holds a run and not
            ``force``.
        ConfigError: the experiment or an override is invalid.
    """
    from hiercon_mj.drivers.registry import driver_names
    from hiercon_mj.experiments.config import apply_overrides
    from hiercon_mj.runtime.log import default_run_dir
    from hiercon_mj.runtime.rundir import check_out
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    out_p = _check_path("out", out)
    _check_choice("driver", driver, driver_names())
    _check_number("laps", laps, integer=True, minimum=1)
    _check_number("duration", duration, positive=True)
    _check_number("seed", seed, integer=True, minimum=0)
    ov = _check_mapping("overrides", overrides)
    for name, v in (("figures", figures), ("quiet", quiet), ("force", force)):
        _check_bool(name, v)
    if laps is not None and duration is not None:
        raise ArgumentError(f"give `laps` or `duration`, not both (got laps={laps!r}, duration={duration!r})")
    e, base = _resolve(exp, base_dir)
    if ov:
        e = apply_overrides(e, ov)
    e = with_run_options(e, driver=driver, laps=laps, duration=duration, seed=seed)
    out_dir = out_p if out_p is not None else default_run_dir("runs", e.name, seed=e.run.seed)
    try:
        check_out(out_dir, overwrite=force)
    except ConfigError as exc:  # the CLI's words, in the API's: `out`, force=True
        why = str(exc).replace(f"--out {str(out_dir)!r} ", "").replace("pass --force", "pass force=True")
        raise ArgumentError(f"`out`={str(out_dir)!r}: {why.replace('--out', '`out`')}") from None
    status = (lambda line: None) if quiet else None
    writer = None
    if figures:
        from hiercon_mj.viz.figures import write_figures as writer
    res = run_experiment(e, out_dir=out_dir, figures=writer, base_dir=base, status=status, overwrite=force)
    return Run(Path(res.run_dir), res.summary, res)


@dataclasses.dataclass
class SweepRun:
    """A finished sweep (what :func:`sweep` returns): ``result`` is the sweep module's own result object
    (``out_dir``, ``rows``, ``best``, ...); :attr:`rows` the same rows as a DataFrame with the Parquet
    table's dtypes and units in ``rows.attrs["units"]``."""

    result: Any
    defn: Any = None

    @cached_property
    def rows(self) -> Any:
        from hiercon_mj.experiments.sweep.table import parameter_columns, rows_frame

        units = {p.key: p.unit for p in self.defn.parameters if p.unit is not None} if self.defn else None
        return rows_frame(list(self.result.rows), units=units,
                          params=parameter_columns(self.defn) if self.defn else None)


@dataclasses.dataclass
class TuneRun:
    """A finished (or interrupted) study (what :func:`tune` returns): ``result`` is the tuner's
    :class:`~hiercon_mj.experiments.tune.study.TuneResult` (``best``, ``fresh``, ``interrupted``, ...);
    :attr:`trials` one row per finished trial as a DataFrame (``trials.parquet``'s columns: ``number``,
    ``status``, ``value_m`` [m], ``worst_m`` [m], ``runs``, ``runs_before``, ``feasible``, ``param.<key>``),
    units in ``trials.attrs["units"]``."""

    result: Any
    defn: Any

    @cached_property
    def trials(self) -> Any:
        return _module(TUNE_MODULE, "hiercon_mj.api.tune").trials_frame(self.result.trials, self.defn)

    @property
    def best(self) -> dict[str, Any] | None:
        """The best complete trial (``number``, ``params``, ``value`` [m], ...) or None."""
        return self.result.best


def _module(name: str, what: str) -> Any:
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and name.startswith(exc.name):
            raise ConfigError(f"{what} needs {name}, which this installation of hiercon_mj does not have") from exc
        raise ConfigError(f"{what} needs {exc.name!r} ({exc}); install the `sweep` extra") from exc


def _sweep_file(file: Any, mod: Any) -> Any:
    p = _check_path("file", file, exists="file", optional=False)
    return mod.load_sweep(p)


@_checked
def sweep(file: str | Path, *, out: str | Path | None = None, workers: int | None = None,
          scheduler: str | None = None, progress: bool = False, retry_failed: bool = False,
          max_runs: int | None = None) -> SweepRun:
    """A sweep file (``hiercon sweep``): every point not yet in ``out`` (default ``runs/sweep-<name>``;
    reuse it to resume), on a process pool (``workers``; 0 = this process) or a Dask ``scheduler``;
    ``max_runs`` caps how many points this call runs (``--max-runs``; the rest are left for the next).

    Raises:
        ArgumentError: a bad argument (named, with its value). ConfigError: an invalid sweep file.
    """
    out_p = _check_path("out", out)
    _check_workers(workers, scheduler)
    _check_bool("progress", progress)
    _check_bool("retry_failed", retry_failed)
    if max_runs is not None and (isinstance(max_runs, bool) or not isinstance(max_runs, int) or max_runs < 1):
        raise ArgumentError(f"`max_runs` must be a positive integer or None, got {max_runs!r}")
    mod = _module(SWEEP_MODULE, "hiercon_mj.api.sweep")
    defn = _sweep_file(file, mod)
    out_dir = out_p if out_p is not None else Path("runs") / f"sweep-{defn.name}"
    res = mod.run_sweep(defn, out_dir, workers=workers, scheduler=scheduler, progress=progress,
                        retry_failed=retry_failed, max_runs=max_runs)
    return SweepRun(res, defn)


@_checked
def tune(file: str | Path, *, out: str | Path | None = None, workers: int | None = None,
         scheduler: str | None = None, progress: bool = False, rerun_best: bool = True, **settings: Any) -> TuneRun:
    """An Optuna study over a sweep file's parameters (``hiercon tune``), into ``out`` (default
    ``runs/tune-<name>``; reuse it to resume). ``settings`` override the file's ``[tune]`` section
    (``trials``, ``runs``, ``sampler``, ``sampler_seed``, ...: the fields of
    :class:`~hiercon_mj.experiments.tune.TuneSettings`). Returns a :class:`TuneRun`.

    Raises:
        ArgumentError: a bad argument or an unknown setting (``trails=3``), named with its value.
        ConfigError: a bad setting value or sweep file, or this installation has no tuner or no Optuna.
    """
    out_p = _check_path("out", out)
    _check_workers(workers, scheduler)
    _check_bool("progress", progress)
    _check_bool("rerun_best", rerun_best)
    settings_mod = _module(TUNE_SETTINGS_MODULE, "hiercon_mj.api.tune")
    _check_keys("tune setting", settings, (f.name for f in dataclasses.fields(settings_mod.TuneSettings)))
    study = _module(TUNE_MODULE, "hiercon_mj.api.tune")
    defn = _sweep_file(file, _module(SWEEP_MODULE, "hiercon_mj.api.tune"))
    conf = settings_mod.tune_settings(defn.tune, source=str(file), **settings)
    out_dir = out_p if out_p is not None else Path("runs") / f"tune-{defn.name}"
    res = study.run_tune(defn, out_dir, settings=conf, workers=workers, scheduler=scheduler, progress=progress,
                         rerun_best=rerun_best)
    return TuneRun(res, defn)


@_checked
def calibrate(run_dir: str | Path, *, robots: Sequence[str] | None = None, out: str | Path | None = None,
              base: str = "nominal", **options: Any) -> dict[str, Any]:
    """Fit the MuJoCo robot knobs to a recorded run (``hiercon calibrate``): robot →
    :class:`~hiercon_mj.experiments.calibrate.CalibrationResult`. With ``out``, each robot's preset,
    calibration.json and report go to ``out/<robot>/`` (the CLI's default is ``RUN_DIR/calibration``).
    ``options``: :func:`hiercon_mj.experiments.calibrate.calibrate`'s (``latency_max``, ``bootstrap``, ...)."""
    from hiercon_mj.experiments.calibrate import calibrate as _calibrate
    from hiercon_mj.experiments.calibrate import write_calibration
    from hiercon_mj.experiments.replay import load_replay_data
    from hiercon_mj.runtime.log import read_run
    from hiercon_mj.sim import resolve_preset

    _check_path("run_dir", run_dir, exists="dir", optional=False)
    _check_path("out", out)
    _check_type("base", base, str, "a preset name or file (str)")
    if robots is not None:
        _check_type("robots", robots, (list, tuple), "a list of robot names")
    log = read_run(run_dir)
    for r in robots or ():
        _check_choice("robots", r, log.robots)
    knobs = resolve_preset(base)
    results = {}
    for robot in robots or log.robots:
        res = _calibrate(load_replay_data(log, robot), base=knobs, **options)
        if out is not None:
            write_calibration(res, Path(out) / robot, source=str(run_dir))
        results[robot] = res
    return results


@_checked
def compare(run_dir: str | Path, *, out: str | Path | None = None, preset: str | None = None,
            faces: Sequence[str] = ("ideal", "nominal", "calibrated"), closed_loop: bool = True,
            segment_s: float | None = 2.0) -> Any:
    """The sim-to-real gap of a recorded run (``hiercon compare``): a
    :class:`~hiercon_mj.experiments.compare.Comparison`; report into ``out`` (default ``RUN_DIR/compare``)."""
    from hiercon_mj.experiments.compare import compare_run

    p = _check_path("run_dir", run_dir, optional=False)
    assert p is not None
    if not p.exists():
        raise ArgumentError(f"`run_dir`: no run directory or log at {str(p)!r}")
    _check_path("out", out)
    _check_type("faces", faces, (list, tuple), "a list of faces")
    for f in faces:
        _check_choice("faces", f, ("ideal", "nominal", "calibrated"))
    _check_bool("closed_loop", closed_loop)
    _check_number("segment_s", segment_s, positive=True)
    root = p.parent if p.suffix == ".mcap" else p
    return compare_run(root, Path(out) if out is not None else root / "compare", preset=preset, faces=faces,
                       closed_loop=closed_loop, segment_s=segment_s)


__all__ = ["Run", "SweepRun", "TuneRun", "calibrate", "compare", "load_experiment", "plan", "run", "source_dir",
           "sweep", "tune"]
