"""The sweep's row store and tables: ``rows.jsonl``, ``results.parquet`` / ``results.csv``, DataFrames, and the
analysis over rows (points grouped over seeds, best configurations, line-plot series).

A *row* is one (point, seed): a flat mapping of column → scalar (``param.<key>``, ``contracts.P1.margin``,
``metrics.*``, see :func:`hiercon_mj.experiments.points.run_point`). The type and unit of every column are
declared in :mod:`hiercon_mj.experiments.sweep.units` (:func:`rows_table` builds the explicit Arrow schema,
so two sweeps' tables share one schema whatever their values); the Parquet file stores the units as field
metadata (``unit``) and as one JSON map under the schema key ``hiercon.units``.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.experiments.points import TIMING_COLUMNS_PREFIXES
from hiercon_mj.experiments.sweep.spec import SweepDefinition
from hiercon_mj.experiments.sweep.units import (
    Column,
    column_spec,
    column_unit,
    parameter_type,
    parameter_unit,
    values_type,
)

ROWS_NAME = "rows.jsonl"
TABLE_NAME = "results.csv"
PARQUET_NAME = "results.parquet"
BEST_NAME = "best.json"
REPORT_NAME = "report.md"
SWEEP_JSON = "sweep.json"

_LEAD_COLUMNS = ("point", "seed", "status", "error", "verdict", "spec_satisfied", "laps_completed")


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


def append_row(out_dir: Path, row: Mapping[str, Any]) -> None:
    with open(out_dir / ROWS_NAME, "a", encoding="utf-8") as f:
        f.write(json.dumps(json_safe(row), separators=(",", ":")) + "\n")
        f.flush()
        os.fsync(f.fileno())


def json_safe(v: Any) -> Any:
    """``v`` with non-finite floats as None, recursively (JSON has no NaN)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, Mapping):
        return {k: json_safe(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [json_safe(x) for x in v]
    return v


def table_columns(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The table's columns: lead columns, parameters, then the rest sorted (``traceback`` left out)."""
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
    return list(cols) + rest


def write_table(rows: Sequence[Mapping[str, Any]], path: str | Path) -> list[str]:
    """Write ``rows`` as CSV (atomically: a temporary file renamed); returns the columns."""
    columns = table_columns(rows)
    tmp = Path(str(path) + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    os.replace(tmp, path)
    return columns


# -- Parquet and DataFrames ---------------------------------------------------------------------------------


_ARROW_TYPES = {"float": "float64", "int": "int64", "bool": "bool_", "string": "string"}


def _arrow_column(values: list[Any]) -> Any:
    """One pyarrow array of a column no rule declares, typed by its values: bool, int64, float64 (None →
    null, NaN kept) or string (other values as JSON)."""
    import pyarrow as pa

    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, int | float) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values],
                    pa.string())


def _cell(column: str, spec: Column, v: Any) -> Any:
    """``v`` as a cell of a declared column (ints widen to float, text columns take JSON of other values).

    Raises:
        ValueError: a value of another type (named with the column).
    """
    if v is None:
        return None
    t = spec.type
    if t == "string":
        return v if isinstance(v, str) else json.dumps(v)
    if t == "bool" and isinstance(v, bool):
        return v
    if t == "int" and isinstance(v, int) and not isinstance(v, bool):
        return v
    if t == "float" and isinstance(v, int | float) and not isinstance(v, bool):
        return float(v)
    raise ValueError(f"column {column!r} is declared {t} [{spec.unit}], got {v!r} ({type(v).__name__})")


def parameter_columns(defn: SweepDefinition) -> dict[str, Column]:
    """Swept key → its column: a categorical parameter's values' type, else int or float, in the
    parameter's unit (``Parameter.unit``, else the config field's)."""
    out = {}
    for p in defn.parameters:
        t = values_type(_json_cells(p.values)) if p.values is not None else ("int" if p.integer else "float")
        out[p.key] = Column(t, p.unit or parameter_unit(p.key) or "")
    return out


def _json_cells(values: Sequence[Any]) -> list[Any]:
    return [json.dumps(v) if isinstance(v, list | tuple | Mapping) else v for v in values]


def table_schema(columns: Sequence[str], *, params: Mapping[str, Column] | None = None,
                 own: Mapping[str, Column] | None = None) -> dict[str, Column | None]:
    """Column → its declared :class:`~hiercon_mj.experiments.sweep.units.Column` (None: no rule covers it;
    its type is then inferred from the values and it has no unit)."""
    return {c: column_spec(c, params, own) for c in columns}


def rows_table(rows: Sequence[Mapping[str, Any]], *, units: Mapping[str, str | None] | None = None,
               params: Mapping[str, Column] | None = None, own: Mapping[str, Column] | None = None,
               columns: Sequence[str] | None = None, metadata: Mapping[str, Any] | None = None,
               metadata_key: str = "hiercon.sweep") -> Any:
    """``rows`` as a pyarrow Table with the explicit schema of :func:`table_schema` (the same types whatever
    the values: an all-null float column is float64), each field's unit in its metadata (``b"unit"``;
    ``""`` for text) and all of them as JSON under the schema key ``hiercon.units``.

    Args:
        units: swept key → unit, overriding the schema's (``Parameter.unit``); params: swept key → column.
        own: the table's own columns (:data:`~hiercon_mj.experiments.sweep.units.TRIALS_COLUMNS`, ...).
        columns: the columns in order (default :func:`table_columns`).
        metadata: extra JSON-able data stored under the schema key ``metadata_key`` (e.g. sweep.json).
    """
    import pyarrow as pa

    columns = list(columns) if columns is not None else table_columns(rows)
    params = dict(params or {})
    for k, u in (units or {}).items():
        if u is not None:
            params[k] = Column(params[k].type if k in params else (parameter_type(k) or "float"), u)
    schema = table_schema(columns, params=params, own=own)
    fields, arrays, cu = [], [], {}
    for c in columns:
        spec = schema[c]
        if spec is None:
            arr = _arrow_column([json_safe(r.get(c)) if isinstance(r.get(c), float) else r.get(c) for r in rows])
            fields.append(pa.field(c, arr.type))
        else:
            typ = getattr(pa, _ARROW_TYPES[spec.type])()
            arr = pa.array([_cell(c, spec, r.get(c)) for r in rows], typ)
            fields.append(pa.field(c, typ, metadata={"unit": spec.unit}))
            cu[c] = spec.unit
        arrays.append(arr)
    meta = {"hiercon.units": json.dumps(cu)}
    if metadata is not None:
        meta[metadata_key] = json.dumps(json_safe(dict(metadata)))
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=meta))


