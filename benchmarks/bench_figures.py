"""Speed of writing a figure: a study's PNG and PDF, against savefig's own tight box.

    python benchmarks/bench_figures.py [--repeat 7]

A figure like the studies' (four panels of 600-sample lines on linear and log axes, titles, labels, a legend
below) is written as PNG and PDF the way ``framework.output.Output.figure`` writes it (titles at the top of their
axes, ``FIXED_TITLES``; the PNG cropped from one drawing, :func:`framework.output.save_png`, whose box the PDF
reuses; log axes' labels as plain text) and, as baselines in the same run, with matplotlib placing the titles
(as before stop 29) and by ``savefig(bbox_inches="tight")`` for each (a layout pass and a drawing each, with
mathtext labels). A figure laid out by the tight layout (as half the studies' are) is written with the layout as
its engine, run once by the PNG's drawing (``fig.set_layout_engine("tight")``, as the reports do), and, as the
baseline, with ``fig.tight_layout()`` before it (a measuring of its own, at the figure's dpi, of mathtext labels).
Prints the median CPU time of each, and the ratios. (The same figure is drawn at every repeat, so mathtext's cache
of parsed labels hides most of what plain labels save in a study, where labels vary.)
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from framework.output import FIXED_TITLES, PNG_DPI, save_png  # noqa: E402
from framework.process import configure  # noqa: E402
from timing import cpu, row  # noqa: E402

configure()
import matplotlib.pyplot as plt  # noqa: E402


def figure(tight: str | None = None):
    """The figure, laid out by the constrained layout, or by the tight layout: ``"engine"`` or ``"call"``."""
    t = np.linspace(0.0, 6.0, 601)
    fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex=True, layout=None if tight else "constrained")
    for k, ax in enumerate(axes.flat):
        for j in range(3):
            y = np.sin((j + 1) * t + k) * np.exp(-0.3 * t) * 10.0 ** (-j)
            ax.plot(t, np.abs(y) + 1e-6 if k >= 2 else y, label=f"e{j + 1} = component {j + 1}")
        if k >= 2:
            ax.set_yscale("log")
        ax.set_title(f"panel {k + 1}: error components")
        ax.set_ylabel("p - p_d [m]")
        ax.grid(True, which="both", alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("time [s]")
    fig.suptitle("Hand error before (nominal) and after (identified) identification")
    if tight is None:
        fig.legend(*axes[0, 0].get_legend_handles_labels(), loc="outside lower center", ncol=3)
    elif tight == "engine":
        fig.set_layout_engine("tight")
    else:
        fig.tight_layout()
    return fig


def ours(folder: Path, titles: dict = FIXED_TITLES, layout: str | None = None) -> None:
    with plt.rc_context(titles):
        fig = figure(layout)
    box = save_png(fig, folder / "ours.png")
    fig.savefig(folder / "ours.pdf", bbox_inches=box, metadata={"CreationDate": None})
    plt.close(fig)


def baseline(folder: Path) -> None:
    fig = figure()
    fig.savefig(folder / "base.png", dpi=PNG_DPI, bbox_inches="tight")
    fig.savefig(folder / "base.pdf", bbox_inches="tight", metadata={"CreationDate": None})
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        print("A figure as PNG and PDF (median CPU time over repeats):")
        new = cpu(lambda: ours(folder), args.repeat)
        placed = cpu(lambda: ours(folder, {}), args.repeat)
        old = cpu(lambda: baseline(folder), args.repeat)
        engine = cpu(lambda: ours(folder, layout="engine"), args.repeat)
        called = cpu(lambda: ours(folder, layout="call"), args.repeat)
        row("ours: fixed titles, one drawing for the PNG", new, "s")
        row("the same, matplotlib placing the titles", placed, "s")
        row("baseline: savefig(bbox_inches='tight') each", old, "s")
        row("tight layout as the engine of the PNG's drawing", engine, "s")
        row("tight layout by fig.tight_layout() before it", called, "s")
        print(f"  ratios: placed titles / ours {placed[0] / new[0]:.2f}, baseline / ours {old[0] / new[0]:.2f}, "
              f"tight_layout() / engine {called[0] / engine[0]:.2f}")


if __name__ == "__main__":
    main()
