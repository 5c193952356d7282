"""Joint-space computed torque on a joint reference resolved from the hand path with the controller's own model.

The joint reference is the solution of the resolved-rate equation (Whitney 1969), closed on the
model's own hand error (closed-loop inverse kinematics, Siciliano 1990), under zero momentum with the
model's generalized Jacobian ``J*`` (Umetani and Yoshida 1989):

    q_ref_dot = J*^+(x_ref) (v_d - K e_ref),     e_ref = [p(x_ref) - p_d; phi(R(x_ref) R_d^T)]

where ``x_ref`` is the model's state along the reference: its joints ``q_ref``, and the base pose
carried by the base twist the model predicts, ``nu_b = -H_b^-1 H_bm q_ref_dot`` (zero momentum).
A wrong model therefore gives a wrong reference: the plant's base moves otherwise and its hand
misses the path even if the joints track perfectly. Differentiating ``J* q_ref_dot = v_d - K e_ref``
gives the reference acceleration

    q_ref_ddot = J*^+ (a_d - K (J* q_ref_dot - v_d) - J*_dot q_ref_dot)

(the exact derivative for a square ``J*``). For a task other than the pose (:mod:`controllers.task`) the
reference resolves the task's rows of ``e_ref``, ``v_d`` and ``J*``; where the task leaves joints over
(``n`` above its dimension) the reference adds the task's ``redundancy`` choice of null-space joint rates,
and ``q_ref_ddot`` is the derivative of the resolved rates along the reference itself, by a central
difference along its tangent (second order: the reference's curvature cancels; about 1e-10 relative with
the step :data:`ComputedTorque.DIFFERENCE_S`). The torque is the computed-torque law (Luh, Walker and Paul
1980) of the free-floating arm on the measured state,

    tau = H*(x) (q_ref_ddot + Kd (q_ref_dot - q_dot) + Kp (q_ref - q)) + c*(x),

``Kp = w^2``, ``Kd = 2 zeta w`` (every joint error a critically damped second-order system at
``zeta = 1``), with the model's ``H*``, ``c*`` (``H* q_ddot + c* = tau``).

The reference is integrated with :func:`scipy.integrate.solve_ivp` from the state given to
:meth:`ComputedTorque.reset`, in fixed one-second segments made as the run reaches them (so its
value at ``t`` does not depend on the order of the calls): the controller is then a pure function
of ``(t, x)``, ``continuous``, and may be evaluated at every solver step, as RAC is.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.integrate import solve_ivp

from framework.config import Key
from framework.errors import ConfigError, ControlError
from framework.layout import StateLayout
from framework.model import Robot

from .rac import ControlSettings, DampedLeastSquares, clip_torque
from .task import NullMotion, Task, hand_error


class Reference(NamedTuple):
    """The joint reference at one instant, in the controller's model.

    ``x`` the model's zero-momentum state along the reference (its ``q`` and ``qd`` are
    ``q_ref``, ``q_ref_dot``); ``qdd`` ``q_ref_ddot``; ``error`` ``e_ref`` (6,), the model's hand
    error of the reference against the path; ``sigma_min`` and ``damping`` of the inverse of ``J*``.
    """

    x: np.ndarray
    qdd: np.ndarray
    error: np.ndarray
    sigma_min: float
    damping: float


def position_rate(x: np.ndarray, n: int) -> np.ndarray:
    """``d/dt [r_B, quat_B, q]`` of a state: ``v_B``, ``1/2 (w_B, 0) (x) quat_B`` (Σ_I angular velocity), ``qd``."""
    s = _layout(n).view(x)
    (a, b, c), (v, w) = s.w_B, (s.quat_B[:3], s.quat_B[3])
    cross = np.array([b * v[2] - c * v[1], c * v[0] - a * v[2], a * v[1] - b * v[0]])  # w_B x v
    quat_dot = np.concatenate([0.5 * (w * s.w_B + cross), [-0.5 * (s.w_B @ v)]])
    return np.concatenate([s.v_B, quat_dot, s.qd])


@lru_cache(maxsize=None)
def _layout(n: int) -> StateLayout:
    return StateLayout(n)


class ComputedTorque:
    """Computed torque in joint space along a resolved-rate reference of the hand path (module docstring).

    Parameters
    ----------
    model : Robot
        The controller's own model (nominal, identified or true): reference, ``H*`` and ``c*``.
    path : callable ``t -> HandTarget``
        Desired hand pose, twist and acceleration in Σ_I.
    bandwidth, damping : float
        ``w`` (rad/s) and ``zeta`` of every joint's error dynamics.
    reference_gain : float
        ``K`` (1/s) pulling the reference's hand back onto the path (0: open-loop resolved rates).
    inverse : DampedLeastSquares
        How ``J*`` is inverted near singularities.
    torque_limit : array (n,) or float, optional
        Symmetric joint torque limits; commands beyond are clipped.
    task : Task
        The hand task and its redundancy resolution (default: the 6-D pose, minimum norm).
    """

    continuous = True  # the reference is a fixed function of t once reset: the command is a function of (t, x)
    SERIES = ("sigma_min", "damping", "joint_error", "reference_error")
    OPTIONS = {
        "bandwidth": Key("float", 10.0, unit="rad/s", minimum=0.0, doc="w: natural frequency of every joint's error "
                         "dynamics (Kp = w^2, Kd = 2 zeta w)"),
        "damping": Key("float", 1.0, minimum=0.0, doc="zeta: damping ratio of every joint's error dynamics"),
        "reference_gain": Key("float", 10.0, unit="1/s", minimum=0.0, doc="K of the resolved-rate reference: pulls "
                              "the model's hand back onto the path (0: open-loop resolved rates)"),
    }
    SEGMENT_S = 1.0  # length of each integrated piece of the reference
    TOLERANCES = {"rtol": 1e-11, "atol": 1e-12}  # of the reference integration
    DIFFERENCE_S = 1e-5  # the central difference of the resolved rates of a redundant task (s)

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings: ControlSettings):
        """The built-in ``computed_torque`` of a control study: its ``options``; of the study's shared settings
        the Jacobian inverse and the torque limits (the hand-error gains are RAC's and not used here)."""
        for key in ("bandwidth", "damping"):
            if not options[key] > 0:
                raise ConfigError(f"computed_torque [controllers.options] key '{key}': must be positive (a stable "
                                  f"joint error), got {options[key]!r}")
        return cls(model, path, options["bandwidth"], options["damping"], options["reference_gain"],
                   settings.inverse, settings.torque_limit, settings.task)

    def __init__(self, model: Robot, path, bandwidth: float = 10.0, damping: float = 1.0,
                 reference_gain: float = 10.0, inverse: DampedLeastSquares = DampedLeastSquares(), torque_limit=None,
                 task: Task = Task()):
        for name, value, floor in (("bandwidth", bandwidth, 0.0), ("damping", damping, 0.0)):
            if not (np.isfinite(value) and value > floor):
                raise ValueError(f"{name} must be finite and positive, got {value}")
        if not (np.isfinite(reference_gain) and reference_gain >= 0):
            raise ValueError(f"reference_gain must be finite and >= 0, got {reference_gain}")
        task.check(model, "a joint reference")
        self.model, self.path, self.inverse, self.task, self.null_motion = model, path, inverse, task, NullMotion(task)
        self.Kp, self.Kd, self.K = bandwidth**2, 2.0 * damping * bandwidth, float(reference_gain)
        self.torque_limit = None if torque_limit is None else np.broadcast_to(np.asarray(torque_limit, float),
                                                                              (model.n,))
        self.t0, self.segments = None, []

    def reset(self, t0: float, x0) -> None:
        """Start the reference at the pose of ``x0`` (base pose and joints) at time ``t0``."""
        self.t0 = float(t0)
        self.start = np.array(x0, dtype=float)[self.model.layout.position]
        self.segments = []
        self.null_motion.reset(self.model, x0)

    def _resolved_rates(self, t: float, pos: np.ndarray):
        """``(x_ref, target, J*, e_ref, sigma_min, damping)`` at reference position ``pos`` and time ``t`` (``J*``
        and the error: the task's rows, the error all six)."""
        r = self.task.rows
        c = self.model.control_terms(np.concatenate([pos, np.zeros(self.model.layout.nv)]))
        target = self.path(t)
        error = hand_error(c["p"], c["R"], target)
        J = c["J_star"][r]
        try:
            qd, sigma_min, lam = self.inverse.solve(J, target.twist[r] - self.K * error[r])
        except ControlError as exc:
            raise ControlError(f"computed torque reference at t = {t:.6g} s: {exc}") from None
        if self.null_motion.active(self.model):
            qd = qd + self.null_motion.rate(self.model, np.concatenate([pos, np.zeros(6), qd]), J)
        x_ref = self.model.with_zero_momentum(np.concatenate([pos, np.zeros(6), qd]))
        return x_ref, target, J, error, float(sigma_min), float(lam)

    def _ode(self, t: float, pos: np.ndarray) -> np.ndarray:
        return position_rate(self._resolved_rates(t, pos)[0], self.model.n)

    def _segment(self, k: int):
        """The ``k``-th piece of the reference (dense output), integrating the pieces before it as needed."""
        while len(self.segments) <= k:
            i = len(self.segments)
            start = self.start if i == 0 else self.segments[-1].sol(self.segments[-1].t[-1])
            t_a = self.t0 + i * self.SEGMENT_S
            sol = solve_ivp(self._ode, (t_a, t_a + self.SEGMENT_S), start, method="DOP853", dense_output=True,
                            **self.TOLERANCES)
            if not sol.success:
                raise ControlError(f"computed torque reference from t = {t_a:.6g} s: {sol.message}")
            self.segments.append(sol)
        return self.segments[k].sol

    def reference(self, t: float) -> Reference:
        """The joint reference at time ``t`` (after :meth:`reset`; held at its start before ``t0``)."""
        if self.t0 is None:
            raise ControlError("computed torque: call reset(t0, x0) before the first command (it starts the "
                               "joint reference)")
        t = max(float(t), self.t0)
        k = int(np.floor((t - self.t0) / self.SEGMENT_S))
        pos = self._segment(k)(t)
        x_ref, target, J, error, sigma_min, lam = self._resolved_rates(t, pos)
        n, r = self.model.n, self.task.rows
        qd_ref = self.model.view(x_ref).qd
        if n == self.task.size:  # square: the exact derivative of J* q_ref_dot = v_d - K e_ref
            drift = self.model.generalized_jacobian_drift(x_ref)[r]
            rhs = target.accel[r] - self.K * (J @ qd_ref - target.twist[r]) - drift
            qdd_ref = self.inverse.solve(J, rhs)[0]
        else:  # d/dt of the resolved rates along the reference (the null-space part's rate included)
            h, rate = self.DIFFERENCE_S, position_rate(x_ref, n)
            ahead = self.model.view(self._resolved_rates(t + h, pos + h * rate)[0]).qd
            behind = self.model.view(self._resolved_rates(t - h, pos - h * rate)[0]).qd
            qdd_ref = (ahead - behind) / (2 * h)
        return Reference(x_ref, qdd_ref, error, sigma_min, lam)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """Joint torques for measured state ``x`` at time ``t``, and the step's diagnostics (``sigma_min``,
        ``damping`` of the reference's ``J*``, ``saturated``, ``joint_error`` |q_ref - q| in rad,
        ``reference_error`` |p_ref - p_d| in m, or for an orientation task the angle of ``R_ref R_d^T``): the
        controller contract of :mod:`controllers.registry`."""
        x = np.asarray(x, dtype=float)
        ref = self.reference(t)
        (q_ref, qd_ref), (q, qd) = ((v.q, v.qd) for v in (self.model.view(ref.x), self.model.view(x)))
        H, c = self.model.generalized_inertia(x)
        tau, saturated = clip_torque(H @ (ref.qdd + self.Kd * (qd_ref - qd) + self.Kp * (q_ref - q)) + c,
                                     self.torque_limit)
        tracked = ref.error[:3] if self.task.dofs != "orientation" else ref.error[3:]
        return tau, {"sigma_min": ref.sigma_min, "damping": ref.damping, "saturated": float(saturated),
                     "joint_error": float(np.linalg.norm(q_ref - q)),
                     "reference_error": float(np.linalg.norm(tracked))}
