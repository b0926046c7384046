"""The experiment-file reference page (``hiercon_mj/docs/pages/experiment-file.md``) cannot go stale.

Three checks, each against something other than the generator's own walk of the dataclasses:

* the committed page is byte for byte what ``python -m hiercon_mj.commands.docs_reference`` writes;
* the keys the page lists for each section are exactly the keys the experiment *loader* accepts there: the
  loader is asked (``hiercon_mj/config.py``, ``from_mapping``: an unknown key is refused with "known keys of
  `section`: ..."), so a key the loader accepts and the page misses, or a stale key, fails;
* every default on the page, read back as TOML, equals the value the loader fills in for a file that leaves
  the key out.
"""

from __future__ import annotations

import dataclasses
import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from hiercon_mj.commands import docs_reference
from hiercon_mj.commands.docs_reference import field_unit
from hiercon_mj.config import field, from_mapping, to_mapping
from hiercon_mj.errors import ConfigError
from hiercon_mj.experiment import Experiment, experiment_from_dict

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "hiercon_mj" / "docs" / "pages" / "experiment-file.md"

#: The smallest experiment the loader accepts, with a one-robot [lab] section so that its sub-sections exist.
MINIMAL: dict[str, Any] = {
    "name": "x",
    "robots": [{"name": "r", "start": [0.125, 0.125]}],
    "lab": {"robots": [{"name": "r", "address": 3307, "rigid_body": 1}]},
}
#: The same with explicit cells, for `[[workspace.cells]]`.
CELLS: dict[str, Any] = {
    "name": "x",
    "robots": [{"name": "r", "start": [0.5, 0.5]}],
    "workspace": {"type": "cells", "cells": [{"name": "a", "vertices": [[0, 0], [1, 0], [1, 1], [0, 1]]}]},
}
_CELL_SPLIT = re.compile(r"(?<!\\)\|")


def _page_sections() -> dict[str, dict[str, list[str]]]:
    """The committed page, parsed: section path → key → [type, unit, default, meaning] (as written)."""
    out: dict[str, dict[str, list[str]]] = {}
    current: str | None = None
    for line in PAGE.read_text(encoding="utf-8").splitlines():
        m = re.match(r"^## `(?:\(top level\)|\[\[?([\w.]+)\]\]?)`", line)
        if m:
            current = m.group(1) or ""
            out[current] = {}
            continue
        if current is not None and line.startswith("| `"):
            cells = [c.strip() for c in _CELL_SPLIT.split(line)[1:-1]]
            out[current][cells[0].strip("`")] = cells[1:]
    return out


def _probe(data: dict[str, Any], path: str) -> set[str]:
    """The keys the loader accepts in section ``path`` of ``data``: an unknown key is planted there and the
    loader's refusal lists the known ones. Sections typed ``X | None`` (``lab``) hide their inner error
    behind the union's, so those are probed through ``from_mapping`` of the dataclass directly."""
    data = _copy(data)
    node: Any = data
    parts = [p for p in path.split(".") if p]
    cls: Any = Experiment
    direct: Any = None
    for i, part in enumerate(parts):
        hint = _hint(cls, part)
        if _is_optional(hint) and direct is None:
            direct = (i, node, part)
        node = node.setdefault(part, {})
        if isinstance(node, list):
            node = node[0]
        cls = _table_class(hint)
    node["zz_not_a_key"] = 1
    try:
        if direct is None:
            experiment_from_dict(data)
        else:
            i, parent, part = direct
            from_mapping(_table_class(_hint(_class_at(parts[:i]), part)), parent[part], prefix=part)
    except ConfigError as exc:
        m = re.search(r"known keys(?: of `[^`]*`)?: ([^)]*)\)", str(exc))
        assert m, str(exc)
        assert "zz_not_a_key" in str(exc), str(exc)
        return set(m.group(1).split(", "))
    raise AssertionError(f"the loader accepted an unknown key in {path or 'the top level'}")


def _copy(data: Any) -> Any:
    if isinstance(data, dict):
        return {k: _copy(v) for k, v in data.items()}
    if isinstance(data, list):
        return [_copy(v) for v in data]
    return data


def _hint(cls: Any, name: str) -> Any:
    import typing

    return typing.get_type_hints(cls)[name]


def _is_optional(tp: Any) -> bool:
    import typing

    return type(None) in typing.get_args(tp)


def _table_class(tp: Any) -> Any:
    import typing

    for t in (tp, *typing.get_args(tp)):
        if dataclasses.is_dataclass(t):
            return t
        for a in typing.get_args(t):
            if dataclasses.is_dataclass(a):
                return a
    raise AssertionError(f"{tp} is not a table")


