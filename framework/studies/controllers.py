"""Study ``controllers``: every controller on one task, one plant, side by side.

The control studies' setup (plant, start pose, hand path, models, gains; see
:mod:`framework.studies.tracking`) with any list of controllers, each of any
type and at its own control rate. The result holds, per controller, the peak,
RMS and final hand errors, the peak rotation of the base from its start, the
peak torque, the control effort, and the controller's compute time per step.
"""

from __future__ import annotations

from . import tracking, viewer
from .tracking import TrackingResult, run_controllers, setup, summarise
from .viewer import viewer_of

DESCRIPTION = "controllers compared on one task: hand errors, base rotation, torque, effort and compute time"

SCHEMA = {**tracking.SCHEMA, "output": viewer.OUTPUT, "controllers": tracking.controllers_key(["true", "nominal", "identified"])}


def run(config: dict) -> TrackingResult:
    s = setup(config)
    runs = run_controllers(config, s)
    title = config["title"] or "Controllers compared on one task"
    return TrackingResult(**summarise(config, s, runs), title=title, viewer=viewer_of(config, s, runs))


def metrics(summary: dict) -> dict[tuple[str, str], float]:
    """Per measure (panel) and controller (line): the headline numbers of the comparison."""
    measures = (("max_position_error_m", "peak position error [m]"),
                ("final_position_error_m", "final position error [m]"),
                ("max_orientation_error_rad", "peak orientation error [rad]"),
                ("max_base_rotation_rad", "peak base rotation [rad]"),
                ("peak_torque_Nm", "peak torque [N m]"))
    out = {(label, name): c[key] for key, label in measures for name, c in summary["controllers"].items()}
    for name, c in summary["controllers"].items():
        out[("median compute time per step [s]", name)] = c["compute_time_per_step_s"]["median"]
    return out
