"""The robot model: a URDF description, its hand frame, and its compiled functions.

A :class:`Robot` is a constant model (as Pinocchio's ``Model``): geometry and
inertial parameters. Its quantities are functions of the state

    x = [r_B (3), quat_B (4, x y z w), q (n), v_B (3), w_B (3), qd (n)]

where ``r_B`` is the base link frame origin in Σ_I, ``quat_B`` the base
attitude (base frame -> Σ_I), ``q`` the joint angles in the order of
:attr:`Robot.joint_names`, ``v_B`` the inertial velocity of the base frame
origin and ``w_B`` the base angular velocity, both expressed in Σ_I. The
velocity coordinates are ``nu = [v_B, w_B, qd]``.

The expressions are built once per kinematic structure with CasADi and
compiled (:mod:`framework.compiled`); inertial parameters are an input, so
:meth:`Robot.with_payload` gives a new model without compiling anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import casadi as ca
import numpy as np

from . import dynamics as dyn
from .actuators import Actuators
from .compiled import Columns, CompiledFunctions, Evaluator
from .errors import InputError, ModelError
from .layout import QUAT_B, R_B, StateLayout, StateView
from .spatial import quat_rate, quat_to_matrix, rigid_inertia_inverse, skew
from .urdf import Description, Inertial, check_inertial, load_description

_FUNCTION_CACHE: dict[tuple, CompiledFunctions] = {}
# Compiled at -O0 (a third to a quarter of the compile time, half the speed): functions called a few thousand
# times per study, once per control step at most. Measured over ffsr all: 15 000 to 25 000 calls each, 0.09 s of
# run time more against 1.6 s less of compiling (the -O1 remainder: forward and prescribed dynamics, control terms
# and momentum are called 50 000 to 1.3 million times).
RARELY_CALLED = ("generalized_inertia", "generalized_jacobian_drift", "inertia_blocks")
CONTROL_TERMS = ("p", "R", "twist", "J_star", "J_star_dot_qd", "H_star", "c_star", "J", "J_dot_qd")


def build_functions(desc: Description, hand: str, thrusters: bool = False) -> list[ca.Function]:
    """Every model function, as CasADi functions of ``(x, ..., params)``; with ``thrusters`` the forward dynamics
    take ``u = [tau; f; n]``, the joint torques and the thrusters' wrench on the base (base frame, the torque
    about the base origin), instead of ``tau``."""
    s = _Symbols.of(desc, thrusters)
    e: dict[str, ca.SX] = {}
    _free_dynamics(s, e)
    _prescribed_dynamics(s, e)
    _inverse_dynamics(s, e)
    _generalized_terms(s, e, desc.frames[hand])
    _bookkeeping(s, e)
    return _functions(s, e)


@dataclass
class _Symbols:
    """The symbolic inputs of the model functions and the tree evaluated at the state."""

    n: int
    x: ca.SX
    params: ca.SX
    tau: ca.SX
    qdd: ca.SX
    nu_dot: ca.SX
    parts: tuple  # r_B, quat, q, v_B, w_B, qd
    pos: ca.SX  # [r_B, quat, q]
    pos_rate: ca.SX
    tree: dyn.Tree
    u: ca.SX | None = None  # with thrusters: [tau; f; n], the forward dynamics' input

    @classmethod
    def of(cls, desc: Description, thrusters: bool = False) -> "_Symbols":
        nb, n = len(desc.bodies), len(desc.bodies) - 1
        x = ca.SX.sym("x", 13 + 2 * n)
        params = ca.SX.sym("params", dyn.PARAMS_PER_BODY * nb)
        tau, qdd, nu_dot = ca.SX.sym("tau", n), ca.SX.sym("qdd", n), ca.SX.sym("nu_dot", 6 + n)
        parts = dyn.split_state(x, n)
        pos, pos_rate = x[StateLayout(n).position], dyn.position_rate(x, n)
        u = ca.SX.sym("u", n + 6) if thrusters else None
        return cls(n, x, params, u[:n] if thrusters else tau, qdd, nu_dot, parts, pos, pos_rate,
                   dyn.build_tree(desc, x, params), u)

    def xdot(self, nu_dot_base, joint_acc):
        """The state derivative from the base's coordinate accelerations and the joint accelerations."""
        _, quat, _, v_B, w_B, qd = self.parts
        return ca.vertcat(v_B, quat_rate(quat, w_B), qd, nu_dot_base, joint_acc)


def _free_dynamics(s: _Symbols, e: dict) -> None:
    """Forward dynamics by the articulated-body algorithm: ``forward``."""
    A0, qdd_fd = dyn.aba(s.tree, s.parts[5], s.tau, None if s.u is None else base_wrench(s.x, s.u[s.n:]))
    e["forward"] = s.xdot(dyn.base_coordinates_rate(s.x, s.n, A0), qdd_fd)


