"""Adaptive RAC: the payload identified online from the loop's own states, injected into the RAC's model.

No dedicated trial motions: at every control step the controller turns the state it is called with into
an MC measurement (``q``, ``q_dot`` and the base velocities re-expressed in the base frame; the MC
equations, paper Eqs. 15, 20 and 24, use no acceleration) and adds the six momentum equations

    A_MC(q, q_dot, ^B v_B, ^B w_B) phi = y_MC,     phi = (1/m, a, I#)

of the unknown body to a recursive least-squares estimator (:class:`MomentumLeastSquares`). They are
linear in ``phi`` given the measured velocities. At the update rate, and only when the data determine
all ten parameters (rank 10 at a relative threshold, condition number below a bound, both after column
scaling), the estimate replaces the body in the controller's model (:meth:`Robot.with_payload`); an
estimate that is not a physical body is replaced by the physical body that fits the data best
(:func:`nearest_physical` in the metric of the accumulated equations), and counted. The control law is
RAC with the generalized (or fixed-base) Jacobian on the current model: one
:class:`ResolvedAccelerationController` held, its ``model`` swapped.

The estimator keeps the square-root information form of exponentially weighted least squares (QR-RLS):
an upper-triangular ``R`` and ``z`` with ``|R phi - z|^2 = sum_k lambda^(K-k) |A_k phi - y_k|^2``, updated
by one QR factorization of ``[sqrt(lambda) [R z]; [A y]]`` per step. Unlike covariance-form RLS it needs
no initial covariance (so no prior bias: on exact data the estimate is the exact least-squares solution
once the rank is full), and it cannot lose symmetry or definiteness. Householder QR is column-wise
backward stable, so the columns' very different magnitudes cost nothing in the factorization; the
rank, condition and solution are taken from ``R`` with its columns scaled to unit norm. Forgetting
(``lambda < 1``) follows a payload that changes; a constant payload wants ``lambda = 1`` (the default):
while the arm holds still the new equations are near zero, and with ``lambda < 1`` the old information
decays until whatever noise arrives dominates. A sliding window would cost its length in memory and
a downdate per step for the same effect.

Stateful (the estimate accumulates): not ``continuous``, it runs at the control rate with a zero-order
hold.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np

from framework.config import Key
from framework.errors import ConfigError, IdentificationError, ModelError
from framework.identification.likelihood import scales
from framework.identification.physical import nearest_physical
from framework.identification.regressors import Regressors, mc_measurement
from framework.inertia import PARAMETER_NAMES, BodyInertia, is_physical, theta_of_phi
from framework.model import Robot
from framework.urdf import Inertial, check_inertial

from .loop import STEP_FAILURES, Each, Laws, PartFailure, reset_all
from .gains import Gains
from .rac import JACOBIANS, ControlSettings, DampedLeastSquares, ResolvedAccelerationController
from .task import Task

PARAMETERS = 10


class Solution(NamedTuple):
    """The estimator's answer: ``phi`` (10,) (NaN unless the rank is full), ``rank`` and ``condition`` (largest
    over smallest singular value; inf for a zero one) of the column-scaled equations, their singular values ``s``,
    and ``std`` (10,): phi's standard errors from the residual (``s^2 (R^T R)^-1``; NaN unless the rank is full
    and there are more equations than parameters)."""

    phi: np.ndarray
    rank: int
    condition: float
    s: np.ndarray
    std: np.ndarray


class MomentumLeastSquares:
    """Exponentially weighted least squares of ``A phi = y`` in square-root information form (module docstring).

    ``forgetting`` is ``lambda`` in (0, 1]: the weight of the past equations per step (1: none forgotten).
    """

    def __init__(self, forgetting: float = 1.0, size: int = PARAMETERS):
        if not (math.isfinite(forgetting) and 0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1], got {forgetting}")
        self.forgetting, self.size = float(forgetting), size
        self.reset()

    def reset(self) -> None:
        """Forget everything: no equations yet."""
        self.Rz = np.zeros((self.size + 1, self.size + 1))  # [R z; 0 e]: e the residual norm
        self.equations = 0.0  # the weighted count of equations

    @property
    def information(self) -> np.ndarray:
        """``R^T R``: the (weighted) normal matrix of the equations so far, in phi's own units."""
        R = self.Rz[: self.size, : self.size]
        return R.T @ R

    def add(self, A, y) -> None:
        """Add the equations ``A phi = y`` (rows of A, entries of y); the old ones weigh ``forgetting`` less."""
        A = np.atleast_2d(np.asarray(A, dtype=float))
        self.add_many([self], A[None], np.ravel(y)[None])

    def solve(self, rank_rtol: float = 1e-9) -> Solution:
        """The least-squares ``phi``, with the rank (singular values above ``rank_rtol`` times the largest)
        and condition number of ``R`` with unit-norm columns (a zero column counts as rank-deficient)."""
        return self.solve_many([self], rank_rtol)[0]

    @staticmethod
    def add_many(estimators: list, A: np.ndarray, y: np.ndarray) -> None:
        """:meth:`add` on each of K estimators, its equations ``A[k]`` (m, size), ``y[k]`` (m,), in stacked calls."""
        Rz = add_equations(np.array([e.Rz for e in estimators]), np.array([e.forgetting for e in estimators]), A, y)
        for e, R in zip(estimators, Rz):
            e.Rz, e.equations = R, e.forgetting * e.equations + A.shape[1]

    @staticmethod
    def solve_many(estimators: list, rank_rtol) -> list[Solution]:
        """:meth:`solve` of each of K estimators (``rank_rtol`` scalar or one per estimator), from one stacked SVD."""
        return solutions(np.array([e.Rz for e in estimators]), np.array([e.equations for e in estimators]), rank_rtol)


