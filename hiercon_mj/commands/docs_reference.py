"""The experiment-file reference page, generated from the config dataclasses' field docs.

Every key of every section of an experiment TOML (the schema: :class:`hiercon_mj.experiment.Experiment`
and the layers' config dataclasses it composes), with its TOML type, unit, default and doc, as one
markdown page of the documentation site (``hiercon_mj/docs/pages/experiment-file.md``). The committed page
is checked against this generator's output by ``tests/test_docs_reference.py``, so it cannot go stale::

    python -m hiercon_mj.commands.docs_reference                 # rewrite the committed page
    python -m hiercon_mj.commands.docs_reference --check         # exit 1 when the page is stale
    python -m hiercon_mj.commands.docs_reference --out FILE.md   # write elsewhere

Units are read by :func:`field_unit` only: an explicit ``unit`` in the field's metadata when there is one,
else the first bracketed unit in its doc text (``"period [s]"`` → ``s``).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
import sys
import types
import typing
from collections.abc import Iterator
from pathlib import Path
from typing import Any, get_args, get_origin, get_type_hints

#: Where the committed page lives, relative to the package directory.
PAGE = Path("docs") / "pages" / "experiment-file.md"

#: Words a bracketed unit may be made of (besides digits and the symbols in :data:`_UNIT_SYMBOLS`), so that
#: a bracketed section name in a doc (``"[lab] ekf"``) is not read as a unit.
UNIT_WORDS = frozenset({"m", "mm", "s", "ms", "rad", "deg", "steps", "step", "periods", "period", "per", "Hz",
                        "kg", "N", "V", "bytes"})
_UNIT_SYMBOLS = set("0123456789/^²³.,-·*% ()")
_BRACKET = re.compile(r"\[([^\[\]]+)\]")


def field_unit(f: dataclasses.Field[Any]) -> str | None:
    """The unit of config field ``f``: ``f.metadata["unit"]`` when set (an empty string: dimensionless),
    else the first ``[...]`` in ``f.metadata["doc"]`` made only of unit words and symbols; None if neither."""
    if "unit" in f.metadata:
        unit = f.metadata["unit"]
        return None if unit is None else str(unit)
    for m in _BRACKET.finditer(str(f.metadata.get("doc", ""))):
        text = m.group(1).strip()
        words = re.findall(r"[A-Za-z]+", text)
        if text and all(w in UNIT_WORDS for w in words) and set(re.sub(r"[A-Za-z]+", "", text)) <= _UNIT_SYMBOLS:
            return text
    return None


@dataclasses.dataclass(frozen=True)
class Key:
    """One key of a section: ``name`` (as written in the TOML), its TOML ``type``, ``unit`` (or None),
    ``default`` (rendered as TOML, or ``"required"``/``"unset"``) and ``doc``."""

    name: str
    type: str
    unit: str | None
    default: str
    doc: str


@dataclasses.dataclass(frozen=True)
class Section:
    """One table of the file: ``path`` (dotted, ``""`` for the top level), whether it is an array of tables
    (``[[robots]]``), whether it is optional (absent by default: ``[lab]``), its dataclass and keys."""

    path: str
    array: bool
    optional: bool
    cls: type
    doc: str
    keys: tuple[Key, ...]

    @property
    def header(self) -> str:
        """The TOML header: ``[mpc]``, ``[[robots]]``, ``(top level)``."""
        if not self.path:
            return "(top level)"
        return f"[[{self.path}]]" if self.array else f"[{self.path}]"


def _strip_optional(tp: Any) -> tuple[Any, bool]:
    """``X | None`` → ``(X, True)``; anything else → ``(tp, False)``."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        arms = [a for a in get_args(tp) if a is not type(None)]
        if len(arms) < len(get_args(tp)):
            return (arms[0] if len(arms) == 1 else typing.Union[tuple(arms)]), True  # noqa: UP007
    return tp, False


def _table_of(tp: Any) -> tuple[type, bool, bool] | None:
    """When values of type ``tp`` are a table: ``(dataclass, array, optional)``; else None."""
    inner, optional = _strip_optional(tp)
    if dataclasses.is_dataclass(inner):
        return inner, False, optional
    if get_origin(inner) is tuple:
        args = get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
            return args[0], True, optional
    return None


def toml_type(tp: Any) -> str:
    """How a value of Python type ``tp`` is written in TOML, in words (``"number"``, ``"[number, number]"``)."""
    inner, optional = _strip_optional(tp)
    if optional:
        return toml_type(inner)
    origin = get_origin(inner)
    if origin is typing.Literal:
        return " | ".join(f'"{a}"' if isinstance(a, str) else str(a) for a in get_args(inner))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(toml_type(a) for a in get_args(inner))
    if origin is tuple:
        args = get_args(inner)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"array of {toml_type(args[0])}"
        return "[" + ", ".join(toml_type(a) for a in args) + "]"
    if origin is list:
        (arg,) = get_args(inner) or (Any,)
        return f"array of {toml_type(arg)}"
    if origin is dict or inner is dict:
        k, v = get_args(inner) or (str, Any)
        return f"table ({toml_type(k)} → {toml_type(v)})"
    return {float: "number", int: "integer", bool: "boolean", str: "string"}.get(inner, getattr(inner, "__name__",
                                                                                                  str(inner)))


