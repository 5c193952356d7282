"""Readings of a serial robot printed as a table of links (the paper's Table 1): many geometries, one model.

The paper gives each link's mass, the distances ``a_i`` (joint i to the mass centre) and ``b_i`` (mass
centre to joint i+1) and three principal moments in a link frame fixed by a convention (third axis on
the joint axis, first axis toward the next joint "if possible"), but not the joint axes. A *reading*
fixes what the table leaves open (:class:`Reading`): each joint's axis in the straight pose, the first
axis of a frame whose joint axis lies along the arm (a roll joint), whether such a link's mass centre
and next joint lie on the arm line or sideways along that first axis, the unknown body's frame, and the
direction of its mass centre.

Every reading has the same topology, so one CasADi function serves them all: the joint axes and
joint origins are an input (:data:`GEOMETRY_SIZE` values) beside the inertial parameters, and the
body frames are aligned with the base in the straight pose (the paper's link frames enter only through
the parameters, rotated into them). :class:`ReadingModel` compiles, once, the zero-momentum base
signals and the MC / EM regressors of such a chain; :func:`paper_frame_map` expresses the unknown
body's parameters in its paper frame (the frame of the printed Table 2 / 3 columns).
"""

from __future__ import annotations

import itertools
import warnings
from dataclasses import dataclass
from types import SimpleNamespace

import casadi as ca
import numpy as np
from scipy.spatial.transform import Rotation

from .. import dynamics as dyn
from ..compiled import Evaluator, compile_function
from ..errors import IdentificationError
from ..inertia import from_sharp, phi_of, sharp
from ..spatial import rigid_inertia_inverse
from .likelihood import base_motion
from .regressors import regressor_expressions

AXES = {"x": np.array([1.0, 0.0, 0.0]), "y": np.array([0.0, 1.0, 0.0]), "z": np.array([0.0, 0.0, 1.0])}
ARM = AXES["x"]  # the straight arm extends along the base's x axis
CHUNK = 64  # samples per call of the mapped, compiled functions


@dataclass(frozen=True)
class Reading:
    """One reading of the printed table.

    ``axes``: each joint's axis in the straight pose (one letter per joint, ``x`` along the arm).
    ``roll_first``: the first axis of a roll joint's frame (its joint axis along the arm), ``y`` or ``z``.
    ``roll_com``: a roll link's mass centre and next joint ``arm`` (on the arm line) or ``sideways``
    (along its frame's first axis, as the convention's zeros in a_i(2), a_i(3) say).
    ``u_frame``: the unknown body's frame ``paper`` (the convention, from the last joint's axis) or
    ``aligned`` (every axis that of the base, first along the arm).
    ``object_com``: the unknown body's a(1) along its frame's ``first`` axis or along the ``arm``.
    """

    axes: str
    roll_first: str = "y"
    roll_com: str = "arm"
    u_frame: str = "paper"
    object_com: str = "first"

    @property
    def name(self) -> str:
        return f"{self.axes}-{self.roll_first}-{self.roll_com}-{self.u_frame}-{self.object_com}"

    def frame(self, joint: int) -> np.ndarray:
        """The paper's frame of link ``joint`` (1-based): columns its first, second, third axes."""
        return _FRAMES[self.axes[joint - 1], self.roll_first]

    def along(self, joint: int) -> np.ndarray:
        """The direction of link ``joint``'s a_i and b_i."""
        if self.axes[joint - 1] == "x" and self.roll_com == "arm":
            return ARM
        return self.frame(joint)[:, 0]

    def u_rotation(self) -> np.ndarray:
        """The unknown body's frame (columns in the aligned frame)."""
        return self.frame(len(self.axes)) if self.u_frame == "paper" else np.eye(3)


def _frame(axis: str, roll_first: str) -> np.ndarray:
    third = AXES[axis]
    first = ARM if axis != "x" else AXES[roll_first]
    frame = np.column_stack([first, np.cross(third, first), third])
    frame.flags.writeable = False
    return frame


_FRAMES = {(axis, first): _frame(axis, first) for axis in AXES for first in "yz"}


