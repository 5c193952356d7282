"""What the sections of results/README.md share: number formats, Markdown tables, parameter blocks."""

from __future__ import annotations

import math

from ...output import Table


def pct(v) -> str:
    return "" if v is None else f"{v:+.1f} %"


def md_table(header: list[str], rows: list[list], tiny: float = 0.0) -> str:
    return Table(header, rows, tiny=tiny).markdown()


def error_percent(value, truth):
    return None if truth == 0 or value is None or (isinstance(value, float) and math.isinf(value)) else \
        100.0 * (value - truth) / truth


def physical(block: dict) -> dict:
    est = block["estimate"]
    I = est["inertia"]
    return {"m": est["mass"], "a1": est["com"][0], "a2": est["com"][1], "a3": est["com"][2], "I11": I[0][0],
            "I12": I[0][1], "I13": I[0][2], "I22": I[1][1], "I23": I[1][2], "I33": I[2][2]}


def truth(block: dict) -> dict:
    return physical({"estimate": block["truth"]})


