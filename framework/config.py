"""Study configs: TOML files checked against a schema on load.

A schema is a dict of keys to :class:`Key` (a value) or to another dict (a
table). Loading fills defaults, resolves file paths relative to the config
file, and refuses an unknown key, a wrong type, a value out of its choices or
a missing file with a :class:`~framework.errors.ConfigError` that names the
file, the key and what was expected. The same schemas generate the config
reference in the docs (docs/config.md, :func:`reference`).
"""

from __future__ import annotations

import math
import tomllib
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
    for a random seed.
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


def _check_value(value, key: Key, where: str, base: Path):
    kind = key.kind
    expected = _KIND_TEXT[kind] + (f" ({key.unit})" if key.unit else "")
    if kind == "float":
        ok = _is_number(value)
        value = float(value) if ok else value
        if ok and not math.isfinite(value):
            raise ConfigError(f"{where}: expected a finite number{f' ({key.unit})' if key.unit else ''}, got {value}")
    elif kind == "int":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind in ("str", "path"):
        ok = isinstance(value, str)
    elif kind == "bool":
        ok = isinstance(value, bool)
    elif kind == "floats":
        ok = isinstance(value, list) and all(_is_number(v) for v in value)
        if ok and key.length is not None and len(value) != key.length:
            raise ConfigError(f"{where}: expected {key.length} numbers, got {len(value)}")
        value = [float(v) for v in value] if ok else value
        if ok and not all(math.isfinite(v) for v in value):
            raise ConfigError(f"{where}: expected finite numbers, got {value}")
    elif kind == "strs":
        ok = isinstance(value, list) and all(isinstance(v, str) for v in value)
    elif kind == "table":
        ok = isinstance(value, dict)
    elif kind == "list":
        ok = isinstance(value, list) and len(value) > 0
    elif kind == "part":
        if isinstance(value, str):
            value = {"type": value, "options": {}}
        ok = isinstance(value, dict) and isinstance(value.get("type"), str) and not set(value) - {"type", "options"} \
            and isinstance(value.get("options", {}), dict)
        if ok:
            value = {"type": value["type"], "options": dict(value.get("options", {}))}
    elif kind == "tables":
        ok = isinstance(value, list) and all(isinstance(v, dict) for v in value)
        if ok:
            value = [check(v, key.item, f"{where}[{i}]", base) for i, v in enumerate(value)]
    else:  # pragma: no cover - schema bug
        raise AssertionError(kind)
    if not ok:
        raise ConfigError(f"{where}: expected {expected}, got {type(value).__name__} {value!r}")
    if key.choices is not None and value not in key.choices:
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
        kind = key.kind + (f" (one of {', '.join(map(str, key.choices))})" if key.choices else "")
        rows.append((full, kind, default, key.unit, key.doc))
        if key.item:
            rows.extend(reference(key.item, f"{full}[]."))
    return rows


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
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + " }"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    def is_tables(v) -> bool:
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    def emit(table: dict, prefix: str) -> None:
        for k, v in table.items():
            if not isinstance(v, dict) and not is_tables(v):
                lines.append(f"{k} = {scalar(v)}")
        for k, v in table.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                lines.extend(["", f"[{name}]"])
                emit(v, f"{name}.")
            elif is_tables(v):
                for item in v:
                    lines.extend(["", f"[[{name}]]"])
                    emit(item, f"{name}.")

    emit(data, "")
    return "\n".join(lines).lstrip("\n") + "\n"
