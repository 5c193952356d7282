"""Config pieces every study shares: the robot (with an optional payload) and the solver."""

from __future__ import annotations

from ..actuators import THRUSTER_MODES
from ..config import Key, spec_of

SHARED = {  # the keys every study has but its kind (framework.studies.COMMON adds the kind)
    "title": Key("str", "", doc="one line shown by `ffsr list` and on the figures"),
    "name": Key("str", None, doc="the study's name: its results folder results/<name>/ and the [name] of its lines "
                "(default: the config file's stem; a result's config.toml gives it)"),
    "needs": Key("strs", [], doc="studies whose results this one reads (run first by `ffsr paper` / `ffsr all`)"),
}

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


SOLVER = {
    "method": Key("str", "DOP853", doc="scipy.integrate.solve_ivp method",
                  choices=("RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA")),
    "rtol": Key("float", 1e-10, doc="relative tolerance", minimum=1e-14),
    "atol": Key("float", 1e-12, doc="absolute tolerance", minimum=0.0),
    "dt": Key("float", 0.01, unit="s", doc="output interval", minimum=1e-6),
}


def study_spec(schema: dict, config: dict, name: str):
    """A study's checked config as its spec: the frozen dataclass of its keys (``schema`` the kind's; the shared
    ``title`` and ``needs``; ``source`` the config file), parsed once (:func:`framework.config.spec_of`): what a
    kind translates into the library objects, which take specs, never the dict."""
    return spec_of({**SHARED, **schema}, config, name)
