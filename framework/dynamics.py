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
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca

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
    return ca.vertcat(v_B, quat_rate(quat, w_B), qd)


def _geometry(value):
    """A body's joint axis, origin or rotation as a CasADi value: constants become DM, symbols stay symbols
    (so one function can take the geometry as an input, e.g. to compare many readings of a robot)."""
    return value if isinstance(value, (ca.SX, ca.MX)) else ca.DM(value)


def build_tree(desc: Description, x, params) -> Tree:
    """Kinematics, twists and spatial inertias of every body (paper Eqs. 1-6)."""
    n = len(desc.bodies) - 1
    r_B, quat, q, v_B, w_B, qd = split_state(x, n)
    parent = [b.parent for b in desc.bodies]
    R, p, S = [quat_to_matrix(quat)], [r_B], [None]
    V = [ca.vertcat(v_B + ca.cross(r_B, w_B), w_B)]
    for i, body in enumerate(desc.bodies[1:], start=1):
        Rp, pp = R[body.parent], p[body.parent]
        R_zero = Rp @ _geometry(body.origin_R)
        R.append(R_zero @ axis_rotation(_geometry(body.axis), q[i - 1]))
        p.append(pp + Rp @ _geometry(body.origin_xyz))
        k = R_zero @ _geometry(body.axis)
        S.append(ca.vertcat(ca.cross(p[i], k), k))
        V.append(V[body.parent] + S[i] * qd[i - 1])
    masses, coms, inertias, M = [], [], [], []
    for i in range(len(desc.bodies)):
        m, c, I = unpack_inertial(params, i)
        com = p[i] + R[i] @ c
        inertia = R[i] @ I @ R[i].T
        masses.append(m)
        coms.append(com)
        inertias.append(inertia)
        M.append(spatial_inertia(m, com, inertia))
    return Tree(parent, R, p, S, V, M, masses, coms, inertias)


def base_acceleration(x, n, nu_dot_base):
    """Spatial acceleration of the base, ``A_0 = X_B [v̇_B; ẇ_B] + Ẋ_B [v_B; w_B]``."""
    r_B, _, _, v_B, w_B, _ = split_state(x, n)
    a, alpha = nu_dot_base[0:3], nu_dot_base[3:6]
    return ca.vertcat(a + ca.cross(v_B, w_B) + ca.cross(r_B, alpha), alpha)


def base_coordinates_rate(x, n, A0):
    """Inverse of :func:`base_acceleration`: ``[v̇_B; ẇ_B]`` from the base's spatial acceleration."""
    r_B, _, _, v_B, w_B, _ = split_state(x, n)
    alpha = A0[3:6]
    return ca.vertcat(A0[0:3] - ca.cross(v_B, w_B) - ca.cross(r_B, alpha), alpha)


def accelerations(tree: Tree, qd, A0, qdd):
    """Spatial accelerations of every body (paper Eqs. 7-12): ``A_i = A_parent + S_i qdd_i + V_i x S_i qd_i``."""
    A = [A0]
    for i in range(1, len(tree.M)):
        A.append(A[tree.parent[i]] + tree.S[i] * qdd[i - 1] + motion_cross(tree.V[i], tree.S[i]) * qd[i - 1])
    return A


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
    F = [M @ Ai + force_cross(V, M @ V) for M, V, Ai in zip(tree.M, tree.V, A)]
    Fc = tree.composite(F)
    tau = ca.vertcat(*[ca.dot(tree.S[i], Fc[i]) for i in range(1, len(Fc))])
    return Fc, tau


def system_inertia(tree: Tree):
    """Total mass, mass centre and rotational inertia about it, in Σ_I."""
    m = sum(tree.mass[1:], tree.mass[0])
    com = sum((mi * ci for mi, ci in zip(tree.mass[1:], tree.com[1:])), tree.mass[0] * tree.com[0]) / m
    inertia = 0
    for mi, ci, Ii in zip(tree.mass, tree.com, tree.inertia):
        d = skew(ci - com)
        inertia = inertia + Ii - mi * (d @ d)
    return m, com, inertia


def aba(tree: Tree, qd, tau, f_base=None):
    """Articulated-body algorithm with a free base; ``f_base`` an external wrench on the base (a spatial force
    at O, None: none).

    Returns the base's spatial acceleration and the joint accelerations.
    """
    nb = len(tree.M)
    IA = list(tree.M)
    pA = [force_cross(V, M @ V) for V, M in zip(tree.V, tree.M)]
    if f_base is not None:
        pA[0] = pA[0] - f_base
    c = [None] + [motion_cross(tree.V[i], tree.S[i]) * qd[i - 1] for i in range(1, nb)]
    U, D, u = [None] * nb, [None] * nb, [None] * nb
    for i in range(nb - 1, 0, -1):
        U[i] = IA[i] @ tree.S[i]
        D[i] = ca.dot(tree.S[i], U[i])
        u[i] = tau[i - 1] - ca.dot(tree.S[i], pA[i])
        Ia = IA[i] - (U[i] @ U[i].T) / D[i]
        pa = pA[i] + Ia @ c[i] + U[i] * (u[i] / D[i])
        IA[tree.parent[i]] = IA[tree.parent[i]] + Ia
        pA[tree.parent[i]] = pA[tree.parent[i]] + pa
    A = [-ldl_solve(IA[0], pA[0])]
    qdd = []
    for i in range(1, nb):
        Ai = A[tree.parent[i]] + c[i]
        qdd_i = (u[i] - ca.dot(U[i], Ai)) / D[i]
        qdd.append(qdd_i)
        A.append(Ai + tree.S[i] * qdd_i)
    return A[0], ca.vertcat(*qdd)


def crba(tree: Tree):
    """Composite inertias and the blocks ``B = [Mc_j S_j]`` and ``H_m`` of the mass matrix."""
    nb = len(tree.M)
    Mc = tree.composite(tree.M)
    B = ca.horzcat(*[Mc[j] @ tree.S[j] for j in range(1, nb)])
    Hm = ca.SX.zeros(nb - 1, nb - 1)
    for i in range(1, nb):
        for j in tree.ancestors(i):
            Hm[i - 1, j - 1] = Hm[j - 1, i - 1] = ca.dot(tree.S[i], Mc[i] @ tree.S[j])
    return Mc, B, Hm


def point_twist_map(point):
    """Maps a twist at O to ``[v; omega]`` of the body point at ``point`` (v = v_O + omega x point)."""
    return ca.vertcat(ca.horzcat(ca.SX.eye(3), -skew(point)), ca.horzcat(ca.SX.zeros(3, 3), ca.SX.eye(3)))


def joint_columns(tree: Tree, body: int):
    """``[S_j]`` for the joints between the base and ``body`` (zero columns for the others)."""
    n = len(tree.M) - 1
    cols = [ca.SX.zeros(6, 1) for _ in range(n)]
    for j in tree.ancestors(body):
        cols[j - 1] = tree.S[j]
    return ca.horzcat(*cols)
