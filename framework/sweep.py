"""Sweeps: one study run at many points of its config, in parallel, tabulated across the points.

A config declares a sweep with ``[[sweep.axes]]`` tables, each a dotted
``key`` into the config (``sensors.sigma.v_B``, ``robot.payload.mass``,
``controllers.0.name``: a number indexes a list of tables) and the ``values``
it takes. The points are the grid of all axes (``mode = "grid"``) or the
axes zipped (``mode = "zip"``). Every point is checked before anything runs.

Points run on local processes (``workers``) or on a Dask distributed cluster
(``scheduler``): each point is a self-contained task that returns its summary
and its output files, so the results are identical whatever runs them (each
point carries its own seed in its config). A point that fails is reported
with its values and its error; the others complete and the table marks it.
"""

from __future__ import annotations

import copy
import itertools
import os
import shutil
import tempfile
import traceback
from pathlib import Path

import numpy as np

from .config import Key, check, dump_toml
from .errors import ConfigError, FrameworkError
from .output import Table
from .progress import Progress, say

SCHEMA = {
    "axes": Key("tables", doc="what varies: a list of {key, values, label}",
                item={"key": Key("str", doc="dotted path of a config value"),
                      "values": Key("list", doc="the values it takes"),
                      "label": Key("str", "", doc="axis label for plots (default: the key)")}),
    "mode": Key("str", "grid", choices=("grid", "zip"), doc="all combinations of the axes, or the axes side by side"),
    "metrics": Key("strs", None, doc="headline metrics to tabulate, as 'panel / line' (default: all)"),
}


class SweepFailure(FrameworkError):
    """Some points of a sweep failed; their results are written and marked, the summary is attached."""

    def __init__(self, message: str, summary: dict):
        super().__init__(message)
        self.summary = summary


def set_dotted(data: dict, key: str, value, where: str) -> None:
    """Set ``data[a][b]...`` for ``key = "a.b..."``; a number indexes a list of tables."""
    parts = key.split(".")
    node = data
    for depth, part in enumerate(parts[:-1]):
        if isinstance(node, list):
            if not part.isdigit() or int(part) >= len(node):
                raise ConfigError(f"{where}: sweep key {key!r}: {'.'.join(parts[:depth])} has {len(node)} entries, "
                                  f"{part!r} is not an index of one")
            node = node[int(part)]
        else:
            node = node.setdefault(part, {})
        if not isinstance(node, (dict, list)):
            raise ConfigError(f"{where}: sweep key {key!r}: {'.'.join(parts[:depth + 1])} is a value, not a table")
    last = parts[-1]
    if isinstance(node, list):
        if not last.isdigit() or int(last) >= len(node):
            raise ConfigError(f"{where}: sweep key {key!r}: no entry {last!r}")
        node[int(last)] = value
    else:
        node[last] = value


def points(sweep: dict, where: str) -> list[dict]:
    """Every point as ``{key: value}`` in axis order."""
    axes = sweep["axes"]
    if not axes:
        raise ConfigError(f"{where} [sweep]: no axes")
    keys = [a["key"] for a in axes]
    if sweep["mode"] == "zip":
        lengths = {len(a["values"]) for a in axes}
        if len(lengths) != 1:
            raise ConfigError(f"{where} [sweep]: mode 'zip' needs axes of equal length, got {[len(a['values']) for a in axes]}")
        combos = zip(*[a["values"] for a in axes])
    else:
        combos = itertools.product(*[a["values"] for a in axes])
    return [dict(zip(keys, combo)) for combo in combos]


def point_label(values: dict) -> str:
    return ", ".join(f"{k} = {v}" for k, v in values.items())


def check_points(data: dict, schema: dict, path: Path, sweep: dict) -> list[tuple[dict, dict]]:
    """The checked config of every point (errors name the point), paired with its values.

    Each config carries its own TOML text (``_text``), written as the point's ``config.toml``.
    """
    out = []
    for k, values in enumerate(points(sweep, str(path))):
        raw = copy.deepcopy(data)
        where = f"{path} (sweep point {k + 1}: {point_label(values)})"
        for key, value in values.items():
            set_dotted(raw, key, value, where)
        config = check(raw, schema, where, path.parent)
        config["_source"] = str(path)
        config["_text"] = (f"# sweep point {k + 1} of {path}: {point_label(values)}\n"
                           f"# (relative paths are relative to {path.parent})\n" + dump_toml(raw))
        out.append((values, config))
    return out


# --- running points -------------------------------------------------------------------


