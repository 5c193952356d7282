"""Study ``excitation``: design the identification motions, and show what they buy.

The config is an identification config whose ``[[trials]]`` are the reference
(the paper's six one-joint trials), plus ``[design]``. The run

1. computes the Cramér-Rao bound of the reference trials (MC and EM data);
2. designs ``design.trials`` all-joint trials of ``design.duration`` s within
   the joint angle, rate and acceleration limits (CasADi and IPOPT, see
   :mod:`framework.identification.excitation`), simulates them on the true robot
   and computes their bound on every record instant;
3. shows how the bound falls with motion time (the designed trials one after
   another, the reference ones repeated) and how long each takes to reach
   ``design.target_percent`` on every parameter;
4. checks by Monte Carlo that maximum likelihood reaches the designed bound,
   and writes the seeded draw's physically consistent estimate to
   ``summary.json`` (``methods.<MC|EM>.estimate``, what a ``fig5`` config reads)
   and as a URDF with the identified payload in place (``identified_<data>.urdf``);
5. writes the designed trials as ``designed_trials.toml`` (``[[trials]]`` tables
   any identification config can use).
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..budget import check_memory
from ..config import Key, dump_toml
from ..errors import ConfigError
from ..identification import excitation as ex
from ..identification import likelihood as lk
from ..identification.regressors import measurement_size
from ..inertia import error_scales, is_physical, relative_error
from ..progress import Progress, say
from ..inertia import PHI_NAMES, from_sharp
from . import estimators as es
from . import identification as ident
from ..setups.robots import inertia_matrix
from .result import StudyResult, series

DESCRIPTION = "optimal excitation: designed trials against the paper's, bound and Monte Carlo"

SCHEMA = {
    **es.identification_schema({"compare": None, "sequences": None, "monte_carlo": ("error_budget",),
                                "sensors": ("quantum",)}),
    "design": {
        "trials": Key("int", 4, doc="designed trials", minimum=1),
        "duration": Key("float", 15.0, unit="s", doc="length of each designed trial", minimum=0.1),
        "harmonics": Key("int", 12, doc="sine terms per joint and trial", minimum=1),
        "criterion": Key("str", "D", choices=ex.CRITERIA, doc="D: max log det F; A: min mean relative variance"),
        "data": Key("str", "EM", choices=("MC", "EM"), doc="the sensors the design is for"),
        "seed": Key("int", 0, doc="seed of the random feasible start", minimum=0),
        "max_iter": Key("int", 120, doc="IPOPT iterations", minimum=1),
        "target_percent": Key("float", 5.0, unit="%", doc="accuracy asked of every parameter", minimum=0.0),
        "limits": {
            "angle": Key("float", 1.0, unit="rad", doc="|joint angle| limit (studies/excitation.toml: our reconstructed trials' peak)",
                         minimum=0.0),
            "rate": Key("float", 1.0, unit="rad/s", doc="|joint rate| limit (the paper's peak)", minimum=0.0),
            "acceleration": Key("float", 2.0, unit="rad/s^2", doc="|joint acceleration| limit (the paper's peak)",
                                minimum=0.0),
            "torque": Key("floats", None, unit="N m", doc="|joint torque| limits, one per joint or one for all "
                          "(default: none; the study reports the torques its trials need)", minimum=0.0),
        },
        "prior": {
            "mass": Key("float", None, unit="kg", doc="the parameters the design assumes (default: the true payload)"),
            "com": Key("floats", None, length=3, unit="m", doc="mass centre of the prior"),
            "inertia": Key("floats", None, unit="kg m^2", doc="inertia of the prior: 3, 6 or 9 values"),
        },
    },
    "estimators": {
        "use": Key("strs", ["ml", "ml_physical"], doc="estimators of the Monte Carlo on the designed trials"),
        "nodes": Key("int", 40, doc="interpolation nodes per reference trial", minimum=8),
        "nodes_designed": Key("int", 160, doc="interpolation nodes per designed trial", minimum=8),
    },
}


def _prior(cfg: dict, truth: np.ndarray, where: str) -> tuple[np.ndarray, str]:
    given = [cfg[k] is not None for k in ("mass", "com", "inertia")]
    if not any(given):
        return truth, "the true payload"
    if not all(given):
        raise ConfigError(f"{where} [design.prior]: give mass, com and inertia together")
    return lk.theta_of(cfg["mass"], cfg["com"], inertia_matrix(cfg["inertia"], f"{where} [design.prior]")), "config"


@dataclass
class ExcitationResult(StudyResult):
    """Designed trials against the reference ones: the bound, the time to a target, and ML on them.

    ``design``: the criterion, data, IPOPT status and iterations, objective, peaks and the
    limits (kept or not on the simulated motion), torque peaks; ``bound.reference`` / ``.designed``:
    percent of scale per parameter and data kind; ``worst_bound_percent``; ``bound_after_each_trial``;
    ``time_to_target``: seconds of motion, repeated, for the worst bound to reach ``target_percent``;
    ``monte_carlo``: ML on the designed trials; ``methods.<data>``: the seeded estimate, whether it is
    physical, its errors, and the URDF file written with it. The series feed the figures and
    ``designed_trials.toml``.
    """

    robot: str
    unknown_link: str
    truth: dict
    scale: dict
    noise_sigma: dict
    prior: str
    design: dict
    model_agreement: dict
    reference_seconds: float
    designed_seconds: float
    bound: dict
    worst_bound_percent: dict
    bound_after_each_trial: dict
    time_to_target: dict
    target_percent: float
    monte_carlo: dict
    draws: int
    methods: dict
    trials_toml: str = series("")
    urdf_source: str = series("")
    link: str = series("")
    estimates_theta: dict = series()
    seed: int = series(0)
    designed_records: list = series()
    trial_names: list = series()
    joint_names: list = series()
    limits: object = series()
    designed_determined: dict = series()


def _check(config: dict):
    where = config["_source"]
    if not {"ml", "ml_physical"} & set(config["estimators"]["use"]):
        raise ConfigError(f"{where} [estimators] key 'use': the excitation study needs 'ml' or 'ml_physical' "
                          f"(its estimate comes from maximum likelihood), got {config['estimators']['use']}")


def _check_size(d: dict, reference, where: str) -> None:
    """Refuse, before designing, a design or designed records beyond the memory budget: the limit rows (``8 L``
    checks per trial, three limits per joint, ``L`` coefficients each), the Gauss points' information terms and
    the designed trials' records."""
    n, L, K = reference.plant.n, d["harmonics"], d["trials"]
    rows, points = 3 * n * max(50, 8 * L) * K, max(40, 7 * L + 10) * K
    check_memory(8.0 * (4 * rows * L + 30 * points * n * L), f"a design of {K} trials x {n} joints x {L} harmonics "
                 f"({rows:.3g} limit rows)", f"{where} [design] key 'harmonics'")
    samples = K * (d["duration"] * reference.sensors["rate_hz"] + 2)
    per_sample = 8 * (3 * reference.plant.nx + n + measurement_size(n))
    check_memory(2.0 * samples * per_sample, f"{samples:.3g} samples of the designed trials", f"{where} [design] "
                 "key 'duration'")


