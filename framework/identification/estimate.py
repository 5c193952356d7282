"""Least-squares estimation of the unknown body's parameters, with honest identifiability.

The stacked regressor ``A φ = y`` is solved through its singular value
decomposition after scaling every column to unit norm (so that the rank and
the condition number do not depend on the units of φ). Directions whose
singular value is below ``rank_rtol`` times the largest are left out of the
solution (round-off: the data say nothing about them). The minimum-norm
solution is always returned (it is what the paper tabulates when the system is
indeterminate) but is flagged as not an estimate.

*Determined*, on noisy data, is statistical (:func:`solve`'s ``perturbations``): noise alone makes any
regressor full rank, so a direction counts as determined only where the regressor's signal stands above its
noise. The noise of the regressor is drawn (:data:`NOISE_DRAWS` draws of the noise model propagated through
the same preprocessing and regressor: ``E_d``, the change of ``A``); with ``N`` the mean of ``E_dᵀ E_d``,
the generalized eigenvalues ``μ_k`` of ``(AᵀA, N)`` are each direction's power over the noise's, and the
largest that noise alone reaches over the draws (the largest eigenvalue of ``(E_dᵀ E_d, N)`` over ``d``) is the
threshold: a direction with ``μ_k`` at or below it is undetermined (noise alone could have made it). A parameter
is then determined when less than :data:`NOISY_WEIGHT`² of its unit vector (unit-norm columns) lies outside the
span of the determined directions (exact data: none of it, below 1e-6). The solution is the same either way; only the rank, the determined
parameters and the standard errors (full rank only) say what the noise allows.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from ..errors import IdentificationError, ModelError
from ..inertia import PARAMETER_NAMES, PLANAR_NAMES, BodyInertia, combination, from_sharp, phi_names, theta_of_phi
from ..urdf import Inertial, check_inertial
from .data import IdentificationData, check_link
from .physical import nearest_physical
from .regressors import PARAMETERS, Regressors, measurement_widths
from .sensors import Sampler

PLANAR_PARAMETERS = phi_names(PLANAR_NAMES)
PLANAR_ROWS = (0, 1, 5)  # in-plane linear (x, y) and the angular z equation of each sample


@dataclass
class Estimate:
    """The solution of one stacked regressor.

    ``phi`` has every parameter of :data:`PARAMETERS`; those not estimated
    (a reduced set such as the planar one) are NaN. ``determined[k]`` says
    whether the data fix ``phi[k]``.
    """

    method: str
    phi: np.ndarray
    estimated: tuple[str, ...]
    rank: int
    condition: float
    singular_values: np.ndarray
    determined: dict[str, bool]
    undetermined: list[str]
    residual_rms: float
    std_error: dict[str, float]
    samples: int
    problems: list[str] = field(default_factory=list)
    projected: bool = False  # the nearest physical body of an estimate that was not one (:meth:`project`)
    signal_to_noise: list | None = None  # μ_k (ascending), when determined against the noise (module docstring)
    noise_threshold: float | None = None  # the largest μ noise alone reached

    @property
    def full_rank(self) -> bool:
        """Whether the data determine every estimated parameter."""
        return self.rank == len(self.estimated)

    def require_full_rank(self) -> "Estimate":
        """This estimate, or an :class:`IdentificationError` saying what the data leave undetermined."""
        if not self.full_rank:
            missing = [n for n, d in self.determined.items() if not d]
            raise IdentificationError(
                f"{self.method}: the data determine only {self.rank} of {len(self.estimated)} parameters; "
                f"undetermined: {', '.join(missing)} (directions: {'; '.join(self.undetermined)}). "
                "Add trials that excite them.")
        return self

    @property
    def mass(self) -> float:
        """The estimated mass ``1/phi[0]`` (kg; inf where ``1/m`` is 0)."""
        return 1.0 / self.phi[0] if self.phi[0] != 0 else np.inf

    @property
    def com(self) -> np.ndarray:
        """The estimated mass centre (3,), link frame (m)."""
        return self.phi[1:4].copy()

    @property
    def inertia(self) -> np.ndarray:
        """The estimated inertia (3, 3) about the mass centre, link frame (kg m²)."""
        return from_sharp(self.phi[4:10])

    @property
    def body(self) -> BodyInertia:
        """The estimate as a body (NaN where a parameter is not estimated; not necessarily physical)."""
        return BodyInertia(self.mass, self.com, self.inertia)

    @property
    def std(self) -> dict[str, float]:
        """Standard errors of the body's parameters ``m, a1..a3, I11..I33`` (:data:`~framework.inertia.PARAMETER_NAMES`),
        from the residual (least squares) or the Cramér-Rao bound at the estimate (maximum likelihood); empty when
        the data leave a parameter undetermined or there are no spare equations. The mass's is ``m² std(1/m)``
        (``phi[0]`` is ``1/m``)."""
        out = {}
        for name, value in self.std_error.items():
            k = PARAMETERS.index(name)
            out[PARAMETER_NAMES[k]] = value * self.mass**2 if k == 0 else value
        return out

    def is_physical(self) -> bool:
        """Whether the estimate is a body that can exist: every parameter determined and finite, a positive mass,
        and an inertia whose principal moments obey the triangle inequality (:meth:`project` gives the nearest
        one that is)."""
        return self.full_rank and not self.problems and bool(np.all(np.isfinite(self.phi))) and \
            self.body.is_physical()

    def project(self) -> "Estimate":
        """This estimate if it is physical, else the nearest physical body (:func:`~.physical.nearest_physical`
        in θ = (m, c, I#), each parameter in units of its own scale), marked ``projected``; the rank, standard
        errors and determined parameters stay those of the data. An estimate with undetermined parameters is
        refused (:meth:`require_full_rank`)."""
        self.require_full_rank()
        if self.is_physical():
            return self
        theta = theta_of_phi(self.phi)
        finite = np.where(np.isfinite(theta), np.abs(theta), 1.0)
        scale = np.maximum(finite, 1e-6 * max(float(finite.max()), 1e-12))
        body = nearest_physical(theta, np.diag(1.0 / scale**2), space="theta").body
        return replace(self, phi=body.to_phi(), problems=[], projected=True)

    def as_dict(self, fill: dict | None = None) -> dict:
        """``{mass, com, inertia}``; parameters not estimated are taken from ``fill`` (e.g. zeros)."""
        phi = self.phi.copy()
        if fill is not None:
            for k, name in enumerate(PARAMETERS):
                if np.isnan(phi[k]):
                    phi[k] = fill[name]
        return {"mass": 1.0 / phi[0] if phi[0] != 0 else np.inf, "com": phi[1:4].tolist(),
                "inertia": from_sharp(phi[4:10]).tolist()}


NOISE_DRAWS = 20  # draws of the noise model that give a regressor's noise (module docstring)
NOISY_WEIGHT = 0.3  # on noisy data a parameter is undetermined with this much of its unit vector undetermined
EXACT_WEIGHT = 1e-6  # the same on exact data (round-off)


def solve(A: np.ndarray, y: np.ndarray, method: str, parameters=PARAMETERS, rows=None,
          rank_rtol: float = 1e-9, perturbations=None) -> Estimate:
    """Least-squares solution of the stacked regressor, restricted to ``parameters`` (and, per
    sample of six equations, to ``rows``). ``perturbations``: draws of the regressor's noise (each the
    change of ``A`` under a draw of the noise model, shape of ``A``); then the rank and the determined
    parameters are against that noise (module docstring), else against round-off only."""
    cols, A_all, y, scaled = _solution(A, y, method, parameters, rows, rank_rtol)
    sol, s, Vt, scale, zero = scaled.solution, scaled.s, scaled.Vt, scaled.scale, scaled.zero
    null = Vt[~scaled.keep]  # rows: undetermined directions (scaled coordinates)
    ratios = threshold = None
    if perturbations is not None and len(perturbations):
        E = [_restricted(P, y * 0, method, parameters, rows)[1] / scale for P in perturbations]
        ratios, threshold, signal = _against_noise(A_all / scale, E)
        if len(null):  # what round-off leaves out is not determined by any noise test
            signal = signal - null.T @ (null @ signal)
        kept = _orthonormal(signal.T)
        null = np.linalg.svd(np.vstack([kept, np.zeros((1, len(parameters)))]))[2][len(kept):] if len(kept) else \
            np.eye(len(parameters))
    tolerance = NOISY_WEIGHT if ratios is not None else EXACT_WEIGHT
    determined = {}
    for j, name in enumerate(parameters):
        weight = np.linalg.norm(null[:, j]) if len(null) else 0.0
        determined[name] = bool(weight < tolerance and not zero[j])
    rank = len(parameters) - len(null)
    undetermined = [combination(v, parameters) for v in null]
    residual = A_all @ sol - y
    residual_rms = float(np.sqrt(np.mean(residual**2)))
    std_error = _std_errors(residual, len(y) - scaled.rank, scaled, parameters) if rank == len(parameters) else {}
    phi = np.full(len(PARAMETERS), np.nan)
    phi[cols] = sol
    estimate = Estimate(method, phi, tuple(parameters), rank, float(s[0] / s[-1]) if s[-1] > 0 else np.inf, s,
                        determined, undetermined, residual_rms, std_error, len(y) // max(len(rows or range(6)), 1),
                        signal_to_noise=None if ratios is None else ratios.tolist(), noise_threshold=threshold)
    estimate.problems = consistency_problems(estimate)
    return estimate


def solve_phi(A: np.ndarray, y: np.ndarray, method: str, parameters=PARAMETERS, rows=None,
              rank_rtol: float = 1e-9) -> np.ndarray:
    """The ``phi`` of :func:`solve` (without perturbations) alone, none of its report computed."""
    cols, _, _, scaled = _solution(A, y, method, parameters, rows, rank_rtol)
    phi = np.full(len(PARAMETERS), np.nan)
    phi[cols] = scaled.solution
    return phi


def _solution(A, y, method, parameters, rows, rank_rtol):
    """``(cols, A, y, scaled)``: the columns and rows of ``A`` and ``y`` that :func:`solve` solves and their
    :class:`_ScaledSolution`."""
    if A.size == 0 or len(y) == 0:
        raise IdentificationError(f"{method}: no samples to estimate from")
    cols, A_all, y = _restricted(A, y, method, parameters, rows)
    return cols, A_all, y, _ScaledSolution.of(A_all, y, method, rank_rtol)


def _against_noise(As: np.ndarray, E: list[np.ndarray]) -> tuple[np.ndarray, float, np.ndarray]:
    """Each direction's power over the noise's (the generalized eigenvalues of ``(AsᵀAs, N)``, ``N`` the mean
    noise Gram of the draws ``E``, in the same scaled columns), the largest noise alone reached, and the
    directions above it (columns, scaled coordinates): the determined ones. The undetermined directions are
    their orthogonal complement (a parameter is determined when its unit vector lies in their span)."""
    N = np.mean([e.T @ e for e in E], axis=0)
    N = N + 1e-12 * max(np.trace(N), 1e-300) * np.eye(len(N)) / len(N)  # noise-free directions: determined
    L = np.linalg.cholesky(N)
    Linv = np.linalg.inv(L)
    threshold = max(float(np.linalg.eigvalsh(Linv @ (e.T @ e) @ Linv.T)[-1]) for e in E)
    ratios, Y = np.linalg.eigh(Linv @ (As.T @ As) @ Linv.T)
    return ratios, threshold, Linv.T @ Y[:, ratios > threshold]


def _orthonormal(rows: np.ndarray) -> np.ndarray:
    """An orthonormal basis (rows) of the span of ``rows``."""
    if len(rows) == 0:
        return rows
    _, s, Vt = np.linalg.svd(rows, full_matrices=False)
    return Vt[s > 1e-10 * s[0]] if s[0] > 0 else Vt[:0]


def noise_perturbations(regressors: Regressors, data: IdentificationData, method: str, sampler: Sampler,
                        draws: int = NOISE_DRAWS, seed: int = 0) -> list[np.ndarray] | None:
    """Draws of the noise of the paper's stacked regressor on ``data``: the change of ``A`` when the sampled
    rows get another draw of ``data``'s noise model through the preprocessing (:meth:`~.sensors.Sampler.noise`);
    None without noise."""
    if not data.noise.noisy:
        return None
    rows = sampler.rows(data.records)
    A, _ = regressors.stack(rows, method)
    widths = measurement_widths(regressors.n, regressors.external)
    rng = np.random.default_rng([seed, 20_21])
    return [regressors.stack(rows + sampler.noise(data.noise, widths, rng), method)[0] - A for _ in range(draws)]


def _restricted(A, y, method, parameters, rows):
    """The columns of ``parameters`` (their indices in :data:`PARAMETERS`) and the rows ``rows`` of each
    sample's six, checked finite."""
    unknown = [p for p in parameters if p not in PARAMETERS]
    if unknown:
        raise IdentificationError(f"unknown parameter names {unknown} (known: {', '.join(PARAMETERS)})")
    cols = [PARAMETERS.index(p) for p in parameters]
    if rows is not None:
        keep = (np.arange(len(y)) % 6)[:, None] == np.asarray(rows)[None, :]
        keep = keep.any(axis=1)
        A, y = A[keep], y[keep]
    A = A[:, cols]
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(y))):
        raise IdentificationError(f"{method}: the regressor has NaN or inf entries (bad measurements?)")
    return cols, A, y


