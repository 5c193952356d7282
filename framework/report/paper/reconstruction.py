"""The reconstruction section: which reading of the paper's robot and trials we use, and why."""

from __future__ import annotations

from ...studies.reconstruction import PRINTED
from .common import md_table

SHOWN = 5  # candidates in the table (and the current and previous readings)


def _trials(c: dict) -> str:
    t = c["trials"]
    return f"{t['amplitude']:g} rad in {t['duration']:.3g} s, joint noise on {t['noise']} joint(s), degree {t['degree']}"


def _table(s: dict) -> str:
    shown = s["candidates"][:SHOWN]
    shown += [c for c in (s["current"], s["previous"]) if c is not None and c not in shown]
    rows = [[c["name"], _trials(c), *[c["checks"][k] for k in s["checks"]], c["score"],
             "{:.2f}-{:.2f}".format(*c.get("score_range", [c["score"]] * 2))] for c in shown]
    return md_table(["reading", "trials", *s["checks"], "score", "score, ties either way"], rows)


def _inferred(s: dict) -> str:
    """What the adopted reading changes against the previous one, check by check."""
    a, p = s["adopted"], s["previous"]
    if p is None:
        return ""
    gained = [k for k in s["checks"] if a["checks"][k] > p["checks"][k]]
    lost = [k for k in s["checks"] if a["checks"][k] < p["checks"][k]]

    def fmt(ks):
        return ", ".join(f"{k} {p['checks'][k]:.2f} -> {a['checks'][k]:.2f}" for k in ks) or "none"

    return (f"**What was inferred from which facts.** Against the reading used before ({p['name']}, {_trials(p)}; "
            f"score {p['score']:.2f}), the adopted one ({a['name']}, {_trials(a)}; score {a['score']:.2f}) gains on "
            f"{fmt(gained)} and loses on {fmt(lost)}. ")


def _unmet(s: dict) -> str:
    best = s["best_value"]
    text = ("**Facts no reading meets.** " + "; ".join(f"{k} (best {best[k]:.2f})" for k in s["unmet"]) + ". "
            if s["unmet"] else "**Every fact is met by some reading.** ")
    if s["conflicts"]:
        text += ("**Facts that conflict** (each met fully by some readings, never together): " + "; ".join(
            f"{c['checks'][0]} ({c['readings_meeting'][0]} readings) and {c['checks'][1]} "
            f"({c['readings_meeting'][1]})" for c in s["conflicts"]) + ". ")
    return text


def _null_space(s: dict) -> str:
    ns = s["table2_null_space"]
    counts = ns["undetermined_after_joints_2_3_4"]
    one_moment = sum(v for k, v in counts.items() if all(part in ("I11", "I22", "I33") for part in k.split(" / ")))
    mass = ns["m_or_a1_undetermined_in_rows_2_4"]
    text = (f"**Table 2, rows 2-4.** Of the {ns['readings']} readings whose MC rank first reaches 10 after joint 5, "
            f"{one_moment} leave exactly one principal moment (and no printed parameter besides) undetermined after "
            f"each of joints 2, 3 and 4; {len(mass)} leave m or a1 undetermined in all three rows")
    if mass:
        both = [m["name"] for m in mass if m["short_sequence"] >= 1 and m["three_axes"] >= 1]
        text += (f" ({', '.join(m['name'] for m in mass)}), of which {len(both) or 'none'} also meet"
                 f"{'s' if len(both) == 1 else ''} the short sequence and the three-axes statement")
    solve = s["best_value"]["table2_solve"]
    text += (f". A normal-equation solve of the paper's kind (double or single precision, or with the regressor "
             f"perturbed at an integrator's 1e-7) prints the paper's classes (right, huge, other) in at most "
             f"{solve * 6:.0f} of the 6 rows for any reading, and row 1's \"m = ∞, zeros\" for "
             f"{'no' if s['best_value']['table2_row1_printed'] < 1 else 'some'} reading. ")
    return text


