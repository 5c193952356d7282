"""Sweeps: the points of a config that declares ``[sweep]`` (no running, no writing).

A config declares a sweep with ``[[sweep.axes]]`` tables, each a dotted
``key`` into the config (``sensors.sigma.v_B``, ``robot.payload.mass``,
``controllers.0.name``: a number indexes a list of tables) and the ``values``
it takes. The points are the grid of all axes (``mode = "grid"``) or the
axes zipped (``mode = "zip"``). Every point is checked before anything runs.

Running the points is :mod:`framework.runner`'s (local processes or Dask);
their table and plot are :mod:`framework.report.sweep`'s.
"""

from __future__ import annotations

import copy
import itertools
import math
from pathlib import Path

from .config import Key, check
from .errors import ConfigError

SCHEMA = {
    "axes": Key("tables", doc="what varies: a list of {key, values, label}",
                item={"key": Key("str", doc="dotted path of a config value"),
                      "values": Key("list", doc="the values it takes"),
                      "label": Key("str", "", doc="axis label for plots (default: the key)")}),
    "mode": Key("str", "grid", choices=("grid", "zip"), doc="all combinations of the axes, or the axes side by side"),
    "metrics": Key("strs", None, doc="headline metrics to tabulate, as 'panel / line' (default: all)"),
    "point_figures": Key("bool", False, doc="also write each point's figures (its tables and summary always)"),
}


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


def count_points(sweep: dict, where: str) -> int:
    """How many points the sweep has (without making them; a grid's is the product of its axes' lengths)."""
    lengths = [len(a["values"]) for a in sweep["axes"]]
    if not lengths:
        raise ConfigError(f"{where} [sweep]: no axes")
    return min(lengths) if sweep["mode"] == "zip" else math.prod(lengths)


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

    Each config carries the point's data as written (``_raw``: the config with the point's values set), of
    which the runner writes the point's ``config.toml``. The study kind and its name are not swept.
    """
    for axis in sweep["axes"]:
        if axis["key"].split(".")[0] in ("study", "name", "needs"):
            raise ConfigError(f"{path} [sweep] axis {axis['key']!r}: the study kind, its name and needs are not swept "
                              "(one sweep is one study kind: write a config per kind)")
    out = []
    for k, values in enumerate(points(sweep, str(path))):
        raw = copy.deepcopy(data)
        where = f"{path} (sweep point {k + 1}: {point_label(values)})"
        for key, value in values.items():
            set_dotted(raw, key, value, where)
        config = check(raw, schema, where, path.parent)
        config["_source"] = str(path)
        config["_raw"] = raw
        out.append((values, config))
    return out
