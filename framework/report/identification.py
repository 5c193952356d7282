"""Figures and tables of the ``identification`` study (the paper's Tables 2-4)."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from ..identification.logs import log_file_name, log_text
from ..inertia import PARAMETER_NAMES as PHYSICAL
from ..inertia import PHI_NAMES, error_scales, phi_of
from ..output import Table
from ..studies.identification import SIGNAL_TEXT, IdentificationResult, physical_vector


def _error_percent(value, truth, k: int):
    """Parameter ``k``'s relative error (:func:`~framework.inertia.relative_error`; none for a zero truth)."""
    return 100.0 * (value - truth[k]) / error_scales(truth)[k] if truth[k] != 0 else None


def sequence_table(r: IdentificationResult) -> Table:
    """Rank, condition and (minimum-norm) solution after each trial of each sequence."""
    rows = []
    for seq in r.sequences:
        for step in seq["steps"]:
            undetermined = ", ".join(n for n, d in step["determined"].items() if not d) or "-"
            rows.append([seq["name"], step["after"], step["method"], step["rank"], step["condition"],
                         *[step["minimum_norm_solution"][n] for n in r.reported], undetermined])
    columns = ["sequence", "after trial", "method", "rank", "condition", *r.reported, "undetermined"]
    return Table(columns, rows, "Cumulative solves (values are minimum-norm solutions where the rank is short: "
                                "not estimates; ≈0: below 1e-9, round-off)", tiny=1e-9)


def mc_table(mc: dict) -> Table:
    table = Table(["method", "parameter", "truth", "mean", "std", "rms error", "rms error %", "median |error| %",
                   "90th percentile |error| %", "median error %", "mean error (bias) %"],
                  title=f"Monte Carlo over {mc['draws']} noise draws (seeds {mc['first_seed']}...); heavy tails: "
                        "read the median and percentile, not the mean")
    for m, block in mc["methods"].items():
        for name, s in block["parameters"].items():
            table.add(m, name, s["truth"], s["mean"], s["std"], s["rms_error"], s["rms_error_percent"],
                      s["median_abs_error_percent"], s.get("p90_abs_error_percent"), s.get("median_error_percent"),
                      s["bias_percent"])
    return table


def budget_table(budget: dict) -> Table:
    names = list(next(iter(next(iter(budget["sources"].values()))["rms_error_percent"].values())))
    table = Table(["noise source", "sigma", "method", *[f"{n} rms %" for n in names]],
                  title=f"Error budget: RMS error % with one noise source at a time ({budget['draws']} draws)")
    for source, block in budget["sources"].items():
        for m, errs in block["rms_error_percent"].items():
            table.add(SIGNAL_TEXT.get(source, "none (polynomial fit only)"), block["sigma"], m, *[errs[n] for n in names])
    return table


def _table2_side_by_side(r: IdentificationResult, paper: dict) -> Table:
    cols = paper["columns"]
    table = Table(["after trial", "method", "rank", *[f"{c} ours" for c in cols], *[f"{c} paper" for c in cols]],
                  title=f"Ours beside the paper: {paper['caption']}")
    steps = [s for s in r.sequences[0]["steps"] if s["method"] == "MC"] or r.sequences[0]["steps"]
    for step, row in zip(steps, paper["rows"]):
        ours = step["minimum_norm_solution"]
        label = step["after"] + ("" if step["is_estimate"] else " (rank-deficient: min-norm)")
        table.add(label, step["method"], step["rank"], *[ours[c] for c in cols], *[row[c] for c in cols])
    return table


