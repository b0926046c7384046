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

from hiercon_mj.drivers.base import Driver
from hiercon_mj.experiments.config import Experiment
from hiercon_mj.runtime.hierarchy import Hierarchy, Outcome
from hiercon_mj.runtime.log import RunDirectory, RunLogWriter, toml_dumps
from hiercon_mj.runtime.setup import Components, build_components, make_driver
from hiercon_mj.runtime.summary import build_summary


@dataclasses.dataclass
class RunResult:
    """What :func:`run_experiment` returns: the run directory, the summary object and the raw outcome."""

    run_dir: Path | None
    summary: dict[str, Any]
    outcome: Outcome
    components: Components
    verdicts: dict[str, Any]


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


def run_experiment(
    exp: Experiment,
    *,
    out_dir: str | Path | None,
    components: Components | None = None,
    driver: Driver | None = None,
    events: Sequence[tuple[float, Callable[[Hierarchy], None]]] = (),
    log_wrapper: Callable[[RunLogWriter], Any] | None = None,
    status: Callable[[str], None] | None = None,
    figures: bool = True,
    base_dir: str | Path | None = None,
) -> RunResult:
    """Run ``exp`` on the driver ``exp.run.driver`` and write its run directory ``out_dir``.

    ``out_dir = None`` runs without writing anything (no log, no files) — benchmarks and quick checks.
    ``components`` (built once, e.g. for a sweep or a benchmark) and ``driver`` (e.g. the lab driver; it is
    closed at the end) replace the ones built from ``exp``; ``log_wrapper(writer)`` may wrap the log writer
    (a live view's tee); ``events`` are passed to :class:`Hierarchy`.
    With a run directory the log also carries the Foxglove topics (``run.foxglove``;
    :mod:`hiercon_mj.runtime.foxglove`) and the run ends by writing the sample tables (``run.tables``;
    :mod:`hiercon_mj.runtime.tables`). The log is closed properly on every exit (normal end, Ctrl-C,
    exception); after an exception the summary is still written (verdict ``"error"``) and the exception
    re-raised.

    Raises:
        ConfigError: ``out_dir`` already holds a log.
        ConfigError, RateError, PlanningError, ...: from building the layers and the driver (before the
            run directory is created and anything runs).
    """
    wall0 = time.perf_counter()
    if out_dir is not None and RunDirectory(Path(out_dir)).log.exists():
        RunDirectory(Path(out_dir)).create()  # raises: never overwrite a run
    comps = components or build_components(exp, base_dir=base_dir)
    driver = driver if driver is not None else make_driver(exp, comps.workspace, exp.run.driver)
    try:
        rd = RunDirectory(Path(out_dir)).create() if out_dir is not None else None
    except BaseException:
        driver.close()
        raise
    if rd is not None:
        rd.config.write_text(toml_dumps(exp.to_dict()), encoding="utf-8")
    log: Any = RunLogWriter(rd.log, flush_period_s=exp.run.log_flush_period) if rd is not None else None
    extra: list[Any] = []
    if log is not None and exp.run.foxglove:
        from hiercon_mj.runtime.foxglove import FoxgloveObserver

        extra.append(FoxgloveObserver(log))
    tables = None
    if rd is not None and exp.run.tables != "none":
        from hiercon_mj.runtime.tables import SampleRecorder

        tables = SampleRecorder()
        extra.append(tables)
    if log is not None and log_wrapper is not None:
        log = log_wrapper(log)
    hierarchy = Hierarchy(exp, comps, driver, log=log, events=events, status=status, observers=extra)
    error: BaseException | None = None
    outcome: Outcome | None = None
    try:
        try:
            outcome = hierarchy.run()
        except BaseException as exc:  # the hierarchy has stopped the robots and logged the end; keep going
            error = exc
        finally:
            driver.close()
        if outcome is None:
            outcome = hierarchy.partial_outcome(f"{type(error).__name__}: {error}")
        summary, verdicts = build_summary(outcome, comps, driver_name=exp.run.driver,
                                          wall_total_s=time.perf_counter() - wall0)
        if log is not None:
            write_contract_events(log, verdicts, outcome.t_end)
    finally:
        if log is not None:
            log.close()
    if rd is not None:
        rd.summary.write_text(json.dumps(summary, indent=2, default=_json_default), encoding="utf-8")
        if tables is not None:
            from hiercon_mj.runtime.tables import write_tables

            try:
                write_tables(rd.root, tables.columns(), exp.run.tables)
            except Exception as exc:  # after a failed run, the run's own error is the one to raise
                if error is None:
                    raise
                print(f"hiercon: sample tables not written: {type(exc).__name__}: {exc}", file=sys.stderr)
        fig_paths: dict[str, Path] = {}
        if figures:
            from hiercon_mj.viz.figures import write_figures

            fig_paths = write_figures(outcome, comps, rd.figures)
        from hiercon_mj.runtime.report import write_report

        write_report(rd.report, summary, fig_paths, rd.root)
    if error is not None:
        raise error
    return RunResult(rd.root if rd else None, summary, outcome, comps, verdicts)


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
