"""Study ``identification``: the paper's Tables 2, 3 and 4 and anything like them.

A config names the true robot (file plus the real payload), the unknown body,
the trials, the sensors (noise, quantization, camera), the preprocessing and
the methods. The run simulates every trial once on the true robot, then

* solves cumulatively along each sequence of trials (Table 2: rank and
  estimate after each trial),
* gives one seeded noise draw side by side with the paper (Table 3, 4),
* repeats the draw over many seeds (Monte Carlo: mean, standard deviation
  and RMS error of every parameter), and optionally splits the error by noise
  source (an error budget).

The regressors use the robot file's known bodies only; the unknown body's
parameters in the file are never read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config import Key, read_toml
from ..errors import ConfigError, ModelError
from ..holds import MODES, check_mode
from ..identification import (PARAMETERS, PLANAR_PARAMETERS, PLANAR_ROWS, Camera, IdentificationData, NoiseModel,
                              Regressors, Sampler, Sampling, Trial, TrialData, add_noise, exact_record, fit_operator,
                              interior_samples, least_squares, phi_of, run_trial)
from ..budget import check_memory
from ..identification.regressors import MEASUREMENTS, measurement_size
from ..inertia import PARAMETER_NAMES as PHYSICAL  # the table columns: the mass, not its inverse
from ..inertia import BodyInertia
from ..inertia import from_sharp
from ..progress import Progress, say
from .common import ROBOT, angles_rad, robot_from_config
from .result import StudyResult, series

DESCRIPTION = "payload identification by momentum conservation (MC) and equations of motion (EM)"

SIGNAL_UNITS = {"a_B": "m/s^2", "v_B": "m/s", "alpha_B": "rad/s^2", "w_B": "rad/s", "qdd": "rad/s^2",
                "qd": "rad/s", "q": "rad", "F_B": "N", "N_B": "N m"}
SIGNAL_TEXT = {"a_B": "base acceleration", "v_B": "base velocity", "alpha_B": "base angular acceleration",
               "w_B": "base angular velocity", "qdd": "joint accelerations (reaction wheels included)",
               "qd": "joint rates (reaction wheels included)", "q": "joint angles",
               "F_B": "thrusters' commanded force on the base (base frame)",
               "N_B": "thrusters' commanded torque about the base origin (base frame)"}

TRIAL = {
    "name": Key("str", doc="label used in tables and sequences"),
    "joint": Key("str", None, doc="the driven joint (or use `joints`)"),
    "joints": Key("strs", None, doc="several joints driven together"),
    "amplitudes": Key("floats", None, unit="rad", doc="one per driven joint (default: trial_defaults.amplitude)"),
    "q0_deg": Key("floats", None, unit="deg", doc="start pose (default: trial_defaults.q0_deg)"),
    "duration": Key("float", None, unit="s", doc="ramp and record length (default: trial_defaults.duration)"),
    "series": Key("table", None, unit="rad/s", doc="instead of joint(s): joint name -> rate coefficients c_l of "
                  "sum_l c_l sin(l pi t / duration), a rest-to-rest motion (what `excitation` designs)"),
    "base": Key("str", None, choices=MODES, doc="what the base does (default: trial_defaults.base)"),
}

SCHEMA = {
    "robot": ROBOT,
    "identify": {
        "link": Key("str", doc="the unknown body U (a link of the robot file)"),
        "methods": Key("strs", ["MC", "EM"], doc="MC and/or EM"),
        "parameters": Key("str", "all", choices=("all", "planar"),
                          doc="all ten, or the planar four (1/m, a1, a2, I33) from the in-plane equations"),
        "rank_rtol": Key("float", 1e-9, doc="singular values below this times the largest are undetermined",
                         minimum=0.0),
    },
    "trial_defaults": {
        "q0_deg": Key("floats", None, unit="deg", doc="start pose of every trial (default: all zero, straight)"),
        "amplitude": Key("float", 1.0, unit="rad", doc="joint travel A of theta0 + A (1 - cos(pi t / T)) / 2"),
        "duration": Key("float", math.pi / 2, unit="s", doc="ramp time T (rest to rest), also the record length",
                        minimum=0.0),
        "base": Key("str", "free_floating", choices=MODES,
                    doc="free_floating: the base floats free, reaction wheels locked (the paper); attitude_hold: the "
                        "wheels hold the base attitude exactly; pose_hold: thrusters (force) and wheels (torque) hold "
                        "the base still (docs/studies.md, actuated base)"),
    },
    "trials": Key("tables", doc="the trials, in the order they are driven", item=TRIAL),
    "sequences": Key("tables", [], doc="cumulative solves: each a name and a list of trial names (default: all)",
                     item={"name": Key("str"), "trials": Key("strs")}),
    "sensors": {
        "suite": Key("str", "inertial", choices=("inertial", "camera"),
                     doc="inertial: base accelerometers and gyros plus joint sensors; camera: base pose tracker plus encoders"),
        "rate_hz": Key("float", 1000.0, unit="Hz", doc="sample rate of the records", minimum=1e-3),
        "seed": Key("int", 1, doc="seed of the single noise draw", minimum=0),
        "noise_scale": Key("float", 1.0, doc="multiplies every sigma (and the camera's marker noise): one knob for sweeps",
                           minimum=0.0),
        "sigma": {name: Key("float", 0.0, unit=SIGNAL_UNITS[name], doc=f"noise standard deviation, {SIGNAL_TEXT[name]}",
                            minimum=0.0) for name in SIGNAL_UNITS},
        "quantum": {name: Key("float", 0.0, unit=SIGNAL_UNITS[name], doc=f"quantization step, {SIGNAL_TEXT[name]}",
                              minimum=0.0) for name in SIGNAL_UNITS},
        "camera": {
            "marker_sigma": Key("float", 1.6e-3, unit="m", doc="tracker noise per marker and axis", minimum=0.0),
            "baseline": Key("float", 0.30, unit="m", doc="distance between the two base markers", minimum=1e-6),
            "encoder_step": Key("float", 1.57e-4, unit="rad", doc="joint encoder resolution", minimum=0.0),
        },
    },
    "preprocess": {
        "fit": Key("bool", None, doc="fit each record by a polynomial and sample the curve, or take raw samples "
                   "(default: fit when the sensors are noisy, raw exact samples when they are not)"),
        "degree": Key("int", 7, doc="polynomial degree (a reconstruction: the paper does not give it)", minimum=1),
        "samples_per_trial": Key("int", 5, doc="samples taken per trial, evenly spaced in its interior", minimum=1),
    },
    "monte_carlo": {
        "draws": Key("int", 0, doc="noise draws for the Monte Carlo (0: none)", minimum=0),
        "first_seed": Key("int", 1000, doc="seeds first_seed, first_seed + 1, ...", minimum=0),
        "error_budget": Key("bool", False, doc="also run the Monte Carlo with one noise source at a time"),
    },
    "compare": {
        "reference": Key("path", None, doc="file of the paper's numbers (studies/reference/paper.toml)"),
        "table": Key("str", None, doc="which table of it to show side by side"),
    },
    "output": {
        "records": Key("bool", False, doc="also write the seeded draw's records (what the estimates used) as logs, "
                       "logs/<trial>.csv in the log format of docs/logs.md (inertial suite only)"),
    },
    "simulation": {
        "rtol": Key("float", 1e-11, doc="solver relative tolerance of the trials", minimum=1e-14),
        "atol": Key("float", 1e-13, doc="solver absolute tolerance", minimum=0.0),
    },
}


def physical_vector(phi: np.ndarray) -> np.ndarray:
    """φ -> (m, a1..3, I#): the mass instead of its inverse (infinite when 1/m = 0)."""
    out = np.array(phi, dtype=float)
    out[0] = np.inf if phi[0] == 0 else 1.0 / phi[0]
    return out


class Experiment:
    """The trials of a config, simulated once on the true robot, and how they are sensed: the exact
    dataset (``data``), its noise draws (:meth:`draw`) and the paper's least squares on them."""

    def __init__(self, config: dict, trials: list[Trial] | None = None, label: str | None = None):
        """``trials`` replaces the config's own (e.g. designed ones); ``label`` prefixes progress lines
        (default: the config file's name)."""
        where = config["_source"]
        self.label = Path(where).stem if label is None else label
        known, loaded = robot_from_config(config["robot"], where)
        self.plant = loaded or known
        self._identify(config["identify"], known, where)
        self._sensing(config, where)
        self.trials = self._trials(config, where) if trials is None else list(trials)
        self.names = [t.name for t in self.trials]
        if self.planar:
            self._check_planar(config["identify"]["link"], where)
        self._check_memory(config, where)
        self.records = self._simulate(config["simulation"])
        self.data = IdentificationData(self.regressors.link,
                                       [TrialData(t.name, rec, t.motion(self.plant)) for t, (_, rec) in
                                        zip(self.trials, self.records)],
                                       NoiseModel(self.sensors["sigma"], self.sensors["quantum"]),
                                       BodyInertia.of(self.plant.inertial(self.regressors.link)))
        times = [rec.t for _, rec in self.records]
        if self.camera is None:
            self.sampler = Sampler(times, Sampling(self.prep["fit"], self.prep["degree"],
                                                   self.prep["samples_per_trial"]))
        else:  # the camera's records are already the fitted samples
            self._camera_samples = [interior_samples(t[0], t[-1], self.prep["samples_per_trial"]) for t in times]
            self._camera_operators = [[fit_operator(t, self.prep["degree"], ts, d) for d in (0, 1, 2)]
                                      for t, ts in zip(times, self._camera_samples)]
            self.sampler = Sampler(self._camera_samples, Sampling(fit=False, samples_per_trial=None))
        self._draw, self._drawn = None, None

    def _identify(self, ident: dict, known, where: str) -> None:
        bad = [m for m in ident["methods"] if m not in ("MC", "EM")]
        if bad or not ident["methods"]:
            raise ConfigError(f"{where} [identify] key 'methods': expected a list of 'MC' and/or 'EM', got {ident['methods']}")
        self.methods = ident["methods"]
        self.regressors = Regressors(known, ident["link"])
        body = self.plant.inertial(ident["link"])
        self.truth = phi_of(body.mass, body.com, body.inertia)
        self.planar = ident["parameters"] == "planar"
        self.parameters = PLANAR_PARAMETERS if self.planar else PARAMETERS
        self.rows = PLANAR_ROWS if self.planar else None
        self.rank_rtol = ident["rank_rtol"]

    def _sensing(self, config: dict, where: str) -> None:
        self.sensors = dict(config["sensors"])
        self.sensors.setdefault("quantum", {k: 0.0 for k in SIGNAL_UNITS})  # schemas without these keys
        self.sensors.setdefault("seed", None)
        scale = self.sensors["noise_scale"]
        self.sensors["sigma"] = {k: v * scale for k, v in self.sensors["sigma"].items()}
        self.prep = dict(config["preprocess"])
        self.camera = None
        if self.sensors["suite"] == "camera":
            if self.prep["fit"] is False:
                raise ConfigError(f"{where} [preprocess] key 'fit': the camera suite needs fitted curves (rates come "
                                  "from differentiating them)")
            c = self.sensors["camera"]
            self.camera = Camera(self.sensors["rate_hz"], c["marker_sigma"] * scale, c["baseline"], c["encoder_step"])
        if self.prep["fit"] is None:
            self.prep["fit"] = self.noisy  # exact signals need no smoothing, and a fit would only bias them

    def _check_memory(self, config: dict, where: str) -> None:
        """Refuse, before simulating, records or Monte Carlo arrays beyond the memory budget."""
        samples = sum(self.sensors["rate_hz"] * t.duration + 2 for t in self.trials)
        n = self.plant.n
        per_sample = 8 * (3 * self.plant.nx + n + measurement_size(n, self.plant.thrusters is not None))  # (record)
        check_memory(2 * samples * per_sample, f"{samples:.3g} record samples of {len(self.trials)} trials",
                     f"{where} [sensors] key 'rate_hz'")
        draws = config.get("monte_carlo", {}).get("draws", 0)
        check_memory(8 * 10 * len(self.methods) * (draws or 0) * 2, f"{draws:.3g} noise draws x 10 parameters",
                     f"{where} [monte_carlo] key 'draws'")

    def _simulate(self, sim: dict) -> list:
        """Every trial on the true robot: ``(trajectory, exact record)`` per trial."""
        progress = Progress(len(self.trials), f"[{self.label}] simulating trials")
        records = []
        for trial in self.trials:
            traj = run_trial(self.plant, trial, self.sensors["rate_hz"], sim["rtol"], sim["atol"])
            records.append((traj, exact_record(traj)))
            progress.step()
        return records

    def _check_planar(self, link: str, where: str) -> None:
        """The planar equations assume every joint turns about U's z axis (the plane's normal) in every trial."""
        u = self.plant.description.body_index(link)
        for trial in self.trials:
            x = self.plant.rest_state(np.asarray(trial.q0))
            R, _ = self.plant.link_poses(x)
            J, _ = self.plant.fixed_base_jacobian(x)
            normal = R[u][:, 2]
            axes = J[3:].T
            off = [self.plant.joint_names[j] for j, a in enumerate(axes)
                   if np.linalg.norm(a) > 0 and np.linalg.norm(np.cross(a, normal)) > 1e-9]
            if off:
                raise ConfigError(f"{where} [identify] key 'parameters': 'planar' needs every joint axis along the "
                                  f"unknown body's z axis; in trial {trial.name!r} {', '.join(off)} are not")

    def _trials(self, config, where) -> list[Trial]:
        defaults = config["trial_defaults"]
        trials = []
        for k, item in enumerate(config["trials"]):
            here = f"{where} [[trials]] #{k + 1} ({item['name']!r})"
            if sum(item[key] is not None for key in ("joint", "joints", "series")) != 1:
                raise ConfigError(f"{here}: give exactly one of 'joint', 'joints' or 'series'")
            series = self._series(item["series"], here) if item["series"] is not None else {}
            joints = [item["joint"]] if item["joint"] is not None else item["joints"] or []
            amplitudes = item["amplitudes"] or [defaults["amplitude"]] * len(joints)
            if len(amplitudes) != len(joints):
                raise ConfigError(f"{here} key 'amplitudes': {len(amplitudes)} values for {len(joints)} joints")
            for joint in joints:
                if joint not in self.plant.joint_names:
                    raise ConfigError(f"{here}: no joint named {joint!r} in {self.plant.name} "
                                      f"(joints: {', '.join(self.plant.joint_names)})")
            q0 = item["q0_deg"] if item["q0_deg"] is not None else defaults["q0_deg"]
            duration = item["duration"] if item["duration"] is not None else defaults["duration"]
            if not duration > 0:
                raise ConfigError(f"{here} key 'duration': a trial needs a positive duration, got {duration}")
            base = item.get("base") or defaults.get("base", "free_floating")
            try:
                check_mode(self.plant, base, f"{here} key 'base'")
            except ModelError as exc:
                raise ConfigError(str(exc)) from None
            driven = [w for w in [*joints, *series] if w in self.plant.actuators.wheels]
            if driven and base != "free_floating":
                raise ConfigError(f"{here}: drives the reaction wheel {driven[0]!r}, which holds the base in {base!r}")
            trials.append(Trial(item["name"], tuple(angles_rad(q0, self.plant, f"{here} key 'q0_deg'")),
                                dict(zip(joints, amplitudes)), duration, series, base))
        names = [t.name for t in trials]
        if len(set(names)) != len(names):
            raise ConfigError(f"{where} [[trials]]: trial names must be unique, got {names}")
        if not trials:
            raise ConfigError(f"{where}: no [[trials]]: the identification needs at least one motion")
        return trials

    def _series(self, table: dict, here: str) -> dict:
        out = {}
        for joint, rates in table.items():
            if joint not in self.plant.joint_names:
                raise ConfigError(f"{here} key 'series': no joint named {joint!r} in {self.plant.name} "
                                  f"(joints: {', '.join(self.plant.joint_names)})")
            ok = isinstance(rates, list) and rates and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                           and math.isfinite(v) for v in rates)
            if not ok:
                raise ConfigError(f"{here} key 'series.{joint}': expected a non-empty list of finite numbers "
                                  f"(rad/s), got {rates!r}")
            out[joint] = tuple(float(v) for v in rates)
        if not out:
            raise ConfigError(f"{here} key 'series': names no joint")
        return out

    # --- sensing ------------------------------------------------------------------------

    def draw(self, seed: int | None, sigma: dict | None = None) -> IdentificationData:
        """The dataset of one noise draw of every trial (``seed`` None: noise-free; ``sigma`` replaces the
        config's noise). Inertial suite: trial ``k``'s exact record with the noise of
        ``np.random.default_rng([seed, k])``. Camera suite: the tracker's fitted curves at the samples (their
        noise model is empty: the fitted errors are not white). Every estimator of a draw reads this same
        dataset: the current draw is kept, so that it is drawn once (read it, do not modify it)."""
        if seed is None and self.camera is None:  # exact records; ``sigma`` only describes the noise
            return self.data if sigma is None else self.data.with_noise(NoiseModel(sigma, self.sensors["quantum"]))
        sigma = self.sensors["sigma"] if sigma is None else sigma
        key = (seed, tuple(sorted(sigma.items())))
        if self._draw != key:
            self._draw, self._drawn = key, self._make_draw(seed, sigma)
        return self._drawn

    def _make_draw(self, seed: int | None, sigma: dict) -> IdentificationData:
        if self.camera is not None:
            records = []
            for k, (traj, _) in enumerate(self.records):
                rng = None if seed is None else np.random.default_rng([seed, k])
                raw = self.camera.observe(traj, rng)
                records.append(self.camera.record(raw, self._camera_samples[k], self._camera_operators[k]))
            return self.data.with_records(records, NoiseModel())
        return self.data.drawn(seed, NoiseModel(sigma, self.sensors["quantum"]))

    def estimate(self, trials: list[int], method: str, seed: int | None, sigma: dict | None = None):
        """The paper's least squares on ``trials`` (indices) of the draw ``seed``."""
        return self.least_squares(self.draw(seed, sigma).subset(trials), trials, method)

    def least_squares(self, data: IdentificationData, trials: list[int], method: str):
        """The paper's least squares on ``data``: a draw's subset of ``trials`` (indices)."""
        return least_squares(self.regressors, data, method, self.sampler.subset(trials), self.parameters, self.rows,
                             self.rank_rtol)

    @property
    def noisy(self) -> bool:
        return self.camera is not None or any(v > 0 for v in self.sensors["sigma"].values()) or \
            any(v > 0 for v in self.sensors["quantum"].values())


