"""The Fig. 4 section: the robot drawn every second."""

from __future__ import annotations


def section(s: dict, summaries: dict, reference: dict) -> str:
    return "\n".join(["## Fig. 4: the robot drawn every second", "",
                      "Base, links, hand path and desired path in Σ_I, for the controllers before and after "
                      "identification. The paper's figure is lost in our copy; ours shows the same motion: the base "
                      "turns and drifts as the arm moves the object toward it.", "",
                      "![robot every 1 s](fig4/fig4.png)", ""])
