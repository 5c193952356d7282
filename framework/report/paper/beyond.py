"""The beyond-the-paper section: the Cramér-Rao bound, the estimators, optimal excitation."""

from __future__ import annotations

from .common import md_table

SHOWN = ("m", "a1", "I11", "I22", "I33")
BEYOND = ("estimators", "excitation", "fig5_excited")


def section(summaries: dict, failed: dict, reference: dict) -> str:
    """The estimators, excitation and fig5_excited studies, when their results exist."""
    est, exc, f5 = summaries.get("estimators"), summaries.get("excitation"), summaries.get("fig5_excited")
    failed = {s: e for s, e in failed.items() if s in BEYOND}
    if not (est or exc or failed):
        return ""
    text = ["## Beyond the paper: the best estimate these sensors allow, and how to move to get it", ""]
    for stem, error in failed.items():
        text += [f"### {stem}: FAILED", "", f"    {error}", ""]
    if est:
        text += [_bound(est, reference["independent_bound"]), _estimators(est)]
    if exc:
        text.append(_excitation(exc))
    if f5 and exc:
        text.append(_fig5(f5, summaries.get("fig5"), exc))
    return "\n".join(text)


INERTIAS = ("I11", "I12", "I13", "I22", "I23", "I33")


def _agrees(ours: float, earlier: float) -> bool:
    """Within the rounding of the earlier figures: a factor 1.5 either way."""
    return earlier / 1.5 <= ours <= earlier * 1.5


def _bound(est: dict, earlier: dict) -> str:
    rows = [[m, *[b["percent"][p] for p in ("m", "a1", "a2", "a3", *INERTIAS)]] for m, b in est["bound"].items()]
    lines = []
    for m, b in est["bound"].items():
        pc = b["percent"]
        if m not in earlier or any(pc[p] is None for p in ("m", "a1", *INERTIAS)):
            continue
        lo, hi = min(pc[p] for p in INERTIAS), max(pc[p] for p in INERTIAS)
        e = [earlier[m][k] for k in ("m", "a1", "inertia_low", "inertia_high")]
        ok = all(_agrees(x, y) for x, y in zip((pc["m"], pc["a1"], lo, hi), e))
        lines.append(f"{m} data: {pc['m']:.1f} % on m, {pc['a1']:.1f} % on a1, {lo:.0f}-{hi:.0f} % on the inertia "
                     f"entries, against the earlier {e[0]:g} %, {e[1]:g} % and {e[2]:g}-{e[3]:g} % "
                     f"({'confirmed' if ok else 'different'})")
    return "\n".join([
        "### The Cramér-Rao bound of our reconstruction of the paper's six trials", "",
        f"One standard deviation, in percent of each parameter's scale (its true value; for a zero one, the "
        f"distance to the mass centre or the largest principal moment), for the config's noise on every one of "
        f"the {est['samples']} record instants, with the joint motion known (it is commanded). The MC data are "
        "the base velocities, the EM data add the accelerometers. Against the estimate made before this project "
        f"with an independent implementation, for {earlier.get('trials', 'the same trials')}: " + "; ".join(lines)
        + ".", "",
        md_table(["data", "m", "a1", "a2", "a3", *INERTIAS], rows), ""])


def _estimators(est: dict) -> str:
    rows = []
    for m, stats in est["monte_carlo"].items():
        rows.append([m, "Cramér-Rao bound", *[est["bound"][m]["percent"][p] for p in SHOWN], 1.0, ""])
        for name, st in stats.items():
            rows.append([m, est["estimators"][name], *[st["rms_error_percent"][p] for p in SHOWN],
                         est["best"][m]["worst_ratio_by_estimator"][name], st["physically_inconsistent_draws"]])
    parts = []
    for m, stats in est["monte_carlo"].items():
        worst = est["best"][m]["worst_ratio_by_estimator"]
        best = est["best"][m]
        text = (f"For the {m} data the best is {est['estimators'][best['estimator']]}, within "
                f"{best['worst_ratio']:.2f} times the bound on every parameter the data determine"
                + (" (efficient)" if best["worst_ratio"] <= 1.2 else " (not within 1.2 times the bound)"))
        if "paper" in worst:
            text += f"; the paper's procedure is {worst['paper']:.1f} times the bound at worst"
        if "ml" in worst and "ml_physical" in stats:
            inertia = lambda n: max(stats[n]["rms_error_percent"][p] for p in INERTIAS)  # noqa: E731
            plain, phys = inertia("ml"), inertia("ml_physical")
            text += (f"; the physical constraint {'lowers' if phys < plain else 'does not lower'} the worst inertia "
                     f"error ({plain:.0f} % -> {phys:.0f} %) and leaves "
                     f"{stats['ml_physical']['physically_inconsistent_draws']} non-physical draws "
                     f"(unconstrained: {stats['ml']['physically_inconsistent_draws']})")
        parts.append(text + ".")
    return "\n".join([
        f"### Estimators on the same records ({est['draws']} noise draws)", "",
        "RMS error in percent of scale; 'worst RMS / bound' is the largest ratio over the parameters the data "
        "determine. A constrained estimator is biased and may go below the bound (the constraint is "
        "information the bound does not count). " + " ".join(parts), "",
        md_table(["data", "estimator", *[f"{p} %" for p in SHOWN], "worst RMS / bound", "non-physical draws"], rows),
        "", "![estimators against the bound](estimators/efficiency.png)", "",
        "![error against noise level](estimators/error_vs_noise.png)", ""])


