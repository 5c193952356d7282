"""The controller contract, and the one registry that knows the built-in controllers.

A controller is a class constructed as ``Class(model, path, options)``:

* ``model``: the controller's own :class:`framework.Robot` (nominal, identified
  or true, as the config says); the plant is never shown to it;
* ``path``: the callable ``t -> target`` with ``p`` (3,), ``R`` (3, 3),
  ``twist`` (6,) and ``accel`` (6,) of the desired hand motion in Σ_I;
* ``options``: the dict of the config's ``[controllers.options]`` table.

It is called as ``controller(t, x) -> tau`` (shape ``(n,)``), or returns
``(tau, diagnostics)`` with a dict of numbers the loop records per control
step. It may define ``reset(t0, x0)`` (called once before the run), ``OPTIONS``
(a dict of :class:`framework.config.Key`: the options are then checked, with
defaults, like any other config key) and ``continuous = True`` (a pure function
of ``(t, x)`` that may be evaluated at every solver step instead of at the
control rate).

A config names a controller by a built-in name (:data:`BUILTIN`) or as
``"module:Class"``, imported from the config file's folder or an installed package.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from pathlib import Path

from framework.config import check
from framework.errors import ConfigError

BUILTIN = {
    "rac": "controllers.rac:ResolvedAccelerationController",
    "computed_torque": "controllers.computed_torque:ComputedTorque",
    "nmpc": "controllers.nmpc:NonlinearMPC",
    "adaptive": "controllers.adaptive:AdaptiveRAC",
    "reactionless": "controllers.reactionless:ReactionlessRAC",
}


def _import(spec: str, where: str, folder: Path | None):
    module_name, _, class_name = spec.partition(":")
    if not module_name or not class_name:
        raise ConfigError(f"{where}: controller type {spec!r} is neither a built-in ({', '.join(BUILTIN)}) nor "
                          "'module:Class'")
    added = folder is not None and str(folder) not in sys.path
    if added:
        sys.path.insert(0, str(folder))
    try:
        module = importlib.import_module(module_name)
    except Exception as exc:  # a user's module may fail in any way while it loads
        raise ConfigError(f"{where}: cannot import module {module_name!r} of controller type {spec!r}: "
                          f"{type(exc).__name__}: {exc}") from None
    finally:
        if added:
            sys.path.remove(str(folder))
    cls = getattr(module, class_name, None)
    if not inspect.isclass(cls):
        raise ConfigError(f"{where}: module {module_name!r} has no class {class_name!r} (controller type {spec!r})")
    return cls


def controller_class(type_name: str, where: str, folder: Path | None = None):
    """The class of a controller type: a built-in name or ``"module:Class"`` (searched in ``folder`` first)."""
    if type_name in BUILTIN:
        return _import(BUILTIN[type_name], where, None)
    if ":" not in type_name:
        raise ConfigError(f"{where}: unknown controller type {type_name!r} (built-in: {', '.join(BUILTIN)}; "
                          "or 'module:Class' for your own)")
    return _import(type_name, where, folder)


def checked_options(cls, options: dict, where: str, folder: Path | None = None) -> dict:
    """``options`` checked against the class's ``OPTIONS`` schema (defaults filled), if it declares one."""
    schema = getattr(cls, "OPTIONS", None)
    if schema is None:
        return dict(options)
    return check(dict(options), schema, f"{where} [controllers.options]", folder or Path("."))


def build(cls, model, path, options: dict, where: str, settings=None):
    """``cls(model, path, options)``, or ``cls.from_config(model, path, options, settings)`` for a class that
    takes a study's shared settings (:class:`controllers.rac.ControlSettings`: gains, Jacobian inverse, torque
    limits), as the built-ins do; a failure is a config error naming the controller."""
    try:
        if settings is not None and hasattr(cls, "from_config"):
            return cls.from_config(model, path, options, settings)
        return cls(model, path, options)
    except ConfigError:
        raise
    except Exception as exc:  # a user's constructor may fail in any way
        raise ConfigError(f"{where}: controller {cls.__name__} cannot be constructed: "
                          f"{type(exc).__name__}: {exc}") from None
