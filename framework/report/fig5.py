"""Figures and tables of the control studies (``fig5`` and the error part of ``fig4``)."""

from __future__ import annotations

import re

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from ..output import Table
from . import viewer
from ..studies.tracking import TrackingResult
from .paper.common import model_source

_PREFIXES = ((1.0, ""), (1e-3, "m"), (1e-6, "µ"), (1e-9, "n"), (1e-12, "p"), (1e-15, "f"))


def scaled_unit(peak: float, unit: str) -> tuple[float, str]:
    """``(factor, label)`` so that ``peak * factor`` reads between 1 and 1000 (SI prefixes)."""
    for scale, prefix in _PREFIXES:
        if peak >= scale or scale == _PREFIXES[-1][0]:
            return 1.0 / scale, f"{prefix}{unit}"
    raise AssertionError  # pragma: no cover


POSITION = ("e1 = x", "e2 = y", "e3 = z")  # of p - p_d, Σ_I
ORIENTATION = ("e4 = φx", "e5 = φy", "e6 = φz")  # of φ, the rotation vector of R R_d^T, Σ_I
ORIENTATION_TEXT = "φ, the rotation vector of R R_dᵀ (Σ_I)"


def error_figure(runs, labels: dict, t_move: float, title: str, sources: dict | None = None):
    """One row per controller (``labels``: what it is; ``sources``: where its model comes from): position error
    e1..e3 and orientation error e4..e6 (the rotation vector of R R_dᵀ). Each column has one unit; a row whose
    error is below 1e-3 of the column's largest (the true model's: the integrator's tolerance) is drawn on that
    floor's scale, its own peak in its title, so round-off does not fill a panel."""
    fig, axes = plt.subplots(len(runs), 2, figsize=(11, 2.3 * len(runs) + 1.0), sharex=True, squeeze=False,
                             layout="constrained")
    columns = ((0, slice(0, 3), "m", POSITION, "p - p_d (Σ_I)"), (1, slice(3, 6), "rad", ORIENTATION, "φ"))
    for col, cols, unit, names, quantity in columns:
        largest = max(float(np.abs(run.error[:, cols]).max()) for run in runs.values())
        factor, label = scaled_unit(largest, unit)
        for ax, (name, run) in zip(axes[:, col], runs.items()):
            e = run.error[:, cols]
            for k in range(3):
                ax.plot(run.t, factor * e[:, k], color=f"C{k}", label=names[k])
            peak = float(np.abs(e).max())
            floor = factor * max(peak, 1e-3 * largest) * 1.08
            lo, hi = ax.get_ylim()
            ax.set_ylim(min(lo, -floor), max(hi, floor))
            ax.axvline(t_move, color="0.6", lw=0.8, ls=":")
            ax.set_ylabel(f"{quantity} [{label}]")
            ax.grid(alpha=0.3)
            norm = float(np.max(run.position_error if col == 0 else run.orientation_error))
            what = f"position error, peak |p - p_d| {norm:.2g} m" if col == 0 else f"orientation error, peak |φ| {norm:.2g} rad"
            head = f"{name} ({labels[name]}): " if col == 0 else f"{name}: "
            source = (sources or {}).get(name, "") if col == 0 else ""
            ax.set_title(head + what + (f"\n{source}" if source else ""), fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time [s]  (dotted: end of the path motion)")
    handles = [axes[0, 0].lines[k] for k in range(3)] + [axes[0, 1].lines[k] for k in range(3)]
    fig.legend(handles, [*POSITION, *ORIENTATION], loc="outside lower center", ncol=6, fontsize=8)
    fig.suptitle(f"{title}\ne1..e3: p - p_d (Σ_I); e4..e6: {ORIENTATION_TEXT}", fontsize=10)
    return fig


def paper_figure(runs, labels: dict, t_move: float, before: str = "nominal", after: str = "identified",
                 sources: dict | None = None):
    """The layout of the paper's Fig. 5: before and after identification on shared axes, the components
    overlaid (before solid, after dashed) and the error norms on a log scale; None without both runs."""
    if before not in runs or after not in runs:
        return None
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.8), sharex=True, layout="constrained")
    floor = 1e-15
    for col, (cols, unit, attr, quantity) in enumerate(((slice(0, 3), "m", "position_error", "p - p_d"),
                                                        (slice(3, 6), "rad", "orientation_error", "φ"))):
        ax = axes[0, col]
        for name, style in ((before, "-"), (after, "--")):
            for k in range(3):
                ax.plot(runs[name].t, runs[name].error[:, cols][:, k], style, color=f"C{k}")
        ax.set(ylabel=f"{quantity} [{unit}]", title=f"{'position' if col == 0 else 'orientation'} error components")
        ax = axes[1, col]
        for name, style in ((before, "-"), (after, "--")):
            ax.semilogy(runs[name].t, np.maximum(getattr(runs[name], attr), floor), style, color="k")
        peak = max(float(np.max(getattr(runs[name], attr))) for name in (before, after))
        ax.set_ylim(bottom=max(floor, 1e-6 * peak))  # the start (zero error) would stretch the axis to round-off
        ax.set(xlabel="time [s]", ylabel=f"|{quantity}| [{unit}] (log)", title=f"{attr.replace('_', ' ')} norm")
        for a in axes[:, col]:
            a.axvline(t_move, color="0.6", lw=0.8, ls=":")
            a.grid(alpha=0.3, which="both")
    components = [Line2D([], [], color=f"C{k}", label=f"{POSITION[k]}, {ORIENTATION[k]}") for k in range(3)]
    styles = [Line2D([], [], color="k", ls=style, label=f"{name} ({labels[name]}"
                     + (f"; {sources[name]}" if sources and name in sources else "") + ")")
              for name, style in ((before, "-"), (after, "--"))]
    fig.legend(handles=components + styles, loc="outside lower center", ncol=2, fontsize=8)
    fig.suptitle(f"Hand error before ({before}) and after ({after}) identification; e4..e6: {ORIENTATION_TEXT}",
                 fontsize=10)
    return fig


