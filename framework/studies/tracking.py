"""What the control studies ``fig5`` and ``fig4`` share: config, models, controllers, closed-loop runs.

The plant is the robot file with its grasped object (``[robot.payload]``, the
true parameters). Each controller owns one model of it:

* ``nominal``: the robot file as it is (link 6 alone, "before identification");
* ``identified``: the payload link replaced by an identification estimate,
  read from an identification study's ``summary.json`` (``[identified] source``
  and ``method``: ``summary["methods"][method]["estimate"]`` with ``mass``,
  ``com`` and ``inertia``) or given in the config (``mass``, ``com``,
  ``inertia``); a missing source file is an error, never a silent fallback;
* ``true``: the plant's own parameters.

A controller is resolved acceleration control with the generalized Jacobian
J*, or the conventional fixed-base Jacobian (base motion ignored; same torque
law ``tau = H* q_ddot + c*`` of its model: with the true model the comparison
isolates the Jacobian).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from controllers import feedback as fb
from controllers.ekf import OPTIONS as EKF_OPTIONS
from controllers.closed_loop import LOOPS, ClosedLoopRun, Watch, loop_gain, simulate_closed_loop
from controllers.loop import offers
from controllers.gains import Gains, from_matrices, lqr, pole_placement
from controllers.paths import StraightLinePath
from controllers.rac import JACOBIANS, ControlSettings, DampedLeastSquares
from controllers.registry import BUILTIN, build, checked_options, controller_class

from ..config import Key
from ..errors import ConfigError, ModelError
from ..identification.physical import BODY_METRIC, nearest_physical
from ..inertia import PHI_NAMES, BodyInertia, from_sharp, phi_of, sharp, theta_of, theta_of_phi
from ..model import Robot, load_robot
from ..progress import say
from .result import StudyResult, series
from .common import ROBOT, SOLVER, angles_rad, inertia_matrix, robot_from_config
from .identification import SCHEMA as IDENTIFICATION

MODELS = ("true", "nominal", "identified")
DIVERGED_AT_LEAST_M = 1.0  # the default [task] diverged_above_m: the path's displacement, at least this

CONTROLLER = {
    "name": Key("str", doc="label in figures, tables and summary.json"),
    "model": Key("str", doc="the controller's robot model", choices=MODELS),
    "type": Key("str", "rac", doc=f"a built-in controller ({', '.join(BUILTIN)}) or 'module:Class' (your own, "
                "importable from the config's folder)"),
    "jacobian": Key("str", None, doc="rac: generalized (J*, free-floating) or fixed_base (base motion ignored); "
                    "the same as options.jacobian", choices=JACOBIANS),
    "options": Key("table", {}, doc="the controller's own settings (checked against its OPTIONS)"),
    "rate_hz": Key("float", None, unit="Hz", minimum=0.0,
                   doc="this controller's control rate (zero-order hold; 0: continuous); default [control] rate_hz"),
}

STANDARD = {
    "true": {"name": "true", "model": "true"},
    "nominal": {"name": "nominal", "model": "nominal"},
    "identified": {"name": "identified", "model": "identified"},
    "fixed_base": {"name": "fixed_base", "model": "true", "jacobian": "fixed_base"},
}


def controllers_key(names: list[str]) -> Key:
    """The ``[[controllers]]`` list, defaulting to the named ones of :data:`STANDARD`."""
    default = [{"type": "rac", "jacobian": None, "options": {}, "rate_hz": None, **STANDARD[n]} for n in names]
    return Key("tables", default, item=CONTROLLER, doc="controllers to compare (name, model, type, options)")


_SENSORS = IDENTIFICATION["sensors"]


def _spacecraft(sensor: str, option: str, unit: str, doc: str, minimum: float = 0.0) -> Key:
    """A [feedback.spacecraft] key: ``None`` takes the typical value of :data:`controllers.feedback.SPACECRAFT`."""
    value = fb.SPACECRAFT[sensor][option]
    return Key("float", None, unit=unit, minimum=minimum, doc=f"{doc} (default {value:.3g} {unit})".replace(" )", ")"))


def _biased(sensor: str, unit: str, noise: str, bias: str, walk: str) -> dict:
    """The keys of a rate sensor with a walking bias (the gyro's, the accelerometer's)."""
    return {"noise_density": _spacecraft(sensor, "noise_density", f"{unit}/Hz^0.5",
                                         f"{noise} (Northrop Grumman LN-200S fibre-optic IMU datasheet)"),
            "bias_sigma": _spacecraft(sensor, "bias_sigma", unit, f"the bias at the start, 1 sigma: {bias}"),
            "bias_walk": _spacecraft(sensor, "bias_walk", f"{unit}/s^0.5", f"the bias's random walk (its instability "
                                     f"over a run): {walk} reached in 100 s"),
            "rate_hz": _spacecraft(sensor, "rate_hz", "Hz", "sample rate: 100 Hz (a sample's white noise is the "
                                   "random walk's density times sqrt(rate))", 1e-3)}


SPACECRAFT_KEYS = {  # the spacecraft suite: typical values from datasheets and the literature, each source named
    "star_tracker": {
        "cross_sigma": _spacecraft("star_tracker", "cross_sigma", "rad", "attitude noise across the boresight, 1 sigma: "
                                   "2 arcsec, typical of current star trackers (Markley and Crassidis, Fundamentals "
                                   "of Spacecraft Attitude Determination and Control, Springer 2014, ch. 5: a few "
                                   "arcsec across, several times more about the boresight)"),
        "roll_sigma": _spacecraft("star_tracker", "roll_sigma", "rad", "attitude noise about the boresight (the base "
                                  "z axis), 1 sigma: 10 arcsec (the same source)"),
        "rate_hz": _spacecraft("star_tracker", "rate_hz", "Hz", "update rate: 10 Hz (e.g. the ArcSec Sagitta's "
                               "datasheet)", 1e-3),
        "latency_s": _spacecraft("star_tracker", "latency_s", "s", "from exposure to delivery: 30 ms (a modelling "
                                 "choice: exposure and processing of one frame)"),
    },
    "gyro": _biased("gyro", "rad/s", "angular random walk: 0.07 deg/sqrt(h)", "1 deg/h (LN-200S bias repeatability)",
                    "1 deg/h"),
    "accelerometer": _biased("accelerometer", "m/s^2", "velocity random walk: 50 micro-g/sqrt(Hz)",
                             "300 micro-g (LN-200S bias repeatability)", "300 micro-g"),
    "encoders": {
        "step": _spacecraft("encoders", "step", "rad", "joint angle resolution: 20 bits per turn (the installed "
                            "accuracy, +-1 arcsec, of an absolute optical encoder such as Renishaw's RESOLUTE, whose "
                            "finest resolution, 32 bits, is far below it)"),
        "rate_sigma": _spacecraft("encoders", "rate_sigma", "rad/s", "the drive's joint-rate estimate, 1 sigma: the "
                                  "angle at 1 kHz differenced over the 10 ms control period (step / (sqrt(6) 10 ms))"),
        "rate_hz": _spacecraft("encoders", "rate_hz", "Hz", "sample rate: 100 Hz", 1e-3),
    },
    "relative_navigation": {
        "sigma": _spacecraft("relative_navigation", "sigma", "m", "base position noise per axis, 1 sigma: 1 cm, "
                             "typical of close-range lidar relative navigation (e.g. Jena-Optronik's RVS 3000: "
                             "centimetre-level at tens of metres)"),
        "rate_hz": _spacecraft("relative_navigation", "rate_hz", "Hz", "update rate: 5 Hz", 1e-3),
        "latency_s": _spacecraft("relative_navigation", "latency_s", "s", "from measurement to delivery: 0.1 s"),
        "velocity_sigma": Key("float", None, unit="m/s", minimum=0.0, doc="the base velocity too (v_B, base frame), "
                              "noise per axis, 1 sigma (default: not measured)"),
    },
}

FEEDBACK = {
    "suite": Key("str", "ideal", choices=fb.SUITES, doc="what the controller measures: ideal (the plant's exact "
                 "state, the paper's loop), inertial (base velocities and accelerations in the base frame, joint "
                 "angles, rates, accelerations; base pose dead-reckoned), camera (tracked base pose, quantized "
                 "encoders) or spacecraft (star tracker, gyro, accelerometer, encoders with rates, relative "
                 "navigation at datasheet levels: [feedback.spacecraft])"),
    "estimator": Key("part", "none", doc="the state estimator: none (the measurements as they come), kalman (a "
                     "kinematic Kalman filter per channel, accelerations as its inputs; docs/studies.md), ekf (an "
                     "extended Kalman filter on the controller's own model; [feedback.ekf]), or "
                     "{ type = 'module:Class', options = { ... } } of your own (the StateEstimator contract)"),
    "sensors": Key("tables", None, item={"type": Key("str", doc="a built-in sensor (state, inertial, tracker, "
                                                             "encoders) or 'module:Class' (the Sensor contract)"),
                                         "options": Key("table", {}, doc="the sensor's own settings")},
                   doc="sensors of your own instead of the suite's: [[feedback.sensors]] with type and options"),
    "rate_hz": Key("float", None, unit="Hz", minimum=0.0, doc="the control rate the controller is sampled at "
                   "(zero-order hold) for every controller without its own rate_hz; default [control] rate_hz"),
    "delay_s": Key("float", 0.0, unit="s", minimum=0.0, doc="computation delay: a command reaches the plant this "
                   "long after the measurement it was computed from"),
    "seed": Key("int", 1, minimum=0, doc="seed of the feedback noise (a draw d of a Monte Carlo uses [seed, d])"),
    "noise_scale": Key("float", 1.0, minimum=0.0, doc="multiplies every sigma and the marker noise"),
    "sigma": _SENSORS["sigma"],
    "quantum": _SENSORS["quantum"],
    "camera": {"rate_hz": Key("float", 60.0, unit="Hz", minimum=1e-3, doc="tracker frame rate"), **_SENSORS["camera"]},
    "torque_sigma": Key("float", 0.0, unit="N m", minimum=0.0, doc="the actuators' torque noise (per joint, white over "
                        "control steps: each command reaches the plant with it; the estimator knows the command). A "
                        "modelling choice, not a datasheet's: a drive's ripple and friction; scaled by noise_scale"),
    "spacecraft": SPACECRAFT_KEYS,
    "ekf": {k: v for k, v in EKF_OPTIONS.items()},
    "kalman": {
        "floor": Key("float", 1e-3, minimum=0.0, doc="inertial suite: the accelerations' variation within a control "
                     "step, added to their noise as process noise (unit/s^2)"),
        "joint": Key("float", 1.0, minimum=0.0, doc="camera suite: white-jerk density of the joints ((rad/s^3)^2/Hz)"),
        "linear": Key("float", 0.01, minimum=0.0, doc="camera suite: white-jerk density of the base position "
                      "((m/s^3)^2/Hz)"),
        "angular": Key("float", 0.01, minimum=0.0, doc="camera suite: white-jerk density of the base attitude "
                       "((rad/s^3)^2/Hz)"),
    },
}

SCHEMA = {
    "robot": ROBOT,
    "identified": {
        "source": Key("str", None, doc="summary.json of an identification study, or a robot file (URDF) whose "
                      "payload link holds the estimate (e.g. identified_MC.urdf), relative to the config file"),
        "method": Key("str", "MC", doc="which estimate of that summary (its methods.<method>.estimate)"),
        "mass": Key("float", None, unit="kg", doc="or the estimate itself: payload body mass"),
        "com": Key("floats", None, length=3, unit="m", doc="estimate: mass centre from the link frame origin"),
        "inertia": Key("floats", None, unit="kg m^2", doc="estimate: about the mass centre, 3, 6 or 9 numbers"),
        "undetermined": Key("str", "refuse", choices=("refuse", "nominal"),
                            doc="an estimate whose data leave parameters undetermined (rank-deficient): refuse "
                                "it, or take those parameters from the robot file's link (reported)"),
        "physical": Key("str", "require", choices=("require", "project"),
                        doc="a non-physical inertia estimate: refuse it, or project it onto the nearest physical one "
                            "(reported)"),
    },
    "initial": {"q_deg": Key("floats", doc="start pose (at rest, zero momentum)", unit="deg")},
    "path": {
        "displacement": Key("floats", length=3, unit="m", doc="hand displacement in Σ_I"),
        "rotation_deg": Key("floats", [0.0, 0.0, 0.0], length=3, unit="deg",
                            doc="hand rotation (rotation vector in Σ_I); zero keeps the orientation"),
        "duration": Key("float", unit="s", doc="T of s(t) = t/T - sin(2 pi t/T)/(2 pi); then the pose is held",
                        minimum=1e-6),
    },
    "gains": {
        "design": Key("str", "poles", doc="poles (bandwidth, damping), lqr (Q, R) or matrices (Kp, Kd)",
                      choices=("poles", "lqr", "matrices")),
        "bandwidth": Key("float", None, unit="rad/s", doc="natural frequency of every error axis (poles)"),
        "damping": Key("float", None, doc="damping ratio of every error axis (poles)"),
        "Q": Key("floats", None, doc="LQR state weight on [e; e_dot]: 1, 12 or 144 numbers"),
        "R": Key("floats", None, doc="LQR weight on the acceleration: 1, 6 or 36 numbers"),
        "Kp": Key("floats", None, unit="1/s^2", doc="1, 6 or 36 numbers (matrices)"),
        "Kd": Key("floats", None, unit="1/s", doc="1, 6 or 36 numbers (matrices)"),
    },
    "singularity": {
        "threshold": Key("float", 0.1, doc="sigma_min(J) below which damped least squares is used (0: off)",
                         minimum=0.0),
        "max_damping": Key("float", 0.05, doc="lambda at sigma_min = 0 (ramp lambda^2 = (1-(s/s_th)^2) lambda_max^2)",
                           minimum=0.0),
    },
    "control": {
        "rate_hz": Key("float", 0.0, unit="Hz", doc="0: evaluated at every solver step (continuous); "
                       "else sampled at this rate with zero-order hold", minimum=0.0),
        "torque_limit": Key("floats", None, unit="N m", doc="symmetric joint torque limits, 1 or n numbers "
                            "(clipped and reported); none: unlimited", minimum=1e-12),
    },
    "simulation": {"t_end": Key("float", 6.0, unit="s", doc="simulated time", minimum=1e-6), **SOLVER,
                   "loop": Key("str", "reference", choices=tuple(LOOPS), doc="reference: each controller's Python call and "
                               "SciPy's integrator; compiled: the built-in RAC compiled with the plant into one "
                               "function and, at a control rate, the plant's compiled RK4 step (same trajectory to "
                               "the integrator's tolerance, about 10x faster)")},
    "feedback": FEEDBACK,
    "task": {
        "diverged_above_m": Key("float", None, unit="m", minimum=0.0,
                                doc="a run whose hand is further than this from its path has diverged (its status; "
                                    "the run stops there); default: the path's displacement length, at least "
                                    f"{DIVERGED_AT_LEAST_M:g} m"),
    },
}

_GAIN_KEYS = {"poles": ("bandwidth", "damping"), "lqr": ("Q", "R"), "matrices": ("Kp", "Kd")}


@dataclass
class Setup:
    """Everything a control study runs: plant, models, start state, path and controller settings."""

    plant: Robot
    models: dict[str, Robot]
    link: str
    x0: np.ndarray
    path: StraightLinePath
    gains: Gains
    inverse: DampedLeastSquares
    torque_limit: np.ndarray | None
    identified: dict | None
    specs: list[dict]
    feedback: fb.Feedback = fb.Feedback()

    def controller(self, spec: dict, model: Robot | None = None):
        """The controller of a ``[[controllers]]`` entry (checked by :func:`controller_options` first), on its
        model, or on ``model`` (an injected estimate)."""
        settings = ControlSettings(self.gains, self.inverse, self.torque_limit)
        return build(spec["class"], self.models[spec["model"]] if model is None else model, self.path,
                     spec["checked_options"], spec["where"], settings)


def controller_options(spec: dict, where: str, folder: Path) -> dict:
    """A ``[[controllers]]`` entry with its class and checked options; ``jacobian`` is rac's option."""
    here = f"{where} [[controllers]] {spec['name']!r}"
    cls = controller_class(spec["type"], here, folder)
    options = dict(spec["options"])
    if spec["jacobian"] is not None:
        if "jacobian" not in getattr(cls, "OPTIONS", {}):
            raise ConfigError(f"{here} key 'jacobian': controller type {spec['type']!r} takes no Jacobian choice")
        if options.setdefault("jacobian", spec["jacobian"]) != spec["jacobian"]:
            raise ConfigError(f"{here}: 'jacobian' and 'options.jacobian' disagree")
    checked = checked_options(cls, options, here, folder)
    return {**spec, "class": cls, "checked_options": checked, "where": here,
            "jacobian": checked.get("jacobian")}


