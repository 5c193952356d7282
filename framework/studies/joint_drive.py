"""Study ``joint_drive``: one joint driven by a torque pulse, the robot floating free.

Shows the reaction of the base (it translates and turns as the arm swings)
and checks the physics: total momentum stays at its initial value and the
kinetic energy equals the work done by the torque.
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from scipy.integrate import cumulative_simpson
from scipy.spatial.transform import Rotation

from ..config import Key
from ..motion import SinePulse
from ..output import Table
from ..simulate import simulate
from .common import ROBOT, SOLVER, angles_rad, joint_index, robot_from_config

DESCRIPTION = "one joint driven by a sine torque pulse; base reaction and momentum conservation"

SCHEMA = {
    "robot": ROBOT,
    "initial": {
        "q_deg": Key("floats", None, unit="deg", doc="initial joint angles (default: all zero)"),
    },
    "torque": {
        "joint": Key("str", doc="driven joint (name in the URDF)"),
        "amplitude": Key("float", unit="N m", doc="peak torque"),
        "period": Key("float", unit="s", doc="period of the sine", minimum=1e-6),
        "duration": Key("float", unit="s", doc="how long the torque acts (then zero)", minimum=0.0),
    },
    "simulation": {"t_end": Key("float", 10.0, unit="s", doc="simulated time", minimum=1e-6), **SOLVER},
}


def run(config: dict, out) -> dict:
    where = config["_source"]
    robot, loaded = robot_from_config(config["robot"], where)
    plant = loaded or robot
    tq = config["torque"]
    joint = joint_index(plant, tq["joint"], f"{where} [torque] key 'joint'")
    pulse = SinePulse(plant.n, joint, tq["amplitude"], tq["period"], 0.0, tq["duration"])
    x0 = plant.rest_state(angles_rad(config["initial"]["q_deg"], plant, f"{where} [initial] key 'q_deg'"))
    sim = config["simulation"]
    traj = simulate(plant, x0, sim["t_end"], torque=pulse, method=sim["method"], rtol=sim["rtol"],
                    atol=sim["atol"], dt=sim["dt"])

    t = traj.t
    rpy = np.degrees(Rotation.from_quat(traj.quat_B).as_euler("xyz"))
    P, L = traj.momentum
    dP, dL = np.linalg.norm(P - P[0], axis=1), np.linalg.norm(L - L[0], axis=1)
    work = cumulative_simpson(np.sum(traj.tau * traj.qd, axis=1), x=t, initial=0.0)
    energy_error = np.abs(traj.energy - traj.energy[0] - work)
    drift = traj.momentum_drift()

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), sharex=True)
    ax = axes[0, 0]
    for j, name in enumerate(plant.joint_names):
        ax.plot(t, np.degrees(traj.q[:, j]), lw=2.2 if j == joint else 1.0, label=name)
    ax.set(ylabel="joint angle [deg]", title=f"joint angles ({tq['joint']} driven)")
    ax.legend(fontsize=7, ncol=2)
    ax = axes[0, 1]
    for k, axis in enumerate("xyz"):
        ax.plot(t, 1e3 * (traj.r_B[:, k] - traj.r_B[0, k]), label=f"{axis}")
    ax.set(ylabel="base displacement [mm]", title="base position in Σ_I (from its start)")
    ax.legend(fontsize=8)
    ax = axes[1, 0]
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        ax.plot(t, rpy[:, k], label=axis)
    ax.set(xlabel="time [s]", ylabel="base attitude [deg]", title="base roll-pitch-yaw")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    ax.semilogy(t[1:], np.maximum(dP[1:], 1e-18), label="|P - P(0)| [N s]")
    ax.semilogy(t[1:], np.maximum(dL[1:], 1e-18), label="|L - L(0)| [N m s]")
    ax.semilogy(t[1:], np.maximum(energy_error[1:], 1e-18), label="|T - T(0) - work| [J]")
    ax.set(xlabel="time [s]", title=f"conservation (rtol {sim['rtol']:g})")
    ax.legend(fontsize=8)
    fig.suptitle(config["title"] or f"{plant.name}: {tq['joint']} driven by a torque pulse")
    fig.tight_layout()
    out.figure(fig, "joint_drive")

    final = Table(["quantity", "value", "unit"], title="End of the run")
    final.add(f"{tq['joint']} angle", float(np.degrees(traj.q[-1, joint])), "deg")
    for k, axis in enumerate("xyz"):
        final.add(f"base displacement {axis}", float(traj.r_B[-1, k] - traj.r_B[0, k]), "m")
    for k, axis in enumerate(("roll", "pitch", "yaw")):
        final.add(f"base {axis}", float(rpy[-1, k]), "deg")
    final.add("max |P - P(0)|", drift["linear_abs"], "N s")
    final.add("max |L - L(0)|", drift["angular_abs"], "N m s")
    final.add("max |T - T(0) - work|", float(energy_error.max()), "J")
    out.table(final, "final")

    series = Table(["t_s", *[f"q_{n}_rad" for n in plant.joint_names], "r_B_x_m", "r_B_y_m", "r_B_z_m",
                    "roll_deg", "pitch_deg", "yaw_deg", "dP_Ns", "dL_Nms"])
    for k in range(len(t)):
        series.add(t[k], *traj.q[k], *traj.r_B[k], *rpy[k], dP[k], dL[k])
    out.path("trajectory.csv").write_text(series.csv())

    return {
        "robot": plant.name,
        "driven_joint": tq["joint"],
        "momentum_drift": drift,
        "energy_balance_error_J": float(energy_error.max()),
        "peak_kinetic_energy_J": float(traj.energy.max()),
        "final_base_displacement_m": (traj.r_B[-1] - traj.r_B[0]).tolist(),
        "final_base_rpy_deg": rpy[-1].tolist(),
        "solver": traj.solver,
    }


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Headline numbers for sweeps and comparisons."""
    drift = summary["momentum_drift"]
    out = {("momentum drift (relative)", "linear"): drift["linear_rel"],
           ("momentum drift (relative)", "angular"): drift["angular_rel"],
           ("energy balance error [J]", "|T - T0 - work|"): summary["energy_balance_error_J"]}
    for axis, value in zip("xyz", summary["final_base_displacement_m"]):
        out[("final base displacement [m]", axis)] = value
    return out
