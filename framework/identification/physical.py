"""Physically consistent estimation of one rigid body's ten inertial parameters.

The coordinates (θ, φ, the pseudo-inertia, log-Cholesky) and what makes a body physical are those of
:mod:`framework.inertia`. Here: :func:`nearest_physical`, the physical body closest to a target in a
given metric (IPOPT over the Cholesky factor of the pseudo-inertia, so that every point searched is a
physical body), and :func:`physical_least_squares`, the physically consistent solution of a regressor
``A φ = y``. Both return a :class:`PhysicalFit`: the body, how far it moved, and flags for what the
caller should know; they never write sentences.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from ..compiled import Evaluator, compile_function
from ..errors import ModelError
from ..inertia import (LOG_CHOLESKY_NAMES, PARAMETER_NAMES, PHI_NAMES, BodyInertia, cholesky_factor, combination,
                       coordinates,
                       from_sharp, is_physical, log_cholesky, phi_of_theta, pseudo_inertia, second_moment, sharp,
                       theta_of, theta_of_factor, theta_of_log_cholesky, theta_of_phi, theta_of_pseudo)
from ..urdf import Inertial, check_inertial
from ..spatial import ldl_solve

__all__ = ["LOG_CHOLESKY", "FLAGS", "PhysicalFit", "combinations", "is_physical", "log_cholesky",
           "nearest_physical", "phi_of_theta", "physical_least_squares", "pseudo_inertia", "theta_of",
           "theta_of_log_cholesky", "theta_of_phi", "theta_of_pseudo", "BODY_METRIC"]

LOG_CHOLESKY = LOG_CHOLESKY_NAMES

# |dm|^2 + |dc|^2 + |dI|_F^2 in θ: the plain distance between two bodies (the inertia as a 3x3 matrix, so
# rotation-invariant; its off-diagonal entries count twice). What "the nearest physical body" means when
# there is no better metric (e.g. a controller's model of an estimate that is not physical).
BODY_METRIC = np.diag([1.0, 1, 1, 1, 1, 2, 2, 1, 2, 1])

FLAGS = {
    "from_prior": "the metric leaves directions undetermined (fit.undetermined): the estimate took them from "
                  "the prior, not from the data",
    "far_from_prior": "to be physical the estimate moved the undetermined directions far from the prior "
                      "(fit.prior_distance > 1, in units of the body's mass and size)",
    "mass_at_bound": "the fit drives the mass to zero or infinity; it is held at the search box's bound (1e6 "
                     "times from the scale): the data or the target contradict a physical body there",
    "solver_failed": "IPOPT failed; the estimate is the physical start point, not an optimum",
    "not_converged": "IPOPT did not converge everywhere; its best iterate, better than the start, is the estimate",
    "not_certified": "the solver's point is not physical to working precision; the estimate is the start point",
}
NOT_NEEDED = "not needed"  # the status when the unconstrained minimiser is physical
BARRIER = "Solved_By_Barrier"  # the status when the compiled barrier method's solution passed its checks
_SOLVED = ("Solve_Succeeded", "Solved_To_Acceptable", NOT_NEEDED, BARRIER)

# the box IPOPT searches in, in the problem's own units (see _units): mass within a factor 1e6 of m0; the
# diagonal of the second moment's Cholesky factor between e^-30 and e^10 times the radius of gyration
_MASS_RANGE = 1e6
_ALPHA_BOUND = 0.5 * math.log(_MASS_RANGE)
_D_BOUNDS = (-30.0, 10.0)
_LBX = np.array([-_ALPHA_BOUND] + [_D_BOUNDS[0]] * 3 + [-np.inf] * 6)
_UBX = np.array([_ALPHA_BOUND] + [_D_BOUNDS[1]] * 3 + [np.inf] * 6)
_PULL = 1e-3  # first weight of the undetermined directions' penalty inside IPOPT (scaled metric: largest eigenvalue 1)
_OBJECTIVE_FLOOR = 1e-14  # IPOPT's objective is scaled to 1 at its start, unless smaller than this there
_IPOPT_OPTIONS = {
    "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "error_on_fail": False,
    "ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-9, "ipopt.acceptable_iter": 5,
}
_MAX_ITER = (500, 100)  # IPOPT's iteration cap: the first solve, the proximal steps after it


# --- the solver's coordinates -------------------------------------------------------------------------------
# The same Cholesky factor U of J as log-Cholesky, with its entries taken as they are
# (w = (log U44, log U11, log U22, log U33, U12, U23, U13, c)) instead of with e^alpha factored out.
# Then m depends on w0 alone, c on w7..9 alone and I on w1..6 alone, which suits objectives in θ or φ
# (the physical set is a product there): no valley where alpha and d trade off.

def _solver_coordinates(theta, margin: float) -> np.ndarray:
    m, c, L = cholesky_factor(theta, margin)
    return np.array([0.5 * math.log(m), *np.log(np.diag(L)), L[0, 1], L[1, 2], L[0, 2], *c])


def _theta_of_solver_coordinates(w, margin=0.0):
    w, exp = coordinates(w)
    root = exp(w[0])
    return theta_of_factor(root * root, w[7:10], [exp(w[1]), exp(w[2]), exp(w[3])], w[4], w[5], w[6], margin)


# --- the result ---------------------------------------------------------------------------------------------

@dataclass
class PhysicalFit:
    """A physically consistent estimate (always physical and finite).

    * ``body``: the estimate (``theta``, ``phi``, ``mass``, ``com``, ``inertia`` for short);
    * ``active``: the physical constraint changed the answer: the unconstrained minimiser
      (``unconstrained``, in the problem's space, with the undetermined directions taken from the prior)
      is not physical;
    * ``objective``: the distance moved, ``(v - target)^T metric (v - target)`` at the estimate, in the
      caller's units;
    * ``undetermined``: the parameter combinations the metric leaves free (names of the problem's space,
      coefficients in its scaled units, ``scales``); ``prior_distance``: how far the estimate moved
      along them from the prior, in those units;
    * ``status``: :data:`BARRIER` (the compiled barrier method solved it), IPOPT's return status (of its last
      accepted solve, where the barrier's solution failed its checks), or :data:`NOT_NEEDED`;
      ``flags``: keys of :data:`FLAGS`;
    * ``space``, ``start`` (the body IPOPT started from, θ; None without a solve), ``iterations``,
      ``scales`` (the units: mass ``m0``, mass-centre length, radius of gyration);
    * ``residual`` (``A φ - y``) and ``residual_rms``: :func:`physical_least_squares` only.
    """

    body: BodyInertia
    active: bool
    objective: float
    undetermined: list[str]
    status: str
    flags: frozenset = frozenset()
    space: str = "theta"
    unconstrained: np.ndarray | None = None
    prior_distance: float = 0.0
    start: np.ndarray | None = None
    iterations: int = 0
    residual: np.ndarray | None = None
    residual_rms: float | None = None
    scales: dict = field(default_factory=dict)

    @property
    def theta(self) -> np.ndarray:
        return self.body.to_theta()

    @property
    def phi(self) -> np.ndarray:
        return self.body.to_phi()

    @property
    def mass(self) -> float:
        return self.body.mass

    @property
    def com(self) -> np.ndarray:
        return self.body.com.copy()

    @property
    def inertia(self) -> np.ndarray:
        return self.body.inertia.copy()

    @property
    def solved(self) -> bool:
        """Whether the estimate is an optimum: no solve was needed, or IPOPT's last solve succeeded."""
        return self.status.startswith(_SOLVED)


# --- the problem in the body's own units --------------------------------------------------------------------

@dataclass
class _Problem:
    """:func:`nearest_physical`'s problem, scaled: ``v = unit * v'`` and ``θ = unit_theta * θ'`` make every
    parameter of order one; ``M`` is the scaled metric (largest eigenvalue 1), ``free`` its undetermined
    eigenvectors (eigenvalues ``free_values``), ``t`` the scaled target and ``p`` the anchor of the
    undetermined directions (the prior, else ``neighbour``, a physical body near the target)."""

    space: str
    target: np.ndarray
    metric: np.ndarray
    margin: float
    scales: dict
    unit_theta: np.ndarray
    unit: np.ndarray
    M: np.ndarray
    free: np.ndarray
    free_values: np.ndarray
    eps: float
    t: np.ndarray
    neighbour: np.ndarray
    p: np.ndarray
    has_prior: bool
    undetermined: list[str]

    def to_theta(self, v):
        return np.array(v, dtype=float) if self.space == "theta" else theta_of_phi(v)

    def to_space(self, theta):
        return theta if self.space == "theta" else phi_of_theta(theta)


def _checked(target, metric, space, prior, margin):
    """The inputs as arrays (the metric symmetrised), or a ``ValueError`` saying what is wrong."""
    if space not in ("theta", "phi"):
        raise ValueError(f"space must be 'theta' or 'phi', got {space!r}")
    target, metric = np.asarray(target, dtype=float), np.asarray(metric, dtype=float)
    if target.shape != (10,) or metric.shape != (10, 10):
        raise ValueError(f"target needs 10 entries and metric 10x10, got {target.shape} and {metric.shape}")
    if not (np.all(np.isfinite(target)) and np.all(np.isfinite(metric))):
        raise ValueError("target and metric must be finite")
    if not 1e-8 <= margin <= 1e-2:
        raise ValueError(f"margin must be in [1e-8, 1e-2] (below 1e-8 check_inertial may refuse the estimate), "
                         f"got {margin}")
    if prior is not None:
        prior = np.asarray(prior, dtype=float)
        to_theta = (lambda v: np.array(v, dtype=float)) if space == "theta" else theta_of_phi
        if prior.shape != (10,) or not is_physical(to_theta(prior), 0.0):
            names = PARAMETER_NAMES if space == "theta" else PHI_NAMES
            raise ValueError(f"prior must be a physical body in the {space} layout ({', '.join(names)})")
    return target, 0.5 * (metric + metric.T), prior


def _units(target, prior, space):
    """The body's own scales, from the target (else the prior): mass ``m0``, the mass centre's length ``lc``
    and the inertia's radius of gyration ``li``; and the factors ``θ = unit_theta * θ'`` and ``v = unit * v'``
    that make every scaled parameter of order one. (The physical set is a product in θ, so scaling m, c and
    I apart keeps it the same.)"""
    def first(values):
        return next((x for x in values if x is not None and np.isfinite(x) and x > 0), None)

    candidates = [x for x in (target, prior) if x is not None]
    m0 = first([abs(x[0]) if space == "theta" else (1.0 / abs(x[0]) if x[0] != 0 else None)
                for x in candidates]) or 1.0
    li = first([math.sqrt(np.linalg.norm(from_sharp(x[4:10])) / m0) for x in candidates])
    lc = first([float(np.linalg.norm(x[1:4])) for x in candidates])
    li = li or (lc or 1.0) * 1e-2
    lc = max(lc or 0.0, li)
    unit_theta = np.array([m0, lc, lc, lc] + [m0 * li**2] * 6)
    unit = unit_theta.copy() if space == "theta" else np.array([1 / m0, *unit_theta[1:]])
    return m0, (lc, li), unit_theta, unit


def _neighbour(t, margin):
    """A physical start near the scaled target ``t`` (either space): ``m'`` (or ``1/m'``) clipped at 1e-3, the
    second moment's eigenvalues clipped at a small floor (above the margin)."""
    start = np.array(t, dtype=float)
    start[0] = max(start[0], 1e-3)
    values, vectors = np.linalg.eigh(second_moment(from_sharp(start[4:10])))
    if values.max() > 0:
        sigma = vectors @ np.diag(np.maximum(values, max(1e-6, 10 * margin) * values.max())) @ vectors.T
    else:  # nothing to keep: a small isotropic body
        sigma = 1e-2 * (1.0 + start[1:4] @ start[1:4]) * np.eye(3)
    start[4:10] = sharp(np.trace(sigma) * np.eye(3) - sigma)
    return start


def _scaled_metric(metric, unit):
    """The metric in the scaled units, normalised to largest eigenvalue 1, and its eigen-decomposition."""
    M = unit[:, None] * metric * unit[None, :]
    values, vectors = np.linalg.eigh(M)
    top = max(values.max(), 0.0)
    if values.min() < -1e-9 * max(top, np.abs(values).max()):
        raise ValueError(f"metric is not positive semi-definite (eigenvalues {values.min():.3g} .. {values.max():.3g})")
    if top > 0:
        return M / top, values / top, vectors
    return np.zeros((10, 10)), np.zeros(10), vectors  # a zero metric: nothing is determined


def _problem(target, metric, space, prior, margin, rank_rtol, regularization) -> _Problem:
    target, metric, prior = _checked(target, metric, space, prior, margin)
    m0, (lc, li), unit_theta, unit = _units(target, prior, space)
    M, values, vectors = _scaled_metric(metric, unit)
    null = values <= rank_rtol
    free = vectors[:, null]
    t = target / unit
    neighbour = _neighbour(t, margin)
    return _Problem(space, target, metric, margin, {"mass": m0, "com": lc, "gyration": li}, unit_theta, unit, M,
                    free, values[null], max(regularization, 100.0 * values[null].max(initial=0.0)), t, neighbour,
                    neighbour if prior is None else prior / unit, prior is not None,
                    combinations(free, PARAMETER_NAMES if space == "theta" else PHI_NAMES))


def _unconstrained(pb: _Problem) -> np.ndarray:
    """The unconstrained minimiser (scaled): ``(M + eps N)(v - t) = eps N (p - t)``, on the eigenvectors."""
    with np.errstate(divide="ignore", invalid="ignore"):
        return pb.t + pb.free @ (pb.eps / (pb.free_values + pb.eps) * (pb.free.T @ (pb.p - pb.t)))


# --- nearest physical body ----------------------------------------------------------------------------------

def combinations(free: np.ndarray, names) -> list[str]:
    """The undetermined subspace (orthonormal columns ``free``) as readable combinations, largest terms
    first, in a basis as close to single parameters as it allows (reduced echelon form on pivot rows chosen
    by a pivoted QR): two parameters the data never see are listed apart, not as two mixtures."""
    if not free.shape[1]:
        return []
    pivots = scipy.linalg.qr(free.T, pivoting=True)[2][: free.shape[1]]
    basis = free @ np.linalg.inv(free[pivots, :])
    return [combination(v, names) for v in basis.T]


def _inside(theta, margin) -> bool:
    """Whether ``theta`` (scaled) is finite and strictly inside the physical set shrunk by ``margin``."""
    if not np.all(np.isfinite(theta)):
        return False
    try:
        cholesky_factor(theta, margin)
        return True
    except ValueError:
        return False


def _certified(theta) -> bool:
    """Physical by both tests: :func:`is_physical` and the robot model's :func:`check_inertial`."""
    if not is_physical(theta):
        return False
    try:
        check_inertial(Inertial(theta[0], theta[1:4], from_sharp(theta[4:10])), "estimate")
    except ModelError:
        return False
    return True


def nearest_physical(target, metric, space: str = "theta", prior=None, margin: float = 1e-6,
                     rank_rtol: float = 1e-12, regularization: float = 1e-9) -> PhysicalFit:
    """The physical body whose ``v(θ)`` is nearest ``target`` in ``metric``.

    Minimises ``(v(θ) - target)^T metric (v(θ) - target)`` over physical θ, where ``v(θ)`` is θ
    (``space="theta"``) or φ (``space="phi"``), in the body's own units (``fit.scales``: mass ``|m|``,
    radius of gyration ``li`` with ``m li^2 = |I|_F``, mass-centre length ``max(|c|, li)``, from the target,
    else the prior).

    ``metric`` (10x10, symmetric positive semi-definite) may be rank-deficient: eigenvectors of the scaled
    metric with eigenvalue at most ``rank_rtol`` of the largest are *undetermined* (``fit.undetermined``);
    a penalty on them alone takes them from ``prior`` (a physical body in the target's space; default a
    physical neighbour of the target), first with weight 1e-3 towards the prior, then with weights falling
    by decades to ``regularization`` towards the last estimate, so that the determined parameters end
    unbiased and the undetermined ones move only as far as the constraint needs.

    The unconstrained minimiser is returned as it is when it is physical (``active`` False). Otherwise
    IPOPT searches the Cholesky factor of the pseudo-inertia (a box keeps the mass within 1e6 of its
    scale), from the better of the prior and the neighbour. ``margin`` keeps every principal second moment
    above about ``margin`` times their sum. The result is always physical and finite (``flags`` say when
    IPOPT failed and the start point was kept).

    Parameters
    ----------
    target : array_like, shape (10,)
        The body to project, in ``space``: θ = (m, c, I#) or φ = (1/m, c, I#).
    metric : array_like, shape (10, 10)
        The distance's weight (e.g. a Fisher information, or ``BODY_METRIC``).
    space : {"theta", "phi"}
        The coordinates of ``target``, ``metric`` and ``prior``.
    prior : array_like, shape (10,), optional
        A physical body the undetermined directions are drawn to.
    margin, rank_rtol, regularization : float
        The principal moments' margin, the metric's rank threshold and the last penalty weight.

    Returns
    -------
    PhysicalFit
        ``body`` (a physical BodyInertia), ``active``, ``objective``, ``undetermined``, ``status``, ``flags``.
    """
    pb = _problem(target, metric, space, prior, margin, rank_rtol, regularization)
    v_free = _unconstrained(pb)
    inside = _inside(pb.to_theta(v_free), margin)
    flags = set()
    start = None
    if inside:
        best, status, iterations = v_free, NOT_NEEDED, 0
    else:
        starts = [pb.neighbour] + ([pb.p] if pb.has_prior else [])
        best, start, status, iterations, trouble = _search(pb, starts)
        flags |= trouble
    theta = pb.unit_theta * pb.to_theta(best)
    if not _certified(theta):  # not seen: kept so that the promise holds regardless
        theta = pb.unit_theta * pb.to_theta(start if start is not None else pb.neighbour)
        flags.add("not_certified")
    return _fit(pb, theta, v_free, inside, flags, start, status, iterations)


def _fit(pb: _Problem, theta, v_free, inside, flags, start, status, iterations) -> PhysicalFit:
    """The result of :func:`nearest_physical` at the estimate ``theta`` (caller's units), with its flags."""
    v = pb.to_space(theta)
    away = float(np.linalg.norm(pb.free.T @ (v / pb.unit - pb.p))) if pb.undetermined else 0.0
    if pb.undetermined:
        flags.add("from_prior")
    if away > 1.0:
        flags.add("far_from_prior")
    if not inside and abs(math.log(theta[0] / pb.scales["mass"])) > 0.999 * math.log(_MASS_RANGE):
        flags.add("mass_at_bound")
    return PhysicalFit(body=BodyInertia.from_theta(theta), active=not inside,
                       objective=float((v - pb.target) @ pb.metric @ (v - pb.target)), undetermined=pb.undetermined,
                       status=status, flags=frozenset(flags), space=pb.space, unconstrained=pb.unit * v_free,
                       prior_distance=away, start=None if start is None else pb.unit_theta * pb.to_theta(start),
                       iterations=iterations, scales=dict(pb.scales))


# --- the search -----------------------------------------------------------------------------------------------

_SOLVERS: dict[tuple[str, int], tuple[ca.Function, ca.Function]] = {}


def _solver(space: str, max_iter: int) -> tuple[ca.Function, ca.Function]:
    """IPOPT over the solver coordinates ``w`` (built once per space and iteration cap) and the objective
    ``f(w, p)``, ``p = (target, metric, anchor, penalty, margin, scale)`` of the scaled problem:
    ``f = scale ((v - target)^T metric (v - target) + (v - anchor)^T penalty (v - anchor))``."""
    key = (space, max_iter)
    if key not in _SOLVERS:
        w = ca.SX.sym("w", 10)
        target, anchor = ca.SX.sym("target", 10), ca.SX.sym("anchor", 10)
        metric, penalty = ca.SX.sym("metric", 10, 10), ca.SX.sym("penalty", 10, 10)
        margin, scale = ca.SX.sym("margin"), ca.SX.sym("scale")
        theta = _theta_of_solver_coordinates(w, margin)
        v = theta if space == "theta" else ca.vertcat(1 / theta[0], theta[1:])
        r, q = v - target, v - anchor
        f = scale * (ca.dot(r, ca.mtimes(metric, r)) + ca.dot(q, ca.mtimes(penalty, q)))
        p = ca.vertcat(target, ca.vec(metric), anchor, ca.vec(penalty), margin, scale)
        options = {**_IPOPT_OPTIONS, "ipopt.max_iter": max_iter}
        solver = ca.nlpsol(f"nearest_physical_{space}", "ipopt", {"x": w, "p": p, "f": f}, options)
        _SOLVERS[key] = (solver, ca.Function("objective", [w, p], [f]))
    return _SOLVERS[key]


def _parameters(pb: _Problem, anchor, weight, scale=1.0) -> np.ndarray:
    """The solver's parameter vector ``p`` (see :func:`_solver`)."""
    N = pb.free @ pb.free.T
    return np.concatenate([pb.t, pb.M.ravel(order="F"), anchor, (weight * N).ravel(order="F"), [pb.margin, scale]])


def _penalty_weights(pb: _Problem) -> list[float]:
    """The undetermined directions' penalty weights, from ``_PULL`` down by decades to ``eps`` (none: [0])."""
    top = max(_PULL, pb.eps)
    if not (pb.free @ pb.free.T).any():
        return [0.0]
    return [top * 0.1**k for k in range(round(math.log10(top / pb.eps)) + 1)]


def _best_start(pb: _Problem, starts, weight):
    """``(objective, w, start)`` of the start (scaled, the space's layout) with the lowest objective; a start
    on the margin's edge (a prior) is skipped."""
    f = _solver(pb.space, _MAX_ITER[0])[1]
    candidates = []
    for start in starts:
        if not _inside(pb.to_theta(start), pb.margin):
            continue
        w0 = np.clip(_solver_coordinates(pb.to_theta(start), pb.margin), _LBX, _UBX)
        candidates.append((float(f(w0, _parameters(pb, pb.p, weight))), w0,
                           pb.to_space(_theta_of_solver_coordinates(w0, pb.margin))))
    return min(candidates, key=lambda c: c[0])


def _ipopt_search(pb: _Problem, starts):
    """IPOPT on the scaled problem from the best of ``starts`` (physical, scaled, the space's layout).

    Without undetermined directions: one solve. With them a weak penalty alone leaves IPOPT creeping along
    the nearly flat undetermined directions, and a strong one biases the determined parameters wherever the
    constraint binds. So the penalty falls by decades (:func:`_penalty_weights`), each solve warm-started
    and anchored at the last estimate (proximal steps): the anchor's pull fades as the estimate settles.
    Returns ``(best, start, status, iterations, flags)``; ``best`` is the start when IPOPT fails."""
    weights = _penalty_weights(pb)
    f = _solver(pb.space, _MAX_ITER[0])[1]
    f0, w, start = _best_start(pb, starts, weights[0])
    scale = 1.0 / max(f0, _OBJECTIVE_FLOOR)  # IPOPT starts at objective 1: its tolerances are relative
    anchor, status, iterations, accepted, trouble = pb.p, "", 0, 0, ""
    for k, weight in enumerate(weights):
        solver = _solver(pb.space, _MAX_ITER[min(k, 1)])[0]
        q = _parameters(pb, anchor, weight, scale)
        solution = solver(x0=w, p=q, lbx=_LBX, ubx=_UBX)
        stats = solver.stats()
        iterations += int(stats.get("iter_count", 0))
        x, value = np.asarray(solution["x"], dtype=float).ravel(), float(solution["f"])
        if not (np.all(np.isfinite(x)) and np.isfinite(value) and value <= float(f(w, q))):
            trouble = str(stats.get("return_status", "unknown"))
            break
        w, accepted = x, accepted + 1
        status = str(stats.get("return_status", "unknown"))
        if not stats.get("success", False):
            trouble = status
        estimate = pb.to_space(_theta_of_solver_coordinates(w, pb.margin))
        settled = np.abs(estimate - anchor).max() <= 1e-12 * max(1.0, np.abs(estimate).max())
        anchor = estimate
        if k and settled:
            break
    if not accepted:
        return start, start, trouble, iterations, {"solver_failed"}
    return anchor, start, status, iterations, {"not_converged"} if trouble else set()


# --- the barrier method ---------------------------------------------------------------------------------------
# The physical set is convex in the problem's space (θ or φ, scaled): the first coordinate in the mass box,
# the mass centre free, and the inertia with P = Sigma - kappa tr(Sigma) 1 positive semi-definite (Sigma the
# second moment about the mass centre, kappa = margin / (1 + 3 margin): the margin of the solver
# coordinates). A quadratic objective over it is a small convex problem: a log-barrier method (damped Newton on
# f / (s mu) - log det P - log(v0 - lo) - log(hi - v0), self-concordant, so every step stays inside; mu from 1
# to 1e-10 on a fixed schedule) solves it, compiled as one CasADi function of the start, the target and the
# metric: about 0.1 ms where IPOPT takes 10; a few Newton steps on the optimality conditions themselves
# (_polish) then take its point to round-off. Its solution is accepted when it is inside and meets the
# optimality conditions to 1e-6 (checked in NumPy); else, and when the metric leaves directions undetermined
# (the proximal steps of _ipopt_search), IPOPT solves.

_BOX = (math.exp(-2 * _ALPHA_BOUND), math.exp(2 * _ALPHA_BOUND))  # the first coordinate's box (scaled)
_PAIRS = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))  # I# = (I11, I12, I13, I22, I23, I33)
_SCHEDULE = tuple(zip(np.geomspace(1.0, 1e-10, 11), (16, 12, 10, 8, 8, 8, 8, 8, 8, 8, 8)))  # (mu, Newton steps)
_KKT_TOL = 1e-6
_BARRIERS: list = []  # the compiled barrier's caller, made on first use


