"""Figure and table of the ``base_modes`` study: each mode of the base, each controller model."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.base_modes import BaseModesResult

COLUMNS = (("max_position_error_m", "peak position error [m]"), ("rms_position_error_m", "RMS position error [m]"),
           ("max_base_rotation_rad", "peak base rotation [rad]"), ("max_base_position_m", "peak base displacement [m]"),
           ("max_wheel_speed_rad_s", "peak wheel speed [rad/s]"),
           ("wheel_speed_limit_rad_s", "wheel speed limit [rad/s]"),
           ("thruster_impulse_Ns", "thruster impulse [N s]"), ("delta_v_m_s", "Δv [m/s]"), ("fuel_kg", "fuel [kg]"),
           ("ratio_to_nominal", "ratio to nominal"))


def table(r: BaseModesResult) -> Table:
    """One row per mode and model: the hand errors, the base's motion, the wheels and thrusters, the ratio to the
    nominal model's peak error, the status."""
    out = Table(["mode", "model", *[label for _, label in COLUMNS], "status"], title=r.title)
    for mode, models in r.modes.items():
        for model, v in models.items():
            out.add(mode, model, *[v[key] if v[key] is not None else "" for key, _ in COLUMNS], v["status"])
    return out


def figure(r: BaseModesResult):
    """Peak hand error per mode and model (bars, log scale), and the hand position error over time of each mode's
    models (one panel per mode, log scale)."""
    modes = list(r.modes)
    models = list(dict.fromkeys(m for v in r.modes.values() for m in v))
    color = {m: f"C{k}" for k, m in enumerate(models)}
    fig, axes = plt.subplots(1, 1 + len(modes), figsize=(4.2 * (1 + len(modes)), 4.4), layout="constrained",
                             squeeze=False)
    bars, width = axes[0, 0], 0.8 / len(models)
    for k, model in enumerate(models):
        values = [r.modes[mode][model]["max_position_error_m"] if model in r.modes[mode] else np.nan for mode in modes]
        values = [max(v, 1e-15) if np.isfinite(v) else np.nan for v in values]  # (a run that did not end ok: none)
        bars.bar(np.arange(len(modes)) + (k - (len(models) - 1) / 2) * width, values, width, color=color[model],
                 label=model)
    bars.set_yscale("log")
    bars.set_xticks(np.arange(len(modes)), [m.replace("_", " ") for m in modes])
    bars.set(ylabel="peak hand position error [m]", title="peak hand error per mode")
    bars.grid(alpha=0.3, which="both", axis="y")
    fig.legend(*bars.get_legend_handles_labels(), loc="outside lower center", ncol=len(models), fontsize=9)
    for ax, mode in zip(axes[0, 1:], modes):
        for model in models:
            run = r.runs.get((mode, model))
            if run is not None:
                ax.semilogy(run.t, np.maximum(run.position_error, 1e-15), color=color[model], lw=1.1, label=model)
        ax.axvline(r.move_duration_s, color="0.6", lw=0.8, ls=":")
        ax.set(xlabel="time [s]", ylabel="|p - p_d| [m]", title=f"{mode.replace('_', ' ')}: hand position error")
        ax.grid(alpha=0.3, which="both")
    fig.suptitle(r.title, fontsize=10)
    return fig


def write(r: BaseModesResult, out) -> None:
    out.table(table(r), "base_modes")
    out.figure(lambda: figure(r), "base_modes")
