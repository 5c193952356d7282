"""Identification trials: motions of the true robot (payload included) from rest.

The paper's protocol drives one joint along a rest-to-rest profile while
brakes lock the others; any prescribed multi-joint motion works the same way.
The base floats free, so total momentum stays zero; or its actuators hold it
(``base``: :mod:`framework.holds`), the reaction wheels' motion then solved, not
prescribed.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import IdentificationError, ModelError
from ..holds import check_mode
from ..model import Robot
from ..motion import CosineRamp, JointMotion, SineSeries
from ..simulate import Trajectory, simulate


@dataclass(frozen=True)
class Trial:
    """From rest at ``q0`` (rad), the joints in ``amplitudes`` (name -> rad) each move along
    ``theta0 + A (1 - cos(pi t / duration)) / 2``, those in ``series`` (name -> rate coefficients,
    rad/s) along a :class:`~framework.motion.SineSeries`; the others are locked. The record lasts
    ``duration``. ``base``: ``free_floating`` (the paper), ``attitude_hold`` or ``pose_hold``
    (:data:`framework.holds.MODES`)."""

    name: str
    q0: tuple
    amplitudes: dict
    duration: float
    series: dict = field(default_factory=dict)
    base: str = "free_floating"

    def motion(self, robot: Robot) -> JointMotion:
        profiles = {}
        for joint in [*self.amplitudes, *self.series]:
            if joint not in robot.joint_names:
                raise IdentificationError(
                    f"trial {self.name!r}: no joint named {joint!r} in {robot.name} (joints: {', '.join(robot.joint_names)})")
            j = robot.joint_names.index(joint)
            if joint in self.series:
                profiles[j] = SineSeries(self.q0[j], tuple(self.series[joint]), self.duration)
            else:
                profiles[j] = CosineRamp(self.q0[j], self.amplitudes[joint], self.duration)
        return JointMotion(tuple(self.q0), profiles)


def record_times(trial: Trial, rate_hz: float) -> np.ndarray:
    """The instants a trial is recorded at: every ``1 / rate_hz`` from 0 within its duration."""
    return np.arange(int(np.floor(trial.duration * rate_hz + 1e-9)) + 1) / rate_hz


def run_trial(robot: Robot, trial: Trial, rate_hz: float, rtol: float = 1e-11, atol: float = 1e-13) -> Trajectory:
    """Simulate a trial on ``robot`` (the true one), recording at ``rate_hz``."""
    if len(trial.q0) != robot.n:
        raise IdentificationError(f"trial {trial.name!r}: {len(trial.q0)} start angles for {robot.n} joints")
    if not trial.duration > 0:
        raise IdentificationError(f"trial {trial.name!r}: duration must be positive, got {trial.duration}")
    if not trial.amplitudes and not trial.series:
        raise IdentificationError(f"trial {trial.name!r}: drives no joint")
    if rate_hz * trial.duration < 2:
        raise IdentificationError(f"trial {trial.name!r}: {rate_hz} Hz over {trial.duration} s gives too few samples")
    try:
        check_mode(robot, trial.base, f"trial {trial.name!r}")
    except ModelError as exc:
        raise IdentificationError(str(exc)) from None
    motion = trial.motion(robot)
    t = record_times(trial, rate_hz)
    if robot.wheels:  # a wheel's speed is on the scale of its limit: its tolerances are relative to that scale (to
        # rtol of its largest speed and angle), else the solve's round-off in a still wheel's acceleration (1e-10 of a
        # driven wheel's) makes the steps shrink to ~1e-5 s (200 000 evaluations for one trial)
        atol = np.full(robot.nx, atol)
        index, wheels = np.arange(robot.nx), list(robot.wheels)
        scale = rtol * robot.actuators.max_speed
        atol[index[robot.layout.q][wheels]] = np.maximum(atol[index[robot.layout.q][wheels]], scale * trial.duration)
        atol[index[robot.layout.qd][wheels]] = np.maximum(atol[index[robot.layout.qd][wheels]], scale)
    return simulate(robot, robot.rest_state(np.asarray(trial.q0)), trial.duration, motion=motion, t_eval=t,
                    rtol=rtol, atol=atol, hold=None if trial.base == "free_floating" else trial.base)


def limit_violation(robot: Robot, trial: Trial, rate_hz: float = 1000.0) -> str | None:
    """The first way ``trial`` leaves the robot file's joint limits (:attr:`Robot.joint_limits`), as a sentence
    naming the joint, the limit and the trial's peak, or None if it keeps them: its joint angles (the locked
    ones at their start) within ``[lower, upper]`` and its rates within ``velocity``, checked at ``rate_hz``
    (at least 2001 instants) over the motion."""
    limits = robot.joint_limits
    motion = trial.motion(robot)
    t = np.linspace(0.0, trial.duration, max(2001, int(np.ceil(trial.duration * rate_hz)) + 1))
    q, qd, _ = motion.samples(t)
    for j, name in enumerate(robot.joint_names):
        low, high, peak = q[:, j].min(), q[:, j].max(), np.abs(qd[:, j]).max()
        if low < limits.lower[j]:
            return (f"trial {trial.name!r}: joint {name!r} reaches {low:.6g} rad, below its lower limit "
                    f"{limits.lower[j]:.6g} rad")
        if high > limits.upper[j]:
            return (f"trial {trial.name!r}: joint {name!r} reaches {high:.6g} rad, above its upper limit "
                    f"{limits.upper[j]:.6g} rad")
        if peak > limits.velocity[j]:
            return (f"trial {trial.name!r}: joint {name!r} reaches {peak:.6g} rad/s, above its velocity limit "
                    f"{limits.velocity[j]:.6g} rad/s")
    return None
