"""Figure and table of the ``controllers`` study: every controller on one task."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.tracking import TrackingResult
from .fig5 import FREE_GROUPS

COLUMNS = (("max_position_error_m", "peak position error [m]"), ("rms_position_error_m", "RMS position error [m]"),
           ("final_position_error_m", "final position error [m]"),
           ("max_orientation_error_rad", "peak orientation error [rad]"),
           ("rms_orientation_error_rad", "RMS orientation error [rad]"),
           ("final_orientation_error_rad", "final orientation error [rad]"),
           ("max_base_rotation_rad", "peak base rotation [rad]"), ("peak_torque_Nm", "peak torque [N m]"),
           ("control_effort_N2m2s", "effort ∫|τ|² dt [N² m² s]"))


def free_label(label: str, r: TrackingResult) -> str:
    """A column's label, marked as information when it is the error of a component the task leaves free."""
    free = set((r.task or {}).get("free", ()))
    if any(group in label and set(names) <= free for group, names in FREE_GROUPS):
        return f"{label} (free: information)"
    return label


def table(r: TrackingResult) -> Table:
    """One row per controller: errors (of a component the task leaves free marked as information), base
    rotation, torque, effort, compute time and real-time factor."""
    out = Table(["controller", "type", "model", "control", *[free_label(label, r) for _, label in COLUMNS],
                 "compute per step, median [s]", "compute per step, max [s]", "real-time factor"],
                title=r.title)
    for name, c in r.controllers.items():
        run = r.runs[name]
        rate = "continuous" if run.control_period is None else f"{1 / run.control_period:g} Hz"
        out.add(name, r.types[name], c["model"], rate, *[c[key] for key, _ in COLUMNS],
                c["compute_time_per_step_s"]["median"], c["compute_time_per_step_s"]["max"], c["real_time_factor"])
    return out


def figure(r: TrackingResult):
    """Hand position error and base rotation over time (log scale), and the compute time per step."""
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    floor = 1e-15
    for name, run in r.runs.items():
        axes[0].semilogy(run.t, np.maximum(run.position_error, floor), label=name)
        axes[1].semilogy(run.t, np.maximum(run.base_rotation, floor), label=name)
    axes[0].set(xlabel="time [s]", ylabel="|p - p_d| [m]", title=free_label("hand position error", r))
    axes[1].set(xlabel="time [s]", ylabel="angle [rad]", title="base rotation from its start")
    names = list(r.runs)
    medians = [r.controllers[n]["compute_time_per_step_s"]["median"] for n in names]
    peaks = [r.controllers[n]["compute_time_per_step_s"]["max"] for n in names]
    x = np.arange(len(names))
    axes[2].bar(x - 0.2, medians, 0.4, label="median")
    axes[2].bar(x + 0.2, peaks, 0.4, label="max")
    axes[2].set_yscale("log")
    axes[2].set_xticks(x, names, rotation=30, ha="right")
    axes[2].set(ylabel="[s]", title="compute time per control step")
    for ax in axes:
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    fig.suptitle(r.title)
    fig.tight_layout()
    return fig


def write(r: TrackingResult, out) -> None:
    out.table(table(r), "controllers")
    out.figure(lambda: figure(r), "controllers")
