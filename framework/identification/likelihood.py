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
import scipy.linalg
from scipy.linalg import solve_triangular

from .. import dynamics as dyn
from ..budget import check_memory
from ..compiled import Columns
from ..errors import IdentificationError
from ..inertia import PARAMETER_NAMES as THETA  # θ: mass, mass centre, inertia (sharp)
from ..inertia import from_sharp, is_physical, parameter_scales, phi_of_theta, theta_of, theta_of_phi
from ..holds import held_expressions, held_rates
from ..model import Robot, _structure_key
from ..spatial import (force_cross, force_cross_matrix, motion_cross, motion_cross_matrix, rigid_inertia_inverse,
                       skew, spatial_inertia)
from .data import IdentificationData, check_link
from .estimate import NOISY_WEIGHT
from .physical import PhysicalFit, combinations, nearest_physical

__all__ = ["THETA", "CHANNELS", "DATA", "SignalModel", "TrialGrid", "Bound", "Fit", "build_signals", "base_motion",
           "predict", "scales", "weights", "fisher_information", "bound_of", "cramer_rao", "cost", "grids_of",
           "measured_signals", "maximum_likelihood", "physical_maximum_likelihood", "theta_of", "phi_of_theta",
           "theta_of_phi", "chebyshev_nodes", "interpolation_matrix", "record_nodes", "barycentric_weights",
           "Projected", "project_data", "project_datasets", "costs", "maximum_likelihood_many", "physical_maximum_likelihood_many",
           "build_node_terms", "build_node_signals", "NODE_TERMS", "HeldSignalModel", "signal_model",
           "HELD_CHANNELS"]

CHANNELS = ("v_B", "w_B", "a_B", "alpha_B")  # the model's outputs, three components each, base frame
DATA = {"MC": ("v_B", "w_B"), "EM": ("v_B", "w_B", "a_B", "alpha_B")}  # what each method's sensors give
CHUNK = 256  # samples per call of the compiled, mapped model

_CACHE: dict[tuple, tuple] = {}  # per structure, unknown body and known parameters: the compiled callers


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


# --- the model at a node, in two stages -------------------------------------------------------------------
# What depends on the joint motion alone is computed once per node (build_node_terms): the known bodies' total
# mass, first and second moments about O, their momentum and the velocity-product terms of their momentum rate
# under the joint motion with the base still, and the unknown body's pose, twist and bias acceleration. Then
# the base signals and their θ-Jacobian at any θ are a few 6x6 products (build_node_signals): with zero
# momentum the base twist solves (M_K + M_U) V_B = -(h_K + M_U U_U), and the momentum rate's zero gives the base
# acceleration; differentiating both (implicit functions of θ) gives the Jacobian. The same model as
# build_signals (tested to round-off), at a fifth of its cost per evaluation.

NODE_TERMS = 85  # numbers per node: see build_node_terms


def build_node_terms(desc, unknown: int) -> ca.Function:
    """``(joints (3n), params) -> terms (NODE_TERMS)``: what the base signals need of one node's joint motion
    (base at Σ_I's origin, aligned with it, at rest; the unknown body's parameters are not read)."""
    nb, n = len(desc.bodies), len(desc.bodies) - 1
    joints = ca.SX.sym("joints", 3 * n)
    params = ca.SX.sym("params", dyn.PARAMS_PER_BODY * nb)
    qd, qdd = joints[n : 2 * n], joints[2 * n :]
    tree = dyn.build_tree(desc, ca.vertcat(ca.SX.zeros(3), ca.DM([0, 0, 0, 1]), joints[:n], ca.SX.zeros(6), qd),
                          params)
    A = dyn.accelerations(tree, qd, ca.SX.zeros(6), qdd)  # U_i: tree.V (base still); c_i: A
    m, mc, I_O = 0, ca.SX.zeros(3), ca.SX.zeros(3, 3)
    h, R, e = ca.SX.zeros(6), ca.SX.zeros(6, 6), ca.SX.zeros(6)
    for i in (k for k in range(nb) if k != unknown):
        M, U = tree.M[i], tree.V[i]
        cx = skew(tree.com[i])
        m, mc, I_O = m + tree.mass[i], mc + tree.mass[i] * tree.com[i], I_O + tree.inertia[i] - tree.mass[i] * (cx @ cx)
        h += M @ U
        R += force_cross_matrix(U) @ M - M @ motion_cross_matrix(U)
        e += M @ A[i] + force_cross(U, M @ U)
    u = unknown
    terms = ca.vertcat(m, mc, ca.vec(I_O), h, ca.vec(R), e, ca.vec(tree.R[u]), tree.p[u], tree.V[u], A[u])
    return ca.Function("node_terms", [joints, params], [terms], ["joints", "params"], ["terms"], {"cse": True})


