"""The actuated-base section: the Fig. 5 task before and after identification with the base free or held."""

from __future__ import annotations

from .common import md_table

STUDY = "base_modes"
IDENTIFIED = ("paper_ls", "ml")


def _table(s: dict) -> str:
    rows = []
    for mode, models in s["modes"].items():
        for model, v in models.items():
            rows.append([mode, model, v["max_position_error_m"], v["rms_position_error_m"], v["max_base_rotation_rad"],
                         v["max_base_position_m"], v["max_wheel_speed_rad_s"], v["thruster_impulse_Ns"],
                         v["fuel_kg"], v["ratio_to_nominal"], v["status"]])
    return md_table(["mode", "model", "peak position error [m]", "RMS position error [m]", "peak base rotation [rad]",
                     "peak base displacement [m]", "peak wheel speed [rad/s]", "thruster impulse [N s]", "fuel [kg]",
                     "ratio to nominal", "status"], rows)


def _answer(s: dict) -> str:
    """In which mode identification matters most (the largest ratio of the nominal model's peak error to an
    identified model's), and by how much, from the numbers."""
    gains = {mode: {m: models[m]["ratio_to_nominal"] for m in IDENTIFIED if m in models}
             for mode, models in s["modes"].items()}
    best = {mode: max(g.values()) for mode, g in gains.items() if g}
    if not best:
        return ""
    top = max(best, key=best.get)
    others = [f"{mode.replace('_', ' ')} {value:.3g}" for mode, value in best.items() if mode != top]
    v = s["modes"][top]
    model = max(gains[top], key=gains[top].get)
    text = (f"Identification matters most with the base in **{top.replace('_', ' ')}**: the {model} model cuts the "
            f"nominal model's peak hand error from {v['nominal']['max_position_error_m']:.3g} m to "
            f"{v[model]['max_position_error_m']:.3g} m, {best[top]:.3g} times" +
            (f" (the best identified model's ratio in the other modes: {', '.join(others)})." if others else "."))
    if "free_floating" in best and top != "free_floating":
        text += (f" That is {best[top] / best['free_floating']:.3g} times the gain with the base floating free; the "
                 f"nominal model's own error is {v['nominal']['max_position_error_m']:.3g} m there against "
                 f"{s['modes']['free_floating']['nominal']['max_position_error_m']:.3g} m free floating, so the "
                 "difference is in what the held mode's trials let identification find.")
    ls = [f"{mode.replace('_', ' ')} {g['paper_ls']:.3g}" for mode, g in gains.items() if "paper_ls" in g]
    if ls:
        text += f" The paper's least squares gains {', '.join(ls)} times."
    return text


def _baseline(s: dict) -> str:
    parts = []
    for mode, models in s["modes"].items():
        if "fixed_base" in models and "true" in models:
            parts.append(f"{mode.replace('_', ' ')} {models['fixed_base']['max_position_error_m']:.3g} m")
    return ("The decoupled fixed-base baseline (true model; the arm as if the base were still, the base as if the "
            f"arm were) peaks at {', '.join(parts)}." if parts else "")


def _information(s: dict) -> str:
    """The Cramér-Rao bound of each mode's trials: its largest standard deviation (percent of scale), MC data."""
    parts = []
    for mode, ident in s["identification"].items():
        bound = ident["bound_percent"].get("MC")
        if isinstance(bound, dict):
            worst = max(bound, key=bound.get)
            parts.append(f"{mode.replace('_', ' ')} {bound[worst]:.3g} % ({worst})")
    return ("The Cramér-Rao bound of each mode's trials (MC data, largest standard deviation in percent of scale): "
            f"{', '.join(parts)}." if parts else "")


def section(summaries: dict) -> str:
    if STUDY not in summaries:
        return ""
    s = summaries[STUDY]
    limits = [f"{mode} {model}: {v['status']}" for mode, models in s["modes"].items() for model, v in models.items()
              if v["status"] != "ok"]
    text = ["## Beyond the paper: an actuated base", "", f"{s['title']} (study base_modes; identification from "
            f"{s['data']} data of each mode's own trials, seed {s['noise_seed']}).", "", _table(s), "", _answer(s),
            _baseline(s), _information(s),
            ("Limits: " + "; ".join(limits) + ".") if limits else "Every run stayed within the wheels' and thrusters' "
            "limits.", "", "![base modes](base_modes/base_modes.png)", ""]
    return "\n".join(t for t in text if t is not None)
