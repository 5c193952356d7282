"""Estimators that use every sample of the fitted records: weighted least squares and errors-in-variables.

The paper's procedure (:meth:`~framework.studies.identification.Experiment.estimate`) fits each noisy
record by a polynomial, takes five samples per trial and solves ``A(meas) phi = y(meas)`` by
ordinary least squares. The regressor is built from noisy measurements, so the solution is biased
(errors in variables), and five samples waste the fitted curves. The estimators here take the same
noisy records and

* :func:`weighted_all_samples` — stack the regressor at every instant of the fitted curves and
  weight the equations by their noise propagated from the fitted measurements (each row by its
  standard deviation, or by default each instant's six equations by their covariance), reweighted
  at the new estimate. Much less scatter; the errors-in-variables bias is reduced, not removed.
* :func:`instrumental_variables` — fit the even and the odd samples of each record separately;
  their noises are independent, so the regressor of one half is an instrument for the other's.
* :func:`total_least_squares` — generalized total least squares (Koopmans / bias-compensated):
  the first-order noise covariance of the augmented rows ``[A, -y]`` is propagated through the
  regressors' Jacobian and removed by a generalized eigenproblem.

What is expensive and does not depend on the noise (the fit operators, the exact records, the
compiled regressors) is in a :class:`Setup`, made once (:func:`prepare`); a noise draw supplies
only the noisy records (:func:`noisy_records`, the draw :meth:`Experiment.samples` makes for the
same seed). :func:`estimate_wls`, :func:`estimate_iv` and :func:`estimate_tls` do both for an
:class:`~framework.studies.identification.Experiment` (``(exp, trials, method, seed)``, like
``exp.estimate``), the setup cached on the experiment. Each estimator returns an
:class:`~framework.identification.estimate.Estimate` with the rank, condition and determined
parameters of the stacked weighted regressor, as :func:`~framework.identification.estimate.solve`
reports them.

Noise model and approximations (said once here, used throughout):

* each signal channel has independent white Gaussian noise of standard deviation ``sigma[name]``
  (plus a quantization step ``q`` counted as variance ``q^2 / 12``); every channel of a trial is
  fitted by the same linear operator ``W`` (degree-``degree`` Legendre least squares), so the
  fitted value at instant ``i`` has variance ``sigma^2 * sum_j W[i, j]^2`` (the fit operator's row
  sum of squares);
* the fitted errors at different instants are strongly correlated (the fit has only ``degree + 1``
  degrees of freedom). The weights use the *diagonal* approximation: each instant's variance alone,
  the correlation between instants ignored. This changes the weights, not the consistency of IV or
  TLS; it does make the reported ``std_error`` optimistic (as :func:`solve`'s already are).
* the regressors are linearized in the measurement errors (first order). The second-order
  mean shift of a nonlinear regressor (e.g. ``w x w`` terms of EM) is not corrected (measured: no
  bias left on m and a1 that 200 draws resolve).
* IV needs the errors of the even and odd samples to be independent: white noise. Quantization
  alone (no noise to dither it) is not; the Table 3 setup has none.

Measured on Table 3 (``studies/table3.toml``: six one-joint trials, 1 kHz, degree 7, the 200
draws of its Monte Carlo, seeds 1000-1199), RMS error % (bias %) of the defaults (block
whitening; every record instant, and the same to 0.1 % with ``instants=200``)::

    MC           m            a1           I11          I22           I33
    paper        18.6 (+15)   52.1 (-44)   39.9 (-3)    300 (+204)    215 (+132)
    WLS          5.3 (+4.4)   8.8 (-6.9)   37.3 (-2)    142 (+57)     154 (+35)
    IV           3.1 (-0.4)   6.1 (+0.9)   37.7 (+2)    134 (-5)      153 (-3)
    GTLS         2.9 (-0.1)   5.9 (+0.3)   37.3 (+1)    132 (-0)      151 (-1)
    EM
    paper        7.5 (+4.7)   19.5 (-12)   26.0 (-1)    168 (+79)     118 (+33)
    WLS          1.8 (+1.2)   3.7 (-2.3)   21.5 (-1)    74 (+17)      74 (+16)
    IV           1.3 (-0.1)   2.9 (+0.0)   21.6 (+1)    73 (-4)       73 (+5)
    GTLS         1.3 (+0.1)   2.9 (-0.1)   21.5 (+0)    72 (-3)       73 (+5)

The bias is gone with IV and GTLS; what remains on the inertia is scatter (the payload's inertia
is weakly observable at this noise, MODEL.md). Time per draw and method (a shared 2-core machine):
paper 5 ms; with ``instants=200``: WLS 50-70 ms, IV 115 ms, GTLS 95-110 ms; with every record
instant (1571 per trial): WLS 0.4-0.5 s, IV 0.7-0.8 s, GTLS 0.8-0.9 s.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg

from ..errors import IdentificationError
from .estimate import Estimate, consistency_problems, solve
from .regressors import MEASUREMENTS, PARAMETERS, Regressors
from .sensors import TABLE3_NOISE, Record, add_noise, fit_operator

PARTS = ("all", "even", "odd")
_CHUNK = 1000  # instants per block of the total least squares' noise moments (bounds the memory)
_QR_BLOCK = 512  # rows per block of the tall QR factorizations


# --- noise-free preparation --------------------------------------------------------------------


@dataclass
class TrialPlan:
    """One trial's fit, made once: for each part (all, even, odd samples of the record), the
    selected record indices, the factors ``W = basis @ coefficients`` of the fit-and-evaluate
    operator and the fitted-value variance factor ``h_i = sum_j W[i, j]^2`` at each instant."""

    t_eval: np.ndarray
    select: dict[str, np.ndarray]
    coefficients: dict[str, np.ndarray]  # (degree+1, N_part): record samples -> fitted values at the nodes
    basis: dict[str, np.ndarray]  # (N_eval, degree+1): fitted values at the nodes -> fitted curve at t_eval
    leverage: dict[str, np.ndarray]  # (N_eval,)

    def fit(self, values: np.ndarray, part: str = "all") -> np.ndarray:
        """The fitted curves of ``values`` ((N_record, k): the record's samples) at ``t_eval``."""
        return self.basis[part] @ (self.coefficients[part] @ values[self.select[part]])


@dataclass
class Setup:
    """What the estimators need that does not depend on the noise draw."""

    regressors: Regressors
    records: list[Record]  # exact records, one per trial
    plans: list[TrialPlan]
    degree: int
    sigma: dict[str, float]
    quantum: dict[str, float]
    variance: np.ndarray = field(init=False)  # per measurement column (layout MEASUREMENTS)

    def __post_init__(self):
        n = self.regressors.n
        widths = {"q": n, "qd": n, "qdd": n, "v_B": 3, "w_B": 3, "a_B": 3, "alpha_B": 3}
        var = {s: self.sigma.get(s, 0.0) ** 2 + self.quantum.get(s, 0.0) ** 2 / 12.0 for s in MEASUREMENTS}
        self.variance = np.concatenate([np.full(widths[s], var[s]) for s in MEASUREMENTS])

    @property
    def noisy(self) -> bool:
        return bool(np.any(self.variance > 0))


def _plan(t: np.ndarray, degree: int, t_eval: np.ndarray, parts) -> TrialPlan:
    # the fit is a rank-(degree+1) operator: fitted values at degree+1 Chebyshev nodes, then the
    # (exact) interpolating polynomial at t_eval; both factors are fit_operator's own
    nodes = 0.5 * (t[0] + t[-1]) + 0.5 * (t[-1] - t[0]) * np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
    nodes = np.sort(nodes)
    select, coef, basis, leverage = {}, {}, {}, {}
    for part in parts:
        index = {"all": np.arange(len(t)), "even": np.arange(0, len(t), 2), "odd": np.arange(1, len(t), 2)}[part]
        P = fit_operator(t[index], degree, nodes)
        B = fit_operator(nodes, degree, t_eval)
        select[part], coef[part], basis[part] = index, P, B
        leverage[part] = np.einsum("ik,kl,il->i", B, P @ P.T, B)
    return TrialPlan(np.asarray(t_eval, dtype=float), select, coef, basis, leverage)


def prepare(regressors: Regressors, records: list[Record], degree: int = 7, instants=None,
            sigma: dict | None = None, quantum: dict | None = None, parts=PARTS) -> Setup:
    """The noise-independent part of the estimators, for exact ``records`` (one per trial).

    ``instants``: where the fitted curves are evaluated: None, every instant of the record; an int
    ``N``, ``N`` evenly spaced instants over each record (ends included); or a list of arrays, one per
    trial. ``sigma`` (default :data:`TABLE3_NOISE`) and ``quantum``: the sensors' noise, for the
    weights and the noise covariance (not to draw noise: a draw supplies its own noisy records).
    """
    sigma = dict(TABLE3_NOISE if sigma is None else sigma)
    plans = []
    for k, rec in enumerate(records):
        t = rec.t
        needed = 2 * (degree + 1) if ("even" in parts or "odd" in parts) else degree + 1
        if len(t) < needed:
            raise IdentificationError(f"trial {k}: {len(t)} samples are too few for a degree-{degree} fit"
                                      + (" of each half" if needed > degree + 1 else ""))
        if instants is None:
            t_eval = t
        elif np.isscalar(instants):
            t_eval = np.linspace(t[0], t[-1], int(instants))
        else:
            t_eval = np.asarray(instants[k], dtype=float)
        plans.append(_plan(t, degree, t_eval, parts))
    return Setup(regressors, list(records), plans, degree, sigma, dict(quantum or {}))


def noisy_records(records: list[Record], sigma: dict, seed: int | None, trial_ids=None,
                  quantum: dict | None = None) -> list[Record]:
    """One noise draw of ``records``: trial ``k`` (``trial_ids[k]``, default ``k``) gets
    ``np.random.default_rng([seed, trial_ids[k]])``, as :meth:`Experiment.samples` does; None: exact."""
    if seed is None:
        return list(records)
    ids = range(len(records)) if trial_ids is None else trial_ids
    return [add_noise(rec, sigma, np.random.default_rng([seed, k]), quantum) for rec, k in zip(records, ids)]


# --- stacking -----------------------------------------------------------------------------------


@dataclass
class _Stack:
    """The fitted measurements of one part and their regressor, stacked over every trial."""

    meas: np.ndarray  # (N, 3n+12)
    variance: np.ndarray  # (N, 3n+12): of each fitted measurement
    A: np.ndarray  # (6N, 10)
    y: np.ndarray  # (6N,)


def _stack(setup: Setup, noisy: list[Record], part: str, method: str) -> _Stack:
    if len(noisy) != len(setup.plans):
        raise IdentificationError(f"{len(noisy)} noisy records for {len(setup.plans)} trials")
    if any(part not in plan.select for plan in setup.plans):
        raise IdentificationError(f"the setup was prepared without the {part!r} fit (prepare(..., parts=...))")
    meas = np.vstack([plan.fit(rec.measurements(), part) for plan, rec in zip(setup.plans, noisy)])
    lev = np.concatenate([plan.leverage[part] for plan in setup.plans])
    A, y = setup.regressors.stack(meas, method)
    return _Stack(meas, lev[:, None] * setup.variance[None, :], A, y)


def _residual_jacobians(setup: Setup, stack: _Stack, phi: np.ndarray, method: str) -> np.ndarray:
    """``dr/dmeas`` of every instant at ``phi`` ((N, 6, 3n+12)), from the compiled regressors."""
    phi = np.nan_to_num(phi)  # parameters not estimated are taken as zero, as solve's regressor does
    jac = setup.regressors.residual_jacobian
    return np.stack([jac(row, phi, method)[1] for row in stack.meas])


def _whiteners(dr: np.ndarray, variance: np.ndarray, whiten: str, rows) -> np.ndarray:
    """Per instant, the 6 x 6 matrix that whitens its residual rows, from their propagated
    covariance ``S = dr diag(variance) dr^T`` (the diagonal approximation across instants).

    ``whiten = "rows"``: each row divided by its standard deviation (``S``'s diagonal);
    ``"block"``: the inverse Cholesky factor of ``S`` (the six equations of an instant share the
    instant's measurement errors, so their residuals are correlated). Rows outside ``rows`` are zeroed.
    """
    N = len(dr)
    keep = np.arange(6) if rows is None else np.asarray(sorted(rows))
    S = np.einsum("ijc,ic,ikc->ijk", dr[:, keep], variance, dr[:, keep])
    W = np.zeros((N, 6, 6))
    if whiten == "rows":
        std = np.sqrt(np.einsum("ijj->ij", S))
        floor = 1e-9 * std.max() if std.max() > 0 else 1.0
        W[:, keep, keep] = 1.0 / np.maximum(std, floor)
    elif whiten == "block":
        scale = np.sqrt(np.maximum(np.einsum("ijj->ij", S), 0.0))
        floor = 1e-9 * scale.max() if scale.max() > 0 else 1.0
        scale = np.maximum(scale, floor)
        R = S / scale[:, :, None] / scale[:, None, :] + 1e-12 * np.eye(len(keep))  # correlation, regularised
        L = np.linalg.cholesky(R)
        W[np.ix_(np.arange(N), keep, keep)] = np.linalg.inv(L) / scale[:, None, :]
    else:
        raise IdentificationError(f"whiten must be 'rows' or 'block', got {whiten!r}")
    return W


def _apply(W: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Rows of ``A`` (6 per instant) whitened instant by instant."""
    N = len(W)
    return np.einsum("ijk,ik...->ij...", W, A.reshape(N, 6, *A.shape[1:])).reshape(A.shape)


def _rows_mask(n_rows: int, rows) -> np.ndarray:
    if rows is None:
        return np.ones(n_rows, dtype=bool)
    return np.isin(np.arange(n_rows) % 6, np.asarray(rows))


def _r_factor(A: np.ndarray) -> np.ndarray:
    """The triangular factor R of ``A = Q R`` (same column norms, singular values and right singular
    vectors as ``A``), by blocks of rows: small LAPACK calls stay fast where a multi-threaded
    BLAS on a busy machine makes one tall call slow (measured: 30-80 ms instead of 0.4 ms)."""
    R = np.zeros((0, A.shape[1]))
    for start in range(0, len(A), _QR_BLOCK):
        R = np.linalg.qr(np.vstack([R, A[start : start + _QR_BLOCK]]), mode="r")
    return R


def _subspace(A: np.ndarray, rank_rtol: float):
    """Column scaling and the basis (scaled coordinates) of the directions ``A`` determines (as :func:`solve`)."""
    norms = np.sqrt(np.einsum("ij,ij->j", A, A))
    scale = np.where(norms == 0, 1.0, norms)
    _, s, Vt = np.linalg.svd(_r_factor(A) / scale, full_matrices=False)
    keep = s > rank_rtol * s[0] if len(s) and s[0] > 0 else np.zeros(len(s), dtype=bool)
    return scale, Vt[keep].T


def _quick_solve(A: np.ndarray, y: np.ndarray, parameters, rows, rank_rtol: float) -> np.ndarray:
    """The (minimum-norm) least-squares phi of :func:`solve` without its reporting: for the
    intermediate estimates that only set weights."""
    cols = [PARAMETERS.index(p) for p in parameters]
    keep = _rows_mask(len(y), rows)
    A, y = A[keep][:, cols], y[keep]
    scale, V = _subspace(A, rank_rtol)
    R = _r_factor(np.hstack([A / scale @ V, y[:, None]]))  # the last column is Q^T y
    k = V.shape[1]
    phi = np.full(len(PARAMETERS), np.nan)
    phi[cols] = V @ np.linalg.lstsq(R[:k, :k], R[:k, k], rcond=None)[0] / scale
    return phi


def _first_estimate(setup, stack, method, whiten, parameters, rows, rank_rtol) -> np.ndarray:
    """The unweighted solve, reweighted once: what sets the weights of IV and TLS."""
    phi = _quick_solve(stack.A, stack.y, parameters, rows, rank_rtol)
    W = _whiteners(_residual_jacobians(setup, stack, phi, method), stack.variance, whiten, rows)
    return _quick_solve(_apply(W, stack.A), _apply(W, stack.y), parameters, rows, rank_rtol)


def _report(method, A, y, phi_cols, cols, parameters, rows, rank_rtol, cov=None) -> Estimate:
    """An Estimate with the identifiability of the stacked (weighted) ``A`` (:func:`solve`) and the
    solution ``phi_cols`` of another estimator (its residual, standard errors and problems)."""
    est = solve(A, y, method, parameters, rows, rank_rtol)
    phi = np.full(len(PARAMETERS), np.nan)
    phi[cols] = phi_cols
    keep = _rows_mask(len(y), rows)
    residual = A[keep][:, cols] @ phi_cols - y[keep]
    est.phi = phi
    est.residual_rms = float(np.sqrt(np.mean(residual**2)))
    est.std_error = {} if cov is None or not est.full_rank else \
        {name: float(np.sqrt(max(cov[j, j], 0.0))) for j, name in enumerate(parameters)}
    est.problems = consistency_problems(est)
    return est


# --- 1. weighted least squares on every sample --------------------------------------------------


def weighted_all_samples(setup: Setup, noisy: list[Record], method: str, iterations: int = 2,
                         whiten: str = "block", parameters=PARAMETERS, rows=None,
                         rank_rtol: float = 1e-9) -> Estimate:
    """Weighted least squares on the fitted curves at every instant of ``setup`` (all trials).

    A first estimate is the unweighted solve of the stacked rows; then ``iterations`` times the rows
    of ``A phi = y`` are whitened by their residual covariance propagated from the fitted
    measurements' noise (``dr/dmeas`` from the compiled regressors at the current estimate, times
    the fitted-curve variances ``sigma^2 * sum_j W[i, j]^2``; the diagonal approximation across
    instants of the module docstring) and the system is solved again, at last through
    :func:`solve` with the weighted ``A`` and ``y`` (same identifiability reporting).

    ``whiten``: ``"rows"`` divides each row by its propagated standard deviation; ``"block"``
    (default) also undoes the correlation of the six equations of an instant (they share its
    measurement errors). Measured on Table 3 (40 draws, 200 instants per trial), RMS error % of
    m, a1, I22: MC rows 8.2, 13.5, 198; block 5.9, 10.2, 153; EM rows 2.3, 4.3, 82; block 2.0, 3.7,
    76. One reweighting gives the same as two or three (to 0.3 % of the error). The
    errors-in-variables bias is reduced (200 draws, MC: paper procedure m +15 %, a1 -44 %; here
    +4.4 %, -6.9 %) but stays: see :func:`instrumental_variables` and :func:`total_least_squares`.
    """
    stack = _stack(setup, noisy, "all", method)
    if not setup.noisy or iterations < 1:
        return solve(stack.A, stack.y, method, parameters, rows, rank_rtol)
    phi = _quick_solve(stack.A, stack.y, parameters, rows, rank_rtol)
    for j in range(iterations):
        W = _whiteners(_residual_jacobians(setup, stack, phi, method), stack.variance, whiten, rows)
        A_w, y_w = _apply(W, stack.A), _apply(W, stack.y)
        if j < iterations - 1:
            phi = _quick_solve(A_w, y_w, parameters, rows, rank_rtol)
    return solve(A_w, y_w, method, parameters, rows, rank_rtol)


# --- 2. instrumental variables from split-sample fits -------------------------------------------


def instrumental_variables(setup: Setup, noisy: list[Record], method: str, whiten: str | None = "block",
                           parameters=PARAMETERS, rows=None, rank_rtol: float = 1e-9) -> Estimate:
    """Instrumental variables with split-sample instruments.

    Each noisy record is fitted twice, on its even and on its odd samples; with white noise the two
    fits' errors are independent, so the regressor built from one half (``Z``) is uncorrelated with
    the other's errors and ``phi = (Z^T X)^-1 Z^T y_X`` is free of the errors-in-variables bias (to
    first order). Both assignments are stacked (``Z = [A_odd; A_even]`` for ``X = [A_even; A_odd]``).
    ``whiten`` (None: unweighted): each equation and its instrument are whitened as in
    :func:`weighted_all_samples`, at a first weighted estimate, by a whitener computed from the
    instrument's half (so that weight and instrument stay independent of the equation's noise).

    Identifiability (rank, condition, determined) is that of the stacked weighted equations ``X``
    (:func:`solve`); a rank-deficient system is solved in the subspace ``X`` determines (the
    undetermined directions set to zero, like :func:`solve`'s minimum-norm solution). ``std_error``:
    the IV sandwich ``s^2 (Z^T X)^-1 Z^T Z (X^T Z)^-1``, rows taken as independent (optimistic).

    Measured on Table 3 (40 draws, 200 instants per trial), RMS (bias) % of m, a1 for MC:
    unweighted 12.7 (-0.9), 47.6 (+11): the bias goes but the scatter is the paper procedure's;
    rows-whitened 4.4 (-0.3), 9.7 (+0.5); block-whitened 4.1 (-0.3), 8.1 (+0.6). Over the 200 draws
    of the module docstring it is unbiased on every reported parameter within the Monte Carlo's
    resolution, and within 5 % of :func:`total_least_squares`'s RMS errors (which need the noise
    model; IV only needs white noise for its consistency, the model only for its weights).
    """
    cols = [PARAMETERS.index(p) for p in parameters]
    even, odd = _stack(setup, noisy, "even", method), _stack(setup, noisy, "odd", method)
    N = len(even.meas)
    if whiten is not None and setup.noisy:
        first = _first_estimate(setup, _stack(setup, noisy, "all", method), method, whiten, parameters, rows, rank_rtol)
        W_e = _whiteners(_residual_jacobians(setup, even, first, method), even.variance, whiten, rows)
        W_o = _whiteners(_residual_jacobians(setup, odd, first, method), odd.variance, whiten, rows)
    else:
        W_e = W_o = np.broadcast_to(np.eye(6), (N, 6, 6))
    X_all = np.vstack([_apply(W_o, even.A), _apply(W_e, odd.A)])
    Y_all = np.concatenate([_apply(W_o, even.y), _apply(W_e, odd.y)])
    Z_all = np.vstack([_apply(W_o, odd.A), _apply(W_e, even.A)])
    keep = _rows_mask(len(Y_all), rows)  # each half has six rows per instant: the pattern holds
    X, Y, Z = X_all[keep][:, cols], Y_all[keep], Z_all[keep][:, cols]
    scale, V = _subspace(X, rank_rtol)
    Xs, Zs = X / scale @ V, Z / scale @ V
    M = Zs.T @ Xs
    z = np.linalg.solve(M, Zs.T @ Y)
    phi = V @ z / scale
    cov = None
    if V.shape[1] == len(cols) and len(Y) > len(cols):
        res = X @ phi - Y
        s2 = float(res @ res) / (len(Y) - len(cols))
        Minv = np.linalg.inv(M)
        cov = s2 * (V @ Minv @ (Zs.T @ Zs) @ Minv.T @ V.T) / np.outer(scale, scale)
    return _report(method, X_all, Y_all, phi, cols, parameters, rows, rank_rtol, cov)


# --- 3. generalized total least squares ---------------------------------------------------------


def total_least_squares(setup: Setup, noisy: list[Record], method: str, iterations: int = 1,
                        whiten: str = "block", parameters=PARAMETERS, rows=None,
                        rank_rtol: float = 1e-9) -> Estimate:
    """Generalized total least squares with the propagated noise covariance.

    With ``theta = [phi; 1]`` and the augmented rows ``a_i = [A_i, -y_i]`` (residual ``a_i theta``)
    whitened by ``W_i`` (as in :func:`weighted_all_samples`), the moment ``M = sum (W a)_i^T (W a)_i``
    has expectation ``M_0 + C`` with ``M_0 theta_true = 0`` and ``C = sum_i sum_c var_ic
    (W g)_ic^T (W g)_ic`` (``g_ic = d a_i / d meas_c`` from the compiled regressor Jacobian,
    ``var_ic`` the fitted-measurement variance). ``theta`` is the generalized eigenvector of the
    smallest eigenvalue of ``(M, C)``: the noise level is estimated by the eigenvalue, so a wrong
    overall sigma scale does not bias it, and exact data give the exact solution (eigenvalue 0).
    It is the bias-compensated least squares ``(M_pp - lam C_pp) phi = -(M_p1 - lam C_p1)`` with
    ``lam`` fitted rather than 1. The whitening is recomputed ``iterations`` times at the new
    estimate (measured: two or three change nothing beyond 0.1 % of the error).

    Only the determined subspace of the weighted regressor is solved (as in
    :func:`instrumental_variables`). ``std_error``: the residual variance times the inverse of the
    noise-compensated moment ``M_pp - lam C_pp``, rows taken as independent (optimistic).

    Measured on Table 3 (200 draws, module docstring): bias on m and a1 at most 0.3 % (paper
    procedure, MC: +15 %, -44 %) and the smallest RMS errors of the estimators here (MC m 2.9 %,
    a1 5.9 %; EM 1.3 %, 2.9 %). The recommended estimator of this module.
    """
    cols = [PARAMETERS.index(p) for p in parameters]
    stack = _stack(setup, noisy, "all", method)
    if not setup.noisy:
        return solve(stack.A, stack.y, method, parameters, rows, rank_rtol)
    jac = setup.regressors.regressor_jacobian
    N, m = stack.meas.shape
    # G[i, k, j, c] = d a_ij[k] / d meas_ic (the compiled Jacobian's rows are k*6 + j)
    G = np.stack([jac(row, method)[2] for row in stack.meas]).reshape(N, 11, 6, m)
    sqrt_var = np.sqrt(stack.variance)  # (N, m)
    aug = np.hstack([stack.A, -stack.y[:, None]])  # (6N, 11)
    phi = np.nan_to_num(_first_estimate(setup, stack, method, whiten, parameters, rows, rank_rtol))
    chunks = [slice(i, min(i + _CHUNK, N)) for i in range(0, N, _CHUNK)]
    for _ in range(max(iterations, 1)):
        theta = np.append(phi, 1.0)
        dr = np.concatenate([np.einsum("k,ikjc->ijc", theta, G[c]) for c in chunks])
        W = _whiteners(dr, stack.variance, whiten, rows)
        aug_w = _apply(W, aug)
        M = aug_w.T @ aug_w
        C = np.zeros((11, 11))
        for c in chunks:
            X = np.einsum("ipj,ikjc->ipck", W[c], G[c]) * sqrt_var[c][:, None, :, None]  # (n, 6, m, 11)
            X = X.reshape(-1, 11)
            C += X.T @ X
        A_w, y_w = aug_w[:, :10], -aug_w[:, 10]
        scale, V = _subspace(A_w[_rows_mask(len(y_w), rows)][:, cols], rank_rtol)
        T = np.zeros((len(PARAMETERS) + 1, V.shape[1] + 1))  # theta = T [z; t], determined subspace only
        T[np.ix_(cols, range(V.shape[1]))] = V / scale[:, None]
        T[10, -1] = 1.0
        Mr, Cr = T.T @ M @ T, T.T @ C @ T
        d = np.sqrt(np.maximum(np.diag(Mr), 1e-300))
        Mr, Cr = Mr / np.outer(d, d), Cr / np.outer(d, d)
        L = np.linalg.cholesky(Cr + 1e-12 * np.trace(Cr) / len(Cr) * np.eye(len(Cr)))
        Li = scipy.linalg.solve_triangular(L, np.eye(len(L)), lower=True)
        lams, U = np.linalg.eigh(Li @ Mr @ Li.T)
        lam, u = lams[0], Li.T @ U[:, 0] / d
        if u[-1] == 0:
            raise IdentificationError(f"{method}: total least squares found no solution (theta's last entry is zero)")
        theta = T @ (u / u[-1])
        phi = np.zeros(len(PARAMETERS))
        phi[cols] = theta[cols]
    cov = None
    if V.shape[1] == len(cols):
        keep = _rows_mask(len(y_w), rows)
        residual = A_w[keep] @ phi - y_w[keep]
        s2 = float(residual @ residual) / max(int(keep.sum()) - len(cols), 1)
        cov = s2 * np.linalg.pinv((M - lam * C)[np.ix_(cols, cols)])
    return _report(method, A_w, y_w, phi[cols], cols, parameters, rows, rank_rtol, cov)


# --- adapters for a study's Experiment ----------------------------------------------------------

_SETUPS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def setup_of(exp, trials, instants=None, sigma: dict | None = None) -> Setup:
    """The :class:`Setup` of an :class:`~framework.studies.identification.Experiment`'s ``trials``
    (indices) with the experiment's fit degree and noise (or ``sigma``), cached on the experiment."""
    if exp.camera is not None:
        raise IdentificationError("the estimators of framework.identification.regression need the inertial sensors")
    if not exp.prep["fit"]:
        raise IdentificationError("the estimators of framework.identification.regression fit the records "
                                  "(preprocess.fit = false is not supported)")
    sigma = exp.sensors["sigma"] if sigma is None else sigma
    where = instants if instants is None or np.isscalar(instants) else tuple(map(tuple, instants))
    key = (tuple(trials), where, tuple(sorted(sigma.items())))
    cache = _SETUPS.setdefault(exp, {})
    if key not in cache:
        cache[key] = prepare(exp.regressors, [exp.records[k][1] for k in trials], exp.prep["degree"], instants,
                             sigma, exp.sensors["quantum"])
    return cache[key]