def _moment(I, kappa):
    """``P = (1 - kappa)/2 tr(I) 1 - I`` of ``I#`` (NumPy or CasADi): Sigma - kappa tr(Sigma) 1."""
    if isinstance(I, (ca.SX, ca.MX)):
        M = ca.vertcat(ca.horzcat(I[0], I[1], I[2]), ca.horzcat(I[1], I[3], I[4]), ca.horzcat(I[2], I[4], I[5]))
        return 0.5 * (1 - kappa) * (I[0] + I[3] + I[5]) * ca.SX.eye(3) - M
    return 0.5 * (1 - kappa) * (I[0] + I[3] + I[5]) * np.eye(3) - from_sharp(I)


def _moment_basis(kappa):
    """``B_k = dP / dI#_k`` (6 matrices, NumPy or CasADi as ``kappa``)."""
    eye = ca.SX.eye(3) if isinstance(kappa, ca.SX) else np.eye(3)
    out = []
    for i, j in _PAIRS:
        E = np.zeros((3, 3))
        E[i, j] = E[j, i] = 1.0
        out.append(0.5 * (1 - kappa) * (1.0 if i == j else 0.0) * eye - E)
    return out


def _barrier_step() -> ca.Function:
    """One damped Newton step ``(v, target, Hs, margin, mu) -> (v_next, decrement)`` of the barrier problem
    ``(v - target)^T Hs (v - target) / (2 mu) - log det P(v) - log(v0 - lo) - log(hi - v0)``."""
    v, t = ca.SX.sym("v", 10), ca.SX.sym("target", 10)
    Hs, margin, mu = ca.SX.sym("H", 10, 10), ca.SX.sym("margin"), ca.SX.sym("mu")
    kappa = margin / (1 + 3 * margin)
    Pinv = ca.inv(_moment(v[4:10], kappa))
    C = [Pinv @ B for B in _moment_basis(kappa)]
    Hb = ca.SX.zeros(6, 6)
    for k in range(6):
        for j in range(k, 6):
            Hb[k, j] = Hb[j, k] = ca.trace(C[k] @ C[j])
    lo, hi = v[0] - _BOX[0], _BOX[1] - v[0]
    grad = Hs @ (v - t) / mu - ca.vertcat(1 / lo - 1 / hi, ca.SX.zeros(3), *[ca.trace(c) for c in C])
    hess = Hs / mu
    hess[4:10, 4:10] += Hb
    hess[0, 0] += 1 / lo**2 + 1 / hi**2
    dv = -ldl_solve(hess, grad)
    decrement = ca.sqrt(ca.fmax(-ca.dot(grad, dv), 0))
    step = ca.if_else(decrement < 0.25, 1, 1 / (1 + decrement))  # damped: stays inside (self-concordance)
    return ca.Function("barrier_step", [v, t, Hs, margin, mu], [v + step * dv, decrement], {"cse": True})


