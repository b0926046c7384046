"""``hiercon study contracts DIR``: run every scenario of a folder and report the contracts' margins.

Each ``*.toml`` in DIR is one point of the sweep machinery (:mod:`hiercon_mj.experiments.sweep`): a task
for :func:`hiercon_mj.experiments.points.run_point` (the file's experiment as the base, ``--driver`` and
``--preset`` as overrides), run on the same executors (in-process, local process pool, Dask:
:func:`~hiercon_mj.experiments.sweep.executors.open_executor`) and stored in the same resumable
``rows.jsonl`` (a point's hash covers the file's content, the driver and the preset: an edited file runs
again). Each row gets the failures of its run with their mechanism class
(:mod:`~hiercon_mj.experiments.scenarios.mechanism`), computed in the worker from the run's log.

Output directory::

    OUT/
      rows.jsonl          one JSON row per finished scenario (the resume store)
      contracts.parquet   one row per scenario: scenario, verdict, spec_satisfied, contracts.<C>.{holds,
                          margin, first_violation_s} for P1, P2, P3 (P1.hw in hardware mode) and every
                          assumption A*, failures (JSON list), failure.* (the first failure: contract,
                          mechanism, robot, move, move start, plant speed, heading error, ...), metrics.*;
                          each column's unit in its Parquet field metadata (``unit``) and in the schema
                          key ``hiercon.units``
      report.md           per contract: runs, violations, margin min / p5 / median; the specification;
                          every failure with its scenario file and mechanism class
      margins.png         the margin distribution of each contract
      runs/<stem>/        each scenario's run directory (config.toml, log.mcap, summary.json, report.md)
"""

from __future__ import annotations

import collections
import dataclasses
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hiercon_mj.errors import ConfigError

STUDY_TABLE = "contracts.parquet"
STUDY_REPORT = "report.md"
STUDY_FIGURE = "margins.png"
#: Overrides of every scenario run: no Foxglove topics and no per-run sample tables (the study reads the
#: log and the summary only).
STUDY_FIXED: dict[str, Any] = {"run.foxglove": False, "run.tables": "none"}
#: The contracts reported first, in this order; every assumption ``A*`` follows.
CONTRACT_ORDER = ("P1", "P1.hw", "P2", "P3")
_FAILURE_FIELDS = ("failure", "mechanism", "t_s", "robot", "move", "move_start_s", "plant_speed_m_s",
                   "heading_error_rad", "xm_speed_m_s", "since_replan_s", "mpc_failures", "detail")


@dataclasses.dataclass
class StudyResult:
    """What :func:`run_contract_study` did: the rows (scenario order), the files written, and the run
    counts (``ran`` this call, ``skipped`` found finished), ``interrupted`` (Ctrl-C), wall time [s]."""

    out_dir: Path
    rows: list[dict[str, Any]]
    stats: list[dict[str, Any]]
    table: Path
    report: Path
    figure: Path | None
    ran: int
    skipped: int
    interrupted: bool
    wall_s: float

    @property
    def violations(self) -> int:
        """Violated contracts and assumptions over all scenarios."""
        return sum(s["violations"] for s in self.stats)


def scenario_files(folder: str | Path) -> list[Path]:
    """The ``*.toml`` files of ``folder``, sorted by name.

    Raises:
        ConfigError: ``folder`` is not a directory or holds no ``.toml`` file (named).
    """
    d = Path(folder)
    if not d.is_dir():
        raise ConfigError(f"scenario folder {str(d)!r} is not a directory")
    files = sorted(p for p in d.glob("*.toml") if p.is_file())
    if not files:
        raise ConfigError(f"scenario folder {str(d)!r} holds no .toml experiment file")
    return files