# --- reports ------------------------------------------------------------------------------


def _reported(exp: Experiment) -> list[int]:
    """Indices (into PHYSICAL) of the parameters shown in tables."""
    if exp.planar:
        return [PHYSICAL.index(p) for p in ("m", "a1", "a2", "I33")]
    return list(range(10))


def _error_percent(value, truth):
    return 100.0 * (value - truth) / truth if truth != 0 else None


def method_summary(exp: Experiment, estimate) -> dict:
    truth = physical_vector(exp.truth)
    est = physical_vector(estimate.phi)
    fill = dict(zip(PARAMETERS, exp.truth * 0.0))  # parameters not estimated (planar) reported as 0
    errors = {PHYSICAL[k]: _error_percent(est[k], truth[k]) for k in _reported(exp) if truth[k] != 0}
    return {
        "estimate": estimate.as_dict(fill),
        "truth": {"mass": float(truth[0]), "com": truth[1:4].tolist(), "inertia": from_sharp(truth[4:10]).tolist()},
        "error_percent": errors,
        "rank": estimate.rank,
        "parameters": list(estimate.estimated),
        "condition": estimate.condition,
        "determined": estimate.determined,
        "undetermined_combinations": estimate.undetermined,
        "physically_consistent": not estimate.problems,
        "problems": estimate.problems,
        "std_error": estimate.std_error,
        "samples": estimate.samples,
    }


