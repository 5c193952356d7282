"""Nonlinear model-predictive control (NMPC) of the hand pose of a free-floating robot.

At each control step, from the measured state ``x̂`` at time ``t``, the controller solves

    min   sum_{k=1..N} w_p |p_k - p_d(t_k)|^2 + w_R |e_R(R_k R_d(t_k)^T)|^2 + w_v |V_k - V_d(t_k)|^2
        + sum_{k=0..N-1} w_tau |tau_k|^2
    s.t.  x_0 = x̂,   x_{k+1} = F(x_k, tau_k),   |tau_k| <= tau_max

with ``t_k = t + k h``, ``p, R, V`` the hand position, rotation and twist of the state, ``e_R`` the vector of
the skew part of ``R R_d^T`` (sine of the error angle times its axis: smooth, zero at the target), and ``F``
a classical Runge-Kutta (RK4) step of length ``h`` of the controller's OWN model (nominal, identified or true)
with the torque held. Direct multiple shooting: the torques and the states of nodes 1..N are the unknowns.
``tau_0`` is sent and held (zero-order hold), so ``h`` should be the control period; the next step starts
from this solution shifted by the time elapsed (warm start).

The Hessian is Gauss-Newton (``2 J^T J`` of the cost's residuals, slightly damped: positive definite, no
second derivatives of the dynamics). Solvers: SQP (CasADi ``sqpmethod``, full steps) with its QPs solved by
HPIPM (a Riccati recursion over the stages: the fastest, measured) or qrqp; or IPOPT. The derivatives of
``F`` are chained through the RK4 stages from the compiled Jacobian of the model's forward dynamics (compiled
once per robot structure and cached on disk, like the model's own functions).

The quaternion is not renormalised within the horizon: the kinematics normalise it where they use it
(:func:`framework.spatial.quat_to_matrix`), so the RK4 drift of its norm never enters the dynamics or cost.
Torques are scaled by :data:`TORQUE_SCALE` inside the problem (decision variables of order one).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from framework.compiled import Evaluator, compile_function
from framework.config import Key
from framework.errors import ConfigError
from framework.model import Robot

TORQUE_SCALE = 100.0  # N m per unit of the problem's torque variables
SOLVERS = ("sqp_hpipm", "sqp_qrqp", "ipopt")
GAP_TOLERANCE = 1e-6  # largest shooting gap (m, rad, m/s, rad/s) of a solution that is used
# sqpmethod's stop on a vanishing step: with the exact gradient and a Gauss-Newton Hessian, a stationary point
CONVERGED = ("Search_Direction_Becomes_Too_Small",)
# Added to the state blocks of the Gauss-Newton Hessian (cost units per (m, rad, m/s)^2; the position weight is
# 1e4): they are singular (12 residuals, 25 states) and, by round-off, slightly indefinite, which broke HPIPM's
# Riccati recursion near converged points (measured on the fig5 path: 45 failed steps without, none with 1e-6 or
# 1e-3). It changes the steps, not the solution (the gradient is exact).
STATE_DAMPING = 1e-3
RESIDUALS = 12  # per node: position (3), orientation (3), hand twist (6)


@dataclass(frozen=True)
class Weights:
    """Cost weights: hand position (1/m^2), orientation (1/rad^2 on ``e_R``), hand twist (s^2/m^2, s^2/rad^2)
    and joint torque (1/(N m)^2, > 0: it keeps every QP strictly convex in the torques)."""

    position: float = 1e4
    orientation: float = 1e4
    velocity: float = 10.0
    torque: float = 1e-8

    def residual_scale(self) -> np.ndarray:
        """Square roots of the weights, one per residual of a node."""
        return np.sqrt(np.r_[[self.position] * 3, [self.orientation] * 3, [self.velocity] * 6])


class Prediction(NamedTuple):
    """The last solution: node times ``t`` (N+1,), states ``x`` (N+1, nx) and torques ``tau`` (N, n)."""

    t: np.ndarray
    x: np.ndarray
    tau: np.ndarray


def rk4(f, x, u, h: float, substeps: int):
    """``substeps`` classical Runge-Kutta steps of total length ``h`` of ``x_dot = f(x, u)``, ``u`` held."""
    dt = h / substeps
    for _ in range(substeps):
        k1 = f(x, u)
        k2 = f(x + dt / 2 * k1, u)
        k3 = f(x + dt / 2 * k2, u)
        k4 = f(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def rk4_sensitivities(fj, x, u, h: float, substeps: int):
    """RK4 step and its Jacobians ``A = dx+/dx``, ``B = dx+/du`` by the chain rule through the stages.

    ``fj(x, u) -> (x_dot, df/dx, df/du)``. With ``D = [dx/dx0, dx/du]`` and ``E = [0, I]`` each stage's
    derivative is ``dk = df/dx (D + c dk_prev) + df/du E``: four Jacobians of ``f`` per step, no Jacobian
    of the whole (much longer) RK4 expression.
    """
    nx, nu = x.shape[0], u.shape[0]
    D = ca.horzcat(ca.DM.eye(nx), ca.DM.zeros(nx, nu))
    E = ca.horzcat(ca.DM.zeros(nu, nx), ca.DM.eye(nu))
    dt = h / substeps
    for _ in range(substeps):
        stages, x_stage, D_stage = [], x, D
        for c in (0.5, 0.5, 1.0, None):
            k, fx, fu = fj(x_stage, u)
            dk = fx @ D_stage + fu @ E
            stages.append((k, dk))
            if c is not None:
                x_stage, D_stage = x + c * dt * k, D + c * dt * dk
        weights = (1, 2, 2, 1)
        x = x + dt / 6 * sum(w * k for w, (k, _) in zip(weights, stages))
        D = D + dt / 6 * sum(w * dk for w, (_, dk) in zip(weights, stages))
    return x, D[:, :nx], D[:, nx:]


class ModelFunctions(NamedTuple):
    """What the transcription needs of a model, for one step length: symbolic (for the NLP's own f and g) and
    compiled (for its derivatives and for warm starts). All take the model's parameter vector last."""

    step: ca.Function  # (x, tau, params) -> x+, SX
    step_jac: ca.Function  # (x, tau, params) -> (x+, A, B), MX over the compiled dynamics Jacobian
    residual: ca.Function  # (x, target (18), scale (12), params) -> r (12), SX
    residual_gn: ca.Function  # compiled: -> (r, 2 J^T J, 2 J^T r) of the node
    step_numeric: object  # Evaluator: (x, tau) -> x+ with the model's parameters bound


def model_functions(model: Robot, h: float, substeps: int) -> ModelFunctions:
    """The RK4 step, its sensitivities and the cost residuals of ``model`` (compiled once per structure, cached)."""
    fd, hand = model.symbolic("forward_dynamics"), model.symbolic("hand_state")
    x, tau, params = ca.SX.sym("x", model.nx), ca.SX.sym("tau", model.n), ca.SX.sym("params", fd.size1_in(2))
    xdot = fd(x, tau, params)
    fj = compile_function(ca.Function("nmpc_dynamics_jacobian", [x, tau, params],
                                      [xdot, ca.densify(ca.jacobian(xdot, x)), ca.densify(ca.jacobian(xdot, tau))]),
                          "nmpc")
    step = ca.Function("nmpc_step", [x, tau, params], [rk4(lambda a, b: fd(a, b, params), x, tau, h, substeps)])
    xm, taum, pm = ca.MX.sym("x", model.nx), ca.MX.sym("tau", model.n), ca.MX.sym("params", fd.size1_in(2))
    step_jac = ca.Function("nmpc_step_jacobian", [xm, taum, pm],
                           list(rk4_sensitivities(lambda a, b: fj(a, b, pm), xm, taum, h, substeps)))
    target, scale = ca.SX.sym("target", 18), ca.SX.sym("scale", RESIDUALS)
    p, R, twist = hand(x, params)
    M = R @ ca.reshape(target[3:12], 3, 3).T
    e_R = 0.5 * ca.vertcat(M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])
    r = scale * ca.vertcat(p - target[:3], e_R, twist - target[12:])
    J = ca.jacobian(r, x)
    inputs = [x, target, scale, params]
    residual = ca.Function("nmpc_residual", inputs, [r])
    # -O0 for these two (about 5 000 and 130 calls in ffsr all): 3 s less of compiling, 0.02 s more of running,
    # bit-identical results (measured); the dynamics' Jacobian (12 000 calls) stays at -O1
    residual_gn = compile_function(ca.Function("nmpc_residual_gn", inputs,
                                               [r, ca.densify(2 * J.T @ J), ca.densify(2 * J.T @ r)]), "nmpc",
                                   flags=["-O0"])
    numeric = Evaluator(compile_function(step, "nmpc", flags=["-O0"]), {2: model.params}).call
    return ModelFunctions(step, step_jac, residual, residual_gn, numeric)