def gains_from_config(cfg: dict, where: str) -> Gains:
    """The feedback gains of ``[gains]``; keys of another design are refused."""
    design = cfg["design"]
    for other, keys in _GAIN_KEYS.items():
        for key in keys:
            if other != design and cfg[key] is not None:
                raise ConfigError(f"{where} [gains] key '{key}': only used with design = '{other}' "
                                  f"(design is '{design}')")
    for key in _GAIN_KEYS[design]:
        if cfg[key] is None:
            raise ConfigError(f"{where} [gains] key '{key}': missing (needed by design = '{design}')")
    try:
        if design == "poles":
            return pole_placement(cfg["bandwidth"], cfg["damping"])
        if design == "lqr":
            return lqr(cfg["Q"], cfg["R"])
        return from_matrices(cfg["Kp"], cfg["Kd"])
    except (ValueError, np.linalg.LinAlgError) as exc:
        raise ConfigError(f"{where} [gains]: {exc}") from None


def identified_estimate(cfg: dict, where: str, base: Path, link: str) -> dict:
    """The payload estimate of ``[identified]``: ``mass``, ``com``, ``inertia`` (3x3) and where it came from
    (the config, an identification ``summary.json``, or a robot file whose ``link`` carries the estimate)."""
    direct = [k for k in ("mass", "com", "inertia") if cfg[k] is not None]
    if cfg["source"] is not None and direct:
        raise ConfigError(f"{where} [identified]: give either 'source' or the estimate ({', '.join(direct)}), not both")
    if direct:
        missing = [k for k in ("mass", "com", "inertia") if cfg[k] is None]
        if missing:
            raise ConfigError(f"{where} [identified] key '{missing[0]}': missing "
                              "(the estimate needs mass, com, inertia)")
        return {"mass": cfg["mass"], "com": np.array(cfg["com"]),
                "inertia": inertia_matrix(cfg["inertia"], f"{where} [identified]"), "source": "config"}
    if cfg["source"] is None:
        raise ConfigError(f"{where} [identified]: a controller uses the identified model; give 'source' "
                          "(an identification summary.json) or the estimate (mass, com, inertia)")
    path = (base / cfg["source"]).resolve()
    label = f"{where} [identified] key 'source'"
    if not path.is_file():
        raise ConfigError(f"{label}: {path} not found; run the identification study first "
                          f"(ffsr run studies/{path.parent.name}.toml), or give the estimate as mass, com, inertia")
    if path.suffix == ".urdf":
        body = load_robot(path).inertial(link)
        return {"mass": float(body.mass), "com": np.array(body.com), "inertia": np.array(body.inertia),
                "source": str(path), "undetermined": []}
    try:
        methods = json.loads(path.read_text()).get("methods", {})
    except (OSError, json.JSONDecodeError, AttributeError) as exc:
        raise ConfigError(f"{label}: {path} is not a readable summary.json: {exc}") from None
    method = cfg["method"]
    try:
        estimate = methods[method]["estimate"]
        mass, com = float(estimate["mass"]), np.asarray(estimate["com"], float).reshape(3)
        inertia = np.asarray(estimate["inertia"], float).reshape(3, 3)
    except (KeyError, TypeError, ValueError):
        raise ConfigError(f"{label}: {path} has no methods.{method}.estimate with mass, com (3) and inertia (3x3) "
                          f"(methods there: {', '.join(methods) or 'none'}; key 'method' picks one)") from None
    undetermined = [n for n, d in methods[method].get("determined", {}).items() if not d]
    return {"mass": mass, "com": com, "inertia": inertia, "source": str(path), "method": method,
            "undetermined": undetermined}


