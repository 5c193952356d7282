"""The Fig. 5 section: hand tracking error before and after identification."""

from __future__ import annotations

from .common import md_table, models


def _before_after(s: dict, nominal: dict, identified: dict) -> str:
    ratio = nominal["max_position_error_m"] / max(identified["max_position_error_m"], 1e-300)
    verdict = (f"{ratio:.0f} times smaller: the paper's claim holds" if ratio >= 10 else
               f"only {ratio:.1f} times smaller: the paper's claim holds weakly here" if ratio > 1 else
               "no smaller: the paper's claim does not hold here")
    projected = (s.get("identified") or {}).get("inertia_projected") is not None
    return (f"Before identification (the object not modelled) the hand errs by {nominal['max_position_error_m']:.2g} m "
            f"at its peak; with the {s['identified'].get('method', '')} estimate of Table 3 in the controller's model "
            f"the peak error is {identified['max_position_error_m']:.2g} m, {verdict}."
            + (" (Our seeded Table 3 inertia estimate is not physical; the controller uses its nearest physical "
               "neighbour, identified.inertia_projected in fig5/summary.json.)" if projected else ""))


def _true_model(true: dict) -> str:
    exact = true["max_position_error_m"] < 1e-6
    return (f"With the true parameters the hand follows the path to {true['max_position_error_m']:.1e} m"
            + (" (numerical accuracy: the integrator's tolerance), the paper's 'without error'." if exact else
               ", not to numerical accuracy: see damped_fraction and saturated_fraction in fig5/summary.json."))


def _paper_estimate(identified: dict, summaries: dict) -> str:
    runs = summaries.get("fig5_paper_estimate", {}).get("controllers", {})
    paper_run = next((c for c in runs.values() if c["model"] == "identified"), None)
    if not paper_run:
        return ""
    closer = paper_run["max_position_error_m"] < identified["max_position_error_m"]
    return (f"With the paper's own Table 3 MC estimate in the model instead (study fig5_paper_estimate) the peak "
            f"error is {paper_run['max_position_error_m']:.2g} m, {'smaller' if closer else 'not smaller'} than with "
            "our estimate.")


def _fixed_base(ctrl: dict) -> str:
    fb, true = ctrl["fixed_base"], ctrl.get("true")
    text = (f"The conventional fixed-base Jacobian, with the true model's H* and c*, errs by "
            f"{fb['max_position_error_m']:.2g} m")
    if true:
        text += f", against {true['max_position_error_m']:.1e} m with the generalized Jacobian and the same model"
    return text + "."


def section(s: dict, summaries: dict, reference: dict) -> str:
    ctrl = s["controllers"]
    rows = [[name, c["model"], c["jacobian"], c["max_position_error_m"], c["rms_position_error_m"],
             c["max_orientation_error_rad"], c["rms_orientation_error_rad"], c["min_singular_value"]]
            for name, c in ctrl.items()]
    text = ["## Fig. 5: hand tracking error before and after identification", "", models(s, reference), "",
            md_table(["controller", "model", "Jacobian", "peak position error [m]", "RMS position error [m]",
                      "peak orientation error [rad]", "RMS orientation error [rad]",
                      "min σ of the Jacobian it inverts"], rows)]
    nominal, identified, true = ctrl.get("nominal"), ctrl.get("identified"), ctrl.get("true")
    parts = []
    if nominal and identified:
        parts += [_before_after(s, nominal, identified), _paper_estimate(identified, summaries)]
    if true:
        parts.append(_true_model(true))
    if "fixed_base" in ctrl:
        parts.append(_fixed_base(ctrl))
    parts.append("The paper's Fig. 5 has no scale we can read (the figure is lost in our copy); the start pose is our "
                 "reconstruction (the straight pose is singular for this path), and our identified model comes from "
                 "our own Table 3 draw.")
    text += [" ".join(p for p in parts if p), "", "![hand errors e1-e6](fig5/fig5.png)", ""]
    if {"nominal", "identified"} <= set(s["controllers"]):
        text += ["![Fig. 5 as the paper draws it: before and after on shared axes](fig5/fig5_paper.png)", ""]
    return "\n".join(text)
