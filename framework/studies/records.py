"""Study ``records``: identify the unknown body from recorded logs (a real robot, or another simulator).

A config names the robot file (the known bodies; the unknown body's parameters there serve only as a start),
the unknown link, the logs (one CSV file per trial, the format of :mod:`framework.identification.logs`) and the
noise: given per signal, or estimated from the data. No payload and no truth are needed: the result is each
estimator's estimate with its standard errors, the rank, condition and determined / undetermined parameters of
the data, and the residuals; with an optional ``[truth]``, the errors too. The estimate is written back as a URDF
(by :mod:`framework.report.records`) and as ``methods.<MC|EM>.estimate`` of ``summary.json``, which a control
study's ``[identified] source`` reads.

Estimators: the paper's least squares, weighted least squares, instrumental variables and total least squares
(as in the ``estimators`` study), and maximum likelihood with the joint motion as a nuisance
(:mod:`framework.identification.nuisance`: no commanded motion needed), plain and physically consistent; the
Cramér-Rao bound with joint noise is reported at the estimate.
"""

from __future__ import annotations

import glob
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import Key
from ..errors import ConfigError
from ..identification import IdentificationData, Regressors, Sampler, Sampling, bags, fit_values, least_squares
from ..identification.estimate import against_noise
from ..identification import likelihood as lk
from ..identification import nuisance as nu
from ..identification import regression
from ..identification.logs import DEGREE, LOG_FORMATS, NOISE_ESTIMATORS, derived_levels, noise_levels
from ..identification.physical import nearest_physical
from ..identification.registry import labels
from ..inertia import PARAMETER_NAMES as THETA
from ..inertia import PHI_NAMES
from ..inertia import from_sharp, is_physical, relative_error, theta_of, theta_of_phi
from ..model import load_robot
from ..progress import say
from ..setups.robots import inertia_matrix
from .identification import SIGNAL_TEXT, SIGNAL_UNITS
from .result import StudyResult, series

DESCRIPTION = "payload identification from recorded logs (CSV per trial): estimates, standard errors, URDF"

ESTIMATORS = labels(nuisance=True)  # the identification estimators' one registry
REGRESSION = {"wls": regression.weighted_all_samples, "iv": regression.instrumental_variables,
              "tls": regression.total_least_squares}

SCHEMA = {
    "robot": {
        "urdf": Key("path", doc="robot description: the known bodies (the unknown one's values only start ML)"),
        "hand": Key("str", "hand", doc="name of the end-effector link"),
    },
    "identify": {
        "link": Key("str", doc="the unknown body U (a link of the robot file)"),
        "methods": Key("strs", ["MC", "EM"], doc="MC and/or EM (EM uses the accelerations, derived if absent)"),
        "rank_rtol": Key("float", 1e-9, doc="singular values below this times the largest are undetermined",
                         minimum=0.0),
    },
    "data": {
        "records": Key("strs", doc="the logs: file names or glob patterns relative to the config, one CSV file (or "
                       "ROS 2 bag) per trial (format: the docs' log format)"),
        "degree": Key("int", DEGREE, doc="degree of the polynomial fit absent rates and accelerations are derived "
                      "from", minimum=1),
        "format": Key("str", "csv", doc="csv: one CSV log per trial; rosbag2: one ROS 2 bag per trial (a bag folder "
                      "or an .mcap file; topics in [data.topics]); or 'module:function' of your own (the LogReader "
                      "contract of framework.identification.logs)"),
        "topics": {
            "joint_states": Key("str", bags.TOPICS["joint_states"], doc="rosbag2: the sensor_msgs/msg/JointState "
                                "topic (positions, optional velocities, URDF joint names)"),
            "base_twist": Key("str", bags.TOPICS["base_twist"], doc="rosbag2: the geometry_msgs/msg/TwistStamped "
                              "topic (base velocity and angular velocity, base frame)"),
            "base_imu": Key("str", bags.TOPICS["base_imu"], doc="rosbag2: the sensor_msgs/msg/Imu topic whose "
                            "linear_acceleration is a_B (base frame, no gravity); empty: none"),
        },
    },
    "noise": {
        "estimate": Key("str", "differences", choices=("none", *NOISE_ESTIMATORS),
                        doc="how the sigmas not given are estimated from the logs: 4th differences of consecutive "
                        "samples, the preprocessing fit's residuals, or none (then every measured signal needs one)"),
        "sigma": {name: Key("float", None, unit=SIGNAL_UNITS[name], doc=f"noise standard deviation, "
                            f"{SIGNAL_TEXT[name]} (given: not estimated)", minimum=0.0) for name in SIGNAL_UNITS},
    },
    "preprocess": {
        "fit": Key("bool", True, doc="the paper's procedure samples the polynomial fit of each record (false: the "
                   "record's own samples, for exact logs)"),
        "degree": Key("int", 7, doc="polynomial degree of the fit the least-squares estimators sample", minimum=1),
        "samples_per_trial": Key("int", 5, doc="samples per trial of the paper's procedure", minimum=1),
    },
    "estimators": {
        "use": Key("strs", ["paper", "ml"], doc="estimators: " + ", ".join(ESTIMATORS)),
        "instants": Key("int", 200, doc="instants per trial at which wls, iv and tls evaluate the fitted curves",
                        minimum=2),
        "nodes": Key("int", 40, doc="Chebyshev nodes per trial of the likelihood's joint motion and model",
                     minimum=8),
        "max_iterations": Key("int", 60, minimum=1, doc="Gauss-Newton iterations of ml and ml_physical; one that "
                              "stops there has status max_iterations: not an estimate (no URDF, refused by a "
                              "control study)"),
    },
    "truth": {
        "mass": Key("float", None, unit="kg", doc="optional true body: mass (then errors are reported too)"),
        "com": Key("floats", None, length=3, unit="m", doc="mass centre from the link frame origin, link frame"),
        "inertia": Key("floats", None, unit="kg m^2", doc="about the mass centre: 3, 6 or 9 values"),
    },
    "output": {
        "estimator": Key("str", None, doc="whose estimate is methods.<M>.estimate and the URDF (default: the last "
                         "of estimators.use)"),
    },
}