def complete_estimate(estimate: dict, robot: Robot, link: str, how: str, where: str) -> dict:
    """The estimate with its undetermined parameters (φ coordinates) refused or taken from the robot file's
    ``link`` (``how`` = "refuse" or "nominal"; then ``estimate`` records ``filled_from_nominal``); a
    non-finite estimate is refused."""
    label = f"{where} [identified] ({estimate['source']})"
    missing = estimate.get("undetermined", [])
    if missing and how == "refuse":
        raise ConfigError(f"{label}: the data leave {', '.join(missing)} undetermined (the estimate is a "
                          "minimum-norm solution there, not an estimate); identify with more motions, or set "
                          "[identified] undetermined = \"nominal\" to take them from the robot file's link")
    if missing:
        mass = estimate["mass"]
        phi = phi_of(mass, estimate["com"], estimate["inertia"]) if np.isfinite(mass) and mass != 0 else np.r_[
            0.0, estimate["com"], sharp(estimate["inertia"])]  # an infinite mass: 1/m = 0
        nominal = BodyInertia.of(robot.inertial(link)).to_phi()
        for name in missing:
            phi[PHI_NAMES.index(name)] = nominal[PHI_NAMES.index(name)]
        theta = theta_of_phi(phi)
        estimate = {**estimate, "mass": float(theta[0]), "com": theta[1:4], "inertia": from_sharp(theta[4:]),
                    "filled_from_nominal": missing}
    values = (estimate["mass"], *estimate["com"], *np.ravel(estimate["inertia"]))
    if not np.all(np.isfinite(values)):
        raise ConfigError(f"{label}: the {estimate.get('method', '')} estimate is not finite (mass "
                          f"{estimate['mass']}, com {np.asarray(estimate['com']).tolist()})")
    return estimate


