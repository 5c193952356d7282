"""Physically consistent estimation of one rigid body's ten inertial parameters.

Two coordinate sets describe a body, both in its own frame:

* ``theta = (m, c1, c2, c3, I11, I12, I13, I22, I23, I33)``: mass, mass centre
  from the frame origin, inertia about the mass centre in the order of
  :func:`~framework.urdf.inertia_sharp` (:data:`THETA`);
* ``phi = (1/m, c, I#)``: the regressors' unknowns (:data:`.regressors.PARAMETERS`).

A body is *physical* when its pseudo-inertia ::

    J = [[S, m c], [m c^T, m]],   S = tr(I_O)/2 1 - I_O,   I_O = I + m (|c|^2 1 - c c^T)

is positive definite (``S`` is the second moment of the mass about the frame
origin). By the Schur complement that is ``m > 0`` and
``Sigma = S - m c c^T = tr(I)/2 1 - I`` (the second moment about the mass
centre) positive definite, i.e. ``I`` positive definite with principal moments
obeying the strict triangle inequality. In ``theta`` (and in ``phi``) the
physical bodies form a convex set: ``{m > 0} x R^3 x {I : tr(I)/2 1 - I > 0}``.

The log-Cholesky parametrisation (Rucker and Wensing, "Smooth parameterization
of rigid-body inertia", IEEE RA-L 2022) writes ``J = U U^T`` with ::

    U = e^alpha [[e^d1, s12, s13, t1],
                 [0,    e^d2, s23, t2],
                 [0,    0,    e^d3, t3],
                 [0,    0,    0,    1 ]],   z = (alpha, d1, d2, d3, s12, s23, s13, t1, t2, t3),

so ``m = e^(2 alpha)``, ``c = t`` and ``Sigma = m L L^T`` (``L`` the upper 3x3
block without ``e^alpha``). Every real ``z`` is a physical body and every
physical body has exactly one ``z``: an unconstrained search over ``z`` is a
search over physical bodies. :func:`nearest_physical` uses the same factor
inside IPOPT (CasADi) to find the physical body closest to a target in a given
metric; :func:`physical_least_squares` is the physically consistent solution
of a regressor ``A phi = y``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.linalg

from ..errors import ModelError
from ..urdf import Inertial, check_inertial, inertia_from_sharp, inertia_sharp
from .estimate import combination
from .regressors import PARAMETERS

__all__ = ["THETA", "LOG_CHOLESKY", "PhysicalFit", "is_physical", "log_cholesky", "nearest_physical", "phi_of_theta",
           "physical_least_squares", "pseudo_inertia", "theta_of", "theta_of_log_cholesky", "theta_of_phi",
           "theta_of_pseudo"]

THETA = ("m", "c1", "c2", "c3", "I11", "I12", "I13", "I22", "I23", "I33")
LOG_CHOLESKY = ("alpha", "d1", "d2", "d3", "s12", "s23", "s13", "t1", "t2", "t3")

# the box IPOPT searches in, in the problem's own units (see _units): mass within a factor 1e6 of m0; the
# diagonal of the second moment's Cholesky factor between e^-30 and e^10 times the radius of gyration
_MASS_RANGE = 1e6
_ALPHA_BOUND = 0.5 * math.log(_MASS_RANGE)
_D_BOUNDS = (-30.0, 10.0)
_PULL = 1e-3  # first weight of the undetermined directions' penalty inside IPOPT (scaled metric: largest eigenvalue 1)
_OBJECTIVE_FLOOR = 1e-14  # IPOPT's objective is scaled to 1 at its start, unless smaller than this there
_IPOPT_OPTIONS = {
    "ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "error_on_fail": False,
    "ipopt.tol": 1e-12, "ipopt.acceptable_tol": 1e-9, "ipopt.acceptable_iter": 5,
}
_MAX_ITER = (500, 100)  # IPOPT's iteration cap: the first solve, the proximal steps after it


# --- coordinates ------------------------------------------------------------------------------------------

def _split(theta):
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (10,):
        raise ValueError(f"a body has 10 parameters (m, c, I#), got shape {theta.shape}")
    return theta[0], theta[1:4], inertia_from_sharp(theta[4:10])


def _sigma(inertia: np.ndarray) -> np.ndarray:
    """Second moment of the mass about the mass centre, from the inertia about it."""
    I = 0.5 * (inertia + inertia.T)
    return 0.5 * np.trace(I) * np.eye(3) - I


def theta_of(mass: float, com, inertia) -> np.ndarray:
    """``theta`` of a body's mass, mass centre and 3x3 inertia about the mass centre."""
    return np.array([float(mass), *np.asarray(com, dtype=float), *inertia_sharp(inertia)])


