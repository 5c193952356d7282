"""Study configs: TOML files checked against a schema on load.

A schema is a dict of keys to :class:`Key` (a value) or to another dict (a
table). Loading fills defaults, resolves file paths relative to the config
file, and refuses an unknown key, a wrong type, a value out of its choices or
a missing file with a :class:`~framework.errors.ConfigError` that names the
file, the key and what was expected. The same schemas generate the config
reference in the docs (docs/config.md, :func:`reference`).

A checked table becomes a *spec* (:func:`spec_of`): a frozen dataclass whose fields are the table's keys (made
from the schema itself, :func:`spec_class`, so it cannot drift from it), parsed once at load, so that the
library objects below the study layer take specs, never config dicts.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import re
import tomllib
import dataclasses
import types
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ConfigError

REQUIRED = object()


@dataclass(frozen=True)
class Key:
    """One config value.

    ``kind``: ``"float"``, ``"int"``, ``"str"``, ``"bool"``, ``"path"`` (a file
    that must exist), ``"floats"`` (a list of numbers, ``length`` of them if
    given), ``"strs"`` (a list of strings), ``"table"`` (a free-form table) or
    ``"tables"`` (a list of tables each checked against ``item``) or ``"list"``
    (a non-empty list of values of any one TOML type) or ``"part"`` (a plug-in: a name, or a table
    ``{ type = "name or module:Class", options = { ... } }``; read as that table).

    ``minimum`` (kinds ``"int"``, ``"float"`` and ``"floats"``): the smallest value allowed (for
    ``"floats"``, of every number); a smaller one is refused on load, e.g. ``Key("int", 1, minimum=0)``
    for a random seed. ``choices`` of a ``"floats"`` key are the strings it takes instead of numbers (e.g.
    ``"urdf"``: the values from the robot file).
    """

    kind: str
    default: Any = REQUIRED
    doc: str = ""
    unit: str = ""
    choices: tuple | None = None
    length: int | None = None
    item: dict | None = None
    minimum: float | None = None

    def __post_init__(self):
        if self.minimum is not None and self.kind not in ("int", "float", "floats"):
            raise TypeError(f"Key({self.kind!r}): a minimum applies only to int, float and floats keys")


_KIND_TEXT = {
    "float": "a number",
    "int": "an integer",
    "str": "a string",
    "bool": "true or false",
    "path": "a file path (string)",
    "floats": "a list of numbers",
    "strs": "a list of strings",
    "table": "a table",
    "tables": "a list of tables",
    "list": "a non-empty list",
    "part": "a name or a table { type = ..., options = { ... } }",
}


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _check_floats(value, key: Key, where: str):
    ok = isinstance(value, list) and all(_is_number(v) for v in value)
    if not ok:
        return False, value
    if key.length is not None and len(value) != key.length:
        raise ConfigError(f"{where}: expected {key.length} numbers, got {len(value)}")
    value = [_float(v, where) for v in value]
    if not all(math.isfinite(v) for v in value):
        raise ConfigError(f"{where}: expected finite numbers, got {value}")
    return True, value


def _check_value(value, key: Key, where: str, base: Path):
    kind = key.kind
    expected = _KIND_TEXT[kind] + (f" ({key.unit})" if key.unit else "")
    if kind == "float":
        ok = _is_number(value)
        value = _float(value, where) if ok else value
        if ok and not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number{f' ({key.unit})' if key.unit else ''}, got {value}")
    elif kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind in ("str", "path"):
        ok = isinstance(value, str)
    elif kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "floats":
        if isinstance(value, str) and key.choices is not None:  # a named source of the numbers
            if value not in key.choices:
                raise ConfigError(f"{where}: expected a list of numbers or one of {', '.join(map(repr, key.choices))}, "
                                  f"got {value!r}")
            return value
        ok, value = _check_floats(value, key, where)
    elif kind == "strs":
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    elif kind == "table":
        ok = isinstance(value, dict)
        if ok:
            _plain(value, where)
    elif kind == "list":
        ok = isinstance(value, list) and len(value) > 0
        if ok:
            _plain(value, where)
    elif kind == "part":
        if isinstance(value, str):
            value = {"type": value, "options": {}}
        ok = isinstance(value, dict) and isinstance(value.get("type"), str) and not set(value) - {"type", "options"} \
            and isinstance(value.get("options", {}), dict)
        if ok:
            value = {"type": value["type"], "options": dict(value.get("options", {}))}
            _plain(value["options"], where)
    elif kind == "tables":
        ok = isinstance(value, list) and all(isinstance(v, dict) for v in value)
        if ok:
            value = [check(v, key.item, f"{where}[{i}]", base) for i, v in enumerate(value)]
    else:  # pragma: no cover - schema bug
        raise AssertionError(kind)
    if not ok:
        raise ConfigError(f"{where}: expected {expected}, got {type(value).__name__} {value!r}")
    if key.choices is not None and kind != "floats" and value not in key.choices:
        raise ConfigError(f"{where}: expected one of {', '.join(map(repr, key.choices))}, got {value!r}")
    if key.minimum is not None:
        values = value if isinstance(value, list) else [value]
        if any(v < key.minimum for v in values):
            raise ConfigError(f"{where}: must be at least {key.minimum:g}, got {value!r}")
    if kind == "path":
        path = (base / value).resolve()
        if not path.exists():
            raise ConfigError(f"{where}: file not found: {value} (looked for {path})")
        value = str(path)
    return value


def _float(value, where: str) -> float:
    """A TOML number as a float; an integer beyond the floats' range (``1`` and 400 zeros) is refused."""
    try:
        return float(value)
    except OverflowError:
        raise ConfigError(f"{where}: the number {str(value)[:12]}... ({len(str(value))} digits) is beyond the "
                          "range of floating-point numbers") from None


