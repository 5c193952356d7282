"""Spatial algebra on CasADi expressions.

Conventions used by every module of the framework:

* Rotation matrices map coordinates in a body frame to coordinates in the
  frame above it (``x_parent = R @ x_body``).
* Quaternions are scalar last, ``(x, y, z, w)``, as in
  :class:`scipy.spatial.transform.Rotation`.
* Spatial vectors are *linear first* (as Pinocchio): a twist is
  ``V = [v_O; omega]`` and a wrench ``F = [f; n_O]``, both expressed in the
  inertial frame and referred to its origin ``O`` (``v_O`` is the velocity of
  the body point that momentarily coincides with ``O``).

The functions accept CasADi ``SX`` (the model is built symbolically once) and
also plain numbers where that is natural.
"""

from __future__ import annotations

import casadi as ca
import numpy as np


def skew(v):
    """Cross-product matrix ``[v x]`` (paper Eq. 17): ``skew(v) @ u == v x u``."""
    return ca.vertcat(
        ca.horzcat(0, -v[2], v[1]),
        ca.horzcat(v[2], 0, -v[0]),
        ca.horzcat(-v[1], v[0], 0),
    )


def axis_rotation(axis, angle):
    """Rotation by ``angle`` about the unit vector ``axis`` (Rodrigues)."""
    k = skew(axis)
    return ca.SX.eye(3) + ca.sin(angle) * k + (1 - ca.cos(angle)) * (k @ k)


def quat_to_matrix(quat):
    """Rotation matrix of a scalar-last quaternion; the quaternion is normalised first.

    Normalising here lets an integrator carry a quaternion that drifts off the
    unit sphere by round-off without the drift entering the kinematics.
    """
    x, y, z, w = quat[0], quat[1], quat[2], quat[3]
    s = 2 / (x * x + y * y + z * z + w * w)
    return ca.vertcat(
        ca.horzcat(1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w)),
        ca.horzcat(s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w)),
        ca.horzcat(s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y)),
    )


def quat_rate(quat, omega):
    """Time derivative of a scalar-last quaternion for an angular velocity in the outer frame.

    ``dq/dt = 1/2 (omega, 0) (x) q``: vector part ``(w omega + omega x v)/2``,
    scalar part ``-(omega . v)/2``.
    """
    v, w = quat[0:3], quat[3]
    return ca.vertcat(0.5 * (w * omega + ca.cross(omega, v)), -0.5 * ca.dot(omega, v))


def spatial_inertia(mass, com, inertia_com):
    """Spatial inertia at the origin ``O`` (linear first) of a body.

    ``com`` is the mass centre and ``inertia_com`` the rotational inertia about
    it, both in the frame the result is expressed in. The momentum of a body
    with twist ``V`` is ``spatial_inertia(...) @ V = [P; L_O]``.
    """
    c = skew(com)
    return ca.vertcat(
        ca.horzcat(mass * ca.SX.eye(3), -mass * c),
        ca.horzcat(mass * c, inertia_com - mass * (c @ c)),
    )


def motion_cross(V, W):
    """Spatial cross product of two twists, ``V x W``."""
    v, w = V[0:3], V[3:6]
    return ca.vertcat(ca.cross(w, W[0:3]) + ca.cross(v, W[3:6]), ca.cross(w, W[3:6]))


def force_cross(V, F):
    """Spatial cross product of a twist and a wrench, ``V x* F``."""
    v, w = V[0:3], V[3:6]
    return ca.vertcat(ca.cross(w, F[0:3]), ca.cross(v, F[0:3]) + ca.cross(w, F[3:6]))


def motion_cross_matrix(V):
    """The matrix of ``W -> V x W`` (:func:`motion_cross`)."""
    v, w = V[0:3], V[3:6]
    return ca.vertcat(ca.horzcat(skew(w), skew(v)), ca.horzcat(ca.SX.zeros(3, 3), skew(w)))


def force_cross_matrix(V):
    """The matrix of ``F -> V x* F`` (:func:`force_cross`)."""
    v, w = V[0:3], V[3:6]
    return ca.vertcat(ca.horzcat(skew(w), ca.SX.zeros(3, 3)), ca.horzcat(skew(v), skew(w)))


def rigid_inertia_inverse(mass, com, inertia_com):
    """Inverse of :func:`spatial_inertia` in closed form (one 3x3 inverse).

    With ``T = [[1, -[c x]], [0, 1]]`` mapping a twist at ``O`` to one at the
    mass centre, the inertia is ``T^T diag(m 1, I_c) T`` and its inverse
    ``T^-1 diag(1/m, I_c^-1) T^-T``.
    """
    c = skew(com)
    ic = ca.inv(inertia_com)
    return ca.vertcat(
        ca.horzcat(ca.SX.eye(3) / mass - c @ ic @ c, c @ ic),
        ca.horzcat(-ic @ c, ic),
    )


def ldl_solve(A, b):
    """Solve ``A x = b`` for a symmetric positive definite ``A`` by a symbolic LDL^T."""
    D, LT, p = ca.ldl(A, False)
    return ca.ldl_solve(b, D, LT, p)


# --- numeric helpers (NumPy) ----------------------------------------------------------


def rpy_matrix(rpy) -> np.ndarray:
    """URDF roll-pitch-yaw angles to a rotation matrix, ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def skew_np(v) -> np.ndarray:
    """NumPy twin of :func:`skew`."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])