def physical_inertia(mass: float, com, inertia: np.ndarray) -> np.ndarray:
    """The inertia of the nearest physical body to ``(mass, com, inertia)`` (a positive mass), in the plain
    distance between bodies (``physical.BODY_METRIC``: the inertia's Frobenius norm; the mass and mass
    centre, free to stay, stay); a physical inertia is returned unchanged."""
    theta = theta_of(mass, com, inertia)
    fit = nearest_physical(theta, BODY_METRIC)
    return np.asarray(inertia, dtype=float) if not fit.active else fit.inertia


def identified_model(robot: Robot, link: str, estimate: dict, physical: str, where: str) -> Robot:
    """The robot with ``link`` replaced by the estimate; a non-physical inertia is refused or projected
    (then ``estimate`` records ``inertia_projected``)."""
    label = f"{where} [identified] ({estimate['source']})"
    inertia = estimate["inertia"]
    if physical == "project" and estimate["mass"] > 0:  # a body without positive mass has no physical neighbour
        try:
            projected = physical_inertia(estimate["mass"], estimate["com"], inertia)
        except ValueError as exc:
            raise ConfigError(f"{label}: {exc}") from None
        if not np.allclose(projected, inertia, rtol=0, atol=1e-12):
            estimate["inertia_projected"] = inertia = projected
            say(f"  identified: the inertia estimate is not physical; using its nearest physical neighbour "
                f"(principal moments {np.round(np.linalg.eigvalsh(projected), 3).tolist()} kg m^2)")
    try:
        return robot.with_payload(link, estimate["mass"], estimate["com"], inertia)
    except ModelError as exc:
        hint = (" (physical = 'project' uses the nearest physical inertia instead)"
                if physical == "require" and estimate["mass"] > 0 else "")
        raise ConfigError(f"{label}: not a physical payload, so no controller model: {exc}{hint}") from None


