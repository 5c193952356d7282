"""The Table 4 section: the planar hardware experiment, simulated."""

from __future__ import annotations

from .table3 import noise_table

NAMES = ("m", "a1", "I33")


def section(s: dict, summaries: dict, reference: dict) -> str:
    ref = reference["table4"]
    text = [noise_table(s, "Table 4: the planar hardware experiment, simulated", ref)]
    mc = {m: s["monte_carlo"]["methods"][m]["parameters"] for m in s["monte_carlo"]["methods"]}
    worst_mc = max(mc["MC"][n]["rms_error_percent"] for n in NAMES)
    paper_worst = max(abs(v) for v in ref["MC_error_percent"].values())
    same_order = 0.1 <= worst_mc / paper_worst <= 10
    em_worse = all(mc["EM"][n]["median_abs_error_percent"] > mc["MC"][n]["median_abs_error_percent"] for n in NAMES)
    agrees = em_worse == ref["em_worse_than_mc"]
    text.append(
        f"**{'What matches' if same_order else 'What differs'}.** With the tracker's noise and the encoders' "
        f"quantization, MC identifies the planar parameters to within {worst_mc:.1f} % RMS over "
        f"{s['monte_carlo']['draws']} draws (m {mc['MC']['m']['rms_error_percent']:.1f} %, a1 "
        f"{mc['MC']['a1']['rms_error_percent']:.1f} %, I33 {mc['MC']['I33']['rms_error_percent']:.1f} %); the paper's "
        f"errors reach {paper_worst:.0f} %, {'the same' if same_order else 'not the same'} order of magnitude. "
        f"EM, which needs the tracked pose differentiated twice, is {'worse' if em_worse else 'not worse'} than MC "
        f"on every parameter (median |error| on m {mc['EM']['m']['median_abs_error_percent']:.0f} %, a1 "
        f"{mc['EM']['a1']['median_abs_error_percent']:.0f} %), "
        + ("as the paper reports without numbers. " if agrees else "unlike the paper's report. ")
        + "The hardware's motions, postures and marker layout are not given; ours are reconstructions (see the "
        "config), so only the order of magnitude is comparable.")
    text += ["", "![Monte Carlo errors, planar robot](table4/monte_carlo.png)", ""]
    return "\n".join(text)
