"""Types and units of sweep parameters and of every column of the tables the experiments write: the one
place that says them (axis labels, report tables, the Parquet schemas and their unit metadata).

A parameter's unit is its :class:`~hiercon_mj.experiments.sweep.spec.Parameter` ``unit`` if given, else the
``unit`` metadata of the config field it names (:func:`parameter_unit`: ``tracking.kd`` → ``1/s``;
``knobs.*`` from :class:`~hiercon_mj.sim.RobotKnobs`; see :func:`hiercon_mj.config.field`). A column's
:class:`Column` (Arrow type and unit) is :func:`column_spec`'s: a table of the fixed columns, and rules for
the families (``contracts.<name>.margin`` [m] — A1's [m/s], A2's none —, ``metrics.*_m`` [m], counts as ``count``, ...;
see :mod:`hiercon_mj.runtime.summary`); :data:`TRIALS_COLUMNS` and :data:`STUDY_COLUMNS` are the tuning
study's and the contract study's own columns.

Units: ``"-"`` a dimensionless number (:data:`hiercon_mj.config.UNITLESS`), ``"1"`` a fraction or flag in
[0, 1], ``"count"`` a number of things, ``""`` no unit (text: labels, ids, messages; and the A2 margins,
always null: those verdicts have none). :func:`column_unit`
gives None for text, as labels want it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, get_args, get_origin

from hiercon_mj.config import UNITLESS, field_unit

#: Units of knob keys that are not :class:`~hiercon_mj.sim.RobotKnobs` fields.
_VIRTUAL_KNOBS = {"asymmetry": UNITLESS, "wheel_gain_left": UNITLESS, "wheel_gain_right": UNITLESS}

ColumnType = Literal["float", "int", "bool", "string"]


@dataclasses.dataclass(frozen=True)
class Column:
    """One table column's declared type and unit.

    Attributes:
        type: ``"float"`` (float64; missing = null), ``"int"`` (int64), ``"bool"``, or ``"string"`` (other
            values stored as JSON text).
        unit: the unit (``"m"``, ``"s"``, ``"-"``, ``"1"``, ``"count"``, ...); ``""`` for text.
    """

    type: ColumnType
    unit: str


TEXT = Column("string", "")
_F = {u: Column("float", u) for u in ("m", "s", "ms", "m/s", "rad", "rad/s", "-", "1")}
_COUNT = Column("int", "count")
_FLAG = Column("bool", "1")
_NO_MARGIN = Column("float", "")
#: Margins that are not lengths (hiercon_mj.runtime.summary): speeds, and A1.handover's turn.
_MARGIN_UNITS = {"A1.reference": "m/s", "A1.actuation": "m/s", "A1.handover": "rad"}

#: The sweep rows' fixed columns (:func:`hiercon_mj.experiments.points.run_point`, ``summary_row``).
_FIXED_COLUMNS: dict[str, Column] = {
    "point": TEXT, "seed": Column("int", UNITLESS), "status": TEXT, "error": TEXT, "verdict": TEXT,
    "run_dir": TEXT, "blame.contract": TEXT, "blame.layer": TEXT,
    "spec_satisfied": _FLAG, "spec_lasso_satisfied": _FLAG, "interrupted": _FLAG,
    "laps_completed": Column("int", "laps"), "steps_completed": Column("int", "steps"), "replans": _COUNT,
    "point_wall_s": _F["s"], "metrics.rtf": _F["-"], "metrics.mpc_failures": _COUNT,
    "metrics.sim_s": _F["s"], "metrics.wall_s": _F["s"], "metrics.wall_total_s": _F["s"],
    "metrics.monitor_source": TEXT,
    "metrics.mpc_solve_ms.count": _COUNT, "metrics.mpc_solve_ms.failures": _COUNT,
    **{f"metrics.{k}": _COUNT for k in ("pose_dropouts", "pose_samples", "singular_steps", "holds",
                                         "deadlocks_released", "settle_holds", "order_holds", "stray_brakes",
                                         "rest_holds")},
    "step.heading_rate": _F["rad/s"],
    # asynchronous team execution (hiercon_mj.runtime.top): idle shares, the mode, its holds and waits
    "metrics.idle_fraction": _F["1"], "metrics.team_execution.requested": TEXT,
    "metrics.team_execution.asynchronous": _FLAG,
    **{f"metrics.team_execution.{k}.{w}": _COUNT for k in ("precedence_holds", "wait_periods")
       for w in ("barrier", "cell")},
}
#: Column prefixes whose last part is a robot's name: the unit is the prefix's.
_PER_ROBOT_COLUMNS: dict[str, Column] = {"metrics.idle_fraction_robots.": _F["1"]}

#: ``trials.parquet`` of a tuning study (one row per finished trial), besides its ``param.*`` columns.
TRIALS_COLUMNS: dict[str, Column] = {
    "number": Column("int", UNITLESS), "status": TEXT, "value_m": _F["m"], "worst_m": _F["m"],
    "runs": Column("int", "runs"), "runs_before": Column("int", "runs"), "feasible": _FLAG,
}

#: ``contracts.parquet`` of a contract study: its own columns (the rest are sweep-row columns).
STUDY_COLUMNS: dict[str, Column] = {
    "scenario": TEXT, "scenario.robots": _COUNT, "scenario.workspace": TEXT, "scenario.formula": TEXT,
    "n_failures": _COUNT, "failures": TEXT, "mechanism_error": TEXT,
    "failure.failure": TEXT, "failure.mechanism": TEXT, "failure.robot": TEXT, "failure.move": TEXT,
    "failure.detail": TEXT, "failure.t_s": _F["s"], "failure.move_start_s": _F["s"],
    "failure.plant_speed_m_s": _F["m/s"], "failure.heading_error_rad": _F["rad"], "failure.xm_speed_m_s": _F["m/s"],
    "failure.since_replan_s": _F["s"], "failure.mpc_failures": _COUNT,
}


@functools.lru_cache(maxsize=256)
def parameter_unit(key: str) -> str | None:
    """The unit of a dotted config key (``"tracking.kd"`` → ``"1/s"``), from the ``unit`` metadata of the
    config field it names (:func:`hiercon_mj.config.field`); None for an unknown key or a field without a
    unit (text, flags). The one source of units for the CLI, the tables and the docs.

    >>> parameter_unit("knobs.command_latency")
    's'
    >>> parameter_unit("tracking.kd")
    '1/s'
    """
    f = _config_field(key)
    if f is None:
        return _VIRTUAL_KNOBS.get(key.partition(".")[2]) if key.startswith("knobs.") else None
    return field_unit(f[0])


def parameter_type(key: str) -> ColumnType | None:
    """The column type of a dotted config key's values (from the field's annotation: float, int, bool,
    text; arrays and tables as JSON text); None for an unknown key."""
    f = _config_field(key)
    if f is None:
        return "float" if key.startswith("knobs.") and key.partition(".")[2] in _VIRTUAL_KNOBS else None
    return _annotation_type(f[1])


def _annotation_type(hint: Any) -> ColumnType:
    union = get_origin(hint) in (typing.Union, types.UnionType)
    arms = [a for a in get_args(hint) if a is not type(None)] if union else [hint]
    kinds = set()
    for a in arms:
        if get_origin(a) is Literal:
            kinds |= {_value_type(v) for v in get_args(a)}
        elif a is bool:
            kinds.add("bool")
        elif a is int:
            kinds.add("int")
        elif a is float:
            kinds.add("float")
        else:
            kinds.add("string")
    if kinds <= {"int", "float"} and "float" in kinds:
        return "float"
    return kinds.pop() if len(kinds) == 1 else "string"


def _value_type(v: Any) -> ColumnType:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, int):
        return "int"
    if isinstance(v, float):
        return "float"
    return "string"


def values_type(values: typing.Iterable[Any]) -> ColumnType:
    """The column type of a categorical parameter's values (all bool, all int, numbers, else text)."""
    kinds = {_value_type(v) for v in values}
    if kinds <= {"int", "float"} and "float" in kinds:
        return "float"
    return kinds.pop() if len(kinds) == 1 else "string"


