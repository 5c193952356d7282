"""The Table 3 section: identification under the paper's sensor noise (and the shared noisy-table layout)."""

from __future__ import annotations

from ...studies.identification import SIGNAL_TEXT
from .common import error_percent, md_table, pct, physical, truth

PARAMS5 = ("m", "a1", "I11", "I22", "I33")


def noise_table(s: dict, heading: str, reference: dict) -> str:
    """Ours (one seeded draw and the Monte Carlo statistics) beside the paper's draw, per method and parameter."""
    cols = reference["columns"]
    mc = s.get("monte_carlo")
    rows = []
    for method, block in s["methods"].items():
        ours, true = physical(block), truth(block)
        theirs = reference.get(method)
        for c in cols:
            stats = mc["methods"][method]["parameters"].get(c) if mc else None
            rows.append([method, c, true[c], ours[c], pct(error_percent(ours[c], true[c])),
                         "" if not theirs else theirs[c], "" if not theirs else pct(error_percent(theirs[c], true[c])),
                         "" if not theirs else pct(reference[f"{method}_error_percent"][c]),
                         "" if not stats else f"{stats['rms_error_percent']:.1f} %",
                         "" if not stats else f"{stats['median_abs_error_percent']:.1f} %",
                         "" if not stats else f"{stats['p90_abs_error_percent']:.1f} %",
                         "" if not stats else f"{stats['median_error_percent']:+.1f} %"])
    header = ["method", "parameter", "true", "ours (seed %d)" % s["noise_seed"], "ours error", "paper", "paper error",
              "paper error (printed)", f"our RMS error ({mc['draws']} draws)" if mc else "RMS", "our median |error|",
              "our 90th percentile |error|", "our median error"]
    return "\n".join([f"## {heading}", "", md_table(header, rows)])


def _ranked(stats: dict, key: str) -> str:
    """Parameters from best to worst by ``stats[name][key]`` (percent)."""
    order = sorted(stats, key=lambda n: stats[n][key])
    return " < ".join(f"{n} ({stats[n][key]:.0f} %)" for n in order)


def paper_errors(s: dict, reference: dict, method: str) -> dict:
    """The paper's draw's errors, recomputed as (estimate - true) / true, in percent."""
    true = truth(s["methods"][method])
    return {c: error_percent(reference[method][c], true[c]) for c in reference["columns"]}


def _worst_two(errors: dict) -> list[str]:
    return sorted(errors, key=lambda c: -abs(errors[c]))[:2]


def _ranking(s: dict, stats: dict, reference: dict) -> str:
    ours = {m: _worst_two({c: stats[m][c]["rms_error_percent"] for c in PARAMS5}) for m in stats}
    theirs = {m: _worst_two(paper_errors(s, reference, m)) for m in stats}
    same = [m for m in stats if set(ours[m]) == set(theirs[m])]
    verdict = (f"**What matches.** The two worst parameters agree for {' and '.join(same)}. " if same else
               "**What differs.** The two worst parameters agree for neither method. ")
    return (f"Ranked by RMS error over {s['monte_carlo']['draws']} draws, MC: "
            f"{_ranked(stats['MC'], 'rms_error_percent')}; EM: {_ranked(stats['EM'], 'rms_error_percent')}. Our two "
            f"worst are {' and '.join(ours['MC'])} (MC) and {' and '.join(ours['EM'])} (EM); the paper's draw errs "
            f"most on {' and '.join(theirs['MC'])} (MC) and {' and '.join(theirs['EM'])} (EM). " + verdict)