_DATES = (datetime.datetime, datetime.date, datetime.time)


def _plain(value, where: str) -> None:
    """Refuse what a free-form table or list may not hold: a TOML date or time (summaries are JSON), an
    integer beyond the floats' range."""
    if isinstance(value, dict):
        for v in value.values():
            _plain(v, where)
    elif isinstance(value, list):
        for v in value:
            _plain(v, where)
    elif isinstance(value, _DATES):
        raise ConfigError(f"{where}: a TOML date or time ({value.isoformat()}) is not a value a study takes: give a "
                          "number or a string")
    elif isinstance(value, int) and not isinstance(value, bool):
        _float(value, where)


def check(data: dict, schema: dict, where: str, base: Path) -> dict:
    """Check ``data`` against ``schema``; returns a new dict with defaults filled in.

    ``where`` prefixes messages (``file.toml [table]``), ``base`` is the folder
    that relative paths are resolved from.
    """
    unknown = sorted(set(data) - set(schema))
    if unknown:
        raise ConfigError(
            f"{where}: unknown key '{unknown[0]}' (allowed here: {', '.join(sorted(schema))})"
        )
    out = {}
    for name, key in schema.items():
        label = f"{where} key '{name}'"
        if isinstance(key, dict):
            value = data.get(name, {})
            if not isinstance(value, dict):
                raise ConfigError(f"{label}: expected a table, got {type(value).__name__}")
            out[name] = check(value, key, f"{where} [{name}]" if "[" not in where else f"{where[:-1]}.{name}]", base)
        elif name in data:
            out[name] = _check_value(data[name], key, label, base)
        elif key.default is REQUIRED:
            raise ConfigError(f"{label}: missing (expected {_KIND_TEXT[key.kind]}{f' ({key.unit})' if key.unit else ''})")
        elif key.kind == "part" and isinstance(key.default, str):
            out[name] = {"type": key.default, "options": {}}
        else:
            out[name] = key.default
    return out


def read_text(path: Path, what: str = "file", error: type[Exception] = ConfigError) -> str:
    """The UTF-8 text of ``path``; a missing, unreadable or non-UTF-8 file is an ``error`` naming it
    (``what`` says what the file is, for the message)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise error(f"{path}: cannot read the {what} (file not found)") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what} ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{path}: the {what} is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset "
                    f"{exc.start}); save it as UTF-8") from None


def read_toml(path: Path) -> dict:
    """A TOML file as a dict; a missing, unreadable, non-UTF-8 or malformed file is a :class:`ConfigError`."""
    text = read_text(path, "config")
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def reference(schema: dict, prefix: str = "") -> list[tuple[str, str, str, str, str]]:
    """Rows ``(key, type, default, unit, meaning)`` describing a schema, tables flattened."""
    rows = []
    for name, key in schema.items():
        full = f"{prefix}{name}"
        if isinstance(key, dict):
            rows.extend(reference(key, f"{full}."))
            continue
        default = "required" if key.default is REQUIRED else repr(key.default) if key.default is not None else "none"
        kind = key.kind + ("" if not key.choices else f" or {' or '.join(map(str, key.choices))}" if key.kind == "floats"
                           else f" (one of {', '.join(map(str, key.choices))})")
        rows.append((full, kind, default, key.unit, key.doc))
        if key.item:
            rows.extend(reference(key.item, f"{full}[]."))
    return rows


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string: quotes, backslashes and control characters escaped."""
    return json.dumps(text, ensure_ascii=False).replace("\x7f", "\\u007f")  # JSON's escapes are TOML's