def _class_at(parts: list[str]) -> Any:
    cls: Any = Experiment
    for p in parts:
        cls = _table_class(_hint(cls, p))
    return cls


def test_the_committed_page_is_the_generators_output() -> None:
    assert PAGE.read_text(encoding="utf-8") == docs_reference.render(), (
        "hiercon_mj/docs/pages/experiment-file.md is stale: run python -m hiercon_mj.commands.docs_reference")


def test_the_check_mode_reports_a_stale_page(tmp_path: Path) -> None:
    out = tmp_path / "page.md"
    assert docs_reference.main(["--out", str(out)]) == 0
    assert docs_reference.main(["--out", str(out), "--check"]) == 0
    out.write_text(out.read_text(encoding="utf-8").replace("| `horizon` |", "| `horizon_old` |"), encoding="utf-8")
    assert docs_reference.main(["--out", str(out), "--check"]) == 1


def test_every_key_the_loader_accepts_is_on_the_page() -> None:
    page = _page_sections()
    # the top level's known keys include its sections; the page lists those as sections, not as rows
    assert {"", "robots", "workspace", "workspace.cells", "spec", "planning", "mpc", "tracking", "sim", "run",
            "lab", "lab.robots", "lab.radio", "lab.mocap", "lab.mocap.transform", "lab.safety",
            "lab.ekf"} <= set(page)
    for path, rows in page.items():
        accepted = _probe(CELLS if path == "workspace.cells" else MINIMAL, path)
        sub = {p.rsplit(".", 1)[-1] for p in page if p and (p.rsplit(".", 1)[0] if "." in p else "") == path}
        assert set(rows) | sub == accepted, (path, sorted(accepted ^ (set(rows) | sub)))
        assert not set(rows) & sub, path


def _instance(path: str) -> tuple[Any, dict[str, Any]]:
    """The loaded section at ``path`` and the keys the file wrote there."""
    data = CELLS if path == "workspace.cells" else MINIMAL
    obj: Any = experiment_from_dict(_copy(data))
    node: Any = data
    for part in (p for p in path.split(".") if p):
        obj = getattr(obj, part)
        node = node.get(part, {}) if isinstance(node, dict) else {}
        if isinstance(obj, tuple):
            obj, node = obj[0], node[0]
    return obj, node


def test_every_default_on_the_page_is_the_loaders() -> None:
    checked = 0
    for path, rows in _page_sections().items():
        obj, written_here = _instance(path)
        for key, (_type, _unit, default, _doc) in rows.items():
            if default == "*required*" or key in written_here:
                continue
            value = to_mapping(getattr(obj, key))
            if default == "*unset*":
                assert value is None, (path, key, value)
            else:
                written = tomllib.loads("v = " + default.strip("`"))["v"]
                assert written == value, (path, key, default, value)
            checked += 1
    assert checked > 120  # 163 keys on the page, the required ones skipped


def test_units_on_the_page_come_from_the_field_docs() -> None:
    page = _page_sections()
    # hiercon_mj/mpc/config.py: period "middle-layer period T [s]", dv_max "... [m/s per step] ..."
    assert page["mpc"]["period"][1] == "s"
    assert page["mpc"]["dv_max"][1] == "m/s per step"
    # hiercon_mj/tracking/config.py: kp "[1/s^2]"; hiercon_mj/drivers/lab_config.py: process_position_rate [m²/s]
    assert page["tracking"]["kp"][1] == "1/s^2"
    assert page["lab.ekf"]["process_position_rate"][1] == "m²/s"
    # run.estimator's doc names "[lab] ekf", a section, not a unit
    assert page["run"]["estimator"][1] == "—"


@dataclasses.dataclass(frozen=True)
class _Demo:
    a: float = field(1.0, doc="a length [m]")
    b: str = field("x", doc="see the [lab] section")
    c: float = dataclasses.field(default=0.0, metadata={"doc": "a time [s]", "unit": "ms"})
    d: float = dataclasses.field(default=0.0, metadata={"doc": "a ratio [m]", "unit": ""})
    e: float = field(0.0, doc="a rate [rad/s] of a thing [m]")


@pytest.mark.parametrize(("name", "unit"), [("a", "m"), ("b", None), ("c", "ms"), ("d", ""), ("e", "rad/s")])
def test_field_unit_prefers_explicit_metadata_then_the_first_bracketed_unit(name: str, unit: str | None) -> None:
    f = next(f for f in dataclasses.fields(_Demo) if f.name == name)
    assert field_unit(f) == unit
