"""Optimal excitation: trial motions that make the payload's parameters as observable as possible.

Each designed trial moves every joint at once along a rest-to-rest sine series
(:class:`~framework.motion.SineSeries`) from a start pose; the design chooses the
start poses and the rate coefficients, within joint angle, rate and acceleration
limits checked on a time grid (and, after the solve, at 1 kHz: a joint whose motion
overshoots between the checks has its excursion shrunk to the limits). The criterion is computed from the
measurement model of :mod:`.likelihood`: the Fisher information of the base
sensors over the trials (at the sample rate, ``F ≈ rate ∫ J^T Σ^-1 J dt`` by
Gauss-Legendre quadrature), in relative parameters ``θ_k / scale_k``:

* ``D``: maximise ``log det F`` (the volume of the confidence ellipsoid shrinks);
* ``A``: minimise the mean relative variance ``tr F^-1 / 10``.

CasADi builds the criterion and its gradient by automatic differentiation
through the model; IPOPT solves (limited-memory Hessian). A design depends on
the parameters it is computed at (the prior): a local design, as usual.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import IdentificationError
from ..motion import sine_basis
from ..compiled import compile_function
from .likelihood import SignalModel, base_motion, build_node_signals, build_node_terms, scales, weights
from .trials import Trial

CRITERIA = ("D", "A")
MARGIN = 3e-3  # the limits the checks enforce are this much tighter than the limits asked for
# IPOPT: limited-memory Hessian with 30 pairs (the default 6 reached the same objective only after about twice
# the iterations); the low-rank terms in the augmented system rather than 60 extra back-solves per iteration
# (the same iterates to round-off); no least-squares multipliers after each step (their own factorisation of the constraints, a
# third of the time)
SOLVER = {"ipopt.print_level": 0, "print_time": False, "ipopt.tol": 1e-6, "ipopt.sb": "yes",
          "ipopt.hessian_approximation": "limited-memory", "ipopt.limited_memory_max_history": 30,
          "ipopt.limited_memory_aug_solver": "extended", "ipopt.recalc_y": "no"}


@dataclass(frozen=True)
class Limits:
    """Joint limits a design keeps to: ``|θ_j| <= angle``, ``|θ̇_j| <= rate``, ``|θ̈_j| <= acceleration``
    and, if given, ``|τ_j| <= torque[j]`` (the torques the motion needs, from the model at the prior).

    The defaults are the paper's trials' own peaks (1 rad of travel from the straight pose, 1 rad/s
    and 2 rad/s^2 for the 1 rad ramp in π/2 s); no torque limit.
    """

    angle: float = 1.0
    rate: float = 1.0
    acceleration: float = 2.0
    torque: tuple | None = None


@dataclass
class Design:
    trials: list[Trial]
    criterion: str
    objective: float
    iterations: int
    status: str
    peaks: dict  # largest |angle|, |rate|, |acceleration| over the trials, at 1 kHz
    shrunk: list  # per trial, the largest factor a joint's excursion was divided by to keep the limits at 1 kHz


def _information(model: SignalModel, theta, w, compiled: bool = True) -> ca.Function:
    """``joints (3n) -> J^T W J (10 x 10)`` at θ, for one sample, in the scaled parameters: the likelihood's
    two-stage model (:func:`~.likelihood.build_node_terms`, :func:`~.likelihood.build_node_signals`), a third of
    :func:`~.likelihood.build_signals`' operations, compiled with its reverse derivative (what IPOPT's
    gradient needs; -O0: the optimiser takes seconds to compile it at -O1 for a few percent)."""
    joints = ca.SX.sym("joints", 3 * model.n)
    terms = build_node_terms(model.robot.description, model.body)(joints, ca.DM(model.robot.params))
    _, J = build_node_signals(True)(terms, ca.DM(theta))
    Jw = ca.diag(ca.DM(w)) @ J @ ca.diag(ca.DM(scales(theta)))
    info = ca.Function("information", [joints], [Jw.T @ Jw], {"cse": True})
    return compile_function(info, "excitation", reverse=True, flags=["-O0"]) if compiled else info


def _torques(model: SignalModel, theta) -> ca.Function:
    """``joints (3n) -> τ (n)``: the joint torques of the zero-momentum motion at θ."""
    robot, u = model.robot, 10 * model.body
    p = ca.DM(np.concatenate([robot.params[:u], theta, robot.params[u + 10 :]]))
    joints = ca.SX.sym("joints", 3 * model.n)
    return ca.Function("torques", [joints], [base_motion(robot.description, joints, p)[2]], {"cse": True})


def design(model: SignalModel, theta, sigma: dict, channels, trials: int = 4, duration: float = 15.0,
           harmonics: int = 12, limits: Limits = Limits(), rate_hz: float = 1000.0, criterion: str = "D",
           seed: int = 0, quadrature: int | None = None, checks: int | None = None, max_iter: int = 300,
           name: str = "designed") -> Design:
    """Design ``trials`` trials of ``duration`` s each (every joint moving, ``harmonics`` terms each).

    ``checks`` per trial hold the angle, rate and acceleration limits (a margin tighter); the joint torques,
    when limited, are checked twice as densely. ``objective`` is the criterion of the returned (shrunk)
    trials."""
    if criterion not in CRITERIA:
        raise IdentificationError(f"excitation criterion {criterion!r}: choose one of {', '.join(CRITERIA)}")
    if trials < 1 or harmonics < 1 or not duration > 0:
        raise IdentificationError("an excitation design needs at least one trial and one harmonic, and a positive duration")
    n, L, K = model.n, harmonics, trials
    Q = quadrature or max(40, 7 * L + 10)  # Gauss points per trial: det F to 0.1 % (3L + 10 lost 2.4 %)
    # limit checks per trial: 8 L (half the 16 L used before: a third of the time, the criterion as good over six
    # seeds; between them the designed motions overshoot by up to 1 %, which the 1 kHz check takes back)
    P = checks or max(50, 8 * L)
    info = _information(model, theta, weights(sigma, channels))
    motion = _motion(n, L, K, duration, Q, P, 2 * P if limits.torque is not None else 0)
    F = _fisher(info, motion.nodes, K, Q, duration, rate_hz)
    g, lower, upper = _constraints(model, theta, motion, limits, K, P)
    objective = -ca.log(ca.det(F)) / 10 if criterion == "D" else ca.trace(ca.solve(F, ca.DM.eye(10))) / 10
    linear = {"ipopt.jac_d_constant": "yes"} if limits.torque is None else {}  # the kinematic limits are linear
    solver = ca.nlpsol("excitation", "ipopt", {"x": motion.x, "f": objective, "g": g},
                       {**SOLVER, **linear, "ipopt.max_iter": max_iter})
    result = solver(x0=_start(n, L, K, duration, limits, seed), lbg=lower, ubg=upper)
    stats = solver.stats()
    xs, shrunk = _shrunk(np.array(result["x"]).ravel(), n, L, K, duration, limits)
    designed, peaks = _designed(xs, model.robot.joint_names, L, K, duration, name)
    value = float(ca.Function("objective", [motion.x], [objective])(xs))
    return Design(designed, criterion, value, int(stats.get("iter_count", -1)), str(stats.get("return_status", "")),
                  peaks, shrunk)


@dataclass
class _Motion:
    """The decision vector ``x`` (per trial: start pose (n), then rate coefficients (n x L, row per joint))
    and the motion as expressions of it: the joint rows ``[q, q̇, q̈]`` at the quadrature points (``nodes``,
    3n x KQ) and at the torque checks (``checked``, 3n x K P_tau, empty without), and the angles, rates and
    accelerations at the limit checks (``limited``: per trial, three vectors)."""

    x: ca.MX
    nodes: ca.MX
    checked: ca.MX
    limited: list


def _motion(n, L, K, duration, Q, P, P_tau) -> _Motion:
    per = n * (1 + L)
    x = ca.MX.sym("x", K * per)
    gl_t, _ = np.polynomial.legendre.leggauss(Q)
    grids = [sine_basis(duration, L, t) for t in (0.5 * duration * (gl_t + 1), np.linspace(0.0, duration, P))]
    if P_tau:
        grids.append(sine_basis(duration, L, np.linspace(0.0, duration, P_tau)))
    columns, checked, limited = [], [], []
    for k in range(K):
        q0 = x[k * per : k * per + n]
        C = ca.reshape(x[k * per + n : (k + 1) * per], L, n)  # column j: joint j's coefficients
        rows = [[ca.repmat(q0.T, B[0].shape[0], 1) + ca.DM(B[0]) @ C, ca.DM(B[1]) @ C, ca.DM(B[2]) @ C]
                for B in grids]  # per grid: angle, rate, acceleration (points, n)
        columns.append(ca.horzcat(*rows[0]).T)  # (3n, Q)
        limited += [ca.vec(r) for r in rows[1]]
        if P_tau:  # the torques at 16 L checks (sparser ones let the peaks overshoot by 15 %)
            checked.append(ca.horzcat(*rows[2]).T)
    return _Motion(x, ca.horzcat(*columns), ca.horzcat(*checked) if checked else ca.MX(3 * n, 0), limited)


def _fisher(info: ca.Function, nodes, K, Q, duration, rate_hz):
    """``F ≈ rate ∫ J^T Σ^-1 J dt`` over every trial by Gauss-Legendre quadrature (scaled parameters)."""
    _, gl_w = np.polynomial.legendre.leggauss(Q)
    weights_q = np.tile(0.5 * duration * gl_w, K) * rate_hz
    blocks = info.map(K * Q, "serial")(nodes)  # (10, 10 K Q)
    F = sum(weights_q[i] * blocks[:, 10 * i : 10 * (i + 1)] for i in range(K * Q))
    return 0.5 * (F + F.T)


def _constraints(model, theta, motion: _Motion, limits: Limits, K, P):
    """``(g, lower, upper)``: the angle, rate and acceleration limits at every check (a margin tighter, so
    that the motion between the checks stays within them) and, if asked, the joint torques'."""
    n = model.n
    keep = 1 - MARGIN
    g, lower, upper = list(motion.limited), [], []
    for _ in range(K):
        for bound in (limits.angle, limits.rate, limits.acceleration):
            lower.append(np.full(P * n, -bound * keep))
            upper.append(np.full(P * n, bound * keep))
    if limits.torque is not None:
        torque = np.broadcast_to(np.asarray(limits.torque, dtype=float), (n,))
        checks = motion.checked.shape[1]
        tau = _torques(model, theta).map(checks, "serial")(motion.checked)  # (n, K P_tau)
        g.append(ca.vec(tau.T))  # joint-major: every check of joint 0, then joint 1, ...
        lower.append(np.repeat(-torque * keep, checks))
        upper.append(np.repeat(torque * keep, checks))
    return ca.vertcat(*g), np.concatenate(lower), np.concatenate(upper)


