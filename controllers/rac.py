"""Resolved acceleration control (RAC) of a free-floating robot with the generalized Jacobian.

Under zero momentum the hand twist is ``x_dot = J* q_dot`` (Umetani and
Yoshida's generalized Jacobian), so the hand acceleration is
``x_ddot = J* q_ddot + J*_dot q_dot``. The controller, evaluated at the
measured state, computes

    a_ref  = a_d - Kd (x_dot - x_dot_d) - Kp e     reference hand acceleration
    q_ddot = J*^+ (a_ref - J*_dot q_dot)            desired joint accelerations
    tau    = H* q_ddot + c*                         joint torques (H* q_ddot + c* = tau)

with ``e = [p - p_d; phi]``: ``phi`` is the rotation vector of ``R R_d^T``,
the rotation from the desired to the actual hand attitude, in Σ_I (taken from
the rotation matrices, not from differences of Euler angles). All in Σ_I,
twists ``[v; omega]``. For a task other than the pose (:mod:`controllers.task`:
``[task] dofs``) the law keeps the task's rows of ``e``, of the twists, of
``J*`` and of the gains (their diagonal block); a redundant arm's free joint
accelerations are the task's ``redundancy`` choice added in the null space of
the task Jacobian.

The controller owns its robot *model*: ``J*``, ``J*_dot q_dot``, ``H*`` and
``c*`` come from it (one compiled call, :meth:`Robot.control_terms`), while the
hand pose and twist come from the measured state by kinematics alone, which no
inertial parameter enters. It never sees the plant. With
``jacobian="fixed_base"`` it is the conventional RAC that ignores the base
motion: ``J`` and ``J_dot q_dot`` of the arm with its base held, same torque
law with the model's ``H*`` and ``c*``.

``J^+`` is the inverse through the singular value decomposition; when the
smallest singular value falls below a threshold it becomes damped least
squares (:class:`DampedLeastSquares`), and every command reports the smallest
singular value and the damping used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from framework.config import Key
from framework.errors import ControlError
from framework.model import Robot

from . import compiled_rac
from .gains import Gains
from .task import NullMotion, Task, hand_error, rotation_vector

JACOBIANS = ("generalized", "fixed_base")
__all__ = ["ResolvedAccelerationController", "DampedLeastSquares", "ControlSettings", "Command", "rotation_vector",
           "clip_torque"]


@dataclass(frozen=True)
class DampedLeastSquares:
    """Inverse of the Jacobian, damped near a singularity.

    With singular values ``sigma_i`` of ``J``, the solution of ``J q_ddot = r`` is
    ``V diag(sigma / (sigma^2 + lambda^2)) U^T r``, that is
    ``J^T (J J^T + lambda^2 I)^-1 r``. Away from singularities
    (``sigma_min >= threshold``) ``lambda = 0``, the exact inverse (minimum-norm
    for a redundant arm); below, the smooth ramp
    ``lambda^2 = (1 - (sigma_min / threshold)^2) max_damping^2``.
    With ``threshold = 0`` damping is off, and a Jacobian with
    ``sigma_min <= rcond sigma_max`` is refused instead of inverted.
    """

    threshold: float = 0.1
    max_damping: float = 0.05
    rcond: float = 1e-10

    def __post_init__(self):
        if self.threshold < 0 or self.max_damping < 0 or (self.threshold > 0 and self.max_damping == 0):
            raise ValueError(f"damped least squares needs threshold >= 0 and, with a threshold, max_damping > 0; "
                             f"got threshold {self.threshold}, max_damping {self.max_damping}")

    def damping(self, sigma_min: float) -> float:
        """``lambda`` for the smallest singular value ``sigma_min`` (0 above the threshold)."""
        if sigma_min >= self.threshold:
            return 0.0
        return self.max_damping * np.sqrt(1.0 - (sigma_min / self.threshold) ** 2)

    def solve(self, J: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, float, float]:
        """``(q_ddot, sigma_min, lambda)`` for ``J q_ddot = r``; ControlError if singular and undamped."""
        U, s, Vt = np.linalg.svd(J, full_matrices=False)
        sigma_min = s[-1]
        lam = self.damping(sigma_min)
        if lam == 0.0 and sigma_min <= self.rcond * s[0]:
            raise ControlError(f"the Jacobian is singular (smallest singular value {sigma_min:.3g}) and damping is "
                               "off; set a singularity threshold > 0 to use damped least squares")
        return Vt.T @ (s / (s * s + lam * lam) * (U.T @ r)), sigma_min, lam


class Command(NamedTuple):
    """One evaluation of the controller.

    ``tau`` (n,) the joint torques sent; ``error`` (6,) ``[p - p_d; phi]`` (every component, the task's free
    ones too); ``sigma_min`` the smallest singular value of the (task's) Jacobian inverted;
    ``damping`` the ``lambda`` of damped least squares (0: exact inverse);
    ``saturated`` whether a torque limit clipped the command.
    """

    tau: np.ndarray
    error: np.ndarray
    sigma_min: float
    damping: float
    saturated: bool


@dataclass(frozen=True)
class ControlSettings:
    """What a control study's ``[gains]``, ``[singularity]``, ``[control]`` and ``[task]`` sections give every
    built-in controller: the hand-error gains, the Jacobian inverse, the joint torque limits (None: unlimited), the
    task (:class:`controllers.task.Task`) and the base pose's gains of ``[gains.base]`` (None: the hand's), for a
    controller that holds the base."""

    gains: Gains
    inverse: DampedLeastSquares = DampedLeastSquares()
    torque_limit: np.ndarray | None = None
    task: Task = Task()
    base_gains: Gains | None = None


def clip_torque(tau: np.ndarray, limit: np.ndarray | None) -> tuple[np.ndarray, bool]:
    """``tau`` clipped to the symmetric ``limit`` (None: unlimited) and whether anything was clipped."""
    if limit is None:
        return tau, False
    clipped = np.clip(tau, -limit, limit)
    return clipped, bool(np.any(clipped != tau))


class ResolvedAccelerationController:
    """RAC of a free-floating robot along a desired hand path (see the module docstring).

    Parameters
    ----------
    model : Robot
        The controller's own model of the robot (nominal, identified or true).
    path : callable ``t -> HandTarget``
        Desired hand pose, twist and acceleration in Σ_I (:mod:`controllers.paths`).
    gains : Gains
        ``Kp``, ``Kd`` on the hand error (:mod:`controllers.gains`).
    jacobian : {"generalized", "fixed_base"}
        ``J*`` of the free-floating robot, or the conventional fixed-base ``J``.
    inverse : DampedLeastSquares
        How the Jacobian is inverted near singularities.
    torque_limit : array (n,) or float, optional
        Symmetric joint torque limits; commands beyond are clipped.
    task : Task
        The hand task and its redundancy resolution (default: the 6-D pose, minimum norm).
    """

    continuous = True  # a pure function of (t, x) (after reset): may be evaluated at every solver step
    SERIES = ("sigma_min", "damping")  # the diagnostics worth a column in a report's time series
    OPTIONS = {"jacobian": Key("str", "generalized", choices=JACOBIANS,
                               doc="generalized (J*, free-floating) or fixed_base (base motion ignored)")}

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings: ControlSettings):
        """The built-in ``rac`` of a control study: its ``options`` and the study's shared settings."""
        return cls(model, path, settings.gains, options["jacobian"], settings.inverse, settings.torque_limit,
                   settings.task)

    def __init__(self, model: Robot, path, gains: Gains, jacobian: str = "generalized",
                 inverse: DampedLeastSquares = DampedLeastSquares(), torque_limit=None, task: Task = Task(),
                 null_motion: NullMotion | None = None):
        if jacobian not in JACOBIANS:
            raise ValueError(f"jacobian must be one of {', '.join(JACOBIANS)}, got {jacobian!r}")
        task.check(model, "resolved acceleration control")
        self.model, self.path, self.gains, self.jacobian, self.inverse = model, path, gains, jacobian, inverse
        self.task, self.null_motion = task, null_motion or NullMotion(task)
        self.Kp, self.Kd = task.gains(gains.Kp), task.gains(gains.Kd)
        self.torque_limit = None if torque_limit is None else np.broadcast_to(np.asarray(torque_limit, float),
                                                                              (model.n,))
        self.jacobian_terms = ("J_star", "J_star_dot_qd") if jacobian == "generalized" else ("J", "J_dot_qd")

    def reset(self, t0: float, x0) -> None:
        """Fix what a redundancy resolution holds (the start state's joint centres and base attitude)."""
        self.null_motion.reset(self.model, x0)

    def evaluate(self, t: float, x) -> Command:
        """The command for measured state ``x`` at time ``t``, with what went into it."""
        return self.command(t, x)[0]

    def command(self, t: float, x) -> tuple[Command, dict]:
        """The command and the null motion's diagnostics (none unless a redundancy resolution is active)."""
        c = self.model.control_terms(x)
        target = self.path(t)
        error = hand_error(c["p"], c["R"], target)
        r = self.task.rows
        a_ref = target.accel[r] - self.Kd @ (c["twist"] - target.twist)[r] - self.Kp @ error[r]
        J, drift = c[self.jacobian_terms[0]][r], c[self.jacobian_terms[1]][r]
        try:
            qdd, sigma_min, lam = self.inverse.solve(J, a_ref - drift)
        except ControlError as exc:
            raise ControlError(f"RAC ({self.jacobian} Jacobian) at t = {t:.6g} s: {exc}") from None
        extra = {}
        if self.null_motion.active(self.model):
            null, extra = self.null_motion.acceleration(self.model, x, J, qdd, f"RAC at t = {t:.6g} s")
            qdd = qdd + null
        tau, saturated = clip_torque(c["H_star"] @ qdd + c["c_star"], self.torque_limit)
        return Command(tau, error, float(sigma_min), float(lam), saturated), extra

    def compiled_law(self):
        """The same law compiled (:func:`controllers.compiled_rac.compiled_law`; None off a straight-line path),
        for the loop to call for many runs at once (rule 7 of the controller contract)."""
        return compiled_rac.compiled_law(self)

    def loop_gain(self, plant: Robot, x) -> np.ndarray:
        """Hand acceleration produced per unit of reference acceleration, at rest at the configuration of ``x``.

        Linearising the closed loop about a rest state (velocity terms ``c*`` and the drifts vanish to first
        order) gives ``x_ddot = M a_ref`` with ``M = J*_plant H*_plant^-1 H*_model J_model^-1``; ``M = I`` for
        an exact model. :meth:`controllers.gains.Gains.error_dynamics` turns it into the linearised error
        dynamics. Uses the plant: this is analysis, not control.
        """
        x = np.array(x, dtype=float)
        plant.view(x).v_B[:], plant.view(x).w_B[:], plant.view(x).qd[:] = 0.0, 0.0, 0.0
        true, model = plant.control_terms(x), self.model.control_terms(x)
        J_model = model[self.jacobian_terms[0]]
        return true["J_star"] @ np.linalg.solve(true["H_star"], model["H_star"] @ np.linalg.pinv(J_model))

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """Joint torques for measured state ``x`` at time ``t``, and the step's diagnostics
        (``sigma_min``, ``damping``, ``saturated``; with a reactionless null space also ``base_rate``,
        ``base_angle``, ``authority``): the controller contract of :mod:`controllers.registry`."""
        command, extra = self.command(t, x)
        return command.tau, {"sigma_min": command.sigma_min, "damping": command.damping,
                             "saturated": float(command.saturated), **extra}
