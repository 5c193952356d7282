"""Reactionless resolved acceleration control: a redundant arm's null space keeps the base attitude still.

For a free-floating robot with ``n > 6`` joints the hand task ``x_ddot = J* q_ddot + J*_dot q_dot``
leaves ``n - 6`` joint accelerations free: the null space of ``J*`` (Nenchev, Umetani and Yoshida
1992 use it on a redundant free-flying arm; the *reaction null space* of Nenchev et al. 1999 moves
the arm without disturbing its base). Without external forces the base accelerations are affine
in the joint accelerations (the base rows of ``H nu_dot + c = [0; tau]``),

    H_b nu_b_dot + H_bm q_ddot + c_b = 0   =>   w_B_dot = A_w q_ddot + b_w,
    A_w, b_w = the angular rows of -H_b^-1 H_bm and -H_b^-1 c_b

(``-H_b^-1 H_bm`` is also the base twist per joint rate under zero momentum; the model compiles no
base Jacobian or drift, so both come from :meth:`Robot.inertia_blocks`, one 6x6 solve). The
controller takes the RAC solution ``q_ddot_0`` and adds the null-space term ``N z`` (``N`` an
orthonormal basis of ker ``J*``) that minimises

    | w_B_dot + Kw w_B + Kr phi_B |^2 + mu^2 |z|^2,
    z = -(M^T M + mu^2 I)^-1 M^T (A_w q_ddot_0 + b_w + Kw w_B + Kr phi_B),   M = A_w N,

with ``phi_B`` the rotation vector of ``R_B R_B0^T`` (the base's turn from its attitude at
:meth:`reset`) and ``mu`` a damping that bounds ``z`` where the null space barely reaches the base.
The hand acceleration is untouched (``J* N = 0``), so the hand tracks as with RAC; with one redundant
joint only the component of the base motion along ``M`` is controlled (a planar motion's reaction,
about the plane's normal, can be cancelled; a general one only in part). All terms come from the
controller's own model (``control_terms`` and ``inertia_blocks``): the plant is never shown to it.
"""

from __future__ import annotations

from dataclasses import replace
from typing import NamedTuple

import numpy as np

from framework.config import Key
from framework.model import Robot

from .gains import Gains
from .rac import ControlSettings, DampedLeastSquares, ResolvedAccelerationController
from .task import NullMotion, Task, base_terms, null_space


class ReactionlessCommand(NamedTuple):
    """One evaluation: the RAC fields of :class:`controllers.rac.Command` and the base's.

    ``base_rate`` |w_B| (rad/s) and ``base_angle`` |phi_B| (rad) at the measured state;
    ``authority`` the largest singular value of ``M = A_w N`` (base angular acceleration per
    unit null-space joint acceleration; 0 where the null space cannot turn the base).
    """

    tau: np.ndarray
    error: np.ndarray
    sigma_min: float
    damping: float
    saturated: bool
    base_rate: float
    base_angle: float
    authority: float


class ReactionlessRAC(ResolvedAccelerationController):
    """RAC with the generalized Jacobian, plus a null-space term that stills the base (module docstring).

    ``rate_gain`` Kw (1/s) and ``attitude_gain`` Kr (1/s^2) weigh the base angular velocity and
    attitude error in the null-space objective; ``null_damping`` is ``mu``. A continuous controller:
    after :meth:`reset` (which fixes the attitude to hold) it is a pure function of ``(t, x)``. Whatever
    the task's ``redundancy`` says, its null space is the reaction null space; the task (``[task] dofs``)
    must leave joints to it: more joints than the task's dimension.
    """

    continuous = True
    SERIES = ("sigma_min", "damping", "base_rate", "base_angle", "authority")
    OPTIONS = {
        "rate_gain": Key("float", 4.0, unit="1/s", minimum=0.0,
                         doc="Kw: weight of the base angular velocity in the null-space objective"),
        "attitude_gain": Key("float", 4.0, unit="1/s^2", minimum=0.0,
                             doc="Kr: weight of the base attitude error (from the start attitude); 0: rate only"),
        "null_damping": Key("float", 0.01, minimum=0.0,
                            doc="mu: damping of the null-space least squares (bounds the null-space acceleration)"),
    }

    @classmethod
    def from_config(cls, model: Robot, path, options: dict, settings: ControlSettings):
        """The built-in ``reactionless`` of a control study: its ``options`` and the study's shared settings."""
        return cls(model, path, settings.gains, options["rate_gain"], options["attitude_gain"],
                   options["null_damping"], settings.inverse, settings.torque_limit, settings.task)

    def __init__(self, model: Robot, path, gains: Gains, rate_gain: float = 4.0, attitude_gain: float = 4.0,
                 null_damping: float = 0.01, inverse: DampedLeastSquares = DampedLeastSquares(), torque_limit=None,
                 task: Task = Task()):
        if model.n <= task.size:
            raise ValueError(f"{model.name}: reactionless control needs a redundant arm (more than {task.size} "
                             f"joints for {task.description}), the robot has {model.n}")
        for name, value in (("rate_gain", rate_gain), ("attitude_gain", attitude_gain),
                            ("null_damping", null_damping)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        task = replace(task, redundancy="reactionless")
        super().__init__(model, path, gains, "generalized", inverse, torque_limit, task,
                         NullMotion(task, rate_gain, attitude_gain, null_damping))

    @property
    def rate_gain(self) -> float:
        return self.null_motion.rate_gain

    @property
    def attitude_gain(self) -> float:
        return self.null_motion.attitude_gain

    @property
    def null_damping(self) -> float:
        return self.null_motion.null_damping

    def base_terms(self, x) -> tuple[np.ndarray, np.ndarray]:
        """``(A_w, b_w)`` of the model: ``w_B_dot = A_w q_ddot + b_w`` with no external wrench on the system."""
        return base_terms(self.model, x)

    def null_term(self, x, J: np.ndarray, qdd0: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """``(N z, |w_B|, |phi_B|, authority)``: the null-space joint accelerations that still the base."""
        self.null_motion.ready("reactionless RAC")
        null, d = self.null_motion.reactionless(self.model, x, null_space(J), qdd0)
        return null, d["base_rate"], d["base_angle"], d["authority"]

    def evaluate(self, t: float, x) -> ReactionlessCommand:
        """The command for measured state ``x`` at time ``t``, with what went into it."""
        command, d = self.command(t, x)
        return ReactionlessCommand(*command, d["base_rate"], d["base_angle"], d["authority"])
