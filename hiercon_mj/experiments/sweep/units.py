"""Units of sweep parameters and table columns, for axis labels, tables and the Parquet metadata.

A parameter's unit is its :class:`~hiercon_mj.experiments.sweep.spec.Parameter` ``unit`` if given, else the
``[unit]`` at the end of the experiment field's doc (``tracking.kp`` → ``1/s^2``; ``knobs.*`` from
:class:`~hiercon_mj.sim.RobotKnobs`). A column's unit follows the summary's naming (``*_m`` metres, ``*_s``
seconds, contract margins in metres, A1 margins in m/s; see :mod:`hiercon_mj.runtime.summary`).
``"-"`` is a dimensionless number, ``"1"`` a fraction/flag in [0, 1]; ``None`` means no unit (text, ids).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import typing
from typing import Any

#: Units of knob keys that are not :class:`~hiercon_mj.sim.RobotKnobs` fields.
_VIRTUAL_KNOBS = {"asymmetry": "-", "wheel_gain_left": "-", "wheel_gain_right": "-"}

_FIXED_COLUMNS = {
    "seed": None, "point": None, "status": None, "error": None, "verdict": None, "run_dir": None,
    "spec_satisfied": "1", "spec_lasso_satisfied": "1", "interrupted": "1",
    "laps_completed": "laps", "steps_completed": "steps", "replans": "count",
    "point_wall_s": "s", "metrics.rtf": "-", "metrics.mpc_failures": "count",
    "step.heading_rate": "rad/s",
}

_DOC_UNIT = re.compile(r"\[([^\[\]]+)\]\s*\)?\s*$")


def _doc_unit(doc: str) -> str | None:
    m = _DOC_UNIT.search(doc.strip())
    return m.group(1).strip() if m else None


@functools.lru_cache(maxsize=256)
def parameter_unit(key: str) -> str | None:
    """The unit of a dotted sweep key from the experiment schema's field docs (None when unknown).

    >>> parameter_unit("knobs.command_latency")
    's'
    """
    section, _, rest = key.partition(".")
    if section == "knobs":
        if rest in _VIRTUAL_KNOBS:
            return _VIRTUAL_KNOBS[rest]
        from hiercon_mj.sim import RobotKnobs

        return _field_unit(RobotKnobs, [rest])
    if section == "servo" and rest == "kv":
        return "N m s/rad"
    try:
        from hiercon_mj.experiments.config import Experiment
    except ImportError:  # pragma: no cover - the schema moved: no unit rather than a failure
        return None
    return _field_unit(Experiment, key.split("."))


def _field_unit(cls: Any, parts: list[str]) -> str | None:
    for i, name in enumerate(parts):
        fields = {f.name: f for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else {}
        f = fields.get(name)
        if f is None:
            return None
        if i == len(parts) - 1:
            return _doc_unit(str(f.metadata.get("doc", "")))
        try:
            hint = typing.get_type_hints(cls)[name]
        except Exception:  # an unresolvable annotation: no unit
            return None
        cls = next((a for a in (hint, *typing.get_args(hint)) if dataclasses.is_dataclass(a)), None)
        if cls is None:
            return None
    return None


def column_unit(column: str, units: dict[str, str | None] | None = None) -> str | None:
    """The unit of a table column (``param.<key>`` → :func:`parameter_unit`, or ``units[key]`` if given)."""
    if column.startswith("param."):
        key = column[len("param."):]
        if units is not None and units.get(key) is not None:
            return units[key]
        return parameter_unit(key)
    if column in _FIXED_COLUMNS:
        return _FIXED_COLUMNS[column]
    last = column.rsplit(".", 1)[-1]
    if column.startswith("contracts."):
        if last == "holds":
            return "1"
        if last == "first_violation_s":
            return "s"
        if last == "margin":
            return "m/s" if column.startswith("contracts.A1.") else "m"
        return None
    if column.startswith("metrics.mpc_solve_ms."):
        return "count" if last == "count" else "ms"
    if column.startswith("step."):
        return "-" if last.endswith("_ratio") else ("s" if last.endswith("_s") else None)
    for suffix, unit in (("_ms", "ms"), ("_m", "m"), ("_s", "s")):
        if last.endswith(suffix):
            return unit
    if column.startswith("metrics.build_s."):
        return "s"
    return None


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