def build_node_signals(jacobian: bool = True) -> ca.Function:
    """``(terms (NODE_TERMS), theta (10)) -> (y (12)[, dy/dtheta (12 x 10)])``: the base signals of one node.

    With ``V_i = V_B + U_i`` and ``A_i = A_B + V_B x U_i + c_i`` (twists and accelerations at O), zero momentum
    gives ``V_B = -M^-1 (h_K + M_U U_U)`` (``M`` the whole system's spatial inertia) and the momentum rate
    ``Σ M_i A_i + V_i x* M_i V_i = 0`` gives ``A_B = -M^-1 (R V_B + e)`` with ``R``, ``e`` from the terms and
    the unknown body's ``M_U`` (the ``V_B x* h`` part vanishes with the momentum ``h``)."""
    d, theta = ca.SX.sym("terms", NODE_TERMS), ca.SX.sym("theta", dyn.PARAMS_PER_BODY)
    m_K, mc_K, I_K = d[0], d[1:4], ca.reshape(d[4:13], 3, 3)
    h_K, R_K, e_K = d[13:19], ca.reshape(d[19:55], 6, 6), d[55:61]
    R_U, p_U, U_U, c_U = ca.reshape(d[61:70], 3, 3), d[70:73], d[73:79], d[79:85]
    m, c, I = dyn.unpack_inertial(theta, 0)
    com, inertia = p_U + R_U @ c, R_U @ I @ R_U.T
    M_U = spatial_inertia(m, com, inertia)
    m_tot = m_K + m
    com_tot = (mc_K + m * com) / m_tot
    cx, tx = skew(com), skew(com_tot)
    M_inv = rigid_inertia_inverse(m_tot, com_tot, I_K + inertia - m * (cx @ cx) + m_tot * (tx @ tx))
    V_B = -M_inv @ (h_K + M_U @ U_U)
    R = R_K + force_cross_matrix(U_U) @ M_U - M_U @ motion_cross_matrix(U_U)
    A_B = -M_inv @ (R @ V_B + e_K + M_U @ c_U + force_cross(U_U, M_U @ U_U))
    v, w = V_B[0:3], V_B[3:6]
    y = ca.vertcat(V_B, A_B[0:3] - ca.cross(v, w), A_B[3:6])
    if not jacobian:
        return ca.Function("node_signals", [d, theta], [y], ["terms", "theta"], ["y"], {"cse": True})
    # d(M_U X)/dθ at fixed X, for X the unknown body's twist and its acceleration
    X = ca.SX.sym("X", 6)
    moment = ca.Function("moment", [theta, X, d], [ca.jacobian(M_U @ X, theta)])
    Y_h = moment(theta, V_B + U_U, d)
    Y_a = moment(theta, A_B + motion_cross(V_B, U_U) + c_U, d)
    dV = -M_inv @ Y_h
    dA = -M_inv @ (Y_a + force_cross_matrix(U_U) @ Y_h + R @ dV)
    dv, dw = dV[0:3, :], dV[3:6, :]
    J = ca.vertcat(dV, dA[0:3, :] + skew(w) @ dv - skew(v) @ dw, dA[3:6, :])  # d(v x w) = -[w] dv + [v] dw
    return ca.Function("node_signals_jacobian", [d, theta], [y, J], ["terms", "theta"], ["y", "dy_dtheta"],
                       {"cse": True})


