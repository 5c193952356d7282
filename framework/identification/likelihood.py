"""The measurement model of a trial, its Fisher information, the Cramér-Rao bound and the
maximum-likelihood (output-error) estimate.

During a trial the joints follow their commanded motion and the base floats
with zero total momentum. The base's velocities and accelerations, expressed
in the base frame, are then functions of the joint motion and the unknown
body's parameters alone (no integration is needed)::

    ^B ν_B = -H_b(q)^-1 H_bm(q) q̇          (zero momentum)
    ^B ν̇_B = the base acceleration of the prescribed-motion dynamics

so each sample of the base sensors is ``y_i = h(q_i, q̇_i, q̈_i; θ) + e_i`` with
``θ = (m, c, I#)`` the unknown body's mass, mass centre and inertia about it
(its frame), and ``e_i`` the sensors' zero-mean Gaussian noise. CasADi builds
``h`` and ``∂h/∂θ`` once per robot structure; both are compiled and evaluated
in chunks of samples.

With the joint motion known (it is commanded; the joint sensors then carry no
information about θ) the Fisher information of a set of samples is
``F = Σ_i J_i^T Σ^-1 J_i`` with ``J_i = ∂h/∂θ``, and no unbiased estimator has a
covariance below ``F^-1`` (the Cramér-Rao bound). The maximum-likelihood
estimate minimises ``Σ_i |Σ^-1/2 (y_i - h_i(θ))|²`` (Gauss-Newton with a
Levenberg-Marquardt safeguard): "the parameters that make the modelled base
motion match the measured one". The *MC data* are the base velocities
(``v_B``, ``w_B``); the *EM data* add the accelerometers (``a_B``, ``alpha_B``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
from scipy.linalg import solve_triangular

from .. import dynamics as dyn
from ..compiled import compile_function
from ..errors import IdentificationError
from ..inertia import PARAMETER_NAMES as THETA  # θ: mass, mass centre, inertia (sharp)
from ..inertia import from_sharp, is_physical, phi_of_theta, theta_of, theta_of_phi
from ..model import Robot, _structure_key
from ..spatial import rigid_inertia_inverse
from .data import IdentificationData, check_link
from .physical import PhysicalFit, combinations, nearest_physical

__all__ = ["THETA", "CHANNELS", "DATA", "SignalModel", "TrialGrid", "Bound", "Fit", "build_signals", "base_motion",
           "predict", "scales", "weights", "fisher_information", "bound_of", "cramer_rao", "cost", "grids_of",
           "measured_signals", "maximum_likelihood", "physical_maximum_likelihood", "theta_of", "phi_of_theta",
           "theta_of_phi", "chebyshev_nodes", "interpolation_matrix"]

CHANNELS = ("v_B", "w_B", "a_B", "alpha_B")  # the model's outputs, three components each, base frame
DATA = {"MC": ("v_B", "w_B"), "EM": ("v_B", "w_B", "a_B", "alpha_B")}  # what each method's sensors give
CHUNK = 256  # samples per call of the compiled, mapped model

_CACHE: dict[tuple, ca.Function] = {}


def base_motion(desc, joints, p):
    """Symbolic zero-momentum base motion for joint motion ``joints = [q, q̇, q̈]`` and parameters ``p``
    (base at Σ_I's origin, aligned with it): ``(twist (v_B, w_B), rate (dv_B, dw_B), joint torques)``."""
    nb, n = len(desc.bodies), len(desc.bodies) - 1
    q, qd, qdd = joints[:n], joints[n : 2 * n], joints[2 * n :]
    origin = ca.vertcat(ca.SX.zeros(3), ca.DM([0, 0, 0, 1]), q)

    # zero momentum: the base twist (at the base origin = O) that cancels the joints' momentum
    still = dyn.build_tree(desc, ca.vertcat(origin, ca.SX.zeros(6), qd), p)
    h_joints = sum(still.M[i] @ still.V[i] for i in range(nb))
    m_tot, com_tot, I_tot = dyn.system_inertia(still)
    twist = -rigid_inertia_inverse(m_tot, com_tot, I_tot) @ h_joints  # with r_B = 0: (v_B, w_B)

    # the base acceleration under the prescribed joint acceleration (no external wrench)
    x = ca.vertcat(origin, twist, qd)
    tree = dyn.build_tree(desc, x, p)
    Fc_bias, tau_bias = dyn.rnea(tree, qd, ca.SX.zeros(6), qdd)
    m_tot, com_tot, I_tot = dyn.system_inertia(tree)
    A0 = -rigid_inertia_inverse(m_tot, com_tot, I_tot) @ Fc_bias[0]
    _, B, _ = dyn.crba(tree)
    return twist, dyn.base_coordinates_rate(x, n, A0), tau_bias + B.T @ A0


def signal_expressions(desc, unknown: int) -> tuple[ca.SX, ca.SX, ca.SX, ca.SX]:
    """The symbols ``joints`` (3n: ``[q, q̇, q̈]``), ``theta`` (10) and ``params`` (the robot's parameter
    vector; the unknown body's slice is replaced by ``theta``), and the base signals ``y`` (12) they give.
    The base is put at Σ_I's origin, aligned with it, so Σ_I is the base frame at that instant."""
    nb, n = len(desc.bodies), len(desc.bodies) - 1
    joints = ca.SX.sym("joints", 3 * n)
    theta = ca.SX.sym("theta", dyn.PARAMS_PER_BODY)
    params = ca.SX.sym("params", dyn.PARAMS_PER_BODY * nb)
    u = dyn.PARAMS_PER_BODY * unknown
    p = ca.vertcat(params[:u], theta, params[u + dyn.PARAMS_PER_BODY :])
    twist, rate, _ = base_motion(desc, joints, p)
    return joints, theta, params, ca.vertcat(twist, rate)


def build_signals(desc, unknown: int) -> ca.Function:
    """``(joints (3n), theta (10), params) -> (y (12), dy/dtheta (12 x 10))`` for one sample
    (:func:`signal_expressions`)."""
    joints, theta, params, y = signal_expressions(desc, unknown)
    return ca.Function("base_signals", [joints, theta, params], [y, ca.jacobian(y, theta)],
                       ["joints", "theta", "params"], ["y", "dy_dtheta"], {"cse": True})


class SignalModel:
    """The base signals of ``robot`` as functions of the joint motion and the parameters θ of
    the body carrying ``link`` (the other bodies' parameters are those of ``robot``)."""

    def __init__(self, robot: Robot, link: str):
        desc = robot.description
        if link not in desc.frames:
            raise IdentificationError(f"{robot.name}: no link named {link!r} (links: {', '.join(desc.frames)})")
        self.robot, self.link, self.body = robot, link, desc.frames[link].body
        if self.body == 0:
            raise IdentificationError(f"{robot.name}: the unknown body cannot be the base ({link!r})")
        key = (_structure_key(desc, robot.hand), self.body)
        if key not in _CACHE:
            _CACHE[key] = compile_function(build_signals(desc, self.body).map(CHUNK), "likelihood")
        self._mapped = _CACHE[key]
        self.n = robot.n

    def __call__(self, joints: np.ndarray, theta) -> tuple[np.ndarray, np.ndarray]:
        """``(y (N, 12), J (N, 12, 10))`` at joint rows ``(N, 3n)`` ([q, q̇, q̈]) and parameters θ."""
        joints = np.atleast_2d(np.asarray(joints, dtype=float))
        theta = np.asarray(theta, dtype=float)
        if joints.shape[1] != 3 * self.n or theta.shape != (10,):
            raise IdentificationError(f"the signal model needs joint rows of {3 * self.n} values and 10 parameters")
        N = len(joints)
        blocks = -(-N // CHUNK)
        pad = np.zeros((blocks * CHUNK, 3 * self.n))
        pad[:N] = joints
        ys, Js = [], []
        for b in range(blocks):
            y, J = self._mapped(pad[b * CHUNK : (b + 1) * CHUNK].T, theta, self.robot.params)
            ys.append(y.full().T)
            Js.append(J.full().reshape(12, CHUNK, 10).transpose(1, 0, 2))
        y, J = np.concatenate(ys)[:N], np.concatenate(Js)[:N]
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(J))):
            raise IdentificationError(f"the base-signal model is not finite at theta = {np.round(theta, 4).tolist()}")
        return y, J