def comparison_figure(runs, threshold: float, title: str = ""):
    """Error norms over time (log scale), peak and RMS per controller (position and orientation apart), and
    sigma_min along each run; one legend of the controllers, outside the panels."""
    names = list(runs)
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.5), layout="constrained")
    floor = 1e-15  # the true model's errors reach round-off; keep them on a log axis
    styles = dict(zip(names, ("-", "--", "-.", ":") * len(names)))  # styles: equal models overlap
    for ax, attr, label in ((axes[0, 0], "position_error", "|p - p_d| [m]"),
                            (axes[0, 1], "orientation_error", "|φ|, the angle of R R_dᵀ [rad]")):
        for k, name in enumerate(names):
            ax.semilogy(runs[name].t, np.maximum(getattr(runs[name], attr), floor), styles[name], color=f"C{k}")
        ax.set(xlabel="time [s]", ylabel=label, title=f"hand {attr.split('_')[0]} error")
        ax.grid(alpha=0.3, which="both")
    x = np.arange(len(names))
    for ax, keys, unit in ((axes[1, 0], ("max_position_error_m", "rms_position_error_m"), "m"),
                           (axes[1, 1], ("max_orientation_error_rad", "rms_orientation_error_rad"), "rad")):
        for j, (key, what) in enumerate(zip(keys, ("peak", "RMS"))):
            values = [max(runs[n].metrics[key], floor) for n in names]
            bars = ax.bar(x + (j - 0.5) * 0.38, values, 0.38, color=f"0.{3 + 3 * j}", label=what)
            ax.bar_label(bars, [f"{v:.1g}" for v in values], fontsize=6, rotation=90, padding=2)
        ax.set_yscale("log")
        ax.set_ylim(top=ax.get_ylim()[1] * 30)  # room for the labels
        ax.set_xticks(x, names, rotation=20, ha="right")
        ax.set(title=f"peak (dark) and RMS (light) {'position' if unit == 'm' else 'orientation'} error",
               ylabel=f"[{unit}]")
        ax.grid(axis="y", alpha=0.3)
    ax = axes[0, 2]
    for k, name in enumerate(names):
        run = runs[name]
        if "sigma_min" in run.diagnostics:  # a controller that inverts a Jacobian reports it
            ax.plot(run.t, run.sigma_min, styles[name], color=f"C{k}")
    if threshold > 0:
        ax.axhline(threshold, color="k", ls="--", lw=0.8)
        ax.annotate("damping threshold", (0.0, threshold), xycoords=("axes fraction", "data"), fontsize=7,
                    va="bottom")
    ax.set(xlabel="time [s]", ylabel="σ_min", title="smallest singular value of the controller's Jacobian")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    axes[1, 2].axis("off")
    handles = []
    for k, name in enumerate(names):
        kind = getattr(runs[name].controller, "jacobian", type(runs[name].controller).__name__)
        handles.append(Line2D([], [], color=f"C{k}", ls=styles[name], label=f"{name} ({kind} Jacobian)"))
    axes[1, 2].legend(handles=handles, loc="center", fontsize=9, title="controllers")
    fig.suptitle(f"{title}: hand errors compared" if title else "Hand errors compared", fontsize=11)
    return fig