def add_equations(Rz: np.ndarray, forgetting, A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The QR-RLS update of K estimators at once: their ``[R z; 0 e]`` (K, p + 1, p + 1), forgetting factors
    (scalar or (K,)), and new equations ``A`` (K, m, p), ``y`` (K, m)."""
    weight = np.sqrt(np.broadcast_to(np.asarray(forgetting, dtype=float), (len(Rz),)))[:, None, None]
    block = np.concatenate([weight * Rz, np.concatenate([A, y[:, :, None]], axis=2)], axis=1)
    return np.linalg.qr(block, mode="r")  # (p + 1) square: the block has the old p + 1 rows and A's


def solutions(Rz: np.ndarray, equations: np.ndarray, rank_rtol) -> list[Solution]:
    """The :class:`Solution` of each of K estimators (their ``[R z; 0 e]``, weighted equation counts and rank
    tolerances, scalar or (K,)), from one stacked SVD."""
    K, size = len(Rz), Rz.shape[1] - 1
    rtol = np.broadcast_to(np.asarray(rank_rtol, dtype=float), (K,))
    R, z = Rz[:, :size, :size], Rz[:, :size, size]
    norms = np.linalg.norm(R, axis=1)
    scale = np.where(norms > 0, norms, 1.0)
    U, S, Vt = np.linalg.svd(R / scale[:, None, :])
    ranks = np.where(S[:, 0] > 0, np.sum(S > rtol[:, None] * S[:, :1], axis=1), 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        conditions = np.where(S[:, -1] > 0, S[:, 0] / S[:, -1], math.inf)
        dof = np.asarray(equations, dtype=float) - size
        variance = np.where(dof > 0, Rz[:, size, size] ** 2 / np.where(dof > 0, dof, 1.0), np.nan)
        V = Vt.transpose(0, 2, 1)
        std = np.sqrt(variance[:, None] * np.sum((V / S[:, None, :]) ** 2, axis=2)) / scale  # diag of s^2 (R^T R)^-1
        phi = np.einsum("kij,kj->ki", V, np.einsum("kji,kj->ki", U, z) / S) / scale
    nan = np.full(size, np.nan)
    return [Solution(phi[k], int(ranks[k]), float(conditions[k]), S[k], std[k]) if ranks[k] == size
            else Solution(nan, int(ranks[k]), float(conditions[k]), S[k], nan) for k in range(K)]


def relative_std(solution: Solution) -> float:
    """The largest standard error of the estimate as a fraction of its parameter's scale (the scale the
    estimators study reports errors in: :func:`~framework.identification.likelihood.scales`, here of the
    estimate itself); inf when it cannot be told (rank-deficient, too few equations, no mass or size)."""
    theta = theta_of_phi(solution.phi)
    if not (np.all(np.isfinite(solution.std)) and np.all(np.isfinite(theta))):
        return math.inf
    try:
        scale = scales(theta)
    except IdentificationError:
        return math.inf
    std = solution.std.copy()
    std[0] *= theta[0] ** 2  # d m / d(1/m) = -m^2
    return float(np.max(std / scale))


def consistent(theta) -> bool:
    """Whether ``theta`` is a body the model accepts: physical (:func:`is_physical`) and passing the robot
    file's own check (:func:`check_inertial`, what :meth:`Robot.with_payload` applies)."""
    if not is_physical(theta):
        return False
    try:
        check_inertial(Inertial(theta[0], theta[1:4], BodyInertia.from_theta(theta).inertia), "estimate")
    except ModelError:
        return False
    return True