def chebyshev_nodes(t0: float, t1: float, count: int) -> np.ndarray:
    """Chebyshev points of the first kind on [t0, t1], increasing."""
    k = np.arange(count)
    return t0 + 0.5 * (t1 - t0) * (1 - np.cos((2 * k + 1) * np.pi / (2 * count)))


def interpolation_matrix(nodes: np.ndarray, t: np.ndarray) -> np.ndarray:
    """E (len(t), len(nodes)) with ``E @ f(nodes)`` the polynomial interpolant of f at ``t``
    (barycentric formula for Chebyshev points of the first kind)."""
    M = len(nodes)
    if np.any(np.diff(nodes) <= 0):
        raise ValueError("interpolation_matrix needs the Chebyshev nodes in increasing order (chebyshev_nodes)")
    k = np.arange(M)
    w = (-1.0) ** k * np.sin((2 * k + 1) * np.pi / (2 * M))  # barycentric weights (their common sign cancels)
    diff = np.asarray(t, dtype=float)[:, None] - nodes[None, :]
    exact = diff == 0
    diff[exact] = 1.0
    E = w / diff
    E /= E.sum(axis=1, keepdims=True)
    rows = exact.any(axis=1)
    E[rows] = exact[rows].astype(float)
    return E


@dataclass
class TrialGrid:
    """One trial as the likelihood sees it: the record instants, and the commanded joint motion at
    Chebyshev nodes from which the model's signals are interpolated to every record instant.

    The base signals are analytic in time over a smooth joint motion, so a few dozen nodes
    reproduce them at every one of a thousand samples to round-off (tested); the Fisher
    information and the likelihood are nevertheless sums over every record instant.
    """

    t: np.ndarray  # (N,) record instants
    nodes: np.ndarray  # (M,)
    joints: np.ndarray  # (M, 3n): [q, q̇, q̈] at the nodes
    E: np.ndarray  # (N, M)

    def __post_init__(self):
        # sums over the record instants reduce to the nodes: Σ_i (E u)_i (E v)_i = u^T G v with
        # G = E^T E = L L^T, so a residual at every instant is measured by L^T (node values)
        if 2 * len(self.nodes) > len(self.t):
            raise IdentificationError(f"{len(self.nodes)} interpolation nodes for a record of {len(self.t)} samples: "
                                      "the record is too short or the motion too rich for its sample rate")
        try:
            self.L = np.linalg.cholesky(self.E.T @ self.E)
        except np.linalg.LinAlgError:
            raise IdentificationError(f"the interpolation from {len(self.nodes)} nodes to the {len(self.t)} record "
                                      "instants is singular") from None

    def project(self, y: np.ndarray) -> tuple[np.ndarray, float]:
        """Weighted data at every instant ``y (N, 12)`` -> ``(c (M, 12), rest)`` with
        ``Σ_i |y_i - (E u)_i|² = |c - L^T u|² + rest`` for any node values ``u``."""
        c = solve_triangular(self.L, self.E.T @ y, lower=True)
        return c, float(np.sum(y * y) - np.sum(c * c))

    @classmethod
    def of(cls, motion, t: np.ndarray, nodes: int = 40) -> "TrialGrid":
        """From a joint motion ``motion(t) -> (q, q̇, q̈)`` and the record instants."""
        t = np.asarray(t, dtype=float)
        tau = chebyshev_nodes(t[0], t[-1], nodes)
        joints = np.array([np.concatenate(motion(s)) for s in tau])
        return cls(t, tau, joints, interpolation_matrix(tau, t))

    @property
    def samples(self) -> int:
        return len(self.t)


