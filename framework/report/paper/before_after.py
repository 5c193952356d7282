"""The before-and-after section: Fig. 5's one-draw claim beside the distribution over many draws."""

from __future__ import annotations

import math

from .common import md_table

STUDIES = ("before_after", "before_after_noisy")
FLOOR = 0.05  # an identified model within this of the true model's median error is at the feedback's floor


def _table(s: dict) -> str:
    rows = []
    for name, v in s["setups"].items():
        p, o, ratio = v["max_position_error_m"], v["max_orientation_error_rad"], v["ratio_to_nominal"]
        rows.append([name, p["median"], _interval(p), p["p05"], p["p95"], o["median"], o["p95"], ratio["median"],
                     ratio["p05"], f"{100 * v['non_physical_fraction']:.0f} %",
                     f"{100 * v['diverged_fraction']:.0f} %"])
    return md_table(["setup", "peak position error, median [m]", "its 95 % interval [m]", "p05 [m]", "p95 [m]",
                     "peak orientation error, median [rad]", "p95 [rad]", "ratio to nominal, median",
                     "ratio to nominal, p05", "non-physical estimates", "diverged runs"], rows)


def _median_bounds(p: dict) -> tuple[float, float]:
    """The median's 95 % confidence interval (``median_ci95``; a summary written without one: unbounded)."""
    low, high = p.get("median_ci95", (-math.inf, math.inf))
    return low, high


def _interval(p: dict) -> str:
    """The median's 95 % confidence interval as text: too few draws for one are "-"."""
    low, high = _median_bounds(p)
    return f"{low:.3g}-{high:.3g}" if math.isfinite(low) and math.isfinite(high) else "-"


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


def _learned(v: dict) -> str:
    """When a learning setup's model first changed, over its draws (``learned_fraction``, ``learned_at_s``)."""
    if "learned_fraction" not in v:
        return ""
    count = round(v["learned_fraction"] * v["draws"])
    if count == 0:
        return f"; its model never changed in its {v['draws']} draws"
    at = v["learned_at_s"]["median"]
    return (f"; its model first changed in {count} of its {v['draws']} draws"
            + (f", at a median {at:.2g} s" if math.isfinite(at) else ""))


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
        parts.append(text + _learned(v) + ".")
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


REALISTIC = "before_after_realistic"
TARGETS = {"ml_ratio": 100.0, "online_m": 1e-3, "true_over_nominal": 2.0, "nees": 0.9}  # issue 23's


def _median(v: dict, key: str = "max_position_error_m") -> float:
    return v[key]["median"]


def _find(setups: dict, **match) -> tuple[str, dict] | tuple[None, None]:
    """The first setup whose description matches (kind, trials, data, estimator, model)."""
    for name, v in setups.items():
        if all(v.get(k) == value for k, value in match.items()):
            return name, v
    return None, None


def _overlapping(setups: dict, names: list[str], interval) -> list[str]:
    """The pairs of ``names`` whose intervals of the peak error (``interval(max_position_error_m) -> (low, high)``)
    overlap (none: they separate)."""
    pairs = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            (la, ha), (lb, hb) = (interval(setups[x]["max_position_error_m"]) for x in (a, b))
            if not (ha < lb or hb < la):
                pairs.append(f"{a} and {b}")
    return pairs