def toml_key(key: str) -> str:
    """``key`` bare when TOML allows it (letters, digits, ``_`` and ``-``), else quoted."""
    return key if re.fullmatch(r"[A-Za-z0-9_-]+", str(key)) else toml_string(str(key))


def dump_toml(data: dict) -> str:
    """TOML text of a config dict (tables, arrays of tables, numbers, strings, booleans, lists)."""
    lines: list[str] = []

    def scalar(v) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "inf" if v == float("inf") else "-inf" if v == float("-inf") else "nan" if v != v else repr(float(v))
        if isinstance(v, (int, np.integer)):
            return str(int(v))
        if isinstance(v, str):
            return toml_string(v)
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{toml_key(k)} = {scalar(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    def is_tables(v) -> bool:
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    def emit(table: dict, prefix: str) -> None:
        for k, v in table.items():
            if not isinstance(v, dict) and not is_tables(v):
                lines.append(f"{toml_key(k)} = {scalar(v)}")
        for k, v in table.items():
            name = f"{prefix}{toml_key(k)}"
            if isinstance(v, dict):
                lines.extend(["", f"[{name}]"])
                emit(v, f"{name}.")
            elif is_tables(v):
                for item in v:
                    lines.extend(["", f"[[{name}]]"])
                    emit(item, f"{name}.")

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"



_SPEC_CLASSES: dict[tuple, type] = {}
_SPEC_TYPES = {"float": float, "int": int, "str": str, "bool": bool, "path": str, "floats": tuple[float, ...],
               "strs": tuple[str, ...], "table": types.MappingProxyType, "list": tuple, "part": types.MappingProxyType}


def spec_class(schema: dict, name: str = "Spec", top: bool = True) -> type:
    """The frozen dataclass of a schema's table: one field per key (a sub-table: the dataclass of its schema; a
    list of tables: a tuple of its item's dataclass) and, at the top, ``source`` (the config file). Made from
    the schema itself, once per schema, so that a spec cannot drift from its config keys."""
    cached = (name, tuple(schema), top)
    if cached not in _SPEC_CLASSES:
        fields = []
        for key, value in schema.items():
            if isinstance(value, dict):
                kind = spec_class(value, f"{name}_{key}", False)
            elif value.kind == "tables":
                kind = tuple[spec_class(value.item, f"{name}_{key}", False), ...]
            else:
                kind = _SPEC_TYPES[value.kind] if value.default is not None else _SPEC_TYPES[value.kind] | None
            fields.append((key, kind))
        if top:
            fields.append(("source", str, dataclasses.field(default="", repr=False)))
        made = dataclasses.make_dataclass(name, fields, frozen=True)
        made.__module__ = __name__
        _SPEC_CLASSES[cached] = made
    return _SPEC_CLASSES[cached]


def spec_of(schema: dict, table: dict, name: str = "Spec", top: bool = True):
    """A checked ``table`` of ``schema`` as its frozen dataclass (:func:`spec_class`): sub-tables as their
    dataclasses, lists of tables as tuples of theirs, lists as tuples, free-form tables read-only (a
    ``MappingProxyType``)."""
    values = {}
    for key, value in schema.items():
        item = table.get(key)
        if isinstance(value, dict):
            values[key] = spec_of(value, item or {}, f"{name}_{key}", False)
        elif value.kind == "tables" and item is not None:
            values[key] = tuple(spec_of(value.item, v, f"{name}_{key}", False) for v in item)
        else:
            values[key] = _frozen(item)
    if top:
        values["source"] = table.get("_source", "")
    return spec_class(schema, name, top)(**values)


def _frozen(value):
    if isinstance(value, dict):
        return types.MappingProxyType({k: _frozen(v) for k, v in value.items()})
    if isinstance(value, list):
        return tuple(_frozen(v) for v in value)
    return value


def spec_dict(spec) -> dict:
    """A spec's fields as a plain dict, one level (its sub-specs stay specs)."""
    return {f.name: getattr(spec, f.name) for f in dataclasses.fields(spec) if f.name != "source"}


RESULTS_FROM, RESULTS_TO = "FFSR_RESULTS_FROM", "FFSR_RESULTS_TO"  # set by ``ffsr all --results`` (runner.run_many)


def in_results(path: Path) -> Path:
    """``path``, or its place in the folder ``ffsr all --results`` writes: a file a config names inside the
    project's ``results/`` (``$FFSR_RESULTS_FROM``) is read from that run's folder (``$FFSR_RESULTS_TO``) instead,
    where the studies it needs wrote it in this run (not a stale copy of an earlier one)."""
    source, target = os.environ.get(RESULTS_FROM), os.environ.get(RESULTS_TO)
    if not source or not target:
        return path
    try:
        inside = Path(path).resolve().relative_to(Path(source).resolve())
    except ValueError:
        return path
    return Path(target).resolve() / inside