def predict(model: SignalModel, grids, theta) -> list[tuple[np.ndarray, np.ndarray]]:
    """The model's signals at each grid's nodes, ``(y (M, 12), J (M, 12, 10))`` per grid (one call)."""
    y, J = model(np.vstack([g.joints for g in grids]), theta)
    cuts = np.cumsum([len(g.nodes) for g in grids])[:-1]
    return list(zip(np.split(y, cuts), np.split(J, cuts)))


def scales(theta_true) -> np.ndarray:
    """What an error is a percentage of: each parameter's true value, or for a parameter whose true
    value is zero, the distance from the frame origin to the mass centre (a) or the largest principal
    moment (I). A value smaller than a thousandth of its group's scale (the distance, or the radius of
    gyration when the mass centre is at the origin; the largest moment) counts as zero, so that
    percentages of near-zero entries do not explode."""
    theta_true = np.asarray(theta_true, dtype=float)
    if not (np.all(np.isfinite(theta_true)) and theta_true[0] != 0):
        raise IdentificationError(f"cannot express errors in percent of {np.round(theta_true, 4).tolist()}")
    moment = float(np.abs(np.linalg.eigvalsh(from_sharp(theta_true[4:10]))).max())
    dist = float(np.linalg.norm(theta_true[1:4])) or np.sqrt(moment / abs(theta_true[0]))
    if not (dist > 0 and moment > 0):
        raise IdentificationError("cannot express errors in percent: the body has no offset and no inertia")
    group = np.array([abs(theta_true[0]), *[dist] * 3, *[moment] * 6])
    out = np.abs(theta_true)
    return np.where(out >= 1e-3 * group, out, group)


