"""The base held by its actuators while the arm follows a prescribed motion (identification trials).

Three modes, the words of ``[trial_defaults] base``:

* ``free_floating`` (the paper): the base floats free, the wheels (if any) locked to it by their motors
  (their accelerations are the motion's, zero for a wheel the motion does not drive); no thrust.
* ``attitude_hold``: the reaction wheels hold the base attitude exactly (``ẇ_B = 0``, so ``w_B`` stays zero
  from rest); the base translates freely; no thrust. The base rows of ``H ν̇ + c = 0`` give the base's linear
  acceleration and the wheels' accelerations (``3 + k`` unknowns, 6 equations: the minimum-norm solution
  for more than three wheels).
* ``pose_hold``: the base is still (``v̇_B = ẇ_B = 0``); the wheels give the torque (the angular base rows,
  about the base origin, are zero: the wheel accelerations) and the thrusters the force through the base
  origin (the linear base rows): the commanded wrench ``[R^T F; 0]`` in the base frame.

Each is one CasADi function of ``(x, qdd, params) -> (xdot, u)`` built from the robot's inertia blocks
(``H ν̇ + c = [F_B; N_B; tau]``), ``u`` the plant input that produces the motion (:attr:`Robot.n_inputs`).
:func:`held_rates` gives the matching velocity-level state (zero momentum): the base twist and wheel rates
of given arm rates.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from .compiled import CompiledFunctions
from .errors import ModelError
from .model import Robot
from .spatial import quat_rate, quat_to_matrix

MODES = ("free_floating", "attitude_hold", "pose_hold")
_CACHE: dict[tuple, CompiledFunctions] = {}


def check_mode(robot: Robot, mode: str, where: str) -> None:
    """Refuse, in one line, a mode the robot's actuators cannot hold."""
    if mode not in MODES:
        raise ModelError(f"{where}: base must be one of {', '.join(MODES)}, got {mode!r}")
    if mode == "free_floating":
        return
    if not robot.wheels:
        raise ModelError(f"{where}: base = {mode!r} needs reaction wheels ([robot] wheels); {robot.name} has none")
    axes = wheel_axes(robot)
    if np.linalg.matrix_rank(axes, tol=1e-9) < 3:
        raise ModelError(f"{where}: base = {mode!r} needs wheel axes that span three dimensions; "
                         f"{', '.join(robot.actuators.wheels)} span {np.linalg.matrix_rank(axes, tol=1e-9)}")
    if mode == "pose_hold" and robot.thrusters is None:
        raise ModelError(f"{where}: base = 'pose_hold' needs thrusters ([robot.thrusters]); {robot.name} has none")


def wheel_axes(robot: Robot) -> np.ndarray:
    """(3, k): each wheel's spin axis in the base frame."""
    bodies = robot.description.bodies
    return np.array([bodies[j + 1].origin_R @ bodies[j + 1].axis for j in robot.wheels]).T


def _min_norm(M, b):
    """The solution of ``M z = b`` (M square), or its minimum-norm one (more unknowns than equations)."""
    return ca.solve(M, b) if M.size1() == M.size2() else M.T @ ca.solve(M @ M.T, b)


def held_expressions(robot: Robot, mode: str, x, qdd, params):
    """``(xdot, u)`` of ``mode`` (``attitude_hold`` or ``pose_hold``) as expressions of the symbols ``x``,
    ``qdd`` (the arm's entries are used, the wheels' solved) and ``params``."""
    H_b, H_bm, H_m, c = robot.symbolic("inertia_blocks")(x, params)
    n, W, A = robot.n, list(robot.wheels), list(robot.arm)
    view = robot.layout.view(x)
    acc = [qdd[j] for j in range(n)]
    wrench = ca.SX.zeros(6)
    if mode == "attitude_hold":
        M = ca.horzcat(H_b[:, 0:3], H_bm[:, W])
        z = _min_norm(M, -(H_bm[:, A] @ qdd[A] + c[:6]))
        for k, j in enumerate(W):
            acc[j] = z[3 + k]
        qdd_all, nu_b = ca.vertcat(*acc), ca.vertcat(z[0:3], ca.SX.zeros(3))
    else:
        z = -_min_norm(H_bm[3:6, W], H_bm[3:6, A] @ qdd[A] + c[3:6])
        for k, j in enumerate(W):
            acc[j] = z[k]
        qdd_all, nu_b = ca.vertcat(*acc), ca.SX.zeros(6)
        R = quat_to_matrix(view.quat_B)
        wrench = ca.vertcat(R.T @ (H_bm[0:3, :] @ qdd_all + c[0:3]), ca.SX.zeros(3))
    tau = H_bm.T @ nu_b + H_m @ qdd_all + c[6:]
    xdot = ca.vertcat(view.v_B, quat_rate(view.quat_B, view.w_B), view.qd, nu_b, qdd_all)
    return xdot, ca.vertcat(tau, wrench) if robot.thrusters is not None else tau


def held_rates(robot: Robot, mode: str, x, qd, params):
    """The base twist ``[v_B; w_B]`` and the joint rates (wheels' solved) of arm rates ``qd`` at zero momentum
    (``attitude_hold``: ``w_B = 0``; ``pose_hold``: the base still and zero angular momentum about its origin),
    as expressions of the symbols."""
    H_b, H_bm, _, _ = robot.symbolic("inertia_blocks")(x, params)
    n, W, A = robot.n, list(robot.wheels), list(robot.arm)
    rates = [qd[j] for j in range(n)]
    if mode == "attitude_hold":
        z = _min_norm(ca.horzcat(H_b[:, 0:3], H_bm[:, W]), -H_bm[:, A] @ qd[A])
        twist, wheel = ca.vertcat(z[0:3], ca.SX.zeros(3)), z[3:]
    else:
        twist, wheel = ca.SX.zeros(6), -_min_norm(H_bm[3:6, W], H_bm[3:6, A] @ qd[A])
    for k, j in enumerate(W):
        rates[j] = wheel[k]
    return twist, ca.vertcat(*rates)


def held_function(robot: Robot, mode: str) -> ca.Function:
    """The compiled ``held_<mode>(x, qdd, params) -> (xdot, u)`` of the robot's structure and wheels."""
    key = (id(robot._functions), robot.wheels, mode)
    if key not in _CACHE:
        x, qdd = ca.SX.sym("x", robot.nx), ca.SX.sym("qdd", robot.n)
        params = ca.SX.sym("params", robot.params.size)
        xdot, u = held_expressions(robot, mode, x, qdd, params)
        f = ca.Function(f"held_{mode}", [x, qdd, params], [xdot, u], ["x", "qdd", "params"], ["xdot", "u"],
                        {"cse": True})
        _CACHE[key] = CompiledFunctions([f], "holds", {f.name(): ["-O0"]})  # a trial's few thousand calls
    return _CACHE[key][f"held_{mode}"]
