"""The plant's compiled discrete step and the derivatives a model-based estimator needs, one per robot structure.

* :func:`plant_step_function`: ``plant_step(x, tau, h, params)``, :data:`SUBSTEPS` RK4 steps of the forward
  dynamics with ``tau`` held: the loop's RK4 seam (:mod:`controllers.loop`) and the EKF's prediction
  (:mod:`controllers.ekf`) step with it, so that the EKF of the true model predicts what the plant does.
* :func:`dynamics_jacobian`: ``(x, tau, params) -> (x_dot, d x_dot / dx, d x_dot / d tau)``, CasADi's forward
  derivatives of the articulated-body dynamics (the same function, name and code as NMPC's, so one compiled
  library serves both).
* :func:`conservation_function`: the total momentum and the system mass centre, the two conserved quantities
  of a free-floating robot at rest (the EKF's pseudo-measurement), with their Jacobians in ``x``.

All take the model's parameter vector (the inertial parameters) as an input: one compiled function serves
every model of a structure (nominal, identified, true).
"""

from __future__ import annotations

import casadi as ca

from framework.compiled import CompiledFunctions, compile_function
from framework.model import Robot

SUBSTEPS = 2  # RK4 substeps per interval between events: at 100 Hz the Fig. 5 task's peak error moves by 3e-12 m
# from 8 substeps (4: 2e-13 m; measured, ideal and Table 3 feedback), for half the cost of 4

_STEPS: dict[tuple, CompiledFunctions] = {}
_JACOBIANS: dict[int, ca.Function] = {}
_CONSERVED: dict[int, ca.Function] = {}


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


def forward_function(model: Robot) -> ca.Function:
    """The compiled forward dynamics ``(x, tau, params) -> x_dot`` of ``model``'s structure (the model's own)."""
    return model._functions["forward_dynamics"]
