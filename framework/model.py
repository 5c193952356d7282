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

import functools
import math
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from . import dynamics as dyn
from .actuators import Actuators
from .compiled import Columns, CompiledFunctions, Evaluator
from .errors import InputError, ModelError
from .layout import QUAT_B, R_B, StateLayout, StateView
from .spatial import quat_to_matrix, rigid_inertia_inverse, skew
from .urdf import Description, Inertial, check_inertial, load_description

_FUNCTION_CACHE: dict[tuple, CompiledFunctions] = {}


class JointLimits(NamedTuple):
    """Per joint (:attr:`Robot.joint_names` order), from the robot file's ``<limit>``: position ``lower`` and
    ``upper`` (rad), ``velocity`` (rad/s), ``effort`` (N m); ``inf`` (``-inf`` for ``lower``) where none is set."""

    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray
# Compiled at -O0 (a third to a quarter of the compile time, half the speed): functions called a few thousand
# times per study, once per control step at most. Measured over ffsr all: 15 000 to 25 000 calls each, 0.09 s of
# run time more against 1.6 s less of compiling (the -O1 remainder: forward and prescribed dynamics, control terms
# and momentum are called 50 000 to 1.3 million times).
RARELY_CALLED = ("generalized_inertia", "generalized_jacobian_drift", "inertia_blocks")
CONTROL_TERMS = ("p", "R", "twist", "J_star", "J_star_dot_qd", "H_star", "c_star", "J", "J_dot_qd")


# the functions: inputs (the parameters come last) and outputs (name: expression of _Model)
FUNCTIONS = {
    "forward_dynamics": (("x", "tau"), {"xdot": "forward"}),
    "prescribed_dynamics": (("x", "qdd"), {"xdot": "prescribed", "tau": "tau_pres"}),
    "inverse_dynamics": (("x", "nu_dot"), {"Q": "Q"}),
    "link_poses": (("x",), {"R": "rotations", "p": "origins"}),
    "hand_state": (("x",), {"p": "p_hand", "R": "R_hand", "twist": "twist_hand"}),
    "momentum": (("x",), {"h": "momentum", "T": "energy", "com": "com_tot", "I": "I_tot"}),
    "inertia_blocks": (("x",), {"H_b": "H_b", "H_bm": "H_bm", "H_m": "Hm", "c": "c_full"}),
    "generalized_inertia": (("x",), {"H_star": "H_star", "c_star": "c_star"}),
    "generalized_jacobian": (("x",), {"J_star": "J_star"}),
    "generalized_jacobian_drift": (("x",), {"J_star_dot_qd": "J_star_drift"}),
    "fixed_base_jacobian": (("x",), {"J": "J_fixed", "J_dot_qd": "J_fixed_drift"}),
    "control_terms": (("x",), dict(zip(CONTROL_TERMS, ("p_hand", "R_hand", "twist_hand", "J_star", "J_star_drift",
                                                        "H_star", "c_star", "J_fixed", "J_fixed_drift")))),
}
# From this many joints the functions are MX graphs of per-body SX functions (framework.dynamics.per_body) instead
# of one expression: gcc's time on one function grows faster than its size (register allocation), so a 48-joint
# forward dynamics and J* took 16 s of CPU to compile as expressions and take 3.6 s as calls (benchmarks/
# bench_scale.py). Below, one expression calls 5-8 % faster and compiles in about a second.
STRUCTURED_FROM = 8


def build_functions(desc: Description, hand: str, structured: bool | None = None,
                    thrusters: bool = False) -> list[ca.Function]:
    """Every model function, as CasADi functions of ``(x, ..., params)`` (``structured``: MX graphs of per-body
    functions; default: from :data:`STRUCTURED_FROM` joints); with ``thrusters`` the forward dynamics take
    ``u = [tau; f; n]``, the joint torques and the thrusters' wrench on the base (base frame, the torque about the
    base origin), instead of ``tau``."""
    model = _Model(desc, hand, structured, thrusters)
    return [model.function(name) for name in FUNCTIONS]