def _barrier_caller():
    """The compiled barrier (every step of the schedule in one call): ``(start, target, Hs, margin) -> v``."""
    if not _BARRIERS:
        mus = np.concatenate([[mu] * n for mu, n in _SCHEDULE])
        steps = _barrier_step().mapaccum("nearest_physical_barrier", len(mus), [0], [0], {})
        evaluator = Evaluator(compile_function(steps, "physical"), {4: mus})
        N = len(mus)

        def call(start, target, Hs, margin):
            V, _ = evaluator.call(start, np.tile(target, N), np.tile(Hs.ravel(order="F"), N), np.full(N, margin))
            return np.asarray(V).reshape(10, N, order="F")[:, -1]
        call.steps = N
        _BARRIERS.append(call)
    return _BARRIERS[0]


def _interior(v, margin) -> np.ndarray:
    """A point well inside the physical set near ``v`` (scaled): P a multiple of the identity of P's trace,
    the first coordinate within [1e-3, 1e3]."""
    v = np.array(v, dtype=float)
    kappa = margin / (1 + 3 * margin)
    tau = max(float(np.trace(_moment(v[4:10], kappa))) / 3, 1e-3)
    c = tau / (1.5 * (1 - kappa) - 1)  # I = c 1 gives P = tau 1
    v[4:10] = [c, 0.0, 0.0, c, 0.0, c]
    v[0] = min(max(v[0], 1e-3), 1e3)
    return v


