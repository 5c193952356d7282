"""The robot of a study: the robot file, and the plant carrying its payload, from a ``[robot]`` spec."""

from __future__ import annotations

import numpy as np

from ..actuators import Actuators, Thrusters
from ..config import spec_dict
from ..errors import ConfigError, InputError, ModelError
from ..inertia import from_sharp
from ..model import Robot, load_robot


def inertia_matrix(values, where: str) -> np.ndarray:
    """3 values: diagonal; 6: Ixx Ixy Ixz Iyy Iyz Izz; 9: row-major 3x3."""
    v = np.asarray(values, dtype=float)
    if v.size == 3:
        return np.diag(v)
    if v.size == 6:
        return from_sharp(v)
    if v.size == 9:
        return v.reshape(3, 3)
    raise ConfigError(f"{where}: inertia needs 3, 6 or 9 numbers, got {v.size}")


def actuators_of(robot, where: str) -> Actuators:
    """The base's actuators of a ``[robot]`` spec: its wheels with their limits and its thrusters."""
    cfg, limits = robot.thrusters, robot.wheel_limits
    here = f"{where} [robot.thrusters]"
    others = {"mode": cfg.mode, "pwm_steps": cfg.pwm_steps, "torque_arm_m": cfg.torque_arm_m, "isp_s": cfg.isp_s}
    try:
        thrusters = None
        if cfg.type == "ideal":
            thrusters = Thrusters.ideal(cfg.max_force_N, cfg.max_torque_Nm, here, **others)
        elif cfg.type == "layout":
            thrusters = Thrusters.of_layout([spec_dict(t) for t in cfg.layout], here, **others)
        elif cfg.max_force_N is not None or cfg.layout:
            raise ModelError(f"{here}: limits or a layout given with type = 'none'; set type = 'ideal' or 'layout'")
        return Actuators.make(robot.wheels, limits.max_speed_rad_s, limits.max_torque_Nm, thrusters, f"{where} [robot]")
    except ModelError as exc:
        raise ConfigError(str(exc)) from None


def robot_of(robot, where: str) -> tuple[Robot, Robot | None]:
    """The robot of a ``[robot]`` spec (``urdf``, ``hand``, ``payload``, the base's actuators), and (if a payload
    is given) the robot carrying it."""
    model = load_robot(robot.urdf, hand=robot.hand, actuators=actuators_of(robot, where))
    payload = robot.payload
    if payload.link is None:
        return model, None
    inertia = inertia_matrix(payload.inertia, f"{where} [robot.payload]")
    try:
        return model, model.with_payload(payload.link, payload.mass, payload.com, inertia)
    except (ModelError, InputError) as exc:
        raise ConfigError(f"{where} [robot.payload]: {exc}") from None


def joint_index(robot: Robot, name: str, where: str) -> int:
    if name not in robot.joint_names:
        raise ConfigError(f"{where}: no joint named {name!r} in {robot.name} (joints: {', '.join(robot.joint_names)})")
    return robot.joint_names.index(name)


def angles_rad(values, robot: Robot, where: str) -> np.ndarray:
    """Joint angles given in degrees in a config, checked for length, in radians; a robot with reaction wheels
    may be given its arm's angles alone (the wheels then start at 0)."""
    if values is None:
        return np.zeros(robot.n)
    if robot.wheels and len(values) == len(robot.arm):
        out = np.zeros(robot.n)
        out[list(robot.arm)] = np.radians(values)
        return out
    if len(values) != robot.n:
        arm = f" (or {len(robot.arm)} for its arm)" if robot.wheels else ""
        raise ConfigError(f"{where}: expected {robot.n} joint angles{arm} for {robot.name}, got {len(values)}")
    return np.radians(values)