def _paper(config) -> dict | None:
    cmp = config["compare"]
    if cmp["reference"] is None or cmp["table"] is None:
        return None
    data = read_toml(cmp["reference"])
    tables = [k for k, v in data.items() if isinstance(v, dict) and "columns" in v]
    if cmp["table"] not in tables:
        raise ConfigError(f"{config['_source']} [compare] key 'table': {cmp['table']!r} is not a table of "
                          f"{cmp['reference']} (tables: {', '.join(tables)})")
    return data[cmp["table"]]


@dataclass
class IdentificationResult(StudyResult):
    """The paper's Tables 2-4 and anything like them: cumulative solves, one seeded draw, Monte Carlo.

    ``methods.<MC|EM>``: the seeded draw's ``estimate`` and the ``truth`` (mass, com, inertia), the
    ``error_percent``, ``rank``, ``condition``, ``determined`` parameters, ``undetermined_combinations``,
    ``std_error``, ``physically_consistent`` (and ``fit_only_error_percent``: the same estimate from
    noise-free fitted records); ``sequences``: per cumulative step its rank, singular values and
    minimum-norm solution; ``monte_carlo`` and ``error_budget``: statistics per parameter over the
    noise draws (all and one source at a time); ``signal_peaks`` and ``noise_sigma`` compare the noise
    with the signals; ``paper``: the paper's numbers for this table.
    """

    robot: str
    unknown_link: str
    noise_seed: int | None
    signal_peaks: dict
    noise_sigma: dict
    base_mass_kg: float
    base_to_unknown_m: float
    trials: list
    methods: dict
    sequences: list
    monte_carlo: dict | None
    error_budget: dict | None
    paper: dict | None
    reported: list = series()
    truth_vector: np.ndarray = series()
    rank_rtol: float = series(0.0)
    draws: dict = series()
    fit_example: dict | None = series()
    records: dict | None = series()  # trial name -> the seeded draw's Record, when [output] records = true
    joint_names: list = series()