def setup(config: dict) -> Setup:
    """Check the config's content beyond its types and build the plant, models, path and controller settings."""
    where = config["_source"]
    robot, plant = robot_from_config(config["robot"], where)
    if plant is None:
        raise ConfigError(f"{where} [robot.payload]: the control studies need the grasped object (link, mass, com, "
                          "inertia): the plant is the robot carrying it")
    link = config["robot"]["payload"]["link"]
    names = [s["name"] for s in config["controllers"]]
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"{where} key 'controllers': need at least one, with distinct names (got {names})")
    specs = [controller_options(spec, where, Path(where).parent) for spec in config["controllers"]]
    feedback = feedback_of(config, where)
    for spec in specs:
        rate = control_rate(config, spec)
        try:
            feedback.check(robot, 1.0 / rate if rate else None, config["simulation"]["t_end"])
        except ValueError as exc:
            raise ConfigError(f"{where} [feedback]: {exc}") from None
        if not rate and not offers(spec["class"], "continuous"):
            raise ConfigError(f"{spec['where']}: controller type {spec['type']!r} keeps state between steps, so it "
                              "needs a control rate: give 'rate_hz' (here or in [control])")
        if not rate and not feedback.ideal:
            raise ConfigError(f"{spec['where']}: [feedback] through sensors or with a delay needs a control rate "
                              "(give [feedback] rate_hz, [control] rate_hz or the controller's rate_hz)")
    models = {"true": plant, "nominal": robot}
    identified = None
    if any(s["model"] == "identified" for s in specs):
        identified = complete_estimate(identified_estimate(config["identified"], where, Path(where).parent, link), robot,
                                       link, config["identified"]["undetermined"], where)
        models["identified"] = identified_model(robot, link, identified, config["identified"]["physical"], where)
    q0 = angles_rad(config["initial"]["q_deg"], plant, f"{where} [initial] key 'q_deg'")
    x0 = plant.rest_state(q0)  # at rest: zero momentum, system mass centre at Σ_I's origin
    p0, R0 = plant.hand_pose(x0)
    pc = config["path"]
    path = StraightLinePath(p0, R0, np.array(pc["displacement"]), np.radians(pc["rotation_deg"]), pc["duration"])
    sc = config["singularity"]
    try:
        inverse = DampedLeastSquares(sc["threshold"], sc["max_damping"])
    except ValueError as exc:
        raise ConfigError(f"{where} [singularity]: {exc}") from None
    limit = config["control"]["torque_limit"]
    if limit is not None and len(limit) not in (1, plant.n):
        raise ConfigError(f"{where} [control] key 'torque_limit': 1 or {plant.n} numbers, got {len(limit)}")
    return Setup(plant, models, link, x0, path, gains_from_config(config["gains"], where), inverse,
                 None if limit is None else np.array(limit), identified, specs, feedback)