def run_point(config: dict) -> dict:
    """Run one point in a private folder; return its summary and files, or the error (never raises)."""
    from .studies import run_config

    previous = os.environ.get("FFSR_QUIET")
    os.environ["FFSR_QUIET"] = "1"  # a point's own progress lines would interleave with the sweep's
    folder = Path(tempfile.mkdtemp(prefix="ffsr-point-"))
    try:
        summary = run_config(config, folder / "out", quiet=True, config_text=config.get("_text"))
        files = {p.name: p.read_bytes() for p in (folder / "out").iterdir() if p.is_file()}
        return {"ok": True, "summary": summary, "files": files}
    except FrameworkError as exc:
        return {"ok": False, "error": str(exc)}
    except Exception as exc:  # a bug or a crash inside the study: keep the traceback for the report
        return {"ok": False, "error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
    finally:
        shutil.rmtree(folder, ignore_errors=True)
        if previous is None:
            os.environ.pop("FFSR_QUIET", None)
        else:
            os.environ["FFSR_QUIET"] = previous


def execute(configs: list[dict], workers: int, scheduler: str | None, label: str, quiet: bool = False) -> list[dict]:
    """Run every config; results in input order."""
    progress = Progress(len(configs), f"[{label}] sweep points", quiet=quiet)
    results: list[dict | None] = [None] * len(configs)

    def collect(futures: dict, as_completed) -> None:
        for future in as_completed(futures):
            k = futures[future]
            try:
                results[k] = future.result()
            except Exception as exc:  # the worker process died (killed, crashed)
                results[k] = {"ok": False, "error": f"worker failed: {type(exc).__name__}: {exc}"}
            progress.step()

    if scheduler:
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise ConfigError("--scheduler needs Dask distributed: pip install 'dask[distributed]' (or the 'dask' extra)") from None
        try:
            client = Client(scheduler, timeout="10s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
        with client:
            collect({client.submit(run_point, c, pure=False): k for k, c in enumerate(configs)}, as_completed)
    elif workers > 1 and len(configs) > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from multiprocessing import get_context

        with ProcessPoolExecutor(min(workers, len(configs)), mp_context=get_context("spawn")) as pool:
            collect({pool.submit(run_point, c): k for k, c in enumerate(configs)}, as_completed)
    else:
        for k, c in enumerate(configs):
            results[k] = run_point(c)
            progress.step()
    return results


# --- reporting ------------------------------------------------------------------------


def run_sweep(path: Path, data: dict, schema: dict, module, out, workers: int, scheduler: str | None,
              quiet: bool) -> dict:
    """Run a sweep config into the open :class:`~framework.output.Output` ``out``; returns the summary body."""
    sweep = check(data.pop("sweep"), SCHEMA, f"{path} [sweep]", path.parent)
    pairs = check_points(data, schema, path, sweep)
    if not quiet:
        say(f"[{path.stem}] sweep of {len(pairs)} points over {', '.join(a['key'] for a in sweep['axes'])} "
            f"({'Dask at ' + scheduler if scheduler else f'{workers} local worker(s)'})")
    results = execute([c for _, c in pairs], workers, scheduler, path.stem, quiet)
    metric_names: list[tuple[str, str]] = []
    rows = []
    for k, ((values, _), result) in enumerate(zip(pairs, results)):
        folder = f"points/{k + 1:03d}"
        metrics = {}
        if result["ok"]:
            for name, data_ in result["files"].items():
                target = out.path(f"{folder}/{name}")
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data_)
            metrics = module.metrics(result["summary"]) if hasattr(module, "metrics") else {}
            for name in metrics:
                if name not in metric_names:
                    metric_names.append(name)
        rows.append({"index": k + 1, "values": values, "ok": result["ok"], "error": result.get("error"),
                     "traceback": result.get("traceback"), "folder": folder if result["ok"] else None,
                     "metrics": metrics})
    if sweep["metrics"] is not None:
        wanted = set(sweep["metrics"])
        unknown = wanted - {f"{p} / {l}" for p, l in metric_names}
        if unknown and any(r["ok"] for r in rows):
            raise ConfigError(f"{path} [sweep] key 'metrics': unknown {sorted(unknown)}; this study reports: "
                              f"{', '.join(f'{p} / {l}' for p, l in metric_names)}")
        metric_names = [m for m in metric_names if f"{m[0]} / {m[1]}" in wanted]
    keys = [a["key"] for a in sweep["axes"]]
    table = Table(["point", *keys, "status", *[f"{p} / {l}" for p, l in metric_names]],
                  title=f"Sweep over {', '.join(keys)}")
    for r in rows:
        status = "ok" if r["ok"] else f"FAILED: {r['error']}"
        table.add(r["index"], *[r["values"][k] for k in keys], status,
                  *[r["metrics"].get(m, float("nan")) for m in metric_names])
    out.table(table, "sweep")
    if metric_names:
        _plot(sweep, rows, metric_names, out, path.stem)
    failed = [r for r in rows if not r["ok"]]
    summary = {"sweep": {"axes": sweep["axes"], "mode": sweep["mode"]},
               "points": [{**r, "metrics": {f"{p} / {l}": v for (p, l), v in r["metrics"].items()}} for r in rows],
               "failed_points": len(failed)}
    return summary


def _plot(sweep, rows, metric_names, out, title):
    import matplotlib.pyplot as plt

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
    fig.tight_layout()
    out.figure(fig, "sweep")