def _sequences(config: dict, exp) -> list[dict]:
    sequences = config["sequences"] or [{"name": "all trials", "trials": exp.names}]
    for seq in sequences:
        missing = [t for t in seq["trials"] if t not in exp.names]
        if not seq["trials"]:
            raise ConfigError(f"{config['_source']} [[sequences]] {seq['name']!r}: key 'trials' is empty")
        if missing:
            raise ConfigError(f"{config['_source']} [[sequences]] {seq['name']!r}: no trials named {missing} "
                              f"(trials: {exp.names})")
    return sequences


def _cumulative(exp, sequences: list[dict], seed) -> list[dict]:
    """Solve after each trial of each sequence, with every trial so far (Table 2)."""
    out = []
    for seq in sequences:
        idx = [exp.names.index(t) for t in seq["trials"]]
        steps = []
        for j in range(1, len(idx) + 1):
            for method in exp.methods:
                e = exp.estimate(idx[:j], method, seed)
                values = physical_vector(e.phi)
                steps.append({"after": seq["trials"][j - 1], "method": method, "rank": e.rank,
                              "condition": e.condition, "determined": e.determined,
                              "undetermined_combinations": e.undetermined,
                              "singular_values": e.singular_values.tolist(),
                              "minimum_norm_solution": dict(zip(PHYSICAL, values.tolist())),
                              "is_estimate": e.full_rank})
        out.append({"name": seq["name"], "trials": seq["trials"], "steps": steps})
    return out


