"""Parameter sweeps: grid or random search over any experiment parameters, resumable, local or on Dask.

Modules (imports run one way: spec ← units ← table ← figures/report ← tasks/executors ← run):

* :mod:`~hiercon_mj.experiments.sweep.spec` — the sweep file (format documented there), strict loader.
* :mod:`~hiercon_mj.experiments.sweep.units` — types and units of parameters and of every table column
  (:func:`parameter_unit`, :func:`column_spec`); rounded numbers.
* :mod:`~hiercon_mj.experiments.sweep.table` — the row store, Parquet/CSV tables, DataFrames, analysis.
* :mod:`~hiercon_mj.experiments.sweep.figures` — heat map, line, parallel coordinates, line panels.
* :mod:`~hiercon_mj.experiments.sweep.report` — ``report.md``.
* :mod:`~hiercon_mj.experiments.sweep.tasks` — (point, seed) tasks and their hashes.
* :mod:`~hiercon_mj.experiments.sweep.executors` — in-process, process pool, Dask; Ctrl-C handling.
* :mod:`~hiercon_mj.experiments.sweep.run` — :func:`run_sweep`.

Output directory::

    OUT/
      rows.jsonl        one JSON row per finished point, appended (and fsynced) as each point finishes;
                        the resume store, keyed by the point hash
      results.parquet   the table (rewritten after every row; `table = "csv"` or `"both"` for results.csv):
                        params, seed, status, verdicts, contracts.P*.{holds,margin,first_violation_s},
                        metrics.*; an explicit schema (each column's type and unit declared in
                        sweep.units, the same whatever the values), the unit in each field's metadata
      sweep.json        the sweep's name, kind, base (null for wheel steps), keys, seeds, fixed, objective
      best.json         the best configurations (objective averaged over seeds)
      report.md         table of the best (rounded, with units), the figures
      figures/          objective.png (heat map for two parameters, a line for one, parallel coordinates
                        otherwise), spec.png (fraction of seeds with the specification satisfied)
      runs/<hash>/      each point's run directory (config.toml, log.mcap, summary.json, report.md)

Resuming: running the same sweep into the same OUT skips every point whose hash already has a row;
a point whose run directory exists without a row (interrupted mid-run) is run again from scratch.
:func:`sweep_results` reads a sweep's table back as a pandas DataFrame.
"""

from __future__ import annotations

from hiercon_mj.experiments.sweep.run import SweepResult, run_sweep, sweep_info
from hiercon_mj.experiments.sweep.spec import Parameter, SweepDefinition, load_sweep, sweep_from_mapping
from hiercon_mj.experiments.sweep.table import (
    BEST_NAME,
    PARQUET_NAME,
    REPORT_NAME,
    ROWS_NAME,
    TABLE_NAME,
    best_configurations,
    comparable_columns,
    group_points,
    parameter_columns,
    plot_series,
    read_rows,
    rows_frame,
    rows_table,
    sweep_results,
    write_parquet,
    write_table,
)
from hiercon_mj.experiments.sweep.tasks import SweepTask, TaskBuilder, plan_tasks
from hiercon_mj.experiments.sweep.units import Column, column_spec, parameter_unit

__all__ = [
    "BEST_NAME",
    "PARQUET_NAME",
    "REPORT_NAME",
    "ROWS_NAME",
    "TABLE_NAME",
    "Column",
    "Parameter",
    "SweepDefinition",
    "SweepResult",
    "SweepTask",
    "TaskBuilder",
    "best_configurations",
    "column_spec",
    "comparable_columns",
    "group_points",
    "load_sweep",
    "parameter_columns",
    "parameter_unit",
    "plan_tasks",
    "plot_series",
    "read_rows",
    "rows_frame",
    "rows_table",
    "run_sweep",
    "sweep_from_mapping",
    "sweep_info",
    "sweep_results",
    "write_parquet",
    "write_table",
]
