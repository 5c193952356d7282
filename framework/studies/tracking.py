"""What the control studies (``fig5``, ``fig4``, ``controllers``, ``before_after``) share: their config keys
(:data:`SCHEMA`), the translation of a checked config into its spec and the setup built from it
(:mod:`framework.setups.control`: plant, models, controllers, closed-loop runs), and their result.

A controller is resolved acceleration control with the generalized Jacobian J*, or the conventional fixed-base
Jacobian (base motion ignored; same torque law ``tau = H* q_ddot + c*`` of its model: with the true model the
comparison isolates the Jacobian), or any other registered or plug-in controller.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers import feedback as fb
from controllers.ekf import OPTIONS as EKF_OPTIONS
from controllers.closed_loop import LOOPS, ClosedLoopRun, loop_gain
from controllers.loop import offers
from controllers.rac import JACOBIANS
from controllers.registry import BUILTIN
from controllers.task import DOFS, REDUNDANCY

from ..config import Key
from ..model import Robot
from ..setups import control
from ..setups.control import DIVERGED_ABOVE_RAD, DIVERGED_AT_LEAST_M, Setup
from .common import ROBOT, SOLVER, study_spec
from .identification import SCHEMA as IDENTIFICATION
from .result import StudyResult, series

MODELS = ("true", "nominal", "identified")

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
        "base": {
            "bandwidth": Key("float", None, unit="rad/s", minimum=1e-9,
                             doc="a controller that holds the base (coordinated): natural frequency of its position "
                                 "and attitude errors (default: the hand's gains)"),
            "damping": Key("float", 1.0, minimum=1e-9, doc="their damping ratio (with bandwidth)"),
        },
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
        "torque_limit": Key("floats", None, unit="N m", choices=("urdf",), doc="symmetric joint torque limits, 1 "
                            "or n numbers, or \"urdf\": each joint's <limit effort> from the robot file (clipped and "
                            "reported); none: unlimited", minimum=1e-12),
    },
    "task": {
        "dofs": Key("str", "pose", choices=tuple(DOFS), doc="what the controllers track: pose (the 6-D hand pose), "
                    "position (the 3-D hand position, the orientation free) or orientation (the position free); "
                    "the path's free part must be zero; fewer joints than the task's dimension are refused"),
        "redundancy": Key("str", "minimum_norm", choices=REDUNDANCY, doc="the joints a task leaves over (more "
                          "joints than its dimension): minimum_norm (the least-squares inverse alone), joint_centring "
                          "(a null-space pull towards the middle of each joint's limits, else its start angle) or "
                          "reactionless (null-space motion that keeps the base attitude still); nmpc weighs the joint "
                          "rates, the joints' distance from their centres or the base's angular velocity in its cost"),
        "centring_bandwidth": Key("float", 1.0, unit="rad/s", minimum=1e-6, doc="w of joint_centring: null-space "
                                  "joint acceleration -w^2 (q - q_c) - 2 w q_dot"),
        "diverged_above_m": Key("float", None, unit="m", minimum=0.0,
                                doc="a run whose hand is further than this from its path has diverged (its status; "
                                    "a sampled run stops there, a continuous one is judged at its output samples); "
                                    f"default: the path's displacement length, at least {DIVERGED_AT_LEAST_M:g} m"),
        "diverged_above_rad": Key("float", None, unit="rad", minimum=0.0,
                                  doc="a run whose hand orientation error angle exceeds this has diverged (its "
                                      "status; a sampled run stops there, a continuous one is judged at its output "
                                      "samples); checked where the task tracks the orientation; "
                                      f"default: {DIVERGED_ABOVE_RAD:g} rad for the orientation task, unchecked for "
                                      "the pose (judged on its position: the paper's nominal-model run turns its hand "
                                      "1.7 rad within 0.34 m of its path)"),
    },
    "simulation": {"t_end": Key("float", 6.0, unit="s", doc="simulated time", minimum=1e-6), **SOLVER,
                   "loop": Key("str", "reference", choices=tuple(LOOPS), doc="reference: each controller's Python call and "
                               "SciPy's integrator; compiled: the built-in RAC compiled with the plant into one "
                               "function and, at a control rate, the plant's compiled RK4 step (same trajectory to "
                               "the integrator's tolerance, about 10x faster)")},
    "feedback": FEEDBACK,
}

BASE = {**SCHEMA, "controllers": controllers_key([])}  # the keys a control setup reads, whatever the kind


def setup(config: dict) -> Setup:
    """The control setup of a checked control-study config (translated into its spec first)."""
    return control.setup(study_spec(BASE, config, "Control"))


def torque_against_limit(peaks, limit) -> dict:
    """``torque_limit_Nm`` (per joint, None: unlimited) and ``peak_torque_over_limit`` (the largest peak torque as
    a fraction of its joint's limit; None: unlimited) of a run's per-joint peak torques."""
    if limit is None:
        return {"torque_limit_Nm": None, "peak_torque_over_limit": None}
    limit = np.broadcast_to(np.asarray(limit, float), (len(peaks),))
    return {"torque_limit_Nm": limit.tolist(), "peak_torque_over_limit": float(np.max(np.asarray(peaks) / limit))}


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
    call apart as ``first_call_s``), ``torque_limit_Nm`` and ``peak_torque_over_limit`` (None without limits),
    its ``payload`` parameters and the loop's poles linearised at the start pose (pose tasks). ``task``: ``dofs``,
    ``redundancy``, the ``tracked`` and ``free`` components (e1..e6; the free ones' errors are information, not
    error). ``identified`` is the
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
    task: dict = None
    title: str = series("")
    move_duration_s: float = series(0.0)
    labels: dict = series()
    types: dict = series()
    runs: dict = series()
    viewer: dict | None = series(None)  # the 3-D viewer's frames ([output] viewer; framework.studies.viewer)

    def runs_not_ok(self) -> list[str]:
        return [f"controller {name!r}: {c['status']} ({c.get('message', '')})" for name, c in self.controllers.items()
                if c["status"] != "ok"]


def summarise(s: Setup, runs: dict[str, ClosedLoopRun]) -> dict:
    """The fields the control studies share: setup, gains and poles, and per controller its errors and model."""
    controllers = {}
    for choice in s.choices:
        run = runs[choice.name]
        # (loop_gain linearises the pose task's loop: for another task its free axes would show as poles at 0)
        linear = offers(run.controller, "loop_gain") is not None and s.task.dofs == "pose"
        poles = s.gains.poles(loop_gain(s.plant, run.controller, s.x0)) if linear else None
        controllers[choice.name] = {
            "model": choice.model,
            "type": choice.type,
            "control_rate_hz": None if run.control_period is None else 1.0 / run.control_period,
            "jacobian": choice.jacobian,
            **run.metrics,
            **run.effort,
            **torque_against_limit(run.metrics["max_abs_torque_Nm"], s.torque_limit),
            "payload": payload_parameters(run.controller.model, s.link),
            "linearised_poles_at_start": None if poles is None else poles_json(poles),
            "slowest_pole_real": None if poles is None else float(poles.real.max()),
        }
    rate = s.spec.control.rate_hz
    identified = None if s.identified is None else {
        k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in s.identified.items()}
    return dict(
        robot=s.plant.name,
        payload_link=s.link,
        start_pose_deg=None if s.spec.initial.q_deg is None else list(s.spec.initial.q_deg),
        start_hand_position_m=s.path.p0.tolist(),
        gains={"design": s.gains.design, "Kp": s.gains.Kp.tolist(), "Kd": s.gains.Kd.tolist(),
               "designed_poles": poles_json(s.gains.poles())},
        control="continuous (every solver step)" if not rate else f"zero-order hold at {rate:g} Hz",
        singularity={"threshold": s.inverse.threshold, "max_damping": s.inverse.max_damping},
        identified=identified,
        error_definition="e1..e3 = p - p_d in Σ_I (m); e4..e6 = φ, the rotation vector of R R_d^T in Σ_I (rad); "
                         "orientation error = |φ|, the rotation angle of R R_d^T; RMS over the output samples",
        controllers=controllers,
        task={"dofs": s.task.dofs, "redundancy": s.task.redundancy, "tracked": list(s.task.tracked),
              "free": list(s.task.free)},
        move_duration_s=s.spec.path.duration,
        labels={c.name: f"model {c.model}, {c.jacobian} Jacobian" if c.type == "rac" else
                f"model {c.model}, {c.type}" for c in s.choices},
        types={c.name: c.type for c in s.choices},
        runs=runs,
    )


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Headline numbers for sweeps and comparisons: per error measure (panel), each controller (line)."""
    measures = (("max_position_error_m", "peak position error [m]"), ("rms_position_error_m", "RMS position error [m]"),
                ("max_orientation_error_rad", "peak orientation error [rad]"),
                ("rms_orientation_error_rad", "RMS orientation error [rad]"),
                ("min_singular_value", "smallest singular value of the Jacobian"))
    return {(label, name): c[key] for key, label in measures for name, c in summary["controllers"].items()}
