"""A body's inertial parameters from the momentum a run's state estimates show, the base's linear velocity unknown.

The MC equations (:mod:`framework.identification.regressors`: six per instant, linear in the unknown body's
``phi = (1/m, c, I#)``) need the base's linear velocity. A flight suite measures none: a state estimator infers it
from its own model's momentum (a wrong model, a wrong velocity) or from integrated accelerometers (their bias).
The joint angles and rates and the base's attitude and angular velocity it estimates well. So here the base's
linear velocity at each instant is a nuisance, and the errors of the other velocities are errors in the
variables:

* The momentum is linear in the velocities ``u = (v_B, w_B, qd)`` (base frame): the equations' residual at instant
  ``k`` is ``r_k = N_k(phi) u_k``, ``N_k`` (6 x (6 + n)) affine in ``phi`` (from the regressors at unit velocities).
* The estimates of ``w_B`` and ``qd`` carry errors of the variances the state estimator states (its covariance),
  so ``r_k`` carries ``S_k = N_m S_u N_m^T`` (``N_m``: the columns of the measured velocities).
* ``v_B`` is the generalized least-squares solution in ``S_k``'s metric, and the cost is the rest,
  ``sum_k r_k^T S_k^-1 r_k``: the errors-in-variables likelihood (to first order in the errors), which weighs an
  instant by how much its equations say, unlike plain least squares on noisy states (biased: tests/test_adaptive.py).

Minimised by Levenberg-Marquardt over every instant so far (:meth:`MomentumFit.fit`), each step with the weights
``S_k^-1`` held where it starts (iteratively reweighted least squares), from the last estimate and,
every :data:`PRIOR_EVERY` fits, from the prior (a fit that wandered into a wrong minimum early is left); an instant
whose cost is an outlier (a state estimate that jumped as a late reading was fused) is left out of a descent. Its
covariance is the inverse of the whitened Jacobian's normal matrix, through ``phi -> theta``, infinite for a
parameter along a direction the data do not see (:func:`covariance`); ``ratio`` is the cost per degree of freedom (three an
instant less the ten parameters): about 1 when the estimate and the stated errors explain the momentum, a
consistency test. ``benchmarks/online_information.py`` prints how much the readings of a task can tell, against
time.

Holding the weights makes the fit stop where the reweighted problem is solved, not at the cost's own minimum: on
2 s of the Fig. 5 motion (rates to 2e-4 rad/s) 121 kg, where the cost's minimum is 107 kg (105 true); by the
time the data determine the body (3 s in the loop) they agree to 0.3 %. The cost's full gradient (the weights
moving with ``phi``) leads into a degenerate valley instead: small masses, where the momentum's sensitivity to
the rates' errors grows as fast as its residual (0.45 kg in the loop; bounded at the link's own mass, the fit
sits on the bound on that 2 s window). Measured and left.
"""

from __future__ import annotations

import numpy as np

from framework.dynamics import PARAMS_PER_BODY
from framework.errors import ControlError
from framework.identification.regressors import Regressors, mc_measurement
from framework.inertia import BodyInertia, phi_of_theta, theta_of_phi

ITERATIONS = 8  # Levenberg-Marquardt steps per fit from the last estimate at most (it moves little between fits) ...
CONVERGED = 1e-6  # ... until no step lowers the cost by more than this fraction
FROM_PRIOR = 3  # and from the prior, every PRIOR_EVERY fits (a fit that wandered into a wrong minimum is left)
PRIOR_EVERY = 3
PARAMETERS = 10
OUTLIER = 25.0  # an instant whose cost is this many times the median is left out of a descent (chi-square of 3
#                 degrees of freedom: its median 2.37, 59 has a probability of 1e-12)
SINGULAR = 1e-14  # the normal matrix's smallest eigenvalue over its largest (columns scaled) below which it is singular
FLOOR = 1e-12  # the residual covariance's floor, relative to its trace (an instant at rest says nothing)


class Instants:
    """Rows of K runs, one instant at a time: ``array`` (k, instants, ...) of those so far (its capacity doubling as
    it grows, so that a fit does not copy every past instant again)."""

    def __init__(self):
        self.data, self.count = None, 0

    def append(self, rows: np.ndarray) -> None:
        if self.data is None or self.count == self.data.shape[1]:
            grown = np.empty((rows.shape[0], max(16, 2 * self.count)) + rows.shape[1:], rows.dtype)
            if self.data is not None:
                grown[:, : self.count] = self.data[:, : self.count]
            self.data = grown
        self.data[:, self.count] = rows
        self.count += 1

    @property
    def array(self) -> np.ndarray:
        return self.data[:, : self.count]