def base_wrench(x, wrench):
    """A base-frame wrench ``[f; n]`` on the base (torque about the base origin) as a spatial force at O, Σ_I."""
    r_B, quat = x[R_B], x[QUAT_B]
    R = quat_to_matrix(quat)
    f, torque = R @ wrench[0:3], R @ wrench[3:6]
    return ca.vertcat(f, torque + ca.cross(r_B, f))


def _prescribed_dynamics(s: _Symbols, e: dict) -> None:
    """Prescribed joint accelerations: the base moves so that no external wrench acts (``prescribed``,
    ``tau_pres``); also the system inertia and the CRBA blocks the later terms share."""
    qd = s.parts[5]
    e["m_tot"], e["com_tot"], e["I_tot"] = dyn.system_inertia(s.tree)
    e["Mc0_inv"] = Mc0_inv = rigid_inertia_inverse(e["m_tot"], e["com_tot"], e["I_tot"])
    e["zero6"] = zero6 = ca.SX.zeros(6)
    Fc_bias, tau_bias = dyn.rnea(s.tree, qd, zero6, s.qdd)
    A0_pres = -Mc0_inv @ Fc_bias[0]
    e["Mc"], e["B"], e["Hm"] = dyn.crba(s.tree)
    e["tau_pres"] = tau_bias + e["B"].T @ A0_pres
    e["prescribed"] = s.xdot(dyn.base_coordinates_rate(s.x, s.n, A0_pres), s.qdd)


def _inverse_dynamics(s: _Symbols, e: dict) -> None:
    """Full inverse dynamics in the state's coordinates, ``Q = H nu_dot + c`` (``Q``, ``c_full``, ``XB``)."""
    r_B, qd = s.parts[0], s.parts[5]
    e["XB"] = XB = ca.vertcat(ca.horzcat(ca.SX.eye(3), skew(r_B)), ca.horzcat(ca.SX.zeros(3, 3), ca.SX.eye(3)))
    Fc_id, tau_id = dyn.rnea(s.tree, qd, dyn.base_acceleration(s.x, s.n, s.nu_dot[:6]), s.nu_dot[6:])
    e["Q"] = ca.vertcat(XB.T @ Fc_id[0], tau_id)
    Fc_c, tau_c = dyn.rnea(s.tree, qd, dyn.base_acceleration(s.x, s.n, e["zero6"]), ca.SX.zeros(s.n))
    e["c_full"] = ca.vertcat(XB.T @ Fc_c[0], tau_c)


def _generalized_terms(s: _Symbols, e: dict, frame) -> None:
    """Generalized inertia and Jacobian (zero momentum) and the hand's pose, twist and Jacobians."""
    q, qd, tree = s.parts[2], s.parts[5], s.tree
    Fc0, tau0 = dyn.rnea(tree, qd, e["zero6"], ca.SX.zeros(s.n))
    e["H_star"] = e["Hm"] - e["B"].T @ e["Mc0_inv"] @ e["B"]
    e["c_star"] = tau0 - e["B"].T @ e["Mc0_inv"] @ Fc0[0]
    hb = frame.body
    e["p_hand"] = p_hand = tree.p[hb] + tree.R[hb] @ ca.DM(frame.xyz)
    e["R_hand"] = tree.R[hb] @ ca.DM(frame.R)
    T_hand = dyn.point_twist_map(p_hand)
    e["twist_hand"] = T_hand @ tree.V[hb]
    e["J_fixed"] = J_fixed = T_hand @ dyn.joint_columns(tree, hb)
    e["J_star"] = J_star = J_fixed - T_hand @ e["Mc0_inv"] @ e["B"]
    e["J_star_drift"] = ca.jtimes(J_star @ qd, s.pos, s.pos_rate)
    e["J_fixed_drift"] = ca.jtimes(J_fixed @ qd, q, qd)


def _bookkeeping(s: _Symbols, e: dict) -> None:
    """Momentum, kinetic energy and every body's pose."""
    tree, nb = s.tree, len(s.tree.M)
    e["momentum"] = sum(tree.M[i] @ tree.V[i] for i in range(1, nb)) + tree.M[0] @ tree.V[0]
    e["energy"] = 0.5 * sum(ca.dot(tree.V[i], tree.M[i] @ tree.V[i]) for i in range(nb))
    e["rotations"] = ca.horzcat(*tree.R)
    e["origins"] = ca.horzcat(*tree.p)