_UNITS = np.array([np.eye(3)[:, [i]] @ np.eye(3)[[j]] + (np.eye(3)[:, [j]] @ np.eye(3)[[i]] if i != j else 0)
                   for i, j in _PAIRS])  # z -> Z = sum z_k U_k (symmetric)
_ROWS, _COLS = np.array(_PAIRS).T
_CONDITIONS: dict = {}


def _conditions(kappa):
    """``(B, A)``: the basis ``B_k = dP/dI#_k`` (6, 3, 3) and ``A`` with ``A z = (<Z, B_k>)_k``."""
    if kappa not in _CONDITIONS:
        B = np.array(_moment_basis(kappa))
        _CONDITIONS[kappa] = (B, np.einsum("lij,kij->kl", _UNITS, B))
    return _CONDITIONS[kappa]


def _optimal(v, target, H, margin) -> bool:
    """Whether ``v`` minimises ``(v - target)^T H (v - target)`` over the physical set to :data:`_KKT_TOL`:
    inside (P's eigenvalues above -1e-8 of the largest: the margin keeps the body physical), off the mass
    box's bounds, stationary in the free coordinates (the first and the mass centre) and with the multiplier
    of P (from the stationarity in the inertia) positive semi-definite and complementary to P."""
    kappa = margin / (1 + 3 * margin)
    if not (np.all(np.isfinite(v)) and _BOX[0] * 1.01 < v[0] < _BOX[1] / 1.01):
        return False
    P = _moment(v[4:10], kappa)
    values = np.linalg.eigvalsh(P)
    if values.min() < -1e-8 * values.max():  # at an optimum on the boundary P is singular: round-off either way
        return False
    grad = 2 * H @ (v - target)
    scale = np.linalg.norm(grad)
    if scale == 0:
        return True
    _, A = _conditions(kappa)
    Z = np.tensordot(np.linalg.solve(A, grad[4:10]), _UNITS, axes=1)
    size = np.linalg.norm(Z)
    return bool(np.linalg.norm(grad[:4]) <= _KKT_TOL * scale and (size == 0 or (
        np.linalg.eigvalsh(Z).min() >= -_KKT_TOL * size
        and abs(np.sum(Z * P)) <= _KKT_TOL * size * np.linalg.norm(P))))