def _shrunk(xs, n, L, K, duration, limits: Limits):
    """The solution ``xs`` with every joint's excursion from its start pose shrunk to keep the limits at 1 kHz, and
    per trial the largest factor it was divided by (1: kept already).

    Between the optimiser's checks a motion may overshoot (by up to about 1 % at 8 L checks), and an unconverged
    solve may leave a limit slightly exceeded. Dividing a joint's coefficients scales its rate and acceleration and
    moves its angle towards the start pose, which is within the limits (it is the first check)."""
    per = n * (1 + L)
    xs = np.array(xs, dtype=float)
    Cq, Cd, Ca = sine_basis(duration, L, np.linspace(0.0, duration, int(1000 * duration) + 1))
    shrunk = []
    for k in range(K):
        q0, C = xs[k * per : k * per + n], xs[k * per + n : (k + 1) * per].reshape(n, L)  # row j: joint j
        dq = Cq @ C.T
        q = q0 + dq
        with np.errstate(divide="ignore", invalid="ignore"):  # the largest factor of the excursion within the angle
            room = np.where(np.abs(q) > limits.angle, (np.sign(q) * limits.angle - q0) / dq, np.inf).min(axis=0)
        over = np.maximum.reduce([np.abs(Cd @ C.T).max(axis=0) / limits.rate, np.ones(n),
                                  np.abs(Ca @ C.T).max(axis=0) / limits.acceleration, 1 / room])
        over = np.where(over > 1, over * (1 + 1e-12), 1.0)  # to the limit, not an ulp over it
        xs[k * per + n : (k + 1) * per] = (C / over[:, None]).ravel()
        shrunk.append(float(over.max()))
    return xs, shrunk