def weights(sigma: dict, channels) -> np.ndarray:
    """The 12 inverse standard deviations of the model's outputs; channels not used get 0."""
    w = np.zeros(12)
    for k, name in enumerate(CHANNELS):
        if name in channels:
            s = float(sigma.get(name, 0.0))
            if not s > 0:
                raise IdentificationError(f"channel {name!r} is used but its noise sigma is {s}: "
                                          "the likelihood needs a positive standard deviation")
            w[3 * k : 3 * k + 3] = 1.0 / s
    return w


@dataclass
class Bound:
    """The Cramér-Rao bound of a design: standard deviations of θ, and what the data cannot determine."""

    std: np.ndarray  # (10,) NaN where undetermined
    percent: np.ndarray  # std as percent of :func:`scales`
    covariance: np.ndarray
    fisher: np.ndarray
    rank: int
    determined: dict[str, bool]
    samples: int
    undetermined: list[str] = field(default_factory=list)

    def table_row(self) -> dict:
        return {name: (None if np.isnan(v) else float(v)) for name, v in zip(THETA, self.percent)}


def _weighted(J: np.ndarray, w: np.ndarray) -> np.ndarray:
    return J * w[None, :, None]


def _at_instants(grid: TrialGrid, values: np.ndarray) -> np.ndarray:
    """Node values ``(M, ...)`` -> ``L^T values``: what sums over every record instant see of them."""
    return (grid.L.T @ values.reshape(len(values), -1)).reshape(values.shape)


def fisher_information(model: SignalModel, grids, theta, w: np.ndarray) -> np.ndarray:
    """``Σ_i J_i^T W J_i`` over every record instant of every trial, ``w`` the 12 inverse sigmas."""
    F = np.zeros((10, 10))
    for grid, (_, J) in zip(grids, predict(model, grids, theta)):
        LJ = _at_instants(grid, _weighted(J, w))
        F += np.einsum("jak,jal->kl", LJ, LJ)
    return F


def bound_of(F: np.ndarray, theta_true, samples: int, rank_rtol: float = 1e-9) -> Bound:
    """The Cramér-Rao bound from a Fisher information; a rank-deficient one leaves the parameters
    along its null space undetermined (their bound is infinite: reported as NaN)."""
    scale = scales(theta_true)
    cov, rank, null = _inverse(F, scale, rank_rtol)
    determined = {name: bool(np.linalg.norm(null[k]) < 1e-6) for k, name in enumerate(THETA)}
    std = np.sqrt(np.diag(cov))
    std[~np.array(list(determined.values()))] = np.nan
    return Bound(std, 100 * std / scale, cov, F, rank, determined, samples, combinations(null, THETA))


def _inverse(F: np.ndarray, scale: np.ndarray, rank_rtol: float):
    """Pseudo-inverse of an information matrix in scaled coordinates: (covariance, rank, null space)."""
    values, vectors = np.linalg.eigh(F * np.outer(scale, scale))
    keep = values > rank_rtol * max(values.max(), 0.0)
    cov = ((vectors[:, keep] / values[keep]) @ vectors[:, keep].T) * np.outer(scale, scale)
    return cov, int(keep.sum()), vectors[:, ~keep]


def cramer_rao(model: SignalModel, grids, theta, sigma: dict, channels, rank_rtol: float = 1e-9) -> Bound:
    """The bound of the trials ``grids`` (each sensed at every record instant) at the parameters θ."""
    F = fisher_information(model, grids, theta, weights(sigma, channels))
    return bound_of(F, theta, sum(g.samples for g in grids), rank_rtol)


#: what a maximum-likelihood fit's ``status`` says
STATUSES = {
    "converged": "the undamped (projected) step's Newton decrement is below the tolerance",
    "step_failed": "the constrained step failed (the nearest physical body could not be found)",
    "stalled": "no step lowers the cost any more (see the fit's decrement)",
    "max_iterations": "not converged within the iterations allowed (see the fit's decrement)",
}