def _polish(v, target, H, kappa, iterations: int = 3):
    """Newton on the optimality conditions themselves (stationarity and ``P Z + Z P = 0``, the multiplier
    ``Z`` from the stationarity in the inertia), from the barrier's point: the barrier ends at mu = 1e-10 of
    the start's objective, a few Newton steps from the optimum to round-off. Returns the better point (by the
    conditions' residual); the mass box is taken as inactive (a point near it fails :func:`_optimal`)."""
    B, A = _conditions(kappa)
    z = np.linalg.solve(A, 2 * H[4:10] @ (v - target))

    def residual(v, z):
        P, Z = _moment(v[4:10], kappa), np.tensordot(z, _UNITS, axes=1)
        S = P @ Z + Z @ P
        return np.concatenate([2 * H @ (v - target) - np.concatenate([np.zeros(4), A @ z]), S[_ROWS, _COLS]]), P, Z

    r, P, Z = residual(v, z)
    best = (np.linalg.norm(r), v)
    J = np.zeros((16, 16))
    J[:10, :10] = 2 * H
    J[4:10, 10:] = -A
    for _ in range(iterations):
        dS_v = np.matmul(B, Z) + np.matmul(Z, B)  # (6, 3, 3): d(PZ + ZP)/dI#_k
        dS_z = np.matmul(P, _UNITS) + np.matmul(_UNITS, P)
        J[10:, 4:10], J[10:, 10:] = dS_v[:, _ROWS, _COLS].T, dS_z[:, _ROWS, _COLS].T
        try:
            step = np.linalg.solve(J, -r)
        except np.linalg.LinAlgError:
            break
        v, z = v + step[:10], z + step[10:]
        r, P, Z = residual(v, z)
        norm = np.linalg.norm(r)
        if norm >= best[0]:
            break
        best = (norm, v)
        if norm <= 1e-14 * (np.linalg.norm(2 * H @ target) + 1e-300):
            break
    return best[1]