def enumerate_readings(joints: int) -> list[Reading]:
    """Every distinct reading of a ``joints``-joint arm (choices that change nothing are dropped)."""
    seen, out = set(), []
    for axes in itertools.product("xyz", repeat=joints):
        axes = "".join(axes)
        rolls = "x" in axes
        for first, com, uf, oc in itertools.product("yz" if rolls else "y", ("arm", "sideways") if rolls else ("arm",),
                                                    ("paper", "aligned"), ("first", "arm")):
            r = Reading(axes, first, com, uf, oc)
            if np.allclose(r.u_rotation()[:, 0], ARM):
                r = Reading(axes, first, com, uf, "first")  # a(1) along the first axis is along the arm
            if r not in seen:
                seen.add(r)
                out.append(r)
    return out


@dataclass(frozen=True)
class LinkTable:
    """The printed table: per body (base first) mass, a, b and the three moments in its paper frame;
    the unknown body (the last link with its object) as mass, a(1) and moments."""

    mass: tuple
    a: tuple
    b: tuple
    moments: tuple  # per body: (I11, I22, I33)
    unknown: tuple  # (mass, a1, (I11, I22, I33))

    @property
    def joints(self) -> int:
        return len(self.mass) - 1


def geometry(reading: Reading, table: LinkTable) -> np.ndarray:
    """The model's geometry input: per joint its axis (3) and its origin in the parent's frame (3)."""
    out = []
    for j in range(1, table.joints + 1):
        if j == 1:
            offset = table.b[0] * ARM  # the base's b: its mass centre (frame origin) to joint 1
        else:
            offset = (table.a[j - 1] + table.b[j - 1]) * reading.along(j - 1)
        out += [*AXES[reading.axes[j - 1]], *offset]
    return np.array(out)


def unknown_theta(reading: Reading, table: LinkTable) -> tuple[float, np.ndarray, np.ndarray]:
    """The unknown body's mass, mass centre and inertia about it, in the aligned frame."""
    m, a1, moments = table.unknown
    R = reading.u_rotation()
    com = a1 * (R[:, 0] if reading.object_com == "first" else ARM)
    return m, com, R @ np.diag(moments) @ R.T


def parameters(reading: Reading, table: LinkTable, unknown: bool = True) -> np.ndarray:
    """The parameter vector of every body (10 each: mass, mass centre, inertia#), aligned frames; the
    last body carries the object (``unknown``) or is the bare link."""
    out = [table.mass[0], 0.0, 0.0, 0.0, *sharp(np.diag(table.moments[0]))]
    for j in range(1, table.joints + 1):
        if j == table.joints and unknown:
            m, com, inertia = unknown_theta(reading, table)
        else:
            R = reading.frame(j)
            m, com, inertia = table.mass[j], table.a[j] * reading.along(j), R @ np.diag(table.moments[j]) @ R.T
        out += [m, *com, *sharp(inertia)]
    return np.array(out, dtype=float)


def hand_offset(reading: Reading, table: LinkTable) -> np.ndarray:
    """The hand (end of the last link) from the last joint, in the aligned frame."""
    n = table.joints
    return (table.a[n] + table.b[n]) * reading.along(n)


def paper_frame_map(reading: Reading) -> np.ndarray:
    """``T`` with ``phi_aligned = T phi_paper`` (φ = (1/m, a, I#)): regressor columns in the unknown body's
    paper frame are ``A_aligned @ T``."""
    R = reading.u_rotation()
    T = np.zeros((10, 10))
    T[0, 0] = 1.0
    T[1:4, 1:4] = R
    for k in range(6):
        e = np.zeros(6)
        e[k] = 1.0
        T[4:10, 4 + k] = sharp(R @ from_sharp(e) @ R.T)
    return T


def truth_paper(table: LinkTable) -> np.ndarray:
    """φ of the unknown body in its paper frame (a(1) along the first axis, the moments on the diagonal)."""
    m, a1, moments = table.unknown
    return phi_of(m, [a1, 0.0, 0.0], np.diag(moments))


def _symbolic_chain(joints: int):
    g = ca.SX.sym("geometry", 6 * joints)
    bodies = [SimpleNamespace(parent=-1, axis=None, origin_xyz=np.zeros(3), origin_R=np.eye(3))]
    for j in range(joints):
        bodies.append(SimpleNamespace(parent=j, axis=g[6 * j : 6 * j + 3], origin_xyz=g[6 * j + 3 : 6 * j + 6],
                                      origin_R=np.eye(3)))
    return g, SimpleNamespace(bodies=bodies)


