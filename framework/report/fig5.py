"""Figures and tables of the control studies (``fig5`` and the error part of ``fig4``)."""

from __future__ import annotations

import re

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.tracking import TrackingResult

FREE_GROUPS = (("position", ("e1", "e2", "e3")), ("orientation", ("e4", "e5", "e6")))  # a task may leave either free
_PREFIXES = ((1.0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n"), (1e-12, "p"), (1e-15, "f"))


def scaled_unit(peak: float, unit: str) -> tuple[float, str]:
    """``(factor, label)`` so that ``peak * factor`` reads between 1 and 1000 (SI prefixes)."""
    for scale, prefix in _PREFIXES:
        if peak >= scale or scale == _PREFIXES[-1][0]:
            return 1.0 / scale, f"{prefix}{unit}"
    raise AssertionError  # pragma: no cover


def error_figure(runs, labels: dict, t_move: float, title: str, free=()):
    """One row per controller (``labels``: what it is): position error e1..e3 and orientation error e4..e6; the
    components in ``free`` (the task leaves them free) are titled as information."""
    note = {group: " (free: information)" if set(names) <= set(free) else "" for group, names in FREE_GROUPS}
    fig, axes = plt.subplots(len(runs), 2, figsize=(11, 2.3 * len(runs) + 0.6), sharex=True, squeeze=False)
    for row, (name, run) in zip(axes, runs.items()):
        for ax, cols, unit, names in ((row[0], slice(0, 3), "m", ("e1 (x)", "e2 (y)", "e3 (z)")),
                                       (row[1], slice(3, 6), "rad", ("e4 (roll)", "e5 (pitch)", "e6 (yaw)"))):
            e = run.error[:, cols]
            factor, label = scaled_unit(float(np.abs(e).max()), unit)
            for k in range(3):
                ax.plot(run.t, factor * e[:, k], label=names[k])
            ax.axvline(t_move, color="0.6", lw=0.8, ls=":")
            ax.set_ylabel(f"[{label}]")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right", ncol=3)
        row[0].set_title(f"{name} ({labels[name]}): position error in Σ_I{note['position']}", fontsize=10)
        row[1].set_title(f"{name}: orientation error (roll-pitch-yaw of R R_d^T){note['orientation']}", fontsize=10)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]  (dotted: end of the path motion)")
    fig.suptitle(f"{title}\nrows: " + "; ".join(f"{name} ({labels[name]})" for name in runs), fontsize=10)
    fig.tight_layout()
    return fig


def paper_figure(runs, labels: dict, t_move: float, before: str = "nominal", after: str = "identified"):
    """Fig. 5 as the paper draws it: before and after identification on shared axes, the components
    overlaid (before solid, after dashed) and the error norms on a log scale; None without both runs."""
    if before not in runs or after not in runs:
        return None
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.6), sharex=True)
    floor = 1e-15
    for col, (cols, unit, names, attr) in enumerate(((slice(0, 3), "m", ("e1", "e2", "e3"), "position_error"),
                                                     (slice(3, 6), "rad", ("e4", "e5", "e6"), "orientation_error"))):
        ax = axes[0, col]
        for name, style in ((before, "-"), (after, "--")):
            for k in range(3):
                ax.plot(runs[name].t, runs[name].error[:, cols][:, k], style, color=f"C{k}",
                        label=f"{names[k]}, {name}")
        ax.set(ylabel=f"[{unit}]", title=f"{'position' if col == 0 else 'orientation'} error components "
               f"({before}: solid, {after}: dashed)")
        ax.legend(fontsize=6, ncol=2)
        ax = axes[1, col]
        for name, style in ((before, "-"), (after, "--")):
            ax.semilogy(runs[name].t, np.maximum(getattr(runs[name], attr), floor), style, color="k",
                        label=f"{name} ({labels[name]})")
        peak = max(float(np.max(getattr(runs[name], attr))) for name in (before, after))
        ax.set_ylim(bottom=max(floor, 1e-6 * peak))  # the start (zero error) would stretch the axis to round-off
        ax.set(xlabel="time [s]", ylabel=f"norm [{unit}] (log)", title=f"{attr.replace('_', ' ')} norm")
        ax.legend(fontsize=7)
        for a in axes[:, col]:
            a.axvline(t_move, color="0.6", lw=0.8, ls=":")
            a.grid(alpha=0.3, which="both")
    fig.suptitle(f"Fig. 5 as the paper draws it: hand error before ({before}) and after ({after}) identification",
                 fontsize=10)
    fig.tight_layout()
    return fig