@dataclass
class Fit:
    """A maximum-likelihood estimate: ``status`` is a key of :data:`STATUSES`, ``decrement`` the last Newton
    decrement; ``projection`` (:func:`physical_maximum_likelihood`) the last step's nearest physical body,
    whose ``undetermined`` and ``flags`` say what came from the prior rather than the data."""

    theta: np.ndarray
    covariance: np.ndarray  # inverse Fisher information at the estimate
    cost: float  # Σ |Σ^-1/2 residual|² at the estimate
    iterations: int
    converged: bool
    rank: int
    status: str = "converged"
    decrement: float = float("nan")
    projection: PhysicalFit | None = None


def measured_signals(data: IdentificationData) -> list[np.ndarray]:
    """Per trial, the record's base signals ``(N, 12)`` (layout :data:`CHANNELS`; a channel the record lacks
    is NaN, fine where it is not used)."""
    out = []
    for rec in data.records:
        missing = np.full((len(rec.t), 3), np.nan)
        out.append(np.hstack([rec.signals.get(c, missing) for c in CHANNELS]))
    return out


def grids_of(data: IdentificationData, nodes: int = 40) -> list[TrialGrid]:
    """The grid of every trial of ``data``, from its commanded motion and its record's instants."""
    missing = [t.name for t in data.trials if t.motion is None]
    if missing:
        raise IdentificationError(f"the likelihood needs the commanded joint motion of every trial; "
                                  f"{', '.join(map(repr, missing))} have none")
    return [TrialGrid.of(t.motion, t.record.t, nodes) for t in data.trials]


def _projected(model, grids, data: IdentificationData, w) -> list[tuple[np.ndarray, float]]:
    """The data's weighted signals projected onto each grid's nodes (:meth:`TrialGrid.project`)."""
    check_link(model, data)
    if len(grids) != len(data.trials):
        raise IdentificationError(f"{len(grids)} grids for {len(data.trials)} trials of data")
    used = w > 0
    out = []
    for grid, y in zip(grids, measured_signals(data), strict=True):
        if y.shape != (grid.samples, 12) or not np.all(np.isfinite(y[:, used])):
            raise IdentificationError(f"measured base signals must be finite and shaped ({grid.samples}, 12), "
                                      f"got {y.shape}")
        out.append(grid.project(np.where(used, y, 0.0) * w))
    return out


def _evaluate(model, grids, projected, w, theta):
    """Cost, Fisher information and gradient ``J^T W r`` at θ (sums over every record instant)."""
    cost, F, g = 0.0, np.zeros((10, 10)), np.zeros(10)
    for grid, (c, rest), (yn, Jn) in zip(grids, projected, predict(model, grids, theta)):
        r = c - _at_instants(grid, yn * w)
        LJ = _at_instants(grid, _weighted(Jn, w))
        F += np.einsum("jak,jal->kl", LJ, LJ)
        g += np.einsum("jak,ja->k", LJ, r)
        cost += float(np.sum(r * r)) + rest
    return cost, F, g


def _units(theta) -> np.ndarray:
    """Units at θ in which information is compared: the mass, a length ``d`` (the mass centre's
    distance, or the radius of gyration when it is smaller) and an inertia ``max(largest moment, m d²)``.

    Measured on the paper's robot, determined directions keep at least 1e-9 of the largest information
    in such units, even far from the truth (at the nominal 5 kg link), while directions the motion
    cannot see stay below 1e-17: a threshold of 1e-12 separates them. The inertia unit never collapses
    (a start with no inertia would otherwise make every inertia look undetermined)."""
    theta = np.asarray(theta, dtype=float)
    m = abs(theta[0]) if np.isfinite(theta[0]) and theta[0] != 0 else 1.0
    moment = float(np.abs(np.linalg.eigvalsh(from_sharp(theta[4:10]))).max()) if np.all(np.isfinite(theta)) \
        else 0.0
    d = max(float(np.linalg.norm(theta[1:4])) if np.all(np.isfinite(theta[1:4])) else 0.0, np.sqrt(moment / m))
    d = d if d > 0 else 1.0
    return np.array([m, d, d, d, *[max(moment, m * d * d)] * 6])


def _truncated_step(F: np.ndarray, g: np.ndarray, rtol: float) -> np.ndarray:
    """``F^+ g`` with the eigen-directions of ``F`` below ``rtol`` times its largest eigenvalue dropped."""
    values, vectors = np.linalg.eigh(F)
    keep = values > rtol * max(values.max(), 0.0)
    return vectors[:, keep] @ ((vectors[:, keep].T @ g) / values[keep])


