"""The momentum-conservation (MC) and equations-of-motion (EM) regressors.

For the unknown body U (everything else known), each sample gives six
equations linear in the unknowns, all in U's frame Σ_U (origin p_U):

    φ = (1/m_U, a_U (3), I_U# = (I11, I12, I13, I22, I23, I33))

MC (paper Eqs. 15, 20, 24), from zero total momentum::

    -v_U = P_K (1/m_U) + [ω_U x] a_U
    -L_K =               [P_K x] a_U + [# ω_U] I_U#

EM (paper Eqs. 33, 43, 46), from zero external force and torque::

    -a_U = f_K (1/m_U) + ([ω̇_U x] + [ω_U x]^2) a_U
     n_K =               [f_K x] a_U + ([# ω̇_U] + [ω_U x][# ω_U]) I_U#

with K every body but U: ``P_K = Σ m_k ṙ_k``, ``L_K = Σ (I_k ω_k + m_k (r_k - p_U) x ṙ_k)``,
``f_K = Σ m_k r̈_k``, ``n_K = -Σ (I_k ω̇_k + ω_k x I_k ω_k + (r_k - p_U) x m_k r̈_k)``.
``v_U``, ``a_U`` are the velocity and acceleration of U's frame origin.

Inputs are *measurements*, not the simulator's state: the base velocities and
accelerations expressed in the base frame (``^B ṗ_B``, ``^B ω_B``, ``^B p̈_B``,
``^B ω̇_B``) and the joint angles, rates and accelerations (reaction wheels are
joints: their measured speeds and accelerations enter as any joint's, so MC
holds with the wheels' momentum included).

With thrusters (:data:`EXTERNAL`) the momentum is no longer zero and the wrench not zero: the
commanded thruster wrench ``F``, ``N`` (base frame, torque about the base origin) and its impulse
``P(t) = P(0) + ∫F dt``, ``L`` (the total angular momentum about the base origin, base frame) are
inputs too. MC then replaces ``P_K`` by ``P_K - P`` and ``L_K`` by ``L_K - (L - p_U x P)``, EM
``f_K`` by ``f_K - F`` and ``n_K`` by ``n_K + N - p_U x F`` (the moments moved from the base
origin to U's frame origin): still linear in φ. The kinematics are
evaluated with the base at the origin and aligned with the evaluation frame:
every term is a relative position or is re-expressed in Σ_U, so the base pose
in Σ_I is not needed. MC and EM share everything but the last step.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .. import dynamics as dyn
from ..compiled import Columns, Evaluator
from ..errors import IdentificationError
from ..layout import StateLayout
from ..inertia import PHI_NAMES as PARAMETERS  # φ's coordinates: the regressors' columns, in this order
from ..model import Robot, _structure_key
from ..sensing import quat_matrix, rotate
from ..spatial import skew

MEASUREMENTS = ("q", "qd", "qdd", "v_B", "w_B", "a_B", "alpha_B")  # layout of one sample, in this order
# with thrusters, after those: the commanded wrench on the base and its impulse, base frame (3 each)
EXTERNAL = ("F_B", "N_B", "P_B", "L_B")


def measurement_names(external: bool = False) -> tuple[str, ...]:
    """The signals of one measurement row, in order: :data:`MEASUREMENTS`, then with thrusters :data:`EXTERNAL`."""
    return MEASUREMENTS + EXTERNAL if external else MEASUREMENTS


def measurement_widths(n: int, external: bool = False) -> dict[str, int]:
    """Each signal's columns in one measurement row of a robot with ``n`` joints, in the row's order: ``n`` for
    the joint signals, 3 for every other."""
    return {name: n if name in ("q", "qd", "qdd") else 3 for name in measurement_names(external)}



def hash_matrix(v):
    """``[# v]`` (paper Eq. 22): ``[# v] I# = I v`` for a symmetric I."""
    z = 0
    return ca.vertcat(
        ca.horzcat(v[0], v[1], v[2], z, z, z),
        ca.horzcat(z, v[0], z, v[1], v[2], z),
        ca.horzcat(z, z, v[0], z, v[1], v[2]),
    )


def measurement_size(n: int, external: bool = False) -> int:
    return sum(measurement_widths(n, external).values())


def build_regressors(desc, unknown: int, external: bool = False) -> ca.Function:
    """CasADi function ``(measurement, params) -> (A_MC, y_MC, A_EM, y_EM)``, each A 6 x 10 (``external``: the
    measurement row ends with the thrusters' wrench and impulse, :data:`EXTERNAL`)."""
    nb, n = len(desc.bodies), len(desc.bodies) - 1
    meas = ca.SX.sym("measurement", measurement_size(n, external))
    params = ca.SX.sym("params", dyn.PARAMS_PER_BODY * nb)
    outputs = regressor_expressions(desc, unknown, meas, params, external)
    return ca.Function("regressors", [meas, params], outputs, ["measurement", "params"],
                       ["A_MC", "y_MC", "A_EM", "y_EM"], {"cse": True})


def regressor_expressions(desc, unknown: int, meas, params, external: bool = False) -> list:
    """``[A_MC, y_MC, A_EM, y_EM]`` as expressions of the symbols ``meas`` and ``params`` (and of the
    description's geometry, which may itself be symbolic); ``external``: with the thrusters' wrench and impulse."""
    nb, n = len(desc.bodies), len(desc.bodies) - 1
    q, qd, qdd = meas[0:n], meas[n : 2 * n], meas[2 * n : 3 * n]
    v_B, w_B, a_B, alpha_B = (meas[3 * n + 3 * k : 3 * n + 3 * k + 3] for k in range(4))
    x = ca.vertcat(ca.SX.zeros(3), ca.DM([0, 0, 0, 1]), q, v_B, w_B, qd)
    tree = dyn.build_tree(desc, x, params)
    A = dyn.accelerations(tree, qd, dyn.base_acceleration(x, n, ca.vertcat(a_B, alpha_B)), qdd)

    # the unknown body's frame: origin velocity and acceleration, angular velocity and acceleration
    u = unknown
    R_U, p_U = tree.R[u], tree.p[u]
    w_U, dw_U = tree.V[u][3:6], A[u][3:6]
    v_U = tree.V[u][0:3] + ca.cross(w_U, p_U)
    a_U = dyn.point_acceleration(tree.V[u], A[u], p_U)

    # the known bodies K: linear and angular momentum, inertial force and moment (about p_U)
    P_K, L_K, f_K, n_K = ca.SX.zeros(3), ca.SX.zeros(3), ca.SX.zeros(3), ca.SX.zeros(3)
    for k in range(nb):
        if k == u:
            continue
        m, c, I = tree.mass[k], tree.com[k], tree.inertia[k]
        w, dw = tree.V[k][3:6], A[k][3:6]
        rd = tree.V[k][0:3] + ca.cross(w, c)
        rdd = dyn.point_acceleration(tree.V[k], A[k], c)
        P_K += m * rd
        L_K += I @ w + m * ca.cross(c - p_U, rd)
        f_K += m * rdd
        n_K -= I @ dw + ca.cross(w, I @ w) + m * ca.cross(c - p_U, rdd)
    if external:  # the known impulse and wrench (base frame = Σ_I here, moments about the base origin = O)
        F, N, P, L = (meas[3 * n + 12 + 3 * k : 3 * n + 15 + 3 * k] for k in range(4))
        P_K, L_K = P_K - P, L_K - (L - ca.cross(p_U, P))
        f_K, n_K = f_K - F, n_K + N - ca.cross(p_U, F)

    # everything in Σ_U
    to_U = R_U.T
    P_K, L_K, f_K, n_K = to_U @ P_K, to_U @ L_K, to_U @ f_K, to_U @ n_K
    v_U, a_U, w_U, dw_U = to_U @ v_U, to_U @ a_U, to_U @ w_U, to_U @ dw_U
    W, dW = skew(w_U), skew(dw_U)
    Z31, Z36 = ca.SX.zeros(3, 1), ca.SX.zeros(3, 6)
    A_mc = ca.vertcat(ca.horzcat(P_K, W, Z36), ca.horzcat(Z31, skew(P_K), hash_matrix(w_U)))
    y_mc = ca.vertcat(-v_U, -L_K)
    A_em = ca.vertcat(
        ca.horzcat(f_K, dW + W @ W, Z36),
        ca.horzcat(Z31, skew(f_K), hash_matrix(dw_U) + W @ hash_matrix(w_U)),
    )
    y_em = ca.vertcat(-a_U, n_K)
    return [ca.densify(e) for e in (A_mc, y_mc, A_em, y_em)]


class Regressors:
    """MC and EM regressors of ``robot`` for the unknown body carrying ``link``.

    ``robot`` supplies the known bodies' parameters; those of the unknown body
    are never read (test: changing them changes nothing).
    """

    def __init__(self, robot: Robot, link: str):
        desc = robot.description
        if link not in desc.frames:
            raise IdentificationError(f"{robot.name}: no link named {link!r} to identify (links: {', '.join(desc.frames)})")
        body = desc.frames[link].body
        frame = desc.frames[link]
        if body == 0:
            raise IdentificationError(f"{robot.name}: the unknown body cannot be the base ({link!r}); the base is known")
        if np.any(frame.xyz != 0) or np.any(frame.R != np.eye(3)):
            raise IdentificationError(f"{robot.name}: link {link!r} is fixed to body {desc.bodies[body].name!r}; "
                                      f"identify that body instead")
        self.robot, self.link, self.body = robot, link, body
        self.external = robot.thrusters is not None
        self.measurements = measurement_names(self.external)  # the columns of a measurement row, by signal
        # the point function from the library of its map (stack's): one compile for both
        self._call = Evaluator(self._columns("regressors").point, {1: robot.params}).call

    @property
    def n(self) -> int:
        return self.robot.n

    def sample(self, measurement) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A_MC, y_MC, A_EM, y_EM)`` for one measurement vector (layout :attr:`measurements`)."""
        return self._call(measurement)

    def stack(self, measurements, method: str) -> tuple[np.ndarray, np.ndarray]:
        """Stacked ``(A, y)`` of one method ("MC" or "EM") over measurement rows ``(N, 3n+12)`` (with thrusters
        ``3n+24``: :attr:`measurements`)."""
        measurements = self._checked(measurements)
        if method not in METHODS:
            raise IdentificationError(f"unknown method {method!r} (MC or EM)")
        return self.stacks(measurements)[method]

    def stacks(self, measurements) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """``{method: (A, y)}`` of :meth:`stack`, both methods from one compiled call."""
        out = self._columns("regressors")(self._checked(measurements))
        return {m: (out[2 * k].reshape(-1, out[2 * k].shape[-1]), out[2 * k + 1].reshape(-1))
                for k, m in enumerate(METHODS)}

    def _checked(self, measurements) -> np.ndarray:
        measurements = np.atleast_2d(np.asarray(measurements, dtype=float))
        size = measurement_size(self.n, self.external)
        if measurements.shape[1] != size:
            raise IdentificationError(
                f"measurements need {size} columns ({', '.join(self.measurements)}), got {measurements.shape[1]}")
        if not np.all(np.isfinite(measurements)):
            raise IdentificationError("measurements contain NaN or inf")
        return measurements

    def regressor_jacobians(self, measurements, method: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The outputs of :func:`build_regressor_jacobian` at every row of ``measurements`` (N, 3n+12), in one
        compiled call per 256 rows: ``A (N, 6, 10)``, ``y (N, 6)`` and ``J (N, 66, k)`` (C-contiguous), the
        Jacobian's columns
        restricted to the ``k`` measurements of :meth:`jacobian_columns`. Both methods are evaluated (one
        function: :func:`build_regressor_jacobians`); :meth:`regressor_jacobians_by_method` gives both."""
        if method not in METHODS:
            raise IdentificationError(f"unknown method {method!r} (MC or EM)")
        return self.regressor_jacobians_by_method(measurements)[method]

    def regressor_jacobians_by_method(self, measurements) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """``{method: (A, y, J)}`` of :meth:`regressor_jacobians`, MC and EM from one compiled call per 256 rows."""
        out = self._columns("regressor_jacobians")(np.atleast_2d(np.asarray(measurements, dtype=float)))
        return {m: tuple(out[3 * k : 3 * k + 3]) for k, m in enumerate(METHODS)}

    def jacobian_columns(self, method: str) -> np.ndarray:
        """The measurement columns (layout :data:`MEASUREMENTS`) of ``method``'s Jacobian in
        :meth:`regressor_jacobians`: those of the (dense) output of :func:`build_regressor_jacobian`."""
        if method not in METHODS:
            raise IdentificationError(f"unknown method {method!r} (MC or EM)")
        return _regressor_jacobians(self.robot.description, self.robot.hand, self.body, self.external)[1][method]

    def _columns(self, name: str) -> Columns:
        """The compiled caller of the ``name`` function ("regressors" or "regressor_jacobians") on many
        measurement rows at once."""
        calls = self.__dict__.setdefault("_column_calls", {})
        if name not in calls:
            desc = self.robot.description
            key = (_structure_key(desc, self.robot.hand), self.body, name, self.robot.params.tobytes(), self.external)
            if key not in _COLUMNS_CACHE:
                f = build_regressors(desc, self.body, self.external) if name == "regressors" else \
                    _regressor_jacobians(desc, self.robot.hand, self.body, self.external)[0]
                # the Jacobians C-ordered, (N, 66, k): the stacks' layout; 32 points a call, as their buffers
                # (32 KB a point) stay in the core's cache (256: 8 MB, the map's call a third slower, measured)
                jacobians = name == "regressor_jacobians"
                _COLUMNS_CACHE[key] = Columns(f, 32 if jacobians else 256, {1: self.robot.params}, "regressors",
                                              c_order=jacobians)
            calls[name] = _COLUMNS_CACHE[key]
        return calls[name]


