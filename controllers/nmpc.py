"""Nonlinear model-predictive control (NMPC) of the hand task of a free-floating robot.

At each control step, from the measured state ``x̂`` at time ``t``, the controller solves

    min   sum_{k=1..N} w_p |p_k - p_d(t_k)|^2 + w_R |e_R(R_k R_d(t_k)^T)|^2 + w_v |V_k - V_d(t_k)|^2
        + sum_{k=0..N-1} w_tau |tau_k|^2
    s.t.  x_0 = x̂,   x_{k+1} = F(x_k, tau_k),   |tau_k| <= tau_max

with ``t_k = t + k h``, ``p, R, V`` the hand position, rotation and twist of the state, ``e_R`` the vector of
the skew part of ``R R_d^T`` (sine of the error angle times its axis: smooth, zero at the target), and ``F``
a classical Runge-Kutta (RK4) step of length ``h`` of the controller's OWN model (nominal, identified or true)
with the torque held. For a task other than the pose (:mod:`controllers.task`) the free components' terms
(position and linear velocity, or orientation and angular velocity) have zero weight; the joints a redundant
task leaves over get a cost term of their own, by the task's ``redundancy`` (:func:`model_functions`: the joint
rates, the joints' distance from their centres, or the base's angular velocity; ``redundancy_weight``). Direct
multiple shooting: the torques and the states of nodes 1..N are the unknowns. ``tau_0`` is sent and held
(zero-order hold), so ``h`` should be the control period; the next step starts from this solution shifted by
the time elapsed (warm start).

**Scaling.** The problem's torque variables are the torques divided by a scale from the robot
(:func:`torque_scale`): the largest of its joints' torque limits (the study's ``[control] torque_limit``, which
may be the robot file's efforts: then ``|u| <= 1``), else of what accelerating its joints at 1 rad/s^2 takes at
the model's straight pose, instead of the first version's 100 N m for every robot.

**Steps.** The Hessian is Gauss-Newton (``2 J^T J`` of the cost's residuals): positive semi-definite, no second
derivatives of the dynamics, regularised by :data:`STATE_DAMPING` on the states and ``torque_damping`` on the
scaled torques (Levenberg-Marquardt terms: they shorten the steps, not the solution, the gradient being exact).
The steps are full by default; ``line_search`` globalises them by a line search on the SQP's l1 merit function
(its trials evaluate the symbolic model, measured 2.5x the CPU time per step). Solvers: SQP (CasADi
``sqpmethod``) with its QPs solved by HPIPM (a Riccati recursion over the stages: the fastest, measured) or
qrqp; or IPOPT. The derivatives of ``F`` are chained through the RK4 stages from the compiled Jacobian of the
model's forward dynamics (compiled once per robot structure and cached on disk).

**Status and fallback.** Each step reports the solver's status (:data:`STATUS`), its iterations, wall and CPU
time, and whether it converged. A solution is used if it is finite and its shooting gaps are closed (converged or
not: an iterate of closed gaps is a plan of the model). Otherwise ``fallback`` decides: ``"hold"`` sends the
torque the previous plan has for this instant (the warm start), ``"rac"`` the resolved-acceleration command of the
same model, task and gains, ``"none"`` the solver's iterate as it is (a non-finite one is an error).

The quaternion is not renormalised within the horizon: the kinematics normalise it where they use it
(:func:`framework.spatial.quat_to_matrix`), so the RK4 drift of its norm never enters the dynamics or cost.

**Why the first version failed on a 7-joint arm** (the issue: no SQP step converged, NaN in the NLP's Jacobian,
1.07 m peak error with the true model). Reproduced on zoo robot 5 (7 joints, skewed axes, 10 kg payload with a
full inertia, 1051 kg base; the true model, 20 Hz): 0 % of the steps converged, 43 of 80 ended on NaN
("Non_Regular_Sensitivities") and the hand drifted to 0.91 m. The cause is the arm's redundancy: a pose task
leaves a 7-joint arm one self-motion, which moves no residual of the cost, so the Gauss-Newton Hessian's only
curvature along it was the torque effort (about 1e-4) below the state damping (1e-3): every step along it was
a short proximal one, and the first solve crawled (the step's norm fell from 1.3e-2 to 3.0e-3 in 20 iterations,
the cost from 4.69e-5 to 4.46e-5). Every step stopped at its 10 iterations, the unconverged plans were sent, the
hand left the path, and the full steps of the problems that followed reached states where the model's dynamics
are NaN. Either of two changes makes it converge: the state damping at 1e-6 (98 % of the steps) or a cost on
the self-motion (100 %, the peak error 4.1e-6 m against RAC's 1.07 mm at 20 Hz, as with the torque scale of the
first version). The second is what this module does (the redundancy residuals, weight 1e-2): without them the
zoo's redundant position tasks converged on 63-79 % of their steps even with the damping at 1e-6, with them on
every step in a median of 2 iterations, the peak error the same to 1 %; at weight 1 the error grows 40x. The
damping stays at 1e-3 (the paper robot's numbers).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import NamedTuple

import casadi as ca
import numpy as np

from framework.compiled import Evaluator, compile_function
from framework.config import Key
from framework.errors import ConfigError, ControlError
from framework.layout import StateLayout
from framework.model import Robot

from .gains import Gains
from .rac import ControlSettings, ResolvedAccelerationController
from .task import NullMotion, Task

SOLVERS = ("sqp_hpipm", "sqp_qrqp", "ipopt")
FALLBACKS = ("hold", "rac", "none")
GAP_TOLERANCE = 1e-6  # largest shooting gap (m, rad, m/s, rad/s) of a solution that is used
# sqpmethod's stop on a vanishing step: with the exact gradient and a Gauss-Newton Hessian, a stationary point
CONVERGED = ("Search_Direction_Becomes_Too_Small",)
# Each step's solver status, as the number the diagnostics carry (``status``)
STATUS = {0: "converged", 1: "not converged (gaps closed: the plan is used)", 2: "gaps left open",
          3: "not finite"}
# Added to the state blocks of the Gauss-Newton Hessian (cost units per (m, rad, m/s)^2; the position weight is
# 1e4): they are singular (12 residuals, 25 states) and, by round-off, slightly indefinite, which broke HPIPM's
# Riccati recursion near converged points (measured on the fig5 path: 45 failed steps without, none with 1e-6 or
# 1e-3). It changes the steps, not the solution (the gradient is exact), as long as every direction of the states
# has a curvature of its own well above it: a redundant arm's self-motion has one only through the redundancy
# residuals (module docstring: without them no step of a 7-joint arm converged in 10 iterations).
STATE_DAMPING = 1e-3
RESIDUALS = 12  # per node: position (3), orientation (3), hand twist (6)
TASK_RESIDUALS = {"pose": range(12), "position": (0, 1, 2, 6, 7, 8), "orientation": (3, 4, 5, 9, 10, 11)}


@dataclass(frozen=True)
class Weights:
    """Cost weights: hand position (1/m^2), orientation (1/rad^2 on ``e_R``), hand twist (s^2/m^2, s^2/rad^2),
    joint torque (1/(N m)^2, > 0: it keeps every QP strictly convex in the torques) and, for a redundant task, the
    joints it leaves over (:func:`model_functions`: s^2/rad^2 on the joint rates, 1/rad^2 on the joints' distance
    from their centres, s^2/rad^2 on the base's angular velocity)."""

    position: float = 1e4
    orientation: float = 1e4
    velocity: float = 10.0
    torque: float = 1e-8
    redundancy: float = 1e-2

    def residual_scale(self, task: Task = Task(), extra: int = 0) -> np.ndarray:
        """Square roots of the weights, one per residual of a node (the hand's twelve, then ``extra`` of a
        redundant task's joints, :func:`model_functions`); zero for the task's free components."""
        scale = np.sqrt(np.r_[[self.position] * 3, [self.orientation] * 3, [self.velocity] * 6])
        keep = np.zeros(RESIDUALS, bool)
        keep[list(TASK_RESIDUALS[task.dofs])] = True
        return np.r_[np.where(keep, scale, 0.0), np.full(extra, np.sqrt(self.redundancy))]


def torque_scale(model: Robot, limit: np.ndarray | None) -> np.ndarray:
    """N m per unit of the problem's torque variables, one number for every joint: the largest of the joints'
    torque limits where they have them, else of the torques that accelerate the joints at 1 rad/s^2 at the
    model's straight pose (row sums of ``|H*|``). One scale for all: per-joint scales (the paper robot's span
    10 to 1600 N m) made HPIPM's QPs 20 times slower there (21 ms against 1 ms per step, measured)."""
    H, _ = model.generalized_inertia(model.rest_state())
    scale = np.abs(H).sum(axis=1)
    if limit is not None:
        scale = np.where(np.isfinite(limit), limit, scale)
    return np.full(model.n, float(scale.max()))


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
    """What the transcription needs of a model, for one step length: symbolic (for the NLP's own f and g: nlpsol
    differentiates them when it is built, which a compiled function without derivatives does not allow; the
    SQP's line search evaluates them, in CasADi's virtual machine) and compiled (for their derivatives and for warm
    starts). All take the model's parameter vector last."""

    step: ca.Function  # (x, tau, params) -> x+, SX
    step_jac: ca.Function  # (x, tau, params) -> (x+, A, B), MX over the compiled dynamics Jacobian
    residual: ca.Function  # (x, target (18 + centres), scale (12 + extra), params) -> r, SX
    residual_gn: ca.Function  # compiled: -> (r, 2 J^T J, 2 J^T r) of the node
    step_numeric: object  # Evaluator: (x, tau) -> x+ with the model's parameters bound


def model_functions(model: Robot, h: float, substeps: int, redundancy: str | None = None) -> ModelFunctions:
    """The RK4 step, its sensitivities and the cost residuals of ``model`` (compiled once per structure, cached).

    ``redundancy`` (a redundant task's :attr:`~controllers.task.Task.redundancy`; None: none) adds residuals to
    every node after the twelve of the hand: ``qd`` (minimum_norm: the joint rates), ``q - q_c`` (joint_centring;
    the centres ``q_c`` follow the 18 numbers of the node's target) or ``w_B`` (reactionless: the base's angular
    velocity), so that the joints the task leaves over have a cost of their own (module docstring)."""
    fd, hand = model.symbolic("forward_dynamics"), model.symbolic("hand_state")
    x, tau, params = ca.SX.sym("x", model.nx), ca.SX.sym("tau", model.n), ca.SX.sym("params", fd.size1_in(2))
    xdot = fd(x, tau, params)
    fj = compile_function(ca.Function("nmpc_dynamics_jacobian", [x, tau, params],
                                      [xdot, ca.densify(ca.jacobian(xdot, x)), ca.densify(ca.jacobian(xdot, tau))]),
                          "nmpc")  # (-O1: the EKF's hot Jacobian too, controllers.discrete: one library)
    step = ca.Function("nmpc_step", [x, tau, params], [rk4(lambda a, b: fd(a, b, params), x, tau, h, substeps)])
    xm, taum, pm = ca.MX.sym("x", model.nx), ca.MX.sym("tau", model.n), ca.MX.sym("params", fd.size1_in(2))
    step_jac = ca.Function("nmpc_step_jacobian", [xm, taum, pm],
                           list(rk4_sensitivities(lambda a, b: fj(a, b, pm), xm, taum, h, substeps)))
    n = model.n
    target = ca.SX.sym("target", target_size(n, redundancy))
    scale = ca.SX.sym("scale", RESIDUALS + extra_residuals(n, redundancy))
    p, R, twist = hand(x, params)
    M = R @ ca.reshape(target[3:12], 3, 3).T
    e_R = 0.5 * ca.vertcat(M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1])
    state = StateLayout(n).view(x)
    extra = {None: lambda: [], "minimum_norm": lambda: [state.qd], "joint_centring": lambda: [state.q - target[18:]],
             "reactionless": lambda: [state.w_B]}[redundancy]()
    r = scale * ca.vertcat(p - target[:3], e_R, twist - target[12:18], *extra)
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


