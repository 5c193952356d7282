"""Config pieces every study shares: the robot (with an optional payload) and the solver."""

from __future__ import annotations

import numpy as np

from ..actuators import THRUSTER_MODES, Actuators, Thrusters
from ..config import Key
from ..errors import ConfigError, ModelError
from ..model import Robot, load_robot
from ..inertia import from_sharp

PAYLOAD = {
    "link": Key("str", None, doc="link whose inertial parameters are replaced (none: the file's own)"),
    "mass": Key("float", 0.0, unit="kg", doc="payload body mass (link and object together)"),
    "com": Key("floats", [0.0, 0.0, 0.0], length=3, unit="m", doc="mass centre from the link frame origin, link frame"),
    "inertia": Key("floats", [0.0, 0.0, 0.0], unit="kg m^2",
                   doc="about the mass centre, link frame: 3 values (diagonal), 6 (Ixx Ixy Ixz Iyy Iyz Izz) or 9"),
}

THRUSTER = {
    "position": Key("floats", [0.0, 0.0, 0.0], length=3, unit="m", doc="where it acts on the base, base frame"),
    "direction": Key("floats", length=3, doc="the direction of its force on the base, base frame (normalised)"),
    "max_force_N": Key("float", None, unit="N", minimum=0.0, doc="its largest force (required)"),
}

ROBOT = {
    "urdf": Key("path", doc="robot description, relative to the config file"),
    "hand": Key("str", "hand", doc="name of the end-effector link"),
    "payload": PAYLOAD,
    "wheels": Key("strs", [], doc="reaction wheels: joints whose parent is the base (each carrying nothing else); "
                  "they are then neither arm joints nor in the hand chain, their torques inputs and their speeds "
                  "states (docs/studies.md, actuated base)"),
    "wheel_limits": {
        "max_speed_rad_s": Key("floats", None, unit="rad/s", minimum=0.0,
                               doc="each wheel's largest speed: a list, one number for all or one per wheel "
                                   "(required with wheels)"),
        "max_torque_Nm": Key("floats", None, unit="N m", minimum=0.0,
                             doc="each wheel's largest torque: a list, one number or one per wheel (required "
                                 "with wheels)"),
    },
    "thrusters": {
        "type": Key("str", "none", choices=("none", "ideal", "layout"),
                    doc="none; ideal: a 6-D wrench on the base, each component within its limit; layout: thrusters "
                        "at positions on the base, mixed from the wanted wrench"),
        "max_force_N": Key("floats", None, unit="N", minimum=0.0,
                           doc="ideal: the largest force per base axis, one number or three (required)"),
        "max_torque_Nm": Key("floats", None, unit="N m", minimum=0.0,
                             doc="ideal: the largest torque per base axis, one number or three (required)"),
        "layout": Key("tables", [], item=THRUSTER, doc="layout: the thrusters, each [[robot.thrusters.layout]] with "
                      "position, direction and max_force_N"),
        "mode": Key("str", "proportional", choices=THRUSTER_MODES,
                    doc="layout: proportional (any force up to the maximum) or on_off (pulse-width modulated over a "
                        "control period, the duty in steps of 1 / pwm_steps)"),
        "pwm_steps": Key("int", 10, minimum=1, doc="on_off: duty steps per control period"),
        "torque_arm_m": Key("float", 1.0, unit="m", minimum=1e-9,
                            doc="ideal: the lever arm of the thruster couples its torque stands for (for the fuel)"),
        "isp_s": Key("float", 220.0, unit="s", minimum=1e-9, doc="specific impulse, for the fuel mass"),
    },
}


def actuators_from_config(robot_cfg: dict, where: str) -> Actuators:
    """The base's actuators of a ``[robot]`` table: its wheels with their limits and its thrusters."""
    cfg, limits = robot_cfg.get("thrusters", {"type": "none"}), robot_cfg.get("wheel_limits", {})
    here = f"{where} [robot.thrusters]"
    others = {k: cfg[k] for k in ("mode", "pwm_steps", "torque_arm_m", "isp_s") if k in cfg}
    try:
        thrusters = None
        if cfg["type"] == "ideal":
            thrusters = Thrusters.ideal(cfg["max_force_N"], cfg["max_torque_Nm"], here, **others)
        elif cfg["type"] == "layout":
            thrusters = Thrusters.of_layout(cfg["layout"], here, **others)
        elif cfg.get("max_force_N") is not None or cfg.get("layout"):
            raise ModelError(f"{here}: limits or a layout given with type = 'none'; set type = 'ideal' or 'layout'")
        return Actuators.make(robot_cfg.get("wheels", []), limits.get("max_speed_rad_s"), limits.get("max_torque_Nm"),
                              thrusters, f"{where} [robot]")
    except ModelError as exc:
        raise ConfigError(str(exc)) from None

SOLVER = {
    "method": Key("str", "DOP853", doc="scipy.integrate.solve_ivp method",
                  choices=("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")),
    "rtol": Key("float", 1e-10, doc="relative tolerance", minimum=1e-14),
    "atol": Key("float", 1e-12, doc="absolute tolerance", minimum=0.0),
    "dt": Key("float", 0.01, unit="s", doc="output interval", minimum=1e-6),
}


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


def robot_from_config(robot_cfg: dict, where: str) -> tuple[Robot, Robot | None]:
    """The robot of the config, and (if a payload is given) the robot carrying it."""
    robot = load_robot(robot_cfg["urdf"], hand=robot_cfg["hand"], actuators=actuators_from_config(robot_cfg, where))
    payload = robot_cfg["payload"]
    if payload["link"] is None:
        return robot, None
    inertia = inertia_matrix(payload["inertia"], f"{where} [robot.payload]")
    return robot, robot.with_payload(payload["link"], payload["mass"], payload["com"], inertia)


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