class SignalModel:
    """The base signals of ``robot`` as functions of the joint motion and the parameters θ of
    the body carrying ``link`` (the other bodies' parameters are those of ``robot``).

    Evaluated in two stages (:func:`build_node_terms`, :func:`build_node_signals`): :meth:`terms` of the joint
    rows once, then :meth:`signals` at any parameters (one θ per row, so that many noise draws' estimates are
    evaluated in one call); :meth:`__call__` does both."""

    def __init__(self, robot: Robot, link: str):
        desc = robot.description
        if link not in desc.frames:
            raise IdentificationError(f"{robot.name}: no link named {link!r} (links: {', '.join(desc.frames)})")
        self.robot, self.link, self.body = robot, link, desc.frames[link].body
        if self.body == 0:
            raise IdentificationError(f"{robot.name}: the unknown body cannot be the base ({link!r})")
        self.key = (_structure_key(desc, robot.hand), self.body, robot.params.tobytes())
        if self.key not in _CACHE:
            # the terms at -O0: computed once per grid (60 calls in ffsr all: 13 ms more than at -O1, 0.23 s less
            # of compiling)
            _CACHE[self.key] = (Columns(build_node_terms(desc, self.body), CHUNK, {1: robot.params}, "likelihood",
                                        flags=["-O0"]),
                                Columns(build_node_signals(False), CHUNK, label="likelihood"),
                                Columns(build_node_signals(True), CHUNK, label="likelihood"))
        self._terms, self._signals, self._jacobian = _CACHE[self.key]
        self.n = robot.n

    channels = CHANNELS  # the model's outputs, 3 components each: the base signals (base frame)
    data = DATA  # the channels each method's data use

    def weights(self, sigma: dict, channels) -> np.ndarray:
        """The 12 inverse standard deviations of the outputs (:func:`weights`)."""
        return weights(sigma, channels)

    def measured(self, data: IdentificationData) -> list[np.ndarray]:
        """Per trial, the record's outputs ``(N, 12)`` (:func:`measured_signals`)."""
        return measured_signals(data)

    def terms(self, joints: np.ndarray) -> np.ndarray:
        """``(N, NODE_TERMS)``: the θ-independent part of the model at joint rows ``(N, 3n)`` ([q, q̇, q̈])."""
        joints = np.atleast_2d(np.asarray(joints, dtype=float))
        if joints.shape[1] != 3 * self.n:
            raise IdentificationError(f"the signal model needs joint rows of {3 * self.n} values")
        return self._terms(joints)[0]

    def signals(self, terms: np.ndarray, theta, jacobian: bool = True):
        """``y (N, 12)`` and, with ``jacobian``, ``J (N, 12, 10)`` at the rows' :meth:`terms` and parameters θ:
        one ``(10,)`` for every row or one row of ``(N, 10)`` each."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape[-1:] != (10,) or theta.ndim > 2:
            raise IdentificationError("the signal model needs 10 parameters (per row)")
        out = (self._jacobian if jacobian else self._signals)(terms, theta)
        if not all(np.all(np.isfinite(o)) for o in out):
            raise IdentificationError(f"the base-signal model is not finite at theta = "
                                      f"{np.round(theta, 4).tolist()}")
        return tuple(out) if jacobian else out[0]

    def __call__(self, joints: np.ndarray, theta) -> tuple[np.ndarray, np.ndarray]:
        """``(y (N, 12), J (N, 12, 10))`` at joint rows ``(N, 3n)`` ([q, q̇, q̈]) and parameters θ."""
        theta = np.asarray(theta, dtype=float)
        if theta.shape != (10,):
            raise IdentificationError(f"the signal model needs joint rows of {3 * self.n} values and 10 parameters")
        return self.signals(self.terms(joints), theta)


# --- the base held by its actuators (framework.holds): the signals that carry the information instead ----------

HELD_CHANNELS = {"attitude_hold": ("v_B", "wheel_qd", "a_B", "wheel_qdd"),
                 "pose_hold": ("P_B", "wheel_qd", "F_B", "wheel_qdd")}
# MC data: the velocity-level signals; pose_hold's impulse is the commanded force integrated (its noise is not
# white), so its MC data take the force itself, its EM data the force and the wheels' rates and accelerations
HELD_DATA = {"attitude_hold": {"MC": ("v_B", "wheel_qd"), "EM": HELD_CHANNELS["attitude_hold"]},
             "pose_hold": {"MC": ("wheel_qd", "F_B"), "EM": ("wheel_qd", "F_B", "wheel_qdd")}}
_SOURCES = {"wheel_qd": "qd", "wheel_qdd": "qdd"}  # a wheel channel: its joint signal's columns and noise


class HeldSignalModel:
    """The signals of trials with the base held (``attitude_hold``, ``pose_hold``: :mod:`framework.holds`) as
    functions of the arm's commanded motion and the unknown body's θ, with the interface of
    :class:`SignalModel`. Held attitude: the base's velocity and acceleration (``v_B``, ``a_B``) and the three
    reaction wheels' rates and accelerations (zero momentum); held pose: the linear momentum ``P_B`` (the
    thrusters' impulse), the wheels' rates and accelerations and the thrusters' force ``F_B``. One stage: the
    model's "terms" are the joint rows themselves. The wheels must be three and axisymmetric (each mass centre
    on its axis, equal transverse moments), so that their angles, which the commanded motion does not give, do
    not enter."""

    def __init__(self, robot: Robot, link: str, mode: str):
        desc = robot.description
        if link not in desc.frames or desc.frames[link].body == 0:
            raise IdentificationError(f"{robot.name}: no link {link!r} other than the base to identify")
        if mode not in HELD_CHANNELS:
            raise IdentificationError(f"held signal model: base must be one of {', '.join(HELD_CHANNELS)}, got "
                                      f"{mode!r}")
        if len(robot.wheels) != 3 or not all(_axisymmetric(desc.bodies[j + 1]) for j in robot.wheels):
            raise IdentificationError(f"{robot.name}: the likelihood of a held base needs three axisymmetric reaction "
                                      "wheels (mass centre on the axis, equal transverse moments)")
        self.robot, self.link, self.body, self.mode, self.n = robot, link, desc.frames[link].body, mode, robot.n
        self.channels, self.data = HELD_CHANNELS[mode], HELD_DATA[mode]
        self.key = (_structure_key(desc, robot.hand), self.body, robot.params.tobytes(), mode, robot.wheels)
        if self.key not in _CACHE:  # one function for the signals with or without their Jacobian, at -O0: the
            # likelihood evaluates it at the nodes, a few thousand points per fit
            joints, theta, y = self._expressions()
            f = ca.Function("held_signals", [joints, theta], [y, ca.jacobian(y, theta)], {"cse": True})
            _CACHE[self.key] = Columns(f, CHUNK, label="likelihood", flags=["-O0"])
        self._jacobian = _CACHE[self.key]

    def _expressions(self):
        robot, n, W = self.robot, self.n, list(self.robot.wheels)
        joints, theta = ca.SX.sym("joints", 3 * n), ca.SX.sym("theta", dyn.PARAMS_PER_BODY)
        u = dyn.PARAMS_PER_BODY * self.body
        params = ca.DM(robot.params)
        p = ca.vertcat(params[:u], theta, params[u + dyn.PARAMS_PER_BODY :])
        q, qd, qdd = joints[:n], joints[n : 2 * n], joints[2 * n :]
        pose = ca.vertcat(ca.SX.zeros(3), ca.DM([0, 0, 0, 1]), q)
        twist, rates = held_rates(robot, self.mode, ca.vertcat(pose, ca.SX.zeros(6 + n)), qd, p)
        x = ca.vertcat(pose, twist, rates)
        xdot, inputs = held_expressions(robot, self.mode, x, qdd, p)
        view = robot.layout.view(xdot)
        wheel_rates, wheel_acc = ca.vertcat(*[rates[j] for j in W]), ca.vertcat(*[view.qd[j] for j in W])
        if self.mode == "attitude_hold":
            return joints, theta, ca.vertcat(twist[0:3], wheel_rates, view.v_B, wheel_acc)
        _, H_bm, _, _ = robot.symbolic("inertia_blocks")(x, p)
        return joints, theta, ca.vertcat(H_bm[0:3, :] @ rates, wheel_rates, inputs[n : n + 3], wheel_acc)

    def terms(self, joints: np.ndarray) -> np.ndarray:
        """The joint rows ``(N, 3n)`` themselves (one stage)."""
        joints = np.atleast_2d(np.asarray(joints, dtype=float))
        if joints.shape[1] != 3 * self.n:
            raise IdentificationError(f"the signal model needs joint rows of {3 * self.n} values")
        return joints

    def signals(self, terms: np.ndarray, theta, jacobian: bool = True):
        """As :meth:`SignalModel.signals` (the Jacobian is computed either way)."""
        out = SignalModel.signals(self, terms, theta, True)
        return out if jacobian else out[0]

    __call__ = SignalModel.__call__

    def weights(self, sigma: dict, channels) -> np.ndarray:
        """The 12 inverse standard deviations of the outputs; a wheel channel's noise is its joint signal's."""
        return inverse_sigmas({c: sigma.get(_SOURCES.get(c, c), 0.0) for c in self.channels}, self.channels,
                              channels, 3)

    def measured(self, data: IdentificationData) -> list[np.ndarray]:
        """Per trial, the record's outputs ``(N, 12)`` (a channel the record lacks is NaN)."""
        W = list(self.robot.wheels)
        out = []
        for rec in data.records:
            missing = np.full((len(rec.t), 3), np.nan)
            out.append(np.hstack([rec.signals[_SOURCES[c]][:, W] if c in _SOURCES and _SOURCES[c] in rec.signals
                                  else rec.signals.get(c, missing) for c in self.channels]))
        return out