@dataclass
class RecordsResult(StudyResult):
    """An identification from logs.

    ``trials``: per log its ``file``, ``samples``, ``duration_s``, ``measured`` and ``derived`` signals, ``flags``
    and ``fit_residual_rms`` (per measured signal, of the preprocessing fit); ``noise``: per signal its ``sigma``
    and ``source`` (given, estimated, derived); ``methods.<MC|EM>``: ``estimators.<name>`` (``theta``,
    ``std_error``, ``rank``, ``condition``, ``determined``, ``undetermined``, ``residual_rms`` (least squares: of
    the stacked regressor's equations, in their units; ML: of every used signal's residual divided by its sigma,
    about 1 when the noise model fits), ``physical``,
    ``error_percent`` with a truth (the relative error of :func:`~framework.inertia.relative_error`), ML's
    ``status``), ``estimate`` (mass, com, inertia of ``estimator``), its ``status`` ("solved" for least squares,
    the ML's otherwise) and ``converged`` (false: the values are where ML stopped, not an estimate: no URDF is
    written and a control study refuses it), its ``rank`` and ``determined`` (φ names: what a control study's
    ``[identified]`` checks), ``urdf`` (its file name, or null), ``projected`` (true when the URDF's body is the
    estimate's nearest physical one) and ``bound_joint_noise`` (Cramér-Rao std and percent of scale, at the
    estimate); ``truth``: the optional body.

    Rank and determined are against the noise (:mod:`framework.identification.estimate` for least squares: a
    direction is determined where the regressor's signal stands above its noise; ML: where its Cramér-Rao
    standard deviation at the estimate is below the parameter's scale).
    """

    robot: str
    unknown_link: str
    trials: list
    noise: dict
    estimators: dict
    methods: dict
    truth: dict | None
    urdf_source: str = series("")
    bodies: dict = series()  # method -> θ of the URDF's body


def _paths(config: dict) -> list[Path]:
    base, where = Path(config["_source"]).parent, f"{config['_source']} [data] key 'records'"
    paths = []
    for pattern in config["data"]["records"]:
        found = sorted(glob.glob(str(base / pattern)))
        if not found:
            raise ConfigError(f"{where}: no file matches {pattern!r} (relative to {base})")
        paths += [Path(p) for p in found if Path(p) not in paths]
    if not paths:
        raise ConfigError(f"{where}: no logs given")
    return paths