def comparison_figure(runs, threshold: float):
    """Error norms over time (log scale), peak and RMS per controller, and sigma_min along each run."""
    names = list(runs)
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
    floor = 1e-15  # the true model's errors reach round-off; keep them on a log axis
    for ax, attr, label in ((axes[0, 0], "position_error", "|p - p_d| [m]"),
                            (axes[0, 1], "orientation_error", "angle of R R_d^T [rad]")):
        for name in names:
            ax.semilogy(runs[name].t, np.maximum(getattr(runs[name], attr), floor), label=name)
        ax.set(xlabel="time [s]", ylabel=label, title=f"hand {attr.split('_')[0]} error")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=8)
    ax = axes[1, 0]
    x = np.arange(len(names))
    stats = (("max_position_error_m", "peak position [m]"), ("rms_position_error_m", "RMS position [m]"),
             ("max_orientation_error_rad", "peak orientation [rad]"),
             ("rms_orientation_error_rad", "RMS orientation [rad]"))
    for k, (key, label) in enumerate(stats):
        values = [max(runs[n].metrics[key], floor) for n in names]
        bars = ax.bar(x + (k - 1.5) * 0.2, values, 0.2, label=label)
        ax.bar_label(bars, [f"{v:.1g}" for v in values], fontsize=6, rotation=90, padding=2)
    ax.set_yscale("log")
    ax.set_ylim(top=ax.get_ylim()[1] * 30)  # room for the labels
    ax.set_xticks(x, names)
    ax.set(title="peak and RMS errors", ylabel="m or rad")
    ax.legend(fontsize=7, ncol=2, loc="upper center", bbox_to_anchor=(0.5, -0.08))
    ax.grid(axis="y", alpha=0.3)
    ax = axes[1, 1]
    for name, style in zip(names, ("-", "--", "-.", ":") * len(names)):  # styles: equal models overlap
        run = runs[name]
        if "sigma_min" in run.diagnostics:  # a controller that inverts a Jacobian reports it
            kind = getattr(run.controller, "jacobian", type(run.controller).__name__)
            ax.plot(run.t, run.sigma_min, style, label=f"{name} ({kind})")
    if threshold > 0:
        ax.axhline(threshold, color="k", ls="--", lw=0.8, label="damping threshold")
    ax.set(xlabel="time [s]", ylabel="σ_min", title="smallest singular value of the controller's Jacobian")
    ax.set_ylim(bottom=0)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def write(r: TrackingResult, out) -> None:
    out.figure(lambda: error_figure(r.runs, r.labels, r.move_duration_s, r.title, (r.task or {}).get("free", ())),
               "fig5")
    out.figure(lambda: paper_figure(r.runs, r.labels, r.move_duration_s), "fig5_paper")  # None: no such figure
    out.figure(lambda: comparison_figure(r.runs, r.singularity["threshold"]), "fig5_comparison")
    write_tables(out, r)


def write_tables(out, r: TrackingResult) -> None:
    """Errors per controller, the models' payload parameters, the poles, and the e1..e6 series."""
    keys = ["max_position_error_m", "rms_position_error_m", "final_position_error_m", "max_orientation_error_rad",
            "rms_orientation_error_rad", "final_orientation_error_rad", "min_singular_value", "damped_fraction",
            "saturated_fraction", "slowest_pole_real"]
    task = r.task or {"dofs": "pose", "free": []}
    free = [group for group, names in FREE_GROUPS if set(names) <= set(task["free"])]
    note = f" (the {task['dofs']} task: the {free[0]} columns are information, not error)" if free else ""
    errors = Table(["controller", "model", "jacobian", *keys], title=f"Hand tracking errors{note}")
    models = Table(["controller", "model", "mass_kg", "com_x_m", "com_y_m", "com_z_m", "Ixx", "Iyy", "Izz", "Ixy",
                    "Ixz", "Iyz"], title=f"The controllers' payload parameters ({r.payload_link}; inertia in kg m^2)")
    poles = Table(["loop", "slowest_pole_real", "poles"], title="Closed-loop poles of the error dynamics")
    poles.add("designed (exact model)", r.gains["designed_poles"][0][0],
              _pole_text(r.gains["designed_poles"]))
    for name, c in r.controllers.items():
        errors.add(name, c["model"], c["jacobian"], *[c.get(k) for k in keys])
        I = np.array(c["payload"]["inertia"])
        models.add(name, c["model"], c["payload"]["mass"], *c["payload"]["com"], I[0, 0], I[1, 1], I[2, 2], I[0, 1],
                   I[0, 2], I[1, 2])
        if c["linearised_poles_at_start"] is not None:
            poles.add(f"{name}, linearised at the start pose", c["slowest_pole_real"],
                      _pole_text(c["linearised_poles_at_start"]))
        run = r.runs[name]
        shown = [k for k in getattr(run.controller, "SERIES", run.diagnostics) if k in run.diagnostics]
        series = Table(["t_s", "e1_m", "e2_m", "e3_m", "e4_rad", "e5_rad", "e6_rad", *shown])
        for k in range(len(run.t)):
            series.add(run.t[k], *run.error[k], *[run.diagnostics[d][k] for d in shown])
        out.path(f"errors_{re.sub(r'[^A-Za-z0-9_-]+', '_', name).strip('_')}.csv").write_text(series.csv())
    out.table(errors, "errors")
    out.table(models, "models")
    out.table(poles, "poles")


def _pole_text(poles) -> str:
    unique = sorted({(round(re, 4), round(abs(im), 4)) for re, im in poles}, reverse=True)
    return ", ".join(f"{re:g}" if im == 0 else f"{re:g} ± {im:g}j" for re, im in unique)