ZERO_COLUMN = 1e-12  # a column below this times the largest is round-off (exact data that do not excite it)


@dataclass
class _ScaledSolution:
    """The SVD of ``A`` with unit-norm columns (``scale``: the norms, 1 for a zero column, one below
    :data:`ZERO_COLUMN` times the largest included) and the
    minimum-norm solution mapped back (``solution``); ``keep`` marks the determined singular values."""

    scale: np.ndarray
    zero: np.ndarray
    s: np.ndarray
    Vt: np.ndarray
    keep: np.ndarray
    solution: np.ndarray

    @property
    def rank(self) -> int:
        return int(self.keep.sum())

    @classmethod
    def of(cls, A, y, method, rank_rtol) -> "_ScaledSolution":
        norms = np.linalg.norm(A, axis=0)
        zero = norms <= ZERO_COLUMN * norms.max()  # round-off, not data: unit-norm scaling would make it a column
        scale = np.where(zero, 1.0, norms)
        U, s, Vt = np.linalg.svd(A / scale, full_matrices=False)
        s_max = s[0] if len(s) else 0.0
        if s_max == 0:
            raise IdentificationError(f"{method}: the regressor is zero: the motion excites nothing")
        keep = s > rank_rtol * s_max
        coef = (U[:, keep].T @ y) / s[keep]
        sol = (Vt[keep].T @ coef) / scale
        sol[zero] = 0.0
        return cls(scale, zero, s, Vt, keep, sol)