def phi_of_theta(theta) -> np.ndarray:
    """``phi = (1/m, c, I#)`` of ``theta`` (1/m infinite for m = 0)."""
    phi = np.array(theta, dtype=float)
    phi[0] = 1.0 / phi[0] if phi[0] != 0 else np.inf
    return phi


def theta_of_phi(phi) -> np.ndarray:
    """``theta`` of ``phi = (1/m, c, I#)``: the same map (m = 1/(1/m))."""
    return phi_of_theta(phi)


def pseudo_inertia(theta) -> np.ndarray:
    """The 4x4 pseudo-inertia ``J = [[S, m c], [m c^T, m]]`` of ``theta`` (about the frame origin)."""
    m, c, I = _split(theta)
    S = _sigma(I) + m * np.outer(c, c)
    J = np.empty((4, 4))
    J[:3, :3], J[:3, 3], J[3, :3], J[3, 3] = S, m * c, m * c, m
    return J


def theta_of_pseudo(J) -> np.ndarray:
    """``theta`` of a pseudo-inertia (inverse of :func:`pseudo_inertia`; needs ``J[3, 3] != 0``)."""
    J = np.asarray(J, dtype=float)
    J = 0.5 * (J + J.T)
    m = J[3, 3]
    c = J[:3, 3] / m
    sigma = J[:3, :3] - m * np.outer(c, c)
    return theta_of(m, c, np.trace(sigma) * np.eye(3) - sigma)


def is_physical(theta, tol: float = 1e-9) -> bool:
    """Whether ``theta`` is a physical body: finite, ``m > 0`` and every principal second moment about
    the mass centre above ``tol`` times their sum (``tol = 0``: the pseudo-inertia is positive definite)."""
    theta = np.asarray(theta, dtype=float)
    if theta.shape != (10,) or not np.all(np.isfinite(theta)) or not theta[0] > 0:
        return False
    values = np.linalg.eigvalsh(_sigma(inertia_from_sharp(theta[4:10])))
    return bool(values.min() > tol * max(values.sum(), 0.0) and values.sum() > 0)


def _upper_cholesky(P: np.ndarray) -> np.ndarray:
    """Upper-triangular ``L`` with positive diagonal and ``L L^T = P`` (raises LinAlgError if P is not PD)."""
    E = np.eye(3)[::-1]
    return E @ np.linalg.cholesky(E @ P @ E) @ E


def _factor(theta, margin: float):
    """``(m, c, L)`` with ``Sigma = L L^T + margin tr(L L^T) 1`` (``L`` upper triangular, positive diagonal)."""
    m, c, I = _split(theta)
    if not (np.isfinite(m) and m > 0 and np.all(np.isfinite(c)) and np.all(np.isfinite(I))):
        raise ValueError(f"not a physical body (mass {m}, or parameters not finite)")
    sigma = _sigma(I)
    try:
        L = _upper_cholesky(sigma - margin * np.trace(sigma) / (1.0 + 3.0 * margin) * np.eye(3))
    except np.linalg.LinAlgError:
        raise ValueError(f"not a physical body: second moments about the mass centre "
                         f"{np.linalg.eigvalsh(sigma).round(12).tolist()}"
                         + (f" (margin {margin:g} of their sum)" if margin else "")) from None
    return m, c, L