def _truth(config: dict) -> np.ndarray | None:
    cfg, where = config["truth"], f"{config['_source']} [truth]"
    given = [k for k in ("mass", "com", "inertia") if cfg[k] is not None]
    if not given:
        return None
    if len(given) < 3:
        missing = next(k for k in ("mass", "com", "inertia") if cfg[k] is None)
        raise ConfigError(f"{where} key '{missing}': missing (a truth needs mass, com and inertia)")
    return theta_of(cfg["mass"], cfg["com"], inertia_matrix(cfg["inertia"], where))


def _noise(config: dict, logs) -> tuple[dict, dict]:
    """The sigma of every signal and where it came from (given, estimated, derived)."""
    cfg, where = config["noise"], f"{config['_source']} [noise]"
    given = {k: v for k, v in cfg["sigma"].items() if v is not None}
    measured = sorted({s for log in logs for s in log.measured})
    estimated = {}
    if cfg["estimate"] != "none":
        estimated = noise_levels(logs, cfg["estimate"], config["preprocess"]["degree"])
    sigma, source = {}, {}
    for name in measured:
        if name in given:
            sigma[name], source[name] = given[name], "given"
        elif name in estimated:
            sigma[name], source[name] = estimated[name], f"estimated ({cfg['estimate']})"
        else:
            raise ConfigError(f"{where} key 'sigma.{name}': missing (the logs measure {name}; give its sigma or "
                              "set noise.estimate)")
    for name, value in derived_levels(logs, sigma).items():
        if name not in sigma:
            sigma[name], source[name] = given.get(name, value), "given" if name in given else "derived"
    check_sigmas(sigma, where, source)
    return sigma, source


def check_sigmas(sigma: dict, where: str, source: dict | None = None) -> None:
    """Refuse a positive sigma whose weight 1/σ² overflows (or whose variance is below the normal floats): the
    likelihood and the weighted estimators divide by it."""
    for name, value in sigma.items():
        if value > 0 and not (value * value >= np.finfo(float).tiny and np.isfinite(1.0 / (value * value))):
            how = (source or {}).get(name, "given")
            raise ConfigError(f"{where} key 'sigma.{name}': {value:g} ({how}) is too small to weigh by: its weight "
                              f"1/sigma^2 is beyond the floating-point numbers (give at least 1e-150)")


def _trial_summary(log, degree: int) -> dict:
    """A log's description and the RMS residual of the preprocessing fit of each measured signal."""
    t = log.record.t
    residual = {name: float(np.sqrt(np.mean((log.record.signals[name] - fit_values(t, degree, log.record.signals[name],
                                                                                     t)) ** 2)))
                for name in log.measured}
    return {"file": Path(log.path).name, "samples": len(t), "duration_s": float(t[-1] - t[0]),
            "measured": list(log.measured), "derived": list(log.derived), "flags": list(log.flags),
            "fit_residual_rms": residual}