def _excitation(exc: dict) -> str:
    rows = []
    for m, w in exc["worst_bound_percent"].items():
        reach = exc["time_to_target"][m]
        rows.append([m, w["reference"], w["designed"], w["reference"] / w["designed"], reach["reference_seconds"],
                     reach["designed_seconds"]])
    d = exc["design"]
    target = exc["target_percent"]
    verdicts = []
    for m, w in exc["worst_bound_percent"].items():
        factor = w["reference"] / w["designed"]
        verdicts.append(f"{m} data: worst bound {w['reference']:.0f} % -> {w['designed']:.1f} % "
                        f"({factor:.0f} times smaller, {'under' if w['designed'] < target else 'not under'} "
                        f"{target:g} %)")
    kept = d.get("limits_kept", {})
    held = ("not checked" if not kept else "kept" if all(kept.values()) else
            "NOT kept (" + ", ".join(k for k, v in kept.items() if not v) + ")")
    lim = d["limits"]
    mc_rows, ratios = [], []
    for m, stats in (exc.get("monte_carlo") or {}).items():
        for name, st in stats.items():
            ratio = max(st["rms_over_bound"].values())
            ratios.append(ratio)
            mc_rows.append([m, name, *[st["rms_error_percent"][p] for p in SHOWN], ratio,
                            st["physically_inconsistent_draws"]])
    text = [
        "### Optimal excitation", "",
        f"{d['trials']} trials of {d['duration_s']:g} s ({exc['designed_seconds']:g} s of motion against our reconstruction of the paper's "
        f"{exc['reference_seconds']:.1f} s), every joint moving along a rest-to-rest sine series, "
        f"{d['criterion']}-optimal for the {d['data']} data, designed by CasADi and IPOPT (status "
        f"{d['status']}) for the limits {lim['angle']:g} rad, {lim['rate']:g} rad/s, {lim['acceleration']:g} rad/s²"
        + (f", {lim['torque']} N m" if lim.get("torque") else "")
        + f"; on the simulated motion the limits are {held} (peaks {d['peaks']['angle']:.3f}, "
        f"{d['peaks']['rate']:.3f}, {d['peaks']['acceleration']:.3f}; torques up to "
        f"{max(d['torque_peaks']):.0f} N m against {max(d['reference_torque_peaks']):.0f} N m in our reconstruction of "
        "the paper's trials). "
        + "; ".join(verdicts) + ". The time columns say how long each kind of motion must run, repeated, for the "
        f"worst parameter's bound to reach {target:g} % (the bound falls as one over the square root of time).", "",
        md_table(["data", "worst bound %, our reconstruction of the paper's trials", "worst bound %, designed", "ratio",
                   f"reconstructed trials: s to {target:g} %", f"designed: s to {target:g} %"], rows), ""]
    if mc_rows:
        reached = max(ratios) <= 1.2
        text += [f"Maximum likelihood on the designed trials ({exc['draws']} draws): worst RMS / bound "
                 f"{max(ratios):.2f}, {'so it reaches the designed bound' if reached else 'short of the bound'}.", "",
                 md_table(["data", "estimator", *[f"{p} %" for p in SHOWN], "worst RMS / bound", "non-physical"],
                           mc_rows), ""]
    text += ["![designed trials](excitation/designed_trials.png)", "", "![bound](excitation/bound.png)", ""]
    return "\n".join(text)


def _fig5(f5: dict, fig5: dict | None, exc: dict) -> str:
    c = f5["controllers"]
    method = (f5.get("identified") or {}).get("method", "")
    block = exc.get("methods", {}).get(method, {})
    kind = "physically consistent" if block.get("physically_consistent") else "not physically consistent"
    line = (f"The seeded maximum-likelihood estimate from the designed trials ({kind}, {method} data) in the "
            f"controller's model: peak hand error {c['identified']['max_position_error_m']:.2g} m, against "
            f"{c['nominal']['max_position_error_m']:.2g} m for the nominal model and "
            f"{c['true']['max_position_error_m']:.1e} m for the true one")
    if fig5 and "identified" in fig5.get("controllers", {}):
        line += (f"; with our Table 3 estimate from our reconstruction of the paper's trials it was "
                 f"{fig5['controllers']['identified']['max_position_error_m']:.2g} m")
    return "\n".join(["### Fig. 5 with the estimate from the designed trials", "",
                      line + ".", "", "![hand errors](fig5_excited/fig5.png)", ""])