def _functions(s: _Symbols, e: dict) -> list[ca.Function]:
    """The CasADi functions (dense outputs, common subexpressions shared) of the expressions ``e``."""

    def fn(name, inputs, outputs, in_names, out_names):
        outputs = [ca.densify(o) for o in outputs]
        return ca.Function(name, inputs, outputs, in_names, out_names, {"cse": True})

    x, P, XB = s.x, "params", e["XB"]
    hand = [e["p_hand"], e["R_hand"], e["twist_hand"]]
    control = [*hand, e["J_star"], e["J_star_drift"], e["H_star"], e["c_star"], e["J_fixed"], e["J_fixed_drift"]]
    return [
        fn("forward_dynamics", [x, s.tau if s.u is None else s.u, s.params], [e["forward"]],
           ["x", "tau" if s.u is None else "u", P], ["xdot"]),
        fn("prescribed_dynamics", [x, s.qdd, s.params], [e["prescribed"], e["tau_pres"]], ["x", "qdd", P],
           ["xdot", "tau"]),
        fn("inverse_dynamics", [x, s.nu_dot, s.params], [e["Q"]], ["x", "nu_dot", P], ["Q"]),
        fn("link_poses", [x, s.params], [e["rotations"], e["origins"]], ["x", P], ["R", "p"]),
        fn("hand_state", [x, s.params], hand, ["x", P], ["p", "R", "twist"]),
        fn("momentum", [x, s.params], [e["momentum"], e["energy"], e["com_tot"], e["I_tot"]], ["x", P],
           ["h", "T", "com", "I"]),
        fn("inertia_blocks", [x, s.params], [XB.T @ e["Mc"][0] @ XB, XB.T @ e["B"], e["Hm"], e["c_full"]], ["x", P],
           ["H_b", "H_bm", "H_m", "c"]),
        fn("generalized_inertia", [x, s.params], [e["H_star"], e["c_star"]], ["x", P], ["H_star", "c_star"]),
        fn("generalized_jacobian", [x, s.params], [e["J_star"]], ["x", P], ["J_star"]),
        fn("generalized_jacobian_drift", [x, s.params], [e["J_star_drift"]], ["x", P], ["J_star_dot_qd"]),
        fn("fixed_base_jacobian", [x, s.params], [e["J_fixed"], e["J_fixed_drift"]], ["x", P], ["J", "J_dot_qd"]),
        fn("control_terms", [x, s.params], control, ["x", P], list(CONTROL_TERMS)),
    ]


def _structure_key(desc: Description, hand: str) -> tuple:
    """What the compiled code depends on: geometry and topology, not inertial parameters."""
    geometry = tuple(
        (b.parent, None if b.axis is None else tuple(b.axis), tuple(b.origin_xyz), tuple(b.origin_R.ravel()))
        for b in desc.bodies
    )
    frame = desc.frames[hand]
    return geometry, frame.body, tuple(frame.xyz), tuple(frame.R.ravel())


MAX_JOINTS = 100  # the expressions grow with the square of the joints: 60 take 10 s to build, 100 about 30 s


