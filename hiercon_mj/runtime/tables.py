r"""Per-run sample tables: Parquet files (CSV as an option) in the run directory, read back as DataFrames.

Written at the end of every run that writes a run directory (``run.tables = "parquet"``, the default;
``"csv"``; ``"none"``)::

    RUN_DIR/samples.parquet   one row per robot per plant sample, at the contract monitors' rate (every
                              estimator tick): the true and estimated pose, the tracker's reference, the
                              mid-level signal T_T(x_m) the P1 monitor compares the plant with, and the
                              per-sample margins of P1 and P3
    RUN_DIR/mid.parquet       one row per robot per mid-level sample (every period T, plus the samples that
                              close a piece): x_m and its P2 margin
    RUN_DIR/tables.json       per table: file, format, and per column its unit and meaning

Column units are in the Parquet metadata twice: per field (``field.metadata[b"unit"]``) and for the whole
table (schema metadata ``hiercon.units``: JSON ``{column: unit}``). :func:`samples` and :func:`mid_states`
read a run directory into pandas DataFrames with the units in ``df.attrs["units"]``.

The columns (units: m, rad, s, m/s; "" for labels):

``samples``: ``t`` [s], ``robot``; ``x_true, y_true, theta_true`` (driver ground truth; NaN without one);
``x_est, y_est, theta_est`` (the estimator's output); ``ref_px, ref_py, ref_vx, ref_vy`` (the tracker's
reference at its last tick at or before t); ``xm_px, xm_py, xm_vx, xm_vy`` (T_T(x_m)(t): the linear
interpolation of the mid-level samples of the current piece; NaN where no piece covers t);
``p1_deviation`` = ‖p − T_T(x_m)‖∞ and ``p1_margin`` = δ − p1_deviation (p the plant: truth, else the
estimate); ``p3_margin`` (L∞ depth of the plant in its commanded cells, negative outside);
``command_source, command_target`` (the command in force).

``mid``: ``t`` [s], ``robot``, ``px, py, vx, vy`` (x_m), ``piece`` (pieces restart after a
re-initialisation), ``command_source, command_target``, ``p2_margin`` (L∞ depth of x_m's position in the
commanded cells minus δ: the per-sample form of P2's margin).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from hiercon_mj.runtime.observers import RunObserver

TABLES_JSON = "tables.json"
TableFormat = Literal["parquet", "csv"]

#: table → column → (unit, meaning). The column order is the table's.
COLUMNS: dict[str, dict[str, tuple[str, str]]] = {
    "samples": {
        "t": ("s", "driver time"),
        "robot": ("", "robot name"),
        "x_true": ("m", "true position x (driver ground truth; NaN without one)"),
        "y_true": ("m", "true position y"),
        "theta_true": ("rad", "true heading"),
        "x_est": ("m", "estimated position x (what control uses)"),
        "y_est": ("m", "estimated position y"),
        "theta_est": ("rad", "estimated heading"),
        "ref_px": ("m", "tracker reference position x (last tracker tick at or before t)"),
        "ref_py": ("m", "tracker reference position y"),
        "ref_vx": ("m/s", "tracker reference velocity x"),
        "ref_vy": ("m/s", "tracker reference velocity y"),
        "xm_px": ("m", "T_T(x_m)(t): interpolated mid-level position x"),
        "xm_py": ("m", "T_T(x_m)(t): interpolated mid-level position y"),
        "xm_vx": ("m/s", "interpolated mid-level velocity x"),
        "xm_vy": ("m/s", "interpolated mid-level velocity y"),
        "p1_deviation": ("m", "|p - T_T(x_m)|_inf (p: truth, else the estimate)"),
        "p1_margin": ("m", "delta - p1_deviation"),
        "p3_margin": ("m", "L-inf depth of the plant in its commanded cells (negative outside)"),
        "command_source": ("", "commanded cell c_i"),
        "command_target": ("", "commanded cell c_j"),
    },
    "mid": {
        "t": ("s", "driver time of the mid-level sample"),
        "robot": ("", "robot name"),
        "px": ("m", "mid-level position x"),
        "py": ("m", "mid-level position y"),
        "vx": ("m/s", "mid-level velocity x"),
        "vy": ("m/s", "mid-level velocity y"),
        "piece": ("-", "piece index (a re-initialisation of x_m starts a new piece)"),
        "command_source": ("", "commanded cell c_i"),
        "command_target": ("", "commanded cell c_j"),
        "p2_margin": ("m", "L-inf depth of (px, py) in the commanded cells minus delta"),
    },
}


def units(table: str) -> dict[str, str]:
    """column → unit of ``table`` (``"samples"`` or ``"mid"``).

    Raises:
        KeyError: an unknown table (the message lists the known ones).
    """
    if table not in COLUMNS:
        raise KeyError(f"unknown table {table!r}; known: {', '.join(COLUMNS)}")
    return {k: u for k, (u, _) in COLUMNS[table].items()}


class SampleRecorder(RunObserver):
    """Collects what the tables need beyond the :class:`~hiercon_mj.runtime.observers.Recorder`'s signals:
    full poses (with headings) at every estimator tick and the reference at every tracker tick."""

    def __init__(self) -> None:
        self._run: Any = None
        self.t: list[float] = []
        self.poses: dict[str, list[tuple[float, ...]]] = {}
        self.refs: dict[str, list[tuple[float, ...]]] = {}

    def start(self, run: Any) -> None:
        self._run = run
        self.poses = {n: [] for n in run.names}
        self.refs = {n: [] for n in run.names}

    def sensed(self, t: float, tick: int, samples: Sequence[tuple[str, Any, np.ndarray, np.ndarray]]) -> None:
        self.t.append(t)
        poses = self.poses
        for name, _ro, e, truth in samples:
            poses[name].append((float(truth[0]), float(truth[1]), float(truth[2]),
                                float(e[0]), float(e[1]), float(e[2])))

    def controlled(self, t: float, robot: str, ref: Any, cmd: Any, wheels: Any) -> None:
        self.refs[robot].append((t, float(ref.p[0]), float(ref.p[1]), float(ref.dp[0]), float(ref.dp[1])))

    def columns(self) -> dict[str, dict[str, np.ndarray]]:
        """table → column → ``(rows,)`` array (:data:`COLUMNS`' order; robots one after another) of the run
        so far (after :meth:`end`: the whole run). Labels are object arrays (``None`` where none)."""
        run = self._run
        if run is None:
            return {k: {c: np.zeros(0) for c in COLUMNS[k]} for k in COLUMNS}
        record, ws, delta = run.record, run.ws, float(run.delta)
        truth = bool(run.has_truth)
        parts: dict[str, list[dict[str, np.ndarray]]] = {"samples": [], "mid": []}
        t_all = np.asarray(self.t, dtype=float)
        for name in run.names:
            rec = record.robots[name]
            n = min(len(t_all), len(self.poses[name]))
            t = t_all[:n]
            pose = np.asarray(self.poses[name][:n], dtype=float).reshape(-1, 6)
            plant = pose[:, 0:2] if truth else pose[:, 3:5]
            a = rec.arrays()
            xm = _interpolate_pieces(a["mid_t"], a["mid_state"], a["mid_piece"], t)
            dev = np.max(np.abs(plant - xm[:, :2]), axis=1) if n else np.zeros(0)
            ref = _hold(np.asarray(self.refs[name], dtype=float).reshape(-1, 5), t)
            p3, src, dst = _command_depth(t, plant, rec.commands, ws)
            nan = np.full(n, np.nan)
            parts["samples"].append({
                "t": t, "robot": np.full(n, name, dtype=object),
                "x_true": pose[:, 0] if truth else nan, "y_true": pose[:, 1] if truth else nan,
                "theta_true": pose[:, 2] if truth else nan,
                "x_est": pose[:, 3], "y_est": pose[:, 4], "theta_est": pose[:, 5],
                "ref_px": ref[:, 0], "ref_py": ref[:, 1], "ref_vx": ref[:, 2], "ref_vy": ref[:, 3],
                "xm_px": xm[:, 0], "xm_py": xm[:, 1], "xm_vx": xm[:, 2], "xm_vy": xm[:, 3],
                "p1_deviation": dev, "p1_margin": delta - dev, "p3_margin": p3,
                "command_source": src, "command_target": dst,
            })
            mt, ms = a["mid_t"], a["mid_state"]
            depth, msrc, mdst = _command_depth(mt, ms[:, :2], rec.commands, ws)
            parts["mid"].append({
                "t": mt, "robot": np.full(len(mt), name, dtype=object), "px": ms[:, 0], "py": ms[:, 1],
                "vx": ms[:, 2], "vy": ms[:, 3], "piece": a["mid_piece"].astype(np.int64),
                "command_source": msrc, "command_target": mdst, "p2_margin": depth - delta,
            })
        return {k: {c: np.concatenate([p[c] for p in v]) if v else np.zeros(0) for c in COLUMNS[k]}
                for k, v in parts.items()}

    def frames(self) -> dict[str, Any]:
        """:meth:`columns` as pandas DataFrames (units in ``df.attrs["units"]``)."""
        import pandas as pd

        out = {}
        for k, cols in self.columns().items():
            df = pd.DataFrame(cols, columns=list(COLUMNS[k]))
            df.attrs["units"] = units(k)
            out[k] = df
        return out


def _interpolate_pieces(mid_t: np.ndarray, mid_state: np.ndarray, piece: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(n, 4)`` T_T(x_m) at ``t``: each piece interpolated linearly, a later piece winning where pieces
    overlap (as the P1 monitor judges); NaN where no piece covers t."""
    from hiercon_mj.contracts.signals import linear_interpolate

    out = np.full((len(t), 4), np.nan)
    for pid in dict.fromkeys(piece.tolist()):
        sel = piece == pid
        r = linear_interpolate(mid_t[sel], mid_state[sel], t)
        ok = ~np.isnan(r[:, 0])
        out[ok] = r[ok]
    return out


def _hold(samples: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(n, d)``: the last of ``samples`` ``(K, 1 + d)`` (time first) at or before each t (NaN before)."""
    d = samples.shape[1] - 1
    out = np.full((len(t), d), np.nan)
    if not len(samples):
        return out
    k = np.searchsorted(samples[:, 0], t + 1e-12, side="right") - 1
    ok = k >= 0
    out[ok] = samples[k[ok], 1:]
    return out


def _command_depth(t: np.ndarray, xy: np.ndarray, commands: Sequence[Any], ws: Any
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Depth [m] of ``xy`` in the command in force at each t, and that command's (source, target) names."""
    from hiercon_mj.contracts.monitors import allowed_depth

    depth, idx = allowed_depth(t, xy, list(commands), ws)
    src = np.array([commands[i].source if i >= 0 else None for i in idx], dtype=object)
    dst = np.array([commands[i].target if i >= 0 else None for i in idx], dtype=object)
    return depth, src, dst


# -- files ----------------------------------------------------------------------------------------------


def write_tables(run_dir: str | Path, tables: Mapping[str, Any], fmt: TableFormat = "parquet") -> dict[str, Path]:
    """Write each table of ``tables`` (name → DataFrame, or column → array as :meth:`SampleRecorder.columns`
    gives, with :data:`COLUMNS`' columns in order) as ``RUN_DIR/<name>.parquet`` (units in the field and
    schema metadata; written with pyarrow alone) or ``.csv``, and ``tables.json``.

    Raises:
        ValueError: an unknown format or table name, or a table whose columns are not the table's.
    """
    if fmt not in ("parquet", "csv"):
        raise ValueError(f"table format must be 'parquet' or 'csv', got {fmt!r}")
    root = Path(run_dir)
    index: dict[str, Any] = {}
    paths: dict[str, Path] = {}
    for name, data in tables.items():
        if name not in COLUMNS:
            raise ValueError(f"unknown table {name!r}; known: {', '.join(COLUMNS)}")
        cols = {c: data[c].to_numpy() for c in data.columns} if hasattr(data, "columns") else dict(data)
        if list(cols) != list(COLUMNS[name]):
            raise ValueError(f"table {name!r} has columns {list(cols)}, expected {list(COLUMNS[name])}")
        path = root / f"{name}.{fmt}"
        table = _arrow(cols, name)
        if fmt == "parquet":
            import pyarrow.parquet as pq

            pq.write_table(table, path, compression="zstd")
        else:
            import pyarrow.csv as pcsv

            pcsv.write_csv(table, path)
        paths[name] = path
        index[name] = {"file": path.name, "format": fmt, "rows": table.num_rows,
                       "columns": {c: {"unit": u, "description": d} for c, (u, d) in COLUMNS[name].items()}}
    (root / TABLES_JSON).write_text(json.dumps(index, indent=2), encoding="utf-8")
    return paths


def _arrow(cols: Mapping[str, np.ndarray], name: str) -> Any:
    """A pyarrow Table of ``cols`` with each field's unit and description, and the table's units."""
    import pyarrow as pa

    arrays, fields = [], []
    for c, values in cols.items():
        unit, desc = COLUMNS[name][c]
        v = np.asarray(values)
        arr = pa.array(v.tolist(), type=pa.string()) if v.dtype == object else pa.array(v)
        arrays.append(arr)
        fields.append(pa.field(c, arr.type, metadata={b"unit": unit.encode(), b"description": desc.encode()}))
    meta = {b"hiercon.table": name.encode(), b"hiercon.units": json.dumps(units(name)).encode()}
    return pa.Table.from_arrays(arrays, schema=pa.schema(fields, metadata=meta))


def read_table(run_dir: str | Path, name: str) -> Any:
    """Table ``name`` of a run directory as a pandas DataFrame, units in ``df.attrs["units"]``.

    Reads ``<name>.parquet`` (units from its metadata), else ``<name>.csv`` (units from ``tables.json``).

    Raises:
        KeyError: an unknown table name.
        FileNotFoundError: the run directory has neither file (the message names the directory).
    """
    if name not in COLUMNS:
        raise KeyError(f"unknown table {name!r}; known: {', '.join(COLUMNS)}")
    root = Path(run_dir)
    pq_path, csv_path = root / f"{name}.parquet", root / f"{name}.csv"
    if pq_path.is_file():
        import pyarrow.parquet as pq

        table = pq.read_table(pq_path)
        df = table.to_pandas()
        raw = (table.schema.metadata or {}).get(b"hiercon.units")
        df.attrs["units"] = json.loads(raw) if raw else {f.name: (f.metadata or {}).get(b"unit", b"").decode()
                                                          for f in table.schema}
        return df
    if csv_path.is_file():
        import pandas as pd

        df = pd.read_csv(csv_path, dtype={"robot": str, "command_source": str, "command_target": str})
        index_path = root / TABLES_JSON
        cols = json.loads(index_path.read_text(encoding="utf-8"))[name]["columns"] if index_path.is_file() else {}
        df.attrs["units"] = {c: v["unit"] for c, v in cols.items()} or units(name)
        return df
    raise FileNotFoundError(f"no {name}.parquet or {name}.csv in run directory {str(root)!r}")


def samples(run_dir: str | Path) -> Any:
    """The per-sample table of a run (``samples``: poses, references, T_T(x_m), P1/P3 margins) as a DataFrame."""
    return read_table(run_dir, "samples")


def mid_states(run_dir: str | Path) -> Any:
    """The mid-level table of a run (``mid``: x_m and its P2 margin per period) as a DataFrame."""
    return read_table(run_dir, "mid")