def _body_of_factor(m, c, a, s12, s23, s13, margin, symbolic):
    """``theta`` of mass ``m``, mass centre ``c`` and ``Sigma = L L^T + margin tr(L L^T) 1`` with
    ``L = [[a1, s12, s13], [0, a2, s23], [0, 0, a3]]``; NumPy or CasADi alike."""
    P11 = a[0] * a[0] + s12 * s12 + s13 * s13
    P22 = a[1] * a[1] + s23 * s23
    P33 = a[2] * a[2]
    P12, P13, P23 = s12 * a[1] + s13 * s23, s13 * a[2], s23 * a[2]
    shift = margin * (P11 + P22 + P33)
    Q11, Q22, Q33 = P11 + shift, P22 + shift, P33 + shift
    # I = tr(Sigma) 1 - Sigma
    entries = [m, c[0], c[1], c[2], Q22 + Q33, -P12, -P13, Q11 + Q33, -P23, Q11 + Q22]
    return ca.vertcat(*entries) if symbolic else np.array(entries, dtype=float)


def _prepare(z):
    symbolic = isinstance(z, (ca.SX, ca.MX, ca.DM))
    if not symbolic:
        z = np.asarray(z, dtype=float)
        if z.shape != (10,):
            raise ValueError(f"log-Cholesky coordinates have 10 entries, got shape {z.shape}")
    return z, symbolic, (ca.exp if symbolic else np.exp)


def log_cholesky(theta, margin: float = 0.0) -> np.ndarray:
    """The log-Cholesky coordinates ``z`` (:data:`LOG_CHOLESKY`) of a physical body.

    With ``margin > 0`` the coordinates are those of the map with that margin (see
    :func:`theta_of_log_cholesky`); the body must then lie inside it. Raises ``ValueError`` for a
    body that is not physical (or not inside the margin)."""
    m, c, L = _factor(theta, margin)
    root = math.sqrt(m)  # Rucker and Wensing factor e^alpha = sqrt(m) out of L
    return np.array([0.5 * math.log(m), *np.log(np.diag(L) / root), L[0, 1] / root, L[1, 2] / root,
                     L[0, 2] / root, *c])


def theta_of_log_cholesky(z, margin=0.0):
    """``theta`` of log-Cholesky coordinates ``z``: always a physical body.

    Works on NumPy arrays (returns an array) and on CasADi ``SX``/``MX``/``DM`` column vectors
    (returns a 10x1 expression), so it can sit inside an NLP. With ``margin = eps > 0`` the second
    moment about the mass centre is ``Sigma = m (L L^T + eps tr(L L^T) 1)``: every principal second
    moment is then at least about ``eps`` times their sum (a body strictly inside the physical set).
    """
    z, symbolic, exp = _prepare(z)
    root = exp(z[0])
    a = [exp(z[0] + z[1]), exp(z[0] + z[2]), exp(z[0] + z[3])]
    return _body_of_factor(root * root, z[7:10], a, root * z[4], root * z[5], root * z[6], margin, symbolic)


# The solver's coordinates: the same Cholesky factor U of J, with its entries taken as they are
# (w = (log U44, log U11, log U22, log U33, U12, U23, U13, c)) instead of with e^alpha factored out.
# Then m depends on w0 alone, c on w7..9 alone and I on w1..6 alone, which suits objectives in theta
# or phi (the physical set is a product there): no valley where alpha and d trade off.

def _solver_coordinates(theta, margin: float) -> np.ndarray:
    m, c, L = _factor(theta, margin)
    return np.array([0.5 * math.log(m), *np.log(np.diag(L)), L[0, 1], L[1, 2], L[0, 2], *c])


def _theta_of_solver_coordinates(w, margin=0.0):
    w, symbolic, exp = _prepare(w)
    root = exp(w[0])
    return _body_of_factor(root * root, w[7:10], [exp(w[1]), exp(w[2]), exp(w[3])], w[4], w[5], w[6], margin,
                           symbolic)


