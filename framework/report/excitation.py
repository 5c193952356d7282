"""Figures, tables and files of the ``excitation`` study: designed trials against the reference ones."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..identification.likelihood import THETA
from ..inertia import from_sharp
from ..output import Table
from ..studies.estimators import ESTIMATORS
from ..studies.excitation import ExcitationResult
from ..urdf import Inertial, write_inertial
from .estimators import mc_table


def bound_table(r: ExcitationResult) -> Table:
    table = Table(["data", "parameter", "reference trials bound %", "designed trials bound %", "ratio"],
                  title="Cramér-Rao bound (percent of scale): our reconstruction of the paper's trials against the designed ones")
    for m, ref in r.bound["reference"].items():
        for p in THETA:
            a, b = ref[p], r.bound["designed"][m][p]
            table.add(m, p, a, b, a / b if np.isfinite(a) else None)
    return table


def reach_table(r: ExcitationResult) -> Table:
    target = r.target_percent
    table = Table(["data", "motion", "motion time s", "worst bound %", f"time to {target:g} % on every parameter s"],
                  title="How the worst parameter's bound falls with motion time")
    duration = r.design["duration_s"]
    for m, growth in r.bound_after_each_trial.items():
        reach = r.time_to_target[m]
        table.add(m, "our reconstruction of the paper's trials", r.reference_seconds, r.worst_bound_percent[m]["reference"],
                  reach["reference_seconds"])
        for j, worst in enumerate(growth, start=1):
            table.add(m, f"designed trials 1-{j}", j * duration, worst,
                      reach["designed_seconds"] if j == len(growth) else None)
    return table


def design_figure(r: ExcitationResult):
    K = len(r.designed_records)
    fig, axes = plt.subplots(2, K, figsize=(4.2 * K, 5.6), squeeze=False, sharex=True)
    for k, traj in enumerate(r.designed_records):
        axes[0][k].plot(traj.t, traj.q, lw=1)
        axes[1][k].plot(traj.t, traj.qd, lw=1)
        for row, lim in ((0, r.limits.angle), (1, r.limits.rate)):
            axes[row][k].axhline(lim, color="k", ls="--", lw=0.7)
            axes[row][k].axhline(-lim, color="k", ls="--", lw=0.7)
        axes[0][k].set_title(r.trial_names[k])
        axes[1][k].set_xlabel("time [s]")
    axes[0][0].set_ylabel("joint angles [rad]")
    axes[1][0].set_ylabel("joint rates [rad/s]")
    axes[0][-1].legend(r.joint_names, fontsize=7, loc="upper right")
    fig.set_layout_engine("tight")
    return fig


def bound_figure(r: ExcitationResult):
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(12, 4.4))
    x = np.arange(10)
    target, duration, time_ref = r.target_percent, r.design["duration_s"], r.reference_seconds
    for j, m in enumerate(r.bound["reference"]):
        ax.semilogy(x + 0.1 * (2 * j - 1), [r.bound["reference"][m][p] for p in THETA], "o", color=f"C{j}",
                    label=f"{m} data, reconstructed paper trials")
        ax.semilogy(x + 0.1 * (2 * j - 1), [r.bound["designed"][m][p] for p in THETA], "s", color=f"C{j}",
                    mfc="none", label=f"{m} data, designed")
    ax.axhline(target, color="k", ls="--", lw=0.8, label=f"{target:g} %")
    ax.set_xticks(x, THETA)
    ax.set(ylabel="Cramér-Rao bound [% of scale]", title="Bound per parameter")
    ax.legend(fontsize=7)
    for j, (m, growth) in enumerate(r.bound_after_each_trial.items()):
        worst_ref = r.worst_bound_percent[m]["reference"]
        t = np.geomspace(time_ref, 100 * time_ref, 50)
        bx.loglog(t, worst_ref * np.sqrt(time_ref / t), "-", color=f"C{j}", label=f"{m}: reconstructed paper trials, repeated")
        bx.loglog(duration * np.arange(1, len(growth) + 1), growth, "s-", color=f"C{j}", mfc="none",
                  label=f"{m}: designed trials")
    bx.axhline(target, color="k", ls="--", lw=0.8)
    bx.set(xlabel="motion time [s]", ylabel="worst parameter's bound [%]", title="Bound against motion time")
    bx.grid(True, which="both", alpha=0.3)
    bx.legend(fontsize=7)
    fig.set_layout_engine("tight")
    return fig


def write_urdfs(r: ExcitationResult, out) -> None:
    """The robot file with the unknown link replaced by each physical seeded estimate."""
    for m, block in r.methods.items():
        if "urdf" in block:
            theta = r.estimates_theta[m]
            write_inertial(r.urdf_source, r.link, Inertial(theta[0], theta[1:4], from_sharp(theta[4:])),
                           out.path(block["urdf"]),
                           note=f"by maximum likelihood from the {m} data of the designed trials, seed {r.seed}")


def write(r: ExcitationResult, out) -> None:
    write_urdfs(r, out)
    out.text(r.trials_toml, "designed_trials.toml")
    out.table(bound_table(r), "bound")
    out.table(reach_table(r), "motion_time")
    if r.monte_carlo:
        out.table(mc_table(r.monte_carlo, r.bound["designed"], r.designed_determined, r.draws, ESTIMATORS),
                  "monte_carlo")
    out.figure(lambda: design_figure(r), "designed_trials")
    out.figure(lambda: bound_figure(r), "bound")
