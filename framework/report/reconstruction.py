"""Figures and tables of the ``reconstruction`` study: readings of the paper's robot scored against its facts."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.reconstruction import PRINTED, ReconstructionResult


def _trial_text(c: dict) -> str:
    t = c["trials"]
    return f"{t['amplitude']:g} rad in {t['duration']:.3g} s, noise {t['noise']}, degree {t['degree']}"


def candidates_table(r: ReconstructionResult) -> Table:
    """Every Monte Carlo'd candidate: its reading, trials, each check and the score."""
    table = Table(["reading", "trials", *r.checks, "score", "score low", "score high"],
                  title="Candidates, best first (each check in [0, 1]: 1 = the paper's fact holds; a Monte Carlo "
                  "difference within two standard errors is a tie, counted 0.5: low and high if the ties went either "
                  "way; candidates whose ranges meet the best's are tied with it, the fewest changes first)")
    for c in r.candidates:
        table.add(c["name"], _trial_text(c), *[c["checks"][k] for k in r.checks], c["score"], *c["score_range"])
    return table


def facts_table(r: ReconstructionResult) -> Table:
    table = Table(["check", "readings or candidates meeting it fully", "best value reached"],
                  title=f"Each fact over the {r.readings_enumerated} readings (trial checks: over the candidates)")
    for k in r.checks:
        table.add(k, r.meeting_fully[k], r.best_value[k])
    return table


def mc_vs_em_table(r: ReconstructionResult) -> Table:
    table = Table(["reading", "amplitude rad", "duration s", "joint noise", *[f"{p} MC/EM RMS %" for p in PRINTED],
                   "MC better on"], title="MC against EM: RMS error % of the printed parameters over the trials")
    for label, block in r.mc_vs_em.items():
        for p in block["points"]:
            rms = p["rms_percent"]
            table.add(f"{label} ({block['reading']})", p["amplitude"], p["duration"], p["noise"],
                      *[f"{rms['MC'][k]:.3g} / {rms['EM'][k]:.3g}" for k in PRINTED], ", ".join(p["mc_better_on"]))
    return table


def budget_table(r: ReconstructionResult) -> Table:
    table = Table(["candidate", "noise source", "method", *[f"{p} RMS %" for p in PRINTED]],
                  title="Error budget: RMS error % with one noise source at a time (none: the fit alone)")
    for label, budget in r.error_budget.items():
        for source, methods in budget.items():
            for m, values in methods.items():
                table.add(label, source, m, *[values[p] for p in PRINTED])
    return table


def mc_vs_em_figure(r: ReconstructionResult):
    """Per reading and noise scope: MC's RMS over EM's (m and I22) against amplitude, one line per duration."""
    labels = list(r.mc_vs_em)
    scopes = sorted({p["noise"] for b in r.mc_vs_em.values() for p in b["points"]})
    fig, axes = plt.subplots(len(labels), len(scopes), figsize=(5.2 * len(scopes), 3.6 * len(labels)), squeeze=False)
    for i, label in enumerate(labels):
        points = r.mc_vs_em[label]["points"]
        for j, scope in enumerate(scopes):
            ax = axes[i][j]
            for k, T in enumerate(sorted({p["duration"] for p in points})):
                pts = sorted((p for p in points if p["noise"] == scope and p["duration"] == T), key=lambda p: p["amplitude"])
                for style, par in (("o-", "m"), ("s--", "I22")):
                    ratio = [p["rms_percent"]["MC"][par] / p["rms_percent"]["EM"][par] for p in pts]
                    ax.semilogy([p["amplitude"] for p in pts], ratio, style, color=f"C{k}", ms=4,
                                label=f"{par}, T = {T:.2f} s")
            ax.axhline(1.0, color="k", lw=0.8)
            ax.set(xlabel="trial amplitude [rad]", ylabel="MC RMS / EM RMS (below 1: MC better)",
                   title=f"{label}: joint noise on {scope} joint(s)")
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=6, ncol=2)
    fig.set_layout_engine("tight")
    return fig


def scores_figure(r: ReconstructionResult):
    """The checks of the candidates shown, as a heat map."""
    values = np.array([[c["checks"][k] for k in r.checks] for c in r.candidates])
    labels = [f"{c['name']} ({_trial_text(c)}): {c['score']:.2f}" for c in r.candidates]
    label_width = 0.05 * max(map(len, labels))  # inches at 6 pt: the figure makes room for its row labels
    fig, ax = plt.subplots(figsize=(2.0 + label_width + 0.55 * len(r.checks), 2.2 + 0.32 * len(r.candidates)),
                           layout="constrained")
    image = ax.imshow(values, cmap="RdYlGn", vmin=0, vmax=1, aspect="auto")
    ax.set_xticks(range(len(r.checks)), r.checks, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(r.candidates)), labels, fontsize=6)
    ax.set_title("Candidates (reading, trials, noise, fit degree: score) against the paper's facts", fontsize=9)
    fig.colorbar(image, ax=ax, label="check: 1 holds, 0 fails", shrink=0.8)
    return fig


def write(r: ReconstructionResult, out) -> None:
    out.table(candidates_table(r), "candidates")
    out.table(facts_table(r), "facts")
    out.table(mc_vs_em_table(r), "mc_vs_em")
    out.table(budget_table(r), "error_budget")
    out.figure(lambda: scores_figure(r), "scores")
    out.figure(lambda: mc_vs_em_figure(r), "mc_vs_em")


