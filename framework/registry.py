"""One registry type for every plug-in point: a name -> a built-in, or ``"module:Class"`` for one's own.

As SciPy's ``solve_ivp(method=...)`` takes a name from its ``METHODS`` map or a class: a
:class:`Registry` knows the built-ins of one plug-in point (controllers, sensors, state estimators,
identification estimators, log readers, study kinds) and imports a user's ``"module:Class"`` from the
config file's folder or an installed package. It is the only place that knows the list; an unknown name is
refused in one line listing the choices. Built-ins may be given as objects or as ``"module:attribute"``
strings (imported when first asked for, so that a registry need not import what it lists).
"""

from __future__ import annotations

import importlib
import inspect
import sys
from pathlib import Path

from .config import Key, check
from .errors import ConfigError


class Registry:
    """The built-ins of one plug-in point (``what``: e.g. "controller"), by name; ``contract`` the Protocol
    they and a user's classes obey (documentation: its docstring numbers the rules)."""

    def __init__(self, what: str, builtins: dict, contract: type | None = None):
        self.what, self.builtins, self.contract = what, dict(builtins), contract

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.builtins)

    def __contains__(self, name: str) -> bool:
        return name in self.builtins

    def __iter__(self):
        return iter(self.builtins)

    def __getitem__(self, name: str):
        """The built-in ``name`` (a KeyError for another)."""
        return self.get(name, f"the {self.what} registry") if name in self.builtins else self.builtins[name]

    def choices(self) -> str:
        return ", ".join(self.builtins)

    def get(self, name: str, where: str, folder: Path | None = None):
        """The built-in ``name``, or the class ``"module:Class"`` (its module searched in ``folder`` first); an
        unknown name or a failed import is a :class:`ConfigError` naming ``where``."""
        if not isinstance(name, str):
            raise ConfigError(f"{where}: a {self.what} type is a name ({self.choices()}) or 'module:Class', got "
                              f"{type(name).__name__} {name!r}")
        if name in self.builtins:
            value = self.builtins[name]
            return _load(value, where, None, self.what) if isinstance(value, str) else value
        if ":" not in name:
            raise ConfigError(f"{where}: unknown {self.what} type {name!r} (built-in: {self.choices()}; or "
                              "'module:Class' for your own)")
        return _load(name, where, folder, self.what)

    def all(self) -> dict:
        """Every built-in, loaded."""
        return {name: self.get(name, f"the {self.what} registry") for name in self.builtins}

    def options(self, cls, options: dict, where: str, folder: Path | None = None, table: str = "options") -> dict:
        """``options`` checked against the class's ``OPTIONS`` schema (defaults filled), if it declares one
        (messages name ``where [table]``)."""
        schema = getattr(cls, "OPTIONS", None)
        if schema is None:
            return dict(options)
        if not isinstance(schema, dict):
            raise ConfigError(f"{where}: {getattr(cls, '__name__', cls)}.OPTIONS must be a dict of "
                              f"framework.config.Key, got {type(schema).__name__}")
        for name, key in schema.items():
            if not isinstance(key, (Key, dict)):
                raise ConfigError(f"{where}: {getattr(cls, '__name__', cls)}.OPTIONS[{name!r}] must be a "
                                  f"framework.config.Key, got {type(key).__name__}")
        return check(dict(options), schema, f"{where} [{table}]", folder or Path("."))


def _load(spec: str, where: str, folder: Path | None, what: str):
    """The attribute ``Class`` of module ``module`` for ``"module:Class"``."""
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ConfigError(f"{where}: {what} type {spec!r} is neither a built-in nor 'module:Class'")
    added = folder is not None and str(folder) not in sys.path
    if added:
        sys.path.insert(0, str(folder))
    try:
        module = importlib.import_module(module_name)
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # a user's module may fail in any way while it loads, sys.exit included
        raise ConfigError(f"{where}: cannot import module {module_name!r} of {what} type {spec!r}: "
                          f"{type(exc).__name__}: {exc}") from None
    finally:
        if added:
            sys.path.remove(str(folder))
    value = getattr(module, class_name, None)
    if value is None or not (inspect.isclass(value) or inspect.ismodule(value) or callable(value)):
        raise ConfigError(f"{where}: module {module_name!r} has no class {class_name!r} ({what} type {spec!r})")
    return value
