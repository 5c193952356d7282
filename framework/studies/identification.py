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

from ..config import Key, check, read_toml
from ..errors import ConfigError
from ..holds import MODES
from ..identification import PARAMETERS, add_noise, fit_operator, interior_samples
from ..identification.regressors import MEASUREMENTS
from ..inertia import PARAMETER_NAMES as PHYSICAL  # the table columns: the mass, not its inverse
from ..inertia import error_scales, relative_error
from ..inertia import from_sharp
from ..progress import Progress, say
from ..setups.identification import Experiment
from .common import ROBOT, study_spec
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
    "limits": {
        "check": Key("str", "refuse", choices=("refuse", "ignore"), doc="trials (designed ones too) that would "
                     "leave a joint's position or velocity limit of the robot file (<limit lower upper velocity>): "
                     "refuse them, naming the joint, the limit and the trial's peak, or ignore the limits"),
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


def checked_trials(data: dict, where: str, base: Path) -> list[dict]:
    """The ``[[trials]]`` of a TOML table (e.g. the excitation study's ``designed_trials.toml``), checked as an
    identification config's trials (``where``: what to name in a refusal; ``base``: its folder)."""
    return check({"trials": data.get("trials")}, {"trials": SCHEMA["trials"]}, where, base)["trials"]


def experiment_spec(config: dict):
    """The identification spec of a checked config (of this kind, or of one that identifies alike: its keys of
    :data:`SCHEMA`; a key its schema dropped reads as none), what :class:`Experiment` takes."""
    return study_spec(SCHEMA, config, "Identification")


def physical_vector(phi: np.ndarray) -> np.ndarray:
    """φ -> (m, a1..3, I#): the mass instead of its inverse (infinite when 1/m = 0)."""
    out = np.array(phi, dtype=float)
    out[0] = np.inf if phi[0] == 0 else 1.0 / phi[0]
    return out


# --- reports ------------------------------------------------------------------------------


def _reported(exp: Experiment) -> list[int]:
    """Indices (into PHYSICAL) of the parameters shown in tables."""
    if exp.planar:
        return [PHYSICAL.index(p) for p in ("m", "a1", "a2", "I33")]
    return list(range(10))


def method_summary(exp: Experiment, estimate) -> dict:
    truth = physical_vector(exp.truth)
    est = physical_vector(estimate.phi)
    fill = dict(zip(PARAMETERS, exp.truth * 0.0))  # parameters not estimated (planar) reported as 0
    with np.errstate(invalid="ignore"):
        relative = relative_error(est, truth)  # the one relative error (inertia.relative_error)
    errors = {PHYSICAL[k]: float(relative[k]) for k in _reported(exp) if truth[k] != 0}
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
                e = exp.estimate(idx[:j], method, seed, against_noise=seed is not None)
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
        estimate = exp.estimate(main, m, seed, against_noise=seed is not None)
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
    exp = Experiment(experiment_spec(config), label=stem)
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


def _rms_percent(err: np.ndarray, scale: float) -> float:
    """The RMS of ``err`` in percent of ``scale`` (a parameter's :func:`~framework.inertia.error_scales`)."""
    return float(100 * np.sqrt(np.mean(err**2)) / scale)


def _monte_carlo(exp, trials, draws, first_seed, label):
    progress = Progress(draws, f"[{label}] Monte Carlo")
    arrays, inconsistent = _draws(exp, trials, range(first_seed, first_seed + draws), progress)
    truth = physical_vector(exp.truth)
    scale = error_scales(truth)
    summary = {"draws": draws, "first_seed": first_seed, "methods": {}}
    for m, v in arrays.items():
        stats = {}
        for k in _reported(exp):
            col = v[:, k]
            err = col - truth[k]
            stats[PHYSICAL[k]] = {
                "truth": truth[k], "mean": float(np.mean(col)), "std": float(np.std(col, ddof=1)),
                "rms_error": float(np.sqrt(np.mean(err**2))),
                "rms_error_percent": _rms_percent(err, scale[k]) if truth[k] else None,
                "median_abs_error_percent": float(100 * np.median(np.abs(err)) / scale[k]) if truth[k] else None,
                "median_error_percent": float(100 * np.median(err) / scale[k]) if truth[k] else None,
                "p90_abs_error_percent": float(100 * np.percentile(np.abs(err), 90) / scale[k]) if truth[k] else None,
                "bias_percent": float(100 * np.mean(err) / scale[k]) if truth[k] else None,
            }
        summary["methods"][m] = {"parameters": stats, "physically_inconsistent_draws": inconsistent[m]}
    return summary, arrays


def _error_budget(exp, trials, draws, first_seed, label):
    """RMS error % of each parameter with one noise source at a time (same seeds)."""
    sources = [s for s, v in exp.sensors["sigma"].items() if v > 0]
    budget_draws = max(20, draws // 4)
    progress = Progress(1 + len(sources) * budget_draws, f"[{label}] error budget")
    truth = physical_vector(exp.truth)
    scale = error_scales(truth)
    result = {"draws": budget_draws, "sources": {}}
    for source in [None, *sources]:  # None: no noise at all, what the fit alone costs
        sigma = {k: (v if k == source else 0.0) for k, v in exp.sensors["sigma"].items()}
        seeds = range(first_seed, first_seed + (budget_draws if source else 1))
        arrays, _ = _draws(exp, trials, seeds, progress, sigma)
        per_method = {m: {PHYSICAL[k]: _rms_percent(v[:, k] - truth[k], scale[k])
                          for k in _reported(exp) if truth[k] != 0} for m, v in arrays.items()}
        result["sources"][source or "none"] = {"sigma": exp.sensors["sigma"][source] if source else 0.0,
                                                "rms_error_percent": per_method}
    return result