def column_units(columns: Iterable[str], units: Mapping[str, str | None] | None = None) -> dict[str, str | None]:
    """Column → unit (:func:`~hiercon_mj.experiments.sweep.units.column_unit`), ``units`` overriding
    parameters (swept key → unit)."""
    return {c: column_unit(c, dict(units) if units else None) for c in columns}


def write_parquet(rows: Sequence[Mapping[str, Any]], path: str | Path, **schema: Any) -> list[str]:
    """Write ``rows`` as Parquet (atomically) with :func:`rows_table`'s explicit schema (``schema``: its
    keyword arguments); returns the columns."""
    import pyarrow.parquet as pq

    table = rows_table(rows, **schema)
    tmp = Path(str(path) + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)
    return list(table.column_names)


def write_tables(rows: Sequence[Mapping[str, Any]], out_dir: Path, defn: SweepDefinition,
                 metadata: Mapping[str, Any] | None = None) -> Path:
    """Write the sweep's table(s) in ``defn.table`` format into ``out_dir``; returns the main one."""
    units = {p.key: p.unit for p in defn.parameters if p.unit is not None}
    params = parameter_columns(defn)
    main = out_dir / (TABLE_NAME if defn.table == "csv" else PARQUET_NAME)
    if defn.table in ("csv", "both"):
        write_table(rows, out_dir / TABLE_NAME)
    if defn.table in ("parquet", "both"):
        write_parquet(rows, out_dir / PARQUET_NAME, units=units, params=params, metadata=metadata)
    return main


def rows_frame(rows: Sequence[Mapping[str, Any]], *, units: Mapping[str, str | None] | None = None,
               params: Mapping[str, Column] | None = None, own: Mapping[str, Column] | None = None) -> Any:
    """``rows`` as a pandas DataFrame (one row per run, :func:`table_columns` order) with the Parquet table's
    dtypes (:func:`rows_table`); ``df.attrs["units"]`` maps column → unit (``""`` for text)."""
    table = rows_table(rows, units=units, params=params, own=own)
    df = table.to_pandas()
    df.attrs["units"] = json.loads(table.schema.metadata[b"hiercon.units"])
    return df


def sweep_results(out_dir: str | Path) -> Any:
    """A sweep's results as a pandas DataFrame: ``results.parquet`` if present, else the rows of ``rows.jsonl``.

    One row per (point, seed); ``df.attrs["units"]`` maps column → unit, ``df.attrs["sweep"]`` holds
    ``sweep.json`` (when written).

    Raises:
        FileNotFoundError: ``out_dir`` holds no sweep results.
    """
    out = Path(out_dir)
    pq_path = out / PARQUET_NAME
    info = json.loads((out / SWEEP_JSON).read_text(encoding="utf-8")) if (out / SWEEP_JSON).is_file() else {}
    if pq_path.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(pq_path)
        df = table.to_pandas()
        meta = table.schema.metadata or {}
        df.attrs["units"] = json.loads(meta.get(b"hiercon.units", b"{}"))
    else:
        rows = read_rows(out)
        if not rows:
            raise FileNotFoundError(f"no sweep results in {str(out)!r} (neither {PARQUET_NAME} nor {ROWS_NAME})")
        df = rows_frame(rows)
    df.attrs["sweep"] = info
    return df


# -- analysis ----------------------------------------------------------------------------------------------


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


def pooled_over(defn: SweepDefinition) -> str:
    """What one point of the ``plot`` section averages over: the swept keys that are neither its ``x`` nor
    its ``group``, and the seeds, e.g. ``"knobs.wheel_gain_left (3 values)"``; ``""`` when nothing is
    pooled (one run per point)."""
    x, g = defn.plot["x"], defn.plot.get("group")
    grid = defn.mode == "grid"
    parts = [(f"{p.key} ({len(p.values) if p.values is not None else p.num} values)" if grid else p.key)
             for p in defn.parameters if p.key not in (x, g)]
    if len(defn.seeds) > 1:
        parts.append(f"{len(defn.seeds)} seeds")
    return " × ".join(parts)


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
