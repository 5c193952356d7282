"""Resolved acceleration control written against the public Robot API only: a template for your own controller.

Named in a config as ``type = "my_rac:MyRAC"`` (this file sits beside the config).
"""

import numpy as np
from scipy.spatial.transform import Rotation

from framework.config import Key


class MyRAC:
    continuous = True  # a pure function of (t, x): it may be evaluated at every solver step
    OPTIONS = {"bandwidth": Key("float", 4.0, unit="rad/s"), "damping": Key("float", 1.0)}

    def __init__(self, model, path, options):
        self.model, self.path = model, path  # the controller's own model, and the desired hand motion
        w, zeta = options["bandwidth"], options["damping"]
        self.Kp, self.Kd = w * w, 2.0 * zeta * w

    def __call__(self, t, x):
        c = self.model.control_terms(x)  # hand pose and twist, J*, J*_dot q_dot, H*, c* at the state x
        target = self.path(t)
        error = np.concatenate([c["p"] - target.p, Rotation.from_matrix(c["R"] @ target.R.T).as_rotvec()])
        a_ref = target.accel - self.Kd * (c["twist"] - target.twist) - self.Kp * error
        qdd = np.linalg.solve(c["J_star"], a_ref - c["J_star_dot_qd"])
        return c["H_star"] @ qdd + c["c_star"]  # joint torques