# --- nearest physical body ---------------------------------------------------------------------------------

@dataclass
class PhysicalFit:
    """A physically consistent estimate (always physical and finite).

    * ``theta``, ``phi``: the same body in both layouts (``mass``, ``com``, ``inertia`` for short);
    * ``active``: the physical constraint changed the answer: the unconstrained minimiser (with the
      undetermined directions taken from the prior) is not physical;
    * ``undetermined``: the parameter combinations the metric leaves free, in the names of the
      problem's space and with coefficients in its scaled units (``scales``); the estimate took
      them from the prior, not from data;
    * ``message``: all of that in words, and any solver trouble;
    * ``status``: IPOPT's return status (of its last accepted solve), or why none was needed;
    * ``objective``: ``(v - target)^T metric (v - target)`` at the estimate, in the caller's units;
    * ``space``, ``start`` (the body IPOPT started from, theta; None without a solve), ``iterations``,
      ``scales`` (the units: mass ``m0``, mass-centre length, radius of gyration);
    * ``residual`` (``A phi - y``) and ``residual_rms``: :func:`physical_least_squares` only.
    """

    theta: np.ndarray
    phi: np.ndarray
    active: bool
    undetermined: list[str]
    message: str
    status: str
    objective: float
    space: str = "theta"
    start: np.ndarray | None = None
    iterations: int = 0
    residual: np.ndarray | None = None
    residual_rms: float | None = None
    scales: dict = field(default_factory=dict)

    @property
    def mass(self) -> float:
        return float(self.theta[0])

    @property
    def com(self) -> np.ndarray:
        return self.theta[1:4].copy()

    @property
    def inertia(self) -> np.ndarray:
        return inertia_from_sharp(self.theta[4:10])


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


def _units(target, prior, space):
    """The body's own scales, from the target (else the prior): mass ``m0``, the mass centre's length ``lc``
    and the inertia's radius of gyration ``li``; and the factors ``theta = unit_theta * theta'`` and
    ``v = unit * v'`` that make every scaled parameter of order one. (The physical set is a product in
    theta, so scaling m, c and I apart keeps it the same.)"""
    def first(values):
        return next((x for x in values if x is not None and np.isfinite(x) and x > 0), None)

    candidates = [x for x in (target, prior) if x is not None]
    m0 = first([abs(x[0]) if space == "theta" else (1.0 / abs(x[0]) if x[0] != 0 else None)
                for x in candidates]) or 1.0
    li = first([math.sqrt(np.linalg.norm(inertia_from_sharp(x[4:10])) / m0) for x in candidates])
    lc = first([float(np.linalg.norm(x[1:4])) for x in candidates])
    li = li or (lc or 1.0) * 1e-2
    lc = max(lc or 0.0, li)
    unit_theta = np.array([m0, lc, lc, lc] + [m0 * li**2] * 6)
    unit = unit_theta.copy() if space == "theta" else np.array([1 / m0, *unit_theta[1:]])
    return m0, (lc, li), unit_theta, unit


def _neighbour(t, margin):
    """A physical body near the scaled target ``t`` (either space): ``m'`` (or ``1/m'``) clipped at 1e-3,
    the inertia projected as ``tracking.physical_inertia`` does (the second moment's eigenvalues clipped at
    a small floor, here above the margin)."""
    start = np.array(t, dtype=float)
    start[0] = max(start[0], 1e-3)
    values, vectors = np.linalg.eigh(_sigma(inertia_from_sharp(start[4:10])))
    if values.max() > 0:
        sigma = vectors @ np.diag(np.maximum(values, max(1e-6, 10 * margin) * values.max())) @ vectors.T
    else:  # nothing to keep: a small isotropic body
        sigma = 1e-2 * (1.0 + start[1:4] @ start[1:4]) * np.eye(3)
    start[4:10] = inertia_sharp(np.trace(sigma) * np.eye(3) - sigma)
    return start