def study_tasks(files: Sequence[Path], out_dir: str | Path, *, driver: str | None,
                preset: str | None = None) -> list[dict[str, Any]]:
    """The :func:`run_scenario_point` task of each scenario file (validated: every file is loaded first).

    Raises:
        ConfigError: a file that does not load (its path and key named), an unknown driver or preset.
    """
    from hiercon_mj.experiment import apply_overrides, load_experiment
    from hiercon_mj.experiments.points import point_key
    from hiercon_mj.runtime.runner import with_run_options

    out = Path(out_dir).resolve()
    params = {"sim.preset": preset} if preset else {}
    tasks = []
    for f in files:
        exp = load_experiment(f)
        try:
            with_run_options(apply_overrides(exp, {**STUDY_FIXED, **params}), driver=driver)
        except (ConfigError, ValueError) as exc:
            raise ConfigError(f"{f}: {exc}") from exc
        if preset:
            from hiercon_mj.sim import resolve_preset

            try:
                resolve_preset(preset)
            except (ConfigError, OSError) as exc:
                raise ConfigError(f"`--preset` {preset!r}: {exc}") from exc
        base = exp.to_dict()
        context = {"base": base, "fixed": STUDY_FIXED, "driver": driver, "study": "contracts"}
        key = point_key({"scenario": f.name, **params}, exp.run.seed, context=context)
        tasks.append({"key": key, "params": params, "fixed": dict(STUDY_FIXED), "seed": int(exp.run.seed),
                      "base": base, "run_dir": str(out / "runs" / f.stem), "driver": driver, "figures": False,
                      "base_dir": str(f.parent.resolve()), "scenario": f.name})
    return tasks