def control_rate(config: dict, spec: dict) -> float:
    """A controller's control rate: its own ``rate_hz``, else ``[feedback] rate_hz``, else ``[control] rate_hz``."""
    for rate in (spec["rate_hz"], config["feedback"]["rate_hz"]):
        if rate is not None:
            return rate
    return config["control"]["rate_hz"]


def feedback_of(config: dict, where: str) -> fb.Feedback:
    """The checked ``[feedback]`` (:mod:`controllers.feedback`)."""
    return fb.from_config(config["feedback"], where, Path(where).parent)


def watch(config: dict, s: Setup) -> Watch:
    """When a run of the study has diverged (``[task] diverged_above_m``, default from the path)."""
    limit = config["task"]["diverged_above_m"]
    return Watch(max(DIVERGED_AT_LEAST_M, float(np.linalg.norm(s.path.displacement))) if limit is None else limit)


def run_controllers(config: dict, s: Setup) -> dict[str, ClosedLoopRun]:
    """Every configured controller in closed loop with the plant, from the start state."""
    sim = config["simulation"]
    runs = {}
    for spec in s.specs:
        rate = control_rate(config, spec)
        runs[spec["name"]] = run = simulate_closed_loop(
            s.plant, s.controller(spec), s.x0, sim["t_end"], rate or None, feedback=s.feedback, loop=sim["loop"],
            watch=watch(config, s), method=sim["method"], rtol=sim["rtol"], atol=sim["atol"], dt=sim["dt"])
        m = run.metrics
        sigma = f"; sigma_min {m['min_singular_value']:.3g}" if "min_singular_value" in m else ""
        say(f"  {spec['name']:>12}: peak {m['max_position_error_m']:.3g} m, {m['max_orientation_error_rad']:.3g} rad"
            + sigma)
        if not run.ok:
            say(f"  {spec['name']:>12}: {run.status.upper()}: {run.message}")
        if m.get("damped_fraction", 0) > 0:
            say(f"  {spec['name']:>12}: damped least squares active for {100 * m['damped_fraction']:.1f} % of the run")
    return runs