class Transcription(NamedTuple):
    """The multiple-shooting NLP in ``w = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]`` (``u = tau / TORQUE_SCALE``)
    with parameters ``p = [x̂, targets]``: the measured state and the targets of nodes 1..N (``p_d``, ``R_d`` by
    columns, ``V_d``: 18 each). ``nlp`` is the symbolic problem (what ``nlpsol`` is built on; IPOPT's line
    search evaluates it); the functions give its derivatives from the compiled ones: objective and gradient,
    constraints and Jacobian, and the Gauss-Newton Hessian."""

    nlp: dict
    objective: ca.Function  # (w, p) -> (f, grad f)
    constraints: ca.Function  # (w, p) -> (g, jac g)
    hessian: ca.Function  # (w, p, lam_f, lam_g) -> lam_f * Gauss-Newton Hessian (full, symmetric)


def stage_jacobian(A, B, N: int, nx: int, n: int):
    """The sparse Jacobian of the gaps ``F(x_k, u_k) - x_{k+1}`` in ``w``: rows ``[.. A_k B_k -I ..]`` (no
    ``A_0``: ``x_0`` is the measurement, a parameter)."""
    nz = nx + n
    rows = []
    for k in range(N):
        blocks = ([A[:, k * nx : (k + 1) * nx]] if k else []) + [B[:, k * n : (k + 1) * n], -ca.MX(ca.DM.eye(nx))]
        left, right = max(k * nz - nx, 0), (N - k - 1) * nz
        rows.append(ca.horzcat(*([ca.MX(nx, left)] if left else []), *blocks, *([ca.MX(nx, right)] if right else [])))
    return ca.vertcat(*rows)


