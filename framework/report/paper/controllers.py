"""The controllers section: every controller on the Fig. 5 task, and the reaction null space on a 7-joint arm."""

from __future__ import annotations

from .common import md_table, models

STUDIES = ("controllers", "reactionless")


def _table(s: dict) -> str:
    rows = []
    for name, c in s["controllers"].items():
        rows.append([name, c["model"], c["control_steps"], c["max_position_error_m"], c["final_position_error_m"],
                     c["max_orientation_error_rad"], c["max_base_rotation_rad"], c["peak_torque_Nm"],
                     c["compute_time_per_step_s"]["median"]])
    return md_table(["controller", "model", "control steps logged", "peak position error [m]",
                     "final position error [m]", "peak orientation error [rad]", "peak base rotation [rad]",
                     "peak torque [N m]", "compute per step, median [s]"], rows)


def _by_type(s: dict, kind: str, model: str | None = None) -> list[tuple[str, dict]]:
    """The continuous-time (or, for a stateful type, any) controllers of a type and model."""
    return [(n, c) for n, c in s["controllers"].items() if c["type"] == kind and (model is None or c["model"] == model)
            and (c["control_rate_hz"] is None or kind not in ("rac", "reactionless"))]


def _verdicts(s: dict) -> str:
    parts = []
    nominal = _by_type(s, "rac", "nominal")
    identified = _by_type(s, "rac", "identified")
    for name, c in _by_type(s, "adaptive"):
        if nominal:
            ratio = nominal[0][1]["max_position_error_m"] / max(c["max_position_error_m"], 1e-300)
            parts.append(f"{name}, started from the nominal model, peaks at {c['max_position_error_m']:.2g} m and ends "
                         f"at {c['final_position_error_m']:.2g} m: {ratio:.0f} times below the nominal RAC's peak")
        if identified:
            better = c["max_position_error_m"] < identified[0][1]["max_position_error_m"]
            parts.append(f"{'below' if better else 'above'} identify-then-control (RAC with the identified model: "
                         f"{identified[0][1]['max_position_error_m']:.2g} m)")
    for name, c in _by_type(s, "nmpc"):
        same = [(n, r) for n, r in s["controllers"].items() if r["type"] == "rac" and r["model"] == c["model"]]
        same.sort(key=lambda pair: pair[1]["control_rate_hz"] != c["control_rate_hz"])  # the same rate first
        if same:
            other, rac = same[0]
            ok = c["max_position_error_m"] <= rac["max_position_error_m"]
            parts.append(f"{name} peaks at {c['max_position_error_m']:.2g} m, {'no more' if ok else 'more'} than "
                         f"{other} ({rac['max_position_error_m']:.2g} m), at a median "
                         f"{c['compute_time_per_step_s']['median'] * 1e3:.1f} ms per step")
    return ("; ".join(parts) + ".") if parts else ""


def _reaction(s: dict) -> str:
    rac, null = _by_type(s, "rac"), _by_type(s, "reactionless")
    if not (rac and null):
        return ""
    a, b = rac[0][1], null[0][1]
    factor = a["max_base_rotation_rad"] / max(b["max_base_rotation_rad"], 1e-300)
    return (f"The reaction null space cuts the base's peak rotation from {a['max_base_rotation_rad']:.3g} rad to "
            f"{b['max_base_rotation_rad']:.3g} rad ({factor:.0f} times), with the hand at {b['max_position_error_m']:.2g} m "
            f"peak error against RAC's {a['max_position_error_m']:.2g} m (continuous control, true model).")


def section(summaries: dict, reference: dict | None = None) -> str:
    present = [stem for stem in STUDIES if stem in summaries]
    if not present:
        return ""
    text = ["## Beyond the paper: controllers compared", ""]
    if "controllers" in summaries:
        s = summaries["controllers"]
        text += [f"{s['title']} (study controllers).", "", models(s, reference), "", _table(s), _verdicts(s), "",
                 "![controllers](controllers/controllers.png)", ""]
    if "reactionless" in summaries:
        s = summaries["reactionless"]
        text += [f"{s['title']} (study reactionless).", "", _table(s), _reaction(s), "",
                 "![reactionless](reactionless/controllers.png)", ""]
    return "\n".join(text)