def _std_errors(residual, dof, scaled: _ScaledSolution, parameters) -> dict[str, float]:
    """Standard errors from the residual variance and ``(A^T A)^-1`` (full rank and spare rows only)."""
    if not (dof > 0 and scaled.rank == len(parameters)):
        return {}
    sigma2 = float(residual @ residual) / dof
    cov = (scaled.Vt.T / scaled.s**2) @ scaled.Vt / np.outer(scaled.scale, scaled.scale)
    return {name: float(np.sqrt(sigma2 * cov[j, j])) for j, name in enumerate(parameters)}


def least_squares(regressors: Regressors, data: IdentificationData, method: str, sampler: Sampler,
                  parameters=PARAMETERS, rows=None, rank_rtol: float = 1e-9, against_noise: bool = False) -> Estimate:
    """The paper's procedure on a dataset: each record sampled by ``sampler`` (a polynomial fit and a few
    interior samples, :class:`~.sensors.Sampling`), the regressor of ``method`` ("MC" or "EM") stacked
    over every trial and solved by :func:`solve`; ``against_noise``: its rank and determined parameters
    against the noise of ``data``'s noise model (:func:`noise_perturbations`), not round-off only."""
    check_link(regressors, data)
    perturbations = noise_perturbations(regressors, data, method, sampler) if against_noise else None
    return least_squares_by_method(regressors, data, [method], sampler, parameters, rows, rank_rtol,
                                   perturbations)[method]


