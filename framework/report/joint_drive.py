"""Figures and tables of the ``joint_drive`` study: the base's reaction and the conservation checks."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.joint_drive import JointDriveResult


def figure(r: JointDriveResult):
    """Joint angles, base displacement and attitude, and the momentum and energy balances over time."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    t = r.t
    ax = axes[0, 0]
    for j, name in enumerate(r.joint_names):
        ax.plot(t, np.degrees(r.q[:, j]), lw=2.2 if j == r.driven_index else 1.0, label=name)
    ax.set(ylabel="joint angle [deg]", title=f"joint angles ({r.driven_joint} driven)")
    ax.legend(fontsize=7, ncol=2)
    ax = axes[0, 1]
    for k, axis in enumerate("xyz"):
        ax.plot(t, 1e3 * (r.r_B[:, k] - r.r_B[0, k]), label=f"{axis}")
    ax.set(ylabel="base displacement [mm]", title="base position in Σ_I (from its start)")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        ax.plot(t, r.rpy_deg[:, k], label=axis)
    ax.set(xlabel="time [s]", ylabel="base attitude [deg]", title="base roll-pitch-yaw")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    ax.semilogy(t[1:], np.maximum(r.dP[1:], 1e-18), label="|P - P(0)| [N s]")
    ax.semilogy(t[1:], np.maximum(r.dL[1:], 1e-18), label="|L - L(0)| [N m s]")
    ax.semilogy(t[1:], np.maximum(r.energy_error[1:], 1e-18), label="|T - T(0) - work| [J]")
    ax.set(xlabel="time [s]", title=f"conservation (rtol {r.rtol:g})")
    ax.legend(fontsize=8)
    fig.suptitle(r.title)
    fig.set_layout_engine("tight")
    return fig


def final_table(r: JointDriveResult) -> Table:
    table = Table(["quantity", "value", "unit"], title="End of the run")
    table.add(f"{r.driven_joint} angle", float(np.degrees(r.q[-1, r.driven_index])), "deg")
    for k, axis in enumerate("xyz"):
        table.add(f"base displacement {axis}", float(r.r_B[-1, k] - r.r_B[0, k]), "m")
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        table.add(f"base {axis}", float(r.rpy_deg[-1, k]), "deg")
    table.add("max |P - P(0)|", r.momentum_drift["linear_abs"], "N s")
    table.add("max |L - L(0)|", r.momentum_drift["angular_abs"], "N m s")
    table.add("max |T - T(0) - work|", r.energy_balance_error_J, "J")
    return table


def write(r: JointDriveResult, out) -> None:
    out.figure(lambda: figure(r), "joint_drive")
    out.table(final_table(r), "final")
    series = Table(["t_s", *[f"q_{n}_rad" for n in r.joint_names], "r_B_x_m", "r_B_y_m", "r_B_z_m",
                    "roll_deg", "pitch_deg", "yaw_deg", "dP_Ns", "dL_Nms"])
    for k in range(len(r.t)):
        series.add(r.t[k], *r.q[k], *r.r_B[k], *r.rpy_deg[k], r.dP[k], r.dL[k])
    out.path("trajectory.csv").write_text(series.csv())