# --- noise propagation through the regressors (used by :mod:`.regression`) ---------------------

METHODS = ("MC", "EM")
_COLUMNS_CACHE: dict[tuple, Columns] = {}
_JACOBIANS_CACHE: dict[tuple, tuple] = {}


def _method_expressions(desc, unknown: int, method: str, external: bool = False):
    """Symbols ``(measurement, params)`` and the method's ``(A, y)`` as expressions of them."""
    if method not in METHODS:
        raise IdentificationError(f"unknown method {method!r} (MC or EM)")
    f = build_regressors(desc, unknown, external)
    meas = ca.SX.sym("measurement", f.size1_in(0))
    params = ca.SX.sym("params", f.size1_in(1))
    offset = {"MC": 0, "EM": 2}[method]
    out = f(meas, params)
    return meas, params, out[offset], out[offset + 1]


def build_regressor_jacobian(desc, unknown: int, method: str, external: bool = False) -> ca.Function:
    """CasADi function ``(measurement, params) -> (A, y, J)`` of one method.

    ``J`` ((6*11) x (3n+12)) is the Jacobian of the augmented rows ``a = [A, -y]`` (6 x 11, so that
    ``a @ [phi; 1]`` is the residual) with respect to the measurement: row ``k*6 + j`` holds
    ``d a[j, k] / d measurement`` (``vec`` order). It does not depend on ``phi``: the residual's
    Jacobian at any ``phi`` is ``sum_k [phi; 1]_k  J[k*6:(k+1)*6]``.
    """
    meas, params, A, y = _method_expressions(desc, unknown, method, external)
    J = ca.jacobian(ca.vec(ca.horzcat(A, -y)), meas)
    return ca.Function(f"regressor_jacobian_{method}", [meas, params], [ca.densify(A), ca.densify(y), ca.densify(J)],
                       ["measurement", "params"], ["A", "y", "J"], {"cse": True})