def build_functions(joints: int) -> tuple[ca.Function, ca.Function]:
    """``signals(joints (3n), geometry, params) -> base signals (12)`` and
    ``regressors(measurement (3n+12), geometry, params) -> [vec A_MC, y_MC, vec A_EM, y_EM] (132)``."""
    g, desc = _symbolic_chain(joints)
    params = ca.SX.sym("params", dyn.PARAMS_PER_BODY * (joints + 1))
    motion = ca.SX.sym("joints", 3 * joints)
    twist, rate, _ = base_motion(desc, motion, params)
    signals = ca.Function("reading_signals", [motion, g, params], [ca.vertcat(twist, rate)], {"cse": True})
    meas = ca.SX.sym("measurement", 3 * joints + 12)
    A_mc, y_mc, A_em, y_em = regressor_expressions(desc, joints, meas, params)
    rows = ca.vertcat(ca.vec(A_mc), y_mc, ca.vec(A_em), y_em)
    return signals, ca.Function("reading_regressors", [meas, g, params], [rows], {"cse": True})


def build_jacobian(joints: int) -> ca.Function:
    """``jacobian(q (n), geometry, params, hand (3)) -> vec J* (36)``: the generalized Jacobian (zero momentum)
    of the hand at ``hand`` (in the last body's frame), base at the origin and aligned."""
    g, desc = _symbolic_chain(joints)
    params = ca.SX.sym("params", dyn.PARAMS_PER_BODY * (joints + 1))
    q, hand = ca.SX.sym("q", joints), ca.SX.sym("hand", 3)
    x = ca.vertcat(ca.SX.zeros(3), ca.DM([0, 0, 0, 1]), q, ca.SX.zeros(6 + joints))
    tree = dyn.build_tree(desc, x, params)
    m, com, inertia = dyn.system_inertia(tree)
    _, B, _ = dyn.crba(tree)
    p_hand = tree.p[joints] + tree.R[joints] @ hand
    T_hand = dyn.point_twist_map(p_hand)
    J_star = T_hand @ dyn.joint_columns(tree, joints) - T_hand @ rigid_inertia_inverse(m, com, inertia) @ B
    return ca.Function("reading_jacobian", [q, g, params, hand], [ca.vec(J_star)], {"cse": True})


_EVALUATORS: dict = {}  # per compiled function, its bound-buffer caller
_COMPILED: dict[int, tuple] = {}