def _axisymmetric(body) -> bool:
    """Whether a wheel body's mass centre is on its axis and its inertia symmetric about it."""
    k, c, I = body.axis, body.inertial.com, body.inertial.inertia
    along = float(k @ I @ k)
    transverse = I - along * np.outer(k, k)  # the moments about the axes normal to k, on that plane
    scale = max(float(np.abs(I).max()), 1e-300)
    plane = np.eye(3) - np.outer(k, k)
    return bool(np.linalg.norm(np.cross(c, k)) < 1e-9 and np.allclose(I @ k, along * k, atol=1e-9 * scale)
                and np.allclose(transverse, plane * (np.trace(transverse) / 2), atol=1e-9 * scale))


def signal_model(robot: Robot, link: str, base: str = "free_floating"):
    """The likelihood's model of trials with the base ``base``: :class:`SignalModel` (free floating) or
    :class:`HeldSignalModel`."""
    return SignalModel(robot, link) if base == "free_floating" else HeldSignalModel(robot, link, base)


def chebyshev_nodes(t0: float, t1: float, count: int) -> np.ndarray:
    """Chebyshev points of the first kind on [t0, t1], increasing."""
    k = np.arange(count)
    return t0 + 0.5 * (t1 - t0) * (1 - np.cos((2 * k + 1) * np.pi / (2 * count)))


def record_nodes(t: np.ndarray, count: int) -> np.ndarray | None:
    """The ``count`` nodes of the Gauss rule of a record's instants, or None if they are not evenly spaced.

    The nodes ``τ_k`` (increasing) and weights ``ω_k`` of the rule that sums any polynomial of degree below
    ``2 count`` over the instants exactly, ``Σ_i p(t_i) = Σ_k ω_k p(τ_k)``: the zeros of the discrete
    Chebyshev (Gram) polynomial of degree ``count`` (Golub-Welsch on its three-term recurrence, ``β_k =
    k²(N² - k²) / (4(4k² - 1))`` in units of the sample spacing; Gautschi, *Orthogonal Polynomials*,
    2004, Table 1.2). Interpolating from them, the sums over the instants of products of interpolants are
    diagonal in the node values (``E^T E = diag(ω)``): see :class:`TrialGrid`."""
    t = np.asarray(t, dtype=float)
    N = len(t)
    if N < 2 or not 0 < count < N:
        return None
    step = (t[-1] - t[0]) / (N - 1)
    if not (step > 0 and np.allclose(np.diff(t), step, rtol=1e-9, atol=0.0)):
        return None
    k = np.arange(1.0, count)
    beta = k * k * (N * N - k * k) / (4.0 * (4.0 * k * k - 1.0))
    index = scipy.linalg.eigh_tridiagonal(np.full(count, 0.5 * (N - 1)), np.sqrt(beta), eigvals_only=True)
    return t[0] + step * np.sort(index)


def barycentric_weights(nodes: np.ndarray) -> np.ndarray:
    """The barycentric weights ``1 / Π_(j≠k) (τ_k - τ_j)`` of distinct increasing nodes, scaled to largest 1."""
    nodes = np.asarray(nodes, dtype=float)
    d = np.abs(nodes[:, None] - nodes[None, :])
    np.fill_diagonal(d, 1.0)
    log = -np.sum(np.log(d), axis=1)
    return (-1.0) ** (len(nodes) - 1 - np.arange(len(nodes))) * np.exp(log - log.max())