def covariance(J: np.ndarray) -> np.ndarray:
    """The parameters' covariance (k, 10, 10) of whitened Jacobians ``J`` (k, R, 10): the inverse of the normal
    matrix on the directions the data see, and an infinite variance (its row and column) for every parameter with
    a part along a direction they do not (an eigenvalue below :data:`SINGULAR` of the largest, columns scaled)."""
    scale = np.maximum(np.linalg.norm(J, axis=1), 1e-300)
    Js = J / scale[:, None, :]
    values, vectors = np.linalg.eigh(Js.transpose(0, 2, 1) @ Js)
    seen = values > SINGULAR * values[:, -1:]
    inverse = np.where(seen, 1.0 / np.where(seen, values, 1.0), 0.0)
    out = (vectors * inverse[:, None, :]) @ vectors.transpose(0, 2, 1) / scale[:, :, None] / scale[:, None, :]
    blind = np.einsum("kij,kj->ki", vectors**2, (~seen).astype(float)) > 1e-12  # a part along an unseen direction
    out[blind[:, :, None] | blind[:, None, :]] = np.inf
    return out


class MomentumFit:
    """The fit of one body's parameters for runs side by side (the module docstring). ``model``: the runs' model (its
    other bodies known; the body's own parameters the prior), ``link`` the body's link, ``runs`` how many."""

    def __init__(self, model, link: str, runs: int):
        if model.thrusters is not None:
            raise ControlError("momentum fit: a base with thrusters does not conserve its momentum; identify its "
                               "payload from trials (the before/after studies' identified setups)")
        self.regressors = Regressors(model, link)
        self.n, self.k = model.n, runs
        self.prior = BodyInertia.of(model.inertial(link)).to_theta()
        body = self.regressors.body
        self.slots = slice(PARAMS_PER_BODY * body, PARAMS_PER_BODY * (body + 1))  # the body's in the model's params
        n = self.n  # the velocity columns of a measurement row, v_B first (the nuisance), then w_B, then qd
        self.columns = np.r_[np.arange(3 * n, 3 * n + 6), np.arange(n, 2 * n)]
        self.rest = model.rest_state()
        self.reset()

    def reset(self) -> None:
        self.N = Instants()  # (k, K, 6, 6+n, 11) for K instants
        self.u, self.S, self.valid = [], [], []  # per instant: (k, 3+n) twice, (k,)
        self.phi = np.tile(phi_of_theta(self.prior), (self.k, 1))
        self.covariance = np.full((self.k, PARAMETERS, PARAMETERS), np.inf)
        self.ratio = np.full(self.k, np.inf)
        self.fits = 0

    def add(self, X: np.ndarray, variances: np.ndarray, valid=None) -> None:
        """The runs' state estimates ``X`` (k, nx) at one instant and the variances (k, 3 + n) of their ``w_B`` and
        ``qd``: the momentum's matrix ``N_k`` as a function of ``phi`` (the regressors at each unit velocity).
        ``valid`` (k,): the runs whose estimate counts (default all; the others' rows are left out of every fit)."""
        valid = np.ones(self.k, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
        X = np.where(valid[:, None], X, self.rest)  # (a run not counted: any finite state, left out of the fit)
        rows = mc_measurement(X, self.n)
        u = rows[:, self.columns]
        units = np.repeat(rows[None], len(self.columns), axis=0)
        units[:, :, self.columns] = 0.0
        for i, c in enumerate(self.columns):
            units[i, :, c] = 1.0
        A, y = self.regressors.stack(units.reshape(-1, rows.shape[1]), "MC")
        A, y = A.reshape(len(self.columns), self.k, 6, PARAMETERS), y.reshape(len(self.columns), self.k, 6)
        self.N.append(np.concatenate([A, -y[..., None]], axis=3).transpose(1, 2, 0, 3))  # (k, 6, 6+n, 11)
        self.u.append(u[:, 3:])
        self.S.append(np.where(valid[:, None], np.asarray(variances, dtype=float), 1.0))
        self.valid.append(valid)

    def _residuals(self, phi: np.ndarray, N, u, S, keep: np.ndarray):
        """At ``phi`` (k, 10), over the instants ``keep`` (k, K): the whitened residuals (k, K*6), ``v_B`` at its
        best at each instant, and their Jacobian (k, K*6, 10) (Kaufman's: at the instants' ``v_B`` and weights as
        they are)."""
        k = len(phi)
        Nphi = (N.reshape(k, -1, PARAMETERS + 1) @ np.concatenate([phi, np.ones((k, 1))], axis=1)[:, :, None]
                ).reshape(N.shape[:4])  # (k, K, 6, 6+n)
        Nv, Nm = Nphi[..., :3], Nphi[..., 3:]
        r = np.einsum("kaim,kam->kai", Nm, u)
        C = (Nm * S[:, :, None, :]) @ Nm.transpose(0, 1, 3, 2)
        C += (FLOOR * np.trace(C, axis1=2, axis2=3) + 1e-300)[..., None, None] * np.eye(6)
        W = np.linalg.inv(np.linalg.cholesky(C))  # whitening: W C W^T = I
        Wv, Wr = W @ Nv, W @ r[..., None]
        Gi = np.linalg.inv(Wv.transpose(0, 1, 3, 2) @ Wv)  # (k, K, 3, 3)
        coefficients = Gi @ (Wv.transpose(0, 1, 3, 2) @ Wr)  # minus the base velocity at its best
        residual = (Wr - Wv @ coefficients)[..., 0] * keep[..., None]
        velocities = np.concatenate([-coefficients[..., 0], u], axis=2)  # (k, K, 6+n)
        WJ = W @ (velocities[:, :, None, None, :] @ N[..., :PARAMETERS])[:, :, :, 0]  # (k, K, 6, 10)
        J = (WJ - Wv @ (Gi @ (Wv.transpose(0, 1, 3, 2) @ WJ))) * keep[..., None, None]
        return residual.reshape(k, -1), J.reshape(k, -1, PARAMETERS)

    def fit(self) -> None:
        """The estimate over every instant so far: Levenberg-Marquardt from the last estimate (until converged, at
        most :data:`ITERATIONS` steps) and every :data:`PRIOR_EVERY` fits from the prior (:data:`FROM_PRIOR` steps),
        the one with the lower cost per instant kept (the two descents may leave out different outliers)."""
        K = self.N.count
        if 3 * K <= PARAMETERS:
            return
        N, u, S = self.N.array, np.stack(self.u, axis=1), np.stack(self.S, axis=1)
        valid = np.stack(self.valid, axis=1)
        phi, cost, J, kept = self._descend(self.phi, N, u, S, valid, ITERATIONS)
        if self.fits % PRIOR_EVERY == 0 and self.fits > 0:  # (the first fit starts from the prior anyway)
            phi_p, cost_p, J_p, kept_p = self._descend(np.tile(phi_of_theta(self.prior), (self.k, 1)), N, u, S,
                                                       valid, FROM_PRIOR)
            prior = cost_p / np.maximum(kept_p, 1) < cost / np.maximum(kept, 1)
            phi, cost = np.where(prior[:, None], phi_p, phi), np.where(prior, cost_p, cost)
            kept, J = np.where(prior, kept_p, kept), np.where(prior[:, None, None], J_p, J)
        self.fits += 1
        self.phi, self.ratio = phi, cost / np.maximum(3 * kept - PARAMETERS, 1)
        d = np.ones((self.k, PARAMETERS))  # d theta / d phi, diagonal: m = 1 / phi_0, the rest the same
        d[:, 0] = -1.0 / phi[:, 0] ** 2  # (elementwise: an infinite variance stays infinite)
        self.covariance = covariance(J) * d[:, :, None] * d[:, None, :]

    def _descend(self, phi: np.ndarray, N, u, S, valid: np.ndarray, iterations: int):
        """Levenberg-Marquardt from ``phi`` (k, 10) (at most ``iterations`` steps, fewer once every run's steps no
        longer change its cost by :data:`CONVERGED` of it), its steps kept to positive masses, each step with the
        weights held where it starts (iteratively reweighted: the module docstring says why), over the valid
        instants that are not outliers at the start (their cost at most :data:`OUTLIER` times the median: a state
        estimate that jumped as a late reading was fused). The estimate, its cost, the residuals' Jacobian there,
        the number of instants kept."""
        r, J = self._residuals(phi, N, u, S, valid)
        per_instant = np.sum(r.reshape(self.k, -1, 6) ** 2, axis=2)
        median = np.array([np.median(c[v]) if v.any() else 0.0 for c, v in zip(per_instant, valid)])
        keep = valid & (per_instant <= OUTLIER * median[:, None])
        rows = np.repeat(keep, 6, axis=1)  # (the instants' six equations each)
        r, J = r * rows, J * rows[:, :, None]
        cost, mu = np.sum(r**2, axis=1), np.full(self.k, 1e-3)
        for _ in range(iterations):
            scale = np.maximum(np.linalg.norm(J, axis=1), 1e-300)
            Js = J / scale[:, None, :]
            H = Js.transpose(0, 2, 1) @ Js + mu[:, None, None] * np.eye(PARAMETERS)
            g = np.einsum("kri,kr->ki", Js, r)
            trial = phi - np.linalg.solve(H, g[..., None])[..., 0] / scale
            r_t, J_t = self._residuals(trial, N, u, S, keep)
            cost_t = np.sum(r_t**2, axis=1)
            better = np.isfinite(cost_t) & (cost_t < cost) & (trial[:, 0] > 0)
            converged = np.abs(cost - cost_t) <= CONVERGED * cost  # (a step that changes nothing, taken or not)
            phi = np.where(better[:, None], trial, phi)
            r, J = np.where(better[:, None], r_t, r), np.where(better[:, None, None], J_t, J)
            cost = np.where(better, cost_t, cost)
            mu = np.where(better, mu / 10, mu * 10)
            if np.all(converged | (~better & (mu >= 1e3))):  # every run converged, or without a descent step
                break
        return phi, cost, J, keep.sum(axis=1)

    @property
    def theta(self) -> np.ndarray:
        """The runs' estimates (k, 10): mass, mass centre, inertia about it."""
        return np.array([theta_of_phi(p) for p in self.phi])
