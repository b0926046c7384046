"""``run_tune``: an Optuna study over a sweep file's parameters, run on the sweeps' executors.

Each trial is one parameter point; its seeds run one after another (so the pruner can stop a hopeless
trial after any seed), and up to ``workers`` trials run at once (ask-and-tell: only this process talks
to the study's SQLite file, the workers only run points). Runs go through the sweep's row store
(``OUT/rows.jsonl``, keyed by the same point hash as sweeps), so an interrupted study resumes without
re-running a finished seed, and a trial at a point that a run in this OUT already covered reuses it.

Output directory::

    OUT/
      study.db          the Optuna study (SQLite); running again resumes it
      rows.jsonl        one row per run (the sweep row store); results.parquet the same as a table
      trials.parquet    one row per trial: number, status (COMPLETE | PRUNED), value_m, worst_m, runs,
                        runs_before, feasible, param.<key> (types and units: sweep.units.TRIALS_COLUMNS)
      best.json         the best trial and its re-run on fresh seeds
      report.md         what ran, the best parameters, the fresh-seed re-run, the figure
      figures/history.png   objective per trial against runs used, best so far (and a sweep's, if given)
      runs/<hash>/      each run's directory
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna

from hiercon_mj.errors import ConfigError
from hiercon_mj.experiments.points import point_key, run_point
from hiercon_mj.experiments.sweep import (
    Parameter,
    SweepDefinition,
    TaskBuilder,
    read_rows,
)
from hiercon_mj.experiments.sweep.executors import drain, open_executor
from hiercon_mj.experiments.sweep.run import progress_bar
from hiercon_mj.experiments.sweep.table import append_row, json_safe, write_tables
from hiercon_mj.experiments.tune.objective import Score, score
from hiercon_mj.experiments.tune.settings import TuneSettings, tune_settings

STUDY_DB = "study.db"
TRIALS_NAME = "trials.parquet"
BEST_NAME = "best.json"
REPORT_NAME = "report.md"


@dataclasses.dataclass
class TuneResult:
    """What :func:`run_tune` did.

    Attributes:
        out_dir: the output directory; storage: the study's SQLite URL; study_name: its name.
        trials: one dict per finished trial (``number``, ``state`` "COMPLETE" | "PRUNED", ``value`` [m],
            ``params``, ``runs``, ``feasible``, ``worst`` [m], ``runs_before`` = runs used by the trials
            numbered before it), in trial order.
        best: the best complete trial (same keys) or None.
        fresh: the best trial's re-run on fresh seeds (``seeds``, ``value``, ``worst``, ``feasible``,
            ``per_margin``) or None.
        runs_used: runs (trial × seed) the finished trials used; ran: runs actually run in this call.
        interrupted: Ctrl-C stopped the call; wall_s: its wall time [s]; figures: name → PNG.
    """

    out_dir: Path
    storage: str
    study_name: str
    trials: list[dict[str, Any]]
    best: dict[str, Any] | None
    fresh: dict[str, Any] | None
    runs_used: int
    ran: int
    interrupted: bool
    wall_s: float
    figures: dict[str, Path]
    settings: TuneSettings


def _optuna() -> Any:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna


def resumed_seed(sampler_seed: int, trials_before: int) -> int:
    """The seed of a call's sampler: ``sampler_seed`` for a new study (``trials_before`` = 0), else a seed
    derived from (``sampler_seed``, ``trials_before``) — the first 4 bytes, little-endian, of
    SHA-256 of ``"<sampler_seed>:<trials_before>"`` — so a resumed study does not draw its first call's
    parameters again, and the same resume is reproducible.
    """
    if trials_before == 0:
        return int(sampler_seed)
    digest = hashlib.sha256(f"{int(sampler_seed)}:{int(trials_before)}".encode()).digest()
    return int.from_bytes(digest[:4], "little")


def make_sampler(settings: TuneSettings, trials_before: int = 0) -> Any:
    """The Optuna sampler named by ``settings.sampler``, seeded with :func:`resumed_seed`.

    ``trials_before``: trials (any state) the study already holds. A seeded sampler restarts its random
    stream at every call, so a resumed study would repeat its first trials' parameters; the seed is derived
    from the trials before instead. QMC keeps ``sampler_seed``: its scramble must stay the same, and Optuna
    continues its sequence from the study's trial count.
    """
    optuna = _optuna()
    s = settings.sampler
    seed = settings.sampler_seed if s == "qmc" else resumed_seed(settings.sampler_seed, trials_before)
    if s == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=settings.startup_trials)
    if s == "random":
        return optuna.samplers.RandomSampler(seed=seed)
    if s == "cmaes":
        return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=settings.startup_trials)
    if s == "gp":
        return optuna.samplers.GPSampler(seed=seed, n_startup_trials=settings.startup_trials)
    return optuna.samplers.QMCSampler(seed=seed)


def make_pruner(settings: TuneSettings) -> Any:
    """The pruner named by ``settings.pruner``."""
    optuna = _optuna()
    if settings.pruner == "median":
        return optuna.pruners.MedianPruner(n_startup_trials=settings.startup_trials, n_warmup_steps=0)
    if settings.pruner == "none":
        return optuna.pruners.NopPruner()
    return HopelessPruner()


class HopelessPruner(optuna.pruners.BasePruner):
    """Prunes a trial whose reported value is already below the best complete trial's (maximisation).

    Exact for the tuning objective (:mod:`hiercon_mj.experiments.tune.objective`): a trial's value can only
    fall as seeds are added, so a pruned trial could never have become the best.
    """

    def prune(self, study: Any, trial: Any) -> bool:
        step = trial.last_step
        if step is None:
            return False
        done = [t.value for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
                if t.value is not None]
        return bool(done) and trial.intermediate_values[step] < max(done)


def _distributions(defn: SweepDefinition) -> dict[str, tuple[Parameter, Any]]:
    optuna = _optuna()
    d = optuna.distributions
    out: dict[str, tuple[Parameter, Any]] = {}
    for p in defn.parameters:
        if p.values is not None:
            choices = tuple(v if isinstance(v, bool | int | float | str) else json.dumps(v) for v in p.values)
            out[p.key] = (p, d.CategoricalDistribution(choices))
        elif p.integer:
            out[p.key] = (p, d.IntDistribution(int(math.ceil(p.low)), int(math.floor(p.high)), log=p.scale == "log"))
        else:
            out[p.key] = (p, d.FloatDistribution(float(p.low), float(p.high), log=p.scale == "log"))
    return out


def _decode(p: Parameter, v: Any) -> Any:
    """A suggested value as the sweep would use it (JSON-text categories back to lists, floats rounded)."""
    if p.values is not None:
        for orig in p.values:
            if (orig if isinstance(orig, bool | int | float | str) else json.dumps(orig)) == v:
                return orig
        return v
    if p.integer:
        return int(v)
    return float(f"{float(v):.12g}")


@dataclasses.dataclass
class _Active:
    trial: Any
    params: dict[str, Any]
    seeds: list[int]
    rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    future: Any = None


def _space_key(builder: TaskBuilder, defn: SweepDefinition, settings: TuneSettings) -> str:
    space = {"context": builder.context, "seeds": list(defn.seeds),
             "parameters": [json_safe(dataclasses.asdict(p)) for p in defn.parameters],
             "margins": list(settings.margins), "require_spec": settings.require_spec,
             "penalty": settings.infeasible_penalty}
    return point_key({}, 0, context=space)


def run_tune(
    defn: SweepDefinition,
    out_dir: str | Path,
    *,
    settings: TuneSettings | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    rerun_best: bool = True,
    figures: bool = True,
    against: Sequence[Mapping[str, Any]] | None = None,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
) -> TuneResult:
    """Run (or resume) the Optuna study of ``defn`` into ``out_dir``.

    Args:
        settings: the search (default: the file's ``[tune]`` section).
        workers / scheduler: as :func:`~hiercon_mj.experiments.sweep.run_sweep` (pool size, 0 = this
            process, or a Dask scheduler address).
        rerun_best: re-run the best trial on ``settings.fresh(defn.seeds)``.
        against: rows of a sweep over the same file, drawn into the history figure for comparison.
        on_trial: called with each trial's dict as it finishes.

    Ctrl-C: no further run starts, running ones finish and are stored, unfinished trials are marked
    failed and queued again, so the next call resumes them (their finished seeds are reused). Each call
    seeds its sampler with :func:`resumed_seed` (``sampler_seed``, trials already in the study): a resumed
    study draws new parameters instead of its first call's again (3 trials then 7 more are reproducible, but
    not the same 10 trials as one call of 10).

    Raises:
        ConfigError: a wheel-step sweep, a bad ``[tune]`` section, an OUT holding a different study, or
            missing Optuna.
    """
    optuna = _optuna()
    TrialState = optuna.trial.TrialState
    if defn.kind != "run":
        raise ConfigError(f"`hiercon tune` needs a sweep of kind 'run' (contract margins), got {defn.kind!r}")
    settings = settings or tune_settings(defn.tune, source=defn.name)
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    builder = TaskBuilder(defn, out)
    space = _space_key(builder, defn, settings)
    storage = f"sqlite:///{(out / STUDY_DB).resolve().as_posix()}"
    study = optuna.create_study(storage=storage, study_name=defn.name, direction="maximize",
                                sampler=make_sampler(settings), pruner=make_pruner(settings), load_if_exists=True)
    # a resumed study: a fresh random stream (a sampler seeded as in the first call would repeat its trials)
    study.sampler = make_sampler(settings, trials_before=len(study.get_trials(deepcopy=False)))
    if study.user_attrs.get("space", space) != space:
        raise ConfigError(f"{str(out)!r} holds a study of {defn.name!r} with a different base, seeds, parameters "
                          "or objective; use another --out")
    study.set_user_attr("space", space)
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING, TrialState.WAITING)):
        if t.state == TrialState.RUNNING:  # an earlier call was stopped: queue the point again
            study.tell(t.number, state=TrialState.FAIL)
            study.enqueue_trial(t.params)
    dists = _distributions(defn)
    stored = {r["point"]: r for r in read_rows(out) if "point" in r and r.get("status") in ("ok", "error")}

    def finished_trials() -> list[Any]:
        return study.get_trials(deepcopy=False, states=(TrialState.COMPLETE, TrialState.PRUNED))

    n_done = len(finished_trials())
    runs_used = sum(int(t.user_attrs.get("runs", 0)) for t in finished_trials())
    ran = 0
    active: dict[int, _Active] = {}
    bar = progress_bar(settings.trials, n_done, progress, defn.name, what="tune", unit="trial")

    def committed() -> int:  # runs used, plus every seed the running trials may still use
        return runs_used + sum(len(a.seeds) for a in active.values())

    def finish(a: _Active, sc: Score, state: Any) -> None:
        nonlocal n_done, runs_used
        attrs = {"runs": len(a.rows), "feasible": sc.feasible, "worst": sc.worst, "failed": sc.failed,
                 "unsatisfied": sc.unsatisfied, "points": [r["point"] for r in a.rows]}
        for k, v in attrs.items():
            a.trial.set_user_attr(k, v)
        study.tell(a.trial, sc.value if state == TrialState.COMPLETE else None, state=state)
        del active[a.trial.number]
        n_done += 1
        runs_used += len(a.rows)
        bar.update(1)
        if on_trial is not None:
            on_trial({"number": a.trial.number, "state": state.name, "value": sc.value, "params": a.params,
                      **attrs})

    def seed_done(a: _Active, row: dict[str, Any]) -> None:
        a.rows.append(row)
        sc = score(a.rows, settings)
        a.trial.report(sc.value, step=len(a.rows) - 1)
        if len(a.rows) == len(a.seeds):
            finish(a, sc, TrialState.COMPLETE)
        elif a.trial.should_prune():
            finish(a, sc, TrialState.PRUNED)
        else:
            advance(a)

    def advance(a: _Active) -> None:
        nonlocal ran
        task = builder.task(a.params, a.seeds[len(a.rows)])
        if task.key in stored:  # run before (an interrupted trial, or a sweep into this OUT)
            seed_done(a, stored[task.key])
            return
        a.future = ex.submit(run_point, task.payload)
        ran += 1

    def start_trial() -> None:
        trial = study.ask(fixed_distributions={k: dist for k, (_p, dist) in dists.items()})
        params = {k: _decode(p, trial.params[k]) for k, (p, _d) in dists.items()}
        try:
            builder.validate(params)
        except ConfigError:
            study.tell(trial, state=TrialState.FAIL)  # not queued again: the point itself is invalid
            raise
        a = _Active(trial, params, list(defn.seeds))
        active[trial.number] = a
        advance(a)

    stopping = False
    try:
        with open_executor(workers, scheduler, settings.trials) as ex:
            while True:
                try:
                    while (not stopping and n_done + len(active) < settings.trials
                           and sum(a.future is not None for a in active.values()) < ex.capacity
                           and (settings.runs is None or committed() + len(defn.seeds) <= settings.runs)):
                        start_trial()
                    flying = [a for a in active.values() if a.future is not None]
                    if not flying:
                        break
                    done = ex.wait([a.future for a in flying], timeout=0.25)
                    for a in flying:
                        if a.future in done:
                            row = a.future.result()
                            a.future = None
                            if row.get("status") == "interrupted":
                                raise KeyboardInterrupt
                            append_row(out, row)
                            stored[row["point"]] = row
                            if not stopping:
                                seed_done(a, row)
                except KeyboardInterrupt:
                    if stopping:
                        ex.abandon([a.future for a in active.values() if a.future is not None])
                        break
                    stopping = True
                    print("hiercon tune: Ctrl-C: nothing more starts; finishing the running points "
                          "(Ctrl-C again to abandon them)", flush=True)
    finally:
        bar.close()
        for a in list(active.values()):  # unfinished trials: failed now, queued for the next call
            study.tell(a.trial, state=TrialState.FAIL)
            study.enqueue_trial({k: a.trial.params[k] for k in dists})
    interrupted = stopping or bool(active)

    trials = trial_records(study, defn)
    best = max((t for t in trials if t["state"] == "COMPLETE"), key=lambda t: t["value"], default=None)
    fresh = None
    if rerun_best and best is not None and not interrupted:
        fresh = _rerun(defn, builder, best["params"], settings, out, stored, workers, scheduler)
    rows = list(stored.values())
    write_tables(rows, out, dataclasses.replace(defn, table="parquet"), metadata={"study": defn.name})
    _write_trials(trials, defn, out / TRIALS_NAME)
    figs: dict[str, Path] = {}
    if figures and trials:
        from hiercon_mj.experiments.tune.figures import history_figure

        figs["history"] = history_figure(trials, out / "figures" / "history.png", settings=settings,
                                         against=score_sweep(against, defn, settings) if against else None,
                                         title=f"{defn.name}: Optuna {settings.sampler}, pruner {settings.pruner}"
                                         + (" vs a sweep of the same file" if against else "")
                                         + f"; seeds {list(defn.seeds)}")
    result = TuneResult(out, storage, defn.name, trials, best, fresh, sum(t["runs"] for t in trials), ran,
                        interrupted, time.perf_counter() - t0, figs, settings)
    (out / BEST_NAME).write_text(json.dumps(json_safe({"best": best, "fresh": fresh}), indent=2), encoding="utf-8")
    from hiercon_mj.experiments.tune.report import write_report

    write_report(out / REPORT_NAME, defn, result)
    return result


def _rerun(defn: SweepDefinition, builder: TaskBuilder, params: Mapping[str, Any], settings: TuneSettings,
           out: Path, stored: dict[str, dict[str, Any]], workers: int | None,
           scheduler: str | None) -> dict[str, Any]:
    seeds = settings.fresh(defn.seeds)
    tasks = builder.tasks(params, seeds)
    rows: dict[str, dict[str, Any]] = {t.key: stored[t.key] for t in tasks if t.key in stored}

    def keep(row: dict[str, Any]) -> None:
        if row.get("status") == "interrupted":
            raise KeyboardInterrupt
        append_row(out, row)
        stored[row["point"]] = row
        rows[row["point"]] = row

    todo = [t.payload for t in tasks if t.key not in rows]
    if todo:
        with open_executor(workers, scheduler, len(todo)) as ex:
            drain(ex, run_point, todo, keep)
    got = [rows[t.key] for t in tasks if t.key in rows]
    if not got:
        return {"seeds": list(seeds), "value": None, "worst": None, "feasible": False, "per_margin": {}, "runs": 0}
    sc = score(got, settings)
    return {"seeds": list(seeds), "value": sc.value, "worst": sc.worst, "feasible": sc.feasible,
            "per_margin": sc.per_margin, "runs": sc.runs, "unsatisfied": sc.unsatisfied, "failed": sc.failed}


def trial_records(study: Any, defn: SweepDefinition) -> list[dict[str, Any]]:
    """The finished (complete or pruned) trials of ``study`` as dicts, with cumulative runs (see TuneResult);
    ``params`` as the sweep file writes them (categories decoded)."""
    dists = _distributions(defn)
    states = (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.PRUNED)
    out, before = [], 0
    for t in sorted(study.get_trials(deepcopy=False, states=states), key=lambda t: t.number):
        value = t.value if t.value is not None else (
            t.intermediate_values[t.last_step] if t.last_step is not None else None)
        runs = int(t.user_attrs.get("runs", 0))
        params = {k: _decode(p, t.params[k]) for k, (p, _d) in dists.items() if k in t.params}
        out.append({"number": t.number, "state": t.state.name, "value": value, "params": params,
                    "runs": runs, "runs_before": before, "feasible": bool(t.user_attrs.get("feasible")),
                    "worst": t.user_attrs.get("worst")})
        before += runs
    return out


def score_sweep(rows: Sequence[Mapping[str, Any]], defn: SweepDefinition,
                settings: TuneSettings) -> list[dict[str, Any]]:
    """A sweep's points scored with the tuning objective, as history entries (``number`` = point index,
    ``runs``, ``runs_before``, ``value``, ``feasible``, ``params``), in the sweep's order."""
    from hiercon_mj.experiments.tune.objective import score_points

    out, before = [], 0
    for i, (params, sc) in enumerate(score_points(rows, defn.keys, settings)):
        out.append({"number": i, "state": "COMPLETE", "value": sc.value, "params": params, "runs": sc.runs,
                    "runs_before": before, "feasible": sc.feasible, "worst": sc.worst})
        before += sc.runs
    return out