def payload_parameters(model: Robot, link: str) -> dict:
    inertial = model.inertial(link)
    return {"mass": inertial.mass, "com": inertial.com.tolist(), "inertia": inertial.inertia.tolist()}


def poles_json(poles) -> list[list[float]]:
    """Complex poles as ``[real, imag]`` pairs (JSON has no complex numbers)."""
    return [[float(p.real), float(p.imag)] for p in poles]


@dataclass
class TrackingResult(StudyResult):
    """The control studies' result: the setup, the gains and poles, and per controller its errors and model.

    ``controllers.<name>`` holds the controller's ``model`` and ``jacobian``,
    its error measures (``max_position_error_m``, ``rms_position_error_m``,
    ``final_position_error_m``, the same for the orientation in rad,
    ``min_singular_value``, ``damped_fraction``, ``max_damping``,
    ``saturated_fraction``, ``max_abs_torque_Nm``; an iterative controller's ``converged_fraction`` and
    ``fallback_steps``), how the run ended (``status``: ok, diverged or failed; ``message``), its compute time
    per step (``compute_time_per_step_s`` wall and ``cpu_time_per_step_s`` CPU, ``median`` and ``max``, the first
    call apart as ``first_call_s``), its ``payload`` parameters
    and the loop's poles linearised at the start pose. ``identified`` is the
    injected estimate and where it came from (``inertia_projected`` when the
    estimate was not physical). ``runs`` (the closed-loop runs) feeds the figures.
    """

    robot: str
    payload_link: str
    start_pose_deg: list
    start_hand_position_m: list
    gains: dict
    control: str
    singularity: dict
    identified: dict | None
    error_definition: str
    controllers: dict
    title: str = series("")
    move_duration_s: float = series(0.0)
    labels: dict = series()
    types: dict = series()
    runs: dict = series()
    viewer: dict | None = series(None)  # the 3-D viewer's frames ([output] viewer; framework.studies.viewer)

    def runs_not_ok(self) -> list[str]:
        return [f"controller {name!r}: {c['status']} ({c.get('message', '')})" for name, c in self.controllers.items()
                if c["status"] != "ok"]