def _mc_vs_em(s: dict) -> str:
    parts = []
    for label, block in s["mc_vs_em"].items():
        pts = block["points"]
        wins = [p for p in pts if len(p["mc_better_on"]) > 2]
        where = sorted({(p["amplitude"], round(p["duration"], 2)) for p in wins})
        parts.append(f"{label} ({block['reading']}, degree {block['degree']}): MC has the smaller RMS error on most "
                     f"printed parameters at {len(wins)} of {len(pts)} settings"
                     + (f" (amplitude rad, duration s: {', '.join(f'{a:g}/{d:g}' for a, d in where)})" if where else ""))
    budget = s["error_budget"]["adopted"]
    worst = {m: max((src for src in budget if src != "none"), key=lambda src: budget[src][m]["m"]) for m in ("MC", "EM")}
    fit = budget["none"]
    return ("**MC against EM.** " + "; ".join(parts) + ". The error budget of the adopted candidate: the largest error "
            f"on m comes from {worst['MC']} for MC and {worst['EM']} for EM; the fit alone (no noise) errs MC by "
            f"{fit['MC']['m']:.2g} % and EM by {fit['EM']['m']:.2g} % on m and {fit['MC']['I22']:.2g} % / "
            f"{fit['EM']['I22']:.2g} % on I22. " + _why(s))


def _why(s: dict) -> str:
    """The base accelerometer's and velocity sensor's noise-to-peak ratios where MC wins and where EM wins."""
    pts = [p for block in s["mc_vs_em"].values() for p in block["points"]]
    wins = [p for p in pts if len(p["mc_better_on"]) > 2]
    losses = [p for p in pts if len(p["mc_better_on"]) <= 2]
    if not wins or not losses:
        return ""

    def ratio(group):
        values = sorted(p["noise_to_peak_percent"]["a_B"] / p["noise_to_peak_percent"]["v_B"] for p in group)
        return f"{values[len(values) // 2]:.2f} (median; {values[0]:.2f}-{values[-1]:.2f})"

    return (f"The base accelerometer's noise-to-peak ratio over the base velocity sensor's is {ratio(wins)} where MC "
            f"wins and {ratio(losses)} where EM wins (with the "
            "paper's cosine ramp a velocity peak scales with A/T, an acceleration peak with A/T²). ")


def _closeness(a: dict) -> str:
    """How close the adoption is: the best other reading, and whether the two differ beyond the sampling error."""
    other = a.get("runner_up") or {}
    if not other:
        return ""
    low, high = a["score_range"], other["score_range"]
    words = "within the Monte Carlo's sampling error: a tie, broken by the fewest changes" \
        if other["within_sampling_error"] else "beyond the Monte Carlo's sampling error"
    return (f"; the best other reading ({other['name']}, {_trials(other)}) scores {other['score']:.2f} "
            f"({high[0]:.2f}-{high[1]:.2f} if its ties (differences within two standard errors, counted 0.5) went "
            f"either way) against {a['score']:.2f} ({low[0]:.2f}-{low[1]:.2f}), {words}")


def _verdict(s: dict) -> str:
    a = s["adopted"]
    if a.get("is_current"):
        head = f"The default robot file and trial configs use the adopted candidate ({a['name']}, {_trials(a)})"
    else:
        head = (f"The best-scoring candidate ({a['name']}, {_trials(a)}, score {a['score']:.2f}) is not the default's "
                f"({s['current']['name']}, score {s['current']['score']:.2f})")
    if s["previous"] is not None:
        head += (f"; it scores {a['score']:.2f} against {a['previous_score']:.2f} for the reading used before"
                 + ("" if a["better_than_previous"] else " (no better)"))
    head += _closeness(a)
    for degree, checks in a.get("other_degrees", {}).items():
        head += (f"; with a degree-{degree} fit instead (its own error smaller) MC is better than EM on "
                 f"{checks['mc_better_than_em'] * len(PRINTED):.0f} of the {len(PRINTED)} printed parameters, against "
                 f"{a['checks']['mc_better_than_em'] * len(PRINTED):.0f} at degree {a['trials']['degree']}")
    return head + ". "


def section(summaries: dict) -> str:
    s = summaries.get("reconstruction")
    if s is None:
        return ""
    text = ["## Our reconstruction of the paper's robot and trials", "",
            f"The paper's Fig. 3 is lost. The study `reconstruction` enumerates {s['readings_enumerated']} physically "
            "distinct readings of Table 1 (joint axes in the straight pose, the frames the paper's convention implies, "
            "where roll links put their mass centres, the unknown body's frame and the direction of its a(1)) and "
            "scores them against the facts the paper prints (each check in [0, 1]); the best geometries are also "
            "scored over trial amplitude and duration, joint noise on the driven joint or on every joint, and fit "
            "degree, by a Monte Carlo of the paper's procedure. The best candidates, and the readings now and before:",
            "", _table(s), "", _verdict(s) + _inferred(s) + _unmet(s), "", _null_space(s), "", _mc_vs_em(s), "",
            "![candidates against the facts](reconstruction/scores.png)", "",
            "![MC against EM over the trials](reconstruction/mc_vs_em.png)", ""]
    return "\n".join(text)
