"""Controllers of free-flying robots. Each owns its own robot model; the plant is always the true robot.

* :mod:`controllers.paths`: desired hand paths (pose, twist, acceleration in Σ_I);
* :mod:`controllers.gains`: feedback gains designed with python-control on the hand-error dynamics;
* :mod:`controllers.rac`: resolved acceleration control with the generalized (or fixed-base) Jacobian;
* :mod:`controllers.closed_loop`: simulation of plant and controller, tracking errors, linearised loop.
"""

from .closed_loop import ClosedLoopRun, loop_gain, simulate_closed_loop
from .gains import Gains, from_matrices, lqr, pole_placement
from .paths import HandTarget, StraightLinePath, smooth_step
from .rac import JACOBIANS, Command, DampedLeastSquares, ResolvedAccelerationController, rotation_vector

__all__ = ["ResolvedAccelerationController", "DampedLeastSquares", "Command", "JACOBIANS", "rotation_vector",
           "Gains", "pole_placement", "lqr", "from_matrices", "StraightLinePath", "HandTarget", "smooth_step",
           "simulate_closed_loop", "ClosedLoopRun", "loop_gain"]
