"""The free-floating multibody algorithms, written once on CasADi expressions.

Every quantity is in the inertial frame Σ_I and spatial vectors are referred to
its origin O (see :mod:`framework.spatial`). Working in one frame keeps each
algorithm a short loop over the bodies in topological order:

* kinematics: body rotations ``R_i``, frame origins ``p_i``, joint motion
  subspaces ``S_i = [p_i x k_i; k_i]`` and body twists ``V_i`` (paper Eqs. 1-6);
* RNEA (Newton-Euler, Luh-Walker-Paul) for inverse dynamics (paper Eqs. 25-45);
* CRBA composite inertias for the inertia blocks H_b, H_bm, H_m;
* ABA (Featherstone) with a floating base for forward dynamics;
* the generalized inertia H* and Jacobian J* (Umetani and Yoshida) under zero
  momentum, with the drift J̇* q̇ by automatic differentiation.

The base coordinates are those of the state: ``v_B`` (velocity of the base
frame origin) and ``w_B`` (base angular velocity), both in Σ_I. They map to the
base twist by ``V_0 = X_B [v_B; w_B]`` with ``X_B = [[1, [r_B x]], [0, 1]]``.

Inertial parameters are inputs (a vector of 10 per body: mass, mass centre and
inertia about it, in the body frame), so one compiled model serves every
payload; the geometry is folded into the expressions as constants.

The algorithms take SX or MX. On SX every step inlines into one expression (a
small robot's functions, the identification's). On MX each step on one body's
quantities (a :func:`per_body` function) is a call of a small SX function, one
per step and body geometry: the graph of a large robot stays a sequence of
calls, which compiles in time linear in the joints (see :mod:`framework.model`).
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass

import casadi as ca
import numpy as np

from .layout import StateLayout
from .spatial import (
    axis_rotation,
    force_cross,
    ldl_solve,
    motion_cross,
    quat_rate,
    quat_to_matrix,
    skew,
    spatial_inertia,
)
from .urdf import Description

PARAMS_PER_BODY = 10


def per_body(step):
    """A step of an algorithm on one body's quantities, written on SX; keyword arguments are constants
    (a body's geometry: numbers, or SX symbols where the geometry is an input).

    On SX arguments it runs as written, inlining into the caller's expression. On MX arguments it is a call of
    an SX function of the step, made once per step, constants and argument shapes (its name is a digest of
    them, so the generated code does not depend on the order robots are built in); bodies of the same geometry
    share it. On the same arguments both give the same operations, so the same numbers."""
    made: dict[tuple, tuple[ca.Function, bool]] = {}

    @functools.wraps(step)
    def apply(*args, **constants):
        if not any(isinstance(a, ca.MX) for a in args):
            return step(*args, **constants)
        args = [a if isinstance(a, ca.MX) else ca.MX(ca.DM(a)) for a in args]
        key = (tuple((k, np.asarray(v, dtype=float).tobytes(), np.shape(v)) for k, v in sorted(constants.items())),
               tuple(a.shape for a in args))
        if key not in made:
            symbols = [ca.SX.sym(f"a{k}", *a.shape) for k, a in enumerate(args)]
            result = step(*symbols, **constants)
            outputs = result if isinstance(result, tuple) else (result,)
            name = f"{step.__name__.strip('_')}_{hashlib.sha256(repr(key).encode()).hexdigest()[:12]}"
            function = ca.Function(name, symbols, [ca.densify(ca.SX(o)) for o in outputs], {"cse": True})
            made[key] = function, isinstance(result, tuple)
        function, several = made[key]
        outputs = function.call(args)
        return tuple(outputs) if several else outputs[0]

    return apply


def zeros(like, rows: int, cols: int = 1):
    """Zeros of the symbol type of ``like`` (SX or MX)."""
    return (ca.MX if isinstance(like, ca.MX) else ca.SX).zeros(rows, cols)


def unpack_inertial(params, i):
    """Mass, mass centre and symmetric inertia of body ``i`` from the parameter vector
    (layout of :meth:`framework.urdf.Inertial.vector`, written out here for CasADi expressions)."""
    m, c, I = params[10 * i], params[10 * i + 1 : 10 * i + 4], params[10 * i + 4 : 10 * i + 10]
    inertia = ca.vertcat(
        ca.horzcat(I[0], I[1], I[2]), ca.horzcat(I[1], I[3], I[4]), ca.horzcat(I[2], I[4], I[5])
    )
    return m, c, inertia


@dataclass
class Tree:
    """The model evaluated at a (symbolic) state: everything the algorithms share."""

    parent: list[int]
    R: list  # body rotations (body -> Σ_I)
    p: list  # body frame origins in Σ_I
    S: list  # joint motion subspaces (index i for body i; S[0] is None)
    V: list  # body twists
    M: list  # spatial inertias at O
    mass: list
    com: list  # body mass centres in Σ_I
    inertia: list  # rotational inertias about the mass centres, in Σ_I

    def composite(self, items):
        """Sum ``items`` (one per body) over each body's subtree (leaves to root)."""
        total = list(items)
        for i in range(len(total) - 1, 0, -1):
            total[self.parent[i]] = total[self.parent[i]] + total[i]
        return total

    def ancestors(self, i):
        """Joint indices (bodies) from the base to body ``i``, inclusive, base excluded."""
        chain = []
        while i > 0:
            chain.append(i)
            i = self.parent[i]
        return chain[::-1]


def split_state(x, n):
    """``x = [r_B, quat_B, q, v_B, w_B, qd]`` -> its six parts."""
    return tuple(StateLayout(n).view(x))


def position_rate(x, n):
    """Time derivative of the position part ``[r_B, quat_B, q]`` of the state."""
    _, quat, _, v_B, w_B, qd = split_state(x, n)
    return ca.vertcat(v_B, _quat_rate(quat, w_B), qd)


_quat_rate = per_body(quat_rate)


def _geometry(value):
    """A body's joint axis, origin or rotation as a CasADi value: constants become DM, symbols stay symbols
    (so one function can take the geometry as an input, e.g. to compare many readings of a robot)."""
    return value if isinstance(value, (ca.SX, ca.MX)) else ca.DM(value)


def build_tree(desc: Description, x, params) -> Tree:
    """Kinematics, twists and spatial inertias of every body (paper Eqs. 1-6)."""
    n = len(desc.bodies) - 1
    r_B, quat, q, v_B, w_B, qd = split_state(x, n)
    parent = [b.parent for b in desc.bodies]
    R0, V0 = _base_kinematics(r_B, quat, v_B, w_B)
    R, p, S, V = [R0], [r_B], [None], [V0]
    for i, body in enumerate(desc.bodies[1:], start=1):
        Ri, pi, Si, Vi = _joint_kinematics(R[body.parent], p[body.parent], V[body.parent], q[i - 1], qd[i - 1],
                                           origin_R=body.origin_R, axis=body.axis, origin_xyz=body.origin_xyz)
        R.append(Ri)
        p.append(pi)
        S.append(Si)
        V.append(Vi)
    masses, coms, inertias, M = [], [], [], []
    for i in range(len(desc.bodies)):
        m, com, inertia, Mi = _body_inertia(R[i], p[i], params[PARAMS_PER_BODY * i : PARAMS_PER_BODY * (i + 1)])
        masses.append(m)
        coms.append(com)
        inertias.append(inertia)
        M.append(Mi)
    return Tree(parent, R, p, S, V, M, masses, coms, inertias)


@per_body
def _base_kinematics(r_B, quat, v_B, w_B):
    return quat_to_matrix(quat), ca.vertcat(v_B + ca.cross(r_B, w_B), w_B)


@per_body
def _joint_kinematics(R_parent, p_parent, V_parent, q, qd, *, origin_R, axis, origin_xyz):
    R_zero = R_parent @ _geometry(origin_R)
    R = R_zero @ axis_rotation(_geometry(axis), q)
    p = p_parent + R_parent @ _geometry(origin_xyz)
    k = R_zero @ _geometry(axis)
    S = ca.vertcat(ca.cross(p, k), k)
    return R, p, S, V_parent + S * qd


@per_body
def _body_inertia(R, p, params):
    m, c, I = unpack_inertial(params, 0)
    com = p + R @ c
    inertia = R @ I @ R.T
    return m, com, inertia, spatial_inertia(m, com, inertia)


def base_acceleration(x, n, nu_dot_base):
    """Spatial acceleration of the base, ``A_0 = X_B [v̇_B; ẇ_B] + Ẋ_B [v_B; w_B]``."""
    r_B, _, _, v_B, w_B, _ = split_state(x, n)
    return _base_acceleration(r_B, v_B, w_B, nu_dot_base)


@per_body
def _base_acceleration(r_B, v_B, w_B, nu_dot_base):
    a, alpha = nu_dot_base[0:3], nu_dot_base[3:6]
    return ca.vertcat(a + ca.cross(v_B, w_B) + ca.cross(r_B, alpha), alpha)


def base_coordinates_rate(x, n, A0):
    """Inverse of :func:`base_acceleration`: ``[v̇_B; ẇ_B]`` from the base's spatial acceleration."""
    r_B, _, _, v_B, w_B, _ = split_state(x, n)
    return _base_coordinates_rate(r_B, v_B, w_B, A0)


@per_body
def _base_coordinates_rate(r_B, v_B, w_B, A0):
    alpha = A0[3:6]
    return ca.vertcat(A0[0:3] - ca.cross(v_B, w_B) - ca.cross(r_B, alpha), alpha)


def accelerations(tree: Tree, qd, A0, qdd):
    """Spatial accelerations of every body (paper Eqs. 7-12): ``A_i = A_parent + S_i qdd_i + V_i x S_i qd_i``."""
    A = [A0]
    for i in range(1, len(tree.M)):
        A.append(_acceleration(A[tree.parent[i]], tree.S[i], tree.V[i], qdd[i - 1], qd[i - 1]))
    return A


@per_body
def _acceleration(A_parent, S, V, qdd, qd):
    return A_parent + S * qdd + motion_cross(V, S) * qd


def point_acceleration(V, A, point):
    """Classical acceleration of the body point at ``point`` from the body's twist and spatial acceleration."""
    v, w = V[0:3], V[3:6]
    return A[0:3] + ca.cross(A[3:6], point) + ca.cross(w, v + ca.cross(w, point))


def rnea(tree: Tree, qd, A0, qdd):
    """Newton-Euler: body wrenches needed for base acceleration ``A0`` and joint accelerations.

    Returns the composite wrenches ``Fc`` (``Fc[0]`` is the external wrench on
    the whole system at O) and the joint torques ``tau_i = S_i . Fc_i``.
    """
    A = accelerations(tree, qd, A0, qdd)
    F = [_body_wrench(M, V, Ai) for M, V, Ai in zip(tree.M, tree.V, A)]
    Fc = tree.composite(F)
    tau = ca.vertcat(*[ca.dot(tree.S[i], Fc[i]) for i in range(1, len(Fc))])
    return Fc, tau


@per_body
def _body_wrench(M, V, A):
    return M @ A + force_cross(V, M @ V)


def system_inertia(tree: Tree):
    """Total mass, mass centre and rotational inertia about it, in Σ_I."""
    m = sum(tree.mass[1:], tree.mass[0])
    com = sum((mi * ci for mi, ci in zip(tree.mass[1:], tree.com[1:])), tree.mass[0] * tree.com[0]) / m
    inertia = 0
    for mi, ci, Ii in zip(tree.mass, tree.com, tree.inertia):
        inertia = _add_about(inertia, Ii, mi, ci, com)
    return m, com, inertia


@per_body
def _add_about(total, inertia, mass, com, about):
    """``total`` plus a body's rotational inertia about the point ``about`` (parallel axes)."""
    d = skew(com - about)
    return total + inertia - mass * (d @ d)


def aba(tree: Tree, qd, tau, f_base=None):
    """Articulated-body algorithm with a free base; ``f_base`` an external wrench on the base (a spatial force
    at O, None: none).

    Returns the base's spatial acceleration and the joint accelerations.
    """
    nb = len(tree.M)
    IA = list(tree.M)
    pA = [_bias_wrench(V, M) for V, M in zip(tree.V, tree.M)]
    if f_base is not None:
        pA[0] = pA[0] - f_base
    c = [None] + [_velocity_product(tree.V[i], tree.S[i], qd[i - 1]) for i in range(1, nb)]
    U, D, u = [None] * nb, [None] * nb, [None] * nb
    for i in range(nb - 1, 0, -1):
        U[i], D[i], u[i], Ia, pa = _articulate(IA[i], pA[i], tree.S[i], c[i], tau[i - 1])
        IA[tree.parent[i]] = IA[tree.parent[i]] + Ia
        pA[tree.parent[i]] = pA[tree.parent[i]] + pa
    A = [_free_base_acceleration(IA[0], pA[0])]
    qdd = []
    for i in range(1, nb):
        qdd_i, Ai = _joint_acceleration(A[tree.parent[i]], c[i], U[i], D[i], u[i], tree.S[i])
        qdd.append(qdd_i)
        A.append(Ai)
    return A[0], ca.vertcat(*qdd)


@per_body
def _bias_wrench(V, M):
    return force_cross(V, M @ V)


@per_body
def _velocity_product(V, S, qd):
    return motion_cross(V, S) * qd


@per_body
def _articulate(IA, pA, S, c, tau):
    """ABA's backward step at one body: its ``U``, ``D``, ``u`` and what it passes to its parent."""
    U = IA @ S
    D = ca.dot(S, U)
    u = tau - ca.dot(S, pA)
    Ia = IA - (U @ U.T) / D
    return U, D, u, Ia, pA + Ia @ c + U * (u / D)


@per_body
def _free_base_acceleration(IA, pA):
    return -ldl_solve(IA, pA)


@per_body
def _joint_acceleration(A_parent, c, U, D, u, S):
    """ABA's forward step at one body: its joint acceleration and spatial acceleration."""
    Ai = A_parent + c
    qdd = (u - ca.dot(U, Ai)) / D
    return qdd, Ai + S * qdd


def crba(tree: Tree):
    """Composite inertias and the blocks ``B = [Mc_j S_j]`` and ``H_m`` of the mass matrix."""
    nb = len(tree.M)
    Mc = tree.composite(tree.M)
    B = ca.horzcat(*[Mc[j] @ tree.S[j] for j in range(1, nb)])
    entries = [[0] * (nb - 1) for _ in range(nb - 1)]
    for i in range(1, nb):
        for j in tree.ancestors(i):
            entries[i - 1][j - 1] = entries[j - 1][i - 1] = ca.dot(tree.S[i], Mc[i] @ tree.S[j])
    Hm = ca.vertcat(*[ca.horzcat(*row) for row in entries]) if nb > 1 else zeros(tree.M[0], 0, 0)
    return Mc, B, Hm


@per_body
def point_twist_map(point):
    """Maps a twist at O to ``[v; omega]`` of the body point at ``point`` (v = v_O + omega x point)."""
    return ca.vertcat(ca.horzcat(ca.SX.eye(3), -skew(point)), ca.horzcat(ca.SX.zeros(3, 3), ca.SX.eye(3)))


def joint_columns(tree: Tree, body: int):
    """``[S_j]`` for the joints between the base and ``body`` (zero columns for the others)."""
    n = len(tree.M) - 1
    cols = [zeros(tree.M[0], 6) for _ in range(n)]
    for j in tree.ancestors(body):
        cols[j - 1] = tree.S[j]
    return ca.horzcat(*cols)