def least_squares_by_method(regressors: Regressors, data: IdentificationData, methods, sampler: Sampler,
                            parameters=PARAMETERS, rows=None, rank_rtol: float = 1e-9,
                            perturbations=None) -> dict[str, Estimate]:
    """``{method: Estimate}``: :func:`least_squares` of each of ``methods``, the records sampled once for all and
    both methods' regressors from one call (``perturbations``: :func:`solve`'s, one method only)."""
    check_link(regressors, data)
    stacks = regressors.stacks(sampler.rows(data.records))
    for method in methods:
        if method not in stacks:
            raise IdentificationError(f"unknown method {method!r} (MC or EM)")
    return {m: solve(*stacks[m], m, parameters, rows, rank_rtol, perturbations) for m in methods}


def against_noise(estimate: Estimate, A: np.ndarray, perturbations, rank_rtol: float = 1e-9) -> Estimate:
    """``estimate`` (of the regressor ``A`` or of a weighting of it) with the rank, determined parameters
    and standard errors (kept only at full rank) of ``A`` against the noise ``perturbations``."""
    if perturbations is None:
        return estimate
    judged = solve(A, np.zeros(len(A)), estimate.method, estimate.estimated, None, rank_rtol, perturbations)
    out = Estimate(**{**estimate.__dict__, "rank": judged.rank, "determined": judged.determined,
                      "undetermined": judged.undetermined, "signal_to_noise": judged.signal_to_noise,
                      "noise_threshold": judged.noise_threshold,
                      "std_error": estimate.std_error if judged.rank == len(estimate.estimated) else {}})
    out.problems = consistency_problems(out)
    return out


def consistency_problems(estimate: Estimate) -> list[str]:
    """Why an estimate is not a physically possible body (empty when it is)."""
    problems = []
    if not estimate.full_rank:
        problems.append(f"rank {estimate.rank} < {len(estimate.estimated)}: not every parameter is determined")
    if not estimate.phi[0] > 0:
        problems.append(f"mass is not positive (1/m = {estimate.phi[0]:.3g})")
    elif set(PARAMETERS[4:]) <= set(estimate.estimated):
        try:  # the same test a robot model applies to its bodies
            check_inertial(Inertial(estimate.mass, estimate.com, estimate.inertia), "estimate")
        except ModelError as exc:
            problems.append(str(exc).removeprefix("estimate: "))
    elif "I33" in estimate.estimated and not estimate.phi[9] > 0:
        problems.append("I33 is not positive")
    return problems