def _realistic_verdicts(s: dict) -> list[str]:
    """Issue 23's targets, each computed from the summary (met or not, with the numbers)."""
    fb, out = s["feedback"], []
    met = lambda ok: "met" if ok else "not met"  # noqa: E731
    sc = fb.get("spacecraft_ekf")
    if sc is not None:
        setups = sc["setups"]
        ml, ml_v = _find(setups, kind="identified", trials="paper", estimator="ml", data="EM")
        paper, paper_v = _find(setups, kind="identified", trials="paper", estimator="paper")
        designed, designed_v = _find(setups, kind="identified", trials="designed")
        online, online_v = _find(setups, kind="online")
        if ml_v is not None:
            r = ml_v["ratio_to_nominal"]["median"]
            out.append(f"Flight suite and EKF: {ml}'s median ratio to nominal is {r:.0f} (target at least "
                       f"{TARGETS['ml_ratio']:.0f}: {met(r >= TARGETS['ml_ratio'])}).")
        chain = [("nominal", setups["nominal"]), (paper, paper_v), (ml, ml_v), (designed, designed_v)]
        chain = [(n, v) for n, v in chain if v is not None]
        ordered = all(_median(a) > _median(b) for (_, a), (_, b) in zip(chain, chain[1:]))
        out.append(f"The medians order as {' > '.join(n for n, _ in chain)}: {met(ordered)} "
                   f"({', '.join(f'{_median(v):.2g} m' for _, v in chain)}).")
        if online_v is not None:
            m = _median(online_v)
            out.append(f"{online}'s median peak error is {m:.2g} m (target at most {TARGETS['online_m'] * 1e3:g} mm: "
                       f"{met(m <= TARGETS['online_m'])}); nominal's is {_median(setups['nominal']):.2g} m"
                       f"{_learned(online_v)}. Its median RMS error is {_median(online_v, 'rms_position_error_m'):.2g} m "
                       "against nominal's "
                       f"{_median(setups['nominal'], 'rms_position_error_m'):.2g} m: what it learns during the run. "
                       "How early the task's readings can determine the payload at all: "
                       "benchmarks/online_information.py (the Cramér-Rao bound against time).")
    t3, kalman = fb.get("table3_ekf"), fb.get("table3_kalman")
    if t3 is not None:
        setups = t3["setups"]
        r = setups["true"]["ratio_to_nominal"]["median"]
        before = f", against {kalman['setups']['true']['ratio_to_nominal']['median']:.2g} with the kinematic filter" \
            if kalman is not None else ""
        out.append(f"Table 3 noise and EKF: the true model is {r:.3g} times better than nominal (median ratio; target "
                   f"at least {TARGETS['true_over_nominal']:g}{before}: {met(r >= TARGETS['true_over_nominal'])}).")
        named = ["nominal"] + [n for n, v in setups.items() if v["kind"] == "identified"]
        medians = _overlapping(setups, named, _median_bounds)
        spreads = _overlapping(setups, named, lambda p: (p["p05"], p["p95"]))
        out.append("The identified models' median peak errors separate from nominal's and from each other beyond the "
                   "draws' sampling error (their 95 % confidence intervals disjoint)"
                   + (": met" if not medians else f": not met ({'; '.join(medians)} overlap)")
                   + "; their draws' 5th-95th percentile spreads " + ("separate too." if not spreads else
                                                                        f"overlap for {'; '.join(spreads)}."))
        online, online_v = _find(setups, kind="online")
        paper, paper_v = _find(setups, kind="identified", trials="paper", estimator="paper")
        if online_v is not None and paper_v is not None:
            out.append(f"{online}'s median peak error {_median(online_v):.2g} m against {paper}'s "
                       f"{_median(paper_v):.2g} m (target at or below: {met(_median(online_v) <= _median(paper_v))})"
                       f"{_learned(online_v)}.")
    diverged = [f"{label} {name} ({100 * v['diverged_fraction']:.0f} %)" for label, part in fb.items()
                for name, v in part["setups"].items() if v["diverged_fraction"] > 0]
    out.append("No setup has a diverged run: " + ("met." if not diverged else f"not met ({', '.join(diverged)})."))
    for label, part in fb.items():
        f = part["nees_in_band_fraction"]
        if f is not None:
            out.append(f"{label}: the true model's filter's NEES is in its 95 % band on {100 * f:.1f} % of the steps "
                       f"(target at least {100 * TARGETS['nees']:.0f} %: {met(f >= TARGETS['nees'])}).")
    return out


def realistic(s: dict) -> list[str]:
    """The realistic loop's part: a table per feedback setup and the targets' verdicts."""
    text = [f"{s['title']} (study {REALISTIC}: {s['draws']} draws, {s['run_time_s']:.0f} s).", ""]
    for label, part in s["feedback"].items():
        text += [f"Feedback {label} ({part['suite']} suite, {part['estimator']} estimator, {part['rate_hz']:g} Hz, "
                 f"{part['torque_sigma']:g} N m of actuator noise):", "", _table(part), ""]
    return text + [" ".join(_realistic_verdicts(s)), "", f"![before and after]({REALISTIC}/before_after.png)", ""]


def section(summaries: dict) -> str:
    present = [stem for stem in STUDIES if stem in summaries]
    if not present and REALISTIC not in summaries:
        return ""
    text = ["## Before and after identification, over many draws", ""]
    for stem in present:
        s = summaries[stem]
        verdicts = [_feedback(s), _one_draw(s, summaries.get("fig5")), _ordering(s), _adaptive(s)]
        text += [f"{s['title']} (study {stem}: {s['draws']} draws, {s['run_time_s']:.0f} s).", "", _table(s),
                 " ".join(v for v in verdicts if v), "",
                 f"![before and after]({stem}/before_after.png)", ""]
    if REALISTIC in summaries:
        text += realistic(summaries[REALISTIC])
    return "\n".join(text)
