"""Config pieces every study shares: the robot (with an optional payload) and the solver."""

from __future__ import annotations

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

ROBOT = {
    "urdf": Key("path", doc="robot description, relative to the config file"),
    "hand": Key("str", "hand", doc="name of the end-effector link"),
    "payload": PAYLOAD,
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
