"""One sweep point: an experiment with dotted-key overrides (and robot knob overrides), run headless.

A *point* is a mapping of dotted keys to values plus a seed. Keys address the experiment file's sections
(``tracking.kp``, ``mpc.q``, ``run.duration`` — applied with
:func:`hiercon_mj.experiment.apply_overrides`) or, under the virtual section ``knobs.``, the
MuJoCo robots' sim-to-real knobs (:class:`hiercon_mj.sim.RobotKnobs`), applied to every robot on top of
its preset:

* ``knobs.<field>`` — any :class:`~hiercon_mj.sim.RobotKnobs` field (``knobs.motor_noise = 0.02``,
  ``knobs.wheel_gain = [0.9, 1.0]``);
* ``knobs.wheel_gain_left`` / ``knobs.wheel_gain_right`` — one wheel's gain;
* ``knobs.asymmetry`` — wheel asymmetry a ∈ [0, 1): the left wheel's gain is (1 − a) × the preset's, the
  right wheel's is unchanged (thesis ch. 8: one wheel slower than the other).

Knob overrides are written as a preset TOML file into the point's run directory (so the run's
``config.toml`` names a file a later run can reuse) and each robot's ``preset`` is pointed at it.

:func:`run_point` is a plain top-level function of plain data, so process pools and Dask can ship it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shutil
import time
import traceback
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hiercon_mj.errors import ConfigError

KNOB_PREFIX = "knobs."

#: Summary columns whose values depend on wall-clock time (excluded when comparing two sweeps).
TIMING_COLUMNS_PREFIXES: tuple[str, ...] = (
    "metrics.wall_s", "metrics.wall_total_s", "metrics.rtf", "metrics.build_s", "metrics.mpc_solve_ms.median",
    "metrics.mpc_solve_ms.p95", "metrics.mpc_solve_ms.max", "point_wall_s",
)


def canonical(value: Any) -> Any:
    """JSON-stable form of a parameter value (tuples → lists, numpy scalars → Python, floats kept exact)."""
    if isinstance(value, bool | str) or value is None:
        return value
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if hasattr(value, "item") and not isinstance(value, list | tuple):
        return canonical(value.item())
    if isinstance(value, list | tuple):
        return [canonical(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): canonical(v) for k, v in sorted(value.items())}
    raise ConfigError(f"sweep parameter value {value!r} is not a number, string, bool or list")


def point_key(params: Mapping[str, Any], seed: int, *, context: Mapping[str, Any]) -> str:
    """16-hex-digit hash of (parameters, seed, context) — the point's identity for resuming.

    ``context`` holds whatever else decides the run (the resolved base experiment, fixed overrides,
    driver), so a changed sweep file never reuses rows of a different experiment.
    """
    blob = json.dumps({"params": canonical(dict(params)), "seed": int(seed), "context": canonical(dict(context))},
                      sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def split_overrides(overrides: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(experiment overrides, knob overrides without the ``knobs.`` prefix)."""
    exp_o, knob_o = {}, {}
    for k, v in overrides.items():
        if k.startswith(KNOB_PREFIX):
            knob_o[k[len(KNOB_PREFIX):]] = v
        else:
            exp_o[k] = v
    return exp_o, knob_o


def apply_knob_overrides(base: Any, knob_overrides: Mapping[str, Any]) -> Any:
    """``base`` (a :class:`~hiercon_mj.sim.RobotKnobs`) with the ``knobs.*`` overrides applied.

    Raises:
        ConfigError: an unknown knob, or a value the knob rejects (both named).
    """
    from hiercon_mj.sim import RobotKnobs

    fields = {f.name for f in dataclasses.fields(RobotKnobs)}
    changes: dict[str, Any] = {}
    gain = list(base.wheel_gain)
    gain_changed = False
    for key, value in knob_overrides.items():
        if key == "asymmetry":
            a = float(value)
            if not (math.isfinite(a) and 0.0 <= a < 1.0):
                raise ConfigError(f"sweep key `knobs.asymmetry` must be in [0, 1), got {value!r}")
            gain[0] = base.wheel_gain[0] * (1.0 - a)
            gain_changed = True
        elif key in ("wheel_gain_left", "wheel_gain_right"):
            gain[0 if key.endswith("left") else 1] = float(value)
            gain_changed = True
        elif key in fields:
            changes[key] = tuple(value) if isinstance(value, list) else value
        else:
            raise ConfigError(
                f"unknown sweep key `knobs.{key}`; knobs: asymmetry, wheel_gain_left, wheel_gain_right, "
                + ", ".join(sorted(fields))
            )
    if gain_changed:
        if "wheel_gain" in changes:
            raise ConfigError("sweep keys `knobs.wheel_gain` and `knobs.asymmetry`/`wheel_gain_*` exclude each other")
        changes["wheel_gain"] = (gain[0], gain[1])
    try:
        return base.replace(**changes)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"sweep knob overrides {dict(knob_overrides)!r}: {exc}") from exc


