"""Coordinated control of a free-flying robot: the hand task and the base, with the base's own actuators.

The arm's joints, the reaction wheels and the thrusters (:mod:`framework.actuators`) act together. With
``ν = [v_B, w_B, q̇]`` (wheels among the joints) and the model's ``H ν̇ + c = [F_B; N_B; τ]`` (the external
force and torque about the base origin, in Σ_I: the thrusters'), the controller, at the measured state,
solves one linear system for ``ν̇`` (15 rows for the paper's six joints and three wheels):

    J_h ν̇ = a_ref - J̇_h ν                          the hand: resolved acceleration (a_ref as the RAC's)
    ẇ_B = α_ref = -Kd_b w_B - Kp_b φ_B               the base attitude (``base`` = attitude, pose), or
    q̈_wheel = 0                                      the wheels held at their speed (``base`` = free)
    v̇_B = a_ref_B = -Kd_b v_B - Kp_b (r_B - r_B0)     the base position (``base`` = pose: the thrusters), or
    (H ν̇ + c)_force = 0                              no force on the base (free, attitude)
    (H ν̇ + c)_torque = 0                             no torque on the base: the wheels give it (every mode)

and sends ``[τ; f; n] = H ν̇ + c``, the base part re-expressed in the base frame as the thrusters' wrench.
``J_h`` is the hand's Jacobian in all coordinates and ``φ_B`` the rotation vector of ``R_B R_B0^T`` (``r_B0``,
``R_B0``: the base's pose at :meth:`CoordinatedControl.reset`). With ``base = "free"`` it is the paper's
resolved acceleration control of the free-floating robot with the wheels locked (the generalized Jacobian
``J*``); with ``"attitude"``, eliminating ``ν̇_B`` from the base rows gives ``J*`` extended by the wheels'
columns with the base attitude as three more task rows. Written with the dynamics rather than zero momentum,
it holds as well when thrusters change the momentum.

``jacobian = "fixed_base"`` is the conventional baseline beside it: each subsystem controlled as if the other
were still. The arm by resolved acceleration with the fixed-base Jacobian and the fixed-base inverse dynamics
(the base motion ignored, the wheels locked), the base by its PD through the wheels (torque) and the thrusters
(force) with the whole robot locked as its model (``H_b [a_ref_B; α_ref]``).

Limits: the joint torque limit of ``[control]`` clips the arm's torques; each wheel's torque is clipped to its
``max_torque``, and a wheel at its ``max_speed`` gets no torque that would speed it up further; the thrusters
deliver what their limits allow (an ideal wrench clipped per component; a layout mixed,
:meth:`~framework.actuators.Thrusters.realise`). Every command reports ``saturated`` (the arm's torque limit),
``wheel_saturated`` and ``thruster_saturated``.

The law is one compiled CasADi function of ``(t, x)`` and its numeric inputs (the model's parameters, the path,
the gains, the base's start pose, the mode and the limits), written once: the controller's own call evaluates
it (then mixes a thruster layout's forces), and the loop fuses it with the plant (:meth:`compiled_law`).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from framework.compiled import CompiledFunctions, Evaluator
from framework.config import Key
from framework.dynamics import position_rate
from framework.holds import wheel_axes
from framework.model import Robot
from framework.spatial import quat_to_matrix

from .compiled_rac import _path_expressions, _rotation_vector, path_vector
from .loop import CompiledLaw
from .paths import StraightLinePath
from .rac import ControlSettings

BASES = ("free", "attitude", "pose")
JACOBIANS = ("coordinated", "fixed_base")
SELECTORS = {"free": (1.0, 0.0), "attitude": (0.0, 0.0), "pose": (0.0, 1.0)}  # (wheels locked, thrusters on)
_CACHE: dict[tuple, CompiledFunctions] = {}


def _solve(A, b):
    """``A z = b`` (A square), or the minimum-norm solution (more unknowns than rows)."""
    return ca.solve(A, b) if A.size1() == A.size2() else A.T @ ca.solve(A @ A.T, b)


def _terms(robot: Robot, x, params):
    """The hand's pose and twist, its Jacobian ``J_h`` in all coordinates and drift ``J̇_h ν``, the mass matrix
    ``H`` and nonlinear term ``c``, and the fixed-base Jacobian with its drift, as expressions."""
    p, R, twist = robot.symbolic("hand_state")(x, params)
    H_b, H_bm, H_m, c = robot.symbolic("inertia_blocks")(x, params)
    J, J_dot_qd = robot.symbolic("fixed_base_jacobian")(x, params)
    lay = robot.layout
    J_h = ca.jacobian(twist, x[lay.velocity])
    drift = ca.jacobian(twist, x[lay.position]) @ position_rate(x, robot.n)
    return p, R, twist, J_h, drift, ca.vertcat(ca.horzcat(H_b, H_bm), ca.horzcat(H_bm.T, H_m)), c, J, J_dot_qd


def _command(robot: Robot, jacobian: str, H, c, J_h, drift, J, J_dot_qd, a_ref, base_ref, R_B, lock, thrust):
    """``Q = [F_B; N_B; τ]`` of the coordinated law (module docstring; ``lock``, ``thrust``: the mode's selectors)
    or of the fixed-base baseline."""
    n, nv, W, arm = robot.n, robot.layout.nv, list(robot.wheels), list(robot.arm)
    E = ca.DM.eye(nv)
    if jacobian == "coordinated":
        X = [lock * E[[6 + j for j in W], :] + (1 - lock) * E[3:6, :]] if W else []
        Y = thrust * E[0:3, :] + (1 - thrust) * H[0:3, :]
        A = ca.vertcat(J_h, *X, Y, H[3:6, :])
        b = ca.vertcat(a_ref - drift, *([(1 - lock) * base_ref[3:6]] if W else []),
                       thrust * base_ref[0:3] - (1 - thrust) * c[0:3], -c[3:6])
        return H @ _solve(A, b) + c
    qdd_arm = _solve(J[:, arm], a_ref - J_dot_qd)
    tau = H[6:, 6:] @ ca.vertcat(*[qdd_arm[arm.index(j)] if j in arm else ca.SX(0) for j in range(n)]) + c[6:]
    wrench = H[0:6, 0:6] @ base_ref  # the locked robot's [F; N] about the base origin, Σ_I
    if W:  # a wheel's torque reacts on the base about its axis (the minimum norm for more than three)
        wheel = -_solve(R_B @ ca.DM(wheel_axes(robot)), wrench[3:6])
        tau = ca.vertcat(*[lock * tau[j] + (1 - lock) * wheel[W.index(j)] if j in W else tau[j] for j in range(n)])
    return ca.vertcat(thrust * wrench[0:3], ca.SX.zeros(3), tau)


def _limited(robot: Robot, Q, x, R_B, thrust, limits):
    """The plant's input within the limits, and the input before them: ``(u, raw)``."""
    n, W, k = robot.n, list(robot.wheels), len(robot.wheels)
    arm_limit, wheel_torque, wheel_speed = limits[0:n], limits[n : n + k], limits[n + k : n + 2 * k]
    speed, raw, u = robot.layout.view(x).qd, Q[6:], []
    for j in range(n):
        if j in W:
            w = W.index(j)
            value = ca.fmin(ca.fmax(raw[j], -wheel_torque[w]), wheel_torque[w])
            value = ca.if_else(ca.logic_and(ca.fabs(speed[j]) >= wheel_speed[w], value * speed[j] > 0), 0, value)
        else:
            value = ca.fmin(ca.fmax(raw[j], -arm_limit[j]), arm_limit[j])
        u.append(value)
    u = ca.vertcat(*u)
    if robot.thrusters is None:
        return u, raw
    wanted = thrust * ca.vertcat(R_B.T @ Q[0:3], R_B.T @ Q[3:6])
    bound = limits[n + 2 * k :]
    return ca.vertcat(u, ca.fmin(ca.fmax(wanted, -bound), bound)), ca.vertcat(raw, wanted)


def law_function(robot: Robot, jacobian: str) -> tuple[ca.Function, ca.Function]:
    """``coordinated_law(t, x, params, path, Kp, Kd, Kp_b, Kd_b, target, mode, limits) -> (u, e, raw)`` compiled, and
    as an expression: the plant's input within the limits, the hand error ``[p - p_d; phi]`` and the input before
    the limits; ``target`` the base's start pose ``[r_B0; vec(R_B0)]``, ``mode`` the selectors ``(lock, thrust)``
    of :data:`SELECTORS`, ``limits`` those of :meth:`CoordinatedControl.law_inputs`. Built once per structure
    (wheels and thrusters) and Jacobian: every mode and model is one function."""
    key = (id(robot._functions), robot.wheels, robot.thrusters is not None, jacobian)
    if key not in _CACHE:
        n, k = robot.n, len(robot.wheels)
        t, x, params = ca.SX.sym("t"), ca.SX.sym("x", robot.nx), ca.SX.sym("params", robot.params.size)
        path, target, mode = ca.SX.sym("path", 20), ca.SX.sym("target", 12), ca.SX.sym("mode", 2)
        Kp, Kd, Kp_b, Kd_b = (ca.SX.sym(name, 6, 6) for name in ("Kp", "Kd", "Kp_b", "Kd_b"))
        limits = ca.SX.sym("limits", n + 2 * k + 6)
        p, R, twist, J_h, drift, H, c, J, J_dot_qd = _terms(robot, x, params)
        p_d, R_d, twist_d, accel_d = _path_expressions(t, path)
        error = ca.vertcat(p - p_d, _rotation_vector(R @ R_d.T))
        a_ref = accel_d - Kd @ (twist - twist_d) - Kp @ error
        view = robot.layout.view(x)
        R_B = quat_to_matrix(view.quat_B)
        base_error = ca.vertcat(view.r_B - target[0:3], _rotation_vector(R_B @ ca.reshape(target[3:12], 3, 3).T))
        base_ref = -Kd_b @ ca.vertcat(view.v_B, view.w_B) - Kp_b @ base_error
        Q = _command(robot, jacobian, H, c, J_h, drift, J, J_dot_qd, a_ref, base_ref, R_B, mode[0], mode[1])
        u, raw = _limited(robot, Q, x, R_B, mode[1], limits)
        f = ca.Function("coordinated_law", [t, x, params, path, Kp, Kd, Kp_b, Kd_b, target, mode, limits],
                        [u, error, raw], {"cse": True})
        _CACHE[key] = CompiledFunctions([f], f"coordinated-{jacobian}")
    return _CACHE[key]["coordinated_law"], _CACHE[key].symbolic["coordinated_law"]


def _check(outputs: list, arm, wheels, thrusters) -> tuple[np.ndarray, dict]:
    """Where the compiled law stands for the controller's call (where it is finite), and the steps' diagnostics:
    which limits cut the command. ``arm``, ``wheels``, ``thrusters``: the columns of the input that are theirs
    (a row per run, all alike)."""
    u, _, raw = outputs
    cut = np.abs(u - raw) > 1e-12 * np.maximum(np.abs(raw), 1.0)
    return np.isfinite(u).all(axis=1), {
        "saturated": cut[:, arm[0].astype(int)].any(axis=1).astype(float),
        "wheel_saturated": cut[:, wheels[0].astype(int)].any(axis=1).astype(float),
        "thruster_saturated": cut[:, thrusters[0].astype(int)].any(axis=1).astype(float)}


class CoordinatedControl:
    """The hand task and the base, with the arm, the reaction wheels and the thrusters (module docstring).

    Parameters
    ----------
    model : Robot
        The controller's own model (nominal, identified or true), with the plant's wheels and thrusters.
    path : callable ``t -> HandTarget``
        Desired hand motion in Σ_I (:class:`~controllers.paths.StraightLinePath`).
    settings : ControlSettings
        The hand's gains, the base's (``base_gains``; None: the hand's) and the arm's torque limit.
    base : {"free", "attitude", "pose"}
        What it holds besides the hand: nothing (wheels held at their speed), the base attitude (wheels), or
        the base attitude and position (wheels and thrusters).
    jacobian : {"coordinated", "fixed_base"}
        One system for everything, or the decoupled fixed-base baseline.
    """

    continuous = True  # after reset (the base's start pose), a pure function of (t, x)
    SERIES = ("wheel_saturated", "thruster_saturated")
    OPTIONS = {
        "base": Key("str", "attitude", choices=BASES, doc="what it holds besides the hand: free (nothing, wheels "
                    "held at their speed), attitude (reaction wheels) or pose (wheels and thrusters)"),
        "jacobian": Key("str", "coordinated", choices=JACOBIANS,
                        doc="coordinated (one system: hand, base and the unactuated dynamics) or fixed_base (the "
                            "decoupled baseline: the arm as if the base were still, the base as if the arm were)"),
    }

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings: ControlSettings):
        """The built-in ``coordinated`` of a control study: its options and the study's shared settings."""
        return cls(model, path, settings, options["base"], options["jacobian"])

    def __init__(self, model: Robot, path, settings: ControlSettings, base: str = "attitude",
                 jacobian: str = "coordinated"):
        if base not in BASES or jacobian not in JACOBIANS:
            raise ValueError(f"base must be one of {', '.join(BASES)} and jacobian one of {', '.join(JACOBIANS)}, "
                             f"got {base!r}, {jacobian!r}")
        if len(model.wheels) not in (0, 3) or (base != "free" and not model.wheels):
            raise ValueError(f"{model.name}: coordinated control needs three reaction wheels ([robot] wheels; none "
                             f"for base = 'free'), the robot has {len(model.wheels)}")
        if base == "pose" and model.thrusters is None:
            raise ValueError(f"{model.name}: base = 'pose' needs thrusters ([robot.thrusters])")
        if len(model.arm) < 6:
            raise ValueError(f"{model.name}: the 6-D hand task needs at least 6 arm joints, the robot has "
                             f"{len(model.arm)}")
        if not isinstance(path, StraightLinePath):
            raise ValueError("coordinated control follows a straight-line path (controllers.paths.StraightLinePath)")
        self.model, self.path, self.base, self.jacobian = model, path, base, jacobian
        self.gains, self.base_gains = settings.gains, settings.base_gains or settings.gains
        limit = settings.torque_limit
        self.torque_limit = None if limit is None else np.broadcast_to(np.asarray(limit, float), (model.n,))
        self.target = None  # the base's start pose (r_B0, R_B0), at reset
        self._law = None

    def reset(self, t0: float, x0) -> None:
        """Hold the base at its pose in ``x0``."""
        view = self.model.view(np.asarray(x0, dtype=float))
        q = view.quat_B / np.linalg.norm(view.quat_B)
        self.target = (view.r_B.copy(), np.array(quat_to_matrix(ca.DM(q))))
        function, _ = law_function(self.model, self.jacobian)
        self._law = Evaluator(function, dict(enumerate(self.law_inputs(), start=2))).call

    def law_inputs(self) -> list[np.ndarray]:
        """The law's inputs after ``(t, x)``: the model's parameters, the path, the gains, the base's start pose,
        the mode's selectors and the limits (the arm's joint torques, the wheels' torques and speeds, the ideal
        wrench's six components; unlimited: infinite)."""
        act, n = self.model.actuators, self.model.n
        arm = np.full(n, np.inf) if self.torque_limit is None else np.asarray(self.torque_limit, float)
        thrusters = self.model.thrusters
        wrench = np.full(6, np.inf) if thrusters is None or thrusters.layout else \
            np.r_[thrusters.max_force, thrusters.max_torque]
        r0, R0 = self.target
        return [self.model.params, path_vector(self.path), *(np.ravel(K, order="F") for K in (
            self.gains.Kp, self.gains.Kd, self.base_gains.Kp, self.base_gains.Kd)), np.r_[r0, np.ravel(R0, order="F")],
            np.array(SELECTORS[self.base]), np.r_[arm, act.max_torque, act.max_speed, wrench]]

    def _columns(self) -> list[np.ndarray]:
        columns = np.arange(self.model.n_inputs)
        return [columns[list(self.model.arm)], columns[list(self.model.wheels)], columns[self.model.n:]]

    def compiled_law(self) -> CompiledLaw | None:
        """The law compiled, for the loop to call for many runs at once and to fuse with the plant (rule 7 of the
        controller contract); None with a thruster layout (its mixing is the controller's own call) or before
        :meth:`reset` (the base's start pose is one of its inputs)."""
        thrusters = self.model.thrusters
        if self.target is None or (thrusters is not None and thrusters.layout):
            return None
        function, symbolic = law_function(self.model, self.jacobian)
        return CompiledLaw(function, self.law_inputs(), _check, self._columns(), symbolic)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """The plant's input (joint torques, then with thrusters their wrench) and the step's diagnostics."""
        if self._law is None:
            self.reset(t, x)
        u, error, raw = self._law(t, x)
        thrusters = self.model.thrusters
        if thrusters is not None and thrusters.layout:
            u[self.model.n:], _, cut = thrusters.realise(raw[self.model.n:])
        _, diagnostics = _check([u[None], error[None], raw[None]], *[c[None] for c in self._columns()])
        if thrusters is not None and thrusters.layout:
            diagnostics["thruster_saturated"] = np.array([float(cut)])
        return u, {k: float(v[0]) for k, v in diagnostics.items()}
