"""Maximum likelihood without the commanded motion: the joint motion is a nuisance, fitted jointly with θ.

:mod:`.likelihood` takes the joint motion as known (commanded) and the base signals as the data. A log has
no commanded motion, only measured joints. Here each trial's joint trajectory is unknown too: it is the
polynomial interpolating its values ``Q`` (M x n) at the trial's M Chebyshev nodes, so that

    q(t_i) = (E Q)_i,   q̇ at the nodes = D1 Q,   q̈ at the nodes = D2 Q

with ``E`` the interpolation to the record instants and ``D1``, ``D2`` the interpolant's differentiation
matrices. The data are every measured signal at every record instant: the base signals
``y_i = (E h([Q, D1 Q, D2 Q]; θ))_i + e_i`` and the joint signals ``q_i = (E Q)_i + e_i`` (and ``q̇``, ``q̈``
where the log measured them rather than derived them), each channel weighted by its noise sigma. The
estimate minimises the weighted sum of squares over (θ, Q of every trial) by Gauss-Newton with a
Levenberg-Marquardt safeguard; the Q blocks are eliminated per trial (a Schur complement), so a step costs
one model evaluation and a few small factorisations per trial.

The Schur complement ``S = F_θθ - Σ F_θQ F_QQ^-1 F_Qθ`` is the information about θ left once the joint
motion must be estimated from its noisy measurements: its inverse is the Cramér-Rao bound *with joint noise*
(:func:`bound`), never below the bound with the motion known.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
from numpy.polynomial import chebyshev as cheb
from scipy.linalg import cho_factor, cho_solve

from ..compiled import compile_function
from ..errors import IdentificationError
from ..inertia import is_physical
from ..model import Robot, _structure_key
from . import likelihood as lk
from .data import IdentificationData, check_link
from .physical import nearest_physical

JOINT_CHANNELS = ("q", "qd", "qdd")
_CACHE: dict[tuple, ca.Function] = {}


def build_joint_signals(desc, unknown: int) -> ca.Function:
    """``(joints (3n), theta (10), params) -> (y (12), dy/dtheta (12 x 10), dy/djoints (12 x 3n))``."""
    joints, theta, params, y = lk.signal_expressions(desc, unknown)
    return ca.Function("base_signals_joints", [joints, theta, params],
                       [y, ca.jacobian(y, theta), ca.jacobian(y, joints)],
                       ["joints", "theta", "params"], ["y", "dy_dtheta", "dy_djoints"], {"cse": True})


class JointSignalModel:
    """:class:`~.likelihood.SignalModel` that also gives the base signals' Jacobian in the joint motion."""

    def __init__(self, robot: Robot, link: str):
        base = lk.SignalModel(robot, link)  # checks the link
        self.robot, self.link, self.body, self.n = robot, link, base.body, robot.n
        key = (_structure_key(robot.description, robot.hand), self.body)
        if key not in _CACHE:
            # -O0: 2 s to compile instead of 15, 17 ms a 256-node call instead of 8 (the test suite makes about
            # 400: 3.5 s more running, 26 s less compiling for its two robots)
            _CACHE[key] = compile_function(build_joint_signals(robot.description, self.body).map(lk.CHUNK),
                                           "likelihood", flags=["-O0"])
        self._mapped = _CACHE[key]

    def __call__(self, joints: np.ndarray, theta):
        """``(y (N, 12), dy/dθ (N, 12, 10), dy/djoints (N, 12, 3n))`` at joint rows ``(N, 3n)``."""
        joints = np.atleast_2d(np.asarray(joints, dtype=float))
        N, C, w = len(joints), lk.CHUNK, 3 * self.n
        pad = np.zeros((-(-N // C) * C, w))
        pad[:N] = joints
        out = [[], [], []]
        for b in range(len(pad) // C):
            y, Jt, Jq = self._mapped(pad[b * C:(b + 1) * C].T, np.asarray(theta, float), self.robot.params)
            out[0].append(y.full().T)
            out[1].append(Jt.full().reshape(12, C, 10).transpose(1, 0, 2))
            out[2].append(Jq.full().reshape(12, C, w).transpose(1, 0, 2))
        y, Jt, Jq = (np.concatenate(o)[:N] for o in out)
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(Jt)) and np.all(np.isfinite(Jq))):
            raise IdentificationError(f"the base-signal model is not finite at theta = {np.round(theta, 4).tolist()}")
        return y, Jt, Jq


def differentiation(nodes: np.ndarray, order: int) -> np.ndarray:
    """D (M x M): ``D @ f(nodes)`` is the ``order``-th derivative of f's interpolant at the nodes."""
    lo, hi = nodes[0], nodes[-1]
    span = 0.5 * (hi - lo) / np.cos(np.pi / (2 * len(nodes)))  # first-kind nodes: ends beyond the first and last
    mid = 0.5 * (lo + hi)
    x = (nodes - mid) / span
    V = cheb.chebvander(x, len(nodes) - 1)
    dV = np.column_stack([cheb.chebval(x, cheb.chebder(np.eye(len(nodes))[k], order)) for k in range(len(nodes))])
    return dV @ np.linalg.inv(V) / span**order


@dataclass
class NuisanceTrial:
    """One trial's grid (record instants, nodes, interpolation), its differentiation matrices and its data
    projected onto the nodes: ``base`` and ``joints`` are ``(c, rest)`` of :meth:`~.likelihood.TrialGrid.project`
    of the weighted base and joint signals."""

    grid: lk.TrialGrid
    D1: np.ndarray
    D2: np.ndarray
    base: tuple
    joints: tuple

    @property
    def M(self) -> int:
        return len(self.grid.nodes)


def joint_weights(sigma: dict, channels, n: int) -> np.ndarray:
    """The 3n inverse sigmas of ``[q, q̇, q̈]``; channels not in ``channels`` get 0 (q must be used)."""
    if "q" not in channels:
        raise IdentificationError("the joint motion as a nuisance needs the measured joint angles (channel 'q')")
    return lk.inverse_sigmas(sigma, JOINT_CHANNELS, channels, n, "joint channel")


def trials_of(data: IdentificationData, n: int, base_channels, joint_channels, nodes: int = 40) -> list:
    """The :class:`NuisanceTrial` of every trial of ``data`` (records only: no commanded motion needed)."""
    wb = lk.weights(data.noise.sigma, base_channels)
    wj = joint_weights(data.noise.sigma, joint_channels, n)
    out = []
    for rec, y in zip(data.records, lk.measured_signals(data)):
        t = np.asarray(rec.t, dtype=float)
        tau = lk.chebyshev_nodes(t[0], t[-1], nodes)
        joints = np.hstack([rec.signals[c] for c in JOINT_CHANNELS])
        used_b, used_j = wb > 0, wj > 0
        if not (np.all(np.isfinite(y[:, used_b])) and np.all(np.isfinite(joints[:, used_j]))):
            raise IdentificationError("the measured signals used by the likelihood must be finite")
        grid = lk.TrialGrid(t, tau, np.zeros((nodes, 3 * n)), lk.interpolation_matrix(tau, t))
        base, joint = (grid.project(np.where(used, s, 0.0) * w) for used, s, w in
                       ((used_b, y, wb), (used_j, joints, wj)))
        out.append(NuisanceTrial(grid, differentiation(tau, 1), differentiation(tau, 2),
                                 (base[0], float(base[1].sum())), (joint[0], float(joint[1].sum()))))
    return out


def start_joints(trial: NuisanceTrial, wj: np.ndarray, n: int) -> np.ndarray:
    """Q (M x n) closest to the measured joint angles (least squares through the interpolation)."""
    c = trial.joints[0][:, :n] / wj[:n]
    return np.linalg.solve(trial.grid.L.T, c)


def _joint_block(trial: NuisanceTrial, wj: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``(C, C^T C)``: C = d(weighted joint model at the instants, projected)/dQ, ((M 3n) x (M n)); it does
    not depend on θ or Q, so it is made once per weights."""
    key = wj.tobytes()
    cache = trial.__dict__.setdefault("_joint_blocks", {})
    if key not in cache:
        M, LT = trial.M, trial.grid.L.T
        out = np.zeros((M, 3 * n, M, n))
        for c, D in enumerate((np.eye(M), trial.D1, trial.D2)):
            out[:, c * n:(c + 1) * n] = np.einsum("jm,lk->jlmk", LT @ D, np.diag(wj[c * n:(c + 1) * n]))
        C = out.reshape(M * 3 * n, M * n)
        cache[key] = (C, C.T @ C)
    return cache[key]


def _system(trial: NuisanceTrial, evaluated, Q: np.ndarray, wb, wj, n: int):
    """The trial's weighted residuals ``(rb, rj)`` (data minus model, projected onto the nodes: base and
    joints), the base model's Jacobians in θ (``Bt``) and in Q (``Bq``), the joints' (``C``, constant) and
    the cost."""
    y, Jt, Jq = evaluated
    M, LT = trial.M, trial.grid.L.T
    joints = np.hstack([Q, trial.D1 @ Q, trial.D2 @ Q])
    rb = (trial.base[0] - LT @ (y * wb)).ravel()
    rj = (trial.joints[0] - LT @ (joints * wj)).ravel()
    cost = float(rb @ rb + rj @ rj) + trial.base[1] + trial.joints[1]
    Jw = Jq * wb[None, :, None]  # (M, 12, 3n)
    G = Jw[:, :, None, :n] * np.eye(M)[:, None, :, None]  # (k, a, m, l): d y_k / d Q[m, l]
    for c, D in ((1, trial.D1), (2, trial.D2)):
        G = G + Jw[:, :, None, c * n:(c + 1) * n] * D[:, None, :, None]
    Bq = (LT @ G.reshape(M, -1)).reshape(M * 12, M * n)
    Bt = (LT @ (Jt * wb[None, :, None]).reshape(M, -1)).reshape(M * 12, 10)
    return rb, rj, Bt, Bq, _joint_block(trial, wj, n), cost


def _evaluate(model: JointSignalModel, trials, theta, Qs, wb, wj):
    """Every trial's system at (θ, Q of each trial), with one model call; and the total cost."""
    n = model.n
    joints = np.vstack([np.hstack([Q, t.D1 @ Q, t.D2 @ Q]) for t, Q in zip(trials, Qs)])
    y, Jt, Jq = model(joints, theta)
    cuts = np.cumsum([t.M for t in trials])[:-1]
    parts = zip(np.split(y, cuts), np.split(Jt, cuts), np.split(Jq, cuts))
    systems = [_system(t, e, Q, wb, wj, n) for t, e, Q in zip(trials, parts, Qs)]
    return sum(s[-1] for s in systems), systems


def _schur(systems, damping: float = 0.0):
    """The reduced normal equations in θ: ``(S, b, per-trial factors)`` with Q eliminated per trial
    (Levenberg-Marquardt ``damping`` on every diagonal). The joints' residuals do not depend on θ."""
    S, b, parts = np.zeros((10, 10)), np.zeros(10), []
    for rb, rj, Bt, Bq, (C, CtC), _ in systems:
        Hqq, Hqt, Htt = Bq.T @ Bq + CtC, Bq.T @ Bt, Bt.T @ Bt
        if damping:
            Hqq, Htt = Hqq + damping * np.diag(np.diag(Hqq)), Htt + damping * np.diag(np.diag(Htt))
        factor = cho_factor(Hqq)
        gq = Bq.T @ rb + C.T @ rj
        S += Htt - Hqt.T @ cho_solve(factor, Hqt)
        b += Bt.T @ rb - Hqt.T @ cho_solve(factor, gq)
        parts.append((factor, Hqt, gq))
    return S, b, parts


def _decrement(systems, dtheta, dQs) -> float:
    """``g^T δ`` of a step (the gradient's, over θ and every Q): the Gauss-Newton model's cost decrease."""
    return float(sum(rb @ (Bt @ dtheta + Bq @ dQ.ravel()) + rj @ (C @ dQ.ravel())
                     for (rb, rj, Bt, Bq, (C, _), _), dQ in zip(systems, dQs)))


def _joint_steps(parts, dtheta, M_n):
    """Each trial's Q step given the θ step: ``Hqq^-1 (gq - HqΘ dθ)``."""
    return [cho_solve(f, gq - Hqt @ dtheta).reshape(M_n) for f, Hqt, gq in parts]


@dataclass
class NuisanceFit(lk.Fit):
    """A :class:`~.likelihood.Fit` whose ``covariance`` is the inverse of the reduced information (joint
    motion estimated), with the fitted joint values at each trial's nodes (``joints``)."""

    joints: list | None = None


def _candidate(theta, Qs, S, b, parts, rank_rtol, step):
    target = lk._target(theta, S, b, rank_rtol, step)
    if target is None:
        return None, None
    dQ = _joint_steps(parts, target - theta, Qs[0].shape)
    return target, [Q + d for Q, d in zip(Qs, dQ)]


def maximum_likelihood(model: JointSignalModel, trials, data: IdentificationData, channels, joint_channels,
                       theta0, max_iterations: int = 60, tol: float = 1e-8, rank_rtol: float = 1e-12,
                       step=None) -> NuisanceFit:
    """(θ, Q) minimising the weighted squared residuals of every measured base (``channels``) and joint
    (``joint_channels``) signal of ``data``; ``trials`` from :func:`trials_of` with the same channels and
    noise. ``step`` as in :func:`~.likelihood.maximum_likelihood` (the θ part; Q follows it)."""
    check_link(model, data)
    wb = lk.weights(data.noise.sigma, channels)
    wj = joint_weights(data.noise.sigma, joint_channels, model.n)
    theta = np.asarray(theta0, dtype=float).copy()
    Qs = [start_joints(t, wj, model.n) for t in trials]
    cost, systems = _evaluate(model, trials, theta, Qs, wb, wj)
    status, decrement, it = "max_iterations", np.inf, 0
    for it in range(1, max_iterations + 1):
        S, b, parts = _schur(systems)
        new_theta, new_Qs = _candidate(theta, Qs, S, b, parts, rank_rtol, step)
        if new_theta is None:
            status = "step_failed"
            break
        decrement = _decrement(systems, new_theta - theta, [Qn - Q for Qn, Q in zip(new_Qs, Qs)])
        if decrement < tol:
            status = "converged"
            break
        accepted = _damped(model, trials, theta, Qs, cost, systems, (new_theta, new_Qs), wb, wj, rank_rtol, step)
        if accepted is None:
            status = "stalled"
            break
        theta, Qs, cost, systems = accepted
    S, _, _ = _schur(systems)
    cov, rank, _ = lk._inverse(S, lk._units(theta), rank_rtol)
    return NuisanceFit(theta, cov, cost, it, status == "converged", rank, status, decrement, joints=Qs)


def _damped(model, trials, theta, Qs, cost, systems, candidate, wb, wj, rank_rtol, step):
    """Levenberg-Marquardt: the first candidate, damped, that lowers the cost: ``(θ, Qs, cost, systems)``,
    or None when no damping up to 1e8 does."""
    damping = 1e-6
    while True:
        new_theta, new_Qs = candidate
        if new_theta is not None:
            new_cost, new_systems = _evaluate(model, trials, new_theta, new_Qs, wb, wj)
            if new_cost < cost:
                return new_theta, new_Qs, new_cost, new_systems
        damping *= 10
        if damping > 1e8:
            return None
        S, b, parts = _schur(systems, damping)
        candidate = _candidate(theta, Qs, S, b, parts, rank_rtol, step)


def physical_maximum_likelihood(model, trials, data, channels, joint_channels, start,
                                max_iterations: int = 60) -> NuisanceFit:
    """:func:`maximum_likelihood` over physically consistent bodies: each θ step is the nearest physical
    body, in the reduced information's metric, to the unconstrained one (as
    :func:`~.likelihood.physical_maximum_likelihood`)."""
    last = {}

    def step(theta, F, target):
        fit = nearest_physical(target, F, space="theta", prior=theta if is_physical(theta) else None)
        last["fit"] = fit
        if not fit.solved and np.allclose(fit.theta, theta, rtol=1e-12, atol=0):
            return None
        return fit.theta

    if not is_physical(start):
        start = nearest_physical(start, np.diag(1 / lk.scales(np.abs(start) + 1e-12) ** 2), space="theta").theta
    fit = maximum_likelihood(model, trials, data, channels, joint_channels, start, max_iterations, step=step)
    fit.projection = last.get("fit")
    return fit


def bound(model: JointSignalModel, trials, joints, theta, sigma: dict, channels, joint_channels,
          rank_rtol: float = 1e-9) -> lk.Bound:
    """The Cramér-Rao bound of θ with the joint motion estimated from its measurements (noise ``sigma``):
    the inverse of the reduced information at θ and the joint values ``joints`` (one (M, n) per trial, e.g.
    the true motion at the nodes)."""
    wb = lk.weights(sigma, channels)
    wj = joint_weights(sigma, joint_channels, model.n)
    _, systems = _evaluate(model, trials, theta, joints, wb, wj)
    S, _, _ = _schur(systems)
    return lk.bound_of(S, theta, sum(t.grid.samples for t in trials), rank_rtol)
