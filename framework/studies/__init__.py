"""The study kinds and their registry: a TOML config names a kind; the kind's module checks and runs it.

Each kind is a module of this package with ``SCHEMA`` (its config keys, see
:mod:`framework.config`), ``DESCRIPTION`` and ``run(config, ...)``. This module
knows the kinds (``KINDS``), the keys every study shares (``COMMON``) and how a
config file is read and checked (:func:`load_config`). Running a config
(output folder, provenance, sweeps, ``ffsr paper``) is :mod:`framework.runner`'s.
"""

from __future__ import annotations

from pathlib import Path

from ..config import Key, check, read_toml
from ..errors import ConfigError
from . import (before_after, controllers, estimators, excitation, fig4, fig5, identification, joint_drive,
               reconstruction, records)

KINDS = {
    "joint_drive": joint_drive,
    "fig5": fig5,
    "fig4": fig4,
    "identification": identification,
    "estimators": estimators,
    "excitation": excitation,
    "controllers": controllers,
    "records": records,
    "before_after": before_after,
    "reconstruction": reconstruction,
}

COMMON = {
    "study": Key("str", doc="the study kind", choices=tuple(KINDS)),
    "title": Key("str", "", doc="one line shown by `ffsr list` and on the figures"),
    "name": Key("str", None, doc="the study's name: its results folder results/<name>/ and the [name] of its lines "
                "(default: the config file's stem; a result's config.toml gives it)"),
    "needs": Key("strs", [], doc="studies whose results this one reads (run first by `ffsr paper` / `ffsr all`)"),
}


def kind_module(kind: str):
    """The module of the study kind ``kind`` (a key of ``KINDS``)."""
    return KINDS[kind]


def schema_of(path: Path, data: dict) -> dict:
    """Every key a config of ``data``'s study kind accepts; refuses a missing or unknown kind."""
    kind = data.get("study")
    if kind is None:
        raise ConfigError(f"{path}: missing key 'study' (one of: {', '.join(KINDS)})")
    if kind not in KINDS:
        raise ConfigError(f"{path} key 'study': unknown study kind {kind!r} (one of: {', '.join(KINDS)})")
    return {**COMMON, **kind_module(kind).SCHEMA}


def load_config(path: str | Path) -> dict:
    """Read and check a study config; returns it with defaults filled and paths resolved."""
    path = Path(path)
    data = read_toml(path)
    schema = schema_of(path, data)
    if "sweep" in data:
        raise ConfigError(f"{path}: declares a [sweep]; run it with framework.runner.run_study / `ffsr run`")
    config = check(data, schema, str(path), path.parent)
    config["_source"] = str(path)
    return config