def target_size(n: int, redundancy: str | None) -> int:
    """Numbers per node of the NLP's targets: the hand's 18, and the joint centres for joint centring."""
    return 18 + (n if redundancy == "joint_centring" else 0)


def extra_residuals(n: int, redundancy: str | None) -> int:
    """Residuals per node beyond the hand's twelve (:func:`model_functions`)."""
    return {None: 0, "minimum_norm": n, "joint_centring": n, "reactionless": 3}[redundancy]


class Transcription(NamedTuple):
    """The multiple-shooting NLP in ``w = [u_0, x_1, u_1, x_2, ..., u_{N-1}, x_N]`` (``u = tau / tau_scale``)
    with parameters ``p = [x̂, targets]``: the measured state and the targets of nodes 1..N (``p_d``, ``R_d`` by
    columns, ``V_d``: 18 each; then, for joint centring, the joints' centres). ``nlp`` is the symbolic problem (what
    ``nlpsol`` is built on; the line searches evaluate it); the functions give its derivatives from the compiled
    ones: objective and gradient, constraints and Jacobian, and the Gauss-Newton Hessian."""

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


def transcribe(fn: ModelFunctions, params: np.ndarray, N: int, nx: int, n: int, weights: Weights,
               tau_scale: np.ndarray, task: Task = Task(), torque_damping: float = 0.0,
               redundancy: str | None = None) -> Transcription:
    """Direct multiple shooting of the tracking problem (module docstring) over ``N`` intervals; the model's
    parameters ``params`` and the torque scale ``tau_scale`` (n,) are constants of it. ``torque_damping`` is added
    to the Hessian's blocks of the scaled torques (Levenberg-Marquardt)."""
    nz = nx + n
    size = target_size(n, redundancy)
    w, p = ca.MX.sym("w", N * nz), ca.MX.sym("p", nx + size * N)
    U = [w[k * nz : k * nz + n] for k in range(N)]
    X = [p[:nx]] + [w[k * nz + n : (k + 1) * nz] for k in range(N)]
    X0, X1, Um = ca.horzcat(*X[:-1]), ca.horzcat(*X[1:]), ca.horzcat(*U)
    T, P = ca.reshape(p[nx:], size, N), ca.DM(params)
    scale = ca.DM(weights.residual_scale(task, extra_residuals(n, redundancy)))
    S = ca.diag(ca.DM(tau_scale))
    w_u = weights.torque * ca.DM(np.asarray(tau_scale, float) ** 2)  # per scaled torque variable
    effort = ca.sumsqr(ca.diag(ca.sqrt(w_u)) @ Um)
    f = ca.sumsqr(fn.residual.map(N)(X1, T, scale, P)) + effort
    g = ca.vec(fn.step.map(N)(X0, S @ Um, P) - X1)
    Xn, A, B = fn.step_jac.map(N)(X0, S @ Um, P)
    r, H, grad = fn.residual_gn.map(N)(X1, T, scale, P)
    grad_f = ca.densify(ca.vertcat(*[ca.vertcat(2 * w_u * U[k], grad[:, k]) for k in range(N)]))
    lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", N * nx)
    effort_hessian = ca.MX(ca.diag(2 * w_u + torque_damping))
    damping = ca.MX(STATE_DAMPING * ca.DM.eye(nx))
    blocks = [b for k in range(N) for b in (effort_hessian, H[:, k * nx : (k + 1) * nx] + damping)]
    B_scaled = ca.horzcat(*[B[:, k * n : (k + 1) * n] @ S for k in range(N)])
    return Transcription(
        {"x": w, "p": p, "f": f, "g": g},
        ca.Function("nmpc_objective", [w, p], [ca.sumsqr(r) + effort, grad_f]),
        ca.Function("nmpc_constraints", [w, p], [ca.vec(Xn - X1), stage_jacobian(A, B_scaled, N, nx, n)]),
        ca.Function("nmpc_hessian", [w, p, lam_f, lam_g], [lam_f * ca.diagcat(*blocks)]))


