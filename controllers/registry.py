"""The controller contract, and the one registry that knows the built-in controllers.

A config names a controller by a built-in name (:data:`CONTROLLERS`) or as ``"module:Class"``, imported
from the config file's folder or an installed package (:class:`framework.registry.Registry`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np

from framework.errors import ConfigError
from framework.registry import Registry


@runtime_checkable
class Controller(Protocol):
    """What a controller is (the contract a user's own class obeys; the built-ins obey it too).

    1. It is constructed as ``Class(model, path, options)``: ``model`` the controller's own
       :class:`framework.Robot` (nominal, identified or true, as the config says; the plant is never shown
       to it), ``path`` the callable ``t -> target`` with ``p`` (3,), ``R`` (3, 3), ``twist`` (6,) and
       ``accel`` (6,) of the desired hand motion in Σ_I (:mod:`controllers.paths`), ``options`` the dict of
       the config's ``[controllers.options]`` table. A class with a class method ``from_config(model, path,
       options, settings)`` is constructed through it instead, with the study's shared
       :class:`controllers.rac.ControlSettings` (gains, Jacobian inverse, torque limits), as the built-ins are.
    2. It is called as ``controller(t, x) -> tau`` (the plant's input: ``n`` finite joint torques, reaction wheels
       included, then for a robot with thrusters their wrench on the base, ``model.n_inputs`` numbers) or
       ``-> (tau, diagnostics)``
       with a dict of numbers (one number per name and step) the loop records per control step. ``x`` is the
       state estimate (the layout of :mod:`framework.layout`), read-only: it must not be modified.
    3. It has the attributes ``path`` and ``model`` it was given (``path`` is needed for the tracking errors;
       a state estimator is given ``model``, or the plant's for a controller without one).
    4. ``OPTIONS`` (optional): a dict of :class:`framework.config.Key`; the options are then checked, with
       defaults, like any other config key.
    5. ``reset(t0, x0)`` (optional) is called once before a run, with the start state.
    6. ``continuous = True`` (optional): a pure function of ``(t, x)``, which may be evaluated at every
       solver step instead of at a control rate. Otherwise it runs at a control rate (zero-order hold).
    7. ``compiled_law() -> controllers.loop.CompiledLaw | None`` (optional): the same law as one compiled
       CasADi function with its numeric inputs and a check of where it stands for the call, which the loop
       may call for many runs at once (the built-in RAC offers one).
    8. ``group(controllers)`` (optional class method): an object stepping many instances of the class at
       once (:class:`controllers.loop.Group`), e.g. the adaptive RAC's stacked least squares.
    9. ``SERIES`` (optional): the names of the diagnostics worth a column in a report's time series.
    10. ``loop_gain(plant, x) -> M`` (optional): the hand acceleration per unit of reference acceleration of
        the loop linearised at rest at ``x``, from which a study reports the linearised poles (the RACs).
    11. ``identifies`` (optional attribute): the link whose inertial parameters it learns; the loop asks its
        state estimator to estimate them too (an estimator that can: the ``ekf``'s momentum fit) and then calls
        ``adopt(t, estimate)`` at every control instant, before the step, with the estimator's estimate
        (``theta``: mass, mass centre and inertia about it; ``covariance``; ``ratio``, its consistency; ``in_force``,
        that of the model the controller holds); the controller decides what to do with it (the ``online`` RAC's
        gate) and returns the body's parameters its model now holds if they changed (None otherwise), which the
        estimator's model then takes too.
    12. ``estimation_group`` (optional attribute): a label; the runs side by side of one model, controller class
        and label may share what their state estimator computes independently of the data (the EKF's covariance).

    Everything it raises while it is called (rule 2) or reset (rule 5) ends its own run with the status
    ``"failed"`` and a message naming the controller and the call; the runs beside it go on.
    """

    model: object
    path: object

    def __call__(self, t: float, x: np.ndarray):
        ...


CONTROLLERS = Registry("controller", {
    "rac": "controllers.rac:ResolvedAccelerationController",
    "computed_torque": "controllers.computed_torque:ComputedTorque",
    "nmpc": "controllers.nmpc:NonlinearMPC",
    "adaptive": "controllers.adaptive:AdaptiveRAC",
    "online": "controllers.online:OnlineRAC",
    "reactionless": "controllers.reactionless:ReactionlessRAC",
    "coordinated": "controllers.coordinated:CoordinatedControl",
}, Controller)
BUILTIN = CONTROLLERS.names


def controller_class(type_name: str, where: str, folder: Path | None = None):
    """The class of a controller type: a built-in name or ``"module:Class"`` (searched in ``folder`` first)."""
    return CONTROLLERS.get(type_name, where, folder)


def checked_options(cls, options: dict, where: str, folder: Path | None = None) -> dict:
    """``options`` checked against the class's ``OPTIONS`` schema (defaults filled), if it declares one."""
    return CONTROLLERS.options(cls, options, where, folder, "controllers.options")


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
    except KeyboardInterrupt:
        raise
    except BaseException as exc:  # a user's constructor may fail in any way, sys.exit included
        raise ConfigError(f"{where}: controller {getattr(cls, '__name__', cls)} cannot be constructed: "
                          f"{type(exc).__name__}: {exc}") from None