def sources(r: TrackingResult) -> dict[str, str]:
    """Per controller, where its model of the payload comes from (:func:`~.paper.common.model_source`)."""
    return {name: "model: " + model_source(c["model"], r.identified, r.payload_link)
            for name, c in r.controllers.items()}


def write(r: TrackingResult, out) -> None:
    where = sources(r)
    out.figure(lambda: error_figure(r.runs, r.labels, r.move_duration_s, r.title, where), "fig5")
    out.figure(lambda: paper_figure(r.runs, r.labels, r.move_duration_s, sources=where), "fig5_paper")  # None: none
    out.figure(lambda: comparison_figure(r.runs, r.singularity["threshold"], r.title), "fig5_comparison")
    write_tables(out, r)
    viewer.write(r.viewer, out)


def write_tables(out, r: TrackingResult) -> None:
    """Errors per controller, the models' payload parameters, the poles, and the e1..e6 series."""
    keys = ["max_position_error_m", "rms_position_error_m", "final_position_error_m", "max_orientation_error_rad",
            "rms_orientation_error_rad", "final_orientation_error_rad", "min_singular_value", "damped_fraction",
            "saturated_fraction", "slowest_pole_real"]
    errors = Table(["controller", "model", "jacobian", *keys], title="Hand tracking errors")
    models = Table(["controller", "model", "source", "mass_kg", "com_x_m", "com_y_m", "com_z_m", "Ixx", "Iyy", "Izz", "Ixy",
                    "Ixz", "Iyz"], title=f"The controllers' payload parameters ({r.payload_link}; inertia in kg m^2)")
    poles = Table(["loop", "slowest_pole_real", "poles"], title="Closed-loop poles of the error dynamics")
    poles.add("designed (exact model)", r.gains["designed_poles"][0][0],
              _pole_text(r.gains["designed_poles"]))
    for name, c in r.controllers.items():
        errors.add(marked(name, c), c["model"], c["jacobian"], *[c.get(k) for k in keys])
        I = np.array(c["payload"]["inertia"])
        models.add(name, c["model"], model_source(c["model"], r.identified, r.payload_link), c["payload"]["mass"], *c["payload"]["com"], I[0, 0], I[1, 1], I[2, 2], I[0, 1],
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


def marked(name: str, c: dict) -> str:
    """A controller's name in a table, with how its run ended when it did not end ok (``DIVERGED``, ``FAILED``)."""
    return name if c.get("status", "ok") == "ok" else f"{name} ({c['status'].upper()})"


def _pole_text(poles) -> str:
    unique = sorted({(round(re, 4), round(abs(im), 4)) for re, im in poles}, reverse=True)
    return ", ".join(f"{re:g}" if im == 0 else f"{re:g} ± {im:g}j" for re, im in unique)
