"""The notebook API: the CLI's commands as Python functions returning objects and pandas DataFrames.

Thin wrappers over the functions the CLI calls (nothing here has logic of its own)::

    import hiercon_mj as hc

    exp = hc.load_experiment("experiments/thesis_ch7.toml", {"mpc.horizon": 12})   # hiercon run's input
    plan = hc.plan(exp)                          # hiercon plan: plan.robots["elisa1"].prefix / .suffix
    run = hc.run(exp, driver="ideal", duration=10.0, out="runs/nb")               # hiercon run
    run.summary["verdict"], run.contracts        # summary dict; contracts as a DataFrame (one row each)
    run.samples, run.mid                         # DataFrames (hiercon_mj.runtime.tables), units in .attrs
    run.figures                                  # figure name → PNG path
    hc.sweep("experiments/sweep_goto_gains.toml", out="runs/sw", workers=0).rows    # hiercon sweep
    hc.tune("experiments/tune_thesis_gains.toml", out="runs/tune")                  # hiercon tune
    hc.calibrate(run.run_dir)                    # hiercon calibrate: robot → CalibrationResult
    hc.compare(run.run_dir)                      # hiercon compare: a Comparison

Sweeps and tuning are reached through lazy imports of :data:`SWEEP_MODULE` and :data:`TUNE_MODULE`, so a
rename of those packages is a one-line change here.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping, Sequence
from functools import cached_property
from pathlib import Path
from typing import Any

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.config import Experiment

#: Where the sweeps live (``load_sweep``, ``run_sweep``).
SWEEP_MODULE = "hiercon_mj.experiments.sweep"
#: Where the Optuna tuner lives (``run_tune``), and its ``[tune]`` section reader (``tune_settings``).
TUNE_MODULE = "hiercon_mj.experiments.tune.study"
TUNE_SETTINGS_MODULE = "hiercon_mj.experiments.tune"

ExperimentLike = Experiment | str | Path


def load_experiment(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Experiment:
    """An experiment file (strict TOML: an unknown key or a wrong type is an error naming it), with
    optional dotted-key overrides (``{"tracking.goto_k_v": 2.0, "run.seed": 3}``), as ``hiercon run`` reads it.

    Raises:
        ConfigError: the file is missing or invalid, or an override names an unknown key or a bad value.
    """
    from hiercon_mj.experiments.config import apply_overrides
    from hiercon_mj.experiments.config import load_experiment as _load

    exp = _load(path)
    return apply_overrides(exp, dict(overrides)) if overrides else exp


def _resolve(exp: ExperimentLike) -> tuple[Experiment, Path | None]:
    if isinstance(exp, Experiment):
        return exp, None
    if isinstance(exp, str | Path):
        return load_experiment(exp), Path(exp).parent
    raise ConfigError(f"expected an Experiment or an experiment file path, got {type(exp).__name__} {exp!r}")


def plan(exp: ExperimentLike) -> Any:
    """The optimal accepting run of an experiment (``hiercon plan``): a :class:`hiercon_mj.planning.Plan`
    (``.robots[name].prefix/.suffix``, ``.cost``, ``.stats``, ``.to_json()``)."""
    from hiercon_mj.runtime.setup import planner_for

    e, base = _resolve(exp)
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
        df.attrs["blame"] = c.get("blame")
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


def run(exp: ExperimentLike, *, out: str | Path | None = None, driver: str | None = None, laps: int | None = None,
        duration: float | None = None, seed: int | None = None, overrides: Mapping[str, Any] | None = None,
        figures: bool = True, quiet: bool = True) -> Run:
    """One run into a run directory (``hiercon run``), returned as a :class:`Run`.

    Args:
        exp: an :class:`Experiment` or an experiment file.
        out: the run directory (default: ``runs/<name>-<time>-s<seed>``, as the CLI); never overwritten.
        driver, laps, duration, seed: the CLI's run options (``laps`` and ``duration`` exclude each other).
        overrides: dotted-key overrides applied first.
        figures: draw the report figures. quiet: no status lines (else printed to stderr).

    Raises:
        ConfigError: bad options, or ``out`` already holds a run.
    """
    from hiercon_mj.experiments.config import apply_overrides
    from hiercon_mj.runtime.log import default_run_dir
    from hiercon_mj.runtime.runner import run_experiment, with_run_options

    if laps is not None and duration is not None:
        raise ConfigError(f"give `laps` or `duration`, not both (got laps={laps!r}, duration={duration!r})")
    e, base = _resolve(exp)
    if overrides:
        e = apply_overrides(e, dict(overrides))
    e = with_run_options(e, driver=driver, laps=laps, duration=duration, seed=seed)
    out_dir = Path(out) if out is not None else default_run_dir("runs", e.name, seed=e.run.seed)
    status = (lambda line: None) if quiet else None
    writer = None
    if figures and out_dir is not None:
        from hiercon_mj.viz.figures import write_figures as writer
    res = run_experiment(e, out_dir=out_dir, figures=writer, base_dir=base, status=status)
    return Run(Path(res.run_dir), res.summary, res)


@dataclasses.dataclass
class SweepRun:
    """A finished sweep (what :func:`sweep` returns): ``result`` is the sweep module's own result object
    (``out_dir``, ``rows``, ``best``, ...); :attr:`rows` the same rows as a DataFrame."""

    result: Any

    @cached_property
    def rows(self) -> Any:
        import pandas as pd

        return pd.DataFrame(list(self.result.rows))


def _module(name: str, what: str) -> Any:
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as exc:
        if exc.name and name.startswith(exc.name):
            raise ConfigError(f"{what} needs {name}, which this installation of hiercon_mj does not have") from exc
        raise ConfigError(f"{what} needs {exc.name!r} ({exc}); install the `sweep` extra") from exc


def sweep(file: str | Path, *, out: str | Path | None = None, workers: int | None = None,
          scheduler: str | None = None, progress: bool = False, retry_failed: bool = False) -> SweepRun:
    """A sweep file (``hiercon sweep``): every point not yet in ``out`` (default ``runs/sweep-<name>``;
    reuse it to resume), on a process pool (``workers``; 0 = this process) or a Dask ``scheduler``."""
    mod = _module(SWEEP_MODULE, "hiercon_mj.api.sweep")
    defn = mod.load_sweep(file)
    out_dir = Path(out) if out is not None else Path("runs") / f"sweep-{defn.name}"
    res = mod.run_sweep(defn, out_dir, workers=workers, scheduler=scheduler, progress=progress,
                        retry_failed=retry_failed)
    return SweepRun(res)


def tune(file: str | Path, *, out: str | Path | None = None, workers: int | None = None,
         scheduler: str | None = None, progress: bool = False, **settings: Any) -> Any:
    """An Optuna study over a sweep file's parameters (``hiercon tune``), into ``out`` (default
    ``runs/tune-<name>``; reuse it to resume). ``settings`` override the file's ``[tune]`` section
    (``trials``, ``sampler``, ...). Returns the tuner's result object.

    Raises:
        ConfigError: this installation has no tuner (:data:`TUNE_MODULE`) or no Optuna.
    """
    study = _module(TUNE_MODULE, "hiercon_mj.api.tune")
    sweeps = _module(SWEEP_MODULE, "hiercon_mj.api.tune")
    defn = sweeps.load_sweep(file)
    tune_settings = _module(TUNE_SETTINGS_MODULE, "hiercon_mj.api.tune").tune_settings
    conf = tune_settings(defn.tune, source=str(file), **settings)
    out_dir = Path(out) if out is not None else Path("runs") / f"tune-{defn.name}"
    return study.run_tune(defn, out_dir, settings=conf, workers=workers, scheduler=scheduler, progress=progress)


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

    log = read_run(run_dir)
    knobs = resolve_preset(base)
    results = {}
    for robot in robots or log.robots:
        res = _calibrate(load_replay_data(log, robot), base=knobs, base_name=base, **options)
        if out is not None:
            write_calibration(res, Path(out) / robot, source=str(run_dir))
        results[robot] = res
    return results


def compare(run_dir: str | Path, *, out: str | Path | None = None, preset: str | None = None,
            faces: Sequence[str] = ("ideal", "nominal", "calibrated"), closed_loop: bool = True,
            segment_s: float | None = 2.0) -> Any:
    """The sim-to-real gap of a recorded run (``hiercon compare``): a
    :class:`~hiercon_mj.experiments.compare.Comparison`; report into ``out`` (default ``RUN_DIR/compare``)."""
    from hiercon_mj.experiments.compare import compare_run

    p = Path(run_dir)
    root = p.parent if p.suffix == ".mcap" else p
    return compare_run(root, Path(out) if out is not None else root / "compare", preset=preset, faces=faces,
                       closed_loop=closed_loop, segment_s=segment_s)


__all__ = ["Run", "SweepRun", "calibrate", "compare", "load_experiment", "plan", "run", "sweep", "tune"]