class Identification:
    """The logs of a config as one dataset, and every estimator on it."""

    def __init__(self, config: dict):
        where = config["_source"]
        self.robot = load_robot(config["robot"]["urdf"], hand=config["robot"]["hand"])
        ident, cfg = config["identify"], config["estimators"]
        bad = [m for m in ident["methods"] if m not in ("MC", "EM")] or \
            (["(none)"] if not ident["methods"] else [])
        if bad:
            raise ConfigError(f"{where} [identify] key 'methods': expected 'MC' and/or 'EM', got {ident['methods']}")
        unknown = [n for n in cfg["use"] if n not in ESTIMATORS]
        if unknown or not cfg["use"]:
            raise ConfigError(f"{where} [estimators] key 'use': unknown estimators {unknown or '(none)'} (known: "
                              f"{', '.join(ESTIMATORS)})")
        self.methods, self.names, self.rank_rtol = ident["methods"], cfg["use"], ident["rank_rtol"]
        self.regressors = Regressors(self.robot, ident["link"])
        read = LOG_FORMATS.get(config["data"]["format"], f"{config['_source']} [data] key 'format'",
                               Path(config["_source"]).parent)
        self.logs = [read(p, self.robot.joint_names, config["data"]) for p in _paths(config)]
        self.sigma, self.source = _noise(config, self.logs)
        names = [Path(log.path).stem for log in self.logs]
        self.data = IdentificationData.from_records(ident["link"], [log.record for log in self.logs], self.sigma,
                                                    names=names, truth=None)
        prep = config["preprocess"]
        self.degree = prep["degree"]
        self.sampler = Sampler([log.record.t for log in self.logs], Sampling(prep["fit"], prep["degree"],
                                                                             prep["samples_per_trial"]))
        self.setup = regression.prepare(self.regressors, self.data, prep["degree"], cfg["instants"]) \
            if set(REGRESSION) & set(self.names) else None
        self.nodes, self.max_iterations = cfg["nodes"], cfg["max_iterations"]
        self.joint_channels = tuple(c for c in nu.JOINT_CHANNELS if all(c in log.measured for log in self.logs))
        likelihood = bool({"ml", "ml_physical"} & set(self.names))
        for log in self.logs if likelihood else ():  # (refused before the likelihood's model is built)
            if len(log.record.t) < 2 * self.nodes:
                raise ConfigError(f"{log.path}: {len(log.record.t)} samples are too few for the likelihood's "
                                  f"{self.nodes} nodes per trial ({where} [estimators] key 'nodes': it needs at least "
                                  "twice as many samples as nodes); lower nodes or give a longer log")
        self.model = nu.JointSignalModel(self.robot, ident["link"]) if likelihood else None

    def regression(self, method: str) -> dict:
        """The least-squares estimators' θ, standard errors (θ coordinates) and identifiability (against the
        noise: :mod:`framework.identification.estimate`; wls, iv and tls: of the stack of every fitted instant)."""
        out = {}
        stack, noise = regression.noise_perturbations(self.setup, self.data, method) \
            if self.setup is not None else (None, None)
        for name in self.names:
            if name == "paper":
                e = least_squares(self.regressors, self.data, method, self.sampler, rank_rtol=self.rank_rtol,
                                  against_noise=True)
            elif name in REGRESSION:
                e = against_noise(REGRESSION[name](self.setup, self.data, method, rank_rtol=self.rank_rtol), stack,
                                  noise, self.rank_rtol)
            else:
                continue
            theta = theta_of_phi(e.phi)
            se = np.array([e.std_error.get(p, np.nan) for p in e.estimated])
            se[0] = se[0] * theta[0] ** 2  # m = 1/φ0: dm = dφ0 m²
            out[name] = {"theta": theta, "std_error": se, "rank": e.rank, "condition": e.condition,
                         "determined": e.determined, "undetermined": e.undetermined, "residual_rms": e.residual_rms}
        return out

    def likelihood(self, method: str, start: np.ndarray) -> dict:
        """Maximum likelihood with the joint motion as a nuisance, from ``start`` (plain and/or physical)."""
        channels = lk.DATA[method]
        trials = nu.trials_of(self.data, self.robot.n, channels, self.joint_channels, self.nodes)
        out = {}
        for name, fit_of in (("ml", nu.maximum_likelihood), ("ml_physical", nu.physical_maximum_likelihood)):
            if name not in self.names:
                continue
            fit = fit_of(self.model, trials, self.data, channels, self.joint_channels, start, self.max_iterations)
            values = sum(len(r.t) for r in self.data.records) * (3 * len(channels) +
                                                                   self.robot.n * len(self.joint_channels))
            b = nu.bound(self.model, trials, fit.joints, fit.theta, self.sigma, channels, self.joint_channels,
                         self.rank_rtol)
            rank, determined, undetermined = lk.against_noise(b, fit.theta, self.rank_rtol)
            out[name] = {"theta": fit.theta, "std_error": b.std, "rank": rank,
                         "condition": _condition(b.fisher, fit.theta), "determined": determined,
                         "undetermined": undetermined, "residual_rms": float(np.sqrt(max(fit.cost, 0.0) / values)),
                         "status": fit.status, "bound": b}
        return out

    def start(self, regression_estimates: dict) -> np.ndarray:
        """Where ML starts: the first least-squares estimate with a positive mass, else the file's nominal link."""
        for block in regression_estimates.values():
            if np.all(np.isfinite(block["theta"])) and block["theta"][0] > 0:
                return block["theta"]
        body = self.robot.inertial(self.regressors.link)
        return theta_of(body.mass, body.com, body.inertia)


def _condition(fisher: np.ndarray, theta: np.ndarray) -> float:
    """The square root of the information's condition number, the parameters in their scales (the least
    squares report the singular-value ratio of unit-norm columns instead: the two are not comparable)."""
    d = lk.scales(theta)
    values = np.linalg.eigvalsh(fisher * np.outer(d, d))
    return float(np.sqrt(values[-1] / values[0])) if values[0] > 0 else float("inf")