def toml_value(value: Any) -> str:
    """``value`` written as TOML (``true``, ``"grid"``, ``[0.0, 0.0]``, ``{}``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {toml_value(v)}" for k, v in value.items()) + "}"
    return repr(value)


def _default(f: dataclasses.Field[Any]) -> str:
    if f.default is not dataclasses.MISSING:
        return "unset" if f.default is None else toml_value(f.default)
    if f.default_factory is not dataclasses.MISSING:
        return toml_value(f.default_factory())
    return "required"


def _first_paragraph(cls: type) -> str:
    doc = (cls.__doc__ or "").strip()
    return " ".join(doc.split("\n\n", 1)[0].split())


def sections(root: type | None = None) -> list[Section]:
    """Every table of the experiment file, depth first in field order: the top level, then each section
    (a field whose value is a config dataclass, or an array of them) with its own keys."""
    if root is None:
        from hiercon_mj.experiment import Experiment

        root = Experiment
    out: list[Section] = []

    def walk(cls: type, path: str, array: bool, optional: bool) -> None:
        hints = get_type_hints(cls)
        keys: list[Key] = []
        children: list[tuple[type, str, bool, bool]] = []
        for f in dataclasses.fields(cls):
            if not f.init:
                continue
            table = _table_of(hints[f.name])
            child = f"{path}.{f.name}" if path else f.name
            if table is not None:
                children.append((table[0], child, table[1], table[2]))
                continue
            keys.append(Key(f.name, toml_type(hints[f.name]), field_unit(f), _default(f),
                            " ".join(str(f.metadata.get("doc", "")).split())))
        out.append(Section(path, array, optional, cls, _first_paragraph(cls), tuple(keys)))
        for c in children:
            walk(*c)

    walk(root, "", False, False)
    return out


def _cell(text: str) -> str:
    """Markdown-table-safe text: reST literals (````x````) as markdown ones, pipes escaped, newlines folded."""
    return " ".join(text.replace("``", "`").replace("|", "\\|").split())


def render(secs: list[Section] | None = None) -> str:
    """The reference page's markdown (ends with one newline)."""
    secs = sections() if secs is None else secs
    lines = [
        "# Experiment-file reference",
        "",
        "<!-- Generated by `python -m hiercon_mj.commands.docs_reference` from the config dataclasses' field docs;",
        "     do not edit by hand (tests/test_docs_reference.py fails when this page is stale). -->",
        "",
        "An experiment file is one TOML document; every table below is a section of it, every row a key. The",
        "loader is strict: an unknown key or a value of the wrong type is an error naming the dotted key "
        "(`mpc.horizon`).",
        "A key left out takes its default; *required* keys have none; *unset* means the key is absent (TOML has "
        "no null).",
        "Units are those of the field's doc (SI unless stated). Overrides on the command line and in sweeps use "
        "the dotted names (`tracking.kp`).",
        "",
        "Sections:",
        "",
    ]
    for s in secs:
        lines.append(f"- [`{s.header}`](#{_anchor(s)})")
    for s in secs:
        lines += ["", f"## `{s.header}` {{ #{_anchor(s)} }}", ""]
        where = f"`{s.cls.__module__}.{s.cls.__qualname__}`"
        note = []
        if s.array:
            note.append("an array of tables: one `[[" + s.path + "]]` per entry")
        if s.optional:
            note.append("optional: absent unless written")
        lines.append(f"{_cell(s.doc)} ({where}{'; ' + '; '.join(note) if note else ''})")
        if not s.keys:
            lines += ["", "No keys of its own; its sub-sections follow."]
            continue
        lines += ["", "| key | type | unit | default | meaning |", "|---|---|---|---|---|"]
        for k in s.keys:
            default = f"*{k.default}*" if k.default in ("required", "unset") else f"`{_cell(k.default)}`"
            unit = _cell(k.unit) if k.unit else "—"
            lines.append(f"| `{k.name}` | {_cell(k.type)} | {unit} | {default} | {_cell(k.doc)} |")
    return "\n".join(lines) + "\n"


def _anchor(s: Section) -> str:
    """The heading's explicit id (``attr_list``): ``top-level``, ``mpc``, ``lab-mocap-transform``."""
    return s.path.replace(".", "-") or "top-level"


def page_path() -> Path:
    """The committed page's path inside the installed (or checked-out) package."""
    return Path(__file__).resolve().parents[1] / PAGE


def iter_dotted_keys(secs: list[Section] | None = None) -> Iterator[str]:
    """Every key as a dotted name (``mpc.horizon``, ``robots.start``)."""
    for s in sections() if secs is None else secs:
        for k in s.keys:
            yield f"{s.path}.{k.name}" if s.path else k.name


def main(argv: list[str] | None = None) -> int:
    """Write the page (default: the committed one), or ``--check`` it; returns the exit status."""
    p = argparse.ArgumentParser(prog="python -m hiercon_mj.commands.docs_reference", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, help=f"where to write (default: the package's {PAGE})")
    p.add_argument("--check", action="store_true", help="exit 1 if the page differs from the generated text")
    args = p.parse_args(argv)
    out = args.out or page_path()
    text = render()
    if args.check:
        current = out.read_text(encoding="utf-8") if out.is_file() else ""
        if current != text:
            print(f"{out} is stale: run python -m hiercon_mj.commands.docs_reference", file=sys.stderr)
            return 1
        return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
