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
``max_torque``, and a wheel that would speed up beyond its ``max_speed`` is locked (its acceleration zero in place
of its attitude row, progressively over the last :data:`SPEED_BAND` of its range; zero torque is not enough: the
base's rotation changes the wheel's speed relative to it); the thrusters
deliver what their limits allow (an ideal wrench clipped per component; a layout mixed,
:meth:`~framework.actuators.Thrusters.realise`). Every command reports ``saturated`` (the arm's torque limit),
``wheel_saturated`` and ``thruster_saturated``.

The law is one compiled CasADi function of ``(t, x)`` and its numeric inputs (the model's parameters, the path,
the gains, the base's start pose, the mode and the limits), written once: the controller's own call evaluates
it (then mixes a thruster layout's forces), and the loop fuses it with the plant (:meth:`compiled_law`). Its
inputs include the base's start pose, known only at :meth:`~CoordinatedControl.reset`: at a control rate, where the
loop asks for compiled laws before resetting, each run calls its own (the same function).
"""

from __future__ import annotations

from itertools import permutations

import casadi as ca
import numpy as np

from framework.compiled import CompiledFunctions, Evaluator
from framework.config import Key
from framework.dynamics import position_rate
from framework.holds import wheel_axes
from framework.model import Robot
from framework.spatial import quat_to_matrix

from .compiled_rac import PATH_SIZE, _path_expressions, _rotation_vector, path_vector
from .loop import CompiledLaw
from .paths import StraightLinePath
from .rac import ControlSettings

BASES = ("free", "attitude", "pose")
JACOBIANS = ("coordinated", "fixed_base")
SELECTORS = {"free": (1.0, 0.0), "attitude": (0.0, 0.0), "pose": (0.0, 1.0)}  # (wheels locked, thrusters on)
SPEED_BAND = 0.01  # a wheel that would speed up is locked progressively over its last 1 % below the speed limit (a
# switch there makes a continuous loop chatter: the integrator's step size collapses)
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


def _room(speed, limit):
    """How much of a torque that speeds a wheel up it may get: 1 below the speed band, 0 at the limit."""
    return ca.fmin(1, ca.fmax(0, (limit - ca.fabs(speed)) / (SPEED_BAND * limit)))


def _command(robot: Robot, jacobian: str, terms, a_ref, base_ref, R_B, mode, speed, limit):
    """``(Q, Q_free)``: ``[F_B; N_B; τ]`` of the coordinated law (module docstring) or of the fixed-base baseline,
    a wheel near its speed ``limit`` locked (its acceleration zero, in place of its attitude row) as far as it
    would otherwise speed up; and ``Q_free`` the same without the speed limits. ``mode``: the selectors
    ``(lock, thrust)``; ``speed``: the wheels' rates."""
    H, c, J_h, drift, J, J_dot_qd = terms
    n, nv, W, arm = robot.n, robot.layout.nv, list(robot.wheels), list(robot.arm)
    lock, thrust = mode[0], mode[1]
    E = ca.DM.eye(nv)
    if jacobian == "coordinated":
        axes = wheel_axes(robot)
        pair = _pairing(axes) if W else []  # the attitude axis whose row each wheel's lock replaces
        # the lock row enters against the attitude row with the sign that keeps every blend regular: the base's
        # and the wheel's accelerations couple through the wheel's inertia along its axis (a plain blend of the
        # two rows is singular near s = I_wheel / (I_base + 2 I_wheel))
        sign = [-np.sign(axes[a, k]) for k, a in enumerate(pair)]

        def solve(locked):  # locked: per wheel, the weight of its lock row against its attitude row
            X = [s * g * E[6 + j, :] + (1 - s) * E[3 + a, :] for s, g, j, a in zip(locked, sign, W, pair)]
            Y = thrust * E[0:3, :] + (1 - thrust) * H[0:3, :]
            A = ca.vertcat(J_h, *X, Y, H[3:6, :])
            b = ca.vertcat(a_ref - drift, *[(1 - s) * base_ref[3 + a] for s, a in zip(locked, pair)],
                           thrust * base_ref[0:3] - (1 - thrust) * c[0:3], -c[3:6])
            return _solve(A, b)

        free = solve([lock] * len(W))
        locked = [lock + (1 - lock) * ca.if_else(free[6 + j] * speed[k] > 0, 1 - _room(speed[k], limit[k]), 0)
                  for k, j in enumerate(W)]
        return H @ (solve(locked) if W else free) + c, H @ free + c
    qdd_arm = _solve(J[:, arm], a_ref - J_dot_qd)
    tau = H[6:, 6:] @ ca.vertcat(*[qdd_arm[arm.index(j)] if j in arm else ca.SX(0) for j in range(n)]) + c[6:]
    wrench = H[0:6, 0:6] @ base_ref  # the locked robot's [F; N] about the base origin, Σ_I
    held = free_tau = tau
    if W:  # a wheel's torque reacts on the base about its axis (the minimum norm for more than three); near its
        # speed limit it tends to the torque that locks it (the fixed-base dynamics' with its acceleration zero)
        wheel = -_solve(R_B @ ca.DM(wheel_axes(robot)), wrench[3:6])
        pd = {j: lock * tau[j] + (1 - lock) * wheel[k] for k, j in enumerate(W)}
        weight = {j: ca.if_else(pd[j] * speed[k] > 0, _room(speed[k], limit[k]), 1) for k, j in enumerate(W)}
        held = ca.vertcat(*[weight[j] * pd[j] + (1 - weight[j]) * tau[j] if j in W else tau[j] for j in range(n)])
        free_tau = ca.vertcat(*[pd[j] if j in W else tau[j] for j in range(n)])
    force = ca.vertcat(thrust * wrench[0:3], ca.SX.zeros(3))
    return ca.vertcat(force, held), ca.vertcat(force, free_tau)


def _limited(robot: Robot, Q, Q_free, R_B, thrust, limits):
    """The plant's input within the torque and thrust limits, the wrench wanted of the thrusters (base frame), and
    which limits cut the command: ``(u, wanted, flags)``, ``flags = [arm, wheels, thrusters]`` (1: cut)."""
    n, W, k = robot.n, list(robot.wheels), len(robot.wheels)
    arm_limit, wheel_torque = limits[0:n], limits[n : n + k]
    bound = [wheel_torque[W.index(j)] if j in W else arm_limit[j] for j in range(n)]
    tau = Q[6:]
    u = ca.vertcat(*[ca.fmin(ca.fmax(tau[j], -bound[j]), bound[j]) for j in range(n)])
    cut = [ca.fabs(tau[j]) > bound[j] for j in range(n)]
    # a wheel is saturated where its torque was clipped or its speed limit changed its command
    moved = [ca.fabs(Q[6 + j] - Q_free[6 + j]) > 1e-9 * (ca.fabs(Q_free[6 + j]) + 1) for j in W]
    flags = [_any(cut[j] for j in range(n) if j not in W), _any(ca.logic_or(cut[j], m) for j, m in zip(W, moved)),
             ca.SX(0)]
    wanted = thrust * ca.vertcat(R_B.T @ Q[0:3], R_B.T @ Q[3:6])
    if robot.thrusters is not None:
        limit = limits[n + 2 * k :]
        u, flags[2] = ca.vertcat(u, ca.fmin(ca.fmax(wanted, -limit), limit)), _any(ca.fabs(wanted) > limit)
    return u, wanted, ca.vertcat(*flags)


def _any(conditions):
    """The logical or of CasADi conditions (an expression's entries, or an iterable of them); 0 for none."""
    items = [conditions[i] for i in range(conditions.numel())] if isinstance(conditions, ca.SX) else list(conditions)
    out = ca.SX(0)
    for item in items:
        out = ca.logic_or(out, item)
    return out


def _pairing(axes: np.ndarray) -> list[int]:
    """For each wheel (a column of ``axes``, base frame), a distinct base axis, the wheels' axes best aligned with
    them (the assignment with the largest product of alignments)."""
    k = axes.shape[1]
    best = max(permutations(range(3), k), key=lambda p: np.prod([abs(axes[a, w]) for w, a in enumerate(p)]))
    return list(best)


def law_function(robot: Robot, jacobian: str) -> tuple[ca.Function, ca.Function]:
    """``coordinated_law(t, x, params, path, Kp, Kd, Kp_b, Kd_b, target, mode, limits) -> (u, e, wanted, flags)``
    compiled, and as an expression: the plant's input within the limits, the hand error ``[p - p_d; phi]``, the
    wrench wanted of the thrusters (base frame) and which limits cut the command (arm, wheels, thrusters).
    ``target``: the base's start pose ``[r_B0; vec(R_B0)]``; ``mode``: the selectors ``(lock, thrust)`` of
    :data:`SELECTORS`; ``limits``: those of :meth:`CoordinatedControl.law_inputs`. Built once per structure (wheels
    and thrusters) and Jacobian: every mode and model is one function."""
    key = (id(robot._functions), robot.wheels, robot.thrusters is not None, jacobian)
    if key not in _CACHE:
        n, k = robot.n, len(robot.wheels)
        t, x, params = ca.SX.sym("t"), ca.SX.sym("x", robot.nx), ca.SX.sym("params", robot.params.size)
        path, target, mode = ca.SX.sym("path", PATH_SIZE), ca.SX.sym("target", 12), ca.SX.sym("mode", 2)
        Kp, Kd, Kp_b, Kd_b = (ca.SX.sym(name, 6, 6) for name in ("Kp", "Kd", "Kp_b", "Kd_b"))
        limits = ca.SX.sym("limits", n + 2 * k + 6)
        p, R, twist, J_h, drift, H, c, J, J_dot_qd = _terms(robot, x, params)
        W = list(robot.wheels)
        p_d, R_d, twist_d, accel_d = _path_expressions(t, path)
        error = ca.vertcat(p - p_d, _rotation_vector(R @ R_d.T))
        a_ref = accel_d - Kd @ (twist - twist_d) - Kp @ error
        view = robot.layout.view(x)
        R_B = quat_to_matrix(view.quat_B)
        base_error = ca.vertcat(view.r_B - target[0:3], _rotation_vector(R_B @ ca.reshape(target[3:12], 3, 3).T))
        base_ref = -Kd_b @ ca.vertcat(view.v_B, view.w_B) - Kp_b @ base_error
        speed = ca.vertcat(*[view.qd[j] for j in W]) if W else ca.SX.zeros(0)
        Q, Q_free = _command(robot, jacobian, (H, c, J_h, drift, J, J_dot_qd), a_ref, base_ref, R_B, mode, speed,
                             limits[n + k : n + 2 * k])
        u, wanted, flags = _limited(robot, Q, Q_free, R_B, mode[1], limits)
        f = ca.Function("coordinated_law", [t, x, params, path, Kp, Kd, Kp_b, Kd_b, target, mode, limits],
                        [u, error, wanted, flags], {"cse": True})
        # -O0 (a third of the compile time, half the speed): in a continuous loop the law is fused with the plant
        # (loop.fused_function) and called alone only at the output samples (9 000 calls in base_modes)
        _CACHE[key] = CompiledFunctions([f], f"coordinated-{jacobian}", {"coordinated_law": ["-O0"]})
    return _CACHE[key]["coordinated_law"], _CACHE[key].symbolic["coordinated_law"]


def _check(outputs: list) -> tuple[np.ndarray, dict]:
    """Where the compiled law stands for the controller's call (where it is finite), and the steps' diagnostics:
    which limits cut the command (the law's flags)."""
    u, flags = outputs[0], outputs[3]
    return np.isfinite(u).all(axis=1), {"saturated": flags[:, 0], "wheel_saturated": flags[:, 1],
                                        "thruster_saturated": flags[:, 2]}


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

    def compiled_law(self) -> CompiledLaw | None:
        """The law compiled, for the loop to call for many runs at once and to fuse with the plant (rule 7 of the
        controller contract); None with a thruster layout (its mixing is the controller's own call) or before
        :meth:`reset` (the base's start pose is one of its inputs)."""
        thrusters = self.model.thrusters
        if self.target is None or (thrusters is not None and thrusters.layout):
            return None
        function, symbolic = law_function(self.model, self.jacobian)
        return CompiledLaw(function, self.law_inputs(), _check, [], symbolic)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """The plant's input (joint torques, then with thrusters their wrench) and the step's diagnostics."""
        if self._law is None:
            self.reset(t, x)
        u, _, wanted, flags = self._law(t, x)
        thrusters = self.model.thrusters
        if thrusters is not None and thrusters.layout:
            u[self.model.n:], _, cut = thrusters.realise(wanted)
            flags[2] = float(cut)
        return u, dict(zip(("saturated", "wheel_saturated", "thruster_saturated"), flags.tolist()))
