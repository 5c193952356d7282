"""The Table 2 section: identification without noise, the rank and the solution after each trial."""

from __future__ import annotations

import math

from .common import md_table, truth


def recovered(values: dict, true: dict, columns, rtol: float = 1e-3) -> list[str]:
    """The columns whose value is within ``rtol`` of the truth (finite)."""
    return [c for c in columns if isinstance(values[c], (int, float)) and math.isfinite(values[c])
            and abs(values[c] - true[c]) <= rtol * abs(true[c])]


def _listed(names: list[str]) -> str:
    return ", ".join(names) if names else "none"


def _row_comparison(after: str, ours: list[str], theirs: list[str], columns) -> str:
    if ours == theirs:
        return f"after {after} both recover {_listed(ours)}"
    return (f"after {after} the paper's solution recovers {_listed(theirs)} of {', '.join(columns)}, "
            f"ours {_listed(ours)}")


def _verdicts(s: dict, reference: dict, summaries: dict) -> str:
    cols = reference["columns"]
    true = truth(s["methods"]["MC"])
    steps = [st for st in s["sequences"][0]["steps"] if st["method"] == "MC"]
    pairs = [(ref["after"], recovered(st["minimum_norm_solution"], true, cols), recovered(ref, true, cols))
             for st, ref in zip(steps, reference["rows"])]
    same = [after for after, ours, theirs in pairs if ours == theirs]
    differ = [(a, o, t) for a, o, t in pairs if o != t]
    text = (f"**Ranks.** Ours are {', '.join(str(st['rank']) for st in steps)} after each trial (the paper prints "
            "no ranks). ")
    if same:
        text += f"**What matches.** The printed parameters that each solution recovers (within 0.1 %) agree " \
                f"after {', '.join(same)}. "
    if differ:
        rows = "; ".join(_row_comparison(a, o, t, cols) for a, o, t in differ)
        text += "**What differs.** " + rows[0].upper() + rows[1:] + ". "
        determined_but_wrong = sorted({c for _, o, t in differ for c in o if c not in t})
        if determined_but_wrong:
            text += (f"Our data determine {', '.join(determined_but_wrong)} where the paper prints values far from "
                     "the truth; a solve of a singular system leaves the determined parameters accurate, so a "
                     "pseudo-inverse of our singular normal matrix does not explain the paper's pattern, and we do "
                     "not claim it does. ")
    return text + _reconstruction(summaries)


def _reconstruction(summaries: dict) -> str:
    """What the reconstruction study found about rows 2-4 over every reading it enumerates."""
    r = summaries.get("reconstruction")
    if not r:
        return ""
    best, rows = r["best_value"], len(r["paper_classes"])
    return (f"Over the {r['readings_enumerated']} readings of the robot the reconstruction study enumerates, the "
            f"best reading on that check matches the paper's determined parameters in "
            f"{best['table2_determined'] * rows:.0f} of {rows} rows, and the best on the next prints the paper's "
            f"classes of values (right, huge, other) by an emulated normal-equation solve in "
            f"{best['table2_solve'] * rows:.0f} of {rows}; what else those readings fail is in the section Our "
            "reconstruction. ")


def _short_sequence(s: dict, reference: dict) -> str:
    short = next((q for q in s["sequences"][1:] if "short" in q["name"]), None)
    if short is None:
        return ""
    ranks = [st["rank"] for st in short["steps"] if st["method"] == "MC"]
    full = next((k + 1 for k, r in enumerate(ranks) if r == 10), None)
    stated = reference["short_sequence_full_after"]
    verdict = "as the paper states" if full == stated else f"the paper states its motion {stated}"
    at = f"full at its motion {full}" if full else "never full"
    return (f"The short sequence ({', '.join(short['trials'])}) reaches rank {' -> '.join(map(str, ranks))} (MC), "
            f"{at}, {verdict}.")


def section(s: dict, summaries: dict, reference: dict) -> str:
    ref = reference["table2"]
    cols = ref["columns"]
    steps = [st for st in s["sequences"][0]["steps"] if st["method"] == "MC"]
    em_steps = [st for st in s["sequences"][0]["steps"] if st["method"] == "EM"]
    rows = []
    for st, em, row in zip(steps, em_steps, ref["rows"]):
        ours = st["minimum_norm_solution"]
        rows.append([row["after"], f"{st['rank']} / {em['rank']}", *[ours[c] for c in cols], *[row[c] for c in cols]])
    text = ["## Table 2: identification without noise (MC)", "",
            "Rank of the stacked regressor (MC / EM) and the solution after each trial, ours beside the paper's. "
            "Where the rank is short, our numbers are the minimum-norm solution, marked, not an estimate.", "",
            md_table(["after", "rank MC / EM", *[f"{c} ours" for c in cols], *[f"{c} paper" for c in cols]], rows,
                     tiny=1e-9), _verdicts(s, ref, summaries)]
    short = _short_sequence(s, ref)
    if short:
        text += ["", short]
    text += ["", "![rank and singular values after each trial](table2/rank.png)", ""]
    return "\n".join(text)
