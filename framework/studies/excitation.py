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

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..config import Key, dump_toml
from ..errors import ConfigError
from ..identification import excitation as ex
from ..identification import likelihood as lk
from ..inertia import is_physical
from ..output import Table
from ..progress import Progress, say
from ..inertia import from_sharp
from ..urdf import Inertial, write_inertial
from . import estimators as es
from . import identification as ident
from .common import inertia_matrix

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
        "seed": Key("int", 0, doc="seed of the random feasible start"),
        "max_iter": Key("int", 300, doc="IPOPT iterations", minimum=1),
        "target_percent": Key("float", 5.0, unit="%", doc="accuracy asked of every parameter", minimum=0.0),
        "limits": {
            "angle": Key("float", 1.0, unit="rad", doc="|joint angle| limit (the paper's trials reach 1 rad)",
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
        "nodes": Key("int", 40, doc="Chebyshev nodes per reference trial", minimum=8),
        "nodes_designed": Key("int", 160, doc="Chebyshev nodes per designed trial", minimum=8),
    },
}


def _prior(cfg: dict, truth: np.ndarray, where: str) -> tuple[np.ndarray, str]:
    given = [cfg[k] is not None for k in ("mass", "com", "inertia")]
    if not any(given):
        return truth, "the true payload"
    if not all(given):
        raise ConfigError(f"{where} [design.prior]: give mass, com and inertia together")
    return lk.theta_of(cfg["mass"], cfg["com"], inertia_matrix(cfg["inertia"], f"{where} [design.prior]")), "config"


