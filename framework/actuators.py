"""The base's actuators: reaction wheels and thrusters (what makes a free-floating robot free-flying).

**Reaction wheels** are joints of the robot whose parent is the base (axisymmetric disks on revolute or
continuous joints in the URDF): the tree algorithms treat them as any joint, so a wheel's speed is a joint
rate of the state and its torque a joint torque of the input. What :class:`Actuators` adds is their names
(they are then neither arm joints nor part of the hand chain) and their limits (``max_speed``,
``max_torque``, one per wheel).

**Thrusters** are an external wrench on the base, ``[f; n]``: the force and the torque about the base
frame's origin, both in the base frame (:class:`Thrusters`). Either an *ideal* 6-D wrench, each component
within its limit (``max_force`` per force axis, ``max_torque`` per torque axis), or a *layout*: thrusters
at positions on the base, each pushing along its direction with a force between 0 and its maximum,
*proportional* (any force in between) or *on/off* (pulse-width modulated over a control period: the plant
sees the period's mean force, the duty quantised to ``1 / pwm_steps``); the wanted wrench is *mixed* into
thruster forces by bounded least squares (:meth:`Thrusters.realise`). A robot with thrusters has the
wrench as six more inputs after its joint torques: ``u = [tau (n); f (3); n (3)]``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from .errors import ModelError

THRUSTER_MODES = ("proportional", "on_off")
G0 = 9.80665  # standard gravity (m/s²): fuel mass = impulse / (Isp g0)


def _per(values, count: int, name: str, where: str) -> np.ndarray:
    """One positive number, or ``count`` of them, as an array of ``count``."""
    v = np.atleast_1d(np.asarray(values, dtype=float)).ravel()
    if v.size == 1:
        v = np.full(count, v[0])
    if v.size != count or not np.all(np.isfinite(v)) or not np.all(v > 0):
        raise ModelError(f"{where}: {name} needs one positive number or {count} (one each), got "
                         f"{np.ravel(values).tolist()}")
    return v


@dataclass(frozen=True, eq=False)
class Thruster:
    """One thruster: ``position`` on the base and the unit ``direction`` of the force it exerts on the base,
    both in the base frame (m), and its ``max_force`` (N)."""

    position: np.ndarray
    direction: np.ndarray
    max_force: float


@dataclass(frozen=True, eq=False)
class Thrusters:
    """The thrusters of the base (module docstring): an ideal wrench (no ``layout``) or a layout mixed from
    the wanted wrench. ``max_force`` (3,) N and ``max_torque`` (3,) N m bound an ideal wrench's components;
    ``torque_arm_m`` is the lever arm of the thruster couples an ideal torque stands for (its fuel);
    ``isp_s`` the specific impulse (s) for the fuel mass."""

    max_force: np.ndarray
    max_torque: np.ndarray
    layout: tuple = ()
    mode: str = "proportional"
    pwm_steps: int = 10
    torque_arm_m: float = 1.0
    isp_s: float = 220.0
    _B: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def ideal(cls, max_force, max_torque, where: str = "thrusters", **others) -> "Thrusters":
        """An ideal wrench bounded per component (refused without positive limits)."""
        if max_force is None or max_torque is None:
            raise ModelError(f"{where}: thrusters need limits: max_force_N and max_torque_Nm (or a layout of "
                             "thrusters, each with its max_force_N)")
        return cls(_per(max_force, 3, "max_force_N", where), _per(max_torque, 3, "max_torque_Nm", where), **others)

    @classmethod
    def of_layout(cls, thrusters: list[dict], where: str = "thrusters", **others) -> "Thrusters":
        """A layout from ``[{position, direction, max_force_N}]`` (base frame), refused when a thruster has no
        limit, a zero direction, or the layout cannot push the base in every direction."""
        made = []
        for k, t in enumerate(thrusters):
            here = f"{where} layout[{k}]"
            if t.get("max_force_N") is None:
                raise ModelError(f"{here}: a thruster needs its limit max_force_N")
            position = np.asarray(t.get("position", (0, 0, 0)), dtype=float).reshape(3)
            direction = np.asarray(t.get("direction"), dtype=float).reshape(3)
            if not np.linalg.norm(direction) > 0:
                raise ModelError(f"{here}: the direction is the zero vector")
            made.append(Thruster(position, direction / np.linalg.norm(direction),
                                 float(_per(t["max_force_N"], 1, "max_force_N", here)[0])))
        if not made:
            raise ModelError(f"{where}: an empty layout (give thrusters, or max_force_N and max_torque_Nm)")
        B = np.array([np.r_[t.direction, np.cross(t.position, t.direction)] for t in made]).T
        reach = B * np.array([t.max_force for t in made])
        max_force, max_torque = np.abs(reach[:3]).sum(axis=1) / 2, np.abs(reach[3:]).sum(axis=1) / 2
        out = cls(max_force, max_torque, tuple(made), **others)
        object.__setattr__(out, "_B", B)
        return out

    def __post_init__(self):
        if self.mode not in THRUSTER_MODES:
            raise ModelError(f"thrusters: mode must be one of {', '.join(THRUSTER_MODES)}, got {self.mode!r}")
        if not (self.pwm_steps >= 1 and self.torque_arm_m > 0 and self.isp_s > 0):
            raise ModelError("thrusters: pwm_steps >= 1, torque_arm_m > 0 and isp_s > 0 are needed")

    @property
    def allocation(self) -> np.ndarray | None:
        """``B`` (6, m): the base-frame wrench ``B f`` of thruster forces ``f`` (None for an ideal wrench)."""
        return self._B

    def realise(self, wanted) -> tuple[np.ndarray, np.ndarray, bool]:
        """The wrench the thrusters deliver for the ``wanted`` one (base frame, 6), the thruster forces (the
        ideal wrench's clipped components, or the layout's forces) and whether a limit cut it. A layout mixes
        by bounded least squares, ``0 <= f <= max``, with a small penalty on the total force (so that opposed
        thrusters do not fire against each other)."""
        wanted = np.asarray(wanted, dtype=float)
        if not self.layout:
            limit = np.r_[self.max_force, self.max_torque]
            wrench = np.clip(wanted, -limit, limit)
            return wrench, wrench, bool(np.any(wrench != wanted))
        B, fmax = self._B, np.array([t.max_force for t in self.layout])
        A = np.vstack([B, 1e-6 * np.ones((1, B.shape[1]))])  # (the penalty moves the wrench by ~1e-12 of it)
        f = lsq_linear(A, np.r_[wanted, 0.0], bounds=(0.0, fmax), method="bvls").x if np.any(wanted) else 0 * fmax
        if self.mode == "on_off":
            f = np.round(f / fmax * self.pwm_steps) / self.pwm_steps * fmax
        wrench = B @ f
        cut = bool(np.linalg.norm(wrench - wanted) > 1e-6 * max(np.linalg.norm(wanted), 1e-300))
        return wrench, f, cut

    def thrust(self, wrench) -> np.ndarray:
        """The total thruster force (N) that delivers each wrench of ``wrench`` (..., 6): a layout's summed
        forces (re-mixed), an ideal wrench's ``|f|_1 + |n|_1 / torque_arm_m`` (a pair of thrusters per force axis
        and a couple per torque axis). Its integral over time is the impulse, which sets the fuel."""
        w = np.atleast_2d(np.asarray(wrench, dtype=float))
        if self.layout:
            out = np.array([self.realise(row)[1].sum() for row in w])
        else:
            out = np.abs(w[:, :3]).sum(axis=1) + np.abs(w[:, 3:]).sum(axis=1) / self.torque_arm_m
        return out.reshape(np.shape(wrench)[:-1])

    def fuel_kg(self, impulse_Ns: float) -> float:
        """The propellant mass (kg) of a total impulse, ``impulse / (Isp g0)``."""
        return float(impulse_Ns) / (self.isp_s * G0)


@dataclass(frozen=True, eq=False)
class Actuators:
    """The base's actuators of a robot: its reaction ``wheels`` (joint names, in the order of the config),
    their limits ``max_speed`` (rad/s) and ``max_torque`` (N m) (one each), and its ``thrusters`` (None:
    none)."""

    wheels: tuple = ()
    max_speed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    max_torque: np.ndarray = field(default_factory=lambda: np.zeros(0))
    thrusters: Thrusters | None = None

    @classmethod
    def make(cls, wheels=(), max_speed=None, max_torque=None, thrusters: Thrusters | None = None,
             where: str = "robot") -> "Actuators":
        """Wheels with their limits (one number for all, or one per wheel; refused without them)."""
        wheels = tuple(wheels or ())
        if len(set(wheels)) != len(wheels):
            raise ModelError(f"{where}: wheels {list(wheels)} name a joint twice")
        if not wheels:
            return cls(thrusters=thrusters)
        if max_speed is None or max_torque is None:
            raise ModelError(f"{where}: reaction wheels need limits: wheel_limits max_speed_rad_s and max_torque_Nm")
        return cls(wheels, _per(max_speed, len(wheels), "max_speed_rad_s", where),
                   _per(max_torque, len(wheels), "max_torque_Nm", where), thrusters)

    def wheel_indices(self, description) -> tuple[int, ...]:
        """The wheels' indices into the joints (``q``) of ``description``; a wheel must be a joint whose parent
        is the base and that carries nothing else (refused in one line otherwise)."""
        names = description.joint_names
        base_joints = [b.joint for b in description.bodies[1:] if b.parent == 0]
        out = []
        for name in self.wheels:
            if name not in base_joints:
                raise ModelError(f"{description.source}: [robot] wheels: {name!r} is not a joint of the base "
                                 f"(joints whose parent is the base: {', '.join(base_joints) or 'none'})")
            body = names.index(name) + 1
            carried = [b.name for b in description.bodies if b.parent == body]
            if carried:
                raise ModelError(f"{description.source}: [robot] wheels: {name!r} carries {', '.join(carried)}; "
                                 "a wheel is a body of its own on the base")
            out.append(body - 1)
        return tuple(out)