def build_regressor_jacobians(desc, unknown: int,
                              external: bool = False) -> tuple[ca.Function, dict[str, np.ndarray]]:
    """CasADi function ``(measurement, params) -> (A_MC, y_MC, J_MC, A_EM, y_EM, J_EM)`` of both methods
    (outputs of :func:`build_regressor_jacobian`, ``J`` restricted to the method's columns), and those columns
    by method: the measurement columns of ``J``'s (dense) output.

    One function for both: they share the kinematics and most of its derivatives (19k operations against 8.8k
    and 15.6k apart, for the paper's robot); each output is the same expression as in the method's own function.
    ``J`` is not transposed: its entries in column-major order take the derivatives one measurement at a time,
    and CasADi orders the generated code by its outputs, so few values are live at once (with ``J^T`` the
    function compiles in twice the time: 4.4 s against 2.3 s at -O1, measured)."""
    outputs, names, columns = [], [], {}
    for method in METHODS:
        f = build_regressor_jacobian(desc, unknown, method, external)
        if not outputs:
            symbols = f.sx_in()
        A, y, J = f.call(symbols)
        columns[method] = np.flatnonzero(np.array(f.sparsity_out(2)).any(axis=0))
        outputs += [A, y, J[:, [int(c) for c in columns[method]]]]
        names += [f"A_{method}", f"y_{method}", f"J_{method}"]
    return ca.Function("regressor_jacobians", symbols, outputs, ["measurement", "params"], names,
                       {"cse": True}), columns