def _barrier(pb: _Problem, H, target, start):
    """The barrier method's solution of ``min (v - target)^T H (v - target)`` (scaled, physical), or None when
    it fails its checks."""
    v0 = _interior(start, pb.margin)
    r = v0 - target
    s = float(r @ H @ r)
    if not (np.isfinite(s) and s > 0):
        return None
    v = _barrier_caller()(v0, target, 2 * H / s, pb.margin)
    if not np.all(np.isfinite(v)):
        return None
    kappa = pb.margin / (1 + 3 * pb.margin)
    v = _polish(v, target, H, kappa)
    # on the boundary the last steps may leave P's smallest eigenvalues a round-off below zero: shift them up
    values = np.linalg.eigvalsh(_moment(v[4:10], kappa))
    if -1e-6 * values.max() <= values.min() < 0:
        c = -values.min() / (1.5 * (1 - kappa) - 1)  # I + c 1 adds -values.min() to every eigenvalue of P
        v[[4, 7, 9]] += c
    return v if _optimal(v, target, H, pb.margin) else None


def _search(pb: _Problem, starts):
    """The barrier method on the scaled problem (from the last of ``starts``) when the metric determines every
    direction; IPOPT (:func:`_ipopt_search`, with its proximal steps for undetermined directions) otherwise,
    or where the barrier's solution fails its checks. Returns ``(best, start, status, iterations, flags)``."""
    if pb.undetermined:
        return _ipopt_search(pb, starts)
    start = starts[-1]  # the prior if there is one, else the neighbour (the barrier starts inside, from either)
    v = _barrier(pb, pb.M, pb.t, start)
    if v is None:
        return _ipopt_search(pb, starts)
    return v, start, BARRIER, _barrier_caller().steps, set()


