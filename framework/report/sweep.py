"""The outputs of a sweep: every point's files, one table and one plot across the points.

:func:`write` takes what the runner got back from the points (each one's
summary and files, or its error) and writes them into the sweep's open
:class:`~framework.output.Output`: ``points/NNN/`` per point, ``sweep.csv`` /
``sweep.md`` (a failed point is marked in its row) and ``sweep.png`` / ``.pdf``
(the study kind's headline metrics against the first axis).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

from ..errors import ConfigError
from ..output import Table


def write(path: Path, sweep: dict, values: list[dict], results: list[dict], metrics, out) -> dict:
    """Write the points of the sweep of ``path`` into ``out``; returns the summary body.

    ``values`` are the points' axis values, ``results`` what each point gave back
    (``ok``, ``summary`` and ``files``, or ``error``), ``metrics`` the study kind's
    ``metrics(summary)`` (``None``: the kind has no headline metrics).
    """
    rows, metric_names = _points(values, results, metrics, out)
    metric_names = _selected(path, sweep, rows, metric_names)
    keys = [a["key"] for a in sweep["axes"]]
    table = Table(["point", *keys, "status", *[f"{p} / {l}" for p, l in metric_names]],
                  title=f"Sweep over {', '.join(keys)}")
    for r in rows:
        status = "ok" if r["ok"] else f"FAILED: {r['error']}"
        table.add(r["index"], *[r["values"][k] for k in keys], status,
                  *[r["metrics"].get(m, float("nan")) for m in metric_names])
    out.table(table, "sweep")
    if metric_names and out.figures:  # drawing is most of the time of writing
        _plot(sweep, rows, metric_names, out, path.stem)
    failed = [r for r in rows if not r["ok"]]
    return {"sweep": {"axes": sweep["axes"], "mode": sweep["mode"]},
            "points": [{**r, "metrics": {f"{p} / {l}": v for (p, l), v in r["metrics"].items()}} for r in rows],
            "failed_points": len(failed)}


def _points(values: list[dict], results: list[dict], metrics, out) -> tuple[list[dict], list[tuple[str, str]]]:
    """Each point's files under ``points/NNN/``; its row, and the metric names in order of appearance."""
    metric_names: list[tuple[str, str]] = []
    rows = []
    for k, (point, result) in enumerate(zip(values, results)):
        folder = f"points/{k + 1:03d}"
        found = {}
        if result["ok"]:
            for name, data in result["files"].items():
                target = out.path(f"{folder}/{name}")
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            found = metrics(result["summary"]) if metrics is not None else {}
            metric_names += [name for name in found if name not in metric_names]
        rows.append({"index": k + 1, "values": point, "ok": result["ok"], "error": result.get("error"),
                     "traceback": result.get("traceback"), "folder": folder if result["ok"] else None,
                     "metrics": found})
    return rows, metric_names


def _selected(path: Path, sweep: dict, rows: list[dict], metric_names: list[tuple[str, str]]) -> list[tuple[str, str]]:
    """The metrics the sweep asks for (``[sweep] metrics``; default: all); an unknown one is an error."""
    if sweep["metrics"] is None:
        return metric_names
    wanted = set(sweep["metrics"])
    unknown = wanted - {f"{p} / {l}" for p, l in metric_names}
    if unknown and any(r["ok"] for r in rows):
        raise ConfigError(f"{path} [sweep] key 'metrics': unknown {sorted(unknown)}; this study reports: "
                          f"{', '.join(f'{p} / {l}' for p, l in metric_names)}")
    return [m for m in metric_names if f"{m[0]} / {m[1]}" in wanted]


def _plot(sweep, rows, metric_names, out, title):
    axis = sweep["axes"][0]
    others = [a["key"] for a in sweep["axes"][1:]]
    panels = list(dict.fromkeys(p for p, _ in metric_names))
    cols = min(3, len(panels))
    nrows = int(np.ceil(len(panels) / cols))
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.4 * nrows), squeeze=False)
    numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in axis["values"])
    positions = {v: (v if numeric else i) for i, v in enumerate(axis["values"])}
    for ax, panel in zip(axes.flat, panels):
        for p, line in metric_names:
            if p != panel:
                continue
            groups: dict[tuple, list] = {}
            for r in rows:
                groups.setdefault(tuple(r["values"][k] for k in others), []).append(r)
            for group, members in groups.items():
                xs = [positions[r["values"][axis["key"]]] for r in members]
                ys = [r["metrics"].get((p, line), np.nan) if r["ok"] else np.nan for r in members]
                suffix = "" if not others else " (" + ", ".join(f"{k}={v}" for k, v in zip(others, group)) + ")"
                ax.plot(xs, ys, "o-", ms=4, label=f"{line}{suffix}")
                bad = [x for x, r in zip(xs, members) if not r["ok"]]
                if bad:
                    ax.plot(bad, [0] * len(bad), "x", color="red", ms=9, label="failed point")
        ax.set_title(panel, fontsize=9)
        ax.set_xlabel(axis["label"] or axis["key"])
        if not numeric:
            ax.set_xticks(range(len(axis["values"])), [str(v) for v in axis["values"]], rotation=30)
        elif min(axis["values"]) > 0 and max(axis["values"]) > 20 * min(axis["values"]):
            ax.set_xscale("log")
        positive = [r["metrics"].get(m) for r in rows for m in metric_names if m[0] == panel and r["ok"]]
        if positive and all(v is not None and v > 0 for v in positive) and max(positive) > 20 * min(positive):
            ax.set_yscale("log")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(panels):]:
        ax.axis("off")
    fig.suptitle(f"{title}: sweep over {axis['label'] or axis['key']}")
    fig.set_layout_engine("tight")
    out.figure(fig, "sweep")