class _Model:
    """The symbolic inputs of the model functions and their expressions, each built on first use (with what it
    needs: building every expression of a six-joint robot took a second, most of it in CasADi's common
    subexpression elimination of functions a study never calls)."""

    def __init__(self, desc: Description, hand: str, structured: bool | None = None, thrusters: bool = False):
        nb, n = len(desc.bodies), len(desc.bodies) - 1
        self.structured = n >= STRUCTURED_FROM if structured is None else structured
        kind = ca.MX if self.structured else ca.SX
        self.n, self.frame, self.layout = n, desc.frames[hand], StateLayout(n)
        self.inputs = {"x": kind.sym("x", self.layout.nx), "tau": kind.sym("tau", n), "qdd": kind.sym("qdd", n),
                       "nu_dot": kind.sym("nu_dot", self.layout.nv),
                       "params": kind.sym("params", dyn.PARAMS_PER_BODY * nb)}
        self.thrusters = thrusters
        if thrusters:  # the forward dynamics' input u = [tau; f; n]
            self.inputs["u"] = kind.sym("u", n + 6)
        self.x = self.inputs["x"]
        self.parts = dyn.split_state(self.x, n)  # r_B, quat, q, v_B, w_B, qd
        self.tree = dyn.build_tree(desc, self.x, self.inputs["params"])
        self.e: dict = {}

    def __getitem__(self, key: str):
        if key not in self.e:
            _BUILDERS[key](self)
        return self.e[key]

    def function(self, name: str) -> ca.Function:
        """The CasADi function ``name`` of :data:`FUNCTIONS` (dense outputs, common subexpressions shared)."""
        inputs, outputs = FUNCTIONS[name]
        if self.thrusters and name == "forward_dynamics":
            inputs = ("x", "u")
        return ca.Function(name, [self.inputs[k] for k in (*inputs, "params")],
                           [ca.densify(self[key]) for key in outputs.values()], [*inputs, "params"], list(outputs),
                           {"cse": True})

    def xdot(self, nu_dot_base, joint_acc):
        """The state derivative from the base's coordinate accelerations and the joint accelerations."""
        return ca.vertcat(dyn.position_rate(self.x, self.n), nu_dot_base, joint_acc)

    def zeros(self, rows: int):
        return dyn.zeros(self.x, rows)


_BUILDERS: dict = {}


def _builds(*keys: str):
    """Registers a builder of the expressions ``keys`` of :class:`_Model`."""

    def register(builder):
        _BUILDERS.update(dict.fromkeys(keys, builder))
        return builder

    return register


@_builds("forward")
def _free_dynamics(m: _Model) -> None:
    """Forward dynamics by the articulated-body algorithm (with thrusters, under their wrench on the base)."""
    if m.thrusters:
        u = m.inputs["u"]
        A0, qdd_fd = dyn.aba(m.tree, m.parts[5], u[:m.n], base_wrench(m.x, u[m.n:]))
    else:
        A0, qdd_fd = dyn.aba(m.tree, m.parts[5], m.inputs["tau"])
    m.e["forward"] = m.xdot(dyn.base_coordinates_rate(m.x, m.n, A0), qdd_fd)


def base_wrench(x, wrench):
    """A base-frame wrench ``[f; n]`` on the base (torque about the base origin) as a spatial force at O, Σ_I."""
    r_B, quat = x[R_B], x[QUAT_B]
    R = quat_to_matrix(quat)
    f, torque = R @ wrench[0:3], R @ wrench[3:6]
    return ca.vertcat(f, torque + ca.cross(r_B, f))


@_builds("m_tot", "com_tot", "I_tot", "Mc0_inv")
def _system(m: _Model) -> None:
    """The system's mass, mass centre, rotational inertia and the inverse of its spatial inertia."""
    m.e["m_tot"], m.e["com_tot"], m.e["I_tot"] = dyn.system_inertia(m.tree)
    m.e["Mc0_inv"] = _rigid_inertia_inverse(m.e["m_tot"], m.e["com_tot"], m.e["I_tot"])


