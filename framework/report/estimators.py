"""Figures and tables of the ``estimators`` study: every estimator beside the Cramér-Rao bound."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..identification.likelihood import THETA
from ..output import Table
from ..studies.estimators import EstimatorsResult


def bound_table(truth: dict, bound: dict) -> Table:
    table = Table(["data", "parameter", "truth", "bound (std)", "bound %"],
                  title="Cramér-Rao bound of the trials (joint motion known, every record instant)")
    for m, b in bound.items():
        for p in THETA:
            table.add(m, p, truth[p], b["std"][p], b["percent"][p])
    return table


def mc_table(results: dict, percent: dict, determined: dict, draws: int, labels: dict) -> Table:
    """RMS error % per estimator beside the bound (``percent`` and ``determined`` per data kind)."""
    table = Table(["data", "estimator", *[f"{p} %" for p in THETA], "worst RMS / bound", "non-physical draws"],
                  title=f"RMS error % over {draws} noise draws, beside the Cramér-Rao bound")
    for m, stats in results.items():
        table.add(m, "Cramér-Rao bound", *[percent[m][p] for p in THETA], 1.0, None)
        kept = [p for p, d in determined[m].items() if d]
        for name, s in stats.items():
            table.add(m, labels[name], *[s["rms_error_percent"][p] for p in THETA],
                      max(s["rms_over_bound"][p] for p in kept), s["physically_inconsistent_draws"])
    return table


def efficiency_figure(results: dict, percent: dict, labels: dict):
    fig, axes = plt.subplots(1, len(results), figsize=(6.2 * len(results), 4.2), squeeze=False)
    x = np.arange(10)
    for ax, (m, stats) in zip(axes[0], results.items()):
        ax.semilogy(x, [percent[m][p] for p in THETA], "k_", ms=22, mew=2.5, label="Cramér-Rao bound")
        for j, name in enumerate(labels):
            rms = [stats[name]["rms_error_percent"][p] for p in THETA]
            ax.semilogy(x + (j - (len(labels) - 1) / 2) * 0.12, rms, "o", ms=5, color=f"C{j}", label=labels[name])
        ax.set_xticks(x, THETA)
        ax.set(ylabel="RMS error [% of scale]", title=f"{m} data: estimators against the bound")
        ax.grid(True, which="major", alpha=0.3)
        ax.legend(fontsize=7)
    fig.set_layout_engine("tight")
    return fig


def levels_figure(levels: dict, labels: dict, methods: list[str]):
    shown = ("m", "a1", "I22")
    fig, axes = plt.subplots(len(methods), len(shown), figsize=(4.2 * len(shown), 3.4 * len(methods)), squeeze=False)
    by_level = {float(k): v for k, v in levels.items()}
    xs = sorted(by_level)
    for r, m in enumerate(methods):
        for c, p in enumerate(shown):
            ax = axes[r][c]
            ax.loglog(xs, [by_level[x][m]["bound_percent"][p] for x in xs], "k-", lw=2.5, label="bound")
            for j, name in enumerate(labels):
                ax.loglog(xs, [by_level[x][m][name][p] for x in xs], "o-", color=f"C{j}", ms=4, label=labels[name])
            ax.set_xticks(xs, [f"{x:g}" for x in xs])
            ax.xaxis.set_minor_locator(plt.NullLocator())
            ax.set(xlabel="noise level (x the config's noise)", ylabel=f"{p}: RMS error [%]", title=f"{m} data: {p}")
            ax.grid(True, which="both", alpha=0.3)
    handles, names = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, names, loc="lower center", ncol=3, fontsize=8, frameon=False)
    fig.set_layout_engine("tight", rect=(0, 0.08, 1, 1))
    return fig


def write(r: EstimatorsResult, out) -> None:
    percent = {m: b["percent"] for m, b in r.bound.items()}
    determined = {m: b["determined"] for m, b in r.bound.items()}
    out.table(bound_table(r.truth, r.bound), "bound")
    out.table(mc_table(r.monte_carlo, percent, determined, r.draws, r.estimators), "monte_carlo")
    out.figure(lambda: efficiency_figure(r.monte_carlo, percent, r.estimators), "efficiency")
    if r.noise_levels:
        out.figure(lambda: levels_figure(r.noise_levels, r.estimators, list(r.bound)), "error_vs_noise")
