"""Controllers of free-flying robots. Each owns its own robot model; the plant is always the true robot.

* :mod:`controllers.paths`: desired hand paths (pose, twist, acceleration in Σ_I);
* :mod:`controllers.gains`: feedback gains designed with python-control on the hand-error dynamics;
* :mod:`controllers.rac`: resolved acceleration control with the generalized (or fixed-base) Jacobian;
* :mod:`controllers.computed_torque`: joint-space computed torque on a resolved-rate reference of its own model;
* :mod:`controllers.reactionless`: RAC of a redundant arm whose null space keeps the base attitude still;
* :mod:`controllers.adaptive`: RAC whose model's payload is identified online (MC regressor, recursive LS);
* :mod:`controllers.closed_loop`: simulation of plant and controller, tracking errors, linearised loop.
"""

from .adaptive import AdaptiveRAC, MomentumLeastSquares
from .closed_loop import ClosedLoopRun, loop_gain, simulate_closed_loop
from .computed_torque import ComputedTorque
from .gains import Gains, from_matrices, lqr, pole_placement
from .paths import HandTarget, StraightLinePath, smooth_step
from .rac import JACOBIANS, Command, DampedLeastSquares, ResolvedAccelerationController, rotation_vector
from .reactionless import ReactionlessRAC

__all__ = ["ResolvedAccelerationController", "ComputedTorque", "ReactionlessRAC", "AdaptiveRAC", "MomentumLeastSquares",
           "DampedLeastSquares", "Command", "JACOBIANS", "rotation_vector",
           "Gains", "pole_placement", "lqr", "from_matrices", "StraightLinePath", "HandTarget", "smooth_step",
           "simulate_closed_loop", "ClosedLoopRun", "loop_gain"]