def side_by_side(r: IdentificationResult) -> Table:
    """Ours beside the paper's: estimates and errors against the truth."""
    paper, truth = r.paper, r.truth_vector
    if paper is not None and "rows" in paper:  # Table 2: one row per cumulative step of the first sequence
        return _table2_side_by_side(r, paper)
    cols = paper["columns"] if paper else r.reported
    short = any(not d for block in r.methods.values() for d in block["determined"].values())
    head = ["method", "parameter", "truth", "ours", "ours error %"] + (["ours determined"] if short else [])
    if paper:
        head += ["paper", "paper error % (recomputed)", "paper error % (printed)"]
    table = Table(head, title=(f"Ours beside the paper: {paper['caption']}" if paper else "Estimates against the truth")
                  + (" (where the data leave a parameter undetermined, 'ours' is a minimum-norm value, not an "
                     "estimate)" if short else ""))
    for m, block in r.methods.items():
        est = physical_vector(phi_of(block["estimate"]["mass"], block["estimate"]["com"], block["estimate"]["inertia"]))
        for c in cols:
            k = PHYSICAL.index(c)
            determined = block["determined"].get(PHI_NAMES[k], True)
            row = [m, c, truth[k], est[k], _error_percent(est[k], truth, k) if determined else None]
            row += (["yes" if determined else "NO (minimum-norm value)"] if short else [])
            if paper:
                theirs = paper.get(m, {}).get(c)
                printed = paper.get(f"{m}_error_percent", {}).get(c)
                row += [theirs, None if theirs is None else _error_percent(theirs, truth, k), printed]
            table.add(*row)
    return table


def rank_figure(r: IdentificationResult):
    fig, axes = plt.subplots(1, len(r.sequences), figsize=(5.5 * len(r.sequences), 4.2), squeeze=False)
    for ax, seq in zip(axes[0], r.sequences):
        for method, marker in (("MC", "o"), ("EM", "s")):
            steps = [s for s in seq["steps"] if s["method"] == method]
            for j, s in enumerate(steps):
                sv = np.asarray(s["singular_values"]) / s["singular_values"][0]
                ax.semilogy(np.full(len(sv), j + (0.12 if method == "EM" else -0.12)), np.maximum(sv, 1e-18), marker,
                            ms=4, alpha=0.7, color="C0" if method == "MC" else "C1",
                            label=method if j == 0 else None)
                ax.annotate(str(s["rank"]), (j, 3.0), ha="center", fontsize=8)
        ax.axhline(r.rank_rtol, color="grey", lw=0.8, ls="--", label="rank threshold")
        ax.set_xticks(range(len(seq["trials"])), [f"+ {t}" for t in seq["trials"]], rotation=30, ha="right", fontsize=8)
        ax.set(ylabel="singular values / largest", title=f"{seq['name']}: spectrum and rank (top) after each trial",
               ylim=(1e-18, 30))
        ax.legend(fontsize=8, loc="lower left")
    fig.set_layout_engine("tight")
    return fig


def _shown(r: IdentificationResult) -> tuple[list[str], list[int]]:
    names = [n for n in r.reported if r.truth_vector[PHYSICAL.index(n)] != 0]
    return names, [PHYSICAL.index(n) for n in names]


def monte_carlo_figure(r: IdentificationResult):
    """The errors of the Monte Carlo's draws, one panel (and y scale) per method: boxes of the quartiles, whiskers
    at the 5th and 95th percentiles, every draw beyond them drawn, and the paper's own draw (its printed estimate)
    and our seeded draw marked. Heavy tails go on a symmetric log axis (linear within ±100 %)."""
    truth = r.truth_vector
    names, idx = _shown(r)
    methods = list(r.draws)
    fig, axes = plt.subplots(1, len(methods), figsize=(4.2 + 3.4 * len(methods), 4.4), squeeze=False,
                             layout="constrained")
    x = np.arange(len(idx))
    for ax, m in zip(axes[0], methods):
        err = 100 * (r.draws[m][:, idx] - truth[idx]) / truth[idx]
        ax.boxplot(err, positions=x, widths=0.55, whis=(5, 95), patch_artist=True,
                   boxprops=dict(facecolor="C0" if m == "MC" else "C1", alpha=0.5), medianprops=dict(color="k"),
                   flierprops=dict(marker=".", ms=3, alpha=0.5), label=f"{m}: {len(err)} draws")
        ours = physical_vector(phi_of(*(r.methods[m]["estimate"][k] for k in ("mass", "com", "inertia")))) \
            if m in r.methods else None
        if ours is not None:
            ax.plot(x, 100 * (ours[idx] - truth[idx]) / truth[idx], "D", color="k", ms=5, mfc="none",
                    label="our seeded draw")
        paper = (r.paper or {}).get(m)
        if paper:
            shown = [k for k, n in enumerate(names) if n in paper]
            ax.plot(x[shown], [100 * (paper[names[k]] - truth[idx[k]]) / truth[idx[k]] for k in shown], "X",
                    color="crimson", ms=8, label="the paper's draw (printed)")
        wide = np.nanmax(np.abs(err)) > 300
        if wide:
            ax.set_yscale("symlog", linthresh=100)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xticks(x, names)
        ax.set(ylabel="error (estimate - true) / true [%]" + ("\n(linear within ±100 %, log beyond)" if wide else ""),
               title=f"{m}")
        ax.grid(axis="y", alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="lower left", bbox_to_anchor=(0.0, 1.06), ncol=2, frameon=False)
    fig.suptitle(f"Monte Carlo: errors over {len(next(iter(r.draws.values())))} noise draws (box: quartiles, "
                 "whiskers: 5th-95th percentile, dots: the draws beyond)", fontsize=10)
    return fig