def physical_body(solution: Solution, information: np.ndarray) -> tuple[BodyInertia, bool]:
    """``(body, projected)``: the estimate as a body, or, when it is not physical, the physical body nearest
    it in the metric of the equations (``information``): the physical body that fits the data best."""
    theta = theta_of_phi(solution.phi)
    if consistent(theta):
        return BodyInertia.from_theta(theta), False
    return nearest_physical(solution.phi, information, space="phi").body, True


def _option_problems(model: Robot, link: str, forgetting: float, update_rate_hz: float, rank_rtol: float,
                     max_condition: float, max_relative_std: float) -> list[tuple[str, str]]:
    """``(key, problem)`` of each option out of range (empty: all fine)."""
    problems = []
    if link not in model.description.frames:
        problems.append(("link", f"{model.name} has no link {link!r} (links: {', '.join(model.description.frames)})"))
    if not (math.isfinite(forgetting) and 0.0 < forgetting <= 1.0):
        problems.append(("forgetting", f"must be in (0, 1], got {forgetting}"))
    if not (math.isfinite(update_rate_hz) and update_rate_hz >= 0.0):
        problems.append(("update_rate_hz", f"must be >= 0 Hz (0: every control step), got {update_rate_hz}"))
    if not (math.isfinite(rank_rtol) and 0.0 <= rank_rtol < 1.0):
        problems.append(("rank_rtol", f"must be in [0, 1), got {rank_rtol}"))
    if not (max_condition >= 1.0):  # inf is allowed: no bound
        problems.append(("max_condition", f"must be >= 1, got {max_condition}"))
    if not (max_relative_std > 0.0):  # inf is allowed: no bound
        problems.append(("max_relative_std", f"must be > 0, got {max_relative_std}"))
    return problems