def _single_draw(exp, main: list[int], seed, stem: str) -> dict:
    """The seeded draw with every trial of the first sequence, and what the polynomial fit alone costs."""
    methods = {}
    for m in exp.methods:
        estimate = exp.estimate(main, m, seed)
        methods[m] = method_summary(exp, estimate)
        if estimate.problems:
            say(f"[{stem}] {m}: " + "; ".join(estimate.problems) +
                ("" if estimate.full_rank else
                 f" (undetermined: {', '.join(n for n, d in estimate.determined.items() if not d)}; reported as "
                 "minimum-norm values, not estimates)"))
    if exp.prep["fit"]:
        for m in exp.methods:
            floor = method_summary(exp, exp.estimate(main, m, None))["error_percent"]
            methods[m]["fit_only_error_percent"] = floor
            worst = max(floor, key=lambda k: abs(floor[k]), default=None)
            if worst is not None and abs(floor[worst]) > 1.0:
                say(f"[{stem}] {m}: the polynomial fit alone (degree {exp.prep['degree']}, no noise) errs "
                    f"by {floor[worst]:+.2g} % on {worst}; a higher preprocess.degree lowers this bias")
    return methods


def _statistics(config: dict, exp, main: list[int], stem: str):
    """The Monte Carlo (and its draws) and the error budget, when the sensors are noisy."""
    mc = config["monte_carlo"]
    if mc["draws"] > 0 and not exp.noisy:
        say(f"[{stem}] monte_carlo.draws = {mc['draws']} but the sensors have no noise: no Monte Carlo")
    if not (mc["draws"] > 0 and exp.noisy):
        return None, None, None
    monte_carlo, draws = _monte_carlo(exp, main, mc["draws"], mc["first_seed"], stem)
    budget = None
    if mc["error_budget"] and exp.camera is None:
        budget = _error_budget(exp, main, mc["draws"], mc["first_seed"], stem)
    return monte_carlo, draws, budget


