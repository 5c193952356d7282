"""A sensor and a state estimator of your own: templates for the loop's plug-in points.

Named in a config's ``[feedback]`` as ``sensors = [{ type = "my_feedback:NoisyEncoders", options = {...} }]``
and ``estimator = { type = "my_feedback:EncoderDifferences", options = {} }`` (this file sits beside the
config). The contracts: :class:`framework.sensing.Sensor` and :class:`controllers.estimators.StateEstimator`.
"""

import numpy as np

from framework.config import Key


class NoisyEncoders:
    """Joint angles with Gaussian noise, and the base pose and velocities exactly (a perfect navigation
    solution): ``measure(t, x, xdot, rng) -> {"q": ..., "base": ...}``."""

    OPTIONS = {"sigma": Key("float", 1e-4, unit="rad", minimum=0.0, doc="encoder noise")}

    def __init__(self, model, options):
        self.layout, self.sigma = model.layout, options["sigma"]  # the plant's state layout

    def measure(self, t, x, xdot, rng):
        s = self.layout.view(x)
        q = s.q + (self.sigma * rng.standard_normal(len(s.q)) if rng is not None else 0.0)
        return {"q": q, "base": np.concatenate([s.r_B, s.quat_B, s.v_B, s.w_B])}

    def variances(self):
        return {"q": self.sigma**2}


class EncoderDifferences:
    """The state the controller sees: the measured joint angles, their rates by differences over the control
    period, and the base as navigated."""

    def __init__(self, model, options):
        self.layout, self.h = model.layout, options["period_s"]  # the loop adds period_s and variances

    def reset(self, t0, x0):
        self.x = np.array(x0, dtype=float)

    def update(self, t, measurements, tau):
        s = self.layout.view(self.x)
        if "q" in measurements and t > 0:
            s.qd[:] = (measurements["q"] - s.q) / self.h
            s.q[:] = measurements["q"]
        if "base" in measurements:
            b = measurements["base"]
            s.r_B[:], s.quat_B[:], s.v_B[:], s.w_B[:] = b[:3], b[3:7], b[7:10], b[10:13]
        return self.x.copy()