def transcribe(fn: ModelFunctions, params: np.ndarray, N: int, nx: int, n: int, weights: Weights) -> Transcription:
    """Direct multiple shooting of the tracking problem (module docstring) over ``N`` intervals; the model's
    parameters ``params`` are constants of it (the controller's model fixes them)."""
    nz = nx + n
    w, p = ca.MX.sym("w", N * nz), ca.MX.sym("p", nx + 18 * N)
    U = [w[k * nz : k * nz + n] for k in range(N)]
    X = [p[:nx]] + [w[k * nz + n : (k + 1) * nz] for k in range(N)]
    X0, X1, Um = ca.horzcat(*X[:-1]), ca.horzcat(*X[1:]), ca.horzcat(*U)
    T, P, scale = ca.reshape(p[nx:], 18, N), ca.DM(params), ca.DM(weights.residual_scale())
    w_u = weights.torque * TORQUE_SCALE**2
    effort = w_u * ca.sumsqr(Um)
    f = ca.sumsqr(fn.residual.map(N)(X1, T, scale, P)) + effort
    g = ca.vec(fn.step.map(N)(X0, TORQUE_SCALE * Um, P) - X1)
    Xn, A, B = fn.step_jac.map(N)(X0, TORQUE_SCALE * Um, P)
    r, H, grad = fn.residual_gn.map(N)(X1, T, scale, P)
    grad_f = ca.densify(ca.vertcat(*[ca.vertcat(2 * w_u * U[k], grad[:, k]) for k in range(N)]))
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", N * nx)
    effort_hessian = ca.MX(2 * w_u * ca.DM.eye(n))
    damping = ca.MX(STATE_DAMPING * ca.DM.eye(nx))
    blocks = [b for k in range(N) for b in (effort_hessian, H[:, k * nx : (k + 1) * nx] + damping)]
    return Transcription(
        {"x": w, "p": p, "f": f, "g": g},
        ca.Function("nmpc_objective", [w, p], [ca.sumsqr(r) + effort, grad_f]),
        ca.Function("nmpc_constraints", [w, p], [ca.vec(Xn - X1), stage_jacobian(A, TORQUE_SCALE * B, N, nx, n)]),
        ca.Function("nmpc_hessian", [w, p, lam_f, lam_g], [lam_f * ca.diagcat(*blocks)]))