def experiment_draw(exp, trials, seed: int | None, sigma: dict | None = None) -> list[Record]:
    """The noisy records of ``trials`` for the draw ``seed``: the noise ``exp.samples(k, seed, sigma)`` adds."""
    return [exp.noisy_record(k, seed, sigma) for k in trials]


def _run(estimator, exp, trials, method, seed, sigma, instants, options) -> Estimate:
    trials = list(trials)
    return estimator(setup_of(exp, trials, instants, sigma), experiment_draw(exp, trials, seed, sigma), method,
                     parameters=exp.parameters, rows=exp.rows, rank_rtol=exp.rank_rtol, **options)


def estimate_wls(exp, trials, method: str, seed: int | None, sigma: dict | None = None, instants=None,
                 **options) -> Estimate:
    """:func:`weighted_all_samples` on the noise draw ``seed`` of an Experiment ``exp`` (the draw
    ``exp.estimate(trials, method, seed, sigma)`` sees), with its degree, parameters, rows and rank
    threshold; ``instants`` as in :func:`prepare`, ``options`` go to the estimator."""
    return _run(weighted_all_samples, exp, trials, method, seed, sigma, instants, options)


def estimate_iv(exp, trials, method: str, seed: int | None, sigma: dict | None = None, instants=None,
                **options) -> Estimate:
    """:func:`instrumental_variables` on the noise draw ``seed`` of ``exp`` (see :func:`estimate_wls`)."""
    return _run(instrumental_variables, exp, trials, method, seed, sigma, instants, options)


def estimate_tls(exp, trials, method: str, seed: int | None, sigma: dict | None = None, instants=None,
                 **options) -> Estimate:
    """:func:`total_least_squares` on the noise draw ``seed`` of ``exp`` (see :func:`estimate_wls`)."""
    return _run(total_least_squares, exp, trials, method, seed, sigma, instants, options)
