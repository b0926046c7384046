"""Frozen-dataclass configuration and strict loading from TOML-like dictionaries.

Every config object in the package is a frozen dataclass whose fields carry their documentation in the
field's ``metadata["doc"]`` and their unit in ``metadata["unit"]`` (:func:`field`, :func:`field_unit`;
:data:`UNITLESS` for a dimensionless number, an id or a seed). :func:`from_mapping` builds one from a plain
dictionary (as read by :mod:`tomllib`),
checking that every key is a known field and that every value has the declared type; errors name the full
dotted key (``mpc.horizon``) and the bad value.
"""

from __future__ import annotations

import dataclasses
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, TypeVar, get_args, get_origin, get_type_hints

from hiercon_mj.errors import ConfigError

T = TypeVar("T")


#: The unit of a number without one: a ratio, a weight, an id, a seed (``"1"`` is a fraction in [0, 1],
#: ``"count"`` a number of things).
UNITLESS = "-"


def field(default: Any = dataclasses.MISSING, *, doc: str, unit: str | None = None,
          default_factory: Any = dataclasses.MISSING) -> Any:
    """A dataclass field with its documentation and unit kept in its metadata (``{"doc": doc, "unit": unit}``).

    Args:
        doc: what the field means.
        unit: its unit (``"m"``, ``"1/s"``, :data:`UNITLESS`, ...); every numeric field has one, text and flags
            none (read it back with :func:`field_unit`).

    Raises:
        TypeError: ``unit`` is not a non-empty string.
    """
    if unit is not None and not (isinstance(unit, str) and unit.strip()):
        raise TypeError(f"`unit` must be a non-empty string, got {unit!r}")
    metadata = {"doc": doc} if unit is None else {"doc": doc, "unit": unit}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=metadata)
    return dataclasses.field(default=default, metadata=metadata)


def field_unit(f: dataclasses.Field[Any]) -> str | None:
    """The unit a :func:`field` declared (None: none declared)."""
    return f.metadata.get("unit")


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp)


def _convert(value: Any, tp: Any, key: str) -> Any:
    """Check (and lightly convert: int → float, list → tuple) ``value`` against type ``tp``."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        for arm in get_args(tp):
            if arm is type(None):
                if value is None:
                    return None
                continue
            try:
                return _convert(value, arm, key)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"`{key}` has an invalid value {value!r} (expected {tp})")
    if origin is typing.Literal:
        if value not in get_args(tp):
            raise ConfigError(f"`{key}` must be one of {list(get_args(tp))}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"`{key}` must be a table, got {value!r}")
        return from_mapping(tp, value, prefix=key)
    if origin in (tuple,):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"`{key}` must be an array, got {value!r}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{key}[{i}]") for i, v in enumerate(value))
        if args and len(args) != len(value):
            raise ConfigError(f"`{key}` must have {len(args)} entries, got {len(value)}: {value!r}")
        return tuple(_convert(v, a, f"{key}[{i}]") for i, (a, v) in enumerate(zip(args, value, strict=True)))
    if origin in (list,):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"`{key}` must be an array, got {value!r}")
        (arg,) = get_args(tp) or (Any,)
        return [_convert(v, arg, f"{key}[{i}]") for i, v in enumerate(value)]
    if origin in (dict, Mapping) or tp is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"`{key}` must be a table, got {value!r}")
        args = get_args(tp) or (str, Any)
        return {str(k): _convert(v, args[1], f"{key}.{k}") for k, v in value.items()}
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"`{key}` must be a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"`{key}` must be an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"`{key}` must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"`{key}` must be a string, got {value!r}")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"`{key}` must be of type {_type_name(tp)}, got {value!r}")
    return value


def from_mapping(cls: type[T], data: Mapping[str, Any], *, prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from ``data``, strictly.

    Raises:
        ConfigError: an unknown key (named with its dotted path), a missing required key, or a value of
            the wrong type. Errors from the dataclass's own ``__post_init__`` validation are re-raised as
            :class:`ConfigError` with the section named.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"`cls` must be a dataclass, got {cls!r}")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    dot = f"{prefix}." if prefix else ""
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ConfigError(
            f"unknown key `{dot}{unknown[0]}` (known keys{' of `' + prefix + '`' if prefix else ''}: "
            f"{', '.join(sorted(fields))})"
        )
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], f"{dot}{name}")
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ConfigError(f"missing required key `{dot}{name}`")
    try:
        return cls(**kwargs)
    except ConfigError:
        raise
    except (ValueError, TypeError) as exc:
        where = f"`{prefix}`" if prefix else cls.__name__
        raise ConfigError(f"invalid {where}: {exc}") from exc


def to_mapping(obj: Any) -> Any:
    """Plain (TOML/JSON-friendly) form of a config dataclass: tuples become lists, None is dropped."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        out = {}
        for f in dataclasses.fields(obj):
            v = to_mapping(getattr(obj, f.name))
            if v is not None:
                out[f.name] = v
        return out
    if isinstance(obj, list | tuple):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): to_mapping(v) for k, v in obj.items()}
    return obj


