"""Study ``joint_drive``: one joint driven by a torque pulse, the robot floating free.

Shows the reaction of the base (it translates and turns as the arm swings)
and checks the physics: total momentum stays at its initial value and the
kinetic energy equals the work done by the torque.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_simpson
from scipy.spatial.transform import Rotation

from ..config import Key
from ..motion import SinePulse
from ..simulate import simulate
from .result import StudyResult, series
from ..setups.robots import angles_rad, joint_index, robot_of
from .common import ROBOT, SOLVER, study_spec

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


@dataclass
class JointDriveResult(StudyResult):
    """A torque-driven joint on the free-floating robot and the conservation checks along the run.

    ``momentum_drift``: largest change of the linear and angular momentum
    (absolute and relative to their scale); ``energy_balance_error_J``: largest
    |T - T(0) - work of the torque|; the final base displacement (m, Σ_I) and
    roll-pitch-yaw (deg); ``solver``: the integrator's statistics. The series
    (time, joint angles, base position and attitude, momentum changes, energy
    balance) are for the figures and ``trajectory.csv``.
    """

    robot: str
    driven_joint: str
    momentum_drift: dict
    energy_balance_error_J: float
    peak_kinetic_energy_J: float
    final_base_displacement_m: list
    final_base_rpy_deg: list
    solver: dict
    title: str = series("")
    joint_names: list = series()
    driven_index: int = series(0)
    rtol: float = series(0.0)
    t: np.ndarray = series()
    q: np.ndarray = series()
    r_B: np.ndarray = series()
    rpy_deg: np.ndarray = series()
    dP: np.ndarray = series()
    dL: np.ndarray = series()
    energy_error: np.ndarray = series()


def run(config: dict) -> JointDriveResult:
    s = study_spec(SCHEMA, config, "JointDrive")
    robot, loaded = robot_of(s.robot, s.source)
    plant = loaded or robot
    tq = s.torque
    joint = joint_index(plant, tq.joint, f"{s.source} [torque] key 'joint'")
    pulse = SinePulse(plant.n, joint, tq.amplitude, tq.period, 0.0, tq.duration)
    x0 = plant.rest_state(angles_rad(s.initial.q_deg, plant, f"{s.source} [initial] key 'q_deg'"))
    sim = s.simulation
    traj = simulate(plant, x0, sim.t_end, torque=pulse, method=sim.method, rtol=sim.rtol, atol=sim.atol, dt=sim.dt)
    t = traj.t
    rpy = np.degrees(Rotation.from_quat(traj.quat_B).as_euler("xyz"))
    P, L = traj.momentum
    work = cumulative_simpson(np.sum(traj.tau * traj.qd, axis=1), x=t, initial=0.0)
    energy_error = np.abs(traj.energy - traj.energy[0] - work)
    return JointDriveResult(
        robot=plant.name, driven_joint=tq.joint, momentum_drift=traj.momentum_drift(),
        energy_balance_error_J=float(energy_error.max()), peak_kinetic_energy_J=float(traj.energy.max()),
        final_base_displacement_m=(traj.r_B[-1] - traj.r_B[0]).tolist(), final_base_rpy_deg=rpy[-1].tolist(),
        solver=traj.solver, title=s.title or f"{plant.name}: {tq.joint} driven by a torque pulse",
        joint_names=list(plant.joint_names), driven_index=joint, rtol=sim.rtol, t=t, q=traj.q, r_B=traj.r_B,
        rpy_deg=rpy, dP=np.linalg.norm(P - P[0], axis=1), dL=np.linalg.norm(L - L[0], axis=1),
        energy_error=energy_error)


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Headline numbers for sweeps and comparisons."""
    drift = summary["momentum_drift"]
    out = {("momentum drift (relative)", "linear"): drift["linear_rel"],
           ("momentum drift (relative)", "angular"): drift["angular_rel"],
           ("energy balance error [J]", "|T - T0 - work|"): summary["energy_balance_error_J"]}
    for axis, value in zip("xyz", summary["final_base_displacement_m"]):
        out[("final base displacement [m]", axis)] = value
    return out