class ReadingModel:
    """The compiled functions of :func:`build_functions` for a chain of ``joints`` joints (made once per
    process, cached on disk like every compiled model), evaluated in chunks of samples."""

    def __init__(self, joints: int):
        if joints not in _COMPILED:
            signals, regressors = build_functions(joints)
            _COMPILED[joints] = (compile_function(signals.map(CHUNK), "readings"),
                                 compile_function(regressors.map(CHUNK), "readings"),
                                 # -O0: called once per reading (861 calls in ffsr all: 60 ms more than at
                                 # -O1, 0.25 s less of compiling)
                                 compile_function(build_jacobian(joints).map(CHUNK), "readings", flags=["-O0"]))
        self.joints = joints
        self._signals, self._regressors, self._jacobian = _COMPILED[joints]

    @staticmethod
    def _mapped(f, rows: np.ndarray, *params: np.ndarray) -> np.ndarray:
        """``f`` (a map over :data:`CHUNK` samples) at every row; each of ``params`` one vector for all rows or
        one row per row (many readings in one batch). Through bound buffers: no CasADi matrices are built."""
        N = len(rows)
        blocks = -(-N // CHUNK)
        call = _EVALUATORS.get(f.name())
        if call is None:
            call = _EVALUATORS[f.name()] = Evaluator(f).call

        def padded(a):
            out = np.zeros((blocks * CHUNK, a.shape[1]))
            out[:N] = a
            out[N:] = a[-1]  # a valid model (not zeros) in the padding rows
            return out

        rows = padded(rows)
        params = [padded(a) if a.ndim == 2 else np.tile(a, CHUNK) for a in (np.asarray(q, float) for q in params)]
        out = []
        for b in range(blocks):
            part = slice(b * CHUNK, (b + 1) * CHUNK)
            # column-major (values, CHUNK) blocks: the rows of a part, C-ordered
            out.append(call(rows[part].ravel(), *(a[part].ravel() if a.ndim == 2 else a for a in params)).T)
        return np.concatenate(out)[:N]

    def signals(self, joint_rows: np.ndarray, g: np.ndarray, p: np.ndarray) -> np.ndarray:
        """Base signals ``(N, 12)`` (v_B, w_B, a_B, alpha_B in the base frame) at joint rows ``(N, 3n)``."""
        y = self._mapped(self._signals, np.atleast_2d(joint_rows), g, p)
        if not np.all(np.isfinite(y)):
            raise IdentificationError("a reading's base signals are not finite")
        return y

    def smallest_singular_values(self, q_rows: np.ndarray, g: np.ndarray, p: np.ndarray, hand) -> np.ndarray:
        """σ_min of the generalized Jacobian at each row of joint angles ``(N, n)`` (the true parameters)."""
        J = self._mapped(self._jacobian, np.atleast_2d(q_rows), g, p, hand).reshape(-1, 6, 6).transpose(0, 2, 1)
        return np.linalg.svd(J, compute_uv=False)[:, -1]

    def regressors(self, measurements: np.ndarray, g: np.ndarray, p: np.ndarray) -> dict:
        """``{"MC": (A, y), "EM": (A, y)}`` stacked over measurement rows ``(N, 3n+12)``."""
        out = self._mapped(self._regressors, np.atleast_2d(measurements), g, p)
        N = len(out)
        A_mc = out[:, :60].reshape(N, 10, 6).transpose(0, 2, 1).reshape(6 * N, 10)
        A_em = out[:, 66:126].reshape(N, 10, 6).transpose(0, 2, 1).reshape(6 * N, 10)
        return {"MC": (A_mc, out[:, 60:66].ravel()), "EM": (A_em, out[:, 126:132].ravel())}


def urdf_text(reading: Reading, table: LinkTable, name: str, comment: str) -> str:
    """A robot file of the reading without the object: every link frame at its joint, aligned with the
    base in the straight pose, except the last link's, which is its paper frame (so the unknown body's
    parameters, a payload on that link, are in the frame of the printed tables); the hand at the end of
    the last link."""
    from_matrix = Rotation.from_matrix
    n, g = table.joints, geometry(reading, table).reshape(-1, 6)
    R_u = reading.u_rotation()

    def inertial(mass, com, inertia):
        i = inertia
        return (f'    <inertial><origin xyz="{_xyz(com)}"/><mass value="{mass:g}"/>\n'
                f'      <inertia ixx="{i[0, 0]:g}" ixy="{i[0, 1]:g}" ixz="{i[0, 2]:g}" iyy="{i[1, 1]:g}" '
                f'iyz="{i[1, 2]:g}" izz="{i[2, 2]:g}"/></inertial>\n')

    p = parameters(reading, table, unknown=False).reshape(-1, 10)
    lines = ['<?xml version="1.0"?>', f"<!-- {comment} -->", f'<robot name="{name}">',
             '  <link name="base">', inertial(p[0, 0], p[0, 1:4], from_sharp(p[0, 4:])).rstrip("\n"), "  </link>"]
    for j in range(1, n + 1):
        R = R_u if j == n else np.eye(3)
        with warnings.catch_warnings():  # a gimbal lock (pitch ±90 deg) still gives a valid rpy
            warnings.simplefilter("ignore", UserWarning)
            rpy = from_matrix(R).as_euler("xyz")
        parent = "base" if j == 1 else f"link{j - 1}"
        lines += [f'  <joint name="joint{j}" type="continuous">',
                  f'    <parent link="{parent}"/><child link="link{j}"/>',
                  f'    <origin xyz="{_xyz(g[j - 1, 3:])}" rpy="{_xyz(rpy)}"/><axis xyz="{_xyz(R.T @ g[j - 1, :3])}"/>',
                  "  </joint>", f'  <link name="link{j}">',
                  inertial(p[j, 0], R.T @ p[j, 1:4], R.T @ from_sharp(p[j, 4:]) @ R).rstrip("\n"), "  </link>"]
    hand = R_u.T @ hand_offset(reading, table)
    lines += ['  <joint name="hand_joint" type="fixed">', f'    <parent link="link{n}"/><child link="hand"/>',
              f'    <origin xyz="{_xyz(hand)}"/>', "  </joint>", '  <link name="hand"/>', "</robot>", ""]
    return "\n".join(lines)


def _xyz(v) -> str:
    return " ".join(f"{0.0 if abs(x) < 1e-15 else x:.17g}" for x in v)