def _designed(xs, names, L, K, duration, name):
    """The designed trials of the solution ``xs`` and their peaks at 1 kHz."""
    n = len(names)
    per = n * (1 + L)
    designed, peaks = [], {"angle": 0.0, "rate": 0.0, "acceleration": 0.0}
    Cq, Cd, Ca = sine_basis(duration, L, np.linspace(0.0, duration, int(1000 * duration) + 1))  # peaks at 1 kHz
    for k in range(K):
        q0 = xs[k * per : k * per + n]
        C = xs[k * per + n : (k + 1) * per].reshape(n, L)  # row j: joint j (column-major reshape above)
        designed.append(Trial(f"{name} {k + 1}", tuple(q0), {}, duration, {names[j]: tuple(C[j]) for j in range(n)}))
        peaks["angle"] = max(peaks["angle"], float(np.abs(q0 + Cq @ C.T).max()))
        peaks["rate"] = max(peaks["rate"], float(np.abs(Cd @ C.T).max()))
        peaks["acceleration"] = max(peaks["acceleration"], float(np.abs(Ca @ C.T).max()))
    return designed, peaks


def _start(n, L, K, duration, limits: Limits, seed: int) -> np.ndarray:
    """A random feasible start: poses within half the angle limit, coefficients scaled to half the limits."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, duration, 400)
    Bq, Bd, Ba = sine_basis(duration, L, t)
    x = []
    for _ in range(K):
        q0 = rng.uniform(-0.4, 0.4, n) * limits.angle
        C = rng.normal(size=(n, L)) / np.arange(1, L + 1)
        scale = max(np.abs(Bd @ C.T).max() / limits.rate, np.abs(Ba @ C.T).max() / limits.acceleration,
                    np.abs(Bq @ C.T).max() / (0.5 * limits.angle)) * 2
        x += [q0, (C / scale).ravel()]
    return np.concatenate(x)