@_builds("Mc", "B", "Hm")
def _crba(m: _Model) -> None:
    m.e["Mc"], m.e["B"], m.e["Hm"] = dyn.crba(m.tree)


@_builds("prescribed", "tau_pres")
def _prescribed_dynamics(m: _Model) -> None:
    """Prescribed joint accelerations: the base moves so that no external wrench acts."""
    qdd = m.inputs["qdd"]
    Fc_bias, tau_bias = dyn.rnea(m.tree, m.parts[5], m.zeros(6), qdd)
    A0_pres = -m["Mc0_inv"] @ Fc_bias[0]
    m.e["tau_pres"] = tau_bias + m["B"].T @ A0_pres
    m.e["prescribed"] = m.xdot(dyn.base_coordinates_rate(m.x, m.n, A0_pres), qdd)


@_builds("Q", "c_full", "H_b", "H_bm")
def _inverse_dynamics(m: _Model) -> None:
    """Full inverse dynamics in the state's coordinates, ``Q = H nu_dot + c``, and the mass matrix's base blocks."""
    qd, nu_dot = m.parts[5], m.inputs["nu_dot"]
    XB = _base_twist_map(m.parts[0])
    Fc_id, tau_id = dyn.rnea(m.tree, qd, dyn.base_acceleration(m.x, m.n, nu_dot[:6]), nu_dot[6:])
    m.e["Q"] = ca.vertcat(XB.T @ Fc_id[0], tau_id)
    Fc_c, tau_c = dyn.rnea(m.tree, qd, dyn.base_acceleration(m.x, m.n, m.zeros(6)), m.zeros(m.n))
    m.e["c_full"] = ca.vertcat(XB.T @ Fc_c[0], tau_c)
    m.e["H_b"], m.e["H_bm"] = XB.T @ m["Mc"][0] @ XB, XB.T @ m["B"]


@_builds("H_star", "c_star")
def _generalized_inertia(m: _Model) -> None:
    """Generalized inertia and nonlinear term under zero momentum."""
    Fc0, tau0 = dyn.rnea(m.tree, m.parts[5], m.zeros(6), m.zeros(m.n))
    m.e["H_star"] = m["Hm"] - m["B"].T @ m["Mc0_inv"] @ m["B"]
    m.e["c_star"] = tau0 - m["B"].T @ m["Mc0_inv"] @ Fc0[0]


@_builds("p_hand", "R_hand", "twist_hand", "J_fixed", "J_star")
def _hand(m: _Model) -> None:
    """The hand's pose and twist, its fixed-base Jacobian and the generalized Jacobian J*."""
    tree, hb = m.tree, m.frame.body
    m.e["p_hand"] = p_hand = tree.p[hb] + tree.R[hb] @ ca.DM(m.frame.xyz)
    m.e["R_hand"] = tree.R[hb] @ ca.DM(m.frame.R)
    T_hand = dyn.point_twist_map(p_hand)
    m.e["twist_hand"] = T_hand @ tree.V[hb]
    m.e["J_fixed"] = J_fixed = T_hand @ dyn.joint_columns(tree, hb)
    m.e["J_star"] = J_fixed - T_hand @ m["Mc0_inv"] @ m["B"]


@_builds("J_star_drift", "J_fixed_drift")
def _drifts(m: _Model) -> None:
    """``J̇* qd`` and ``J̇ qd``, by forward differentiation along the motion (the state's position part moving
    at its rate; the fixed base's Jacobian along the joint angles only)."""
    qd, layout = m.parts[5], m.layout
    along_motion, along_joints = m.zeros(layout.nx), m.zeros(layout.nx)
    along_motion[layout.position] = dyn.position_rate(m.x, m.n)
    along_joints[layout.q] = qd
    m.e["J_star_drift"] = ca.jtimes(m["J_star"] @ qd, m.x, along_motion)
    m.e["J_fixed_drift"] = ca.jtimes(m["J_fixed"] @ qd, m.x, along_joints)


