"""Figure and table of the ``before_after`` study: the hand errors' distributions per setup (and per feedback setup
with ``[[feedbacks]]``)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..output import Table
from ..studies.before_after import BeforeAfterResult, feedback_setups


def _parts(r: BeforeAfterResult) -> list[tuple[str | None, dict, dict]]:
    """``(feedback setup name or None, its setups, its samples)``."""
    setups = feedback_setups(r.summary())
    return [(label, v, r.samples[label] if label is not None else r.samples) for label, v in setups.items()]


def table(r: BeforeAfterResult) -> Table:
    """One row per setup (and feedback setup): peak position and orientation errors (median, 5th, 95th percentile;
    the peak position error's median with its 95 % confidence interval),
    the ratio to the nominal controller's peak position error (median, 5th percentile), the fraction of non-physical
    estimates and of diverged runs."""
    parts = _parts(r)
    multi = parts[0][0] is not None
    out = Table((["feedback"] if multi else []) + [
        "setup", "kind", "trials", "data", "estimator", "draws", "peak position error, median [m]",
        "its 95 % interval, low [m]", "high [m]", "p05 [m]", "p95 [m]", "peak orientation error, median [rad]",
        "p05 [rad]", "p95 [rad]", "ratio to nominal, median", "ratio to nominal, p05", "non-physical estimates",
        "diverged runs"], title=r.title)
    for label, setups, _ in parts:
        for name, v in setups.items():
            p, o, ratio = v["max_position_error_m"], v["max_orientation_error_rad"], v["ratio_to_nominal"]
            out.add(*([label] if multi else []), name, v["kind"], v["trials"] or "", v["data"] or "",
                    v["estimator"] or "", v["draws"], p["median"], *p["median_ci95"], p["p05"], p["p95"], o["median"],
                    o["p05"], o["p95"],
                    ratio["median"], ratio["p05"], f"{100 * v['non_physical_fraction']:.0f} %",
                    f"{100 * v['diverged_fraction']:.0f} %")
    return out


def _boxes(ax, samples: dict, names: list[str], key: str, label: str) -> None:
    """Box plots (log scale where the values span more than a decade, else linear from zero) of ``key`` over the
    draws, one box per setup; diverged runs (infinite) left out."""
    data = [np.maximum(np.asarray(samples[n][key], dtype=float), 1e-15) for n in names]
    data = [d[np.isfinite(d)] if np.isfinite(d).any() else np.array([np.nan]) for d in data]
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


def figure(r: BeforeAfterResult):
    """Box plots of the peak position and orientation errors over the draws, one box per setup; one row of panels
    per feedback setup."""
    parts = _parts(r)
    fig, axes = plt.subplots(len(parts), 2, figsize=(13, 4.8 * len(parts)), squeeze=False)
    for row, (label, setups, samples) in zip(axes, parts):
        names = list(setups)
        for ax, key, text in ((row[0], "max_position_error_m", "peak hand position error [m]"),
                              (row[1], "max_orientation_error_rad", "peak hand orientation error [rad]")):
            _boxes(ax, samples, names, key, text)
        if label is not None:
            fb = r.feedback[label]
            row[0].set_title(f"{label}: {fb['suite']} suite, {fb['estimator']} estimator", fontsize=10, loc="left")
    feedback = "" if parts[0][0] is not None else f"; feedback {r.feedback['suite']} ({r.feedback['estimator']})"
    fig.suptitle(f"{r.title}\n{r.draws} draws; whiskers 5th-95th percentile{feedback}", fontsize=10)
    fig.set_layout_engine("tight")
    return fig


def write(r: BeforeAfterResult, out) -> None:
    out.table(table(r), "before_after")
    out.figure(lambda: figure(r), "before_after")
