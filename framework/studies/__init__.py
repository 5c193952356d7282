"""The study kinds and their registry: a TOML config names a kind; the kind's module checks and runs it.

Each kind is a module of this package with ``SCHEMA`` (its config keys, see
:mod:`framework.config`), ``DESCRIPTION`` and ``run(config, ...)``. This module
knows the kinds (``KINDS``), the keys every study shares (``COMMON``) and how a
config file is read and checked (:func:`load_config`). Running a config
(output folder, provenance, sweeps, ``ffsr paper``) is :mod:`framework.runner`'s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

from ..config import Key, check, read_toml
from ..errors import ConfigError
from ..registry import Registry
from .common import SHARED
from . import (base_modes, before_after, controllers, estimators, excitation, fig4, fig5, identification,
               joint_drive, reconstruction, records)


@runtime_checkable
class StudyKind(Protocol):
    """What a study kind is: a module of this package (its report is :mod:`framework.report`'s).

    1. ``SCHEMA``: its config keys (a dict of :class:`framework.config.Key` and tables of them); a config is
       checked against it (with :data:`COMMON`) on load, every key documented (the config reference).
    2. ``DESCRIPTION``: one line, for ``ffsr list`` and a figure's title.
    3. ``run(config) -> StudyResult``: translates the checked config into its spec
       (:func:`framework.studies.common.study_spec`: a frozen dataclass of the config, parsed once; the library
       objects it builds take specs, never the dict) and computes a dataclass of
       :class:`~framework.studies.result.StudyResult` (its non-``series`` fields are ``summary.json``); it
       writes no file and formats no sentence. ``PARALLEL = True``: ``run(config, executor)`` also takes the
       runner's executor for its own tasks.
    4. ``metrics(summary) -> {(panel, line): value}``: the headline numbers for sweeps and ``ffsr compare``.
    5. It is registered in :data:`KINDS` and has a writer in :data:`framework.report.WRITERS` (a test checks).
    """

    SCHEMA: dict
    DESCRIPTION: str

    def run(self, config: dict):
        ...

    def metrics(self, summary: dict) -> dict:
        ...


KINDS = Registry("study kind", {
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
    "base_modes": base_modes,
}, StudyKind)

COMMON = {"study": Key("str", doc="the study kind", choices=tuple(KINDS)), **SHARED}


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