def solver_options(solver: str, tr: Transcription, N: int, nx: int, n: int, max_iter: int, tolerance: float):
    """``(plugin, options)`` of ``nlpsol`` for one of :data:`SOLVERS`, with the transcription's derivatives."""
    common = {"print_time": False, "calc_lam_p": False}
    w, p = tr.nlp["x"], tr.nlp["p"]
    if solver == "ipopt":
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", N * nx)
        return "ipopt", {**common, "grad_f": tr.objective, "jac_g": tr.constraints,
                         "hess_lag": ca.Function("nmpc_hessian_triu", [w, p, lam_f, lam_g],
                                                 [ca.triu(tr.hessian(w, p, lam_f, lam_g))]),
                         "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tolerance,
                                   "hessian_constant": "no", "warm_start_init_point": "yes", "mu_init": 1e-4,
                                   "constr_viol_tol": tolerance}}
    f, grad_f = tr.objective(w, p)
    g, jac_g = tr.constraints(w, p)
    # full Gauss-Newton steps (no line search: at a converged point it fails on round-off and stalls the
    # multipliers, measured); a step that leaves the shooting gaps open is refused by the controller
    qpsol, qp_options = {
        "sqp_hpipm": ("hpipm", {"N": N, "nx": [0] + [nx] * N, "nu": [n] * N + [0], "ng": [0] * (N + 1)}),
        "sqp_qrqp": ("qrqp", {"print_iter": False, "print_header": False}),
    }[solver]
    qp_options["error_on_fail"] = False  # a failed QP ends the SQP with its status (the controller judges it)
    return "sqpmethod", {**common, "qpsol": qpsol, "qpsol_options": qp_options, "max_iter": max_iter,
                         "tol_du": tolerance, "tol_pr": tolerance, "min_step_size": tolerance,
                         "max_iter_ls": 0, "print_header": False, "print_iteration": False,
                         "print_status": False, "hess_lag": tr.hessian,
                         "jac_fg": ca.Function("nmpc_jac_fg", [w, p], [f, grad_f, g, jac_g])}


