"""Running a sweep: every point not yet stored, on the chosen executor, then the table, figures, report."""

from __future__ import annotations

import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hiercon_mj.experiments.points import canonical, run_point
from hiercon_mj.experiments.sweep.executors import drain, open_executor
from hiercon_mj.experiments.sweep.report import write_report
from hiercon_mj.experiments.sweep.spec import SweepDefinition
from hiercon_mj.experiments.sweep.table import (
    BEST_NAME,
    REPORT_NAME,
    SWEEP_JSON,
    append_row,
    best_configurations,
    json_safe,
    read_rows,
    write_tables,
)
from hiercon_mj.experiments.sweep.tasks import SweepTask, plan_tasks


@dataclasses.dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        out_dir: the output directory.
        rows: every row of the sweep (old and new), in task order.
        ran: hashes of the points run in this call.
        skipped: hashes of the points found finished (resumed).
        interrupted: the call was stopped (Ctrl-C) before every point ran.
        best: the ranked configurations (:func:`~hiercon_mj.experiments.sweep.table.best_configurations`).
        figures: figure name → PNG path.
        wall_s: wall time of this call [s].
        table: the results table (``results.parquet``, or ``results.csv`` with ``table = "csv"``).
        left: points not run because of ``max_runs`` (the next call runs them).
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    ran: list[str]
    skipped: list[str]
    interrupted: bool
    best: list[dict[str, Any]]
    figures: dict[str, Path]
    wall_s: float
    table: Path
    left: int = 0


def sweep_info(defn: SweepDefinition, n_points: int) -> dict[str, Any]:
    """The content of ``sweep.json`` (``base`` is null for wheel-step sweeps)."""
    return {"name": defn.name, "kind": defn.kind, "base": None if defn.base is None else str(defn.base),
            "mode": defn.mode, "keys": defn.keys, "seeds": list(defn.seeds), "fixed": canonical(dict(defn.fixed)),
            "objective": defn.objective, "maximize": defn.maximize, "points": n_points}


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
    max_runs: int | None = None,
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
        figures: draw the sweep's figures.
        max_runs: run at most this many of the points not yet done (in task order; the rest are left for a
            later call, :attr:`SweepResult.left`); None: all of them.

    Ctrl-C: no further point starts, the running ones finish and are stored (a second Ctrl-C abandons
    them), the table is written and the call returns with ``interrupted=True``; the next call resumes.
    The local pool starts its workers with ``spawn`` (clean interpreters: no inherited MuJoCo/CasADi
    threads), so a script calling this must guard its entry point with ``if __name__ == "__main__":``.

    Raises:
        ConfigError: a bad sweep (before anything runs); ValueError: a bad ``workers`` or ``max_runs``.
    """
    if max_runs is not None and (not isinstance(max_runs, int) or isinstance(max_runs, bool) or max_runs < 1):
        raise ValueError(f"`max_runs` must be an integer >= 1, got {max_runs!r}")
    if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 0):
        raise ValueError(f"`workers` must be an integer >= 0, got {workers!r}")
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = plan_tasks(defn, out)
    stored = {r["point"]: r for r in read_rows(out) if "point" in r and r.get("status") in ("ok", "error")}
    if retry_failed:
        stored = {k: r for k, r in stored.items() if r.get("status") == "ok"}
    todo = [t for t in tasks if t.key not in stored]
    left = max(len(todo) - max_runs, 0) if max_runs is not None else 0
    todo = todo[:len(todo) - left]
    skipped = [t.key for t in tasks if t.key in stored]
    info = sweep_info(defn, len(tasks))
    (out / SWEEP_JSON).write_text(json.dumps(info, indent=2), encoding="utf-8")

    new_rows: dict[str, dict[str, Any]] = {}
    ran: list[str] = []

    def store(row: dict[str, Any]) -> None:
        if row.get("status") == "interrupted":
            raise KeyboardInterrupt  # the run itself saw the Ctrl-C: keep the row out, stop like the user asked
        append_row(out, row)
        new_rows[row["point"]] = row
        ran.append(row["point"])
        write_tables(_ordered(tasks, {**stored, **new_rows}), out, defn, metadata=info)
        bar.update(1)
        if on_row is not None:
            on_row(row)

    bar = progress_bar(len(tasks), len(skipped), progress, defn.name)
    stopped = False
    try:
        if todo and defn.kind == "wheel_step":
            from hiercon_mj.experiments.wheels import run_step_points

            for row in run_step_points(todo, defn):
                store(row)
        elif todo:
            with open_executor(workers, scheduler, len(todo)) as ex:
                stopped = drain(ex, run_point, (t.payload for t in todo), store)
    except KeyboardInterrupt:
        stopped = True
    finally:
        bar.close()
    interrupted = stopped and len(ran) < len(todo)
    rows = _ordered(tasks, {**stored, **new_rows})
    table = write_tables(rows, out, defn, metadata=info)
    best = best_configurations(rows, defn)
    (out / BEST_NAME).write_text(json.dumps(json_safe(best), indent=2), encoding="utf-8")
    figs: dict[str, Path] = {}
    if figures and rows:
        from hiercon_mj.experiments.sweep.figures import line_panels, sweep_figures

        figs = sweep_figures(rows, defn, out / "figures")
        if defn.plot:
            figs["lines"] = line_panels(rows, defn, out / "figures" / "lines.png")
    write_report(out / REPORT_NAME, defn, rows, best, figs, interrupted=interrupted, table_name=table.name,
                 left=left + len(todo) - len(ran))
    return SweepResult(out, rows, ran, skipped, interrupted, best, figs, time.perf_counter() - t0, table, left)


def _ordered(tasks: Sequence[SweepTask], rows: Mapping[str, dict[str, Any]]) -> list[dict[str, Any]]:
    return [rows[t.key] for t in tasks if t.key in rows]


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: int, done: int, enabled: bool, name: str, *, what: str = "sweep", unit: str = "run") -> Any:
    """A tqdm bar ``"{what} {name}"`` counting ``unit``s from ``done`` to ``total`` (a no-op when not enabled);
    the sweep's and the tuner's."""
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=f"{what} {name}", unit=unit, dynamic_ncols=True)
