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

from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from framework.config import Key
from framework.errors import ControlError
from framework.model import Robot

from .gains import Gains
from .rac import ControlSettings, DampedLeastSquares, ResolvedAccelerationController, rotation_vector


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
    after :meth:`reset` (which fixes the attitude to hold) it is a pure function of ``(t, x)``.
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
                   options["null_damping"], settings.inverse, settings.torque_limit)

    def __init__(self, model: Robot, path, gains: Gains, rate_gain: float = 4.0, attitude_gain: float = 4.0,
                 null_damping: float = 0.01, inverse: DampedLeastSquares = DampedLeastSquares(), torque_limit=None):
        if model.n <= 6:
            raise ValueError(f"{model.name}: reactionless control needs a redundant arm (more than 6 joints), "
                             f"the robot has {model.n}")
        for name, value in (("rate_gain", rate_gain), ("attitude_gain", attitude_gain),
                            ("null_damping", null_damping)):
            if not (np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {value}")
        super().__init__(model, path, gains, "generalized", inverse, torque_limit)
        self.rate_gain, self.attitude_gain = float(rate_gain), float(attitude_gain)
        self.null_damping = float(null_damping)
        self.R_B0 = None

    def compiled_law(self):
        """None: the compiled RAC law has no null-space term; the loop calls this controller itself."""
        return None

    def reset(self, t0: float, x0) -> None:
        """Hold the base attitude of ``x0`` (the attitude error ``phi_B`` is measured from it)."""
        self.R_B0 = Rotation.from_quat(self.model.view(np.asarray(x0, float)).quat_B).as_matrix()

    def base_terms(self, x) -> tuple[np.ndarray, np.ndarray]:
        """``(A_w, b_w)`` of the model: ``w_B_dot = A_w q_ddot + b_w`` with no external wrench on the system."""
        H_b, H_bm, _, c = self.model.inertia_blocks(x)
        A = -np.linalg.solve(H_b, np.column_stack([H_bm, c[:6]]))
        return A[3:, :-1], A[3:, -1]

    def null_term(self, x, J: np.ndarray, qdd0: np.ndarray) -> tuple[np.ndarray, float, float, float]:
        """``(N z, |w_B|, |phi_B|, authority)``: the null-space joint accelerations that still the base."""
        if self.R_B0 is None:
            raise ControlError("reactionless RAC: call reset(t0, x0) before the first command (it fixes the "
                               "base attitude to hold)")
        parts = self.model.split(x)
        w_B = parts["w_B"]
        phi_B = rotation_vector(Rotation.from_quat(parts["quat_B"]).as_matrix() @ self.R_B0.T)
        A_w, b_w = self.base_terms(x)
        N = np.linalg.svd(J)[2][6:].T  # orthonormal basis of ker J* (n - 6 columns)
        M = A_w @ N
        residual = A_w @ qdd0 + b_w + self.rate_gain * w_B + self.attitude_gain * phi_B
        z = -np.linalg.solve(M.T @ M + self.null_damping**2 * np.eye(M.shape[1]), M.T @ residual)
        authority = float(np.linalg.svd(M, compute_uv=False)[0])
        return N @ z, float(np.linalg.norm(w_B)), float(np.linalg.norm(phi_B)), authority

    def evaluate(self, t: float, x) -> ReactionlessCommand:
        """The command for measured state ``x`` at time ``t``, with what went into it."""
        c = self.model.control_terms(x)
        target = self.path(t)
        error = np.concatenate([c["p"] - target.p, rotation_vector(c["R"] @ target.R.T)])
        a_ref = target.accel - self.gains.Kd @ (c["twist"] - target.twist) - self.gains.Kp @ error
        try:
            qdd0, sigma_min, lam = self.inverse.solve(c["J_star"], a_ref - c["J_star_dot_qd"])
        except ControlError as exc:
            raise ControlError(f"reactionless RAC at t = {t:.6g} s: {exc}") from None
        null, base_rate, base_angle, authority = self.null_term(x, c["J_star"], qdd0)
        tau = c["H_star"] @ (qdd0 + null) + c["c_star"]
        saturated = False
        if self.torque_limit is not None:
            clipped = np.clip(tau, -self.torque_limit, self.torque_limit)
            saturated, tau = bool(np.any(clipped != tau)), clipped
        return ReactionlessCommand(tau, error, float(sigma_min), float(lam), saturated, base_rate, base_angle,
                                   authority)

    def __call__(self, t: float, x) -> tuple[np.ndarray, dict]:
        """Joint torques and the step's diagnostics (the RAC's, and ``base_rate``, ``base_angle``,
        ``authority``): the controller contract of :mod:`controllers.registry`."""
        cmd = self.evaluate(t, x)
        return cmd.tau, {"sigma_min": cmd.sigma_min, "damping": cmd.damping, "saturated": float(cmd.saturated),
                         "base_rate": cmd.base_rate, "base_angle": cmd.base_angle, "authority": cmd.authority}