@_builds("momentum", "energy", "rotations", "origins")
def _bookkeeping(m: _Model) -> None:
    """Momentum, kinetic energy and every body's pose."""
    tree, nb = m.tree, len(m.tree.M)
    m.e["momentum"] = sum(tree.M[i] @ tree.V[i] for i in range(1, nb)) + tree.M[0] @ tree.V[0]
    m.e["energy"] = 0.5 * sum(ca.dot(tree.V[i], tree.M[i] @ tree.V[i]) for i in range(nb))
    m.e["rotations"] = ca.horzcat(*tree.R)
    m.e["origins"] = ca.horzcat(*tree.p)


_rigid_inertia_inverse = dyn.per_body(rigid_inertia_inverse)


@dyn.per_body
def _base_twist_map(r_B):
    """``X_B``: the base coordinates' velocities ``[v_B; w_B]`` to the base twist at O."""
    return ca.vertcat(ca.horzcat(ca.SX.eye(3), skew(r_B)), ca.horzcat(ca.SX.zeros(3, 3), ca.SX.eye(3)))


def _structure_key(desc: Description, hand: str) -> tuple:
    """What the compiled code depends on: geometry and topology, not inertial parameters."""
    geometry = tuple(
        (b.parent, None if b.axis is None else tuple(b.axis), tuple(b.origin_xyz), tuple(b.origin_R.ravel()))
        for b in desc.bodies
    )
    frame = desc.frames[hand]
    return geometry, frame.body, tuple(frame.xyz), tuple(frame.R.ravel())


# H*, the mass matrix and their terms grow with the square of the joints: a 100-joint chain's forward dynamics
# compiles in about 5 s of CPU, its control terms in about 32 s
MAX_JOINTS = 100