def interpolation_matrix(nodes: np.ndarray, t: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """E (len(t), len(nodes)) with ``E @ f(nodes)`` the polynomial interpolant of f at ``t`` (barycentric
    formula; ``weights`` from :func:`barycentric_weights`, by default those of Chebyshev points of the
    first kind, :func:`chebyshev_nodes`)."""
    M = len(nodes)
    if np.any(np.diff(nodes) <= 0):
        raise ValueError("interpolation_matrix needs the nodes in increasing order")
    if weights is None:
        k = np.arange(M)
        weights = (-1.0) ** k * np.sin((2 * k + 1) * np.pi / (2 * M))  # Chebyshev (their common sign cancels)
    diff = np.asarray(t, dtype=float)[:, None] - nodes[None, :]
    exact = diff == 0
    diff[exact] = 1.0
    E = weights / diff
    E /= E.sum(axis=1, keepdims=True)
    rows = exact.any(axis=1)
    E[rows] = exact[rows].astype(float)
    return E


@dataclass(eq=False)
class TrialGrid:
    """One trial as the likelihood sees it: the record instants, and the commanded joint motion at nodes
    from which the model's signals are interpolated to every record instant.

    The base signals are analytic in time over a smooth joint motion, so a few dozen nodes
    reproduce them at every one of a thousand samples to round-off (tested); the Fisher
    information and the likelihood are nevertheless sums over every record instant. They reduce to the
    nodes through ``G = E^T E = L L^T``; on evenly spaced instants the nodes are those of the instants'
    Gauss rule (:func:`record_nodes`), where ``G`` is diagonal (``diagonal``: ``L``'s diagonal, checked
    on the interpolation matrix itself), so an evaluation costs as many operations as there are nodes;
    elsewhere Chebyshev nodes and a dense ``L``.
    """

    t: np.ndarray  # (N,) record instants
    nodes: np.ndarray  # (M,)
    joints: np.ndarray  # (M, 3n): [q, q̇, q̈] at the nodes
    E: np.ndarray  # (N, M)
    terms: dict = field(default_factory=dict, repr=False)  # the model's node terms, per SignalModel key

    def __post_init__(self):
        if 2 * len(self.nodes) > len(self.t):
            raise IdentificationError(f"{len(self.nodes)} interpolation nodes for a record of {len(self.t)} samples: "
                                      "the record is too short or the motion too rich for its sample rate")
        self.diagonal = _diagonal_root(self.E)
        if self.diagonal is not None:
            self.L = np.diag(self.diagonal)
            return
        try:
            self.L = np.linalg.cholesky(self.E.T @ self.E)
        except np.linalg.LinAlgError:
            raise IdentificationError(f"the interpolation from {len(self.nodes)} nodes to the {len(self.t)} record "
                                      "instants is singular") from None

    def project(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Data at every instant ``y (N, k)`` -> ``(c (M, k), rest (k,))`` with ``Σ_i |y_i - (E u)_i|² =
        |c - L^T u|² + Σ rest`` for any node values ``u`` (``rest`` per column)."""
        Ey = self.E.T @ y
        c = Ey / self.diagonal[:, None] if self.diagonal is not None else solve_triangular(self.L, Ey, lower=True)
        return c, np.sum(y * y, axis=0) - np.sum(c * c, axis=0)

    def model_terms(self, model) -> np.ndarray:
        """The model's θ-independent node terms (:meth:`SignalModel.terms`), computed once per model."""
        if model.key not in self.terms:
            self.terms[model.key] = model.terms(self.joints)
        return self.terms[model.key]

    @classmethod
    def of(cls, motion, t: np.ndarray, nodes: int = 40) -> "TrialGrid":
        """From a joint motion ``motion(t) -> (q, q̇, q̈)`` and the record instants (at the instants' Gauss
        nodes if they are evenly spaced, else at Chebyshev nodes)."""
        t = np.asarray(t, dtype=float)
        check_memory(8.0 * len(t) * nodes * 3, f"{nodes} nodes x {len(t)} record instants (the interpolation)",
                     "the likelihood's grid (nodes per trial)")
        tau = record_nodes(t, nodes)
        E = None
        if tau is not None and np.all(np.diff(tau) > 0):
            E = interpolation_matrix(tau, t, barycentric_weights(tau))
        else:
            tau = chebyshev_nodes(t[0], t[-1], nodes)
            E = interpolation_matrix(tau, t)
        joints = np.array([np.concatenate(motion(s)) for s in tau])
        return cls(t, tau, joints, E)

    @property
    def samples(self) -> int:
        return len(self.t)


def _diagonal_root(E: np.ndarray, rtol: float = 1e-11) -> np.ndarray | None:
    """``sqrt(diag(E^T E))`` when ``E^T E`` is diagonal to ``rtol`` (checked on two fixed probe vectors), else None."""
    diag = np.einsum("ik,ik->k", E, E)
    if not np.all(diag > 0):
        return None
    probes = np.random.default_rng(0).normal(size=(E.shape[1], 2))
    gap = E.T @ (E @ probes) - diag[:, None] * probes
    return np.sqrt(diag) if np.abs(gap).max() <= rtol * np.abs(diag[:, None] * probes).max() else None


def predict(model: SignalModel, grids, theta, jacobian: bool = True) -> list:
    """The model's signals at each grid's nodes, ``(y (M, 12), J (M, 12, 10))`` per grid (one call; only ``y``
    without ``jacobian``). ``theta``: (10,), or (D, 10) for D parameter vectors at once: then ``(D, M, 12)``
    and ``(D, M, 12, 10)``."""
    theta = np.asarray(theta, dtype=float)
    terms = np.vstack([g.model_terms(model) for g in grids])
    if theta.ndim == 2:  # one call per parameter vector, θ broadcast over the nodes (not the nodes' terms tiled)
        outs = [model.signals(terms, th, jacobian) for th in theta]
        out = tuple(np.stack(o) for o in zip(*outs)) if jacobian else (np.stack(outs),)
    else:
        out = model.signals(terms, theta, jacobian)
        out = out if jacobian else (out,)
    cuts = np.cumsum([len(g.nodes) for g in grids])[:-1]
    axis = 1 if theta.ndim == 2 else 0
    parts = [np.split(o, cuts, axis=axis) for o in out]
    return list(zip(*parts)) if jacobian else parts[0]


def scales(theta_true) -> np.ndarray:
    """The parameter scales the likelihood's numerics work in: each parameter's true value, or for a parameter
    whose true value is zero, the distance from the frame origin to the mass centre (a) or the largest principal
    moment (I) (:func:`~framework.inertia.parameter_scales` with a floor of a thousandth of the group's; the
    reports' errors use a tenth, :func:`~framework.inertia.relative_error`)."""
    out = parameter_scales(theta_true, 1e-3)
    if out is None:
        theta_true = np.asarray(theta_true, dtype=float)
        raise IdentificationError(f"cannot express errors in percent of {np.round(theta_true, 4).tolist()}")
    return out


def weights(sigma: dict, channels) -> np.ndarray:
    """The 12 inverse standard deviations of the model's outputs; channels not used get 0."""
    return inverse_sigmas(sigma, CHANNELS, channels, 3)


def inverse_sigmas(sigma: dict, names, channels, width: int, what: str = "channel") -> np.ndarray:
    """``1 / sigma`` of each of ``names`` repeated ``width`` times (its components), 0 for those not in
    ``channels``; a used channel needs a positive sigma."""
    w = np.zeros(width * len(names))
    for k, name in enumerate(names):
        if name in channels:
            s = float(sigma.get(name, 0.0))
            if not s > 0:
                raise IdentificationError(f"{what} {name!r} is used but its noise sigma is {s}: "
                                          "the likelihood needs a positive standard deviation")
            w[width * k : width * (k + 1)] = 1.0 / s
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


def _at_instants(grid: TrialGrid, values: np.ndarray, axis: int = 0) -> np.ndarray:
    """Node values (nodes on ``axis``) -> ``L^T values``: what sums over every record instant see of them."""
    if grid.diagonal is not None:
        return values * grid.diagonal.reshape((-1,) + (1,) * (values.ndim - axis - 1))
    return np.moveaxis(np.tensordot(grid.L.T, values, axes=([1], [axis])), 0, axis)


def fisher_information(model: SignalModel, grids, theta, w: np.ndarray) -> np.ndarray:
    """``Σ_i J_i^T W J_i`` over every record instant of every trial, ``w`` the 12 inverse sigmas."""
    F = np.zeros((10, 10))
    for grid, (_, J) in zip(grids, predict(model, grids, theta)):
        LJ = _at_instants(grid, J * w[None, :, None]).reshape(-1, 10)
        F += LJ.T @ LJ
    return F


def bound_of(F: np.ndarray, theta_true, samples: int, rank_rtol: float = 1e-9) -> Bound:
    """The Cramér-Rao bound from a Fisher information; a rank-deficient one leaves the parameters
    along its null space undetermined (their bound is infinite: reported as NaN)."""
    scale = scales(theta_true)
    cov, rank, null = _inverse(F, scale, rank_rtol)
    determined = {name: bool(np.linalg.norm(null[k]) < 1e-6) for k, name in enumerate(THETA)}
    std = np.sqrt(np.diag(cov))
    std[~np.array(list(determined.values()))] = np.nan
    percent = 100 * std / parameter_scales(theta_true)  # the reports' scales (inertia.error_scales)
    return Bound(std, percent, cov, F, rank, determined, samples, combinations(null, THETA))


def against_noise(b: Bound, theta, rank_rtol: float = 1e-9) -> tuple[int, dict[str, bool], list[str]]:
    """Rank, determined parameters and undetermined directions of a bound judged against the noise: a direction
    (of the information in the coordinates scaled by :func:`~framework.inertia.parameter_scales` at ``theta``, the
    scales of the reports' relative errors) is determined when its
    Cramér-Rao standard deviation is below 1 (the data fix it to within its parameters' own size), a parameter
    when less than ``NOISY_WEIGHT``² of its unit vector lies in the undetermined directions."""
    scale = parameter_scales(theta)
    if scale is None:  # no scale to judge by (a zero or non-finite mass): nothing is determined
        return 0, {name: False for name in THETA}, ["every direction (the estimate has no scale)"]
    values, vectors = np.linalg.eigh(b.fisher * np.outer(scale, scale))
    keep = values > max(rank_rtol * max(values.max(), 0.0), 1.0)
    null = vectors[:, ~keep]
    determined = {name: bool(np.linalg.norm(null[k]) < NOISY_WEIGHT) for k, name in enumerate(THETA)}
    return int(keep.sum()), determined, combinations(null, THETA)


def _inverse(F: np.ndarray, scale: np.ndarray, rank_rtol: float):
    """Pseudo-inverse of an information matrix in scaled coordinates: (covariance, rank, null space)."""
    values, vectors = np.linalg.eigh(F * np.outer(scale, scale))
    keep = values > rank_rtol * max(values.max(), 0.0)
    cov = ((vectors[:, keep] / values[keep]) @ vectors[:, keep].T) * np.outer(scale, scale)
    return cov, int(keep.sum()), vectors[:, ~keep]


def cramer_rao(model: SignalModel, grids, theta, sigma: dict, channels, rank_rtol: float = 1e-9) -> Bound:
    """The bound of the trials ``grids`` (each sensed at every record instant) at the parameters θ."""
    F = fisher_information(model, grids, theta, model.weights(sigma, channels))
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


@dataclass
class Projected:
    """A dataset seen through its trials' grids: per trial, its base signals at every record instant reduced to
    the nodes (:meth:`TrialGrid.project`: ``c (M, 12)`` and the rest per channel), unweighted, and which
    channels are finite throughout. Computed once per dataset (:func:`project_data`), it serves any
    channels and any number of likelihood evaluations."""

    link: str
    sigma: dict
    parts: list  # per trial: (c (M, 12), rest (12,))
    finite: list  # per trial: (12,) bool

    def weighted(self, w: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """Per trial ``(c, rest)`` of the data weighted by ``w`` (the 12 inverse sigmas; channels with weight 0
        are not used and may be missing)."""
        used = w > 0
        for ok in self.finite:
            if not np.all(ok[used]):
                raise IdentificationError("measured base signals must be finite in every channel used")
        return [(np.where(used, c, 0.0) * w, float(np.sum(np.where(used, rest, 0.0) * w * w)))
                for c, rest in self.parts]


def project_data(model, grids, data: IdentificationData) -> Projected:
    """The dataset's base signals reduced to the grids' nodes (:class:`Projected`)."""
    return data if isinstance(data, Projected) else project_datasets(model, grids, [data])[0]


def project_datasets(model, grids, datasets) -> list[Projected]:
    """:func:`project_data` of several datasets of the same trials, each grid's projection of all of them in
    one product (the interpolation matrix read once, not once per dataset)."""
    signals = []
    for data in datasets:
        check_link(model, data)
        if len(grids) != len(data.trials):
            raise IdentificationError(f"{len(grids)} grids for {len(data.trials)} trials of data")
        signals.append(model.measured(data))
    parts, finite = [[] for _ in datasets], [[] for _ in datasets]
    for k, grid in enumerate(grids):
        ys = [s[k] for s in signals]
        for y in ys:
            if y.shape != (grid.samples, 12):
                raise IdentificationError(f"measured base signals must be shaped ({grid.samples}, 12), got {y.shape}")
        oks = [np.all(np.isfinite(y), axis=0) for y in ys]
        Y = np.empty((grid.samples, 12 * len(ys)))  # every dataset's signals side by side, missing channels 0
        for d, (ok, y) in enumerate(zip(oks, ys)):
            Y[:, 12 * d : 12 * (d + 1)] = y if ok.all() else np.where(ok, y, 0.0)
        c, rest = grid.project(Y)
        for d, ok in enumerate(oks):
            parts[d].append((c[:, 12 * d : 12 * (d + 1)], rest[12 * d : 12 * (d + 1)]))
            finite[d].append(ok)
    return [Projected(data.link, dict(data.noise.sigma), p, f) for data, p, f in zip(datasets, parts, finite)]


def _evaluate_batch(model, grids, thetas, data, jacobian: bool = True):
    """Cost (and, with ``jacobian``, Fisher information and gradient ``J^T W r``) at D parameter vectors
    ``thetas (D, 10)``, each against its own data: ``data`` holds D ``(weighted, w)``, ``weighted`` from
    :meth:`Projected.weighted` (sums over every record instant). Returns ``cost (D,)`` [, ``F (D, 10, 10)``,
    ``g (D, 10)``]."""
    thetas = np.asarray(thetas, dtype=float)
    W = np.array([w for _, w in data])
    cost = np.array([sum(rest for _, rest in weighted) for weighted, _ in data], dtype=float)
    F, g = np.zeros((len(thetas), 10, 10)), np.zeros((len(thetas), 10))
    for k, (grid, out) in enumerate(zip(grids, predict(model, grids, thetas, jacobian))):
        y = out[0] if jacobian else out
        c = np.stack([weighted[k][0] for weighted, _ in data])
        r = c - _at_instants(grid, y * W[:, None, :], axis=1)
        cost += np.einsum("dma,dma->d", r, r)
        if jacobian:
            LJ = _at_instants(grid, out[1] * W[:, None, :, None], axis=1).reshape(len(thetas), -1, 10)
            F += np.matmul(LJ.transpose(0, 2, 1), LJ)
            g += np.matmul(LJ.transpose(0, 2, 1), r.reshape(len(thetas), -1, 1))[:, :, 0]
    return (cost, F, g) if jacobian else cost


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


def costs(model: SignalModel, grids, data, channels, thetas) -> np.ndarray:
    """:func:`cost` at several parameter vectors ``thetas (D, 10)`` (one model call)."""
    projected = project_data(model, grids, data)
    w = model.weights(projected.sigma, channels)
    weighted = projected.weighted(w)
    return _evaluate_batch(model, grids, np.atleast_2d(thetas), [(weighted, w)] * len(np.atleast_2d(thetas)),
                           jacobian=False)


def cost(model: SignalModel, grids, data: IdentificationData, channels, theta) -> float:
    """The weighted sum of squared residuals ``Σ_i |Σ^-1/2 (y_i - h_i(θ))|²`` of ``data`` (its records and
    noise sigmas, or their :func:`project_data`) over every record instant (minus twice the log-likelihood,
    up to a constant)."""
    return float(costs(model, grids, data, channels, np.asarray(theta, dtype=float)[None])[0])


def _target(theta, F, g, rank_rtol, step):
    """The target of a step from θ: the Gauss-Newton point along determined directions only (in θ's own
    units, :func:`_units`), or what ``step`` makes of it."""
    d = _units(theta)
    target = theta + _truncated_step(F * np.outer(d, d), g * d, rank_rtol) * d
    return target if step is None else step(theta, F, target)


def _gauss_newton(theta0, max_iterations: int, tol: float, rank_rtol: float, step):
    """The iteration of :func:`maximum_likelihood` as a generator: it yields ``("full", θ)`` for the cost,
    Fisher information and gradient at θ (sent back as a tuple) and ``("cost", θ)`` for the cost alone (sent
    back as a float), and returns the :class:`Fit`. Written so, many noise draws iterate in lockstep, their
    evaluations batched (:func:`_drive`); each draw's iterates are those it would have alone."""
    theta = np.asarray(theta0, dtype=float).copy()
    cost, F, g = yield "full", theta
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
        # Levenberg-Marquardt: damped until the cost falls; stalled when no damping up to 1e8 lowers it
        damping = 1e-6
        while (yield "cost", candidate) >= cost:
            damping *= 10
            candidate = _target(theta, F + damping * np.diag(np.diag(F)), g, rank_rtol, step) if damping <= 1e8 \
                else None
            if candidate is None:
                break
        if candidate is None:
            status = "stalled"
            break
        theta = candidate
        cost, F, g = yield "full", theta
    cov, rank, _ = _inverse(F, _units(theta), rank_rtol)
    return Fit(theta, cov, cost, it, status == "converged", rank, status, decrement)


def _drive(model, grids, problems) -> list:
    """Run generators like :func:`_gauss_newton` side by side: ``problems`` holds ``(generator, weighted, w)``;
    each round evaluates every pending request in one batched model call per kind. Returns their results."""
    results, pending = [None] * len(problems), {}
    for k, (gen, _, _) in enumerate(problems):
        pending[k] = next(gen)
    while pending:
        answers = {}
        for kind in ("full", "cost"):
            keys = [k for k, (what, _) in pending.items() if what == kind]
            if keys:
                thetas = np.array([pending[k][1] for k in keys])
                out = _evaluate_batch(model, grids, thetas, [problems[k][1:] for k in keys], kind == "full")
                for j, k in enumerate(keys):
                    answers[k] = (float(out[0][j]), out[1][j], out[2][j]) if kind == "full" else float(out[j])
        for k, answer in answers.items():
            try:
                pending[k] = problems[k][0].send(answer)
            except StopIteration as stop:
                results[k] = stop.value
                del pending[k]
    return results


def maximum_likelihood(model: SignalModel, grids, data: IdentificationData, channels, theta0,
                       max_iterations: int = 40, tol: float = 1e-8, rank_rtol: float = 1e-12, step=None) -> Fit:
    """The θ that makes the modelled base signals match ``data``'s records best, weighted by its noise.

    ``grids``: one per trial of ``data`` (:func:`grids_of`); ``data`` may be given as its :func:`project_data`;
    ``channels``: the signals used (:data:`DATA`). Gauss-Newton from ``theta0`` with a Levenberg-Marquardt
    safeguard (damped until the cost falls). Directions whose information (in the estimate's own units) is
    below ``rank_rtol`` of the largest are not stepped along: the data do not determine them, and the model's
    curvature would otherwise let the estimate drift along them fitting the noise. ``step(theta, F, target)
    -> theta_new`` replaces the plain step to ``target`` (e.g. by the nearest physical body; ``None`` when it
    fails). Converged when the undamped step's squared length in the Fisher metric (the Newton decrement) is
    below ``tol``. The data enter once, projected onto the nodes: each iteration costs a model evaluation at
    the nodes, whatever the record length. :func:`maximum_likelihood_many` does many datasets at once.
    """
    return maximum_likelihood_many(model, grids, [data], channels, [theta0], max_iterations, tol, rank_rtol,
                                   [step])[0]


def maximum_likelihood_many(model: SignalModel, grids, datasets, channels, starts, max_iterations: int = 40,
                            tol: float = 1e-8, rank_rtol: float = 1e-12, steps=None) -> list[Fit]:
    """:func:`maximum_likelihood` on each of ``datasets`` (same trials, e.g. noise draws) from its start (and
    with its ``steps``), the Gauss-Newton iterations side by side so that the model is evaluated for all of
    them in one call per round; each fit is the one :func:`maximum_likelihood` gives alone."""
    problems = []
    for data, start, step in zip(datasets, starts, steps or [None] * len(datasets), strict=True):
        projected = project_data(model, grids, data)
        w = model.weights(projected.sigma, channels)
        problems.append((_gauss_newton(start, max_iterations, tol, rank_rtol, step), projected.weighted(w), w))
    return _drive(model, grids, problems)


def _physical_step(last: dict):
    """The constrained step of :func:`physical_maximum_likelihood`; the last projection goes into ``last``."""
    def step(theta, F, target):
        fit = nearest_physical(target, F, space="theta", prior=theta if is_physical(theta) else None)
        last["fit"] = fit
        if not fit.solved and np.allclose(fit.theta, theta, rtol=1e-12, atol=0):
            return None  # IPOPT failed and handed back the start: no step, not an optimum
        return fit.theta
    return step


def physical_maximum_likelihood(model: SignalModel, grids, data: IdentificationData, channels, start,
                                max_iterations: int = 40) -> Fit:
    """Maximum likelihood over physically consistent bodies: each Gauss-Newton step is the nearest
    physical body, in the Fisher metric, to the unconstrained step (a constrained Gauss-Newton; at its
    fixed point the constrained optimality conditions of the likelihood hold). The estimate is always
    physical; ``fit.projection`` (the last step's) says which directions came from the prior (the previous
    iterate) rather than the data."""
    return physical_maximum_likelihood_many(model, grids, [data], channels, [start], max_iterations)[0]


def physical_maximum_likelihood_many(model: SignalModel, grids, datasets, channels, starts,
                                     max_iterations: int = 40) -> list[Fit]:
    """:func:`physical_maximum_likelihood` on each of ``datasets`` from its start, side by side
    (:func:`maximum_likelihood_many`)."""
    lasts = [{} for _ in datasets]
    starts = [s if is_physical(s) else
              nearest_physical(s, np.diag(1 / scales(np.abs(s) + 1e-12) ** 2), space="theta").theta for s in starts]
    fits = maximum_likelihood_many(model, grids, datasets, channels, starts, max_iterations,
                                   steps=[_physical_step(l) for l in lasts])
    for fit, last in zip(fits, lasts):
        fit.projection = last.get("fit")
    return fits
