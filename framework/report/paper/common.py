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




def model_source(model: str, identified: dict | None, link: str, reference: dict | None = None) -> str:
    """Where a control study's model of the payload ``link`` comes from, in a few words: ``true`` (the plant's
    ``[robot.payload]``), ``nominal`` (the robot file's link) or ``identified`` (``identified`` is a tracking
    summary's ``identified`` block: an identification study's estimate, a robot file, or numbers given in the
    config; those equal to the paper's printed Table 3 estimate in ``reference`` are named so)."""
    if model == "true":
        return f"the plant's {link} ([robot.payload])"
    if model == "nominal":
        return f"the robot file's {link} (no object)"
    if model != "identified" or not identified:
        return model
    source = str(identified.get("source", ""))
    if source == "config":
        text = "given in the config ([identified] mass, com, inertia)"
        for method in ("MC", "EM"):
            printed = ((reference or {}).get("table3") or {}).get(method)
            if printed and _same_as_printed(identified, printed):
                text = f"the paper's printed Table 3 {method} estimate, given in the config"
    elif source.endswith(".urdf"):
        text = f"the {link} of {source.rsplit('/', 1)[-1]}"
    else:
        study = source.rsplit("/", 2)[-2] if source.count("/") >= 1 else source
        text = f"our {identified.get('method', '')} estimate of study {study} (its seeded noise draw)"
    if identified.get("inertia_projected") is not None:
        text += ", projected to its nearest physical body"
    if identified.get("filled_from_nominal"):
        text += f", {', '.join(identified['filled_from_nominal'])} from the robot file"
    return text


def _same_as_printed(identified: dict, printed: dict) -> bool:
    """Whether an estimate's printed parameters (m, a1, I11, I22, I33) are the paper's, to its printed digits."""
    I, com = identified["inertia"], identified["com"]
    ours = {"m": identified["mass"], "a1": com[0], "I11": I[0][0], "I22": I[1][1], "I33": I[2][2]}
    return all(abs(ours[k] - v) <= 1e-9 * max(1.0, abs(v)) for k, v in printed.items() if k in ours)


def models(s: dict, reference: dict | None = None) -> str:
    """Where each model of a control study's summary comes from, one sentence."""
    used = dict.fromkeys(c["model"] for c in s["controllers"].values())
    return "Models: " + "; ".join(f"{m}, {model_source(m, s.get('identified'), s['payload_link'], reference)}"
                                  for m in used) + "."