class Robot:
    """A free-floating robot: base, joints, bodies, a hand frame and compiled dynamics.

    Build one with :func:`load_robot`. A robot is immutable; :meth:`with_payload`
    returns a changed copy that shares the compiled functions.

    Every public method checks its arguments: a state of the wrong length, a torque of the
    wrong shape (a scalar is not spread over the joints), a non-finite value or a zero base
    quaternion is an :class:`~framework.errors.InputError` (also a ``ValueError``) that names
    the method and the argument. The state methods check ``x`` before the call. The dynamics
    methods check shapes before the call and look for a non-finite input only when the result
    is not finite: the forward dynamics' last joint acceleration, and the torque of the last
    joint in the prescribed dynamics, depend on every input (through the free base, every
    joint's motion and torque moves every other joint), so one non-finite entry, or a zero
    quaternion, makes them NaN (a test checks every entry). That keeps the cost of a call to
    about half a microsecond more; :meth:`evaluator` gives the unchecked callers for hot loops.
    """

    def __init__(self, description: Description, hand: str = "hand", actuators: Actuators | None = None):
        if hand not in description.frames:
            raise ModelError(
                f"{description.source}: no hand frame '{hand}' (links: {', '.join(description.frames)}); "
                "name the end-effector link with hand=..."
            )
        joints = len(description.bodies) - 1
        if joints > MAX_JOINTS:
            raise ModelError(f"{description.source}: {joints} joints; the model supports at most {MAX_JOINTS} "
                             "(its symbolic expressions grow with the square of the joint count)")
        actuators = actuators or Actuators()
        wheels = actuators.wheel_indices(description)
        if description.frames[hand].body - 1 in wheels:
            raise ModelError(f"{description.source}: the hand '{hand}' is on a reaction wheel; a wheel is not part "
                             "of the hand chain")
        self._set(description, hand, actuators)

    def _set(self, description: Description, hand: str, actuators: Actuators | None = None) -> None:
        self.description = description
        self.hand = hand
        self.actuators = actuators or Actuators()
        self.params = np.concatenate([b.inertial.vector() for b in description.bodies])
        self.params.flags.writeable = False
        n = len(description.bodies) - 1
        self._x_shape, self._n_shape, self._nu_shape = (13 + 2 * n,), (n,), (6 + n,)
        self._u_shape = (n + 6,) if self.actuators.thrusters is not None else (n,)

    # --- structure --------------------------------------------------------------------

    @property
    def name(self) -> str:
        """The robot's name (the URDF's)."""
        return self.description.name

    @property
    def n(self) -> int:
        """Number of joints."""
        return len(self.description.bodies) - 1

    @property
    def n_inputs(self) -> int:
        """Length of the plant's input ``u``: the ``n`` joint torques (reaction wheels included), then, with
        thrusters, their wrench on the base ``[f; n]`` (base frame, torque about the base origin): ``n + 6``."""
        return self._u_shape[0]

    @cached_property
    def wheels(self) -> tuple[int, ...]:
        """The reaction wheels' indices into the joints (``q``, ``qd``, ``tau``), in the order of ``[robot] wheels``."""
        return self.actuators.wheel_indices(self.description)

    @cached_property
    def arm(self) -> tuple[int, ...]:
        """The joints that are not reaction wheels (the arm's), in the order of ``q``."""
        return tuple(j for j in range(self.n) if j not in self.wheels)

    @property
    def thrusters(self):
        """The base's thrusters (:class:`~framework.actuators.Thrusters`), None without."""
        return self.actuators.thrusters

    @property
    def nx(self) -> int:
        """Length of the state vector, ``13 + 2 n`` (layout in the docs' conventions)."""
        return self.layout.nx

    @cached_property
    def layout(self) -> StateLayout:
        """Where each part of the state sits (:class:`~framework.layout.StateLayout`: ``layout.q`` a slice)."""
        return StateLayout(self.n)

    def view(self, x) -> StateView:
        """The named parts of a state (nx,) or of states (..., nx): views ``r_B, quat_B, q, v_B, w_B, qd``."""
        return self.layout.view(x)

    @property
    def joint_names(self) -> list[str]:
        """The joints, in the order of ``q`` (depth-first from the base, URDF order)."""
        return self.description.joint_names

    @property
    def body_names(self) -> list[str]:
        """The bodies (links after fixed joints are merged), the base first."""
        return [b.name for b in self.description.bodies]

    @property
    def total_mass(self) -> float:
        """The mass of every body together (kg)."""
        return float(sum(b.inertial.mass for b in self.description.bodies))

    def inertial(self, link: str) -> Inertial:
        """Inertial parameters of the body carrying ``link`` (in that body's frame)."""
        return self.description.bodies[self.description.body_index(link)].inertial

    def with_payload(self, link: str, mass, com=None, inertia=None) -> "Robot":
        """A copy whose body ``link`` has the given inertial parameters.

        Parameters
        ----------
        link : str
            The link whose body is replaced (the link and anything fixed to it).
        mass : float or BodyInertia
            The mass (kg), or a body (:class:`~framework.inertia.BodyInertia`, e.g. an identification
            estimate's ``estimate.body``) giving all three, then without ``com`` and ``inertia``.
        com : array_like, shape (3,)
            Mass centre from the link frame origin, in the link frame (m).
        inertia : array_like, shape (3, 3)
            Inertia about the mass centre, in the link frame (kg m²).

        Returns
        -------
        Robot
            The copy; the compiled functions are shared (the parameters are an input).

        Raises
        ------
        ModelError
            A non-physical body (mass <= 0, inertia not positive definite or violating the triangle
            inequality): its nearest physical one is ``estimate.project()`` or
            :func:`framework.nearest_physical`. For a link fixed to its body by a fixed joint, the
            parameters are given in that link's frame.
        """
        if com is None and inertia is None and all(hasattr(mass, k) for k in ("mass", "com", "inertia")):
            mass, com, inertia = mass.mass, mass.com, mass.inertia
        elif com is None or inertia is None:
            raise InputError(f"with_payload('{link}', ...): give a body (mass, com, inertia attributes), or mass, com "
                             "and inertia")
        body = self.description.body_index(link)
        if not float(mass) > 0:
            raise ModelError(f"payload for link '{link}': mass must be positive, got {mass} (a non-physical estimate: "
                             "use estimate.project(), its nearest physical body)")
        where = f"payload for link '{link}'"
        com = _numbers(com, (3,), "com", where, finite=False, reshape=True)  # finiteness: check_inertial
        inertia = _numbers(inertia, (3, 3), "inertia", where, finite=False, reshape=True)
        inertial = Inertial(float(mass), com, inertia)
        try:
            check_inertial(inertial, f"payload for link '{link}'")
        except ModelError as exc:
            raise ModelError(f"{exc} (a non-physical estimate: use estimate.project(), its nearest physical body, or "
                             "framework.nearest_physical)") from None
        frame = self.description.frames[link]  # a link merged into its body by a fixed joint
        inertial = inertial.transformed(frame.R, frame.xyz)
        robot = Robot.__new__(Robot)
        robot._set(self.description.with_inertial(body, inertial), self.hand, self.actuators)
        if "_functions" in self.__dict__:
            robot.__dict__["_functions"] = self._functions
        return robot

    # --- compiled functions -----------------------------------------------------------

    @cached_property
    def _functions(self) -> CompiledFunctions:
        thrusters = self.thrusters is not None
        key = (_structure_key(self.description, self.hand), thrusters)
        if key not in _FUNCTION_CACHE:
            _FUNCTION_CACHE[key] = CompiledFunctions(build_functions(self.description, self.hand, thrusters), "robot",
                                                     {name: ["-O0"] for name in RARELY_CALLED})
        return _FUNCTION_CACHE[key]

    def symbolic(self, name: str) -> ca.Function:
        """The CasADi function ``name`` (inputs ``x, ..., params``), for building further expressions."""
        if name not in self._functions:
            raise InputError(f"{self.name}.symbolic: no function '{name}' (functions: {', '.join(self._functions)})")
        return self._functions.symbolic[name]

    def evaluator(self, name: str):
        """The compiled function ``name`` with this robot's parameters bound, *unchecked*.

        For hot loops whose inputs the caller has checked once (the simulator's right-hand
        side): float arrays of the function's input sizes (see :meth:`symbolic`); a wrong size
        is broadcast or refused by NumPy, a non-finite value is not noticed.
        """
        if name not in self._functions:
            raise InputError(f"{self.name}.evaluator: no function '{name}' (functions: {', '.join(self._functions)})")
        return self._eval[name]

    def columns(self, name: str, chunk: int) -> Columns:
        """The compiled function ``name`` on many points at once (:class:`~framework.compiled.Columns`, ``chunk``
        points per call, this robot's parameters bound, nothing new compiled), *unchecked* like :meth:`evaluator`."""
        if name not in self._functions:
            raise InputError(f"{self.name}.columns: no function '{name}' (functions: {', '.join(self._functions)})")
        made = self.__dict__.setdefault("_columns", {})  # (mapping a function costs milliseconds: made once)
        if (name, chunk) not in made:
            f = self._functions[name]
            made[name, chunk] = Columns(f, chunk, {f.n_in() - 1: self.params}, compile=False)
        return made[name, chunk]

    @cached_property
    def _eval(self) -> "_Evaluators":
        return _Evaluators(self._functions, self.params)

    def __getstate__(self):
        return {"description": self.description, "hand": self.hand, "actuators": self.actuators}

    def __setstate__(self, state):
        self._set(state["description"], state["hand"], state.get("actuators"))

    # --- arguments --------------------------------------------------------------------

    def _checked(self, x, method: str) -> np.ndarray:
        """``x`` as a float array of the state's length, finite, with a non-zero base quaternion."""
        try:
            x = np.asarray(x, dtype=float)
        except (TypeError, ValueError):
            self._refuse_types(method, x=x)
        if x.shape != self._x_shape:
            self._refuse_shapes(method, x=x)
        a, b, c, d = x[QUAT_B].tolist()  # (cheaper than a second dot product)
        if not (math.isfinite(x.dot(x)) and a * a + b * b + c * c + d * d > _MIN_QUAT_NORM2):
            self._refuse(method, x)
        return x

    def _sizes(self) -> dict[str, tuple[int, str]]:
        n = self.n
        inputs = "one per joint" if self.thrusters is None else f"{n} joint torques and the thrusters' wrench (6)"
        return {"x": (13 + 2 * n, f"the state: 7 + 2 x {n} joints + 6"), "tau": (self.n_inputs, inputs),
                "qdd": (n, "one per joint"), "nu_dot": (6 + n, "one per coordinate")}

    def _refuse_types(self, method: str, **arguments) -> None:
        """Raise :class:`InputError` naming the first argument that is not an array of numbers."""
        for name, value in arguments.items():
            try:
                np.asarray(value, dtype=float)
            except (TypeError, ValueError):
                size, _ = self._sizes()[name]
                raise InputError(f"{self.name}.{method}: {name} must be {size} numbers, "
                                 f"got {type(value).__name__}") from None
        raise InputError(f"{self.name}.{method}: the arguments must be arrays of numbers")

    def _refuse_shapes(self, method: str, **arguments: np.ndarray) -> None:
        """Raise :class:`InputError` naming the first argument of the wrong shape."""
        for name, value in arguments.items():
            size, meaning = self._sizes()[name]
            if value.shape != (size,):
                raise InputError(f"{self.name}.{method}: {name} needs {size} values ({meaning}), "
                                 f"got {_shape_text(value)}")

    def _refuse(self, method: str, x: np.ndarray, **others: np.ndarray) -> None:
        """Raise :class:`InputError` naming the non-finite argument (or a zero quaternion); return if all is well
        (a result that is not finite for finite inputs: a singular state, reported by the caller)."""
        where = f"{self.name}.{method}"
        bad = ~np.isfinite(x)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(f"{where}: x is not finite ({_state_entry(k, self.n)} = {x[k]})")
        quat = x[QUAT_B]
        if not float(quat @ quat) > _MIN_QUAT_NORM2:
            raise InputError(f"{where}: x holds a zero base quaternion quat_B = {quat.tolist()} "
                             "(a unit quaternion x y z w is needed)")
        for name, value in others.items():
            bad = ~np.isfinite(value)
            if bad.any():
                k = int(np.argmax(bad))
                raise InputError(f"{where}: {name} is not finite ({name}[{k}] = {value[k]})")

    # --- state ------------------------------------------------------------------------

    def state(self, q=None, qd=None, r_B=(0, 0, 0), quat_B=(0, 0, 0, 1), v_B=(0, 0, 0), w_B=(0, 0, 0)) -> np.ndarray:
        """Assemble a state vector (see the module docstring for the layout)."""
        n = self.n
        parts = dict(r_B=(r_B, 3), quat_B=(quat_B, 4), q=(np.zeros(n) if q is None else q, n), v_B=(v_B, 3),
                     w_B=(w_B, 3), qd=(np.zeros(n) if qd is None else qd, n))
        arrays = [_numbers(value, (size,), name, f"{self.name}.state", finite=True)
                  for name, (value, size) in parts.items()]
        if not float(arrays[1] @ arrays[1]) > _MIN_QUAT_NORM2:
            raise InputError(f"{self.name}.state: quat_B = {arrays[1].tolist()} is zero (a unit quaternion "
                             "x y z w is needed)")
        return np.concatenate(arrays)

    def split(self, x) -> dict[str, np.ndarray]:
        """The state's parts by name: r_B, quat_B, q, v_B, w_B, qd (of one state or of states along the last axis)."""
        x = np.asarray(x)
        if x.ndim == 0 or x.shape[-1] != self._x_shape[0]:
            raise InputError(f"{self.name}.split: x needs {self._x_shape[0]} values along its last axis, "
                             f"got {_shape_text(x)}")
        return self.layout.view(x)._asdict()

    def rest_state(self, q=None, quat_B=(0, 0, 0, 1)) -> np.ndarray:
        """At rest at joint angles ``q``, base placed so that the system mass centre is at Σ_I's origin."""
        x = self.state(q, quat_B=quat_B)
        x[R_B] -= self.system_com(x)
        return x

    def zero_momentum_state(self, q, qd, r_B=None, quat_B=(0, 0, 0, 1)) -> np.ndarray:
        """Joint rates ``qd`` with the base velocities that make the total momentum zero.

        With ``r_B=None`` the base is placed so the system mass centre is at Σ_I's origin.
        """
        x = self.state(q, qd, quat_B=quat_B, r_B=(0, 0, 0) if r_B is None else r_B)
        if r_B is None:
            x[R_B] -= self.system_com(x)
        H_b, H_bm, _, _ = self.inertia_blocks(x)
        x[self.layout.base_velocity] = -np.linalg.solve(H_b, H_bm @ np.asarray(qd, dtype=float))
        return x

    # --- kinematics -------------------------------------------------------------------

    def link_poses(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Rotations ``(nb, 3, 3)`` (body -> Σ_I) and frame origins ``(nb, 3)`` of every body in Σ_I."""
        R, p = self._eval["link_poses"](self._checked(x, "link_poses"))
        return R.reshape(3, -1, 3).transpose(1, 0, 2), p.T

    def frame_pose(self, x, frame: str) -> tuple[np.ndarray, np.ndarray]:
        """Position and rotation of any named link frame in Σ_I."""
        f = self.description.frames[frame] if frame in self.description.frames else None
        if f is None:
            raise ModelError(f"{self.name}: no frame '{frame}'")
        R, p = self.link_poses(x)
        return p[f.body] + R[f.body] @ f.xyz, R[f.body] @ f.R

    def hand_pose(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Hand position and rotation (hand -> Σ_I) in Σ_I."""
        p, R, _ = self._eval["hand_state"](self._checked(x, "hand_pose"))
        return p, R

    def hand_velocity(self, x) -> np.ndarray:
        """``[v; omega]`` of the hand point in Σ_I."""
        return self._eval["hand_state"](self._checked(x, "hand_velocity"))[2]

    def system_com(self, x) -> np.ndarray:
        """The system mass centre in Σ_I."""
        return self._eval["momentum"](self._checked(x, "system_com"))[2]

    def system_inertia(self, x) -> tuple[float, np.ndarray, np.ndarray]:
        """Total mass, mass centre (Σ_I) and rotational inertia about it (Σ_I axes), joints locked."""
        _, _, com, inertia = self._eval["momentum"](self._checked(x, "system_inertia"))
        return self.total_mass, com, inertia

    # --- momentum and inertia -----------------------------------------------------------

    def momentum(self, x) -> tuple[np.ndarray, np.ndarray]:
        """Total linear momentum P and angular momentum L about Σ_I's origin, in Σ_I."""
        h = self._eval["momentum"](self._checked(x, "momentum"))[0]
        return h[:3], h[3:]

    def kinetic_energy(self, x) -> float:
        """Kinetic energy (J) at the state ``x``."""
        return float(self._eval["momentum"](self._checked(x, "kinetic_energy"))[1][0])

    def inertia_blocks(self, x):
        """``(H_b, H_bm, H_m, c)``: blocks of the mass matrix in ``nu = [v_B, w_B, qd]`` and the
        nonlinear term, so that ``H nu_dot + c = [F_B; N_B; tau]`` (``F_B``, ``N_B``: external
        force and torque about the base origin, zero for a free-floating robot)."""
        return self._eval["inertia_blocks"](self._checked(x, "inertia_blocks"))

    def mass_matrix(self, x) -> np.ndarray:
        """The full mass matrix ``[[H_b, H_bm], [H_bm^T, H_m]]`` in ``nu = [v_B, w_B, qd]``."""
        H_b, H_bm, H_m, _ = self.inertia_blocks(x)
        return np.block([[H_b, H_bm], [H_bm.T, H_m]])

    def generalized_inertia(self, x) -> tuple[np.ndarray, np.ndarray]:
        """``(H*, c*)`` with ``H* qdd + c* = tau`` for a free-floating robot.

        ``H* = H_m - H_bm^T H_b^-1 H_bm``; ``c*`` the matching nonlinear term.
        """
        return self._eval["generalized_inertia"](self._checked(x, "generalized_inertia"))

    def generalized_jacobian(self, x) -> np.ndarray:
        """``J*`` (6 x n): joint rates to the hand's ``[v; omega]`` in Σ_I under zero momentum."""
        return self._eval["generalized_jacobian"](self._checked(x, "generalized_jacobian"))

    def generalized_jacobian_drift(self, x) -> np.ndarray:
        """``J̇* qd`` (6,), so that the hand acceleration is ``J* qdd + J̇* qd`` under zero momentum."""
        return self._eval["generalized_jacobian_drift"](self._checked(x, "generalized_jacobian_drift"))

    def fixed_base_jacobian(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The conventional hand Jacobian with the base held still, and its drift ``J̇ qd``."""
        return self._eval["fixed_base_jacobian"](self._checked(x, "fixed_base_jacobian"))

    def control_terms(self, x) -> dict[str, np.ndarray]:
        """Everything a resolved-acceleration controller needs, from one compiled call."""
        return dict(zip(CONTROL_TERMS, self._eval["control_terms"](self._checked(x, "control_terms"))))

    # --- dynamics ---------------------------------------------------------------------

    def forward_dynamics(self, x, tau) -> np.ndarray:
        """State derivative for the input ``tau`` (same layout as ``x``): the joint torques, no external force; with
        thrusters ``u = [tau; f; n]`` (:attr:`n_inputs`), their wrench on the base in the base frame."""
        try:  # the checks are written out: this is the hottest public method
            x, tau = np.asarray(x, dtype=float), np.asarray(tau, dtype=float)
        except (TypeError, ValueError):
            self._refuse_types("forward_dynamics", x=x, tau=tau)
        if x.shape != self._x_shape or tau.shape != self._u_shape:
            self._refuse_shapes("forward_dynamics", x=x, tau=tau)
        xdot = self._eval["forward_dynamics"](x, tau)
        if not math.isfinite(xdot[-1]):  # the inputs are examined only if the result is not finite (see below)
            self._refuse("forward_dynamics", x, tau=tau)
        return xdot

    def prescribed_dynamics(self, x, qdd) -> tuple[np.ndarray, np.ndarray]:
        """For prescribed joint accelerations: the state derivative and the joint torques they need.

        The base is free: its acceleration is what makes the external wrench zero.
        """
        try:
            x, qdd = np.asarray(x, dtype=float), np.asarray(qdd, dtype=float)
        except (TypeError, ValueError):
            self._refuse_types("prescribed_dynamics", x=x, qdd=qdd)
        if x.shape != self._x_shape or qdd.shape != self._n_shape:
            self._refuse_shapes("prescribed_dynamics", x=x, qdd=qdd)
        xdot, tau = self._eval["prescribed_dynamics"](x, qdd)
        if not math.isfinite(tau[-1]):
            self._refuse("prescribed_dynamics", x, qdd=qdd)
        return xdot, tau

    def inverse_dynamics(self, x, nu_dot) -> np.ndarray:
        """Generalized forces ``H nu_dot + c``: ``[F_B; N_B; tau]`` (see :meth:`inertia_blocks`)."""
        try:
            x, nu_dot = np.asarray(x, dtype=float), np.asarray(nu_dot, dtype=float)
        except (TypeError, ValueError):
            self._refuse_types("inverse_dynamics", x=x, nu_dot=nu_dot)
        if x.shape != self._x_shape or nu_dot.shape != self._nu_shape:
            self._refuse_shapes("inverse_dynamics", x=x, nu_dot=nu_dot)
        Q = self._eval["inverse_dynamics"](x, nu_dot)
        if not math.isfinite(Q.dot(Q)):
            self._refuse("inverse_dynamics", x, nu_dot=nu_dot)
        return Q

    def __repr__(self) -> str:
        actuated = (f", wheels={list(self.actuators.wheels)}" if self.wheels else "") + \
            (", thrusters" if self.thrusters is not None else "")
        return f"Robot({self.name!r}, {self.n} joints, hand={self.hand!r}, mass={self.total_mass:g} kg{actuated})"


_MIN_QUAT_NORM2 = 1e-12  # a base quaternion shorter than 1e-6 is taken for a zero one (not normalisable)
_STATE_PARTS = (("r_B", 3), ("quat_B", 4), ("q", None), ("v_B", 3), ("w_B", 3), ("qd", None))


def _state_entry(k: int, n: int) -> str:
    """The name of entry ``k`` of a state (``q[2]``, ``w_B[0]``)."""
    for name, size in _STATE_PARTS:
        size = n if size is None else size
        if k < size:
            return f"{name}[{k}]"
        k -= size
    return f"x[{k}]"


def _shape_text(array: np.ndarray) -> str:
    return "a single number" if array.ndim == 0 else f"shape {array.shape}"


def _numbers(value, shape: tuple, name: str, where: str, finite: bool = True, reshape: bool = False) -> np.ndarray:
    """``value`` as a float array of ``shape`` (finite, if asked; with ``reshape``, any array of as many
    values is reshaped), or an :class:`InputError` naming ``name``."""
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {name} must be numbers of shape {shape}, got {type(value).__name__}") from None
    if reshape and array.size == math.prod(shape):
        array = array.reshape(shape)
    if array.shape != shape:
        raise InputError(f"{where}: {name} needs {shape[0] if len(shape) == 1 else shape} values, "
                         f"got {_shape_text(array)}")
    if finite and not np.all(np.isfinite(array)):
        raise InputError(f"{where}: {name} is not finite: {array.tolist()}")
    return array


class _Evaluators(dict):
    """Fast callers of a robot's functions with its parameters bound, made on first use."""

    def __init__(self, functions: CompiledFunctions, params: np.ndarray):
        super().__init__()
        self.functions, self.params = functions, params

    def __missing__(self, name: str):
        f = self.functions[name]
        call = self[name] = Evaluator(f, {f.n_in() - 1: self.params}).call
        return call


def load_robot(path: str | Path, hand: str = "hand", actuators: Actuators | None = None) -> Robot:
    """Read a free-floating robot from a URDF file.

    Parameters
    ----------
    path : str or Path
        The URDF file: its root link is the base, the rest a tree of revolute (or fixed) joints.
    hand : str
        The end-effector link.
    actuators : Actuators, optional
        The base's reaction wheels (joints of the base, by name, with their limits) and thrusters
        (:mod:`framework.actuators`).

    Returns
    -------
    Robot
        The model; its CasADi functions are built once per structure and compiled on first use.

    Raises
    ------
    ModelError
        A file that cannot be used (malformed, unsupported joint, non-physical body), in one line.
    """
    return Robot(load_description(path), hand, actuators)