def run(config: dict, out) -> dict:
    stem = Path(config["_source"]).stem
    where, d = config["_source"], config["design"]
    if not {"ml", "ml_physical"} & set(config["estimators"]["use"]):
        raise ConfigError(f"{where} [estimators] key 'use': the excitation study needs 'ml' or 'ml_physical' "
                          f"(its estimate comes from maximum likelihood), got {config['estimators']['use']}")
    reference = ident.Experiment(config, label=stem)
    if not reference.noisy:
        raise ConfigError(f"{where} [sensors.sigma]: a design needs the sensors' noise")
    sigma = reference.sensors["sigma"]
    ref = es.Estimators(reference, list(range(len(reference.trials))), ["ml"], config["estimators"]["nodes"])
    truth = ref.truth
    methods = reference.methods
    ref_bounds = {m: ref.bound(m) for m in methods}

    prior, prior_text = _prior(d["prior"], truth, where)
    torque = d["limits"]["torque"]
    if torque is not None and len(torque) not in (1, reference.plant.n):
        raise ConfigError(f"{where} [design.limits] key 'torque': give one value or {reference.plant.n}, "
                          f"got {len(torque)}")
    limits = ex.Limits(d["limits"]["angle"], d["limits"]["rate"], d["limits"]["acceleration"],
                       None if torque is None else tuple(torque))
    say(f"[{stem}] designing {d['trials']} trials of {d['duration']:g} s ({d['criterion']}-optimal for the "
        f"{d['data']} data, {d['harmonics']} harmonics, at most {d['max_iter']} IPOPT iterations)")
    design = ex.design(ref.model, prior, sigma, lk.DATA[d["data"]], d["trials"], d["duration"], d["harmonics"], limits,
                       reference.sensors["rate_hz"], d["criterion"], d["seed"], max_iter=d["max_iter"])
    if design.status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Maximum_Iterations_Exceeded"):
        raise ConfigError(f"{where} [design]: IPOPT failed ({design.status}); try another seed or fewer harmonics")
    say(f"[{stem}] design: {design.status} after {design.iterations} iterations; peaks {design.peaks}")
    designed = ident.Experiment(config, trials=design.trials, label=stem)
    kept = _limits_kept(designed, limits)
    if not all(kept.values()):
        over = ", ".join(k for k, v in kept.items() if not v)
        if design.status == "Maximum_Iterations_Exceeded":
            raise ConfigError(f"{where} [design]: after {design.iterations} IPOPT iterations the motion still "
                              f"exceeds its {over} limit; raise design.max_iter")
        say(f"[{stem}] warning: the simulated designed motion exceeds its {over} limit (see summary.json)")
    des = es.Estimators(designed, list(range(len(design.trials))), config["estimators"]["use"],
                        config["estimators"]["nodes_designed"])
    des_bounds = {m: des.bound(m) for m in methods}

    # the bound against motion time: designed trials cumulatively, the reference repeated
    time_ref = sum(t.duration for t in reference.trials)
    growth = {m: [] for m in methods}
    for m in methods:
        for j in range(1, len(design.trials) + 1):
            growth[m].append(_worst(des.bound(m, grids=des.grids[:j])))
    target = d["target_percent"]
    reach = {}
    for m in methods:
        worst_ref = _worst(ref_bounds[m])
        worst_des = growth[m][-1]
        total = len(design.trials) * d["duration"]
        reach[m] = {  # the bound falls as 1 / sqrt(time) when a set of trials is repeated
            "reference_seconds": time_ref * (worst_ref / target) ** 2 if np.isfinite(worst_ref) else None,
            "designed_seconds": total * (worst_des / target) ** 2 if np.isfinite(worst_des) else None,
        }

    # Monte Carlo on the designed trials
    mc = config["monte_carlo"]
    draws, first = mc["draws"], mc["first_seed"]
    results = {}
    if draws > 1:
        progress = Progress(draws * len(methods), f"[{stem}] Monte Carlo on the designed trials")
        for m in methods:
            arrays = es.monte_carlo(des, range(first, first + draws), m, progress)
            results[m] = {n: es.statistics(v, truth, des_bounds[m]) for n, v in arrays.items()}

    # the seeded draw: the physically consistent estimate, for controllers and as a URDF
    seed = reference.sensors["seed"]
    estimates = {}
    for m in methods:
        theta = des.run(m, seed)["ml_physical" if "ml_physical" in des.names else "ml"]
        estimate = {"mass": float(theta[0]), "com": theta[1:4].tolist(), "inertia": from_sharp(theta[4:]).tolist()}
        scale = lk.scales(truth)
        estimates[m] = {"estimate": estimate, "physically_consistent": bool(is_physical(theta)),
                        "error_percent": dict(zip(lk.THETA, (100 * (theta - truth) / scale).tolist()))}
        if is_physical(theta):
            urdf = write_inertial(config["robot"]["urdf"], config["identify"]["link"],
                                  Inertial(theta[0], theta[1:4], from_sharp(theta[4:])),
                                  out.path(f"identified_{m}.urdf"),
                                  note=f"by maximum likelihood from the {m} data of the designed trials, seed {seed}")
            estimates[m]["urdf"] = urdf.name

    out.text(_trials_toml(design.trials), "designed_trials.toml")
    out.table(_bound_table(ref_bounds, des_bounds), "bound")
    out.table(_reach_table(growth, d["duration"], ref_bounds, time_ref, reach, target), "motion_time")
    if results:
        out.table(es._mc_table(results, des_bounds, draws), "monte_carlo")
    _plot_design(designed, design, limits, out)
    _plot_bounds(ref_bounds, des_bounds, growth, d["duration"], time_ref, target, out)
    return {
        "robot": reference.plant.name, "unknown_link": config["identify"]["link"],
        "truth": dict(zip(lk.THETA, truth.tolist())), "scale": dict(zip(lk.THETA, lk.scales(truth).tolist())),
        "noise_sigma": sigma, "prior": prior_text,
        "design": {"criterion": design.criterion, "data": d["data"], "status": design.status, "limits_kept": kept,
                   "iterations": design.iterations, "objective": design.objective, "peaks": design.peaks,
                   "shrunk_by": design.shrunk,
                   "limits": d["limits"], "trials": len(design.trials), "duration_s": d["duration"],
                   "torque_peaks": _torque_peaks(designed), "reference_torque_peaks": _torque_peaks(reference)},
        "model_agreement": {"reference": ref.agreement, "designed": des.agreement},
        "reference_seconds": time_ref, "designed_seconds": len(design.trials) * d["duration"],
        "bound": {"reference": {m: dict(zip(lk.THETA, b.percent.tolist())) for m, b in ref_bounds.items()},
                  "designed": {m: dict(zip(lk.THETA, b.percent.tolist())) for m, b in des_bounds.items()}},
        "worst_bound_percent": {m: {"reference": _worst(ref_bounds[m]), "designed": _worst(des_bounds[m])}
                                for m in methods},
        "bound_after_each_trial": growth, "time_to_target": reach, "target_percent": target,
        "monte_carlo": results, "draws": draws,
        "methods": estimates,
    }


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