def _limits(d: dict, n: int, where: str) -> ex.Limits:
    torque = d["limits"]["torque"]
    if torque is not None and len(torque) not in (1, n):
        raise ConfigError(f"{where} [design.limits] key 'torque': give one value or {n}, got {len(torque)}")
    return ex.Limits(d["limits"]["angle"], d["limits"]["rate"], d["limits"]["acceleration"],
                     None if torque is None else tuple(torque))


def _design(config: dict, ref, reference, prior, limits, stem: str):
    """IPOPT's design of the trials, checked on the simulated motion; returns it and its experiment."""
    where, d = config["_source"], config["design"]
    say(f"[{stem}] designing {d['trials']} trials of {d['duration']:g} s ({d['criterion']}-optimal for the "
        f"{d['data']} data, {d['harmonics']} harmonics, at most {d['max_iter']} IPOPT iterations)")
    design = ex.design(ref.model, prior, reference.sensors["sigma"], lk.DATA[d["data"]], d["trials"], d["duration"],
                       d["harmonics"], limits, reference.sensors["rate_hz"], d["criterion"], d["seed"],
                       max_iter=d["max_iter"])
    if design.status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded"):
        raise ConfigError(f"{where} [design]: IPOPT failed ({design.status}); try another seed or fewer harmonics")
    say(f"[{stem}] design: {design.status} after {design.iterations} iterations; peaks {design.peaks}")
    designed = designed_experiment(config, design.trials, stem)
    kept = _limits_kept(designed, limits)
    if not all(kept.values()):
        over = ", ".join(k for k, v in kept.items() if not v)
        if design.status == "Maximum_Iterations_Exceeded":
            raise ConfigError(f"{where} [design]: after {design.iterations} IPOPT iterations the motion still "
                              f"exceeds its {over} limit; raise design.max_iter")
        say(f"[{stem}] warning: the simulated designed motion exceeds its {over} limit (see summary.json)")
    return design, designed, kept


