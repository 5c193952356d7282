"""The task of a control study: which components of the hand's motion a controller tracks, and what it does
with the joints the task leaves over.

``dofs`` (the config's ``[task] dofs``):

* ``"pose"``: the 6-D hand pose, ``[p; phi]`` (the paper's task; the default);
* ``"position"``: the 3-D hand position, the orientation free;
* ``"orientation"``: the hand's attitude, its position free.

A controller tracks the task's rows of the hand error ``e = [p - p_d; phi]`` (``phi`` the rotation vector of
``R R_d^T``), of the hand twist, and of the generalized Jacobian ``J*``; the path's other components are not
prescribed, and the free components' errors are reported as information only. A robot with fewer joints than
the task's dimension is refused when the controller is built. As many: the task Jacobian is square, the joint
motion exact. More: the task leaves ``n - m`` joint accelerations (rates, for a joint reference) free, resolved
by ``redundancy``:

* ``"minimum_norm"``: the least-squares inverse's smallest joint acceleration, nothing added (the default);
* ``"joint_centring"``: plus the null-space part of ``-w^2 (q - q_c) - 2 w q_dot`` (``w`` the
  ``centring_bandwidth``), which pulls each joint towards the centre ``q_c`` of its limits from the robot file
  (its start angle if it has none) without disturbing the hand: the null space of the task Jacobian;
* ``"reactionless"``: plus the null-space motion that keeps the base attitude still (the reaction null space,
  :class:`NullMotion.reactionless`; the built-in ``reactionless`` controller always uses it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from framework.errors import ConfigError, ControlError
from framework.model import Robot

DOFS = {"pose": (0, 1, 2, 3, 4, 5), "position": (0, 1, 2), "orientation": (3, 4, 5)}
REDUNDANCY = ("minimum_norm", "joint_centring", "reactionless")
COMPONENTS = ("e1", "e2", "e3", "e4", "e5", "e6")  # x, y, z of the position error; roll, pitch, yaw


@dataclass(frozen=True)
class Task:
    """The hand task and its redundancy resolution (module docstring); ``centring_bandwidth`` in rad/s."""

    dofs: str = "pose"
    redundancy: str = "minimum_norm"
    centring_bandwidth: float = 1.0

    def __post_init__(self):
        if self.dofs not in DOFS:
            raise ValueError(f"task dofs must be one of {', '.join(DOFS)}, got {self.dofs!r}")
        if self.redundancy not in REDUNDANCY:
            raise ValueError(f"task redundancy must be one of {', '.join(REDUNDANCY)}, got {self.redundancy!r}")
        if not (np.isfinite(self.centring_bandwidth) and self.centring_bandwidth > 0):
            raise ValueError(f"task centring_bandwidth must be positive, got {self.centring_bandwidth}")

    @property
    def rows(self) -> np.ndarray:
        """Indices of the task's components in ``[p; phi]`` (and of the twist, ``J*``'s rows)."""
        return np.array(DOFS[self.dofs])

    @property
    def size(self) -> int:
        return len(DOFS[self.dofs])

    @property
    def mask(self) -> np.ndarray:
        """1.0 for each tracked component of the six, 0.0 for a free one."""
        m = np.zeros(6)
        m[self.rows] = 1.0
        return m

    @property
    def tracked(self) -> tuple[str, ...]:
        return tuple(COMPONENTS[k] for k in self.rows)

    @property
    def free(self) -> tuple[str, ...]:
        return tuple(c for c in COMPONENTS if c not in self.tracked)

    @property
    def description(self) -> str:
        return {"pose": "the 6-D hand pose", "position": "the 3-D hand position (orientation free)",
                "orientation": "the hand orientation (position free)"}[self.dofs]

    def check(self, model: Robot, what: str) -> None:
        """Refuse a robot with fewer joints than the task's dimension (a ValueError naming both)."""
        if model.n < self.size:
            raise ValueError(f"{model.name}: {what} of {self.description} needs at least {self.size} joints, the "
                             f"robot has {model.n} (set [task] dofs = \"position\" or \"orientation\" for a 3-D task)")

    def redundant(self, model: Robot) -> bool:
        return model.n > self.size

    def gains(self, K: np.ndarray) -> np.ndarray:
        """The task's block of a 6 x 6 gain matrix."""
        return K[np.ix_(self.rows, self.rows)]


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle, angle in [0, pi]) of a rotation matrix: the matrix logarithm."""
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    if c < 0.0:  # beyond 90 deg the antisymmetric part loses the axis' accuracy
        return Rotation.from_matrix(R).as_rotvec()
    w = 0.5 * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])  # sin(angle) axis
    s = np.sqrt(w @ w)
    return w if s < 1e-12 else (np.arctan2(s, c) / s) * w


def hand_error(p: np.ndarray, R: np.ndarray, target) -> np.ndarray:
    """``e = [p - p_d; phi]`` (6,): the hand position error and the rotation vector of ``R R_d^T`` (from the
    desired to the actual attitude), in Σ_I, against ``target`` (a :class:`~controllers.paths.HandTarget`)."""
    return np.concatenate([p - target.p, rotation_vector(R @ target.R.T)])


def null_space(J: np.ndarray) -> np.ndarray:
    """An orthonormal basis (columns) of the null space of a full-row-rank ``J`` (m x n, m <= n)."""
    return np.linalg.svd(J)[2][J.shape[0] :].T


class NullMotion:
    """The joint motion a redundant task leaves free, chosen by the task's ``redundancy`` (module docstring),
    from the controller's model (passed at each call: an adaptive controller swaps it). :meth:`reset` fixes
    what it holds: the joints' centres and the base attitude of the start state."""

    def __init__(self, task: Task, rate_gain: float = 4.0, attitude_gain: float = 4.0, null_damping: float = 0.01):
        self.task = task
        self.rate_gain, self.attitude_gain = float(rate_gain), float(attitude_gain)
        self.null_damping = float(null_damping)
        self.centre = self.R_B0 = None

    def active(self, model: Robot) -> bool:
        """Whether anything is added: a redundant task resolved otherwise than by the minimum norm."""
        return self.task.redundancy != "minimum_norm" and self.task.redundant(model)

    def reset(self, model: Robot, x0) -> None:
        """Hold the start state's base attitude and joint angles (the centre of a joint without limits)."""
        parts = model.split(np.asarray(x0, dtype=float))
        self.R_B0 = Rotation.from_quat(parts["quat_B"]).as_matrix()
        limits = model.joint_limits
        bounded = np.isfinite(limits.lower) & np.isfinite(limits.upper)
        self.centre = parts["q"].copy()
        self.centre[bounded] = 0.5 * (limits.lower[bounded] + limits.upper[bounded])

    def ready(self, what: str) -> None:
        if self.centre is None:
            raise ControlError(f"{what}: call reset(t0, x0) before the first command (it fixes the start state the "
                               f"{self.task.redundancy.replace('_', ' ')} null space holds)")

    def acceleration(self, model: Robot, x, J: np.ndarray, qdd0: np.ndarray, what: str) -> tuple[np.ndarray, dict]:
        """The null-space joint acceleration to add to the task's solution ``qdd0`` (``J`` the task Jacobian),
        and its diagnostics (reactionless: ``base_rate``, ``base_angle``, ``authority``)."""
        self.ready(what)
        N = null_space(J)
        if self.task.redundancy == "joint_centring":
            parts = model.split(x)
            w = self.task.centring_bandwidth
            return N @ (N.T @ (-w * w * (parts["q"] - self.centre) - 2.0 * w * parts["qd"])), {}
        return self.reactionless(model, x, N, qdd0)

    def reactionless(self, model: Robot, x, N: np.ndarray, qdd0: np.ndarray) -> tuple[np.ndarray, dict]:
        """``N z`` minimising ``|w_B_dot + Kw w_B + Kr phi_B|^2 + mu^2 |z|^2`` (the reaction null space; see
        :mod:`controllers.reactionless`), with ``|w_B|``, ``|phi_B|`` and the authority ``|M|`` as diagnostics."""
        parts = model.split(x)
        w_B = parts["w_B"]
        phi_B = rotation_vector(Rotation.from_quat(parts["quat_B"]).as_matrix() @ self.R_B0.T)
        A_w, b_w = base_terms(model, x)
        M = A_w @ N
        residual = A_w @ qdd0 + b_w + self.rate_gain * w_B + self.attitude_gain * phi_B
        z = -np.linalg.solve(M.T @ M + self.null_damping**2 * np.eye(M.shape[1]), M.T @ residual)
        return N @ z, {"base_rate": float(np.linalg.norm(w_B)), "base_angle": float(np.linalg.norm(phi_B)),
                       "authority": float(np.linalg.svd(M, compute_uv=False)[0])}

    def rate(self, model: Robot, x, J: np.ndarray) -> np.ndarray:
        """The null-space joint rate a resolved-rate reference adds to the minimum-norm rates ``qd0`` that ``x``
        carries: joint centring ``-w (q - q_c)`` projected; reactionless, the rate that cancels the base's angular
        velocity, ``N z`` with ``z = -(M^T M + mu^2)^-1 M^T A_w qd0``, ``M = A_w N``."""
        self.ready("the joint reference")
        parts = model.split(x)
        N = null_space(J)
        if self.task.redundancy == "joint_centring":
            return N @ (N.T @ (-self.task.centring_bandwidth * (parts["q"] - self.centre)))
        H_b, H_bm, _, _ = model.inertia_blocks(x)
        A_w = -np.linalg.solve(H_b, H_bm)[3:]  # base angular velocity per joint rate (zero momentum)
        M = A_w @ N
        z = -np.linalg.solve(M.T @ M + self.null_damping**2 * np.eye(M.shape[1]), M.T @ (A_w @ parts["qd"]))
        return N @ z


def base_terms(model: Robot, x) -> tuple[np.ndarray, np.ndarray]:
    """``(A_w, b_w)`` of ``model``: ``w_B_dot = A_w q_ddot + b_w`` with no external wrench on the system (the
    base rows of ``H nu_dot + c = [0; tau]``, one 6x6 solve)."""
    H_b, H_bm, _, c = model.inertia_blocks(x)
    A = -np.linalg.solve(H_b, np.column_stack([H_bm, c[:6]]))
    return A[3:, :-1], A[3:, -1]


def task_from_config(cfg: dict, where: str) -> Task:
    """The checked ``[task]`` table (keys ``dofs``, ``redundancy``, ``centring_bandwidth``)."""
    try:
        return Task(cfg["dofs"], cfg["redundancy"], cfg["centring_bandwidth"])
    except ValueError as exc:
        raise ConfigError(f"{where} [task]: {exc}") from None