def summarise(config: dict, s: Setup, runs: dict[str, ClosedLoopRun]) -> dict:
    """The fields both control studies share: setup, gains and poles, and per controller its errors and model."""
    controllers = {}
    for spec in s.specs:
        run = runs[spec["name"]]
        linear = offers(run.controller, "loop_gain") is not None
        poles = s.gains.poles(loop_gain(s.plant, run.controller, s.x0)) if linear else None
        controllers[spec["name"]] = {
            "model": spec["model"],
            "type": spec["type"],
            "control_rate_hz": None if run.control_period is None else 1.0 / run.control_period,
            "jacobian": spec["jacobian"],
            **run.metrics,
            **run.effort,
            "payload": payload_parameters(run.controller.model, s.link),
            "linearised_poles_at_start": None if poles is None else poles_json(poles),
            "slowest_pole_real": None if poles is None else float(poles.real.max()),
        }
    rate = config["control"]["rate_hz"]
    identified = None if s.identified is None else {
        k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in s.identified.items()}
    return dict(
        robot=s.plant.name,
        payload_link=s.link,
        start_pose_deg=config["initial"]["q_deg"],
        start_hand_position_m=s.path.p0.tolist(),
        gains={"design": s.gains.design, "Kp": s.gains.Kp.tolist(), "Kd": s.gains.Kd.tolist(),
               "designed_poles": poles_json(s.gains.poles())},
        control="continuous (every solver step)" if not rate else f"zero-order hold at {rate:g} Hz",
        singularity={"threshold": s.inverse.threshold, "max_damping": s.inverse.max_damping},
        identified=identified,
        error_definition="e1..e3 = p - p_d in Σ_I (m); e4..e6 = φ, the rotation vector of R R_d^T in Σ_I (rad); "
                         "orientation error = |φ|, the rotation angle of R R_d^T; RMS over the output samples",
        controllers=controllers,
        move_duration_s=config["path"]["duration"],
        labels={sp["name"]: f"model {sp['model']}, {sp['jacobian']} Jacobian" if sp["type"] == "rac" else
                f"model {sp['model']}, {sp['type']}" for sp in s.specs},
        types={sp["name"]: sp["type"] for sp in s.specs},
        runs=runs,
    )


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Headline numbers for sweeps and comparisons: per error measure (panel), each controller (line)."""
    measures = (("max_position_error_m", "peak position error [m]"), ("rms_position_error_m", "RMS position error [m]"),
                ("max_orientation_error_rad", "peak orientation error [rad]"),
                ("rms_orientation_error_rad", "RMS orientation error [rad]"),
                ("min_singular_value", "smallest singular value of the Jacobian"))
    return {(label, name): c[key] for key, label in measures for name, c in summary["controllers"].items()}