def combinations(free: np.ndarray, names) -> list[str]:
    """The undetermined subspace (orthonormal columns ``free``) as readable combinations, largest terms
    first, in a basis as close to single parameters as it allows (reduced echelon form on pivot rows chosen
    by a pivoted QR): two parameters the data never see are listed apart, not as two mixtures."""
    if not free.shape[1]:
        return []
    pivots = scipy.linalg.qr(free.T, pivoting=True)[2][: free.shape[1]]
    basis = free @ np.linalg.inv(free[pivots, :])
    return [combination(v, names) for v in basis.T]


def _why_not_physical(theta) -> str:
    m, c, I = theta[0], theta[1:4], inertia_from_sharp(theta[4:10])
    if not m > 0:
        return f"mass {m:.6g} is not positive"
    try:
        check_inertial(Inertial(m, c, I), "body")
    except ModelError as exc:
        return str(exc).removeprefix("body: ")
    return "a principal second moment about the mass centre is within the margin of zero"


def _inside(theta, margin) -> bool:
    """Whether ``theta`` (scaled) is finite and strictly inside the physical set shrunk by ``margin``."""
    if not np.all(np.isfinite(theta)):
        return False
    try:
        _factor(theta, margin)
        return True
    except ValueError:
        return False


def nearest_physical(target, metric, space: str = "theta", prior=None, margin: float = 1e-6,
                     rank_rtol: float = 1e-12, regularization: float = 1e-9) -> PhysicalFit:
    """The physical body whose ``v(theta)`` is nearest ``target`` in ``metric``.

    Minimises ``(v(theta) - target)^T metric (v(theta) - target)`` over physical ``theta``, where
    ``v(theta)`` is ``theta`` (``space="theta"``) or ``phi = (1/m, c, I#)`` (``space="phi"``).

    Scaling: the problem is solved in the body's own units, so that every scaled parameter is of
    order one: mass ``m0 = |m|``, inertia ``m0 li^2 = |I|_F`` and mass-centre length
    ``lc = max(|c|, li)``, all from the target (else the prior; ``fit.scales``). The scaled metric
    is normalised to largest eigenvalue 1, and IPOPT's objective to 1 at its start (its tolerances
    are then relative).

    Rank: ``metric`` (10x10, symmetric positive semi-definite) may be rank-deficient. Eigenvectors of
    the scaled metric with eigenvalue at most ``rank_rtol`` are *undetermined* (listed in the fit);
    a penalty ``eps |N (v - anchor)|^2`` on them alone (``N`` their projector) takes them from
    ``prior`` (a physical body in the same space as ``target``; default: the physical neighbour of
    the target): first with weight 1e-3 towards the prior, then with weights falling by decades to
    ``regularization`` towards the last estimate, so that the determined parameters end unbiased
    and the undetermined ones move from the prior only as far as the constraint needs.

    Solve: the unconstrained minimiser (target on the determined directions, prior on the others) is
    returned as it is when it is physical (``active`` False). Otherwise IPOPT searches the
    log-Cholesky factor of the pseudo-inertia (unconstrained but for a box keeping the mass within
    1e6 of ``m0``), started from the better of the prior and a physical neighbour of the target.
    ``margin`` keeps every principal second moment about the mass centre above about ``margin``
    times their sum, so the estimate is strictly physical (the optimum may lie on the boundary).
    The result is always physical and finite; should IPOPT fail, it is the start point, and
    ``message`` says so.
    """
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
    metric = 0.5 * (metric + metric.T)
    names = THETA if space == "theta" else PARAMETERS
    to_theta = (lambda v: np.array(v, dtype=float)) if space == "theta" else theta_of_phi
    if prior is not None:
        prior = np.asarray(prior, dtype=float)
        if prior.shape != (10,) or not is_physical(to_theta(prior), 0.0):
            raise ValueError(f"prior must be a physical body in the {space} layout ({', '.join(names)})")
    m0, (lc, li), unit_theta, unit = _units(target, prior, space)

    # the scaled metric and the directions it leaves undetermined
    M = unit[:, None] * metric * unit[None, :]
    values, vectors = np.linalg.eigh(M)
    top = max(values.max(), 0.0)
    if values.min() < -1e-9 * max(top, np.abs(values).max()):
        raise ValueError(f"metric is not positive semi-definite (eigenvalues {values.min():.3g} .. {values.max():.3g})")
    if top > 0:
        M, values = M / top, values / top
    else:  # a zero metric: nothing is determined
        M, values = np.zeros((10, 10)), np.zeros(10)
    null = values <= rank_rtol
    free = vectors[:, null]
    undetermined = combinations(free, names)
    eps = max(regularization, 100.0 * values[null].max(initial=0.0))

    # the unconstrained minimiser: (M + eps N)(v - t) = eps N (p - t), solved on the eigenvectors
    t = target / unit
    neighbour = _neighbour(t, margin)
    p = neighbour if prior is None else prior / unit
    with np.errstate(divide="ignore", invalid="ignore"):
        v_free = t + free @ (eps / (values[null] + eps) * (free.T @ (p - t)))
        inside = _inside(to_theta(v_free), margin)

    note = ""
    if inside:
        best, start, status, iterations = v_free, None, "not needed: the unconstrained minimiser is physical", 0
    else:
        best, start, status, iterations, note = _search(space, t, M, p, free @ free.T, eps, margin,
                                                        [neighbour] + ([p] if prior is not None else []))
    theta = unit_theta * to_theta(best)
    if not _certified(theta):  # not seen: kept so that the promise holds regardless
        fallback = start if start is not None else neighbour
        theta = unit_theta * to_theta(fallback)
        note += " The solver's point is not physical to working precision; the estimate is the start point."
    v = theta if space == "theta" else phi_of_theta(theta)
    value = float((v - target) @ metric @ (v - target))

    if inside:
        message = "The unconstrained minimiser is a physical body; it is the estimate."
    else:
        why = (f"1/m = {unit[0] * v_free[0]:.6g} is not positive"
               if space == "phi" and not v_free[0] > 0 else _why_not_physical(unit_theta * to_theta(v_free)))
        message = (f"The unconstrained minimiser is not a physical body ({why}); the estimate is the nearest "
                   f"physical body in the metric (objective {value:.6g}).")
    if undetermined:
        message += (f" The data do not determine {len(undetermined)} parameter combination(s) (scaled metric "
                    f"eigenvalue <= {rank_rtol:g} of the largest): {'; '.join(undetermined)}. The physical "
                    "estimate chose them from the prior, not from the data"
                    + ("." if inside else " (moved only as far as the physical constraint required)."))
        away = float(np.linalg.norm(free.T @ (v / unit - p)))
        if away > 1.0:
            message += (f" To be physical the estimate had to move them far from the prior ({away:.3g} in units "
                        "of the body's mass and size): the data and the physical constraint conflict there.")
    if not inside and abs(math.log(theta[0] / m0)) > 0.999 * math.log(_MASS_RANGE):
        message += (f" The fit drives the mass to {'infinity' if theta[0] > m0 else 'zero'}; it is held at the "
                    f"bound {theta[0]:.3g} kg ({_MASS_RANGE:g} times from the scale {m0:.3g} kg): the data or the "
                    "target contradict a physical body there.")
    return PhysicalFit(theta=theta, phi=phi_of_theta(theta), active=not inside, undetermined=undetermined,
                       message=message + note, status=status, objective=value, space=space,
                       start=None if start is None else unit_theta * to_theta(start), iterations=iterations,
                       scales={"mass": m0, "com": lc, "gyration": li})


