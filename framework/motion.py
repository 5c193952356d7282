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
        # the acceleration jumps at both ends; on [0, duration] itself the ramp's own (one-sided)
        # values are returned, so a record of the ramp is smooth over its whole span
        if t > self.duration:
            return self.start + self.amplitude, 0.0, 0.0
        if t < 0.0:
            return self.start, 0.0, 0.0
        w = np.pi / self.duration
        half = 0.5 * self.amplitude
        return self.start + half * (1 - np.cos(w * t)), half * w * np.sin(w * t), half * w * w * np.cos(w * t)


@dataclass(frozen=True)
class SineSeries:
    """``theta'(t) = sum_l rates[l-1] sin(l pi t / duration)`` on ``[0, duration]``, from ``start``; held after.

    Rest to rest (the rate is zero at both ends) for any coefficients; the angle is
    ``start + sum_l rates[l-1] duration / (l pi) (1 - cos(l pi t / duration))``. The paper's
    :class:`CosineRamp` is the one-term series with ``rates = (amplitude pi / (2 duration),)``.
    Optimal excitation designs these coefficients.
    """

    start: float
    rates: tuple
    duration: float

    def __post_init__(self):
        object.__setattr__(self, "rates", tuple(float(c) for c in self.rates))

    def basis(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angle (less the start), rate and acceleration per unit coefficient: three (len(t), L) arrays."""
        return sine_basis(self.duration, len(self.rates), np.clip(np.atleast_1d(t), 0.0, self.duration))

    def __call__(self, t: float) -> tuple[float, float, float]:
        if t < 0.0:
            return self.start, 0.0, 0.0
        if t > self.duration:  # held at the end
            angle, _, _ = self.basis(self.duration)
            return self.start + float(angle[0] @ self.rates), 0.0, 0.0
        angle, rate, acc = self.basis(t)
        c = np.asarray(self.rates)
        return self.start + float(angle[0] @ c), float(rate[0] @ c), float(acc[0] @ c)


def sine_basis(duration: float, terms: int, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The :class:`SineSeries` basis at times ``t``: angle, rate and acceleration, each (len(t), terms)."""
    w = np.pi * np.arange(1, terms + 1) / duration
    wt = np.outer(np.asarray(t, dtype=float), w)
    return (1 - np.cos(wt)) / w, np.sin(wt), np.cos(wt) * w


@dataclass(frozen=True)
class JointMotion:
    """Each joint in ``profiles`` (index -> profile) follows its profile; the others are locked at ``q0``.

    The identification trials drive one joint (``JointMotion.one(q0, j, ramp)``);
    several entries give any smooth multi-joint motion.
    """

    q0: tuple
    profiles: dict

    @classmethod
    def one(cls, q0, joint: int, profile) -> "JointMotion":
        """From ``q0``, joint ``joint`` (its index) along ``profile``, the others locked."""
        return cls(tuple(np.asarray(q0, dtype=float)), {int(joint): profile})

    def __post_init__(self):
        object.__setattr__(self, "q0", tuple(float(v) for v in self.q0))
        for j in self.profiles:
            if not 0 <= j < len(self.q0):
                raise IndexError(f"joint index {j} out of range for {len(self.q0)} joints")
        # sine series of one duration and length, evaluated together (one basis for all of them; a designed
        # trial moves every joint, and a simulation asks for the motion at every solver step)
        series = [j for j, p in self.profiles.items() if type(p) is SineSeries]
        groups = {}
        for j in series:
            p = self.profiles[j]
            groups.setdefault((p.duration, len(p.rates)), []).append(j)
        object.__setattr__(self, "_groups", [(duration, terms, np.array(joints),
                                               np.array([self.profiles[j].start for j in joints]),
                                               np.array([self.profiles[j].rates for j in joints]).T)
                                              for (duration, terms), joints in groups.items()])
        object.__setattr__(self, "_others", [(j, p) for j, p in self.profiles.items() if j not in series])

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = len(self.q0)
        q, qd, qdd = np.array(self.q0), np.zeros(n), np.zeros(n)
        for duration, terms, joints, start, C in self._groups:
            if t < 0.0:
                q[joints] = start
                continue
            angle, rate, acc = sine_basis(duration, terms, (min(t, duration),))
            q[joints] = start + angle[0] @ C
            if t <= duration:  # held (at rest) after the end
                qd[joints], qdd[joints] = rate[0] @ C, acc[0] @ C
        for j, profile in self._others:
            q[j], qd[j], qdd[j] = profile(t)
        return q, qd, qdd

    def samples(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Angles, rates and accelerations at the times ``t``, each (len(t), n): the call at every time, the
        sine series of a group evaluated together."""
        t = np.asarray(t, dtype=float)
        q, qd, qdd = np.tile(self.q0, (len(t), 1)), np.zeros((len(t), len(self.q0))), np.zeros((len(t), len(self.q0)))
        for duration, terms, joints, start, C in self._groups:
            angle, rate, acc = sine_basis(duration, terms, np.clip(t, 0.0, duration))
            moving = ((t >= 0.0) & (t <= duration))[:, None]  # at rest before the start and held after the end
            q[:, joints] = np.where((t < 0.0)[:, None], start, start + angle @ C)
            qd[:, joints], qdd[:, joints] = np.where(moving, rate @ C, 0.0), np.where(moving, acc @ C, 0.0)
        for j, profile in self._others:
            q[:, j], qd[:, j], qdd[:, j] = np.array([profile(tk) for tk in t]).T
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