def _regressor_jacobians(desc, hand: str, unknown: int,
                         external: bool = False) -> tuple[ca.Function, dict[str, np.ndarray]]:
    """:func:`build_regressor_jacobians`, built once per structure and unknown body."""
    key = (_structure_key(desc, hand), unknown, external)
    if key not in _JACOBIANS_CACHE:
        _JACOBIANS_CACHE[key] = build_regressor_jacobians(desc, unknown, external)
    return _JACOBIANS_CACHE[key]


def mc_measurement(x, n: int) -> np.ndarray:
    """The MC measurement (layout of :data:`framework.identification.regressors.MEASUREMENTS`) of a state, or one
    row per state of ``x`` (K, nx): ``q``, ``q_dot``, and ``v_B``, ``w_B`` turned from Σ_I into the base frame;
    the accelerations, which the MC equations do not use, are zero."""
    x = np.asarray(x, dtype=float)
    X = StateLayout(n).view(np.atleast_2d(x))
    to_base = quat_matrix(X.quat_B).transpose(0, 2, 1)  # quat_B: base frame -> Σ_I
    zeros = np.zeros((len(X.q), n))
    out = np.hstack([X.q, X.qd, zeros, rotate(to_base, X.v_B), rotate(to_base, X.w_B), np.zeros((len(X.q), 6))])
    return out if x.ndim == 2 else out[0]