def _trials_toml(trials) -> str:
    items = [{"name": t.name, "q0_deg": np.degrees(t.q0).tolist(), "duration": t.duration,
              "series": {j: list(c) for j, c in t.series.items()}} for t in trials]
    return ("# Trials designed by the `excitation` study: paste into an identification config.\n"
            "# series: joint -> rate coefficients c_l of sum_l c_l sin(l pi t / duration) [rad/s]\n"
            + dump_toml({"trials": items}))


def _bound_table(ref_bounds, des_bounds) -> Table:
    table = Table(["data", "parameter", "reference trials bound %", "designed trials bound %", "ratio"],
                  title="Cramér-Rao bound (percent of scale): the paper's trials against the designed ones")
    for m in ref_bounds:
        for k, p in enumerate(lk.THETA):
            r, dsg = ref_bounds[m].percent[k], des_bounds[m].percent[k]
            table.add(m, p, r, dsg, r / dsg if np.isfinite(r) else None)
    return table


def _reach_table(growth, duration, ref_bounds, time_ref, reach, target) -> Table:
    table = Table(["data", "motion", "motion time s", "worst bound %", f"time to {target:g} % on every parameter s"],
                  title="How the worst parameter's bound falls with motion time")
    for m in growth:
        table.add(m, "the paper's trials", time_ref, _worst(ref_bounds[m]),
                  reach[m]["reference_seconds"])
        for j, worst in enumerate(growth[m], start=1):
            table.add(m, f"designed trials 1-{j}", j * duration, worst,
                      reach[m]["designed_seconds"] if j == len(growth[m]) else None)
    return table


def _plot_design(designed, design, limits, out) -> None:
    K = len(design.trials)
    fig, axes = plt.subplots(2, K, figsize=(4.2 * K, 5.6), squeeze=False, sharex=True)
    for k, (traj, _) in enumerate(designed.records):
        axes[0][k].plot(traj.t, traj.q, lw=1)
        axes[1][k].plot(traj.t, traj.qd, lw=1)
        for r, lim in ((0, limits.angle), (1, limits.rate)):
            axes[r][k].axhline(lim, color="k", ls="--", lw=0.7)
            axes[r][k].axhline(-lim, color="k", ls="--", lw=0.7)
        axes[0][k].set_title(design.trials[k].name)
        axes[1][k].set_xlabel("time [s]")
    axes[0][0].set_ylabel("joint angles [rad]")
    axes[1][0].set_ylabel("joint rates [rad/s]")
    axes[0][-1].legend(designed.plant.joint_names, fontsize=7, loc="upper right")
    fig.tight_layout()
    out.figure(fig, "designed_trials")


def _plot_bounds(ref_bounds, des_bounds, growth, duration, time_ref, target, out) -> None:
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.4))
    x = np.arange(10)
    for j, m in enumerate(ref_bounds):
        ax.semilogy(x + 0.1 * (2 * j - 1), ref_bounds[m].percent, "o", color=f"C{j}", label=f"{m} data, paper's trials")
        ax.semilogy(x + 0.1 * (2 * j - 1), des_bounds[m].percent, "s", color=f"C{j}", mfc="none",
                    label=f"{m} data, designed")
    ax.axhline(target, color="k", ls="--", lw=0.8, label=f"{target:g} %")
    ax.set_xticks(x, lk.THETA)
    ax.set(ylabel="Cramér-Rao bound [% of scale]", title="Bound per parameter")
    ax.legend(fontsize=7)
    for j, m in enumerate(growth):
        worst_ref = _worst(ref_bounds[m])
        t = np.geomspace(time_ref, 100 * time_ref, 50)
        bx.loglog(t, worst_ref * np.sqrt(time_ref / t), "-", color=f"C{j}", label=f"{m}: paper's trials, repeated")
        bx.loglog(duration * np.arange(1, len(growth[m]) + 1), growth[m], "s-", color=f"C{j}", mfc="none",
                  label=f"{m}: designed trials")
    bx.axhline(target, color="k", ls="--", lw=0.8)
    bx.set(xlabel="motion time [s]", ylabel="worst parameter's bound [%]", title="Bound against motion time")
    bx.grid(True, which="both", alpha=0.3)
    bx.legend(fontsize=7)
    fig.tight_layout()
    out.figure(fig, "bound")