def cost(model: SignalModel, grids, data: IdentificationData, channels, theta) -> float:
    """The weighted sum of squared residuals ``Σ_i |Σ^-1/2 (y_i - h_i(θ))|²`` of ``data`` (its records and
    noise sigmas) over every record instant (minus twice the log-likelihood, up to a constant)."""
    w = weights(data.noise.sigma, channels)
    return _evaluate(model, grids, _projected(model, grids, data, w), w, theta)[0]


def _target(theta, F, g, rank_rtol, step):
    """The target of a step from θ: the Gauss-Newton point along determined directions only (in θ's own
    units, :func:`_units`), or what ``step`` makes of it."""
    d = _units(theta)
    target = theta + _truncated_step(F * np.outer(d, d), g * d, rank_rtol) * d
    return target if step is None else step(theta, F, target)


def _damped(evaluate, theta, cost, F, g, candidate, rank_rtol, step):
    """Levenberg-Marquardt: ``(candidate, its evaluation)``, damped until the cost falls; ``(None, _)`` when
    no damping up to 1e8 lowers it (or the constrained step fails)."""
    damping = 1e-6
    while (new := evaluate(candidate))[0] >= cost:
        damping *= 10
        candidate = _target(theta, F + damping * np.diag(np.diag(F)), g, rank_rtol, step) if damping <= 1e8 else None
        if candidate is None:
            break
    return candidate, new


def maximum_likelihood(model: SignalModel, grids, data: IdentificationData, channels, theta0,
                       max_iterations: int = 40, tol: float = 1e-8, rank_rtol: float = 1e-12, step=None) -> Fit:
    """The θ that makes the modelled base signals match ``data``'s records best, weighted by its noise.

    ``grids``: one per trial of ``data`` (:func:`grids_of`); ``channels``: the signals used (:data:`DATA`).
    Gauss-Newton from ``theta0`` with a Levenberg-Marquardt safeguard (:func:`_damped`). Directions whose
    information (in the estimate's own units) is below ``rank_rtol`` of the largest are not stepped along:
    the data do not determine them, and the model's curvature would otherwise let the estimate drift along
    them fitting the noise. ``step(theta, F, target) -> theta_new`` replaces the plain step to ``target``
    (e.g. by the nearest physical body; ``None`` when it fails). Converged when the undamped step's squared
    length in the Fisher metric (the Newton decrement) is below ``tol``. The data enter once, projected
    onto the nodes: each iteration costs a model evaluation at the nodes, whatever the record length.
    """
    w = weights(data.noise.sigma, channels)
    projected = _projected(model, grids, data, w)

    def evaluate(theta):
        return _evaluate(model, grids, projected, w, theta)

    theta = np.asarray(theta0, dtype=float).copy()
    cost, F, g = evaluate(theta)
    status, decrement, it = "max_iterations", np.inf, 0
    for it in range(1, max_iterations + 1):
        candidate = _target(theta, F, g, rank_rtol, step)
        if candidate is None:
            status = "step_failed"
            break
        decrement = float((candidate - theta) @ F @ (candidate - theta))
        if decrement < tol:  # the undamped (projected) step is negligible: a (constrained) optimum
            status = "converged"
            break
        candidate, new = _damped(evaluate, theta, cost, F, g, candidate, rank_rtol, step)
        if candidate is None:
            status = "stalled"
            break
        theta, (cost, F, g) = candidate, new
    cov, rank, _ = _inverse(F, _units(theta), rank_rtol)
    return Fit(theta, cov, cost, it, status == "converged", rank, status, decrement)


def physical_maximum_likelihood(model: SignalModel, grids, data: IdentificationData, channels, start) -> Fit:
    """Maximum likelihood over physically consistent bodies: each Gauss-Newton step is the nearest
    physical body, in the Fisher metric, to the unconstrained step (a constrained Gauss-Newton; at its
    fixed point the constrained optimality conditions of the likelihood hold). The estimate is always
    physical; ``fit.projection`` (the last step's) says which directions came from the prior (the previous
    iterate) rather than the data."""
    last = {}

    def step(theta, F, target):
        fit = nearest_physical(target, F, space="theta", prior=theta if is_physical(theta) else None)
        last["fit"] = fit
        if not fit.solved and np.allclose(fit.theta, theta, rtol=1e-12, atol=0):
            return None  # IPOPT failed and handed back the start: no step, not an optimum
        return fit.theta

    if not is_physical(start):
        start = nearest_physical(start, np.diag(1 / scales(np.abs(start) + 1e-12) ** 2), space="theta").theta
    fit = maximum_likelihood(model, grids, data, channels, start, step=step)
    fit.projection = last.get("fit")
    return fit
