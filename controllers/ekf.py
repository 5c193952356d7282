"""``ekf``: an extended Kalman filter over the free-floating state, propagated with its own model's dynamics.

The filter of a run predicts with the compiled RK4 step (:mod:`controllers.discrete`) of the controller's own
model (nominal, identified or true: a wrong model shows) under the command the plant received, and corrects
with whatever the sensors deliver. Its error state, for a robot of ``n`` joints,

    delta = [dr_B (3), dtheta (3), dq (n), dv_B (3), dw_B (3), dqd (n), the sensors' biases (3 each)]

is additive but for the attitude: ``R = exp([dtheta x]) R_hat`` (a rotation vector in Σ_I, as the multiplicative
EKF of spacecraft attitude). Its parts:

* **prediction**: ``x_hat+ = step(x_hat, tau)`` (``substeps`` RK4 steps); the covariance by ``Phi = I + A h +
  (A h)^2 / 2``, ``A`` the error-state Jacobian of the forward dynamics (CasADi's, every ``jacobian_every`` steps),
  and the process noise: of the actuators (``torque_sigma`` per joint, held over the step: ``Gamma Sigma Gamma^T``
  with ``Gamma = (I + A h / 2) B h``), of the model (``acceleration_sigma``: white joint accelerations, the base
  reacting as the model says, so that the noise conserves momentum as the plant does), of the biases (random
  walks) and of the linearisation (:data:`LINEARISATION`, :data:`INFLATION`). The command is taken as held over
  the whole step (exact for delays that are whole control periods);
* **measurements**: every signal of :data:`SIGNALS` a sensor delivers, weighed by its variance (rule 3 of
  :class:`framework.sensing.Sensor`); a signal with a bias (rule 6) gets three bias states. A reading that
  arrives ``latency_s`` after it was taken is fused on arrival by Larsen's method (:meth:`Filter.late`);
* **conservation** (``momentum = true``): the model's total momentum and system mass centre keep their start
  values. The model's dynamics and the process noise conserve both, so the covariance never spreads along them;
  after every update the estimate's (second-order) violation is removed by moving the base (its position and
  velocities solve the constraint);
* **doubt** (``model_sigma``): while the readings' normalised innovations say the model does not explain them
  (:meth:`Filter.track`), the filter allows a model error (white accelerations of every coordinate, base
  included), stops imposing the model's conservation laws and trusts its predicted accelerations less: a wrong
  model gives way to the readings, and the true model's filter stays the plain EKF;
* **identification** (the runs whose controller names a link, ``identifies``): the link's parameters fitted to
  the momentum the run's state estimates show (:class:`controllers.momentum_fit.MomentumFit`, every
  :data:`FIT_EVERY` s: the base's linear velocity a nuisance, the estimates' stated errors of the other velocities
  the errors in the variables). :meth:`ExtendedKalman.identified` offers its estimate to the controller, which
  decides; the run's filter takes what the controller adopts (:meth:`ExtendedKalman.adopted`). Such a run has its
  own covariance (its model may change).

Stacked: one instance for the runs side by side, every model call one mapped call, the covariance algebra
batched NumPy, and runs of one model and controller share one covariance (``share_covariance``).
:meth:`ExtendedKalman.nees` measures consistency (the normalised estimation error squared against the true state:
a diagnostic, never used by the estimate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation
from scipy.special import gammaincinv

from framework.compiled import Columns
from framework.config import Key
from framework.errors import ControlError
from framework.sensing import quat_matrix, rotate, turn

from .discrete import SUBSTEPS, conservation_function, dynamics_jacobian, forward_function, plant_step_function
from .momentum_fit import MomentumFit

SIGNALS = ("x", "q", "qd", "qdd", "r_B", "xy", "quat_B", "yaw", "v_B", "w_B", "a_B", "alpha_B")
BIASED = ("v_B", "w_B", "a_B", "alpha_B")  # the signals a bias state can join
CONSERVED = 9  # the conserved quantities: linear and angular momentum (6), the system mass centre (3)
ITERATIONS = 1  # of the base's move onto the conservation laws: after one the violation is below 1e-14 of them
FLOOR = 1e-18  # the smallest measurement variance (an exact signal: 1e-9 of its unit, round-off beside the sensors')
# The linearisation's allowance, process noise per step in every state coordinate: 1e-9 (m, rad, m/s, rad/s) and
# INFLATION of the coordinate's own standard deviation. The truth's error leaves the linear model at second order;
# along the directions the model determines best (base pose and joint angles combined, to 1e-9) that is as large as
# the covariance. Measured on the Fig. 5 task at 100 Hz, the true model's filter, NEES in band (4 draws): without
# either 59 % of the steps (overconfident); with 1e-9 alone 91-95 % (spacecraft suite) but 76-97 % (Table 3 noise:
# larger errors, larger second-order terms); with INFLATION 0.003 too, 88-96 % and 86-99 %; 0.01 and more made the
# Table 3 filter conservative (11-57 % of the steps below the band)
LINEARISATION, INFLATION = 1e-9, 0.003
BAND = 0.95  # the two-sided chi-square band of the NEES
MEMORY, TRUSTED = 10, 1.5  # the model's doubt: the innovations' memory (instants) and the largest ratio trusted
FIT_EVERY = 0.2  # s: how often the identified body's momentum fit is computed again
DOUBT = 100.0  # the largest doubt: its model error's variance, in model_sigma^2

OPTIONS = {
    "momentum": Key("bool", True, doc="conserve the model's momentum and mass centre (a perfect pseudo-measurement "
                    "after every update)"),
    "torque_sigma": Key("float", None, unit="N m", minimum=0.0, doc="the actuators' torque noise the filter assumes "
                        "(per joint, held over a step); default: the loop's [feedback] torque_sigma"),
    "acceleration_sigma": Key("float", 0.0, unit="rad/s^2", minimum=0.0, doc="model error the filter allows: white "
                              "noise in the joint accelerations over a step (the base reacting as the model says), "
                              "beyond the actuators'"),
    "jacobian_every": Key("int", 1, minimum=1, doc="recompute the dynamics' Jacobian every this many steps"),
    "substeps": Key("int", SUBSTEPS, minimum=1, doc="RK4 substeps of the prediction per control step (the plant's: "
                    "the true model's filter then predicts the plant exactly; 1 halves the cost, its difference at "
                    "100 Hz is below 1e-12 of the state)"),
    "share_covariance": Key("bool", True, doc="runs side by side of one model and controller share one covariance "
                            "(computed at the first's estimate; their gains differ only through their states): the "
                            "covariance algebra once per group instead of once per run"),
    "model_sigma": Key("float", 1.0, minimum=0.0, doc="the model error allowed while the readings' normalised "
                       "innovations say the model does not explain them: white accelerations (m/s^2, rad/s^2) of every "
                       "coordinate, base included, times the square root of the excess (0: never; the true model's "
                       "filter is the plain EKF)"),
}


def lag(latency: float, h: float) -> int:
    """Control steps between a reading's instant and its arrival (the loop's rule: the first instant at or after)."""
    return max(0, int(math.ceil(latency / h - 1e-9)))


def solve(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``A^-1 B`` for stacks (k, m, m) and (k, m, p); a row whose ``A`` is singular or not finite gets NaN (its run
    is lost, :meth:`Filter.set_aside`), the others their solution."""
    try:
        return np.linalg.solve(A, B)
    except np.linalg.LinAlgError:
        out = np.full(np.broadcast_shapes(A.shape[:-1], B.shape[:-2] + B.shape[-2:-1]) + B.shape[-1:], np.nan)
        for i in range(len(A)):
            try:
                out[i] = np.linalg.solve(A[i], B[i] if B.ndim == A.ndim else B)
            except np.linalg.LinAlgError:
                pass
        return out