class AdaptiveRAC:
    """RAC whose model's payload body is identified online by the MC regressor (module docstring).

    Parameters
    ----------
    model : Robot
        The controller's model to start from (nominal by default in a study); its other bodies are known.
    path : callable ``t -> HandTarget``
        Desired hand pose, twist and acceleration in Σ_I.
    gains : Gains
        ``Kp``, ``Kd`` on the hand error.
    link : str
        The link whose body is unknown (the grasped object's).
    forgetting : float
        ``lambda`` in (0, 1] per control step (1: every equation kept at full weight).
    update_rate_hz : float
        How often the model may be replaced (0: at every control step).
    rank_rtol, max_condition : float
        The data determine the parameters when the column-scaled equations have rank 10 (singular values
        above ``rank_rtol`` times the largest) and condition number at most ``max_condition``.
    max_relative_std : float
        ... and every parameter's standard error (from the equations' residual) at most this fraction of its
        scale (:func:`relative_std`): on noisy states an estimate passes the rank and condition gates at once
        and may be far off (a 10^7 kg mass from the first steps under Table 3 feedback noise).
    jacobian, inverse, torque_limit, task
        As :class:`ResolvedAccelerationController`.
    """

    continuous = False  # the estimate accumulates: sampled at the control rate (zero-order hold)
    SERIES = ("sigma_min", "damping", "rank", "condition", "updated", "physical_projection", *PARAMETER_NAMES)
    OPTIONS = {
        "link": Key("str", doc="the link whose body (the grasped object with its link) is identified online"),
        "forgetting": Key("float", 1.0, doc="lambda in (0, 1]: weight of past equations per control step "
                          "(1: none forgotten, for a constant payload)"),
        "update_rate_hz": Key("float", 10.0, unit="Hz", minimum=0.0,
                              doc="how often the model may be replaced by the estimate (0: every control step)"),
        "rank_rtol": Key("float", 1e-9, minimum=0.0, doc="rank of the column-scaled MC equations: singular values "
                         "above rank_rtol times the largest (in [0, 1))"),
        "max_condition": Key("float", 1e6, minimum=1.0, doc="no update while the column-scaled MC equations' "
                             "condition number exceeds this"),
        "max_relative_std": Key("float", 0.1, minimum=0.0, doc="no update while a parameter's standard error "
                                "(from the residual of the MC equations) exceeds this fraction of its scale"),
        "jacobian": Key("str", "generalized", choices=JACOBIANS,
                        doc="generalized (J*, free-floating) or fixed_base (base motion ignored)"),
    }

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings: ControlSettings):
        """The built-in ``adaptive`` of a control study: its checked ``options`` and the study's shared
        settings; an option out of range is a :class:`ConfigError` naming the key."""
        values = {k: options[k] for k in ("link", "forgetting", "update_rate_hz", "rank_rtol", "max_condition",
                                          "max_relative_std")}
        problems = _option_problems(model, **values)
        if problems:
            key, problem = problems[0]
            raise ConfigError(f"adaptive [controllers.options] key '{key}': {problem}")
        try:
            return cls(model, path, settings.gains, **values, jacobian=options["jacobian"], inverse=settings.inverse,
                       torque_limit=settings.torque_limit, task=settings.task)
        except IdentificationError as exc:  # a link the regressors cannot take (the base, a fixed link)
            raise ConfigError(f"adaptive [controllers.options] key 'link': {exc}") from None

    def __init__(self, model: Robot, path, gains: Gains, link: str, forgetting: float = 1.0,
                 update_rate_hz: float = 10.0, rank_rtol: float = 1e-9, max_condition: float = 1e6,
                 max_relative_std: float = 0.1,
                 jacobian: str = "generalized", inverse: DampedLeastSquares = DampedLeastSquares(),
                 torque_limit=None, task: Task = Task()):
        problems = _option_problems(model, link, forgetting, update_rate_hz, rank_rtol, max_condition, max_relative_std)
        if problems:
            raise ValueError("; ".join(f"{key}: {problem}" for key, problem in problems))
        self.rac = ResolvedAccelerationController(model, path, gains, jacobian, inverse, torque_limit, task)
        self.prior, self.link = model, link
        self.regressors = Regressors(model, link)  # the known bodies' parameters come from the given model
        self.estimator = MomentumLeastSquares(forgetting)
        self.update_period = 1.0 / update_rate_hz if update_rate_hz > 0 else 0.0
        self.rank_rtol, self.max_condition = float(rank_rtol), float(max_condition)
        self.max_relative_std = float(max_relative_std)
        self.reset(0.0, None)

    @property
    def model(self) -> Robot:
        """The model in force: the given one until the first update, then the latest injected estimate."""
        return self.rac.model

    @property
    def path(self):
        return self.rac.path

    @property
    def task(self) -> Task:
        return self.rac.task

    @property
    def jacobian(self) -> str:
        return self.rac.jacobian

    def reset(self, t0: float, x0) -> None:
        """Start again from the given model with no equations: the next step may already update. With a
        start state, the compiled functions are loaded here (evaluated once, results dropped), so that the
        first control step's compute time is a step's, not the loading's."""
        self.rac.model = self.prior
        self.estimator.reset()
        self.body = BodyInertia.of(self.prior.inertial(self.link))
        self._payload = (None, {})  # (the body whose parameters by name it holds: payload())
        self.next_update = float(t0)
        self.updates = self.projections = 0
        if x0 is not None:
            self.rac.reset(t0, x0)
            self.regressors.stack(mc_measurement(np.asarray(x0, dtype=float)[None, :], self.prior.n), "MC")
            self.prior.control_terms(x0)  # the Python law's (near singularities)
            self.rac.compiled_law()  # the compiled law's library

    def payload(self) -> dict:
        """The current model's payload parameters by name (:data:`PARAMETER_NAMES`; a step's diagnostics), made once
        per body."""
        if self._payload[0] is not self.body:
            self._payload = (self.body, dict(zip(PARAMETER_NAMES, self.body.to_theta().tolist())))
        return self._payload[1]

    def determined(self, solution: Solution) -> bool:
        """Whether the data determine all ten parameters: full rank, condition and standard errors within bounds."""
        if not (solution.rank == PARAMETERS and solution.condition <= self.max_condition):
            return False
        with np.errstate(divide="ignore", invalid="ignore"):  # the mass's share first: its scale is |m| itself
            if solution.std[0] / abs(solution.phi[0]) > self.max_relative_std:
                return False
        return relative_std(solution) <= self.max_relative_std

    def update(self, solution: Solution) -> bool:
        """Inject the estimate (made physical if it is not) into the model; True if it had to be projected."""
        body, projected = physical_body(solution, self.estimator.information)
        self.rac.model = self.prior.with_payload(self.link, body.mass, body.com, body.inertia)
        self.body = body
        self.updates += 1
        self.projections += int(projected)
        return projected

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """One control step: add the state's MC equations, update the model when due and determined, and the
        RAC command of the current model. Diagnostics: the RAC's, ``rank``, ``condition``, ``updated`` and
        ``physical_projection`` (1/0), and the current model's payload parameters (:data:`PARAMETER_NAMES`)."""
        x = np.asarray(x, dtype=float)
        learned = learn([self], t, x[None, :])[0]
        tau, diagnostics = self.rac(t, x)
        return tau, {**diagnostics, **learned}

    @classmethod
    def group(cls, controllers: list) -> "AdaptiveGroup":
        """The adaptive controllers of runs side by side, stepped together (rule 8 of the controller contract)."""
        return AdaptiveGroup(controllers)