def best_so_far(history: Sequence[Mapping[str, Any]]) -> list[tuple[int, float]]:
    """(runs used, best complete value so far [m]) after each entry of a history, in order."""
    best, out = -math.inf, []
    for h in history:
        if h["state"] == "COMPLETE" and h["value"] is not None:
            best = max(best, float(h["value"]))
        out.append((int(h["runs_before"]) + int(h["runs"]), best))
    return out


def trials_frame(trials: Sequence[Mapping[str, Any]], defn: SweepDefinition) -> Any:
    """The trials as a pandas DataFrame, one row per finished trial, with ``trials.parquet``'s columns and
    dtypes; units in ``df.attrs["units"]``."""

    table = _trials_table(trials, defn)
    df = table.to_pandas()
    df.attrs["units"] = json.loads(table.schema.metadata[b"hiercon.units"])
    return df


def _trials_table(trials: Sequence[Mapping[str, Any]], defn: SweepDefinition) -> Any:
    from hiercon_mj.experiments.sweep.table import parameter_columns, rows_table
    from hiercon_mj.experiments.sweep.units import TRIALS_COLUMNS

    rows = [{"number": t["number"], "status": t["state"], "value_m": t["value"], "worst_m": t["worst"],
             "runs": t["runs"], "runs_before": t["runs_before"], "feasible": t["feasible"],
             **{f"param.{k}": v for k, v in t["params"].items()}} for t in trials]
    columns = [*TRIALS_COLUMNS, *(f"param.{k}" for k in defn.keys)]
    return rows_table(rows, params=parameter_columns(defn), own=TRIALS_COLUMNS, columns=columns,
                      metadata={"what": "trials"})


def _write_trials(trials: Sequence[Mapping[str, Any]], defn: SweepDefinition, path: Path) -> None:
    import pyarrow.parquet as pq

    tmp = Path(str(path) + ".tmp")
    pq.write_table(_trials_table(trials, defn), tmp)
    tmp.replace(path)