def _growth(des, methods, n_trials: int) -> dict:
    """The worst bound after each designed trial, cumulatively."""
    return {m: [_worst(des.bound(m, grids=des.grids[:j])) for j in range(1, n_trials + 1)] for m in methods}


def _reach(ref_bounds, growth, time_ref: float, total: float, target: float) -> dict:
    """Seconds of motion for the worst bound to reach ``target``: the bound falls as 1 / sqrt(time) when a
    set of trials is repeated."""
    reach = {}
    for m, worst in growth.items():
        worst_ref, worst_des = _worst(ref_bounds[m]), worst[-1]
        reach[m] = {"reference_seconds": time_ref * (worst_ref / target) ** 2 if np.isfinite(worst_ref) else None,
                    "designed_seconds": total * (worst_des / target) ** 2 if np.isfinite(worst_des) else None}
    return reach


def _seeded_estimates(des, methods, truth, seed: int, bounds: dict) -> tuple[dict, dict]:
    """The seeded draw's physically consistent estimate per data kind (θ), and its summary (``determined``: of the
    designed trials' bound against the noise, :func:`~framework.identification.likelihood.against_noise`)."""
    thetas, estimates = {}, {}
    for m in methods:
        theta = des.run(m, seed)["ml_physical" if "ml_physical" in des.names else "ml"]
        thetas[m] = theta
        rank, determined, _ = lk.against_noise(bounds[m], theta)
        estimates[m] = {"estimate": {"mass": float(theta[0]), "com": theta[1:4].tolist(),
                                     "inertia": from_sharp(theta[4:]).tolist()},
                        "rank": rank, "determined": dict(zip(PHI_NAMES, determined.values())),
                        "physically_consistent": bool(is_physical(theta)),
                        "error_percent": dict(zip(lk.THETA, relative_error(theta, truth).tolist()))}
        if is_physical(theta):
            estimates[m]["urdf"] = f"identified_{m}.urdf"
    return thetas, estimates


def _monte_carlo(config: dict, des, des_bounds, methods, truth, stem: str) -> dict:
    draws, first = config["monte_carlo"]["draws"], config["monte_carlo"]["first_seed"]
    results = {}
    if draws > 1:
        progress = Progress(draws * len(methods), f"[{stem}] Monte Carlo on the designed trials")
        arrays = es.monte_carlo(des, range(first, first + draws), methods, progress)
        for m in methods:
            results[m] = {n: es.statistics(v, truth, des_bounds[m]) for n, v in arrays[m].items()}
    return results