def solver_options(solver: str, tr: Transcription, N: int, nx: int, n: int, max_iter: int, tolerance: float,
                   line_search: int = 0):
    """``(plugin, options)`` of ``nlpsol`` for one of :data:`SOLVERS`, with the transcription's derivatives;
    ``line_search``: the SQP's line-search trials on its merit function (0: full steps)."""
    common = {"print_time": False, "calc_lam_p": False, "show_eval_warnings": False}  # (its status says)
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
    # a step that leaves the shooting gaps open is refused by the controller
    qpsol, qp_options = {
        "sqp_hpipm": ("hpipm", {"N": N, "nx": [0] + [nx] * N, "nu": [n] * N + [0], "ng": [0] * (N + 1)}),
        "sqp_qrqp": ("qrqp", {"print_iter": False, "print_header": False}),
    }[solver]
    qp_options["error_on_fail"] = False  # a failed QP ends the SQP with its status (the controller judges it)
    return "sqpmethod", {**common, "qpsol": qpsol, "qpsol_options": qp_options, "max_iter": max_iter,
                         "tol_du": tolerance, "tol_pr": tolerance, "min_step_size": tolerance,
                         "max_iter_ls": line_search, "print_header": False, "print_iteration": False,
                         "print_status": False, "hess_lag": tr.hessian,
                         "jac_fg": ca.Function("nmpc_jac_fg", [w, p], [f, grad_f, g, jac_g])}


