"""Feedback gains of resolved acceleration control, designed on the hand-error dynamics.

With an exact model, resolved acceleration control makes the hand acceleration
equal its reference ``a_ref = a_d - Kd e_dot - Kp e``, where ``e`` stacks the
position error ``p - p_d`` and the orientation error vector, and ``e_dot`` the
twist error. Each of the six error coordinates is then a double integrator
``e'' = u`` closed by ``u = -Kp e - Kd e_dot``; the 12-state system is

    A = [[0, I], [0, 0]],  B = [[0], [I]],  u = -K [e; e_dot],  K = [Kp, Kd].

Gains come from pole placement (Ackermann's formula per axis, which allows the
repeated poles of critical damping: in closed form, the bits of python-control's
``acker``), python-control's LQR on the 12-state system, or given matrices.
:meth:`Gains.error_dynamics` gives the closed loop as a :class:`control.StateSpace`,
also for an inexact model whose loop gain ``M`` (hand acceleration per unit of
reference) is not the identity; :meth:`Gains.poles` its poles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def _control():
    """python-control, imported when first used: the import (SciPy's signal and stats with it) is about 0.9 s of
    a process start, which a run that designs no gains (a refused config, ffsr list) need not pay."""
    import control

    return control

AXES = 6


def error_plant(n: int = AXES) -> tuple[np.ndarray, np.ndarray]:
    """``(A, B)`` of ``n`` double integrators, state ``[e; e_dot]``."""
    A = np.block([[np.zeros((n, n)), np.eye(n)], [np.zeros((n, n)), np.zeros((n, n))]])
    return A, np.vstack([np.zeros((n, n)), np.eye(n)])


def as_matrix(values, n: int, name: str) -> np.ndarray:
    """1 value: that times the identity; ``n`` values: the diagonal; ``n**2``: the row-major matrix."""
    v = np.asarray(values, dtype=float).ravel()
    if v.size == 1:
        return v[0] * np.eye(n)
    if v.size == n:
        return np.diag(v)
    if v.size == n * n:
        return v.reshape(n, n)
    raise ValueError(f"{name} needs 1, {n} or {n * n} numbers (scalar, diagonal or full matrix), got {v.size}")


@dataclass(frozen=True)
class Gains:
    """Proportional and derivative gains ``Kp``, ``Kd`` (6 x 6) on ``[position; orientation]`` errors.

    ``design`` says how they were obtained (shown in the study results).
    """

    Kp: np.ndarray
    Kd: np.ndarray
    design: str = "matrices"

    def __post_init__(self):
        poles = self.poles()
        if not np.all(poles.real < 0):
            raise ValueError(f"gains {self.design}: the error dynamics are not stable (poles {np.round(poles, 4)})")

    @property
    def K(self) -> np.ndarray:
        return np.hstack([self.Kp, self.Kd])

    def error_dynamics(self, M=None) -> "control.StateSpace":
        """Closed-loop error dynamics ``e'' = -M (Kp e + Kd e_dot)``; state ``[e; e_dot]``, output ``e``.

        ``M`` (6 x 6) is the loop gain of the robot and controller, the hand
        acceleration produced per unit of reference acceleration; the identity
        (default) for a controller whose model is exact.
        """
        _, B = error_plant()
        return _control().ss(self.closed_loop(M), B, np.hstack([np.eye(AXES), np.zeros((AXES, AXES))]), 0)

    def closed_loop(self, M=None) -> np.ndarray:
        """The state matrix ``A - B M K`` of :meth:`error_dynamics` (``M``: its loop gain, default the identity)."""
        A, B = error_plant()
        M = np.eye(AXES) if M is None else np.asarray(M, dtype=float)
        return A - B @ M @ self.K

    def poles(self, M=None) -> np.ndarray:
        """Poles of :meth:`error_dynamics`, slowest (largest real part) first."""
        p = np.linalg.eigvals(self.closed_loop(M)).astype(complex)  # (what python-control's poles() computes)
        return p[np.lexsort((p.imag, -p.real))]


def pole_placement(bandwidth: float, damping: float) -> Gains:
    """Every axis a second-order loop with natural frequency ``bandwidth`` (rad/s) and damping ratio ``damping``."""
    if not (bandwidth > 0 and damping > 0):
        raise ValueError(f"bandwidth and damping must be positive, got {bandwidth}, {damping}")
    root = np.sqrt(complex(damping**2 - 1))
    poles = bandwidth * np.array([-damping + root, -damping - root])
    # Ackermann's formula (repeated poles, damping 1, allowed) on one axis's double integrator, where it is the
    # desired characteristic polynomial's coefficients: python-control's acker gives these bits (a test), without
    # its import (and SciPy's signal), a second of every process that designs gains
    k = np.real(np.poly(poles))[[2, 1]]
    return Gains(k[0] * np.eye(AXES), k[1] * np.eye(AXES), f"poles: bandwidth {bandwidth:g} rad/s, damping {damping:g}")


def lqr(Q, R) -> Gains:
    """LQR on the 12-state error system; ``Q`` 12 x 12 on ``[e; e_dot]``, ``R`` 6 x 6 on the acceleration."""
    A, B = error_plant()
    K, _, _ = _control().lqr(A, B, as_matrix(Q, 2 * AXES, "Q"), as_matrix(R, AXES, "R"))
    K = np.asarray(K)
    return Gains(K[:, :AXES], K[:, AXES:], "lqr")


def from_matrices(Kp, Kd) -> Gains:
    """Gains given directly (1, 6 or 36 numbers each, see :func:`as_matrix`)."""
    return Gains(as_matrix(Kp, AXES, "Kp"), as_matrix(Kd, AXES, "Kd"), "matrices")