def run(config: dict) -> ExcitationResult:
    stem = Path(config["_source"]).stem
    where, d = config["_source"], config["design"]
    _check(config)
    reference = ident.Experiment(ident.experiment_spec(config), label=stem)
    if not reference.noisy:
        raise ConfigError(f"{where} [sensors.sigma]: a design needs the sensors' noise")
    _check_size(d, reference, where)
    ref = es.Estimators(reference, list(range(len(reference.trials))), ["ml"], config["estimators"]["nodes"])
    truth, methods = ref.truth, reference.methods
    ref_bounds = {m: ref.bound(m) for m in methods}
    prior, prior_text = _prior(d["prior"], truth, where)
    limits = _limits(d, reference.plant.n, where)
    design, designed, kept = _design(config, ref, reference, prior, limits, stem)
    des = es.Estimators(designed, list(range(len(design.trials))), config["estimators"]["use"],
                        config["estimators"]["nodes_designed"])
    des_bounds = {m: des.bound(m) for m in methods}
    time_ref, total = sum(t.duration for t in reference.trials), len(design.trials) * d["duration"]
    growth = _growth(des, methods, len(design.trials))
    results = _monte_carlo(config, des, des_bounds, methods, truth, stem)
    seed = reference.sensors["seed"]
    thetas, estimates = _seeded_estimates(des, methods, truth, seed, des_bounds)
    percent = lambda bounds: {m: dict(zip(lk.THETA, b.percent.tolist())) for m, b in bounds.items()}  # noqa: E731
    return ExcitationResult(
        robot=reference.plant.name, unknown_link=config["identify"]["link"],
        truth=dict(zip(lk.THETA, truth.tolist())), scale=dict(zip(lk.THETA, error_scales(truth).tolist())),
        noise_sigma=reference.sensors["sigma"], prior=prior_text,
        design={"criterion": design.criterion, "data": d["data"], "status": design.status, "limits_kept": kept,
                "iterations": design.iterations, "objective": design.objective, "peaks": design.peaks,
                "shrunk_by": design.shrunk, "limits": d["limits"], "trials": len(design.trials),
                "duration_s": d["duration"], "torque_peaks": _torque_peaks(designed),
                "reference_torque_peaks": _torque_peaks(reference)},
        model_agreement={"reference": ref.agreement, "designed": des.agreement},
        reference_seconds=time_ref, designed_seconds=total,
        bound={"reference": percent(ref_bounds), "designed": percent(des_bounds)},
        worst_bound_percent={m: {"reference": _worst(ref_bounds[m]), "designed": _worst(des_bounds[m])}
                             for m in methods},
        bound_after_each_trial=growth, time_to_target=_reach(ref_bounds, growth, time_ref, total, d["target_percent"]),
        target_percent=d["target_percent"], monte_carlo=results, draws=config["monte_carlo"]["draws"],
        methods=estimates, trials_toml=_trials_toml(design.trials), urdf_source=config["robot"]["urdf"],
        link=config["identify"]["link"], estimates_theta=thetas, seed=seed,
        designed_records=[traj for traj, _ in designed.records], trial_names=[t.name for t in design.trials],
        joint_names=list(designed.plant.joint_names), limits=limits,
        designed_determined={m: b.determined for m, b in des_bounds.items()})


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    out = {}
    for m, block in summary["worst_bound_percent"].items():
        out[("worst bound %", f"{m} reference")] = block["reference"]
        out[("worst bound %", f"{m} designed")] = block["designed"]
    return out


def _worst(bound) -> float:
    """The worst parameter's bound in percent: infinite when the data leave a parameter undetermined."""
    return float(np.max(bound.percent)) if np.all(np.isfinite(bound.percent)) else float("inf")


def _limits_kept(exp, limits: ex.Limits, slack: float = 1e-3) -> dict[str, bool]:
    """Whether the simulated trials keep every limit (to ``slack``, relative)."""
    peak = {name: max(float(np.abs(getattr(traj, attr)).max()) for traj, _ in exp.records)
            for name, attr in (("angle", "q"), ("rate", "qd"), ("acceleration", "qdd"))}
    kept = {name: peak[name] <= getattr(limits, name) * (1 + slack) for name in peak}
    if limits.torque is not None:
        torque = np.broadcast_to(np.asarray(limits.torque, dtype=float), (exp.plant.n,))
        kept["torque"] = bool(np.all(np.array(_torque_peaks(exp)) <= torque * (1 + slack)))
    return kept


def _torque_peaks(exp) -> list[float]:
    """Largest |torque| per joint over the trials (what the motion asks of the actuators)."""
    return np.max([np.abs(traj.tau).max(axis=0) for traj, _ in exp.records], axis=0).tolist()


def designed_experiment(config: dict, trials, stem: str) -> ident.Experiment:
    """The experiment of the designed ``trials`` as a config that reads ``designed_trials.toml`` has them (``q0``
    through its degrees): so their records are the same bits as a before/after study's, which then reads this
    study's identifications of them from the memo (:meth:`~framework.studies.estimators.Estimators.fingerprint`)."""
    where = config["_source"]
    read = ident.checked_trials(tomllib.loads(_trials_toml(trials)), where, Path(where).parent)
    return ident.Experiment(ident.experiment_spec({**config, "trials": read}), label=stem)


def _trials_toml(trials) -> str:
    items = [{"name": t.name, "q0_deg": np.degrees(t.q0).tolist(), "duration": t.duration,
              "series": {j: list(c) for j, c in t.series.items()}} for t in trials]
    return ("# Trials designed by the `excitation` study: paste into an identification config.\n"
            "# series: joint -> rate coefficients c_l of sum_l c_l sin(l pi t / duration) [rad/s]\n"
            + dump_toml({"trials": items}))
