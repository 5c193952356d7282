"""Study ``fig5``: hand tracking errors of resolved acceleration control, per controller model (paper Fig. 5).

The hand follows the straight path of the reconstruction table (docs/conventions.md) from
a bent start pose; the controllers differ only in their robot model (true,
nominal, identified) or Jacobian (generalized J*, or fixed-base). The result
holds the six error components over time for each controller, their peak and
RMS values, the smallest singular value of the Jacobian along each run, and the
closed-loop poles (designed, and linearised at the start pose with each model).
"""

from __future__ import annotations

from . import tracking, viewer
from .tracking import TrackingResult, run_controllers, setup, summarise
from .viewer import viewer_of

DESCRIPTION = "RAC hand tracking errors e1..e6 with the true, nominal, identified and fixed-base controllers (Fig. 5)"

SCHEMA = {**tracking.SCHEMA, "output": viewer.OUTPUT, "controllers": tracking.controllers_key(["true", "nominal", "identified", "fixed_base"])}


def run(config: dict) -> TrackingResult:
    s = setup(config)
    runs = run_controllers(config, s)
    title = config["title"] or "Hand error of resolved acceleration control (cf. paper Fig. 5)"
    return TrackingResult(**summarise(config, s, runs), title=title, viewer=viewer_of(config, s, runs))


metrics = tracking.metrics  # headline numbers for sweeps and `ffsr compare`
