"""``ffsr compare``: the headline numbers of several result folders side by side.

Each study kind names its headline numbers (``metrics(summary)`` in its module:
per controller the tracking errors, per method and parameter the
identification errors, ...). Compare tabulates them, one column per result
folder (one per point for a sweep), and plots them as grouped bars.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from .errors import ConfigError
from .output import Output, Table, read_json
from .studies import KINDS, kind_module


def _load(folder: Path) -> dict:
    path = folder / "summary.json"
    if not path.is_file():
        raise ConfigError(f"{folder}: no summary.json (not a result folder of `ffsr run`)")
    return read_json(path)


def _number(value, path: Path, metric) -> float:
    """A metric as a float (None: not available, NaN); anything else is not a summary of ours."""
    if value is None:
        return float("nan")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    raise ConfigError(f"{path}: metric '{' / '.join(metric)}' is not a number: {value!r}")


def _columns(folders: list[Path]) -> list[tuple[str, dict]]:
    """(label, {(panel, line): value}) per run; a sweep contributes one column per point."""
    names = [f.name for f in folders]
    labels = [f"{f.parent.name}/{f.name}" if names.count(f.name) > 1 else f.name for f in folders]
    summaries = [_load(folder) for folder in folders]
    kinds = {str(folder): s.get("kind") for folder, s in zip(folders, summaries)}
    if len(set(kinds.values())) > 1:
        raise ConfigError("cannot compare summaries of different study kinds: " +
                          ", ".join(f"{folder} is {kind!r}" for folder, kind in kinds.items()) +
                          " (their headline numbers differ: compare results of one kind)")
    columns = []
    for folder, label, summary in zip(folders, labels, summaries):
        path = folder / "summary.json"
        kind = summary.get("kind")
        if kind not in KINDS:
            raise ConfigError(f"{path}: unknown study kind {kind!r}")
        module = kind_module(kind)
        if not hasattr(module, "metrics"):
            raise ConfigError(f"{folder}: study kind {kind!r} has no headline metrics to compare")
        first = len(columns)
        try:
            if "points" in summary:  # a sweep: its points' metrics are stored flat as "panel / line"
                for point in summary["points"]:
                    values = {tuple(k.split(" / ", 1)): v for k, v in point["metrics"].items()}
                    point_label = ", ".join(f"{k.split('.')[-1]}={v}" for k, v in point["values"].items())
                    columns.append((f"{label} [{point_label}]", values))
            else:
                columns.append((label, module.metrics(summary)))
        except (KeyError, TypeError, AttributeError, ValueError) as exc:
            raise ConfigError(f"{path}: not a complete {kind} summary (missing or malformed: {exc})") from None
        columns[first:] = [(name, {k: _number(v, path, k) for k, v in values.items()}) for name, values in columns[first:]]
    return columns


def compare(dirs: list[str], out: str | None = None) -> str:
    """The Markdown comparison of the result folders ``dirs``; with ``out``, also files and a plot."""
    folders = [Path(d) for d in dirs]
    columns = _columns(folders)
    keys: list[tuple[str, str]] = []
    for _, values in columns:
        keys += [k for k in values if k not in keys]
    table = Table(["metric", *[label for label, _ in columns]], title="Comparison of " + ", ".join(dirs))
    for key in keys:
        table.add(f"{key[0]} / {key[1]}", *[values.get(key, float("nan")) for _, values in columns])
    if out is not None:
        with Output(out) as o:
            o.table(table, "compare")
            _plot(columns, keys, o)
    return table.markdown()


def _plot(columns, keys, out) -> None:
    panels = list(dict.fromkeys(p for p, _ in keys))
    cols = min(3, len(panels))
    rows = int(np.ceil(len(panels) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.8 * cols, 3.4 * rows), squeeze=False)
    width = 0.8 / len(columns)
    for ax, panel in zip(axes.flat, panels):
        lines = [l for p, l in keys if p == panel]
        for j, (label, values) in enumerate(columns):
            ys = [v if np.isfinite(v := values.get((panel, l), np.nan)) else np.nan for l in lines]  # ∞: table only
            ax.bar(np.arange(len(lines)) + (j - (len(columns) - 1) / 2) * width, ys, width, label=label)
        ax.set_xticks(range(len(lines)), lines, rotation=20, fontsize=8)
        finite = [v for _, values in columns for l in lines if np.isfinite(v := values.get((panel, l), np.nan))]
        if finite and min(finite) > 0 and max(finite) > 30 * min(finite):
            ax.set_yscale("log")
        ax.set_title(panel, fontsize=9)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.set_layout_engine("tight")
    out.figure(fig, "compare")