def _search(space, t, M, p, N, eps, margin, starts):
    """IPOPT on the scaled problem from the best of ``starts`` (physical, scaled, in the space's layout).

    Without undetermined directions: one solve. With them (projector ``N``) a weak penalty alone
    leaves IPOPT creeping along the nearly flat undetermined directions, and a strong one biases the
    determined parameters wherever the constraint binds. So the penalty starts at ``_PULL`` towards
    the prior and falls by decades to ``eps``, each solve warm-started and anchored at the last
    estimate (proximal steps): the anchor's pull fades as the estimate settles, which removes the
    bias. Returns ``(best, start, status, iterations, note)``; ``best`` is the start when IPOPT
    fails."""
    to_theta = (lambda v: v) if space == "theta" else theta_of_phi
    to_space = (lambda v: v) if space == "theta" else phi_of_theta
    lbx = np.array([-_ALPHA_BOUND] + [_D_BOUNDS[0]] * 3 + [-np.inf] * 6)
    ubx = np.array([_ALPHA_BOUND] + [_D_BOUNDS[1]] * 3 + [np.inf] * 6)
    top = max(_PULL, eps)
    weights = [top * 0.1**k for k in range(round(math.log10(top / eps)) + 1)] if N.any() else [0.0]

    def params(anchor, weight, scale=1.0):
        return np.concatenate([t, M.ravel(order="F"), anchor, (weight * N).ravel(order="F"), [margin, scale]])

    f = _solver(space, _MAX_ITER[0])[1]
    candidates = []
    for start in starts:
        if not _inside(to_theta(start), margin):  # a prior on the margin's edge
            continue
        w0 = np.clip(_solver_coordinates(to_theta(start), margin), lbx, ubx)
        candidates.append((float(f(w0, params(p, weights[0]))), w0, to_space(_theta_of_solver_coordinates(w0, margin))))
    f0, w, start = min(candidates, key=lambda c: c[0])
    scale = 1.0 / max(f0, _OBJECTIVE_FLOOR)  # IPOPT starts at objective 1: its tolerances are relative
    anchor, status, iterations, accepted, trouble = p, "", 0, 0, ""
    for k, weight in enumerate(weights):
        solver = _solver(space, _MAX_ITER[min(k, 1)])[0]
        q = params(anchor, weight, scale)
        solution = solver(x0=w, p=q, lbx=lbx, ubx=ubx)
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
        estimate = to_space(_theta_of_solver_coordinates(w, margin))
        settled = np.abs(estimate - anchor).max() <= 1e-12 * max(1.0, np.abs(estimate).max())
        anchor = estimate
        if k and settled:
            break
    if not accepted:
        return start, start, trouble, iterations, (f" IPOPT failed ({trouble}); the estimate is the start point, "
                                                    "not an optimum.")
    note = "" if not trouble else (f" IPOPT did not converge everywhere ({trouble}); its best iterate, better than "
                                   "the start, is the estimate.")
    return anchor, start, status, iterations, note


def _certified(theta) -> bool:
    """Physical by both tests: :func:`is_physical` and the robot model's :func:`check_inertial`."""
    if not is_physical(theta):
        return False
    try:
        check_inertial(Inertial(theta[0], theta[1:4], inertia_from_sharp(theta[4:10])), "estimate")
    except ModelError:
        return False
    return True


def physical_least_squares(A, y, prior=None, **options) -> PhysicalFit:
    """The physically consistent least-squares solution of the regressor ``A phi = y``.

    ``A`` is ``N x 10`` in ``phi = (1/m, c, I#)`` coordinates. The target is the minimum-norm
    least-squares solution (columns scaled to unit norm first; zero columns give zero), the metric
    ``A^T A``: ``|A phi - y|^2`` is the target's residual plus the metric distance, so the result
    is the physical body that fits the data best. A rank-deficient ``A`` is handled as in
    :func:`nearest_physical` (``prior``, in ``phi`` coordinates, supplies what the data leave
    free). ``options`` go to :func:`nearest_physical`. The fit carries ``residual = A phi - y``.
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
    fit.message += f" Residual RMS {fit.residual_rms:.6g}."
    return fit
