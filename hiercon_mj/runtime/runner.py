"""One experiment run, end to end: run directory, config, log, the hierarchy, summary, figures, report.

:func:`run_experiment` is what ``hiercon run`` and ``hiercon demo`` call; the run directory layout and the
log format are in :mod:`hiercon_mj.runtime.log`, the summary keys in :mod:`hiercon_mj.runtime.summary`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hiercon_mj.config import toml_dumps
from hiercon_mj.drivers.base import Driver
from hiercon_mj.experiment import Experiment
from hiercon_mj.runtime.hierarchy import Hierarchy, Outcome
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter
from hiercon_mj.runtime.rundir import INCOMPLETE_VERDICTS, AtomicRunDir, Committed, deferred_sigint
from hiercon_mj.runtime.setup import Components, build_components, make_driver
from hiercon_mj.runtime.summary import build_summary

#: ``(outcome, components, directory) -> {figure name: path}``: draws a run's report figures.
FigureWriter = Callable[[Any, Any, Path], dict[str, Path]]


@dataclasses.dataclass
class RunResult:
    """What :func:`run_experiment` returns: the run directory, the summary object and the raw outcome."""

    run_dir: Path | None
    summary: dict[str, Any]
    outcome: Outcome
    components: Components
    verdicts: dict[str, Any]
    #: where the run directory went and what happened to a previous run at ``out_dir`` (None: no directory)
    committed: Committed | None = None


def with_run_options(exp: Experiment, *, driver: str | None = None, laps: int | None = None,
                     duration: float | None = None, seed: int | None = None) -> Experiment:
    """``exp`` with the CLI's run choices applied (``--laps`` and ``--duration`` exclude each other:
    giving one clears the other)."""
    run = exp.run
    changes: dict[str, Any] = {}
    if driver is not None:
        changes["driver"] = driver
    if laps is not None:
        changes.update(laps=laps, duration=None)
    if duration is not None:
        changes.update(duration=duration, laps=None)
    if seed is not None:
        changes["seed"] = seed
    return exp.replace(run=dataclasses.replace(run, **changes)) if changes else exp


#: ``progress(t, t_goal)``: driver time [s] reached, and the driver time [s] the run is expected to end at
#: (``run.duration``, or estimated from the plan's progress in laps; None while unknown).
ProgressFn = Callable[[float, float | None], None]


def run_experiment(
    exp: Experiment,
    *,
    out_dir: str | Path | None,
    components: Components | None = None,
    driver: Driver | None = None,
    events: Sequence[tuple[float, Callable[[Hierarchy], None]]] = (),
    log_wrapper: Callable[[RunLogWriter], Any] | None = None,
    status: Callable[[str], None] | None = None,
    progress: ProgressFn | None = None,
    figures: FigureWriter | bool | None = None,
    base_dir: str | Path | None = None,
    overwrite: bool = False,
    timer: Any = None,
    on_commit: Callable[[Committed, bool], None] | None = None,
) -> RunResult:
    """Run ``exp`` on the driver ``exp.run.driver`` and write its run directory ``out_dir``.

    ``out_dir = None`` runs without writing anything (no log, no files) — benchmarks and quick checks.
    ``components`` (built once, e.g. for a sweep or a benchmark) and ``driver`` (e.g. the lab driver; it is
    closed at the end) replace the ones built from ``exp``; ``log_wrapper(writer)`` may wrap the log writer
    (a live view's tee); ``events`` are passed to :class:`Hierarchy`; ``status(line)`` gets the loop's
    status lines and ``progress(t, t_goal)`` is called with them (every ``run.status_period`` wall seconds).
    ``figures`` draws the report's figures: a writer ``(outcome, components, directory) -> {name: path}``,
    e.g. :func:`hiercon_mj.viz.figures.write_figures` (the runtime does not import the viz layer above it);
    ``None`` or ``False``: no figures. ``timer``: a :class:`~hiercon_mj.runtime.timing.LoopTimer` that splits
    the loop's wall time into stages (``hiercon bench fullstack``; default none, nothing timed).
    ``on_commit(committed, figures_missing)`` is called once the run directory is at its final place, even
    when a ``KeyboardInterrupt`` is raised after (``figures_missing``: some report figures were skipped).

    The run directory is atomic (:mod:`hiercon_mj.runtime.rundir`): it is written under a hidden
    temporary name and renamed to ``out_dir`` once its summary is written, so ``out_dir`` holds a
    finished run or nothing; an interrupted or faulted run never replaces a complete one (it is kept
    beside it, see :meth:`~hiercon_mj.runtime.rundir.AtomicRunDir.commit`). A Ctrl-C before the loop
    starts leaves nothing (the ``KeyboardInterrupt`` is re-raised); during the loop it ends the run with
    verdict ``"interrupted"``; while the summary is written it is held back until the summary is on
    disk; during the figures it skips the remaining figures, the run directory is completed and the
    ``KeyboardInterrupt`` re-raised. After any other
    exception in the loop the summary is still written (verdict ``"error"``) and the exception re-raised.
    With a run directory the log also carries the Foxglove topics (``run.foxglove``;
    :mod:`hiercon_mj.runtime.foxglove`) and the run writes its sample tables (``run.tables``;
    :mod:`hiercon_mj.runtime.tables`) before its summary.

    Raises:
        ConfigError: ``out_dir`` already holds a run (and not ``overwrite``), or is not a run directory.
        ConfigError, RateError, PlanningError, ...: from building the layers and the driver (before
            anything is written and anything runs).
    """
    if figures is True or (figures and not callable(figures)):
        raise TypeError("`figures` must be a figure writer (e.g. hiercon_mj.viz.figures.write_figures) or None, "
                        f"got {figures!r}")
    wall0 = time.perf_counter()
    atomic = AtomicRunDir(Path(out_dir), overwrite=overwrite) if out_dir is not None else None
    comps = components or build_components(exp, base_dir=base_dir)
    driver = driver if driver is not None else make_driver(exp, comps.workspace, exp.run.driver)
    rd: RunDirectory | None = None
    log: Any = None
    extra: list[Any] = []
    tables: Any = None
    try:
        if atomic is not None:
            rd = atomic.create()
            rd.config.write_text(toml_dumps(exp.to_dict()), encoding="utf-8")
            log = RunLogWriter(rd.log, flush_period_s=exp.run.log_flush_period)
            if exp.run.foxglove:
                from hiercon_mj.runtime.foxglove import FoxgloveObserver

                extra.append(FoxgloveObserver(log))
            if exp.run.tables != "none":
                from hiercon_mj.runtime.tables import SampleRecorder

                tables = SampleRecorder()
                extra.append(tables)
            if log_wrapper is not None:
                log = log_wrapper(log)
        hierarchy = Hierarchy(exp, comps, driver, log=log, events=events, observers=extra, timer=timer,
                              status=_with_progress(status, progress, exp, driver, lambda: hierarchy))
    except BaseException:  # nothing has run yet: leave nothing behind
        with deferred_sigint():
            driver.close()
            if log is not None:
                log.close()
            if atomic is not None:
                atomic.discard()
        raise
    error: BaseException | None = None
    outcome: Outcome | None = None
    try:
        outcome = hierarchy.run()
    except BaseException as exc:  # the hierarchy has stopped the robots and logged the end; keep going
        error = exc
    with deferred_sigint("hiercon: finishing the run directory (log, summary); a moment", reraise=False) as held:
        try:
            driver.close()
        except Exception as exc:  # a failing close must not lose the run's summary
            error = error or exc
        if outcome is None and isinstance(error, KeyboardInterrupt):
            # Ctrl-C at the very start of the loop, before the hierarchy's own handler: an interrupted run.
            outcome = dataclasses.replace(hierarchy.partial_outcome("interrupted before the loop started"),
                                          verdict="interrupted")
            error = None
        if outcome is None:
            outcome = hierarchy.partial_outcome(f"{type(error).__name__}: {error}")
        try:
            summary, verdicts = build_summary(outcome, comps, driver_name=exp.run.driver,
                                              wall_total_s=time.perf_counter() - wall0)
            if log is not None:
                write_contract_events(log, verdicts, outcome.t_end)
        finally:
            if log is not None:
                log.close()
        if rd is not None:
            if tables is not None:
                from hiercon_mj.runtime.tables import write_tables

                try:
                    write_tables(rd.root, tables.columns(), exp.run.tables)
                except Exception as exc:  # after a failed run, the run's own error is the one to raise
                    if error is None:
                        raise
                    print(f"hiercon: sample tables not written: {type(exc).__name__}: {exc}", file=sys.stderr)
            rd.summary.write_text(json.dumps(summary, indent=2, default=_json_default), encoding="utf-8")
    late: BaseException | None = KeyboardInterrupt() if held else None  # raised once the directory is done
    committed: Committed | None = None
    if rd is not None and atomic is not None:
        fig_paths: dict[str, Path] = {}
        figures_missing = bool(figures) and late is not None
        if figures and late is None:
            try:
                fig_paths = figures(outcome, comps, rd.figures)
            except BaseException as exc:  # Ctrl-C or a figure bug: skip the figures, still complete the directory
                late = exc
                figures_missing = True
                fig_paths = {p.stem: p for p in sorted(rd.figures.glob("*.png"))}
        with deferred_sigint():
            from hiercon_mj.runtime.report import write_report

            write_report(rd.report, summary, fig_paths, rd.root)
            committed = atomic.commit(complete=outcome.verdict not in INCOMPLETE_VERDICTS)
            rd = RunDirectory(committed.path)
            if on_commit is not None:
                on_commit(committed, figures_missing)
    if error is not None:
        raise error
    if late is not None:
        raise late
    return RunResult(rd.root if rd else None, summary, outcome, comps, verdicts, committed)


def _with_progress(status: Callable[[str], None] | None, progress: ProgressFn | None, exp: Experiment,
                   driver: Driver, hierarchy: Callable[[], Hierarchy]) -> Callable[[str], None] | None:
    """The ``status`` callback for :class:`Hierarchy`: ``status(line)``, then ``progress(t, t_goal)``."""
    if progress is None:
        return status

    def both(line: str) -> None:
        if status is not None:
            status(line)
        t = float(driver.time)
        progress(t, expected_end(exp, hierarchy(), t))

    return both


def expected_end(exp: Experiment, hierarchy: Any, t: float) -> float | None:
    """The driver time [s] at which the run is expected to end: ``run.duration``, else (laps) ``t`` divided
    by the fraction of the plan's moves done so far (prefix once, then ``run.laps`` suffix cycles), else
    None (no estimate yet). Never beyond ``run.max_time``."""
    run = exp.run
    if run.duration is not None:
        return min(float(run.duration), run.max_time)
    top = getattr(hierarchy, "top", None)  # the top layer holds the plan executor
    ex = getattr(top, "executor", None) if top is not None else getattr(hierarchy, "executor", None)
    prefix, suffix = len(getattr(ex, "prefix", ()) or ()), len(getattr(ex, "suffix", ()) or ())
    if run.laps is None or ex is None or suffix == 0:
        return None
    laps_done = int(getattr(hierarchy, "laps", getattr(hierarchy, "executor_laps", 0)))
    index = int(getattr(ex, "index", 0))
    done = (prefix + laps_done * suffix + max(index - prefix, 0)) if (laps_done or index >= prefix) else index
    total = prefix + run.laps * suffix
    if done <= 0 or t <= 0:
        return None
    return min(t * total / done, run.max_time) if done < total else t


def write_contract_events(log: Any, verdicts: dict[str, Any], t_end: float) -> None:
    """``/contracts``: for each contract and assumption, a ``"violation"`` message at its first violation
    (if any) and a ``"verdict"`` message at ``t_end``. The monitors run vectorised over the whole recorded
    signal when the run ends, so these messages are written last (their ``log_time`` is the event time)."""
    for name, v in verdicts.items():
        if v.first_violation_s is not None:
            log.write("/contracts", v.first_violation_s, {"contract": name, "robot": None, "event": "violation",
                                                          "margin": v.margin, "detail": v.detail})
        log.write("/contracts", t_end, {"contract": name, "robot": None, "event": "verdict" if v.holds else
                                        "violated", "margin": v.margin, "detail": v.detail})


def _json_default(x: Any) -> Any:
    import numpy as np

    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, set | frozenset | tuple):
        return list(x)
    return str(x)