# --- least squares --------------------------------------------------------------------------------------------

def physical_least_squares(A, y, prior=None, **options) -> PhysicalFit:
    """The physically consistent least-squares solution of the regressor ``A φ = y``.

    ``A`` is ``N x 10`` in φ coordinates. The target is the minimum-norm least-squares solution (columns
    scaled to unit norm first; zero columns give zero), the metric ``A^T A``: ``|A φ - y|^2`` is the
    target's residual plus the metric distance, so the result is the physical body that fits the data
    best. A rank-deficient ``A`` is handled as in :func:`nearest_physical` (``prior``, in φ, supplies what
    the data leave free; ``options`` go there too). The fit carries ``residual = A φ - y``.
    """
    A = np.asarray(A, dtype=float)
    y = np.asarray(y, dtype=float).ravel()
    if A.ndim != 2 or A.shape[1] != 10 or A.shape[0] != len(y) or len(y) == 0:
        raise ValueError(f"A must be N x 10 and y of length N (N > 0), got {A.shape} and {y.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(y))):
        raise ValueError("A and y must be finite")
    norms = np.linalg.norm(A, axis=0)
    scale = np.where(norms > 0, norms, 1.0)
    target = np.linalg.lstsq(A / scale, y, rcond=None)[0] / scale
    target[norms == 0] = 0.0
    fit = nearest_physical(target, A.T @ A, space="phi", prior=prior, **options)
    fit.residual = A @ fit.phi - y
    fit.residual_rms = float(np.sqrt(np.mean(fit.residual**2)))
    return fit
