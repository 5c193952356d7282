"""The built-in RAC law compiled together with the plant: one C call per right-hand side.

:class:`controllers.rac.ResolvedAccelerationController` spends most of a right-hand-side call in Python around
its compiled terms (the path, the rotation vector, the SVD). Here the same law is one CasADi expression of
``(t, x)``, with the controller's model, the plant, the path, the gains and the torque limits as inputs, so a
different payload estimate, path or gain compiles nothing:

    law(t, x)   -> tau, e = [p - p_d; phi], J          the command (the controller's model)
    rhs(t, x)   -> x_dot                               the plant under that command (continuous loop)
    step(x, tau, h) -> x(t + h)                        the plant over ``h`` with ``tau`` held (RK4 substeps)

The path is :class:`controllers.paths.StraightLinePath` (its rotation by Rodrigues' formula) and the rotation
vector is the matrix logarithm's ``atan2`` form, as in the Python law. The Jacobian is inverted exactly
(``J^T (J J^T)^-1``, the minimum-norm inverse the SVD gives undamped): the compiled loop is valid only while
damped least squares stays off, so :func:`needs_damping` checks the smallest singular value at the output
samples and the caller falls back to the Python loop when it is below the threshold.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np

from framework.compiled import Columns, CompiledFunctions, Evaluator
from framework.model import Robot
from framework.spatial import skew

from .paths import StraightLinePath
from .rac import ResolvedAccelerationController
from .task import Task

SUBSTEPS = 2  # RK4 substeps of one control period in ``step``: at 100 Hz the Fig. 5 task's peak error moves by
# 3e-12 m from 8 substeps (4: 2e-13 m; measured, ideal and Table 3 feedback), for half the cost of 4
_CACHE: dict[tuple, CompiledFunctions] = {}
PATH_SIZE = 26  # the path's 20 numbers and the task's mask of 6


def _path_expressions(t, path_in):
    """Desired hand position, rotation, twist and acceleration of a straight-line path, as SX of ``t``."""
    p0, R0, d = path_in[0:3], ca.reshape(path_in[3:12], 3, 3), path_in[12:15]
    axis, angle, T = path_in[15:18], path_in[18], path_in[19]
    w = 2 * ca.pi / T
    inside = ca.logic_and(t > 0, t < T)
    s = ca.if_else(t <= 0, 0, ca.if_else(t >= T, 1, t / T - ca.sin(w * t) / (2 * ca.pi)))
    sd = ca.if_else(inside, (1 - ca.cos(w * t)) / T, 0)
    sdd = ca.if_else(inside, w * ca.sin(w * t) / T, 0)
    K = skew(axis)
    R = (ca.SX.eye(3) + ca.sin(s * angle) * K + (1 - ca.cos(s * angle)) * (K @ K)) @ R0
    phi = axis * angle
    return p0 + s * d, R, ca.vertcat(sd * d, sd * phi), ca.vertcat(sdd * d, sdd * phi)


def _rotation_vector(R):
    """The rotation vector of ``R`` (the Python law's formula; the branch beyond 90 deg is not needed here)."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    w = 0.5 * ca.vertcat(R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1])
    s = ca.sqrt(ca.dot(w, w))
    return ca.if_else(s < 1e-12, w, ca.atan2(s, c) / ca.fmax(s, 1e-300) * w)


def build(robot: Robot, jacobian: str) -> list[ca.Function]:
    """``law``, ``rhs`` and ``step`` of ``robot``'s structure for the ``generalized`` or ``fixed_base`` Jacobian.

    The path input ends with the task's mask (:attr:`controllers.task.Task.mask`: 1 for a tracked component of
    ``[p; phi]``, 0 for a free one). With every component tracked the law is the pose law; otherwise it solves the
    tracked rows only, ``q_ddot = J^T W (W J J^T W + I - W)^-1 W b`` (``W`` the mask's diagonal: the minimum-norm
    solution of the tracked rows), and the gains see the tracked errors only."""
    n, nx = robot.n, robot.nx
    terms, forward = robot.symbolic("control_terms"), robot.symbolic("forward_dynamics")
    t, x = ca.SX.sym("t"), ca.SX.sym("x", nx)
    P_model, P_plant = ca.SX.sym("model", terms.nnz_in(1)), ca.SX.sym("plant", terms.nnz_in(1))
    path_in, Kp, Kd = ca.SX.sym("path", PATH_SIZE), ca.SX.sym("Kp", 6, 6), ca.SX.sym("Kd", 6, 6)
    limit = ca.SX.sym("limit", n)
    p, R, twist, J_star, J_star_dot, H_star, c_star, J_fixed, J_fixed_dot = terms(x, P_model)
    J, drift = (J_star, J_star_dot) if jacobian == "generalized" else (J_fixed, J_fixed_dot)
    p_d, R_d, twist_d, accel_d = _path_expressions(t, path_in)
    mask = path_in[20:26]
    W = ca.diag(mask)
    error = ca.vertcat(p - p_d, _rotation_vector(R @ R_d.T))
    a_ref = accel_d - Kd @ (W @ (twist - twist_d)) - Kp @ (W @ error)  # (x 1: the pose law's numbers)
    b = a_ref - drift
    pose = ca.solve(J, b) if n == 6 else J.T @ ca.solve(J @ J.T, b)
    task = J.T @ (W @ ca.solve(W @ J @ J.T @ W + ca.SX.eye(6) - W, W @ b))
    qdd = ca.if_else(ca.sum1(mask) == 6, pose, task)
    tau = ca.fmin(ca.fmax(H_star @ qdd + c_star, -limit), limit)
    common = [path_in, Kp, Kd, limit]
    opts = {"cse": True}
    law = ca.Function("rac_law", [t, x, P_model, *common], [tau, error, ca.densify(J)], opts)
    rhs = ca.Function("rac_rhs", [t, x, P_plant, P_model, *common], [forward(x, tau, P_plant)], opts)
    return [law, rhs, _rk4_step(forward, nx, n, terms.nnz_in(1))]


def _rk4_step(forward: ca.Function, nx: int, n: int, params: int) -> ca.Function:
    """``plant_step(x, tau, h, params)``: :data:`SUBSTEPS` RK4 steps of the forward dynamics with ``tau`` held
    (MX calls of the one forward function, so its code is generated once)."""
    x, tau, h, P = ca.MX.sym("x", nx), ca.MX.sym("tau", n), ca.MX.sym("h"), ca.MX.sym("plant", params)
    f = lambda y: forward(y, tau, P)  # noqa: E731
    y, dt = x, h / SUBSTEPS
    for _ in range(SUBSTEPS):
        k1 = f(y)
        k2 = f(y + dt / 2 * k1)
        k3 = f(y + dt / 2 * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("plant_step", [x, tau, h, P], [y])


def functions(robot: Robot, jacobian: str) -> CompiledFunctions:
    """The compiled functions of ``robot``'s structure (built once per structure and Jacobian, compiled lazily)."""
    key = (id(robot._functions), jacobian)
    if key not in _CACHE:
        _CACHE[key] = CompiledFunctions(build(robot, jacobian), f"rac-{jacobian}")
    return _CACHE[key]


def path_vector(path: StraightLinePath, task: Task = Task()) -> np.ndarray:
    """The :data:`PATH_SIZE` numbers of a straight-line path the compiled law takes: 20 of the path, then the
    task's mask of tracked components (the path prescribes those only)."""
    rotation = np.asarray(path.rotation, float)
    angle = float(np.linalg.norm(rotation))
    axis = rotation / angle if angle > 0 else np.zeros(3)
    duration = path.duration if path.duration > 0 else 1.0  # duration 0: a set point (s stays 0 for t <= 0)
    p0 = np.asarray(path.p0, float)
    if path.duration <= 0:
        return np.r_[p0, np.ravel(path.R0, order="F"), np.zeros(3), np.zeros(3), 0.0, 1e300, task.mask]
    return np.r_[p0, np.ravel(path.R0, order="F"), np.asarray(path.displacement, float), axis, angle, duration,
                 task.mask]


def supports(controller) -> bool:
    """Whether the compiled loop can stand in for ``controller``: exactly the built-in RAC on a straight-line path,
    for the pose task (the loop judges damping by the full Jacobian's smallest singular value) with nothing added
    in a null space."""
    return (type(controller) is ResolvedAccelerationController and isinstance(controller.path, StraightLinePath)
            and controller.task.dofs == "pose" and not controller.null_motion.active(controller.model))


def law_inputs(controller: ResolvedAccelerationController, n: int) -> list[np.ndarray]:
    """The compiled law's inputs after ``(t, x)``: the controller's model parameters, its path (with the task's
    mask), gains and torque limits (``n`` joints)."""
    limit = np.full(n, np.inf) if controller.torque_limit is None else np.asarray(controller.torque_limit, float)
    return [controller.model.params, path_vector(controller.path, controller.task),
            np.ravel(controller.gains.Kp, order="F"), np.ravel(controller.gains.Kd, order="F"), limit]


@dataclass
class CompiledRAC:
    """The compiled right-hand side of one plant under one built-in RAC controller (the continuous loop; at a
    control rate: :class:`LawColumns` and :func:`plant_steps`)."""

    plant: Robot
    controller: ResolvedAccelerationController

    @cached_property
    def _functions(self) -> CompiledFunctions:
        return functions(self.plant, self.controller.jacobian)

    @cached_property
    def rhs(self):
        """``rhs(t, x) -> x_dot`` of the plant under the law."""
        f = self._functions["rac_rhs"]
        params = [self.plant.params, *law_inputs(self.controller, self.plant.n)]
        return Evaluator(f, {2 + k: v for k, v in enumerate(params)}).call


class LawColumns:
    """The compiled law of K built-in RAC controllers (one Jacobian kind) on one plant, called for all at once:
    ``law(t, X) -> (tau (K, n), e (K, 6), J (K, 6, n))`` for their states ``X`` (K, nx)."""

    def __init__(self, plant: Robot, controllers: list):
        kinds = {c.jacobian for c in controllers}
        if len(kinds) != 1:
            raise ValueError(f"controllers stepping together need one Jacobian kind, got {sorted(kinds)}")
        self.columns = Columns(functions(plant, kinds.pop())["rac_law"], len(controllers), compile=False)
        each = [law_inputs(c, plant.n) for c in controllers]
        self.inputs = [np.array([e[i] for e in each]) for i in range(len(each[0]))]

    def __call__(self, t: float, X: np.ndarray) -> list[np.ndarray]:
        return self.columns(np.array([t]), X, *self.inputs)


def plant_steps(plant: Robot, runs: int):
    """``step(X, U, h) -> X(t + h)`` of ``runs`` plant states (runs, nx) with their torques (runs, n) held (RK4)."""
    columns = Columns(functions(plant, "generalized")["plant_step"], runs, {3: plant.params}, compile=False)
    return lambda X, U, h: columns(X, U, np.array([h]))[0]


def hand_errors(plant: Robot, paths: list[StraightLinePath], t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """``[p - p_d; phi]`` (T, K, 6) of the plant's hand against each of the K ``paths`` at times ``t`` (T,) and
    states ``x`` (T, K, nx), by the compiled law's own error (kinematics only: no inertial parameter enters)."""
    T, K = x.shape[:2]
    f = functions(plant, "generalized")["rac_law"]
    zero = np.zeros(36)
    shared = {2: plant.params, 4: zero, 5: zero, 6: np.full(plant.n, np.inf)}
    columns = Columns(f, min(T * K, 4096), shared, compile=False)
    times = np.repeat(np.asarray(t, float), K)[:, None]
    routes = np.tile(np.array([path_vector(p) for p in paths]), (T, 1))
    return columns(times, x.reshape(T * K, -1), routes)[1].reshape(T, K, 6)


def needs_damping(controller: ResolvedAccelerationController, jacobians: np.ndarray) -> tuple[np.ndarray, bool]:
    """The smallest singular value of each Jacobian (K, 6, n) (NaN for a non-finite one, of a loop that failed),
    and whether any is where the Python law would damp."""
    sigma = np.full(len(jacobians), np.nan)
    finite = np.isfinite(jacobians).all(axis=(1, 2))
    if finite.any():
        sigma[finite] = np.linalg.svd(jacobians[finite], compute_uv=False)[:, -1]
    sigma_ok = sigma[finite]
    threshold = controller.inverse.threshold
    return sigma, bool(np.any(sigma_ok < threshold)) or (threshold == 0 and bool(np.any(sigma_ok <= 1e-10)))