class Robot:
    """A free-floating robot: base, joints, bodies, a hand frame and compiled dynamics.

    Build one with :func:`load_robot`. A robot is immutable; :meth:`with_payload`
    returns a changed copy that shares the compiled functions.

    Every public method checks its arguments: a state of the wrong length, a torque of the
    wrong shape (a scalar is not spread over the joints), a non-finite value or a zero base
    quaternion is an :class:`~framework.errors.InputError` (also a ``ValueError``) that names
    the method and the argument. The state methods check ``x`` before the call. The dynamics
    methods check on the way in (each argument's length, then NumPy's copy into the compiled
    function's buffers, which refuses every other wrong shape and anything not numbers) and
    look for a non-finite input only when the result is not finite: the forward dynamics' last
    joint acceleration, the torque of the last joint in the prescribed dynamics and the
    generalized forces together depend on every input (through the free base, every joint's
    motion and torque moves every other joint), so one non-finite entry, or a zero quaternion,
    makes them NaN (a test checks every entry). That keeps a call within a few tenths of a
    microsecond of the unchecked one (:meth:`evaluator`, for hot loops).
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
    def joint_limits(self) -> "JointLimits":
        """The joints' limits from the robot file (:class:`JointLimits`, infinite where it sets none)."""
        limits = [b.limit for b in self.description.bodies[1:]]
        return JointLimits(*(np.array([getattr(k, f) for k in limits], dtype=float) for f in JointLimits._fields))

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
            model = _Model(self.description, self.hand, thrusters=thrusters)
            _FUNCTION_CACHE[key] = CompiledFunctions(list(FUNCTIONS), "robot", {name: ["-O0"] for name in RARELY_CALLED},
                                                     build=model.function)
        return _FUNCTION_CACHE[key]

    def symbolic(self, name: str) -> ca.Function:
        """The CasADi function ``name`` (inputs ``x, ..., params``), an SX function for building further
        expressions (a large robot's, compiled as calls of per-body functions, expanded into one expression)."""
        if name not in self._functions:
            raise InputError(f"{self.name}.symbolic: no function '{name}' (functions: {', '.join(self._functions)})")
        return self._functions.expanded(name)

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
        return self.with_zero_momentum(x)

    def with_zero_momentum(self, x) -> np.ndarray:
        """A copy of the state ``x`` whose base velocities make the total momentum zero (its pose, joint angles
        and joint rates kept)."""
        x = np.array(x, dtype=float)
        H_b, H_bm, _, _ = self.inertia_blocks(x)
        x[self.layout.base_velocity] = -np.linalg.solve(H_b, H_bm @ x[self.layout.qd])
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
        xdot = self._dynamics["forward_dynamics"](x, tau)  # checked on the way: see _Dynamics
        if not math.isfinite(xdot[-1]):  # finite inputs (the checked call refused any other)
            raise InputError(f"{self.name}.forward_dynamics: the result is not finite for finite inputs (|tau| up to "
                             f"{np.abs(tau).max():.3g} N m, |x| up to {np.abs(x).max():.3g}: an overflow, or a "
                             "singular state)")
        return xdot

    def prescribed_dynamics(self, x, qdd) -> tuple[np.ndarray, np.ndarray]:
        """For prescribed joint accelerations: the state derivative and the joint torques they need.

        The base is free: its acceleration is what makes the external wrench zero.
        """
        return self._dynamics["prescribed_dynamics"](x, qdd)

    def inverse_dynamics(self, x, nu_dot) -> np.ndarray:
        """Generalized forces ``H nu_dot + c``: ``[F_B; N_B; tau]`` (see :meth:`inertia_blocks`)."""
        return self._dynamics["inverse_dynamics"](x, nu_dot)

    @cached_property
    def _dynamics(self) -> "_Dynamics":
        return _Dynamics(self)

    def _refuse_dynamics(self, method: str, names: tuple[str, str], *values) -> None:
        """Raise :class:`InputError` naming the argument of a dynamics method that is not numbers, of the wrong
        shape or not finite (or a zero quaternion); return if all is well."""
        arguments = dict(zip(names, values))
        try:
            arrays = {name: np.asarray(value, dtype=float) for name, value in arguments.items()}
        except (TypeError, ValueError):
            self._refuse_types(method, **arguments)
        self._refuse_shapes(method, **arrays)
        x, (other, value) = arrays.pop("x"), arrays.popitem()
        self._refuse(method, x, **{other: value})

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
    """Fast callers of a robot's functions with its parameters bound, made on first use (``made``: their
    :class:`~framework.compiled.Evaluator` by name)."""

    def __init__(self, functions: CompiledFunctions, params: np.ndarray):
        super().__init__()
        self.functions, self.params = functions, params
        self.made: dict[str, Evaluator] = {}

    def __missing__(self, name: str):
        f = self.functions[name]
        evaluator = self.made[name] = Evaluator(f, {f.n_in() - 1: self.params})
        call = self[name] = evaluator.call
        return call


# the dynamics methods: their second argument, and the output entry that depends on every input
# (output, entry; None: the whole output), which the checked call examines for a non-finite result
_DYNAMICS = {"forward_dynamics": ("tau", (0, -1)), "prescribed_dynamics": ("qdd", (1, -1)),
             "inverse_dynamics": ("nu_dot", (0, None))}


class _Dynamics(dict):
    """The dynamics methods' checked callers (:meth:`~framework.compiled.Evaluator.checked`: a length check and
    NumPy's copy into the buffers on the way in; a look at the inputs only if the probed entry of the result is
    not finite), sharing the buffers of the robot's unchecked evaluators."""

    def __init__(self, robot: "Robot"):
        super().__init__()
        self.robot = robot

    def __missing__(self, name: str):
        robot, (other, probe) = self.robot, _DYNAMICS[name]
        robot._eval[name]  # noqa: B018  (made on first use)
        refuse = functools.partial(robot._refuse_dynamics, name, ("x", other))
        call = self[name] = robot._eval.made[name].checked(refuse, probe)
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