def run_scenario_point(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one scenario (:func:`hiercon_mj.experiments.points.run_point`) and add its failures with their
    mechanism classes (from the run directory's log) and the scenario's descriptors. Never raises for a
    failing run; a plain top-level function of plain data (process pools and Dask ship it)."""
    from hiercon_mj.experiments.points import run_point

    row = run_point(task)
    base = task["base"]
    row["scenario"] = task["scenario"]
    row["scenario.robots"] = len(base.get("robots") or [])
    row["scenario.workspace"] = (base.get("workspace") or {}).get("type")
    row["scenario.formula"] = (base.get("spec") or {}).get("formula")
    return classify_row(row)


def classify_row(row: dict[str, Any]) -> dict[str, Any]:
    """``row`` with ``failures``, ``n_failures`` and ``failure.*`` (the first failure) computed from its run
    directory (:func:`~hiercon_mj.experiments.scenarios.mechanism.run_failures`); a run that raised is one
    failure (``no_plan`` for a PlanningError, else ``error``)."""
    from hiercon_mj.experiments.scenarios.mechanism import Failure, run_failures

    row.pop("mechanism_error", None)
    fails: list[Failure] = []
    if row.get("status") == "error":
        err = str(row.get("error") or "")
        fails = [Failure("no_plan" if err.startswith("PlanningError") else "error",
                         "no_plan" if err.startswith("PlanningError") else "error", detail=err[:300])]
    elif row.get("status") == "ok":
        try:
            fails = run_failures(row["run_dir"])
        except Exception as exc:  # the row stays; the classification's own failure is named
            row["mechanism_error"] = f"{type(exc).__name__}: {exc}"
    row["failures"] = [f.to_json() for f in fails]
    row["n_failures"] = len(fails)
    first = fails[0].to_json() if fails else {}
    for k in _FAILURE_FIELDS:
        row[f"failure.{k}"] = first.get(k)
    return row


# -- analysis -----------------------------------------------------------------------------------------------


def contract_names(rows: Sequence[Mapping[str, Any]]) -> list[str]:
    """The contracts with a ``contracts.<C>.holds`` column: P1, P1.hw, P2, P3 (those present), then the
    assumptions ``A*`` sorted."""
    found = {k[len("contracts."):-len(".holds")] for r in rows for k in r
             if k.startswith("contracts.") and k.endswith(".holds")}
    return [c for c in CONTRACT_ORDER if c in found] + sorted(c for c in found if c not in CONTRACT_ORDER)


def margin_unit(contract: str) -> str:
    """The unit of a contract's margin: m/s for A1.reference and A1.actuation, rad for A1.handover, none for the
    A2.* (no margin), else m (P1, P2, P3, P1.hw and A1.start, whose margin is a length:
    :mod:`hiercon_mj.tracking.start`)."""
    if contract in ("A1.reference", "A1.actuation"):
        return "m/s"
    if contract == "A1.handover":
        return "rad"  # the turn of a moving hand-over (hiercon_mj.tracking.start)
    return "" if contract.startswith("A2.") else "m"


def contract_stats(rows: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Per contract: ``contract``, ``unit``, ``runs`` (runs with a verdict), ``violations``, ``holds_all``,
    and over the finite margins ``min``, ``p5`` (5th percentile, linear interpolation), ``median``,
    ``margins`` (the values, for the figure) and ``violated`` (per margin: that run violated the contract,
    which a positive margin can hide: P3's shared cells, P2's step count)."""
    out = []
    for c in contract_names(rows):
        judged = [r for r in rows if r.get("status") == "ok" and r.get(f"contracts.{c}.holds") is not None]
        with_m = [r for r in judged if isinstance(r.get(f"contracts.{c}.margin"), int | float)
                  and math.isfinite(float(r[f"contracts.{c}.margin"]))]
        m = np.array([float(r[f"contracts.{c}.margin"]) for r in with_m], float)
        viol = sum(1 for r in judged if r.get(f"contracts.{c}.holds") is False)
        out.append({"contract": c, "unit": margin_unit(c), "runs": len(judged), "violations": viol,
                    "holds_all": viol == 0 and len(judged) > 0,
                    "min": float(m.min()) if len(m) else None,
                    "p5": float(np.percentile(m, 5)) if len(m) else None,
                    "median": float(np.median(m)) if len(m) else None, "margins": m.tolist(),
                    "violated": [r.get(f"contracts.{c}.holds") is False for r in with_m]})
    return out


def spec_stats(rows: Sequence[Mapping[str, Any]]) -> dict[str, int]:
    """``with_plan`` (runs that started with a plan: finished rows whose verdict is not ``no_plan``),
    ``satisfied`` among them, ``no_plan``, ``errors`` (rows whose run raised)."""
    ok = [r for r in rows if r.get("status") == "ok"]
    planned = [r for r in ok if r.get("verdict") != "no_plan"]
    no_plan = sum(1 for r in rows if r.get("verdict") == "no_plan" or r.get("failure.mechanism") == "no_plan")
    return {"with_plan": len(planned), "satisfied": sum(1 for r in planned if r.get("spec_satisfied") is True),
            "no_plan": no_plan, "errors": sum(1 for r in rows if r.get("status") == "error")}


# -- report and figure --------------------------------------------------------------------------------------


def _fmt(v: Any, unit: str) -> str:
    from hiercon_mj.experiments.sweep.units import fmt

    if v is None:
        return "–"
    if unit == "m":
        return f"{float(v) * 1e3:+.2f} mm"
    if unit == "m/s":
        return f"{float(v):+.3f} m/s"
    if unit == "rad":
        return f"{math.degrees(float(v)):+.1f} deg"
    return fmt(v, unit or None)


def write_study_report(path: Path, rows: Sequence[Mapping[str, Any]], stats: Sequence[Mapping[str, Any]],
                       *, info: Mapping[str, Any], figure: Path | None) -> None:
    """Write ``report.md`` (module docstring)."""
    spec = spec_stats(rows)
    verdicts = collections.Counter(str(r.get("verdict") or r.get("status")) for r in rows)
    fails = [(r["scenario"], f) for r in rows for f in (r.get("failures") or [])]
    mech = collections.Counter(f["mechanism"] for _, f in fails)
    lines = [f"# Contract study `{info['folder']}`", "",
             f"{len(rows)} scenarios on the `{info['driver'] or 'file'}` driver"
             + (f", robot preset `{info['preset']}`" if info.get("preset") else "")
             + f"; verdicts: {', '.join(f'{k} {v}' for k, v in sorted(verdicts.items()))}"
             + (" — **interrupted** (run again to resume)" if info.get("interrupted") else "") + ".", "",
             "## Contracts", "",
             "Margins over the runs with a verdict (P1, P2, P3, P1.hw, A1.start in metres, A1.reference and "
             "A1.actuation in m/s, A1.handover's turn in degrees; A2.* have none).",
             "", "| contract | runs | violations | min margin | p5 | median |", "|---|---|---|---|---|---|"]
    for s in stats:
        lines.append(f"| {s['contract']} | {s['runs']} | {s['violations']} | {_fmt(s['min'], s['unit'])} | "
                     f"{_fmt(s['p5'], s['unit'])} | {_fmt(s['median'], s['unit'])} |")
    every = spec["with_plan"] > 0 and spec["satisfied"] == spec["with_plan"]
    lines += ["", f"Specification satisfied in {spec['satisfied']} of the {spec['with_plan']} runs that had a plan"
              f" ({'every one' if every else 'NOT every one'}); no plan: {spec['no_plan']}; "
              f"runs that raised: {spec['errors']}.", "", "## Failures", ""]
    if not fails:
        lines.append("None: every contract and assumption held in every run.")
    else:
        lines += ["Mechanism classes (hiercon_mj.experiments.scenarios.mechanism): "
                  + ", ".join(f"{k} {v}" for k, v in mech.most_common()) + ".", "",
                  "| scenario | failure | mechanism | t | robot | move | move start | plant speed | heading err |"
                  " x_m speed | since replan | detail |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for scen, f in fails:
            def num(k: str, fmt_: str, f: Mapping[str, Any] = f) -> str:
                v = f.get(k)
                return "–" if v is None else format(float(v), fmt_)
            detail = str(f.get("detail") or "").replace("|", "/").replace("\n", " ")[:160]
            lines.append(f"| `{scen}` | {f['failure']} | **{f['mechanism']}** | {num('t_s', '.2f')} s | "
                         f"{f.get('robot') or '–'} | {f.get('move') or '–'} | {num('move_start_s', '.2f')} s | "
                         f"{num('plant_speed_m_s', '.4f')} m/s | {num('heading_error_rad', '.2f')} rad | "
                         f"{num('xm_speed_m_s', '.4f')} m/s | {num('since_replan_s', '.1f')} s | {detail} |")
    if figure is not None:
        lines += ["", f"![margins]({figure.name})"]
    lines += ["", f"Full table: `{STUDY_TABLE}` (units in its Parquet metadata).", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def margins_figure(stats: Sequence[Mapping[str, Any]], path: Path) -> Path:
    """``margins.png``: one panel per contract with margins, each run's margin (mm, or m/s for A1.reference
    and A1.actuation) as a dot over a box plot (red: the run violated the contract), and the zero line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shown = [s for s in stats if s["margins"]]
    fig, axes = plt.subplots(max(1, len(shown)), 1, figsize=(7, 1.1 + 0.9 * max(1, len(shown))), squeeze=False)
    for ax, s in zip(axes[:, 0], shown, strict=False):
        scale, unit = {"m": (1e3, "mm"), "rad": (180.0 / math.pi, "deg")}.get(s["unit"], (1.0, s["unit"]))
        m = np.asarray(s["margins"], float) * scale
        ax.boxplot(m, vert=False, widths=0.6, showfliers=False)
        jitter = 1 + 0.12 * np.sin(np.arange(len(m)) * 2.399)
        bad = np.asarray(s.get("violated") or [False] * len(m), bool) | (m < 0)
        ax.scatter(m, jitter, s=10, c=np.where(bad, "tab:red", "tab:blue"), zorder=3)
        ax.axvline(0.0, color="tab:red", lw=1)
        ax.set_yticks([])
        ax.set_ylabel(s["contract"], rotation=0, ha="right", va="center")
        ax.set_xlabel(f"margin [{unit}]  (min {s['min'] * scale:.3g}, p5 {s['p5'] * scale:.3g}, "
                      f"median {s['median'] * scale:.3g}; {s['violations']} violation(s) in {s['runs']} runs)",
                      fontsize=8)
    if not shown:
        axes[0, 0].text(0.5, 0.5, "no margins", ha="center", va="center")
    fig.suptitle("Contract margins per scenario (red dots: runs that violated the contract)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# -- the study ----------------------------------------------------------------------------------------------


def _rewrite_rows(out: Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Replace ``OUT/rows.jsonl`` by ``rows`` (atomically)."""
    import os

    from hiercon_mj.experiments.sweep.table import ROWS_NAME, json_safe

    tmp = out / (ROWS_NAME + ".tmp")
    tmp.write_text("".join(json.dumps(json_safe(dict(r)), separators=(",", ":")) + "\n" for r in rows),
                   encoding="utf-8")
    os.replace(tmp, out / ROWS_NAME)


def run_contract_study(folder: str | Path, out_dir: str | Path, *, driver: str | None = "ideal",
                       workers: int | None = None, scheduler: str | None = None, preset: str | None = None,
                       progress: bool = False, figure: bool = True, reclassify: bool = False) -> StudyResult:
    """Run every scenario of ``folder`` not yet in ``out_dir`` and write the table, report and figure.

    Args:
        driver: ``ideal`` or ``mujoco`` (None: each file's own ``run.driver``).
        workers: local processes (None: CPU count, at most the number of scenarios; 0: this process).
        scheduler: a Dask scheduler address instead of the local pool (the run directories under
            ``out_dir`` must be on a filesystem the workers share).
        preset: robot preset for every scenario (``sim.preset``; None: each file's own).
        reclassify: recompute the failures and mechanism classes of the stored rows from their run
            directories (after a change of :mod:`~hiercon_mj.experiments.scenarios.mechanism`; rows.jsonl is
            rewritten) instead of keeping the stored ones.

    Ctrl-C: as in :func:`hiercon_mj.experiments.sweep.run_sweep` (the next call resumes).

    Raises:
        ConfigError: a bad folder, file, driver, preset or worker count (named).
    """
    from hiercon_mj.drivers.registry import driver_names
    from hiercon_mj.experiments.sweep.executors import drain, open_executor
    from hiercon_mj.experiments.sweep.run import progress_bar
    from hiercon_mj.experiments.sweep.table import append_row, read_rows, write_parquet
    from hiercon_mj.experiments.sweep.units import STUDY_COLUMNS

    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 0):
        raise ConfigError(f"`--workers` must be an integer >= 0, got {workers!r}")
    if driver is not None and driver not in driver_names(simulated=True):
        raise ConfigError(f"`--driver` must be one of {list(driver_names(simulated=True))}, got {driver!r}")
    t0 = time.perf_counter()
    files = scenario_files(folder)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tasks = study_tasks(files, out, driver=driver, preset=preset)
    stored = {r["point"]: r for r in read_rows(out) if r.get("status") in ("ok", "error") and "point" in r}
    if reclassify and stored:
        stored = {k: classify_row(dict(r)) if r.get("status") == "error" or Path(r.get("run_dir", "")).is_dir()
                  else r for k, r in stored.items()}
        _rewrite_rows(out, list(stored.values()))
    todo = [t for t in tasks if t["key"] not in stored]
    new: dict[str, dict[str, Any]] = {}
    bar = progress_bar(len(tasks), len(tasks) - len(todo), progress, Path(folder).name, what="study",
                       unit="scenario")

    def store(row: dict[str, Any]) -> None:
        if row.get("status") == "interrupted":
            raise KeyboardInterrupt
        append_row(out, row)
        new[row["point"]] = row
        bar.update(1)

    stopped = False
    try:
        if todo:
            with open_executor(workers, scheduler, len(todo)) as ex:
                stopped = drain(ex, run_scenario_point, iter(todo), store)
    except KeyboardInterrupt:
        stopped = True
    finally:
        bar.close()
    rows = [{**stored, **new}[t["key"]] for t in tasks if t["key"] in {**stored, **new}]
    interrupted = stopped and len(new) < len(todo)
    info = {"folder": str(folder), "driver": driver, "preset": preset, "scenarios": len(tasks),
            "interrupted": interrupted}
    table = out / STUDY_TABLE
    write_parquet(rows, table, metadata=info, own=STUDY_COLUMNS, metadata_key="hiercon.study")
    stats = contract_stats(rows)
    fig = margins_figure(stats, out / STUDY_FIGURE) if figure and rows else None
    report = out / STUDY_REPORT
    write_study_report(report, rows, stats, info=info, figure=fig)
    brief = [{k: v for k, v in s.items() if k not in ("margins", "violated")} for s in stats]
    (out / "study.json").write_text(json.dumps({**info, "stats": brief}, indent=2), encoding="utf-8")
    return StudyResult(out, rows, stats, table, report, fig, len(new), len(tasks) - len(todo), interrupted,
                       time.perf_counter() - t0)
