"""The plant's compiled discrete step and the derivatives a model-based estimator needs, one per robot structure.

* :func:`plant_step_function`: ``plant_step(x, tau, h, params)``, :data:`SUBSTEPS` RK4 steps of the forward
  dynamics with ``tau`` held: the loop's RK4 seam (:mod:`controllers.loop`) and the EKF's prediction
  (:mod:`controllers.ekf`) step with it, so that the EKF of the true model predicts what the plant does.
* :func:`dynamics_jacobian`: ``(x, tau, params) -> (x_dot, d x_dot / dx, d x_dot / d tau)``, CasADi's forward
  derivatives of the articulated-body dynamics (the same function, name and code as NMPC's, so one compiled
  library serves both).
* :func:`conservation_function`: the total momentum and the system mass centre, the two conserved quantities
  of a free-floating robot at rest (the EKF's pseudo-measurement), with their Jacobians in ``x``.
* :func:`body_jacobian`: the derivatives of the forward dynamics and of the conserved quantities in one
  body's ten inertial parameters (the EKF that identifies that body).

All take the model's parameter vector (the inertial parameters) as an input: one compiled function serves
every model of a structure (nominal, identified, true).
"""

from __future__ import annotations

import casadi as ca

from framework.compiled import CompiledFunctions, compile_function
from framework.dynamics import PARAMS_PER_BODY
from framework.model import Robot

SUBSTEPS = 2  # RK4 substeps per interval between events: at 100 Hz the Fig. 5 task's peak error moves by 3e-12 m
# from 8 substeps (4: 2e-13 m; measured, ideal and Table 3 feedback), for half the cost of 4

_STEPS: dict[tuple, CompiledFunctions] = {}
_JACOBIANS: dict[int, ca.Function] = {}
_CONSERVED: dict[int, ca.Function] = {}
_BODIES: dict[tuple, ca.Function] = {}