def read_toml(path: str | Path, *, what: str) -> dict[str, Any]:
    """Parse the TOML file ``path``; ``what`` names the kind of file in errors ("experiment file").

    A UTF-8 byte-order mark at the start is accepted (editors on Windows write one).

    Raises:
        ConfigError: the file cannot be read (with the OS's reason), is a directory, is not UTF-8 text
            (a binary file: the byte offset is named), or is not valid TOML (line and column).
    """
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{what} {str(path)!r} is a directory, not a TOML file")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"cannot read {what} {str(path)!r}: {exc.strerror}") from exc
    if b"\x00" in raw[:8192]:
        raise ConfigError(f"{what} {str(path)!r} is a binary file, not TOML text")
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"{what} {str(path)!r} is not UTF-8 text (undecodable byte at offset {exc.start}); "
            "a TOML file must be UTF-8"
        ) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: invalid TOML: {exc}") from exc
    kind = toml_kind(data)
    if what in _EXCLUSIVE_KINDS and kind in _EXCLUSIVE_KINDS and kind != what:
        raise ConfigError(f"{str(path)!r} is {_HINTS[kind]}; it is not {_ARTICLE[what]} {what}")
    return data


#: File kinds whose formats exclude each other (an experiment file is never a valid sweep file).
_EXCLUSIVE_KINDS = ("experiment file", "sweep file")
_ARTICLE = {"experiment file": "an", "sweep file": "a"}
_HINTS = {
    "experiment file": "an experiment file (it has `robots` and `workspace`/`spec`): run it with `hiercon run "
    "FILE` or `hiercon plan FILE`, or sweep it from a sweep file whose `base` names it",
    "sweep file": "a sweep file (it has `parameters`): run it with `hiercon sweep FILE`",
}


def toml_kind(data: Mapping[str, Any]) -> str | None:
    """Which of the package's file kinds a parsed TOML document looks like, from its top-level keys:
    ``"sweep file"`` (``parameters``), ``"experiment file"`` (``robots`` with ``workspace`` or ``spec``),
    or None (anything else: a lab file, a robot preset, an unknown file)."""
    if "parameters" in data and "robots" not in data:
        return "sweep file"
    if "robots" in data and ("workspace" in data or "spec" in data) and "parameters" not in data:
        return "experiment file"
    return None




def _plain(value: Any, key: str) -> Any:
    """``value`` with ``None`` entries dropped (TOML has no null), mappings as dicts, tuples as lists."""
    if isinstance(value, Mapping):
        return {str(k): _plain(v, f"{key}.{k}" if key else str(k)) for k, v in value.items() if v is not None}
    if isinstance(value, list | tuple):
        if any(v is None for v in value):
            raise ConfigError(f"cannot write `{key}` as TOML: an array holds None ({value!r})")
        return [_plain(v, f"{key}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, bool | int | float | str):
        return value
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return _plain(to_mapping(value), key)
    raise ConfigError(f"cannot write `{key}` as TOML: unsupported value {value!r} ({type(value).__name__})")


def toml_dumps(data: Mapping[str, Any] | Any, *, comment: str = "") -> str:
    """TOML text of ``data`` (a mapping or a config dataclass) that :func:`read_toml` reads back equal.

    The writer is ``tomli_w`` (the write side of :mod:`tomllib`); ``None`` values are left out (TOML has no
    null; every optional config field defaults to ``None``, so the round trip is exact). ``comment`` lines
    are written first, each prefixed with ``# ``.

    Raises:
        ConfigError: a value TOML cannot hold (named by its dotted key).
    """
    import tomli_w

    if dataclasses.is_dataclass(data) and not isinstance(data, type):
        data = to_mapping(data)
    if not isinstance(data, Mapping):
        raise ConfigError(f"TOML needs a table at the top level, got {type(data).__name__}")
    head = "".join(f"# {line}\n" if line else "#\n" for line in comment.splitlines())
    return head + tomli_w.dumps(_plain(data, ""))


def write_toml(path: str | Path, data: Mapping[str, Any] | Any, *, comment: str = "") -> Path:
    """Write :func:`toml_dumps` ``(data, comment=comment)`` to ``path`` (UTF-8); returns the path."""
    path = Path(path)
    path.write_text(toml_dumps(data, comment=comment), encoding="utf-8")
    return path