def skew(v: np.ndarray) -> np.ndarray:
    """``[v x]`` of rows of vectors (k, 3) -> (k, 3, 3)."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2], S[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    S[..., 1, 0], S[..., 2, 0], S[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return S


class ErrorState:
    """The error coordinates of a robot's state (module docstring): their indices and the maps to the state."""

    def __init__(self, layout):
        n = self.n = layout.n
        self.layout, self.d, self.att = layout, 12 + 2 * n, layout.quat_B
        self.r, self.theta = np.arange(0, 3), np.arange(3, 6)
        self.q, self.v = np.arange(6, 6 + n), np.arange(6 + n, 9 + n)
        self.w, self.qd = np.arange(9 + n, 12 + n), np.arange(12 + n, 12 + 2 * n)
        self.filter = np.r_[self.r, self.q, self.v, self.w, self.qd]  # the error coordinates that are differences
        places = lambda part: np.arange(layout.nx)[part]  # noqa: E731
        self.x_of = {"r": places(layout.r_B), "q": places(layout.q), "v": places(layout.v_B), "w": places(layout.w_B),
                     "qd": places(layout.qd)}
        self.plain_x = np.r_[self.x_of["r"], self.x_of["q"], places(layout.velocity)]  # ... and their places in x
        self.base = np.r_[self.r, self.v, self.w]  # the base's position and velocities (what the conservation moves)
        self.base_x = np.r_[self.x_of["r"], self.x_of["v"], self.x_of["w"]]  # ... and their places in x

    def retract(self, X: np.ndarray, D: np.ndarray) -> np.ndarray:
        """``x (+) delta`` of rows."""
        out = X.copy()
        out[:, self.plain_x] += D[:, self.filter]
        out[:, self.att] = turn(D[:, self.theta], X[:, self.att])
        return out

    def difference(self, X: np.ndarray, Xhat: np.ndarray) -> np.ndarray:
        """``x (-) x_hat`` of rows: the error coordinates that take ``x_hat`` to ``x``."""
        D = np.empty((len(X), self.d))
        D[:, self.filter] = X[:, self.plain_x] - Xhat[:, self.plain_x]
        D[:, self.theta] = (Rotation.from_quat(X[:, self.att]) * Rotation.from_quat(Xhat[:, self.att]).inv()).as_rotvec()
        return D

    def embedding(self, X: np.ndarray) -> np.ndarray:
        """``E = dx / d delta`` at ``x_hat`` (k, nx, d): the identity but for the quaternion, ``dq / dtheta =
        (1/2) [[w I - [v x]]; [-v^T]]`` (the left product with ``(dtheta / 2, 0)``)."""
        E = np.zeros((len(X), self.layout.nx, self.d))
        E[:, self.plain_x, self.filter] = 1.0
        quat = X[:, self.att] / np.linalg.norm(X[:, self.att], axis=1)[:, None]
        v, w = quat[:, :3], quat[:, 3]
        vector, scalar = np.arange(self.layout.nx)[self.att][:3], np.arange(self.layout.nx)[self.att][3]
        E[:, vector[:, None], self.theta] = 0.5 * (w[:, None, None] * np.eye(3) - skew(v))
        E[:, scalar, self.theta] = -0.5 * v
        return E

    def rates(self, F: np.ndarray) -> np.ndarray:
        """The error coordinates' part of rows of state-rate derivatives ``F`` (k, nx, m): the plain rows (the
        attitude's rate is not a plain derivative: :meth:`transition` writes it)."""
        out = np.zeros((len(F), self.d, F.shape[2]))
        out[:, self.filter] = F[:, self.plain_x]
        return out

    def transition(self, J: np.ndarray, B: np.ndarray, X: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
        """``(A h, B h)`` of one step in error coordinates from the forward dynamics' Jacobians ``J = dx_dot / dx``
        and ``B = dx_dot / dtau`` at ``x_hat``: the attitude error's rate ``dw + [w_hat x] dtheta``, the others'
        ``J E delta``."""
        A = self.rates(J @ self.embedding(X))
        A[:, self.theta[:, None], self.theta] = skew(X[:, self.layout.w_B])
        A[:, self.theta[:, None], self.w] = np.eye(3)
        return A * h, self.rates(B) * h


@dataclass
class Belief:
    """A filter's estimate of its runs at one instant: states ``x`` (k, nx), biases ``b`` (k, nb) and the error
    covariance ``P`` (k, d, d)."""

    x: np.ndarray
    b: np.ndarray
    P: np.ndarray

    def copy(self) -> "Belief":
        return Belief(self.x.copy(), self.b.copy(), self.P.copy())


@dataclass
class Instant:
    """One control instant of a filter's history: its posterior, the command held up to it (``tau``), and what
    took the posterior before it to this one: the transition ``Phi`` and ``transfer``, the product of this
    instant's updates' ``I - K H`` (so that an error at an earlier instant reaches this one through
    ``transfer Phi``; None: the identity, or not kept by a filter that fuses no late readings)."""

    post: Belief
    tau: np.ndarray
    Phi: np.ndarray | None
    transfer: np.ndarray | None


class Filter:
    """The EKF of runs side by side (each on its own model's parameters).

    ``groups`` (k,) says which runs share one covariance (0 .. g-1): the covariance algebra (the transition, the
    gains) is done once per group, at its first run's estimate (:attr:`rep`), and every run's own estimate is
    corrected by its group's gain. Runs of one model stepping side by side at the same instants with the same
    sensors differ in their gains only through their states (as the kinematic filter's runs, which share theirs);
    each run in its own group is the EKF of each run."""

    def __init__(self, models: list, options: dict, groups: np.ndarray | None = None):
        model = models[0]
        self.models, self.k = models, len(models)
        self.group = np.arange(self.k) if groups is None else np.asarray(groups)
        self.g = int(self.group.max()) + 1
        self.rep = np.array([int(np.flatnonzero(self.group == j)[0]) for j in range(self.g)])
        self.err = err = ErrorState(model.layout)
        self.h = float(options["period_s"])
        variances = dict(options.get("variances", {}))
        unknown = sorted(set(variances) - set(SIGNALS))
        if unknown:
            raise ValueError(f"ekf: no measurement model for signal {unknown[0]!r} (it reads {', '.join(SIGNALS)})")
        self.variances = {s: np.maximum(np.atleast_1d(np.asarray(v, dtype=float)), FLOOR) for s, v in variances.items()}
        self.lags = {s: lag(v, self.h) for s, v in options.get("latencies", {}).items()}
        self.momentum = bool(options.get("momentum", True))
        torque = options.get("torque_sigma")
        self.torque_variance = float(options.get("torque_variance", 0.0) if torque is None else torque**2)
        self.acceleration_sigma = float(options.get("acceleration_sigma", 0.0))
        self.every = int(options.get("jacobian_every", 1))
        self.allowance = float(options.get("model_sigma", 1.0))
        biased = {s: tuple(map(float, b)) for s, b in options.get("biases", {}).items()
                  if s in BIASED and s in variances and (b[0] > 0 or b[1] > 0)}
        self.bias = {s: np.arange(err.d + 3 * i, err.d + 3 * i + 3) for i, s in enumerate(biased)}
        self.bias_prior, self.nb = biased, 3 * len(biased)
        self.d = err.d + self.nb
        self.params = np.array([m.params for m in models])
        k, g = self.k, self.g
        self.step = Columns(plant_step_function(model, int(options.get("substeps", SUBSTEPS))), k, compile=False)
        self.forward = Columns(forward_function(model), k, compile=False)
        self.conserved = Columns(conservation_function(model), k, compile=False)
        self.jacobian = Columns(dynamics_jacobian(model), g, compile=False)

    # --- the start, the steps ---

    def reset(self, X0: np.ndarray) -> None:
        P = np.zeros((self.g, self.d, self.d))
        for s, idx in self.bias.items():
            P[:, idx, idx] = self.bias_prior[s][0] ** 2
        self.belief = Belief(np.array(X0, dtype=float), np.zeros((self.k, self.nb)), P)
        self.start, self.lost = self.belief.copy(), np.zeros(self.k, dtype=bool)
        self.finite_P = P.copy()
        self.c0 = self.conserved(self.belief.x, self.params)[0]
        self.history: list[Instant] = []
        self.depth = max(self.lags.values(), default=0) + 1
        self.steps, self.J = 0, None
        self.constraint, self.nis = None, None
        self.ratio, self.doubt = np.ones(self.g), np.zeros(self.g)

    def update(self, m: dict, tau: np.ndarray, start: bool) -> np.ndarray:
        """One control instant: the prediction over the step under ``tau`` (not at the ``start``), the readings taken
        now, the conservation laws, then the readings that were taken earlier and arrive now (:meth:`late`)."""
        now = {s: v for s, v in m.items() if self.lags.get(s, 0) == 0}
        Phi = None
        if start:
            self.jacobians(self.belief, tau)
            prior = self.belief
        else:
            prior, Phi = self.predict(self.belief, tau)
        self.transfer = None  # (the identity)
        self.belief = self.correct(prior, now, tau)
        self.history.append(Instant(self.belief, tau, Phi, self.transfer))
        self.history = self.history[-self.depth:]
        late = {}
        for s, v in m.items():
            if self.lags.get(s, 0) > 0:
                late.setdefault(self.lags[s], {})[s] = v
        for lag_, readings in sorted(late.items()):
            if lag_ < len(self.history):
                self.belief = self.late(self.history[-1 - lag_], lag_, readings)
                self.history[-1].post = self.belief
        return self.belief.x

    def late(self, then: Instant, steps: int, m: dict) -> Belief:
        """The readings ``m`` taken ``steps`` instants ago (at ``then``), fused now (Larsen, Andersen, Ravn and
        Poulsen 1998): their innovation and gain at that instant's posterior, carried here by ``M``, the product of
        the instants since of ``transfer Phi`` (the cross-covariance of now's error with then's is ``M P_then``):
        for a linear system the estimate and covariance are those of fusing them then and filtering since."""
        M = None  # (the identity)
        for entry in self.history[len(self.history) - steps:]:
            step = entry.Phi if entry.transfer is None else entry.transfer @ entry.Phi
            M = step if M is None else step @ M
        y, H, R = self.stacked(then.post, m, then.tau)
        P_then = then.post.P
        PHt = M @ P_then @ H.transpose(0, 2, 1)
        S = H @ P_then @ H.transpose(0, 2, 1) + R
        K = solve(S, PHt.transpose(0, 2, 1)).transpose(0, 2, 1)
        out = self.shifted(self.belief, np.einsum("kij,kj->ki", K[self.group], y))
        out.P = self.belief.P - K @ PHt.transpose(0, 2, 1)
        out.P = 0.5 * (out.P + out.P.transpose(0, 2, 1))
        return out

    def predict(self, belief: Belief, tau: np.ndarray) -> tuple[Belief, np.ndarray]:
        """The prior at the next instant under ``tau`` held: each run's model RK4 step; each group's covariance
        through its transition and process noise."""
        err, h, g, d, rep = self.err, self.h, self.g, self.d, self.rep
        if self.steps % self.every == 0:
            self.jacobians(belief, tau)
        self.steps += 1
        Ah, Bh = err.transition(self.J, self.B, belief.x[rep], h)
        A = np.zeros((g, d, d))
        A[:, :err.d, :err.d] = Ah
        Phi = np.eye(d) + A + 0.5 * A @ A
        G = np.zeros((g, d, Bh.shape[2]))
        G[:, :err.d] = Bh + 0.5 * Ah @ Bh
        Q = self.torque_variance * G @ G.transpose(0, 2, 1)
        if self.acceleration_sigma > 0:  # joint accelerations, the base reacting: the torques H* a
            Ga = G @ solve(self.B[:, err.x_of["qd"], :], np.broadcast_to(np.eye(err.n), (g, err.n, err.n)))
            Q += self.acceleration_sigma**2 * Ga @ Ga.transpose(0, 2, 1)
        if self.allowance > 0 and self.doubt.any():  # white accelerations of every coordinate: breaks momentum
            a = self.doubt * self.allowance**2
            for pos, vel in ((err.r, err.v), (err.theta, err.w), (err.q, err.qd)):
                Q[:, pos, pos] += (a * h**4 / 4)[:, None]
                Q[:, vel, vel] += (a * h**2)[:, None]
                Q[:, pos, vel] += (a * h**3 / 2)[:, None]
                Q[:, vel, pos] += (a * h**3 / 2)[:, None]
        for s, idx in self.bias.items():
            Q[:, idx, idx] += self.bias_prior[s][1] ** 2 * h
        diag = np.einsum("kii->ki", belief.P[:, :err.d, :err.d])
        Q[:, range(err.d), range(err.d)] += LINEARISATION**2 + INFLATION**2 * diag
        x = self.step(belief.x, tau, np.array([h]), self.params)[0]
        P = Phi @ belief.P @ Phi.transpose(0, 2, 1) + Q
        return Belief(x, belief.b.copy(), P), Phi

    def jacobians(self, belief: Belief, tau: np.ndarray) -> None:
        """The forward dynamics' Jacobians at each group's estimate."""
        rep = self.rep
        _, self.J, self.B = self.jacobian(belief.x[rep], tau[rep], self.params[rep])

    def shifted(self, belief: Belief, D: np.ndarray) -> Belief:
        """``belief`` with its estimates moved by error coordinates ``D`` (k, d) (its covariances as they are)."""
        return Belief(self.err.retract(belief.x, D[:, :self.err.d]), belief.b + D[:, self.err.d:], belief.P)

    # --- the corrections ---

    def correct(self, belief: Belief, m: dict, tau: np.ndarray) -> Belief:
        """The readings ``m`` taken at this instant, then the conservation laws (after the start)."""
        if any(s in self.variances for s in m):
            belief, self.nis = self.gain(belief, *self.stacked(belief, m, tau))
            self.track(*self.nis)
        self.read = belief  # (the estimate before the conservation laws move it: what the readings say)
        if self.momentum and self.steps > 0:
            belief = self.conserve(belief, self.doubt[self.group] == 0)
        return belief

    def track(self, nis: np.ndarray, dof: int) -> None:
        """How far the model is from explaining the readings: their normalised innovations squared per degree of
        freedom, averaged over the group's runs and about :data:`MEMORY` instants (``ratio``; 1 when the model and
        the noise are right), and the doubt it casts, ``ratio - TRUSTED`` where positive: the multiple of
        ``model_sigma^2`` of the model error the next predictions allow (an adaptive process noise); while it is not
        zero the model's conservation laws are not imposed and its accelerations are as uncertain. The true model's
        filter stays the plain EKF."""
        per_run = np.minimum(np.nan_to_num(nis / dof, nan=1.0), 1e12)
        going = (~self.lost).astype(float)  # (a run lost or ended casts no doubt on the runs it shared with)
        count = np.bincount(self.group, going, self.g)
        per_group = np.where(count > 0, np.bincount(self.group, per_run * going, self.g) / np.maximum(count, 1), 1.0)
        weight = 1.0 / MEMORY
        self.ratio = (1 - weight) * self.ratio + weight * per_group
        self.doubt = np.clip(self.ratio - TRUSTED, 0.0, DOUBT) if self.allowance > 0 else np.zeros(self.g)

    def stacked(self, belief: Belief, m: dict, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The innovations (k, m) of the readings ``m``, and their Jacobians (g, m, d) and noise covariance (g, m, m)
        at each group's estimate."""
        self.cache = {}  # what several readings share at this estimate: rotations, the model's rates
        rows = [self.reading(belief, s, np.atleast_2d(np.asarray(v, dtype=float)), tau) for s, v in m.items()
                if s in self.variances]
        y = np.concatenate([r[0] for r in rows], axis=1)
        H = np.concatenate([r[1] for r in rows], axis=1)
        R = np.zeros((self.g, y.shape[1], y.shape[1]))
        at = 0
        for _, _, block in rows:
            size = block.shape[1]
            R[:, at:at + size, at:at + size] = block
            at += size
        return y, H, R

    def gain(self, belief: Belief, y: np.ndarray, H: np.ndarray, R: np.ndarray) -> tuple[Belief, tuple]:
        """The Kalman update with innovations ``y`` (k, m) and each group's ``H`` (g, m, d), ``R`` (g, m, m) (Joseph
        form); and the runs' normalised innovations squared with their degrees of freedom."""
        P = belief.P
        PHt = P @ H.transpose(0, 2, 1)
        S_inv = solve(H @ PHt + R, np.broadcast_to(np.eye(H.shape[1]), (self.g, H.shape[1], H.shape[1])))
        K = PHt @ S_inv
        out = self.shifted(belief, np.einsum("kij,kj->ki", K[self.group], y))
        I_KH = np.eye(self.d) - K @ H
        out.P = I_KH @ P @ I_KH.transpose(0, 2, 1) + K @ R @ K.transpose(0, 2, 1)
        if self.depth > 1:  # (kept for the late readings only)
            self.transfer = I_KH if self.transfer is None else I_KH @ self.transfer
        nis = np.einsum("ki,kij,kj->k", y, S_inv[self.group], y)
        return out, (nis, y.shape[1])

    def conserve(self, belief: Belief, trusted: np.ndarray) -> Belief:
        """The model's momentum and mass centre at their start values. Its dynamics and the process noise (torques,
        :meth:`predict`) conserve both, so the covariance has no spread along them; what the updates leave is the
        estimate's second-order violation, removed by moving the base (its position for the mass centre, its
        velocities for the momentum: the constraint solved for them). Runs whose model is in doubt (``trusted``
        False) keep their estimate."""
        base, base_x = self.err.base, self.err.base_x
        for _ in range(ITERATIONS):  # the angular momentum is bilinear in the base position and velocities
            c, C = self.conserved(belief.x, self.params)
            D = np.zeros((self.k, self.d))
            D[:, base] = solve(C[:, :, base_x], np.where(trusted[:, None], self.c0 - c,
                                                         0.0)[:, :, None])[:, :, 0]
            belief = self.shifted(belief, D)
        self.constraint = (C[self.rep], belief.x[self.rep])  # (for nees: each group's, at its estimate)
        return belief

    def reading(self, belief: Belief, s: str, z: np.ndarray, tau) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Signal ``s``'s innovations (k, m), and at each group's estimate its Jacobian ``H`` (g, m, d) and noise
        covariance (g, m, m)."""
        err, x, rep, g = self.err, belief.x, self.rep, self.g
        view = err.layout.view(x)
        width = 3 if s == "quat_B" else z.shape[1]
        H = np.zeros((g, width, self.d))
        R = np.zeros((g, width, width))
        if s != "quat_B":
            R[:] = np.diag(np.broadcast_to(self.variances[s], (width,)))
        if s == "x":
            y = err.difference(z, x)
            H[:, :, :err.d] = np.eye(err.d)
        elif s in ("q", "qd", "r_B", "xy"):
            part = {"q": "q", "qd": "qd", "r_B": "r", "xy": "r"}[s]
            idx = getattr(err, part)[:width]
            y = z - x[:, err.x_of[part][:width]]
            H[:, np.arange(width), idx] = 1.0
        elif s == "quat_B":
            y = (Rotation.from_quat(z) * Rotation.from_quat(view.quat_B).inv()).as_rotvec()
            H[:, :, err.theta] = np.eye(3)
            Rb = quat_matrix(view.quat_B[rep])  # a per-axis variance is in the base frame's axes
            R = Rb @ (np.broadcast_to(self.variances[s], (3,)) * np.eye(3)) @ Rb.transpose(0, 2, 1)
        elif s == "yaw":
            Rb = quat_matrix(view.quat_B)
            y = np.angle(np.exp(1j * (z[:, 0] - np.arctan2(Rb[:, 1, 0], Rb[:, 0, 0]))))[:, None]
            H[:, 0, err.theta[2]] = 1.0
        elif s in ("v_B", "w_B", "a_B", "alpha_B"):
            y, H = self.base_reading(belief, s, z, tau, H)
        else:  # qdd
            y = z - self.model_rates(belief, tau)[:, err.x_of["qd"]]
            H[:, :, :err.d] = self.rates(belief)[:, err.qd]
        if s in ("qdd", "a_B", "alpha_B"):
            # the acceleration read is under the torque applied, the commanded one with the actuators' noise; and the
            # model's accelerations are as doubtful as the model
            rows = {"qdd": err.x_of["qd"], "a_B": err.x_of["v"], "alpha_B": err.x_of["w"]}[s]
            Bu = self.B[:, rows, :] if s == "qdd" else self.to_base(belief)[rep] @ self.B[:, rows, :]
            R = R + self.torque_variance * Bu @ Bu.transpose(0, 2, 1) + \
                (self.doubt * self.allowance**2)[:, None, None] * np.eye(width)
        return y, H, R

    def rates(self, belief: Belief) -> np.ndarray:
        """``d x_dot / d delta`` in error coordinates' rows (g, d0, d0) from the step's Jacobian, at each group's
        estimate."""
        if "rates" not in self.cache:
            self.cache["rates"] = self.err.rates(self.J @ self.err.embedding(belief.x[self.rep]))
        return self.cache["rates"]

    def model_rates(self, belief: Belief, tau: np.ndarray) -> np.ndarray:
        """The model's state rates (k, nx) at the estimates under ``tau``."""
        if "model" not in self.cache:
            self.cache["model"] = self.forward(belief.x, tau, self.params)[0]
        return self.cache["model"]

    def to_base(self, belief: Belief) -> np.ndarray:
        """The rotations Σ_I -> base frame (k, 3, 3) of the estimates."""
        if "to_base" not in self.cache:
            self.cache["to_base"] = quat_matrix(self.err.layout.view(belief.x).quat_B).transpose(0, 2, 1)
        return self.cache["to_base"]

    def base_reading(self, belief: Belief, s: str, z: np.ndarray, tau, H: np.ndarray):
        """A base-frame reading ``R^T u + b``: ``u`` the base velocity (``v_B``, ``w_B``) or acceleration (``a_B``,
        ``alpha_B``, from the model's forward dynamics under ``tau``) in Σ_I, ``b`` its bias state if it has one."""
        err, x, rep = self.err, belief.x, self.rep
        Rt = self.to_base(belief)
        part = "v" if s in ("v_B", "a_B") else "w"
        if s in ("v_B", "w_B"):
            u = x[:, err.x_of[part]]
            H[:, :, getattr(err, part)] = Rt[rep]
        else:
            u = self.model_rates(belief, tau)[:, err.x_of[part]]
            H[:, :, :err.d] = Rt[rep] @ self.rates(belief)[:, getattr(err, part)]
        H[:, :, err.theta] += Rt[rep] @ skew(u[rep])  # R = exp(dtheta) R_hat: d(R^T u)/d dtheta = R_hat^T [u x]
        predicted = rotate(Rt, u)
        if s in self.bias:
            predicted = predicted + belief.b[:, self.bias[s] - err.d]
            H[:, :, self.bias[s]] = np.eye(3)
        return z - predicted, H

    def set_aside(self) -> None:
        """Runs whose estimate is no longer finite are lost (and a group's representative whose covariance is no
        longer finite): their rows restart from the start, so that the batched algebra stays finite; their
        estimates are NaN to the loop, which ends them. Such a group takes its last finite covariance back and its
        first run still going as its representative: the runs sharing it go on."""
        b = self.belief
        broken = ~np.isfinite(b.P).all(axis=(1, 2))
        bad = ~(np.isfinite(b.x).all(axis=1) & np.isfinite(b.b).all(axis=1))
        if broken.any():
            bad |= broken[self.group] & np.isin(np.arange(self.k), self.rep)
        self.lost |= bad
        if not (bad.any() or broken.any()):
            self.finite_P = b.P.copy()
            return
        for belief in [b] + [entry.post for entry in self.history]:
            for name in ("x", "b"):
                getattr(belief, name)[bad] = getattr(self.start, name)[bad]
            belief.P[broken] = self.finite_P[broken]  # the group's last finite covariance, its runs going on
        self.representatives()

    def end(self, rows) -> None:
        """Runs ``rows`` ended (the loop no longer uses them): lost, so that the runs sharing their covariance go on
        without them (:meth:`representatives`, :meth:`track`)."""
        self.lost[rows] = True
        self.representatives()

    def representatives(self) -> None:
        """Each group's first run still going as its representative (a group with none keeps its last)."""
        for j in range(self.g):
            going = np.flatnonzero((self.group == j) & ~self.lost)
            if len(going):
                self.rep[j] = going[0]

    # --- what it tells ---

    def nees(self, X: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The NEES of the state part of the estimates of runs ``rows`` against their true states ``X[rows]`` (``X``
        (k, nx)), and its degrees of freedom (len(rows),): over the state's error coordinates but the directions the
        conservation laws fix (the estimate and the truth both satisfy them), and those the covariance has not yet
        opened (a start known exactly). Only the groups of ``rows`` are decomposed."""
        err = self.err
        used, group = np.unique(self.group[rows], return_inverse=True)  # the groups asked, and each row's among them
        e = err.difference(X[rows], self.belief.x[rows])
        P = self.belief.P[used, :err.d, :err.d]
        if self.momentum and self.constraint is not None:  # each group's basis, at its estimate
            C, x = self.constraint
            constraint = C[used] @ self.err.embedding(x[used])
            N = np.linalg.qr(np.nan_to_num(constraint).transpose(0, 2, 1), mode="complete")[0][:, :, CONSERVED:]
            e = np.einsum("kji,kj->ki", N[group], e)
            P = N.transpose(0, 2, 1) @ P @ N
        scale = np.sqrt(np.maximum(np.einsum("kii->ki", P), 1e-300))
        Pn = np.nan_to_num(P / scale[:, :, None] / scale[:, None, :])
        en = e / scale[group]
        values, vectors = np.linalg.eigh(Pn)
        keep = values > 1e-9 * values[:, -1:]
        inverse = np.where(keep, 1.0 / np.where(keep, values, 1.0), 0.0)
        coordinates = np.einsum("kji,kj->ki", vectors[group], en)
        nees = np.sum(coordinates**2 * inverse[group], axis=1)
        return np.where(self.lost[rows], np.nan, nees), keep.sum(axis=1)[group]


class Identified(NamedTuple):
    """An estimator's estimate of an identified body: ``theta`` (10,) (mass, mass centre, inertia about it, in the
    body's frame), ``covariance`` (10, 10), ``ratio``: how far the estimate and the errors the estimator states
    explain its data (1 when they do: the momentum fit's cost per degree of freedom), and ``in_force``: the run's own
    filter's readings' normalised innovations squared per degree of freedom, averaged over the last instants, on the
    model its controller holds (1 when that model explains them)."""

    theta: np.ndarray
    covariance: np.ndarray
    ratio: float
    in_force: float = 1.0


def in_band(nees: np.ndarray, dof: np.ndarray, band: float = BAND) -> np.ndarray:
    """Whether each NEES lies within the two-sided ``band`` of the chi-square distribution of its degrees of freedom."""
    dof = np.asarray(dof)
    low, high = (np.where(dof > 0, 2 * gammaincinv(dof / 2, p), np.nan) for p in ((1 - band) / 2, (1 + band) / 2))
    return (nees >= low) & (nees <= high)  # (scipy.stats' chi2.ppf, the same numbers: its import costs a second)


class ExtendedKalman:
    """``ekf`` (module docstring): one stacked instance for the runs side by side. Every run's state estimate is a
    :class:`Filter`'s on its controller's model; a run that identifies a body (``identify``) has besides the body's
    momentum fit over its state estimates (:class:`controllers.momentum_fit.MomentumFit`), whose estimate the
    controller is offered (:meth:`identified`): an estimate never reaches the loop but through the controller. What
    the controller adopts the filter's model takes too (:meth:`adopted`).

    Options (:data:`OPTIONS`; the loop adds ``period_s``, the sensors' ``variances``, ``biases`` and
    ``latencies``, ``torque_variance`` (the actuators' noise), and per run ``identify`` (the link its controller
    identifies, or None) and ``groups`` (the runs that may share their covariance))."""

    stacked = True
    OPTIONS = OPTIONS

    def __init__(self, models, options: dict | None = None):
        options = dict(options or {})
        models = models if isinstance(models, list) else [models]
        identify = options.get("identify") or [None] * len(models)
        share = options.get("groups") if options.get("share_covariance", True) else None
        keys = list(share) if share is not None else list(range(len(models)))
        keys = [(None, k) if identify[k] is not None else key for k, key in enumerate(keys)]  # a model that may change
        labels: dict = {}
        groups = np.array([labels.setdefault(keys[k], len(labels)) for k in range(len(models))])
        self.filter = Filter(models, options, groups)
        kinds: dict = {}  # the runs identifying one body of one model share one (stacked) fit
        for k, (model, link) in enumerate(zip(models, identify)):
            if link is None:
                continue
            if model.description.frames[link].xyz.any() or not np.allclose(model.description.frames[link].R, np.eye(3)):
                raise ControlError(f"ekf: link {link!r} is fixed to its body away from the body's frame; identify the "
                                   "body's own link")
            kinds.setdefault((model.description.body_index(link), model.params.tobytes()), []).append(k)
        self.rows = list(kinds.values())
        self.fits = [MomentumFit(models[rows[0]], identify[rows[0]], len(rows)) for rows in self.rows]
        self.fit_every = max(1, round(FIT_EVERY / float(options["period_s"])))  # control steps
        self.K, self.nx = len(models), models[0].nx

    def reset(self, t0: float, x0: np.ndarray) -> None:
        X0 = np.atleast_2d(np.asarray(x0, dtype=float))
        self.single = np.ndim(x0) == 1
        X0 = np.broadcast_to(X0, (self.K, self.nx))
        self.filter.reset(X0)
        for rows, f in zip(self.rows, self.fits):
            moving = np.abs(self.filter.c0[rows, :6]).max(initial=0.0)
            if moving > 1e-9 * max(1.0, float(np.abs(X0[rows]).max())):  # the fit's MC equations: zero momentum
                raise ControlError(f"ekf: identifying a link needs a start at rest (zero momentum); the start's is "
                                   f"{moving:.3g} N s or N m s")
            f.reset()
        self.started, self.steps = False, 0

    def update(self, t: float, measurements: dict, tau: np.ndarray) -> np.ndarray:
        tau = np.broadcast_to(np.atleast_2d(np.asarray(tau, dtype=float)), (self.K, np.shape(tau)[-1]))
        m = {s: np.atleast_2d(np.asarray(v, dtype=float)) for s, v in measurements.items()}
        f = self.filter
        with np.errstate(all="ignore"):  # a run gone non-finite is set aside (its row NaN from now on)
            try:
                f.update(m, tau, not self.started)
            except ValueError:  # a quaternion gone non-finite in one run's rotations
                f.belief.x[~np.isfinite(f.belief.x).all(axis=1)] = np.nan
        f.set_aside()
        self.started = True
        self.steps += 1
        for rows, fit in zip(self.rows, self.fits):  # the estimates the readings gave, before the model's laws
            X, spread = f.read.x[rows], self.spread(rows)
            ok = np.isfinite(X).all(axis=1) & np.isfinite(spread).all(axis=1) & ~f.lost[rows]
            fit.add(np.where(ok[:, None], X, f.start.x[rows]), spread, ok)
            if self.steps % self.fit_every == 0:
                fit.fit()
        out = np.where(self.filter.lost[:, None], np.nan, self.filter.belief.x)
        return out[0] if self.single else out

    def spread(self, rows: list[int]) -> np.ndarray:
        """The variances (len(rows), 3 + n) of the runs' estimates of ``w_B`` (their mean over the axes: any frame)
        and of ``qd``, from their groups' covariances (at least :data:`FLOOR`)."""
        f = self.filter
        diag = np.einsum("kii->ki", f.belief.P[f.group[rows]])
        w = np.repeat(diag[:, f.err.w].mean(axis=1, keepdims=True), 3, axis=1)
        return np.maximum(np.concatenate([w, diag[:, f.err.qd]], axis=1), FLOOR)

    def nees(self, X: np.ndarray, rows=None) -> tuple[np.ndarray, np.ndarray]:
        """For the runs ``rows`` (default all): the NEES of each one's state estimate against its true state
        (:meth:`Filter.nees`) and its degrees of freedom."""
        X = np.atleast_2d(X)
        return self.filter.nees(X, np.arange(len(X)) if rows is None else np.asarray(rows, dtype=int))

    def identified(self) -> list:
        """Per run: None, or for a run that identifies a body an :class:`Identified`: its momentum fit's estimate of
        the body's ten parameters (mass, mass centre, inertia about it), their covariance and the fit's ratio, and
        the run's own filter's innovations' ratio (:meth:`Filter.track`)."""
        out = [None] * self.K
        for rows, fit in zip(self.rows, self.fits):
            theta, in_force = fit.theta, self.filter.ratio[self.filter.group]
            for i, k in enumerate(rows):
                if not self.filter.lost[k]:
                    out[k] = Identified(theta[i], fit.covariance[i], float(fit.ratio[i]), float(in_force[k]))
        return out

    def ended(self, k: int) -> None:
        """Run ``k`` ended: its filter no longer stands for the runs sharing its covariance (:meth:`Filter.end`)."""
        self.filter.end([k])

    def adopted(self, k: int, theta: np.ndarray) -> None:
        """Run ``k``'s controller took ``theta`` for its identified body: its filter's model takes it too (the
        conservation laws' start values with it, its estimate moved onto them at once, whatever its doubt: that is
        the old model's; the run has its own covariance and doubt, see ``__init__``)."""
        for rows, fit in zip(self.rows, self.fits):
            if k in rows:
                self.filter.params[k, fit.slots] = theta
                self.filter.c0[k] = self.filter.conserved(self.filter.start.x, self.filter.params)[0][k]
                if self.filter.momentum:  # its estimate onto the new model's conservation laws at once
                    self.filter.belief = self.filter.conserve(self.filter.belief, np.arange(self.K) == k)