def learn(controllers: list, t: float, X: np.ndarray) -> list[dict]:
    """The learning part of one control step of each controller on its state (the rows of ``X``, finite): its
    MC equations added, its model updated when due and determined; the equations and estimates of all in
    stacked calls, each as the controller alone would. Each answer is the step's diagnostics ``rank``,
    ``condition``, ``updated``, ``physical_projection`` and the model's payload parameters; an update's failure
    is raised."""
    groups = {}  # controllers of one model and link share the regressor
    for k, c in enumerate(controllers):
        groups.setdefault((id(c.prior), c.link), []).append(k)
    out = [None] * len(controllers)
    for members in groups.values():
        cs = [controllers[k] for k in members]
        regressors, n = cs[0].regressors, cs[0].prior.n
        A, y = regressors.stack(mc_measurement(X[members], n), "MC")
        A, y = A.reshape(len(members), -1, PARAMETERS), y.reshape(len(members), -1)
        estimators = [c.estimator for c in cs]
        MomentumLeastSquares.add_many(estimators, A, y)
        found = MomentumLeastSquares.solve_many(estimators, np.array([c.rank_rtol for c in cs]))
        for k, c, solution in zip(members, cs, found):
            updated = projected = False
            if t >= c.next_update - 1e-9 and c.determined(solution):
                projected, updated = c.update(solution), True
                c.next_update = t + c.update_period
            out[k] = {"rank": float(solution.rank), "condition": solution.condition, "updated": float(updated),
                      "physical_projection": float(projected), **c.payload()}
    return out


class AdaptiveGroup:
    """Adaptive RACs of runs side by side (:class:`controllers.loop.Group`): their learning in stacked calls
    (:func:`learn`), their RAC commands through the loop's compiled laws (:class:`controllers.loop.Laws`,
    with its fallback to the Python law), each run's law inputs refreshed when its model changes."""

    def __init__(self, controllers: list):
        self.controllers = controllers
        racs = [c.rac for c in controllers]
        laws = [r.compiled_law() for r in racs]
        shared = all(law is not None for law in laws) and len({id(law.function) for law in laws}) == 1
        self.laws = Laws(racs, laws, controllers[0].prior.n) if shared else Each(racs, controllers[0].prior.n)
        self.models = [r.model for r in racs]

    def reset(self, t0: float, X0: np.ndarray) -> list:
        self.models = [None] * len(self.controllers)
        return reset_all(self.controllers, t0, X0)

    def step(self, t: float, X: np.ndarray, rows: list[int]) -> list:
        wall, cpu = time.perf_counter(), time.process_time()
        members = [self.controllers[k] for k in rows]
        try:
            learned = learn(members, t, X[rows])
        except STEP_FAILURES as exc:  # an update failing ends the runs it could not tell apart
            return [PartFailure(f"controller AdaptiveRAC at t = {t:.6g} s: {type(exc).__name__}: {exc}")
                    for _ in rows]
        wall, cpu = (time.perf_counter() - wall) / len(rows), (time.process_time() - cpu) / len(rows)
        return self.commands(t, X, rows, learned, wall, cpu)

    def commands(self, t: float, X: np.ndarray, rows: list[int], learned: list, wall: float = 0.0,
                 cpu: float = 0.0) -> list:
        """The RAC commands of the runs ``rows`` on their current models (the laws' inputs refreshed where a model
        changed), each answer's diagnostics with its run's ``learned`` ones and ``wall``, ``cpu`` added."""
        for k in rows:
            rac = self.controllers[k].rac
            if self.models[k] is not rac.model and isinstance(self.laws, Laws):
                self.laws.refresh(k, rac.compiled_law())
            self.models[k] = rac.model
        out = []
        for answer, extra in zip(self.laws.step(t, X, rows), learned):
            if isinstance(answer, PartFailure):
                out.append(answer)
                continue
            tau, diagnostics, w, c = answer
            out.append((tau, {**diagnostics, **extra}, w + wall, c + cpu))
        return out
