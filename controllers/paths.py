"""Desired hand paths: pose, twist and acceleration of the hand in Σ_I at time t.

A path is a callable ``path(t) -> HandTarget``. Twists and accelerations are
``[v; omega]`` and ``[a; omega_dot]`` of the hand point in Σ_I, linear first,
as everywhere in the framework.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation


class HandTarget(NamedTuple):
    """Desired hand position ``p`` (3,), rotation ``R`` (hand -> Σ_I), ``twist`` (6,) and ``accel`` (6,), all in Σ_I."""

    p: np.ndarray
    R: np.ndarray
    twist: np.ndarray
    accel: np.ndarray


def smooth_step(t: float, duration: float) -> tuple[float, float, float]:
    """``s(t) = t/T - sin(2 pi t/T) / (2 pi)`` on ``[0, T]``, 0 before and 1 after; returns ``(s, s', s'')``.

    Rest to rest: rate and acceleration are zero at both ends, the acceleration
    is continuous (the path of paper Fig. 5).
    """
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0, 0.0
    w = 2 * np.pi / duration
    return t / duration - np.sin(w * t) / (2 * np.pi), (1 - np.cos(w * t)) / duration, w * np.sin(w * t) / duration


@dataclass(frozen=True)
class StraightLinePath:
    """The hand moves from ``(p0, R0)`` by ``displacement`` along a straight line, turning by ``rotation``.

    Position ``p0 + s(t) displacement``; rotation ``exp(s(t) [rotation x]) R0``
    (``rotation``: a rotation vector in Σ_I, zero in the paper: orientation
    constant), with ``s`` from :func:`smooth_step`. ``duration`` 0 holds the
    start pose for ever (a set point).
    """

    p0: np.ndarray
    R0: np.ndarray
    displacement: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    duration: float = 0.0

    def samples(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The desired positions (N, 3) and rotations (N, 3, 3) at the times ``t`` (N,), as ``self(t_k)`` gives
        them one by one."""
        t = np.asarray(t, dtype=float)
        s = np.array([smooth_step(tk, self.duration)[0] for tk in t]) if self.duration > 0 else np.zeros(len(t))
        d, phi = np.asarray(self.displacement, float), np.asarray(self.rotation, float)
        R0 = np.asarray(self.R0, float)
        R = Rotation.from_rotvec(s[:, None] * phi).as_matrix() @ R0 if phi.any() else np.tile(R0, (len(t), 1, 1))
        return self.p0 + s[:, None] * d, R

    def __call__(self, t: float) -> HandTarget:
        s, sd, sdd = smooth_step(t, self.duration) if self.duration > 0 else (0.0, 0.0, 0.0)
        d, phi = np.asarray(self.displacement, float), np.asarray(self.rotation, float)
        R = Rotation.from_rotvec(s * phi).as_matrix() @ self.R0 if phi.any() else np.asarray(self.R0, float)
        return HandTarget(self.p0 + s * d, R, np.concatenate([sd * d, sd * phi]), np.concatenate([sdd * d, sdd * phi]))