def budget_figure(r: IdentificationResult):
    names, _ = _shown(r)
    budget, methods = r.error_budget, list(r.methods)
    sources = list(budget["sources"])
    labels = [SIGNAL_TEXT.get(s, "none (fit only)") for s in sources]
    fig, axes = plt.subplots(1, len(methods), figsize=(5.2 * len(methods), 0.45 * len(sources) + 1.6), squeeze=False)
    for ax, m in zip(axes[0], methods):
        grid = np.array([[budget["sources"][s]["rms_error_percent"][m][n] for n in names] for s in sources])
        image = ax.imshow(np.log10(np.maximum(grid, 1e-3)), cmap="magma_r", vmin=-1, vmax=3, aspect="auto")
        for (row, col), value in np.ndenumerate(grid):
            ax.text(col, row, f"{value:.2g}", ha="center", va="center", fontsize=8,
                    color="white" if value > 30 else "black")
        ax.set_xticks(range(len(names)), names)
        ax.set_yticks(range(len(sources)), labels if m == methods[0] else [""] * len(sources))
        ax.set_title(f"{m}: RMS error % with one noise source")
    fig.colorbar(image, ax=axes[0].tolist(), label="log10 RMS error [%]", shrink=0.8)
    return fig


def fit_figure(example: dict):
    """One record, noisy, fitted and exact: what the preprocessing does."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    t = example["t"]
    for ax, panel in zip(axes, example["panels"]):
        ax.plot(t, panel["measured"], ".", ms=1.5, color="0.6", label="measured")
        ax.plot(t, panel["exact"], "k", lw=1.0, label="exact")
        if panel["fit"] is not None:
            ax.plot(example["dense"], panel["fit"], "C3", lw=1.6, label=f"fit (degree {example['degree']})")
            ax.plot(example["sample_times"], panel["samples"], "o", color="C3", label="samples used")
        ax.set(xlabel="time [s]", ylabel=panel["label"], title=f"trial {example['trial']!r}")
        ax.legend(fontsize=8)
    fig.set_layout_engine("tight")
    return fig


def log_name(trial: str) -> str:
    """The file name of a trial's log: ``logs/`` and :func:`~framework.identification.logs.log_file_name`."""
    return "logs/" + log_file_name(trial)


def write_records(records: dict, joint_names, out) -> None:
    """Each record as a log (the format of :mod:`framework.identification.logs`)."""
    for name, record in records.items():
        path = out.path(log_name(name))
        path.parent.mkdir(exist_ok=True)
        path.write_text(log_text(record, joint_names))


def write(r: IdentificationResult, out) -> None:
    if r.records:
        write_records(r.records, r.joint_names, out)
    out.table(sequence_table(r), "sequence")
    if r.monte_carlo:
        out.table(mc_table(r.monte_carlo), "monte_carlo")
        if r.error_budget:
            out.table(budget_table(r.error_budget), "error_budget")
            out.figure(lambda: budget_figure(r), "error_budget")
        out.figure(lambda: monte_carlo_figure(r), "monte_carlo")
    out.table(side_by_side(r), "comparison")
    out.figure(lambda: rank_figure(r), "rank")
    if r.fit_example:
        out.figure(lambda: fit_figure(r.fit_example), "fit_example")