def _config_field(key: str) -> tuple[dataclasses.Field[Any], Any] | None:
    """The config field a dotted key names and its annotation (``knobs.*``: :class:`~hiercon_mj.sim.RobotKnobs`)."""
    section, _, rest = key.partition(".")
    if section == "knobs":
        from hiercon_mj.sim import RobotKnobs

        return _walk(RobotKnobs, [rest])
    if section == "servo" and rest == "kv":
        from hiercon_mj.experiments.wheels import StepPoint

        return _walk(StepPoint, ["kv"])
    try:
        from hiercon_mj.experiments.config import Experiment
    except ImportError:  # pragma: no cover - the schema moved: no unit rather than a failure
        return None
    return _walk(Experiment, key.split("."))


def _walk(cls: Any, parts: list[str]) -> tuple[dataclasses.Field[Any], Any] | None:
    for i, name in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        f = fields.get(name)
        if f is None:
            return None
        try:
            hint = typing.get_type_hints(cls)[name]
        except Exception:  # an unresolvable annotation: no unit
            return None
        if i == len(parts) - 1:
            return f, hint
        cls = next((a for a in (hint, *typing.get_args(hint)) if dataclasses.is_dataclass(a)), None)
        if cls is None:
            return None
    return None


def column_spec(column: str, params: Mapping[str, Column] | None = None,
                own: Mapping[str, Column] | None = None) -> Column | None:
    """The declared :class:`Column` of a table column, None for a column no rule covers.

    Args:
        params: swept key → its column (from the sweep's :class:`~hiercon_mj.experiments.sweep.spec.Parameter`;
            ``param.<key>`` columns not in it use the config field's type and unit).
        own: a table's own columns (:data:`TRIALS_COLUMNS`, :data:`STUDY_COLUMNS`), taking precedence.
    """
    if own is not None and column in own:
        return own[column]
    if column.startswith("param."):
        key = column[len("param."):]
        if params is not None and key in params:
            return params[key]
        t = parameter_type(key)
        return None if t is None else Column(t, parameter_unit(key) or "")
    if column in _FIXED_COLUMNS:
        return _FIXED_COLUMNS[column]
    for prefix, spec in _PER_ROBOT_COLUMNS.items():
        if column.startswith(prefix):
            return spec
    last = column.rsplit(".", 1)[-1]
    if column.startswith("contracts."):
        if last == "holds":
            return _FLAG
        if last == "first_violation_s":
            return _F["s"]
        if last == "margin":  # A2's verdicts have no margin: always null, no unit
            name = column[len("contracts."):-len(".margin")]
            if name.startswith("A2."):
                return _NO_MARGIN
            return _F[_MARGIN_UNITS.get(name, "m")]  # P1, P1.hw, P2, P3, A1.start: a length
        return None
    if column.startswith("metrics.mpc_solve_ms.") or column.startswith("metrics.build_s."):
        return _F["ms" if column.startswith("metrics.mpc_solve_ms.") else "s"]
    if column.startswith("step."):
        return _F["-"] if last.endswith("_ratio") else (_F["s"] if last.endswith("_s") else None)
    for suffix, unit in (("_ms", "ms"), ("_m", "m"), ("_s", "s")):
        if last.endswith(suffix):
            return _F[unit]
    return None