def _size(s: dict, stats: dict, reference: dict, summaries: dict) -> str:
    larger = {m: [c for c in PARAMS5 if stats[m][c]["rms_error_percent"] > abs(paper_errors(s, reference, m)[c])]
              for m in stats}
    biased = {m: [c for c in PARAMS5 if abs(stats[m][c]["median_error_percent"])
                  > 0.5 * stats[m][c]["median_abs_error_percent"]] for m in stats}
    text = (f"Our RMS error exceeds the paper's single-draw error on {len(larger['MC'])} of 5 parameters (MC) and "
            f"{len(larger['EM'])} of 5 (EM); for {len(biased['MC'])} (MC) and {len(biased['EM'])} (EM) the median "
            "error is more than half the median |error| (the errors are heavy-tailed, so medians, not means): least "
            "squares on a regressor built from noisy measurements (errors in variables) is biased, not only "
            "scattered. ")
    bound = (summaries.get("estimators") or {}).get("bound", {}).get("MC")
    if bound:
        below = [c for c in PARAMS5 if bound["percent"][c] is not None
                 and abs(paper_errors(s, reference, "MC")[c]) < bound["percent"][c]]
        text += (f"The paper's MC draw is below one standard deviation of the Cramér-Rao bound of the MC data "
                 f"(base velocities only) of our reconstruction of its trials on {len(below)} of 5 parameters"
                 + (f" ({', '.join(below)})" if below else "") + " (study estimators). " + _designed(summaries))
    return text


def _designed(summaries: dict) -> str:
    """The bound is a property of the trials: how much designed motions within the same peaks lower it."""
    exc = (summaries.get("excitation") or {}).get("worst_bound_percent")
    if not exc:
        return ""
    factors = [w["reference"] / w["designed"] for w in exc.values()]
    return ("That bound is a property of our reconstructed trials, not of the sensors alone: designed motions "
            f"within the same peaks lower the worst bound {min(factors):.0f}-{max(factors):.0f} times (study "
            "excitation). ")


def _methods(s: dict, stats: dict) -> str:
    better = [c for c in PARAMS5 if stats["MC"][c]["rms_error_percent"] < stats["EM"][c]["rms_error_percent"]]
    text = ("The paper finds MC better than EM; " + (
        "so do we, for every parameter. " if len(better) == 5 else
        f"here MC has the smaller RMS error for {', '.join(better)} only. " if better else
        "here EM has the smaller RMS error for every parameter. "))
    budget = s.get("error_budget")
    if budget:
        worst = {m: max((src for src in budget["sources"] if src != "none"),
                        key=lambda src: budget["sources"][src]["rms_error_percent"][m]["m"]) for m in s["methods"]}
        text += ("The error budget says why: the largest error on m comes from "
                 + "; ".join(f"{m}: the {SIGNAL_TEXT[src]}" for m, src in worst.items()) + ". ")
    ratio_v = s["noise_sigma"]["v_B"] / s["signal_peaks"]["v_B"]
    ratio_a = s["noise_sigma"]["a_B"] / s["signal_peaks"]["a_B"]
    return text + (f"In our reconstruction of the trials the base velocity noise is {100 * ratio_v:.0f} % of the "
                   f"base's peak velocity and the base acceleration noise {100 * ratio_a:.0f} % of its peak "
                   f"acceleration; either enters the equations multiplied by the {s['base_mass_kg']:.0f} kg base "
                   f"and its {s['base_to_unknown_m']:.1f} m lever arm to the object.")


def section(s: dict, summaries: dict, reference: dict) -> str:
    ref = reference["table3"]
    mc = s["monte_carlo"]
    stats = {m: {c: mc["methods"][m]["parameters"][c] for c in PARAMS5} for m in mc["methods"]}
    text = [noise_table(s, "Table 3: identification under the paper's sensor noise", ref),
            _ranking(s, stats, ref) + _size(s, stats, ref, summaries) + _methods(s, stats)
            + " The paper's motions, fit degree and sample times are not given; ours are reconstructions (docs/conventions.md, "
            "Reconstruction choices).",
            "", "![Monte Carlo errors](table3/monte_carlo.png)", "",
            "![error budget by noise source](table3/error_budget.png)", "",
            "![a noisy record, its polynomial fit and the five samples](table3/fit_example.png)", ""]
    return "\n".join(text)