def build_point_experiment(base: Mapping[str, Any], overrides: Mapping[str, Any], *, seed: int,
                           run_dir: Path | None, driver: str | None = None) -> Any:
    """The :class:`~hiercon_mj.experiment.Experiment` of one point.

    ``base`` is the base experiment's plain dict (``Experiment.to_dict()``). Knob overrides need
    ``run_dir`` (the preset file is written there).

    Raises:
        ConfigError: an unknown key or a bad value (named).
    """
    from hiercon_mj.experiment import apply_overrides, experiment_from_dict
    from hiercon_mj.runtime.runner import with_run_options
    from hiercon_mj.sim import resolve_preset, save_preset

    exp_o, knob_o = split_overrides(overrides)
    exp = apply_overrides(experiment_from_dict(json.loads(json.dumps(base))), exp_o)
    exp = with_run_options(exp, driver=driver, seed=int(seed))
    if knob_o:
        if run_dir is None:
            raise ConfigError("knob overrides need a run directory for the preset file")
        data = exp.to_dict()
        run_dir.mkdir(parents=True, exist_ok=True)
        for i, robot in enumerate(data["robots"]):
            knobs = apply_knob_overrides(resolve_preset(robot.get("preset") or exp.sim.preset), knob_o)
            path = run_dir / f"preset_{robot['name']}.toml"
            save_preset(knobs, path, comment=f"sweep point knobs for robot {robot['name']!r}: {knob_o}")
            data["robots"][i]["preset"] = str(path.resolve())
        exp = experiment_from_dict(data)
    if run_dir is not None:  # `sim.compensation = ["manoeuvre"]`: fit the point's robot on its own run first
        from hiercon_mj.experiments.manoeuvre import resolve_manoeuvre_compensation

        exp = resolve_manoeuvre_compensation(exp, run_dir)
    return exp


def flatten(data: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Scalars of a nested mapping under dotted keys (lists are left out, except their length for replans)."""
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(flatten(v, key + "."))
        elif isinstance(v, bool | int | float | str) or v is None:
            out[key] = v
    return out


def summary_row(summary: Mapping[str, Any]) -> dict[str, Any]:
    """The table columns of one run's ``summary.json``: verdicts, contracts (holds/margin/first violation),
    metrics; nested keys dotted (``contracts.P1.margin``)."""
    row: dict[str, Any] = {}
    for k in ("verdict", "spec_satisfied", "spec_lasso_satisfied", "laps_completed", "steps_completed",
              "interrupted"):
        row[k] = summary.get(k)
    row["replans"] = len(summary.get("replans") or [])
    contracts = summary.get("contracts") or {}
    for name, c in contracts.items():
        if not isinstance(c, Mapping):
            continue
        if name == "blame":
            row["blame.contract"] = c.get("contract")
            row["blame.layer"] = c.get("layer")
            continue
        if name == "assumptions":
            for an, av in c.items():
                if isinstance(av, Mapping):
                    for f in ("holds", "margin", "first_violation_s"):
                        row[f"contracts.{an}.{f}"] = av.get(f)
            continue
        for f in ("holds", "margin", "first_violation_s"):
            row[f"contracts.{name}.{f}"] = c.get(f)
    if "blame.contract" not in row:
        row["blame.contract"] = None
        row["blame.layer"] = None
    row.update(flatten(summary.get("metrics") or {}, "metrics."))
    return row


def run_point(task: Mapping[str, Any]) -> dict[str, Any]:
    """Run one point headless and return its table row (never raises for a failing run).

    ``task`` keys: ``key`` (point hash), ``params`` (dotted overrides of this point), ``fixed`` (fixed
    overrides of the sweep), ``seed``, ``base`` (base experiment dict), ``run_dir`` (str), ``driver``
    (or None), ``figures`` (bool), ``base_dir`` (experiment file directory, for relative paths).

    The row holds ``point``, ``seed``, ``status`` (``"ok"``, ``"error"``, or ``"interrupted"`` when the run
    itself was stopped by Ctrl-C), ``error`` (message),
    ``param.<key>`` per swept parameter, ``run_dir`` and :func:`summary_row`'s columns.
    """
    from hiercon_mj.runtime.runner import run_experiment
    from hiercon_mj.viz.figures import write_figures

    t0 = time.perf_counter()
    params = dict(task["params"])
    row: dict[str, Any] = {"point": task["key"], "seed": int(task["seed"])}
    row.update({f"param.{k}": _cell(v) for k, v in params.items()})
    run_dir = Path(task["run_dir"])
    if run_dir.exists():  # a point interrupted mid-run: start it over
        shutil.rmtree(run_dir)
    try:
        exp = build_point_experiment(task["base"], {**task.get("fixed", {}), **params}, seed=task["seed"],
                                     run_dir=run_dir, driver=task.get("driver"))
        exp = exp.replace(run=dataclasses.replace(exp.run, status_period=0.0))
        result = run_experiment(exp, out_dir=run_dir, figures=write_figures if task.get("figures", False) else None,
                                status=lambda _line: None, base_dir=task.get("base_dir"))
        row.update(summary_row(result.summary))
        # a run stopped by Ctrl-C is not a finished point: the sweep does not store it (it runs again)
        row.update(status="interrupted" if result.summary.get("interrupted") else "ok", error="")
    except Exception as exc:  # a failing point is a row, not a crashed sweep
        row.update(status="error", error=f"{type(exc).__name__}: {exc}")
        row["traceback"] = traceback.format_exc(limit=3)
    row["run_dir"] = str(run_dir)
    row["point_wall_s"] = time.perf_counter() - t0
    return row


def _cell(v: Any) -> Any:
    """A parameter value as one table cell (lists as JSON text)."""
    v = canonical(v)
    return json.dumps(v) if isinstance(v, list) else v
