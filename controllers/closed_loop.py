"""A controller closing the loop on the plant: the public calls of the loop engine (:mod:`controllers.loop`).

The plant is always a separate :class:`~framework.model.Robot` (the true one); the controller sees only what
the feedback (:mod:`controllers.feedback`) gives it.
"""

from __future__ import annotations

import numpy as np

from framework.errors import ControlError
from framework.model import Robot

from .feedback import Feedback
from .loop import STEP_FAILURES, ClosedLoopRun, StepLog, Watch, offers, simulate_runs, tracking_errors

# loop = "reference": each controller's own call and SciPy's integrator; "compiled": compiled laws where the
# controllers offer them and, at a control rate, the plant's compiled RK4 step
LOOPS = {"reference": ("scipy", False), "compiled": ("rk4", True)}

__all__ = ["LOOPS", "STEP_FAILURES", "ClosedLoopRun", "StepLog", "Watch", "loop_gain", "simulate_closed_loop",
           "simulate_runs", "tracking_errors", "runs"]


def runs(plant: Robot, controllers: list, x0, t_end: float, control_rate_hz: float | None = None,
         feedback: Feedback | None = None, loop: str = "reference", draws: list | None = None,
         watch: Watch = Watch(), consistency: list | None = None, **solver) -> list[ClosedLoopRun]:
    """The runs of ``controllers`` on ``plant`` from ``x0`` side by side (:func:`controllers.loop.simulate_runs`),
    with the integrator and laws of ``loop`` (:data:`LOOPS`); ``consistency``: the runs whose state estimator's
    consistency is measured (default all)."""
    if loop not in LOOPS:
        raise ControlError(f"loop must be one of {', '.join(LOOPS)}, got {loop!r}")
    integrator, compiled = LOOPS[loop]
    return simulate_runs(plant, controllers, x0, t_end, control_rate_hz or None, feedback, draws,
                         integrator=integrator, compiled=compiled, watch=watch, consistency=consistency, **solver)


def simulate_closed_loop(plant: Robot, controller, x0, t_end: float, control_rate_hz: float | None = None,
                         feedback: Feedback | None = None, loop: str = "reference", draw: int | None = None,
                         watch: Watch = Watch(), **solver) -> ClosedLoopRun:
    """Simulate ``plant`` under ``controller`` (the contract of :mod:`controllers.registry`) from ``x0``.

    With a control rate the controller is called once per control step and its torque held (zero-order
    hold); every call is logged as it happens. Without one (None or 0) it is evaluated at every
    right-hand-side call, which only a controller declaring ``continuous = True`` (a pure function of the
    state) allows; its diagnostics at the output samples are then its values there. ``feedback`` (default
    ideal) is what the controller sees, with the noise of ``draw``; anything but ideal feedback needs a control
    rate. ``loop``: ``"reference"`` (the controller's Python call, SciPy's integrator) or ``"compiled"``
    (:data:`LOOPS`). ``watch`` says when the run has diverged. ``solver``: keywords of
    :func:`framework.simulate` (``method``, ``rtol``, ``atol``, ``dt``, ...).

    The run ends with its ``status`` (``"ok"``, ``"diverged"`` or ``"failed"``, with a ``message``): a loop
    that fails is a result, not an exception; a wrong argument raises.
    """
    return runs(plant, [controller], x0, t_end, control_rate_hz, feedback, loop, [draw], watch, **solver)[0]


def loop_gain(plant: Robot, controller, x) -> np.ndarray:
    """The controller's linearised loop gain at rest at ``x`` (rule 10 of the controller contract)."""
    if offers(controller, "loop_gain") is None:
        raise ControlError(f"controller {type(controller).__name__} has no linearised loop gain")
    return controller.loop_gain(plant, x)