class NonlinearMPC:
    """NMPC of the hand pose along a desired path, on the controller's own model (see the module docstring).

    Parameters
    ----------
    model : Robot
        The controller's model of the robot (nominal, identified or true); its parameters are fixed here.
    path : callable ``t -> HandTarget``
        Desired hand pose and twist in Σ_I (:mod:`controllers.paths`).
    horizon : int
        Shooting intervals ``N``.
    step : float
        Interval length ``h`` (s): the control period of the zero-order hold it assumes.
    weights : Weights
        Cost weights.
    solver : one of :data:`SOLVERS`
    max_iter, tolerance
        Iteration limit per control step; the solver's stopping tolerance (SQP: also on the step's size).
    torque_limit : array (n,) or float, optional
        Symmetric joint torque limits: constraints of every node, and the sent torque never exceeds them.
    substeps : int
        RK4 steps per interval.
    """

    continuous = False  # stateful (warm start): it runs at the control rate
    SERIES = ("solve_time_s", "iterations", "status_ok", "fallback", "cost")
    OPTIONS = {
        "horizon": Key("int", 10, doc="shooting intervals N (the horizon is N step_s)", minimum=1),
        "step_s": Key("float", 0.05, unit="s", doc="interval length; the control period it assumes (zero-order "
                      "hold)", minimum=1e-4),
        "substeps": Key("int", 1, doc="RK4 steps per interval", minimum=1),
        "position_weight": Key("float", 1e4, unit="1/m^2", doc="hand position error", minimum=0.0),
        "orientation_weight": Key("float", 1e4, unit="1/rad^2", doc="hand orientation error (vector of the skew "
                                  "part of R R_d^T)", minimum=0.0),
        "velocity_weight": Key("float", 10.0, unit="s^2/m^2", doc="hand twist error (linear and angular)",
                               minimum=0.0),
        "torque_weight": Key("float", 1e-8, unit="1/(N m)^2", doc="joint torque effort (> 0: strictly convex "
                             "QPs)", minimum=1e-15),
        "solver": Key("str", "sqp_hpipm", choices=SOLVERS, doc="SQP (Gauss-Newton Hessian, full steps) with "
                      "HPIPM (Riccati) or qrqp QPs, or IPOPT (same Hessian)"),
        "max_iter": Key("int", 10, doc="solver iterations per control step", minimum=1),
        "tolerance": Key("float", 1e-6, doc="the solver's stopping tolerance (SQP: primal and dual "
                         "infeasibility, or the step)", minimum=1e-14),
        "torque_limit": Key("floats", None, unit="N m", doc="symmetric joint torque limits, 1 or n numbers; "
                            "none: [control] torque_limit", minimum=1e-12),
    }

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings):
        """The built-in ``nmpc`` of a control study: its ``options``; the study's torque limits unless
        ``options.torque_limit`` is given (the RAC gains and Jacobian inverse do not apply)."""
        limit = options["torque_limit"]
        if limit is not None and len(limit) not in (1, model.n):
            raise ConfigError(f"nmpc option 'torque_limit': 1 or {model.n} numbers, got {len(limit)}")
        weights = Weights(options["position_weight"], options["orientation_weight"], options["velocity_weight"],
                          options["torque_weight"])
        return cls(model, path, options["horizon"], options["step_s"], weights, options["solver"],
                   options["max_iter"], options["tolerance"], settings.torque_limit if limit is None else limit,
                   options["substeps"])

    def __init__(self, model: Robot, path, horizon: int = 10, step: float = 0.05, weights: Weights = Weights(),
                 solver: str = "sqp_hpipm", max_iter: int = 10, tolerance: float = 1e-6, torque_limit=None,
                 substeps: int = 1):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        if horizon < 1 or substeps < 1 or max_iter < 1 or not step > 0 or not weights.torque > 0:
            raise ValueError(f"need horizon, substeps, max_iter >= 1, step > 0 and a torque weight > 0; got "
                             f"{horizon}, {substeps}, {max_iter}, {step}, {weights.torque}")
        self.model, self.path, self.N, self.h, self.weights = model, path, horizon, step, weights
        self.solver_name, self.nx, self.n = solver, model.nx, model.n
        self.torque_limit = None if torque_limit is None else np.broadcast_to(
            np.asarray(torque_limit, float), (model.n,)).copy()
        self.functions = model_functions(model, step, substeps)
        self.transcription = transcribe(self.functions, model.params, horizon, self.nx, self.n, weights)
        plugin, options = solver_options(solver, self.transcription, horizon, self.nx, self.n, max_iter, tolerance)
        self.solver = ca.nlpsol("nmpc", plugin, self.transcription.nlp, options)
        bound = np.full((horizon, self.nx + self.n), np.inf)
        if self.torque_limit is not None:
            bound[:, : self.n] = self.torque_limit / TORQUE_SCALE
        self.bound = bound.ravel()  # |w| <= bound: the torque limits (states are free)
        self.reset(0.0, None)

    def reset(self, t0: float, x0) -> None:
        """Forget the previous solution: the next step starts cold (zero torque, the model's free motion)."""
        self._last = None
        self.prediction: Prediction | None = None

    def parameters(self, t: float, x: np.ndarray) -> np.ndarray:
        """The NLP's parameters at time ``t``: the measured state, then the desired position, rotation (by
        columns) and twist of nodes 1..N."""
        nodes = (self.path(t + k * self.h) for k in range(1, self.N + 1))
        return np.concatenate([x, *(np.concatenate([d.p, d.R.ravel(order="F"), d.twist]) for d in nodes)])

    def pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        """``w`` from the states of nodes 1..N (N, nx) and the scaled torques (N, n)."""
        return np.hstack([U, X]).ravel()

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The states of nodes 1..N (N, nx) and the scaled torques (N, n) of ``w``."""
        stages = w.reshape(self.N, self.n + self.nx)
        return stages[:, self.n :], stages[:, : self.n]

    def _guess(self, t: float, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Initial ``w`` and multipliers: the last solution shifted to ``t``, or cold (zero torque, free motion)."""
        if self._last is not None:
            t_last, w, lam_w, lam_g = self._last
            shift = int(round((t - t_last) / self.h))
            if 0 <= shift < self.N:
                return self._shifted(w, lam_w, lam_g, shift)
        X, U = [x], np.zeros((self.N, self.n))
        for k in range(self.N):
            X.append(self.functions.step_numeric(X[-1], U[k]))
        return self.pack(np.array(X[1:]), U), np.zeros(self.N * (self.nx + self.n)), np.zeros(self.N * self.nx)

    def _shifted(self, w, lam_w, lam_g, shift: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``w`` and multipliers moved ``shift`` intervals on: each new tail interval holds the last torque over
        the model's RK4 step (so its gap is closed); the multipliers repeat the last stage's."""
        stages = list(w.reshape(self.N, self.n + self.nx)[shift:])
        for _ in range(shift):
            u, x = stages[-1][: self.n], stages[-1][self.n :]
            stages.append(np.concatenate([u, self.functions.step_numeric(x, TORQUE_SCALE * u)]))
        edge = lambda a, m: np.pad(a.reshape(self.N, m)[shift:], ((0, shift), (0, 0)), "edge").ravel()  # noqa: E731
        return np.concatenate(stages), edge(lam_w, self.n + self.nx), edge(lam_g, self.nx)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """Joint torques for measured state ``x`` at time ``t`` (the first of the plan; within the limits), and
        the step's diagnostics: ``solve_time_s``, ``iterations``, ``status_ok`` (1: converged and accepted),
        ``fallback`` (1: the solution was refused and the warm-start plan sent instead), ``cost``,
        ``saturated`` (1: a torque at its limit): the controller contract of :mod:`controllers.registry`."""
        x = np.asarray(x, dtype=float)
        w0, lam_w, lam_g = self._guess(t, x)
        start = time.perf_counter()
        sol = self.solver(x0=w0, p=self.parameters(t, x), lbx=-self.bound, ubx=self.bound, lbg=0.0, ubg=0.0,
                          lam_x0=lam_w, lam_g0=lam_g)
        elapsed = time.perf_counter() - start
        stats = self.solver.stats()
        w, cost = sol["x"].full().ravel(), float(sol["f"])
        accepted = bool(np.all(np.isfinite(w)) and np.isfinite(cost)
                        and np.max(np.abs(sol["g"].full()), initial=0.0) <= GAP_TOLERANCE)
        if accepted:
            self._last = (t, w, sol["lam_x"].full().ravel(), sol["lam_g"].full().ravel())
        else:  # a diverged or failed solve: keep to the plan it started from, and start from it again
            w, self._last = w0, (t, w0, np.zeros_like(lam_w), np.zeros_like(lam_g))
        X, U = self.unpack(w)
        tau = TORQUE_SCALE * U
        self.prediction = Prediction(t + self.h * np.arange(self.N + 1), np.vstack([x, X]), tau)
        sent, saturated = tau[0], False
        if self.torque_limit is not None:
            sent = np.clip(sent, -self.torque_limit, self.torque_limit)
            saturated = bool(np.any(np.abs(sent) >= self.torque_limit * (1 - 1e-6)))
        converged = bool(stats["success"]) or stats["return_status"] in CONVERGED
        return sent, {"solve_time_s": elapsed, "iterations": float(stats["iter_count"]),
                      "status_ok": float(converged and accepted), "fallback": float(not accepted),
                      "cost": cost if accepted else float("nan"), "saturated": float(saturated)}
