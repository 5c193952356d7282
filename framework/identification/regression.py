"""Estimators that use every sample of the fitted records: weighted least squares and errors-in-variables.

The paper's procedure (:func:`~.estimate.least_squares`) fits each noisy record by a polynomial, takes five
samples per trial and solves ``A(meas) phi = y(meas)`` by ordinary least squares. The regressor is built
from noisy measurements, so the solution is biased (errors in variables), and five samples waste the
fitted curves. The estimators here take the same dataset (:class:`~.data.IdentificationData`) and

* :func:`weighted_all_samples` — stack the regressor at every instant of the fitted curves and weight the
  equations by their noise propagated from the fitted measurements (each row by its standard deviation,
  or by default each instant's six equations by their covariance), reweighted at the new estimate. Much
  less scatter; the errors-in-variables bias is reduced, not removed.
* :func:`instrumental_variables` — fit the even and the odd samples of each record separately; their
  noises are independent, so the regressor of one half is an instrument for the other's.
* :func:`total_least_squares` — generalized total least squares (Koopmans / bias-compensated): the
  first-order noise covariance of the augmented rows ``[A, -y]`` is propagated through the regressors'
  Jacobian and removed by a generalized eigenproblem.

What is expensive and does not depend on the records' values (the fit operators, the compiled
regressors) is in a :class:`Setup`, made once for the records' times (:func:`prepare`); each estimator
then takes a dataset with those times. Each returns an :class:`~.estimate.Estimate` with the rank,
condition and determined parameters of the stacked weighted regressor, as :func:`~.estimate.solve`
reports them.

Noise model and approximations (said once here, used throughout):

* each signal channel has independent white Gaussian noise of standard deviation ``sigma[name]`` (plus a
  quantization step ``q`` counted as variance ``q^2 / 12``): the dataset's
  :class:`~.data.NoiseModel`. Every channel of a trial is fitted by the same linear operator ``W``
  (degree-``degree`` Legendre least squares), so the fitted value at instant ``i`` has variance
  ``sigma^2 * sum_j W[i, j]^2`` (the fit operator's row sum of squares);
* the fitted errors at different instants are strongly correlated (the fit has only ``degree + 1``
  degrees of freedom). The weights use the *diagonal* approximation: each instant's variance alone, the
  correlation between instants ignored. This changes the weights, not the consistency of IV or TLS; it
  does make the reported ``std_error`` optimistic (as :func:`solve`'s already are).
* the regressors are linearized in the measurement errors (first order). The second-order mean shift of
  a nonlinear regressor (e.g. ``w x w`` terms of EM) is not corrected.
* IV needs the errors of the even and odd samples to be independent: white noise. Quantization alone (no
  noise to dither it) is not.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from ..errors import IdentificationError
from .data import IdentificationData, NoiseModel, check_link
from .estimate import NOISE_DRAWS, Estimate, consistency_problems, solve, solve_phi
from .regressors import MEASUREMENTS, PARAMETERS, Regressors, measurement_widths
from .sensors import add_noise, fit_operator

PARTS = ("all", "even", "odd")
_CHUNK = 100  # instants per block of the total least squares' noise moments (in cache: a third faster than 1000)
_QR_BLOCK = 4096  # rows per block of the tall QR factorizations


# --- preparation (the records' times only) ------------------------------------------------------


@dataclass
class TrialPlan:
    """One trial's fit, made once: for each part (all, even, odd samples of the record), the
    selected record samples, the factors ``W = basis @ coefficients`` of the fit-and-evaluate
    operator and the fitted-value variance factor ``h_i = sum_j W[i, j]^2`` at each instant."""

    samples: int  # instants of the record it is made for
    t_eval: np.ndarray
    select: dict[str, slice]  # the part's record samples (a view of the record, not a copy)
    coefficients: dict[str, np.ndarray]  # (degree+1, N_part): record samples -> fitted values at the nodes
    basis: dict[str, np.ndarray]  # (N_eval, degree+1): fitted values at the nodes -> fitted curve at t_eval
    leverage: dict[str, np.ndarray]  # (N_eval,)

    def fit(self, values: np.ndarray, part: str = "all") -> np.ndarray:
        """The fitted curves of ``values`` ((N_record, k): the record's samples) at ``t_eval``."""
        return self.basis[part] @ (self.coefficients[part] @ values[self.select[part]])


@dataclass
class Setup:
    """What the estimators need that depends on the records' times only: the regressors and each
    trial's fit (``plans``, in the order of the dataset's trials)."""

    regressors: Regressors
    plans: list[TrialPlan]
    degree: int

    def subset(self, indices) -> "Setup":
        return Setup(self.regressors, [self.plans[k] for k in indices], self.degree)


def _plan(t: np.ndarray, degree: int, t_eval: np.ndarray, parts) -> TrialPlan:
    # the fit is a rank-(degree+1) operator: fitted values at degree+1 Chebyshev nodes, then the
    # (exact) interpolating polynomial at t_eval; both factors are fit_operator's own
    nodes = 0.5 * (t[0] + t[-1]) + 0.5 * (t[-1] - t[0]) * np.cos(np.pi * (np.arange(degree + 1) + 0.5) / (degree + 1))
    nodes = np.sort(nodes)
    select, coef, basis, leverage = {}, {}, {}, {}
    for part in parts:
        index = {"all": slice(None), "even": slice(0, None, 2), "odd": slice(1, None, 2)}[part]
        P = fit_operator(t[index], degree, nodes)
        B = fit_operator(nodes, degree, t_eval)
        select[part], coef[part], basis[part] = index, P, B
        leverage[part] = np.einsum("ik,kl,il->i", B, P @ P.T, B)
    return TrialPlan(len(t), np.asarray(t_eval, dtype=float), select, coef, basis, leverage)


def prepare(regressors: Regressors, data: IdentificationData, degree: int = 7, instants=None,
            parts=PARTS) -> Setup:
    """The record-independent part of the estimators, for the times of ``data``'s records.

    ``instants``: where the fitted curves are evaluated: None, every instant of the record; an int
    ``N``, ``N`` evenly spaced instants over each record (ends included); or a list of arrays, one per
    trial. ``parts``: the fits made (IV needs the even and odd halves).
    """
    check_link(regressors, data)
    plans = []
    for k, rec in enumerate(data.records):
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
    return Setup(regressors, plans, degree)


def _variance(noise: NoiseModel, n: int, names=MEASUREMENTS) -> np.ndarray:
    """The noise variance of each measurement column (layout ``names``) of a robot with ``n`` joints; the
    thrusters' impulse (``P_B``, ``L_B``: the wrench's noise integrated, not white) is counted as exact."""
    widths = measurement_widths(n, external=True)
    return np.concatenate([np.full(widths[s], noise.variance(s)) for s in names])


# --- stacking -----------------------------------------------------------------------------------


@dataclass
class _Stack:
    """The fitted measurements of one part and their regressor, stacked over every trial."""

    meas: np.ndarray  # (N, 3n+12)
    variance: np.ndarray  # (N, k): of each fitted measurement the regressor reads (Regressors.jacobian_columns)
    A: np.ndarray  # (6N, 10)
    y: np.ndarray  # (6N,)
    G: np.ndarray  # (N, 11, 6, k): G[i, k, j, c] = d a_ij[k] / d meas_ic, a = [A, -y] (6 x 11 per instant)


class _Draw:
    """One dataset and method, and what the estimators share of it, each made once: the fitted measurements of
    each part, their stacks (with the regressor's Jacobian), the first weighted estimate (:func:`_first_estimate`)
    and the whiteners of every fitted instant there. Every estimator takes one (``shared``) so that
    :func:`estimate_all` computes them once for all."""

    def __init__(self, setup: Setup, data: IdentificationData, method: str, cache: dict | None = None):
        self.setup, self.data, self.method = setup, data, method
        self._stacks, self._first, self._whiteners = {}, {}, {}
        self.cache = cache  # shared by the draws of both methods on the same data (see estimate_all)
        self._own: dict = {}  # the same without a cache

    def fitted(self, part: str) -> np.ndarray:
        """The fitted measurements of ``part`` at the setup's instants, stacked over the trials (N, 3n+12); the
        records' measurement rows are read once for every part."""
        store = self._own if self.cache is None else self.cache
        if ("meas", part) not in store:
            _check_setup(self.setup, self.data, part)
            if "records" not in store:
                store["records"] = [rec.measurements() for rec in self.data.records]
            meas = np.vstack([plan.fit(values, part) for plan, values in zip(self.setup.plans, store["records"])])
            if not np.all(np.isfinite(meas)):
                raise IdentificationError("measurements contain NaN or inf")
            store[("meas", part)] = meas
        return store[("meas", part)]

    def stack(self, part: str) -> _Stack:
        if part not in self._stacks:
            self._stacks[part] = _stack(self.setup, self.data, part, self.method, self.fitted(part), self.cache)
        return self._stacks[part]

    def first(self, whiten, parameters, rows, rank_rtol) -> np.ndarray:
        key = (whiten, tuple(parameters), None if rows is None else tuple(rows), rank_rtol)
        if key not in self._first:
            self._first[key] = _first_estimate(self.setup, self.stack("all"), self.method, whiten, parameters,
                                               rows, rank_rtol)
        return self._first[key]

    def whiteners_at_first(self, whiten, parameters, rows, rank_rtol) -> np.ndarray:
        """The whiteners (:func:`_whiteners`) of every fitted instant at the first estimate: where weighted
        least squares and total least squares both reweight."""
        key = (whiten, tuple(parameters), None if rows is None else tuple(rows), rank_rtol)
        if key not in self._whiteners:
            stack = self.stack("all")
            first = self.first(whiten, parameters, rows, rank_rtol)
            self._whiteners[key] = _whiteners(_residual_jacobians(self.setup, stack, first, self.method),
                                              stack.variance, whiten, rows)
        return self._whiteners[key]


def _draw(shared, setup, data, method) -> _Draw:
    if shared is None:
        return _Draw(setup, data, method)
    if shared.setup is not setup or shared.data is not data or shared.method != method:
        raise IdentificationError("the shared computations are of another setup, dataset or method")
    return shared


def _check_setup(setup: Setup, data: IdentificationData, part: str) -> None:
    """Refuse data that ``setup`` was not prepared for (another body, trials or record times) or a part it lacks."""
    check_link(setup.regressors, data)
    if len(data.trials) != len(setup.plans):
        raise IdentificationError(f"{len(data.trials)} trials of data for a setup of {len(setup.plans)}")
    if any(part not in plan.select for plan in setup.plans):
        raise IdentificationError(f"the setup was prepared without the {part!r} fit (prepare(..., parts=...))")
    if any(len(rec.t) != plan.samples for plan, rec in zip(setup.plans, data.records)):
        raise IdentificationError("the data's records do not have the times the setup was prepared for")


def _stack(setup: Setup, data: IdentificationData, part: str, method: str, meas: np.ndarray,
           cache: dict | None = None) -> _Stack:
    """The stack of one part from its fitted measurements ``meas``; with a ``cache`` (one per dataset) the
    regressors with their Jacobians are made once for both methods (one compiled call gives both methods'; the
    other method's waits in the cache until its stack takes it)."""
    lev = np.concatenate([plan.leverage[part] for plan in setup.plans])
    jacobians = cache.pop(("jacobians", part, method), None) if cache is not None else None
    if jacobians is None:
        both = setup.regressors.regressor_jacobians_by_method(meas)
        if cache is not None:
            cache.update({("jacobians", part, m): v for m, v in both.items() if m != method})
        jacobians = both[method]
    A, y, J = jacobians  # J's columns: those of jacobian_columns
    columns = setup.regressors.jacobian_columns(method)
    N = len(meas)
    variance = _variance(data.noise, setup.regressors.n, setup.regressors.measurements)
    return _Stack(meas, lev[:, None] * variance[None, columns],
                  A.reshape(6 * N, -1), y.reshape(6 * N), J.reshape(N, 11, 6, len(columns)))


def noise_perturbations(setup: Setup, data: IdentificationData, method: str, draws: int = NOISE_DRAWS,
                        seed: int = 0) -> tuple[np.ndarray | None, list | None]:
    """The unweighted stack ``A`` of every fitted instant of ``data`` and draws of its noise (the change of ``A``
    when each record gets another draw of ``data``'s noise model), for :func:`~.estimate.against_noise`;
    ``(None, None)`` without noise."""
    if not data.noise.noisy:
        return None, None

    def stacked(records):
        meas = np.vstack([plan.fit(rec.measurements(), "all") for plan, rec in zip(setup.plans, records)])
        return setup.regressors.stack(meas, method)[0]

    A = stacked(data.records)
    return A, [stacked([add_noise(r, data.noise.sigma, np.random.default_rng([seed, d, k]), data.noise.quantum)
                        for k, r in enumerate(data.records)]) - A for d in range(draws)]


def _residual_jacobians(setup: Setup, stack: _Stack, phi: np.ndarray, method: str) -> np.ndarray:
    """``dr/dmeas`` of every instant at ``phi`` ((N, 6, 3n+12)): the regressor's Jacobian contracted with
    ``[phi; 1]`` (``r = A phi - y = [A, -y] [phi; 1]``)."""
    phi = np.nan_to_num(phi)  # parameters not estimated are taken as zero, as solve's regressor does
    return _contract(np.append(phi, 1.0), stack.G)


def _contract(theta: np.ndarray, G: np.ndarray) -> np.ndarray:
    """``sum_k theta_k G[:, k]`` ((N, 6, m)): the residual's Jacobian at ``theta = [phi; 1]``."""
    N, _, rows, m = G.shape
    return np.matmul(theta, G.reshape(N, 11, rows * m)).reshape(N, rows, m)


def _whiteners(dr: np.ndarray, variance: np.ndarray, whiten: str, rows) -> np.ndarray:
    """Per instant, the 6 x 6 matrix that whitens its residual rows, from their propagated
    covariance ``S = dr diag(variance) dr^T`` (the diagonal approximation across instants).

    ``whiten = "rows"``: each row divided by its standard deviation (``S``'s diagonal);
    ``"block"``: the inverse Cholesky factor of ``S`` (the six equations of an instant share the
    instant's measurement errors, so their residuals are correlated). Rows outside ``rows`` are zeroed.
    """
    N = len(dr)
    keep = np.arange(6) if rows is None else np.asarray(sorted(rows))
    D = dr[:, keep]
    S = np.matmul(D * variance[:, None, :], D.transpose(0, 2, 1))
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
        if len(keep) == 6:
            return np.linalg.inv(L) / scale[:, None, :]
        W[np.ix_(np.arange(N), keep, keep)] = np.linalg.inv(L) / scale[:, None, :]
    else:
        raise IdentificationError(f"whiten must be 'rows' or 'block', got {whiten!r}")
    return W


def _apply(W: np.ndarray, A: np.ndarray) -> np.ndarray:
    """Rows of ``A`` (6 per instant) whitened instant by instant."""
    N = len(W)
    blocks = A.reshape(N, 6, -1)
    return np.matmul(W, blocks).reshape(A.shape)


def _rows_mask(n_rows: int, rows) -> np.ndarray:
    if rows is None:
        return np.ones(n_rows, dtype=bool)
    return np.isin(np.arange(n_rows) % 6, np.asarray(rows))


def _r_factor(A: np.ndarray) -> np.ndarray:
    """The triangular factor R of ``A = Q R`` (same column norms, singular values and right singular
    vectors as ``A``), by blocks of rows: small LAPACK calls stay fast where a multi-threaded
    BLAS on a busy machine makes one tall call slow (measured: 30-80 ms instead of 0.4 ms); blocks of 4096
    rows (512 before: 15 calls of Python overhead for the estimators' 7200 rows; framework/__init__ keeps
    BLAS to one thread)."""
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


@dataclass
class _Solved:
    """What an estimator found, before its report: the (weighted) system ``A phi = y`` whose identifiability is
    reported, and the estimated columns' ``phi`` with their covariance (``cov``, None: no standard errors);
    ``phi`` None: the estimate is that system's least-squares solution (:func:`~.estimate.solve`)."""

    A: np.ndarray
    y: np.ndarray
    phi: np.ndarray | None = None
    cov: np.ndarray | None = None


def _reported(method, solved: _Solved, parameters, rows, rank_rtol) -> Estimate:
    """The :class:`Estimate` of ``solved``: its system's :func:`solve`, or the estimator's own solution reported
    with that system's identifiability (:func:`_report`)."""
    if solved.phi is None:
        return solve(solved.A, solved.y, method, parameters, rows, rank_rtol)
    cols = [PARAMETERS.index(p) for p in parameters]
    return _report(method, solved.A, solved.y, solved.phi, cols, parameters, rows, rank_rtol, solved.cov)


def _phi(method, solved: _Solved, parameters, rows, rank_rtol) -> np.ndarray:
    """The ``phi`` of :func:`_reported`'s estimate without the report."""
    if solved.phi is None:
        return solve_phi(solved.A, solved.y, method, parameters, rows, rank_rtol)
    phi = np.full(len(PARAMETERS), np.nan)
    phi[[PARAMETERS.index(p) for p in parameters]] = solved.phi
    return phi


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


def weighted_all_samples(setup: Setup, data: IdentificationData, method: str, iterations: int = 2,
                         whiten: str = "block", parameters=PARAMETERS, rows=None,
                         rank_rtol: float = 1e-9, shared: _Draw | None = None) -> Estimate:
    """Weighted least squares on the fitted curves at every instant of ``setup`` (all trials of ``data``).

    A first estimate is the unweighted solve of the stacked rows; then ``iterations`` times the rows of
    ``A phi = y`` are whitened by their residual covariance propagated from the fitted measurements'
    noise (``dr/dmeas`` from the compiled regressors at the current estimate, times the fitted-curve
    variances; the diagonal approximation of the module docstring) and the system is solved again, at
    last through :func:`solve` (same identifiability reporting). ``whiten``: ``"rows"`` divides each row by
    its propagated standard deviation; ``"block"`` (default) also undoes the correlation of the six
    equations of an instant (they share its measurement errors). The errors-in-variables bias is reduced
    but stays: see :func:`instrumental_variables` and :func:`total_least_squares`. ``shared``: a
    :class:`_Draw` of the same setup, data and method (:func:`estimate_all`).
    """
    return _reported(method, _weighted(setup, data, method, iterations, whiten, parameters, rows, rank_rtol, shared),
                     parameters, rows, rank_rtol)


def _weighted(setup, data, method, iterations: int = 2, whiten: str = "block", parameters=PARAMETERS, rows=None,
              rank_rtol: float = 1e-9, shared: _Draw | None = None) -> _Solved:
    draw = _draw(shared, setup, data, method)
    stack = draw.stack("all")
    if not data.noise.noisy or iterations < 1:
        return _Solved(stack.A, stack.y)
    # the first reweighted solve is the first estimate IV and TLS start from (reweighted there as TLS does)
    phi = draw.first(whiten, parameters, rows, rank_rtol) if iterations > 1 else \
        _quick_solve(stack.A, stack.y, parameters, rows, rank_rtol)
    for j in range(1 if iterations > 1 else 0, iterations):
        W = draw.whiteners_at_first(whiten, parameters, rows, rank_rtol) if j == 1 else \
            _whiteners(_residual_jacobians(setup, stack, phi, method), stack.variance, whiten, rows)
        A_w, y_w = _apply(W, stack.A), _apply(W, stack.y)
        if j < iterations - 1:
            phi = _quick_solve(A_w, y_w, parameters, rows, rank_rtol)
    return _Solved(A_w, y_w)


# --- 2. instrumental variables from split-sample fits -------------------------------------------


def instrumental_variables(setup: Setup, data: IdentificationData, method: str, whiten: str | None = "block",
                           parameters=PARAMETERS, rows=None, rank_rtol: float = 1e-9,
                           shared: _Draw | None = None) -> Estimate:
    """Instrumental variables with split-sample instruments.

    Each record is fitted twice, on its even and on its odd samples; with white noise the two fits'
    errors are independent, so the regressor built from one half (``Z``) is uncorrelated with the other's
    errors and ``phi = (Z^T X)^-1 Z^T y_X`` is free of the errors-in-variables bias (to first order). Both
    assignments are stacked (``Z = [A_odd; A_even]`` for ``X = [A_even; A_odd]``). ``whiten`` (None:
    unweighted): each equation and its instrument are whitened as in :func:`weighted_all_samples`, at a
    first weighted estimate, by a whitener computed from the instrument's half (so that weight and
    instrument stay independent of the equation's noise).

    Identifiability is that of the stacked weighted equations ``X`` (:func:`solve`); a rank-deficient
    system is solved in the subspace ``X`` determines. ``std_error``: the IV sandwich
    ``s^2 (Z^T X)^-1 Z^T Z (X^T Z)^-1``, rows taken as independent (optimistic).
    """
    return _reported(method, _instrumented(setup, data, method, whiten, parameters, rows, rank_rtol, shared),
                     parameters, rows, rank_rtol)


def _instrumented(setup, data, method, whiten: str | None = "block", parameters=PARAMETERS, rows=None,
                  rank_rtol: float = 1e-9, shared: _Draw | None = None) -> _Solved:
    cols = [PARAMETERS.index(p) for p in parameters]
    draw = _draw(shared, setup, data, method)
    even, odd = draw.stack("even"), draw.stack("odd")
    N = len(even.meas)
    if whiten is not None and data.noise.noisy:
        first = draw.first(whiten, parameters, rows, rank_rtol)
        W_e = _whiteners(_residual_jacobians(setup, even, first, method), even.variance, whiten, rows)
        W_o = _whiteners(_residual_jacobians(setup, odd, first, method), odd.variance, whiten, rows)
    else:
        W_e = W_o = np.broadcast_to(np.eye(6), (N, 6, 6))
    X_all = np.vstack([_apply(W_o, even.A), _apply(W_e, odd.A)])
    Y_all = np.concatenate([_apply(W_o, even.y), _apply(W_e, odd.y)])
    Z_all = np.vstack([_apply(W_o, odd.A), _apply(W_e, even.A)])
    keep = _rows_mask(len(Y_all), rows)  # each half has six rows per instant: the pattern holds
    X, Y, Z = X_all[keep][:, cols], Y_all[keep], Z_all[keep][:, cols]
    return _Solved(X_all, Y_all, *_iv_solution(X, Y, Z, cols, rank_rtol))


def _iv_solution(X, Y, Z, cols, rank_rtol):
    """``phi`` (the estimated columns) and its sandwich covariance (None when rank-deficient), solved in the
    subspace ``X`` determines."""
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
    return phi, cov


# --- 3. generalized total least squares ---------------------------------------------------------


def total_least_squares(setup: Setup, data: IdentificationData, method: str, iterations: int = 1,
                        whiten: str = "block", parameters=PARAMETERS, rows=None,
                        rank_rtol: float = 1e-9, shared: _Draw | None = None) -> Estimate:
    """Generalized total least squares with the propagated noise covariance.

    With ``theta = [phi; 1]`` and the augmented rows ``a_i = [A_i, -y_i]`` (residual ``a_i theta``)
    whitened by ``W_i`` (as in :func:`weighted_all_samples`), the moment ``M = sum (W a)_i^T (W a)_i``
    has expectation ``M_0 + C`` with ``M_0 theta_true = 0`` and ``C`` the noise moment
    (:func:`_moments`). ``theta`` is the generalized eigenvector of the smallest eigenvalue of ``(M, C)``
    (:func:`_tls_eigenvector`): the noise level is estimated by the eigenvalue, so a wrong overall sigma
    scale does not bias it, and exact data give the exact solution. It is the bias-compensated least
    squares ``(M_pp - lam C_pp) phi = -(M_p1 - lam C_p1)`` with ``lam`` fitted rather than 1. The
    whitening is recomputed ``iterations`` times at the new estimate.

    Only the determined subspace of the weighted regressor is solved (as in
    :func:`instrumental_variables`). ``std_error``: the residual variance times the inverse of the
    noise-compensated moment ``M_pp - lam C_pp``, rows taken as independent (optimistic).
    """
    return _reported(method, _total(setup, data, method, iterations, whiten, parameters, rows, rank_rtol, shared),
                     parameters, rows, rank_rtol)


def _total(setup, data, method, iterations: int = 1, whiten: str = "block", parameters=PARAMETERS, rows=None,
           rank_rtol: float = 1e-9, shared: _Draw | None = None) -> _Solved:
    cols = [PARAMETERS.index(p) for p in parameters]
    draw = _draw(shared, setup, data, method)
    stack = draw.stack("all")
    if not data.noise.noisy:
        return _Solved(stack.A, stack.y)
    G = stack.G
    aug = np.hstack([stack.A, -stack.y[:, None]])  # (6N, 11)
    phi = np.nan_to_num(draw.first(whiten, parameters, rows, rank_rtol))
    for j in range(max(iterations, 1)):
        W = draw.whiteners_at_first(whiten, parameters, rows, rank_rtol) if j == 0 else None
        aug_w, M, C = _moments(G, aug, np.sqrt(stack.variance), stack.variance, phi, whiten, rows, W)
        A_w, y_w = aug_w[:, :10], -aug_w[:, 10]
        theta, lam, full = _tls_eigenvector(A_w, y_w, M, C, cols, rows, rank_rtol, method)
        phi = np.zeros(len(PARAMETERS))
        phi[cols] = theta[cols]
    cov = None
    if full:
        keep = _rows_mask(len(y_w), rows)
        residual = A_w[keep] @ phi - y_w[keep]
        s2 = float(residual @ residual) / max(int(keep.sum()) - len(cols), 1)
        cov = s2 * np.linalg.pinv((M - lam * C)[np.ix_(cols, cols)])
    return _Solved(A_w, y_w, phi[cols], cov)


def _moments(G, aug, sqrt_var, variance, phi, whiten, rows, W=None):
    """At ``theta = [phi; 1]``: the whitened augmented rows ``W a`` and the moments
    ``M = sum (W a)_i^T (W a)_i`` and ``C = sum_i sum_c var_ic (W g)_ic^T (W g)_ic`` (``g_ic = d a_i / d
    meas_c`` from the compiled regressor Jacobian ``G``, ``var_ic`` the fitted-measurement variance). ``W``:
    the whiteners at ``theta`` when already made."""
    N = len(G)
    if W is None:
        W = _whiteners(_contract(np.append(phi, 1.0), G), variance, whiten, rows)
    aug_w = _apply(W, aug)
    M = aug_w.T @ aug_w
    C = np.zeros((11, 11))
    for start in range(0, N, _CHUNK):  # chunks that stay in cache
        c = slice(start, min(start + _CHUNK, N))
        X = np.matmul(W[c][:, None], G[c] * sqrt_var[c][:, None, None, :])  # X[i, k, p, c] = sum_j W_ipj G_ikjc s_ic
        X = X.reshape(len(X), 11, -1)
        C += np.matmul(X, X.transpose(0, 2, 1)).sum(axis=0)
    return aug_w, M, C


def _tls_eigenvector(A_w, y_w, M, C, cols, rows, rank_rtol, method):
    """``(theta, lam, full_rank)``: the generalized eigenvector of ``(M, C)`` of the smallest eigenvalue
    ``lam``, in the subspace the weighted regressor determines, scaled to ``theta[10] = 1``."""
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
    return T @ (u / u[-1]), lam, V.shape[1] == len(cols)


ESTIMATORS = {"wls": weighted_all_samples, "iv": instrumental_variables, "tls": total_least_squares}
_SOLVERS = {"wls": _weighted, "iv": _instrumented, "tls": _total}  # each estimator before its report


def estimate_all(setup: Setup, data: IdentificationData, method: str, names=tuple(ESTIMATORS), cache: dict | None = None,
                 **options) -> dict:
    """``{name: Estimate}`` of the estimators ``names`` (keys of :data:`ESTIMATORS`) on one dataset, each as
    it would be alone; what they share (the fitted stacks, the regressor's Jacobian, the first weighted
    estimate and its whiteners) is computed once. ``cache``: a dict kept by the caller for this dataset, to share
    the fitted measurements and the regressors' Jacobians (both methods' from one compiled call) between the calls
    of both methods.
    ``options`` (``parameters``, ``rows``, ``rank_rtol``) go to each."""
    draw = _Draw(setup, data, method, cache)
    return {name: ESTIMATORS[name](setup, data, method, shared=draw, **options) for name in names}


def estimate_phis(setup: Setup, data: IdentificationData, method: str, names=tuple(ESTIMATORS),
                  cache: dict | None = None, parameters=PARAMETERS, rows=None, rank_rtol: float = 1e-9) -> dict:
    """``{name: phi}``: the ``phi`` of each :func:`estimate_all` estimate, the same numbers without the reports
    (the identifiability of each estimator's weighted system: a Monte Carlo that reads the estimates alone)."""
    draw = _Draw(setup, data, method, cache)
    return {name: _phi(method, _SOLVERS[name](setup, data, method, parameters=parameters, rows=rows,
                                              rank_rtol=rank_rtol, shared=draw), parameters, rows, rank_rtol)
            for name in names}
