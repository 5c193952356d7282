"""The built-in RAC law as one compiled function: the loop calls it for many runs at once.

:class:`controllers.rac.ResolvedAccelerationController` spends most of a call in Python around its compiled
terms (the path, the rotation vector, the SVD). Here the same law is one CasADi expression of ``(t, x)``, with
the controller's model, the path, the gains and the torque limits as inputs, so a different payload estimate,
path or gain compiles nothing:

    law(t, x, model, path, Kp, Kd, limit) -> tau, e = [p - p_d; phi], J      the command (the controller's model)

The path is :class:`controllers.paths.StraightLinePath` (its rotation by Rodrigues' formula) and the rotation
vector is the matrix logarithm's ``atan2`` form, as in the Python law. The Jacobian is inverted exactly
(``J^T (J J^T)^-1``, the minimum-norm inverse the SVD gives undamped): the law stands for the Python one only
while damped least squares stays off, which :func:`check` tells per step from the smallest singular value
(the loop, :mod:`controllers.loop`, calls the Python law where it does not).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from framework.compiled import CompiledFunctions
from framework.model import Robot
from framework.spatial import skew

from .loop import CompiledLaw
from .paths import StraightLinePath

_CACHE: dict[tuple, CompiledFunctions] = {}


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
    """The ``law`` of ``robot``'s structure for the ``generalized`` or ``fixed_base`` Jacobian."""
    n, nx = robot.n, robot.nx
    terms = robot.symbolic("control_terms")
    t, x = ca.SX.sym("t"), ca.SX.sym("x", nx)
    P_model = ca.SX.sym("model", terms.nnz_in(1))
    path_in, Kp, Kd = ca.SX.sym("path", 20), ca.SX.sym("Kp", 6, 6), ca.SX.sym("Kd", 6, 6)
    limit = ca.SX.sym("limit", n)
    p, R, twist, J_star, J_star_dot, H_star, c_star, J_fixed, J_fixed_dot = terms(x, P_model)
    J, drift = (J_star, J_star_dot) if jacobian == "generalized" else (J_fixed, J_fixed_dot)
    p_d, R_d, twist_d, accel_d = _path_expressions(t, path_in)
    error = ca.vertcat(p - p_d, _rotation_vector(R @ R_d.T))
    a_ref = accel_d - Kd @ (twist - twist_d) - Kp @ error
    qdd = ca.solve(J, a_ref - drift) if n == 6 else J.T @ ca.solve(J @ J.T, a_ref - drift)
    tau = ca.fmin(ca.fmax(H_star @ qdd + c_star, -limit), limit)
    common = [path_in, Kp, Kd, limit]
    opts = {"cse": True}
    return [ca.Function("rac_law", [t, x, P_model, *common], [tau, error, ca.densify(J)], opts)]


def functions(robot: Robot, jacobian: str) -> CompiledFunctions:
    """The compiled functions of ``robot``'s structure (built once per structure and Jacobian, compiled lazily)."""
    key = (id(robot._functions), jacobian)
    if key not in _CACHE:
        _CACHE[key] = CompiledFunctions(build(robot, jacobian), f"rac-{jacobian}")
    return _CACHE[key]


def path_vector(path: StraightLinePath) -> np.ndarray:
    """The 20 numbers of a straight-line path the compiled law takes."""
    rotation = np.asarray(path.rotation, float)
    angle = float(np.linalg.norm(rotation))
    axis = rotation / angle if angle > 0 else np.zeros(3)
    duration = path.duration if path.duration > 0 else 1.0  # duration 0: a set point (s stays 0 for t <= 0)
    p0 = np.asarray(path.p0, float)
    if path.duration <= 0:
        return np.r_[p0, np.ravel(path.R0, order="F"), np.zeros(3), np.zeros(3), 0.0, 1e300]
    return np.r_[p0, np.ravel(path.R0, order="F"), np.asarray(path.displacement, float), axis, angle, duration]


def supports(controller) -> bool:
    """Whether the compiled law can stand in for the built-in RAC ``controller``: a straight-line path."""
    return isinstance(controller.path, StraightLinePath)


def law_inputs(controller, n: int) -> list[np.ndarray]:
    """The compiled law's inputs after ``(t, x)``: the controller's model parameters, its path, gains and torque
    limits (``n`` joints)."""
    limit = np.full(n, np.inf) if controller.torque_limit is None else np.asarray(controller.torque_limit, float)
    return [controller.model.params, path_vector(controller.path), np.ravel(controller.gains.Kp, order="F"),
            np.ravel(controller.gains.Kd, order="F"), limit]


def check(outputs: list[np.ndarray], threshold: np.ndarray, limit: np.ndarray) -> tuple[np.ndarray, dict]:
    """Where the law stands for the Python RAC, for the rows of K runs (``outputs`` the law's ``tau``, ``e``,
    ``J``; ``threshold`` (K, 1) of the damped least squares, ``limit`` (K, n) the torque limits): its smallest
    singular value at or above the threshold (above 1e-10 with damping off, where the Python law refuses a
    singular Jacobian), and the step's diagnostics ``sigma_min``, ``damping`` (0) and ``saturated``."""
    tau, J = outputs[0], outputs[2]
    sigma = np.full(len(J), np.nan)
    finite = np.isfinite(J).all(axis=(1, 2))
    if finite.any():
        sigma[finite] = np.linalg.svd(J[finite], compute_uv=False)[:, -1]
    th = threshold[:, 0]
    with np.errstate(invalid="ignore"):
        valid = np.where(th > 0, sigma >= th, sigma > 1e-10) & np.isfinite(sigma)
        saturated = np.any(np.abs(tau) >= limit, axis=1).astype(float)
    return valid, {"sigma_min": sigma, "damping": np.zeros(len(tau)), "saturated": saturated}


def compiled_law(controller) -> CompiledLaw | None:
    """The built-in RAC ``controller``'s law (:class:`controllers.loop.CompiledLaw`), None off a straight-line path."""
    if not supports(controller):
        return None
    n = controller.model.n
    limit = np.full(n, np.inf) if controller.torque_limit is None else np.asarray(controller.torque_limit, float)
    library = functions(controller.model, controller.jacobian)
    return CompiledLaw(library["rac_law"], law_inputs(controller, n), check, [np.array([controller.inverse.threshold]),
                       limit], library.symbolic["rac_law"])