def _geometry(exp, link: str) -> tuple[dict, float, float]:
    """The exact signals' peaks, the base mass and the base-to-unknown-body lever arm (first trial's pose)."""
    peaks = {name: float(max(np.abs(rec.signals[name]).max() for _, rec in exp.records)) for name in MEASUREMENTS}
    _, origins = exp.plant.link_poses(exp.plant.rest_state(np.asarray(exp.trials[0].q0)))
    u = exp.plant.description.body_index(link)
    return peaks, exp.plant.description.bodies[0].inertial.mass, float(np.linalg.norm(origins[u] - origins[0]))


def run(config: dict) -> IdentificationResult:
    stem = Path(config["_source"]).stem
    exp = Experiment(config, label=stem)
    seed = exp.sensors["seed"] if exp.noisy else None
    sequences = _sequences(config, exp)
    seq_summary = _cumulative(exp, sequences, seed)
    main = [exp.names.index(t) for t in sequences[0]["trials"]]
    methods = _single_draw(exp, main, seed, stem)
    monte_carlo, draws, budget = _statistics(config, exp, main, stem)
    peaks, base_mass, lever = _geometry(exp, config["identify"]["link"])
    return IdentificationResult(
        robot=exp.plant.name, unknown_link=config["identify"]["link"], noise_seed=seed, signal_peaks=peaks,
        noise_sigma=exp.sensors["sigma"], base_mass_kg=base_mass, base_to_unknown_m=lever,
        trials=[{"name": t.name, "q0_deg": np.degrees(t.q0).tolist(), "joints": t.amplitudes,
                 "duration_s": t.duration} for t in exp.trials],
        methods=methods, sequences=seq_summary, monte_carlo=monte_carlo, error_budget=budget, paper=_paper(config),
        reported=[PHYSICAL[k] for k in _reported(exp)], truth_vector=physical_vector(exp.truth),
        rank_rtol=exp.rank_rtol, draws=draws, fit_example=fit_example(exp) if exp.noisy else None,
        records=_records(config, exp, seed), joint_names=list(exp.plant.joint_names))