class NonlinearMPC:
    """NMPC of the hand task along a desired path, on the controller's own model (see the module docstring).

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
    task : Task
        The hand task (its free components have no weight).
    fallback : one of :data:`FALLBACKS`
        What is sent when a step's solution cannot be used (module docstring).
    gains : Gains, optional
        The hand-error gains of the ``"rac"`` fallback (needed for it).
    line_search : int
        The SQP's line-search trials per iteration (0: full steps, the default).
    torque_damping : float
        Levenberg-Marquardt term on the scaled torques' Hessian blocks.
    """

    continuous = False  # stateful (warm start): it runs at the control rate
    SERIES = ("solve_time_s", "iterations", "converged", "status", "fallback", "cost")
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
        "redundancy_weight": Key("float", 1e-2, minimum=0.0, doc="a redundant task ([task] redundancy): weight of "
                                 "the joint rates (minimum_norm, s^2/rad^2), of the joints' distance from their "
                                 "centres (joint_centring, 1/rad^2) or of the base's angular velocity (reactionless, "
                                 "s^2/rad^2) at every node"),
        "solver": Key("str", "sqp_hpipm", choices=SOLVERS, doc="SQP (Gauss-Newton Hessian, regularised steps) with "
                      "HPIPM (Riccati) or qrqp QPs, or IPOPT (same Hessian)"),
        "max_iter": Key("int", 10, doc="solver iterations per control step", minimum=1),
        "tolerance": Key("float", 1e-6, doc="the solver's stopping tolerance (SQP: primal and dual "
                         "infeasibility, or the step)", minimum=1e-14),
        "line_search": Key("int", 0, minimum=0, doc="SQP line-search trials per iteration on the l1 merit "
                           "function (each shortens the step; 0: full Gauss-Newton steps, regularised; a trial "
                           "evaluates the model in CasADi's virtual machine: measured 2.5x the CPU time per step)"),
        "torque_damping": Key("float", 0.0, minimum=0.0, doc="Levenberg-Marquardt term added to the Hessian of "
                              "the scaled torques (shorter steps, the same solution)"),
        "fallback": Key("str", "hold", choices=FALLBACKS, doc="a step whose solution cannot be used (not finite, "
                        "gaps open): hold (the previous plan's torque for this instant), rac (the RAC command of "
                        "the same model, task and [gains]) or none (the solver's iterate as it is)"),
        "torque_limit": Key("floats", None, unit="N m", doc="symmetric joint torque limits, 1 or n numbers; "
                            "none: [control] torque_limit", minimum=1e-12),
    }

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings: ControlSettings):
        """The built-in ``nmpc`` of a control study: its ``options``; the study's torque limits unless
        ``options.torque_limit`` is given, its task, and its gains for the ``"rac"`` fallback."""
        limit = options["torque_limit"]
        if limit is not None and len(limit) not in (1, model.n):
            raise ConfigError(f"nmpc option 'torque_limit': 1 or {model.n} numbers, got {len(limit)}")
        weights = Weights(options["position_weight"], options["orientation_weight"], options["velocity_weight"],
                          options["torque_weight"], options["redundancy_weight"])
        return cls(model, path, options["horizon"], options["step_s"], weights, options["solver"],
                   options["max_iter"], options["tolerance"], settings.torque_limit if limit is None else limit,
                   options["substeps"], settings.task, options["fallback"], settings.gains, options["line_search"],
                   options["torque_damping"])

    def __init__(self, model: Robot, path, horizon: int = 10, step: float = 0.05, weights: Weights = Weights(),
                 solver: str = "sqp_hpipm", max_iter: int = 10, tolerance: float = 1e-6, torque_limit=None,
                 substeps: int = 1, task: Task = Task(), fallback: str = "hold", gains: Gains | None = None,
                 line_search: int = 0, torque_damping: float = 0.0):
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {', '.join(SOLVERS)}, got {solver!r}")
        if fallback not in FALLBACKS:
            raise ValueError(f"fallback must be one of {', '.join(FALLBACKS)}, got {fallback!r}")
        if horizon < 1 or substeps < 1 or max_iter < 1 or not step > 0 or not weights.torque > 0:
            raise ValueError(f"need horizon, substeps, max_iter >= 1, step > 0 and a torque weight > 0; got "
                             f"{horizon}, {substeps}, {max_iter}, {step}, {weights.torque}")
        task.check(model, "model-predictive control")
        self.model, self.path, self.N, self.h, self.weights, self.task = model, path, horizon, step, weights, task
        self.solver_name, self.nx, self.n, self.fallback = solver, model.nx, model.n, fallback
        self.torque_limit = None if torque_limit is None else np.broadcast_to(
            np.asarray(torque_limit, float), (model.n,)).copy()
        if fallback == "rac" and gains is None:
            raise ValueError("the rac fallback needs the hand-error gains (gains=...)")
        self.rac = None if fallback != "rac" else ResolvedAccelerationController(
            model, path, gains, torque_limit=self.torque_limit, task=task)
        self.tau_scale = torque_scale(model, self.torque_limit)
        self.redundancy = task.redundancy if task.redundant(model) else None
        self.null_motion = NullMotion(task)  # (for the joint centres it holds)
        self.functions = model_functions(model, step, substeps, self.redundancy)
        self.transcription = transcribe(self.functions, model.params, horizon, self.nx, self.n, weights,
                                        self.tau_scale, task, torque_damping, self.redundancy)
        plugin, options = solver_options(solver, self.transcription, horizon, self.nx, self.n, max_iter, tolerance,
                                         line_search)
        self.solver = ca.nlpsol("nmpc", plugin, self.transcription.nlp, options)
        bound = np.full((horizon, self.nx + self.n), np.inf)
        if self.torque_limit is not None:
            bound[:, : self.n] = self.torque_limit / self.tau_scale
        self.bound = bound.ravel()  # |w| <= bound: the torque limits (states are free)
        self.statuses: list[str] = []  # the solver's own status text of every step
        self.reset(0.0, None)

    def reset(self, t0: float, x0) -> None:
        """Forget the previous solution: the next step starts cold (zero torque, the model's free motion)."""
        self._last = None
        self.prediction: Prediction | None = None
        self.statuses = []
        if x0 is not None:
            self.null_motion.reset(self.model, x0)
            if self.rac is not None:
                self.rac.reset(t0, x0)

    def parameters(self, t: float, x: np.ndarray) -> np.ndarray:
        """The NLP's parameters at time ``t``: the measured state, then the desired position, rotation (by
        columns) and twist of nodes 1..N (and, for joint centring, the joints' centres)."""
        nodes = (self.path(t + k * self.h) for k in range(1, self.N + 1))
        if self.redundancy == "joint_centring":
            self.null_motion.ready("nmpc")
            centre = self.null_motion.centre
        else:
            centre = np.zeros(0)
        return np.concatenate([x, *(np.concatenate([d.p, d.R.ravel(order="F"), d.twist, centre]) for d in nodes)])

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
            stages.append(np.concatenate([u, self.functions.step_numeric(x, self.tau_scale * u)]))
        edge = lambda a, m: np.pad(a.reshape(self.N, m)[shift:], ((0, shift), (0, 0)), "edge").ravel()  # noqa: E731
        return np.concatenate(stages), edge(lam_w, self.n + self.nx), edge(lam_g, self.nx)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """Joint torques for measured state ``x`` at time ``t`` (the first of the plan; within the limits), and
        the step's diagnostics: ``solve_time_s`` and ``cpu_time_s`` of the solve, ``iterations``, ``converged``
        (1: the solver converged), ``status`` (a key of :data:`STATUS`), ``fallback`` (1: the solution could not
        be used and the fallback's command was sent), ``cost`` (NaN unless used), ``saturated`` (1: a torque at its
        limit): the controller contract of :mod:`controllers.registry`."""
        x = np.asarray(x, dtype=float)
        w0, lam_w, lam_g = self._guess(t, x)
        start, cpu = time.perf_counter(), time.process_time()
        sol = self.solver(x0=w0, p=self.parameters(t, x), lbx=-self.bound, ubx=self.bound, lbg=0.0, ubg=0.0,
                          lam_x0=lam_w, lam_g0=lam_g)
        elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
        stats = self.solver.stats()
        self.statuses.append(str(stats["return_status"]))
        w, cost = sol["x"].full().ravel(), float(sol["f"])
        converged = bool(stats["success"]) or stats["return_status"] in CONVERGED
        finite = bool(np.all(np.isfinite(w)) and np.isfinite(cost))
        closed = finite and np.max(np.abs(sol["g"].full()), initial=0.0) <= GAP_TOLERANCE
        status = 0 if converged and closed else 1 if closed else 2 if finite else 3
        if closed or (self.fallback == "none" and finite):
            self._last = (t, w, sol["lam_x"].full().ravel(), sol["lam_g"].full().ravel())
        else:  # a diverged or failed solve: the fallback's command, and the next step starts from the old plan
            w, self._last = w0, (t, w0, np.zeros_like(lam_w), np.zeros_like(lam_g))
            if self.fallback == "none":
                raise ControlError(f"nmpc at t = {t:.6g} s: the solver's iterate is not finite "
                                   f"({self.statuses[-1]}) and fallback is 'none'")
        used = closed or self.fallback == "none"
        X, U = self.unpack(w)
        tau = self.tau_scale * U
        self.prediction = Prediction(t + self.h * np.arange(self.N + 1), np.vstack([x, X]), tau)
        sent = tau[0] if used or self.fallback == "hold" else self.rac(t, x)[0]
        saturated = False
        if self.torque_limit is not None:
            sent = np.clip(sent, -self.torque_limit, self.torque_limit)
            saturated = bool(np.any(np.abs(sent) >= self.torque_limit * (1 - 1e-6)))
        return sent, {"solve_time_s": elapsed, "cpu_time_s": cpu, "iterations": float(stats["iter_count"]),
                      "converged": float(converged and closed), "status": float(status),
                      "fallback": float(not used), "cost": cost if used else float("nan"),
                      "saturated": float(saturated)}
