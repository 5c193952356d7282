"""The robot of a study: the robot file, and the plant carrying its payload, from a ``[robot]`` spec."""

from __future__ import annotations

import numpy as np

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


def robot_of(robot, where: str) -> tuple[Robot, Robot | None]:
    """The robot of a ``[robot]`` spec (``urdf``, ``hand``, ``payload``), and (if a payload is given) the robot
    carrying it."""
    model = load_robot(robot.urdf, hand=robot.hand)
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
    """Joint angles given in degrees in a config, checked for length, in radians."""
    if values is None:
        return np.zeros(robot.n)
    if len(values) != robot.n:
        raise ConfigError(f"{where}: expected {robot.n} joint angles for {robot.name}, got {len(values)}")
    return np.radians(values)
