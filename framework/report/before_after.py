"""Figure and table of the ``before_after`` study: the hand errors' distributions per setup."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.before_after import BeforeAfterResult


def table(r: BeforeAfterResult) -> Table:
    """One row per setup: peak position and orientation errors (median, 5th, 95th percentile), the ratio to the
    nominal controller's peak position error (median, 5th percentile), the fraction of non-physical estimates."""
    out = Table(["setup", "kind", "trials", "data", "estimator", "draws", "peak position error, median [m]",
                 "p05 [m]", "p95 [m]", "peak orientation error, median [rad]", "p05 [rad]", "p95 [rad]",
                 "ratio to nominal, median", "ratio to nominal, p05", "non-physical estimates", "diverged runs"],
                title=r.title)
    for name, v in r.setups.items():
        p, o, ratio = v["max_position_error_m"], v["max_orientation_error_rad"], v["ratio_to_nominal"]
        out.add(name, v["kind"], v["trials"] or "", v["data"] or "", v["estimator"] or "", v["draws"], p["median"],
                p["p05"], p["p95"], o["median"], o["p05"], o["p95"], ratio["median"], ratio["p05"],
                f"{100 * v['non_physical_fraction']:.0f} %", f"{100 * v['diverged_fraction']:.0f} %")
    return out


def figure(r: BeforeAfterResult):
    """Box plots (log scale where the values span more than a decade, else linear from zero) of the peak position and orientation errors over the draws, one box per setup."""
    names = list(r.setups)
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8))
    for ax, key, label in ((axes[0], "max_position_error_m", "peak hand position error [m]"),
                           (axes[1], "max_orientation_error_rad", "peak hand orientation error [rad]")):
        data = [np.maximum(np.asarray(r.samples[n][key], dtype=float), 1e-15) for n in names]
        data = [d[np.isfinite(d)] if np.isfinite(d).any() else np.array([np.nan]) for d in data]  # diverged: left out
        ax.boxplot(data, whis=(5, 95), showfliers=True)
        ax.set_xticks(np.arange(1, len(names) + 1), names, rotation=30, ha="right")
        values = np.concatenate(data)
        values = values[np.isfinite(values)]
        wide = len(values) > 1 and values.max() > 10 * values.min()  # a log axis over less than a decade misleads
        if wide:
            ax.set_yscale("log")
        else:
            ax.set_ylim(bottom=0)
        ax.set(ylabel=label + (" (log)" if wide else ""))
        ax.grid(alpha=0.3, which="both", axis="y")
    feedback = r.feedback
    fig.suptitle(f"{r.title}\n{r.draws} draws; whiskers 5th-95th percentile; feedback {feedback['suite']}"
                 f" ({feedback['estimator']})", fontsize=10)
    fig.tight_layout()
    return fig


def write(r: BeforeAfterResult, out) -> None:
    out.table(table(r), "before_after")
    out.figure(lambda: figure(r), "before_after")
