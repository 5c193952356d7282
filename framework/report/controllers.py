"""Figure and table of the ``controllers`` study: every controller on one task."""

from __future__ import annotations

import re

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from scipy.spatial.transform import Rotation

from ..output import Table
from . import viewer
from ..studies.tracking import TrackingResult
from .fig5 import marked

COLUMNS = (("max_position_error_m", "peak position error [m]"), ("rms_position_error_m", "RMS position error [m]"),
           ("final_position_error_m", "final position error [m]"),
           ("max_orientation_error_rad", "peak orientation error [rad]"),
           ("rms_orientation_error_rad", "RMS orientation error [rad]"),
           ("final_orientation_error_rad", "final orientation error [rad]"),
           ("max_base_rotation_rad", "peak base rotation [rad]"), ("peak_torque_Nm", "peak torque [N m]"),
           ("control_effort_N2m2s", "effort ∫|τ|² dt [N² m² s]"))


def table(r: TrackingResult) -> Table:
    """One row per controller: errors, base rotation, torque, effort, compute time and real-time factor."""
    out = Table(["controller", "type", "model", "control", *[label for _, label in COLUMNS],
                 "compute per step, median [s]", "compute per step, max [s]", "real-time factor"],
                title=r.title)
    for name, c in r.controllers.items():
        run = r.runs[name]
        rate = "continuous" if run.control_period is None else f"{1 / run.control_period:g} Hz"
        out.add(marked(name, c), r.types[name], c["model"], rate, *[c[key] for key, _ in COLUMNS],
                c["compute_time_per_step_s"]["median"], c["compute_time_per_step_s"]["max"], c["real_time_factor"])
    return out


def _span_is_wide(values, decades: float = 2.0) -> bool:
    """Whether positive ``values`` span more than ``decades`` decades (a log axis is then the readable one)."""
    v = np.asarray([x for x in values if np.isfinite(x) and x > 0])
    return len(v) > 1 and np.log10(v.max() / v.min()) > decades


def figure(r: TrackingResult):
    """Hand position error over time (log scale), base rotation and joint torque over time (linear), the control
    effort and the compute time per step (bars); one legend of the controllers in a panel of its own."""
    names = list(r.runs)
    color = {n: f"C{k % 10}" for k, n in enumerate(names)}
    style = {n: ("-", "--", ":")[k // 10 % 3] for k, n in enumerate(names)}
    fig, axes = plt.subplots(2, 3, figsize=(15, 8), layout="constrained")
    floor = 1e-15
    for name, run in r.runs.items():
        kw = dict(color=color[name], ls=style[name], lw=1.2)
        axes[0, 0].semilogy(run.t, np.maximum(run.position_error, floor), **kw)
        axes[0, 1].plot(run.t, np.degrees(run.base_rotation), **kw)
        order = np.argsort(run.steps.t, kind="stable")  # a continuous controller logs every solver call
        axes[0, 2].plot(run.steps.t[order], np.abs(run.steps.tau[order]).max(axis=1), **kw)
    axes[0, 0].set(xlabel="time [s]", ylabel="|p - p_d| [m]", title="hand position error")
    axes[0, 1].set(xlabel="time [s]", ylabel="rotation angle [deg]", title="base rotation from its start attitude")
    axes[0, 2].set(xlabel="time [s]", ylabel="max_i |τ_i| [N m]", title="largest joint torque")
    if _span_is_wide([np.abs(run.steps.tau).max() for run in r.runs.values()]):
        axes[0, 2].set_yscale("log")
    x = np.arange(len(names))
    effort = [r.controllers[n]["control_effort_N2m2s"] for n in names]
    axes[1, 0].bar(x, effort, 0.7, color=[color[n] for n in names])
    axes[1, 0].set(ylabel="∫|τ|² dt [N² m² s]", title="control effort")
    if _span_is_wide(effort):
        axes[1, 0].set_yscale("log")
    medians = [r.controllers[n]["compute_time_per_step_s"]["median"] for n in names]
    peaks = [r.controllers[n]["compute_time_per_step_s"]["max"] for n in names]
    axes[1, 1].bar(x - 0.2, medians, 0.4, color=[color[n] for n in names])
    axes[1, 1].bar(x + 0.2, peaks, 0.4, color=[color[n] for n in names], alpha=0.45, hatch="//")
    axes[1, 1].set_yscale("log")
    axes[1, 1].set(ylabel="wall time [s]", title="compute time per control step: median (solid), max (hatched)")
    for ax in axes[1, :2]:
        ax.set_xticks(x, names, rotation=35, ha="right", fontsize=8)
    for ax in axes.flat[:5]:
        ax.grid(alpha=0.3, which="both")
    axes[1, 2].axis("off")
    handles = [Line2D([], [], color=color[n], ls=style[n], lw=2, label=f"{n} ({r.types[n]})") for n in names]
    axes[1, 2].legend(handles=handles, loc="center", fontsize=9, title="controllers (type)")
    fig.suptitle(r.title)
    return fig


def series(run) -> Table:
    """One controller's run over time: the hand errors ``e1..e6`` (position, then the rotation vector of
    ``R R_d^T``), the base attitude (rotation vector from its start), the joint torques applied, and its own
    diagnostics (the step in force at each output sample)."""
    n = run.trajectory.tau.shape[1]
    start = Rotation.from_quat(run.trajectory.quat_B[0])
    attitude = (Rotation.from_quat(run.trajectory.quat_B) * start.inv()).as_rotvec()
    shown = list(run.diagnostics)
    out = Table(["t_s", "e1_m", "e2_m", "e3_m", "e4_rad", "e5_rad", "e6_rad", "base_rx_rad", "base_ry_rad",
                 "base_rz_rad", *[f"tau{k + 1}_Nm" for k in range(n)], *shown])
    for k in range(len(run.t)):
        out.add(run.t[k], *run.error[k], *attitude[k], *run.trajectory.tau[k], *[run.diagnostics[d][k] for d in shown])
    return out


def write(r: TrackingResult, out) -> None:
    out.table(table(r), "controllers")
    out.figure(lambda: figure(r), "controllers")
    for name, run in r.runs.items():
        out.path(f"series_{re.sub(r'[^A-Za-z0-9_-]+', '_', name).strip('_')}.csv").write_text(series(run).csv())
    viewer.write(r.viewer, out)