def _errors(theta: np.ndarray, truth: np.ndarray | None) -> dict | None:
    if truth is None:
        return None
    return dict(zip(THETA, relative_error(theta, truth).tolist()))


def _physical_body(theta: np.ndarray) -> tuple[np.ndarray, bool]:
    """θ itself when physical, else its nearest physical body (scaled metric): ``(θ, projected)``."""
    if np.all(np.isfinite(theta)) and is_physical(theta):
        return theta, False
    scale = lk.scales(np.where(np.isfinite(theta), np.abs(theta), 1.0) + 1e-12)
    return nearest_physical(theta, np.diag(1 / scale**2), space="theta").theta, True


def _method(ident: Identification, method: str, truth, chosen: str, stem: str) -> tuple[dict, np.ndarray]:
    estimates = ident.regression(method)
    if ident.model is not None:
        estimates.update(ident.likelihood(method, ident.start(estimates)))
    blocks = {}
    for name in ident.names:
        e = estimates[name]
        blocks[name] = {"theta": dict(zip(THETA, e["theta"].tolist())),
                        "std_error": dict(zip(THETA, np.asarray(e["std_error"], float).tolist())),
                        **{k: e[k] for k in ("rank", "condition", "determined", "undetermined", "residual_rms")},
                        "physical": bool(np.all(np.isfinite(e["theta"])) and is_physical(e["theta"])),
                        "error_percent": _errors(e["theta"], truth)}
        if "status" in e:
            blocks[name]["status"] = e["status"]
            b = e["bound"]
            blocks[name]["bound_joint_noise"] = {"std": dict(zip(THETA, b.std.tolist())),
                                                 "percent": dict(zip(THETA, b.percent.tolist()))}
    body, projected = _physical_body(estimates[chosen]["theta"])
    status = estimates[chosen].get("status", "solved")  # least squares: a direct solve
    converged = status in ("solved", "converged")
    if not converged:
        say(f"[{stem}] {method}: the {chosen} estimate did not converge ({status}): no URDF is written, and a control "
            "study refuses it")
    elif projected:
        say(f"[{stem}] {method}: the {chosen} estimate is not a physical body; the URDF holds its nearest physical one")
    determined = dict(zip(PHI_NAMES, estimates[chosen]["determined"].values()))  # θ's or φ's names: φ's here
    summary = {"estimators": blocks, "estimator": chosen, "projected": projected,
               "urdf": f"identified_{method}.urdf" if converged else None, "status": status, "converged": converged,
               "rank": estimates[chosen]["rank"], "determined": determined,
               "estimate": {"mass": float(body[0]), "com": body[1:4].tolist(), "inertia": from_sharp(body[4:]).tolist()}}
    return summary, body


def run(config: dict) -> RecordsResult:
    stem = Path(config["_source"]).stem
    ident = Identification(config)
    chosen = config["output"]["estimator"] or ident.names[-1]
    if chosen not in ident.names:
        raise ConfigError(f"{config['_source']} [output] key 'estimator': {chosen!r} is not in estimators.use "
                          f"({', '.join(ident.names)})")
    for log in ident.logs:
        if log.flags:
            say(f"[{stem}] {Path(log.path).name}: {', '.join(log.flags)} (a trial should start at rest with zero "
                "momentum)")
    truth = _truth(config)
    methods, bodies = {}, {}
    for m in ident.methods:
        methods[m], bodies[m] = _method(ident, m, truth, chosen, stem)
    return RecordsResult(
        robot=ident.robot.name, unknown_link=config["identify"]["link"],
        trials=[_trial_summary(log, ident.degree) for log in ident.logs],
        noise={name: {"sigma": ident.sigma[name], "source": ident.source[name]} for name in ident.sigma},
        estimators={n: ESTIMATORS[n] for n in ident.names}, methods=methods,
        truth=None if truth is None else dict(zip(THETA, truth.tolist())),
        urdf_source=config["robot"]["urdf"], bodies=bodies)


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Per parameter (panel) and method + estimator (line): the estimate, and its error % with a truth."""
    out = {}
    for m, block in summary["methods"].items():
        for name, e in block["estimators"].items():
            for p, v in e["theta"].items():
                out[(f"{p}: estimate", f"{m} {name}")] = v
            for p, v in (e["error_percent"] or {}).items():
                out[(f"{p}: error %", f"{m} {name}")] = v
    return out