def _records(config: dict, exp, seed) -> dict | None:
    """The seeded draw's records by trial name, when ``[output] records`` asks for them."""
    if not config.get("output", {}).get("records"):
        return None
    if exp.camera is not None:
        raise ConfigError(f"{config['_source']} [output] key 'records': the camera suite's records are fitted "
                          "samples, not logs; use the inertial suite")
    return dict(zip(exp.names, exp.draw(seed).records))


def fit_example(exp) -> dict:
    """One record, noisy, fitted and exact: what the preprocessing does (the trial with the largest base
    velocity; the inertial suite's base velocity x and angular velocity y, or the camera's yaw and x)."""
    k = int(np.argmax([np.abs(rec.signals["v_B"]).max() for _, rec in exp.records]))
    traj, rec = exp.records[k]
    rng = np.random.default_rng([exp.sensors["seed"], k])
    if exp.camera is not None:
        raw = exp.camera.observe(traj, rng)
        shown = [(raw["yaw"], np.unwrap(2 * np.arctan2(traj.quat_B[:, 2], traj.quat_B[:, 3])), "base yaw [rad]"),
                 (raw["xy"][:, 0], traj.r_B[:, 0], "base x [m]")]
    else:
        noisy = add_noise(rec, exp.sensors["sigma"], rng, exp.sensors["quantum"])
        shown = [(noisy.signals["v_B"][:, 0], rec.signals["v_B"][:, 0], "base velocity x (base frame) [m/s]"),
                 (noisy.signals["w_B"][:, 1], rec.signals["w_B"][:, 1], "base angular velocity y [rad/s]")]
    t, degree = traj.t, exp.prep["degree"]
    dense = np.linspace(t[0], t[-1], 300)
    ts = interior_samples(t[0], t[-1], exp.prep["samples_per_trial"])
    panels = []
    for measured, exact, label in shown:
        fitted = exp.prep["fit"]
        panels.append({"measured": measured, "exact": exact, "label": label,
                       "fit": fit_operator(t, degree, dense) @ measured if fitted else None,
                       "samples": fit_operator(t, degree, ts) @ measured if fitted else None})
    return {"t": t, "dense": dense, "sample_times": ts, "degree": degree, "trial": exp.names[k], "panels": panels}


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Headline numbers for sweeps and comparisons: per parameter (panel) and method (line), the
    Monte Carlo RMS error % when there is one, else the single estimate's |error| %; and the rank."""
    out = {}
    mc = summary.get("monte_carlo")
    for method, block in summary["methods"].items():
        out[("rank", method)] = float(block["rank"])
        if mc:
            for name, stats in mc["methods"][method]["parameters"].items():
                if stats["rms_error_percent"] is not None:
                    out[(f"{name}: RMS error % ({mc['draws']} draws)", method)] = stats["rms_error_percent"]
        else:
            for name, err in block["error_percent"].items():
                out[(f"{name}: |error| %", method)] = abs(err)
    return out