def column_unit(column: str, units: dict[str, str | None] | None = None) -> str | None:
    """The unit of a table column (:func:`column_spec`'s; ``units`` = swept key → unit for ``param.*``), None
    for text and for columns no rule covers."""
    if column.startswith("param.") and units is not None and units.get(column[len("param."):]) is not None:
        return units[column[len("param."):]]
    spec = column_spec(column)
    return spec.unit or None if spec is not None else None


def label(name: str, unit: str | None) -> str:
    """``name [unit]`` (``name`` alone without a unit; fractions say so)."""
    if unit is None:
        return name
    if unit == "1":
        return f"{name} [fraction]"
    return f"{name} [{unit}]"


def fmt(value: Any, unit: str | None = None, *, digits: int = 3) -> str:
    """A number rounded for people: metres as mm, seconds as ms below 1 s, else ``digits`` significant digits.

    >>> fmt(0.028000000000000004, "m")
    '28 mm'
    >>> fmt(4.6000000000000005, "s")
    '4.6 s'
    >>> fmt(0.5, "1")
    '50 %'
    """
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if not isinstance(value, int | float):
        return str(value)
    v = float(value)
    if not math.isfinite(v):
        return "–"
    if unit == "m" and abs(v) < 1.0:
        return f"{v * 1e3:.{digits}g} mm"
    if unit == "s" and 0 < abs(v) < 1.0:
        return f"{v * 1e3:.{digits}g} ms"
    if unit == "1":
        return f"{v * 100:.0f} %"
    num = f"{v:.{digits}g}"
    return num if unit in (None, "-") else f"{num} {unit}"


def fmt_params(params: dict[str, Any], units: dict[str, str | None] | None = None) -> str:
    """``key = value unit, ...``, numbers to 4 significant digits in the parameter's own unit.

    >>> fmt_params({"tracking.kp": 12.000000000000002, "tracking.mode": "thesis"})
    'tracking.kp = 12 1/s^2, tracking.mode = thesis'
    """
    parts = []
    for k, v in params.items():
        u = (units or {}).get(k) or parameter_unit(k)
        if isinstance(v, int | float) and not isinstance(v, bool):
            text = f"{float(v):.4g}" + ("" if u in (None, "-", "1") else f" {u}")
        else:
            text = str(v)
        parts.append(f"{k} = {text}")
    return ", ".join(parts)


def fmt_spread(mean: Any, std: Any, unit: str | None = None, *, digits: int = 3) -> str:
    """``mean ± std`` with both in the mean's display unit (:func:`fmt`'s scaling), a std below
    ``1e-9 × |mean|`` (floating-point noise of equal values) written as 0.

    >>> fmt_spread(0.05, 4.01e-18, "s")
    '50 ms ± 0 ms'
    >>> fmt_spread(0.9, 0.0818, "-")
    '0.9 ± 0.0818'
    """
    head = fmt(mean, unit, digits=digits)
    if not isinstance(std, int | float) or isinstance(std, bool) or not math.isfinite(float(std)):
        return head
    m, sd = float(mean) if isinstance(mean, int | float) else math.nan, abs(float(std))
    if math.isfinite(m) and sd <= 1e-9 * abs(m):
        sd = 0.0
    scale, shown = 1.0, unit
    if unit == "m" and math.isfinite(m) and abs(m) < 1.0:
        scale, shown = 1e3, "mm"
    elif unit == "s" and math.isfinite(m) and 0 < abs(m) < 1.0:
        scale, shown = 1e3, "ms"
    elif unit == "1":
        scale, shown = 100.0, "%"
    num = f"{sd * scale:.{digits}g}"
    return f"{head} ± {num}" + ("" if shown in (None, "-") else f" {shown}")
