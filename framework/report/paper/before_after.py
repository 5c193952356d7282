"""The before-and-after section: Fig. 5's one-draw claim beside the distribution over many draws."""

from __future__ import annotations

from .common import md_table

STUDIES = ("before_after", "before_after_noisy")
FLOOR = 0.05  # an identified model within this of the true model's median error is at the feedback's floor


def _table(s: dict) -> str:
    rows = []
    for name, v in s["setups"].items():
        p, o, ratio = v["max_position_error_m"], v["max_orientation_error_rad"], v["ratio_to_nominal"]
        rows.append([name, p["median"], p["p05"], p["p95"], o["median"], o["p95"], ratio["median"], ratio["p05"],
                     f"{100 * v['non_physical_fraction']:.0f} %", f"{100 * v['diverged_fraction']:.0f} %"])
    return md_table(["setup", "peak position error, median [m]", "p05 [m]", "p95 [m]",
                     "peak orientation error, median [rad]", "p95 [rad]", "ratio to nominal, median",
                     "ratio to nominal, p05", "non-physical estimates", "diverged runs"], rows)


def _one_draw(s: dict, fig5: dict | None) -> str:
    """Fig. 5's single seeded draw set beside the distribution of the same procedure (the paper's LS, MC data)."""
    paper = next((v for v in s["setups"].values() if v["kind"] == "identified" and v["estimator"] == "paper"
                  and v["trials"] == "paper" and v["data"] == "MC"), None)
    ideal = s["feedback"]["suite"] == "ideal" and not s["feedback"]["delay_s"]
    if fig5 is None or paper is None or "identified" not in fig5["controllers"] or not ideal:
        return ""  # Fig. 5's loop is the ideal one
    one, nominal = fig5["controllers"]["identified"], fig5["controllers"]["nominal"]
    ratio = nominal["max_position_error_m"] / max(one["max_position_error_m"], 1e-300)
    p = paper["max_position_error_m"]
    inside = p["p05"] <= one["max_position_error_m"] <= p["p95"]
    return (f"Fig. 5 shows one draw: the paper's least squares on its trials (MC data) cut the peak hand error from "
            f"{nominal['max_position_error_m']:.2g} m to {one['max_position_error_m']:.2g} m ({ratio:.0f} times; study "
            f"fig5, our seed). Over {s['draws']} draws the same procedure gives a median of {p['median']:.2g} m "
            f"(5th-95th percentile {p['p05']:.2g}-{p['p95']:.2g} m, a median ratio to nominal of "
            f"{paper['ratio_to_nominal']['median']:.0f}); Fig. 5's draw is "
            f"{'inside' if inside else 'outside'} that range.")


def _ordering(s: dict) -> str:
    """Whether nominal > paper LS > ML > designed trials holds for the medians, computed."""
    setups = s["setups"]
    chain = [("nominal", setups.get("nominal"))]
    for label, test in (("the paper's least squares", lambda v: v["estimator"] == "paper" and v["trials"] == "paper"),
                        ("maximum likelihood", lambda v: v["estimator"] == "ml" and v["trials"] == "paper"),
                        ("designed trials", lambda v: v["trials"] == "designed")):
        found = [v for v in setups.values() if v["kind"] == "identified" and test(v)]
        if found:
            chain.append((label, min(found, key=lambda v: v["max_position_error_m"]["median"])))
    medians = [(label, v["max_position_error_m"]["median"]) for label, v in chain if v is not None]
    broken = [f"{a} ({x:.2g} m) is not above {b} ({y:.2g} m)" for (a, x), (b, y) in zip(medians, medians[1:])
              if not x > y]
    order = " > ".join(label for label, _ in medians)
    text = (f"The medians order as {order}." if not broken else
            f"The ordering {order} does not hold: " + "; ".join(broken) + ".")
    floor = setups["true"]["max_position_error_m"]["median"]
    close = [label for label, m in medians[1:] if abs(m - floor) <= FLOOR * floor]
    if len(close) == len(medians) - 1 and close:
        text += (f" But every identified model's median is within {100 * FLOOR:.0f} % of the true model's own "
                 f"({floor:.2g} m): the feedback, not the estimate, sets the error.")
    return text


def _adaptive(s: dict) -> str:
    setups = s["setups"]
    parts = []
    for name, v in setups.items():
        if v["kind"] != "adaptive":
            continue
        p = v["max_position_error_m"]
        spread = f"{p['median']:.2g} m (95th percentile {p['p95']:.2g} m)"
        text = f"{name} (online identification, no trials, at {v['control_rate_hz']:g} Hz) " + (
            f"diverged in {100 * v['diverged_fraction']:.0f} % of its runs; its median peak error is {spread}"
            if v["diverged_fraction"] > 0 else f"has a median peak error of {spread}")
        for label, test in (("the paper's least squares", "paper"), ("maximum likelihood", "ml")):
            others = [o for o in setups.values() if o["kind"] == "identified" and o["estimator"] == test
                      and o["trials"] == "paper"]
            if others:
                best = min(o["max_position_error_m"]["median"] for o in others)
                text += f", {'below' if p['median'] < best else 'not below'} {label} on the paper's trials ({best:.2g} m)"
        parts.append(text + ".")
    return " ".join(parts)


def _feedback(s: dict) -> str:
    fb = s["feedback"]
    if fb["suite"] == "ideal" and not fb["delay_s"]:
        return "The controllers see the plant's exact state (the paper's loop)."
    rate = fb["rate_hz"]
    return (f"The controllers see the {fb['suite']} sensors through the {fb['estimator']} estimator at "
            f"{rate:g} Hz" + (f" with a {fb['delay_s']:g} s delay" if fb["delay_s"] else "") + "; the true model's "
            f"median peak error, {s['setups']['true']['max_position_error_m']['median']:.2g} m, is the floor the "
            "feedback noise sets.")


def section(summaries: dict) -> str:
    present = [stem for stem in STUDIES if stem in summaries]
    if not present:
        return ""
    text = ["## Before and after identification, over many draws", ""]
    for stem in present:
        s = summaries[stem]
        verdicts = [_feedback(s), _one_draw(s, summaries.get("fig5")), _ordering(s), _adaptive(s)]
        text += [f"{s['title']} (study {stem}: {s['draws']} draws, {s['run_time_s']:.0f} s).", "", _table(s),
                 " ".join(v for v in verdicts if v), "",
                 f"![before and after]({stem}/before_after.png)", ""]
    return "\n".join(text)
