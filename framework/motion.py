"""Time profiles: prescribed joint motions and joint torques.

A *joint motion* gives every joint's angle, rate and acceleration at time t;
joints it does not drive are locked at their angle. A *torque profile* gives
the joint torques at time t. Both are plain callables, so a user can pass any
function of their own; the classes here are the ones the configs name.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CosineRamp:
    """``theta(t) = start + amplitude (1 - cos(pi t / duration)) / 2`` for ``0 <= t <= duration``, then held.

    Rest to rest: rate and acceleration are zero at both ends of the ramp; the
    rate peaks at ``amplitude pi / (2 duration)`` mid-way.
    """

    start: float
    amplitude: float
    duration: float

    def __call__(self, t: float) -> tuple[float, float, float]:
        if t >= self.duration:
            return self.start + self.amplitude, 0.0, 0.0
        if t <= 0.0:
            return self.start, 0.0, 0.0
        w = np.pi / self.duration
        half = 0.5 * self.amplitude
        return self.start + half * (1 - np.cos(w * t)), half * w * np.sin(w * t), half * w * w * np.cos(w * t)


@dataclass(frozen=True)
class JointMotion:
    """Joint ``driven`` follows ``profile``; every other joint is locked at ``q0``."""

    q0: np.ndarray
    driven: int
    profile: CosineRamp

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, qd, qdd = np.array(self.q0, dtype=float), np.zeros(len(self.q0)), np.zeros(len(self.q0))
        q[self.driven], qd[self.driven], qdd[self.driven] = self.profile(t)
        return q, qd, qdd


@dataclass(frozen=True)
class SinePulse:
    """One joint's torque ``amplitude sin(2 pi t / period)`` for ``start <= t < start + duration``, else zero."""

    n: int
    joint: int
    amplitude: float
    period: float
    start: float = 0.0
    duration: float = np.inf

    def __call__(self, t: float, x=None) -> np.ndarray:
        tau = np.zeros(self.n)
        if self.start <= t < self.start + self.duration:
            tau[self.joint] = self.amplitude * np.sin(2 * np.pi * (t - self.start) / self.period)
        return tau
