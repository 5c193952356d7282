"""A controller closing the loop on the plant: simulation, tracking errors, linearised loop.

The plant is always a separate :class:`~framework.model.Robot` (the true one);
the controller sees only the plant's state.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial.transform import Rotation

from framework.model import Robot
from framework.simulate import Trajectory, simulate

from .rac import ResolvedAccelerationController


@dataclass
class ClosedLoopRun:
    """A closed-loop simulation and what the controller did along it.

    ``error`` (N, 6) is ``e1..e6``: the hand position error ``p - p_d`` in Σ_I
    (m) and the roll, pitch, yaw angles (rad, ``R = Rz(yaw) Ry(pitch) Rx(roll)``)
    of the orientation error ``R R_d^T`` (desired to actual attitude, in Σ_I).
    ``sigma_min``, ``damping`` and ``saturated`` are the controller's
    diagnostics (:class:`~controllers.rac.Command`) at the output samples.
    """

    controller: ResolvedAccelerationController
    trajectory: Trajectory
    error: np.ndarray
    position_error: np.ndarray  # |p - p_d| (m)
    orientation_error: np.ndarray  # rotation angle of R R_d^T (rad)
    sigma_min: np.ndarray
    damping: np.ndarray
    saturated: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return self.trajectory.t

    @cached_property
    def metrics(self) -> dict:
        """Peak and RMS errors (RMS over the output samples), singular values, damping, saturation."""
        rms = lambda v: float(np.sqrt(np.mean(v**2)))  # noqa: E731
        return {
            "max_position_error_m": float(self.position_error.max()),
            "rms_position_error_m": rms(self.position_error),
            "final_position_error_m": float(self.position_error[-1]),
            "max_orientation_error_rad": float(self.orientation_error.max()),
            "rms_orientation_error_rad": rms(self.orientation_error),
            "final_orientation_error_rad": float(self.orientation_error[-1]),
            "min_singular_value": float(self.sigma_min.min()),
            "damped_fraction": float(np.mean(self.damping > 0)),
            "max_damping": float(self.damping.max()),
            "saturated_fraction": float(np.mean(self.saturated)),
            "max_abs_torque_Nm": np.abs(self.trajectory.tau).max(axis=0).tolist(),
            "momentum_drift": self.trajectory.momentum_drift(),
            "nfev": int(self.trajectory.solver["nfev"]),
        }


def simulate_closed_loop(plant: Robot, controller: ResolvedAccelerationController, x0, t_end: float,
                         control_rate_hz: float | None = None, **solver) -> ClosedLoopRun:
    """Simulate ``plant`` under ``controller`` from ``x0`` for ``t_end`` seconds.

    With ``control_rate_hz`` None (or 0) the controller is evaluated at every
    right-hand-side call (continuous control); otherwise it is sampled at that
    rate and its torque held (zero-order hold). ``solver``: keywords of
    :func:`framework.simulate` (``method``, ``rtol``, ``atol``, ``dt``, ...).
    """
    period = 1.0 / control_rate_hz if control_rate_hz else None
    traj = simulate(plant, x0, t_end, torque=controller, control_period=period, **solver)
    commands = [controller.evaluate(t, x) for t, x in zip(traj.t, traj.x)]
    p, R = traj.hand
    error = np.empty((len(traj.t), 6))
    angle = np.empty(len(traj.t))
    for k, t in enumerate(traj.t):
        target = controller.path(t)
        R_error = Rotation.from_matrix(R[k] @ target.R.T)
        error[k, :3] = p[k] - target.p
        error[k, 3:] = R_error.as_euler("xyz")
        angle[k] = R_error.magnitude()
    return ClosedLoopRun(controller, traj, error, np.linalg.norm(error[:, :3], axis=1), angle,
                         np.array([c.sigma_min for c in commands]), np.array([c.damping for c in commands]),
                         np.array([c.saturated for c in commands]))


def loop_gain(plant: Robot, controller: ResolvedAccelerationController, x) -> np.ndarray:
    """Hand acceleration produced per unit of reference acceleration, at rest at the configuration of ``x``.

    Linearising the closed loop about a rest state (velocity terms ``c*`` and
    the drifts vanish to first order) gives ``x_ddot = M a_ref`` with
    ``M = J*_plant H*_plant^-1 H*_model J_model^-1``; ``M = I`` for an exact
    model. :meth:`controllers.gains.Gains.error_dynamics` turns it into the
    linearised error dynamics. Uses the plant: this is analysis, not control.
    """
    x = np.array(x, dtype=float)
    x[7 + plant.n :] = 0.0
    true, model = plant.control_terms(x), controller.model.control_terms(x)
    J_model = model[controller.jacobian_terms[0]]
    return true["J_star"] @ np.linalg.solve(true["H_star"], model["H_star"] @ np.linalg.pinv(J_model))