def _draws(exp, trials, seeds, progress, sigma=None) -> tuple[dict, dict]:
    """Physical estimates (draws x 10) per method over the noise seeds, and the count of
    physically inconsistent ones."""
    values = {m: [] for m in exp.methods}
    inconsistent = {m: 0 for m in exp.methods}
    for seed in seeds:
        for m in exp.methods:
            e = exp.estimate(trials, m, seed, sigma)
            values[m].append(physical_vector(e.phi))
            inconsistent[m] += bool(e.problems)
        progress.step()
    return {m: np.array(v) for m, v in values.items()}, inconsistent


def _rms_percent(err: np.ndarray, truth: float) -> float:
    return float(100 * np.sqrt(np.mean(err**2)) / abs(truth))


def _monte_carlo(exp, trials, draws, first_seed, label):
    progress = Progress(draws, f"[{label}] Monte Carlo")
    arrays, inconsistent = _draws(exp, trials, range(first_seed, first_seed + draws), progress)
    truth = physical_vector(exp.truth)
    summary = {"draws": draws, "first_seed": first_seed, "methods": {}}
    for m, v in arrays.items():
        stats = {}
        for k in _reported(exp):
            col = v[:, k]
            err = col - truth[k]
            stats[PHYSICAL[k]] = {
                "truth": truth[k], "mean": float(np.mean(col)), "std": float(np.std(col, ddof=1)),
                "rms_error": float(np.sqrt(np.mean(err**2))),
                "rms_error_percent": _rms_percent(err, truth[k]) if truth[k] else None,
                "median_abs_error_percent": float(100 * np.median(np.abs(err)) / abs(truth[k])) if truth[k] else None,
                "median_error_percent": float(100 * np.median(err) / abs(truth[k])) if truth[k] else None,
                "p90_abs_error_percent": float(100 * np.percentile(np.abs(err), 90) / abs(truth[k])) if truth[k] else None,
                "bias_percent": float(100 * np.mean(err) / abs(truth[k])) if truth[k] else None,
            }
        summary["methods"][m] = {"parameters": stats, "physically_inconsistent_draws": inconsistent[m]}
    return summary, arrays


def _error_budget(exp, trials, draws, first_seed, label):
    """RMS error % of each parameter with one noise source at a time (same seeds)."""
    sources = [s for s, v in exp.sensors["sigma"].items() if v > 0]
    budget_draws = max(20, draws // 4)
    progress = Progress(1 + len(sources) * budget_draws, f"[{label}] error budget")
    truth = physical_vector(exp.truth)
    result = {"draws": budget_draws, "sources": {}}
    for source in [None, *sources]:  # None: no noise at all, what the fit alone costs
        sigma = {k: (v if k == source else 0.0) for k, v in exp.sensors["sigma"].items()}
        seeds = range(first_seed, first_seed + (budget_draws if source else 1))
        arrays, _ = _draws(exp, trials, seeds, progress, sigma)
        per_method = {m: {PHYSICAL[k]: _rms_percent(v[:, k] - truth[k], truth[k])
                          for k in _reported(exp) if truth[k] != 0} for m, v in arrays.items()}
        result["sources"][source or "none"] = {"sigma": exp.sensors["sigma"][source] if source else 0.0,
                                                "rms_error_percent": per_method}
    return result