def _rk4_step(forward: ca.Function, nx: int, n: int, params: int, substeps: int) -> ca.Function:
    """``plant_step(x, tau, h, params)``: ``substeps`` RK4 steps of the forward dynamics with ``tau`` held (MX
    calls of the one forward function, so its code is generated once)."""
    x, tau, h, P = ca.MX.sym("x", nx), ca.MX.sym("tau", n), ca.MX.sym("h"), ca.MX.sym("plant", params)
    f = lambda y: forward(y, tau, P)  # noqa: E731
    y, dt = x, h / substeps
    for _ in range(substeps):
        k1 = f(y)
        k2 = f(y + dt / 2 * k1)
        k3 = f(y + dt / 2 * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    name = "plant_step" if substeps == SUBSTEPS else f"plant_step_{substeps}"
    return ca.Function(name, [x, tau, h, P], [y])


def plant_step_function(plant: Robot, substeps: int = SUBSTEPS) -> ca.Function:
    """The compiled RK4 step of ``plant``'s structure (built once per structure), of ``substeps`` substeps (the
    loop's :data:`SUBSTEPS` by default)."""
    key = (id(plant._functions), substeps)
    if key not in _STEPS:
        forward = plant.symbolic("forward_dynamics")
        function = _rk4_step(forward, plant.nx, plant.n_inputs, forward.nnz_in(2), substeps)
        _STEPS[key] = CompiledFunctions([function], "plant-step")
    functions = _STEPS[key]
    return functions[next(iter(functions))]


def _symbols(model: Robot):
    forward = model.symbolic("forward_dynamics")
    return forward, ca.SX.sym("x", model.nx), ca.SX.sym("tau", model.n_inputs), ca.SX.sym("params", forward.size1_in(2))


def dynamics_jacobian(model: Robot) -> ca.Function:
    """``(x, tau, params) -> (x_dot, A, B)``: the forward dynamics and their Jacobians ``A = d x_dot / dx``
    (nx, nx) and ``B = d x_dot / d tau`` (nx, n), compiled once per structure (NMPC's function: one library)."""
    key = id(model._functions)
    if key not in _JACOBIANS:
        forward, x, tau, P = _symbols(model)
        xdot = forward(x, tau, P)
        _JACOBIANS[key] = compile_function(ca.Function(
            "nmpc_dynamics_jacobian", [x, tau, P], [xdot, ca.densify(ca.jacobian(xdot, x)),
                                                     ca.densify(ca.jacobian(xdot, tau))]), "nmpc")
    return _JACOBIANS[key]


def _conserved(model: Robot, x, P):
    """The conserved quantities of ``x`` as one vector: the total momentum (linear, then angular about Σ_I's
    origin; 6) and the system mass centre (3)."""
    h, _, com, _ = model.symbolic("momentum")(x, P)
    return ca.vertcat(h, com)


def conservation_function(model: Robot) -> ca.Function:
    """``(x, params) -> (c, C)``: the conserved quantities (:func:`_conserved`, 9) and ``C = dc/dx`` (9, nx)."""
    key = id(model._functions)
    if key not in _CONSERVED:
        _, x, _, P = _symbols(model)
        c = _conserved(model, x, P)
        _CONSERVED[key] = compile_function(ca.Function("ekf_conserved", [x, P], [c, ca.densify(ca.jacobian(c, x))]),
                                           "ekf")
    return _CONSERVED[key]


def body_jacobian(model: Robot, body: int) -> ca.Function:
    """``(x, tau, params, theta) -> (d x_dot / d theta, dc / d theta)``: the forward dynamics' (nx, 10) and the
    conserved quantities' (9, 10) derivatives in ``theta``, the ten parameters of body ``body`` (the layout of
    :meth:`framework.urdf.Inertial.vector`: mass, mass centre, inertia about it), which replace that body's
    entries of ``params``."""
    key = (id(model._functions), body)
    if key not in _BODIES:
        forward, x, tau, P = _symbols(model)
        theta = ca.SX.sym("theta", PARAMS_PER_BODY)
        start = PARAMS_PER_BODY * body
        params = ca.vertcat(P[:start], theta, P[start + PARAMS_PER_BODY:])
        xdot, c = forward(x, tau, params), _conserved(model, x, params)
        jac = ca.Function("ekf_body", [x, tau, P, theta], [ca.densify(ca.jacobian(xdot, theta)),
                                                           ca.densify(ca.jacobian(c, theta))])
        _BODIES[key] = compile_function(jac, f"ekf-body{body}", flags=["-O0"])  # (gcc: 1.4 s of CPU, at -O1 5.8)
    return _BODIES[key]


def forward_function(model: Robot) -> ca.Function:
    """The compiled forward dynamics ``(x, tau, params) -> x_dot`` of ``model``'s structure (the model's own)."""
    return model._functions["forward_dynamics"]


_THETA: list = []
MASS_FLOOR = 1e-3  # kg: the identified body's mass as the dynamics see it, at least (an estimate may pass zero)


def theta_of_pi() -> ca.Function:
    """``pi -> (theta, d theta / d pi)``: a body's parameters (:meth:`framework.urdf.Inertial.vector`'s layout: mass,
    mass centre, inertia about it) of its standard inertial parameters ``pi = (m, m c, I_O#)`` (the first moment and
    the inertia about the frame's origin, in which the momentum is linear), and their Jacobian; the mass at least
    :data:`MASS_FLOOR`."""
    if not _THETA:
        pi = ca.SX.sym("pi", PARAMS_PER_BODY)
        m = ca.fmax(pi[0], MASS_FLOOR)
        c = pi[1:4] / m
        shift = m * (ca.dot(c, c) * ca.SX.eye(3) - c @ c.T)
        I_O = ca.vertcat(ca.horzcat(pi[4], pi[5], pi[6]), ca.horzcat(pi[5], pi[7], pi[8]),
                         ca.horzcat(pi[6], pi[8], pi[9]))
        I = I_O - shift
        theta = ca.vertcat(m, c, I[0, 0], I[0, 1], I[0, 2], I[1, 1], I[1, 2], I[2, 2])
        _THETA.append(ca.Function("theta_of_pi", [pi], [theta, ca.jacobian(theta, pi)]))
    return _THETA[0]


def pi_of_theta(theta) -> list:
    """The standard inertial parameters ``(m, m c, I_O#)`` of a body's ``theta`` (mass, mass centre, inertia about
    it): the inverse of :func:`theta_of_pi`."""
    m, c = float(theta[0]), [float(v) for v in theta[1:4]]
    shift = [[m * ((c[0]**2 + c[1]**2 + c[2]**2) * (i == j) - c[i] * c[j]) for j in range(3)] for i in range(3)]
    I = [[theta[4], theta[5], theta[6]], [theta[5], theta[7], theta[8]], [theta[6], theta[8], theta[9]]]
    I_O = [[float(I[i][j]) + shift[i][j] for j in range(3)] for i in range(3)]
    return [m, m * c[0], m * c[1], m * c[2], I_O[0][0], I_O[0][1], I_O[0][2], I_O[1][1], I_O[1][2], I_O[2][2]]
