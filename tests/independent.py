"""An independent simulator's logs: Pinocchio's free-flyer dynamics, not this project's, for prescribed
joint motions from rest with zero total momentum.

With no gravity and no external wrench, the base-frame signals do not depend on the base pose, so each
sample is computed at the identity base pose, exactly (no integration): the base twist from zero
momentum ``M_bb v_b + M_bj q̇ = 0`` and the base acceleration from the free-floating dynamics
``M_bb a_b + M_bj q̈ + b_b = 0`` (``M = crba``, ``b = nle``). Pinocchio's free-flyer velocity is the base
twist in the base frame and its acceleration the derivative of that body-frame twist, so the log's
``a_B = a_lin + w_B x v_B`` and ``alpha_B = a_ang``. Continuous joints are (cos, sin) pairs in its
configuration.
"""

from __future__ import annotations

import numpy as np

from framework.identification.sensors import Record


class PinocchioLogs:
    """Exact records of a robot file, with the body of joint ``joint`` replaced by ``payload`` (mass, com
    from its frame origin, inertia about the com: what ``Robot.with_payload`` takes)."""

    def __init__(self, pin, urdf, joint: str, payload: dict):
        self.pin = pin
        self.model = pin.buildModelFromUrdf(str(urdf), pin.JointModelFreeFlyer())
        self.model.gravity.setZero()
        j = self.model.getJointId(joint)
        self.model.inertias[j] = pin.Inertia(payload["mass"], np.asarray(payload["com"], float),
                                             np.asarray(payload["inertia"], float))
        self.data = self.model.createData()
        self.names = [self.model.names[k] for k in range(2, self.model.njoints)]  # universe, free flyer first

    def _config(self, q: np.ndarray) -> np.ndarray:
        parts = [np.array([0, 0, 0, 0, 0, 0, 1.0])]
        for k, angle in enumerate(q):
            nq = self.model.joints[k + 2].nq
            parts.append(np.array([np.cos(angle), np.sin(angle)]) if nq == 2 else np.array([angle]))
        return np.concatenate(parts)

    def sample(self, q, qd, qdd) -> np.ndarray:
        """``[v_B, w_B, a_B, alpha_B]`` (12) at joint angles, rates, accelerations in Pinocchio's joint order."""
        pin, model, data = self.pin, self.model, self.data
        x = self._config(q)
        M = pin.crba(model, data, x)
        M = np.triu(M) + np.triu(M, 1).T
        vb = -np.linalg.solve(M[:6, :6], M[:6, 6:] @ qd)
        v = np.concatenate([vb, qd])
        b = pin.nle(model, data, x, v)
        ab = -np.linalg.solve(M[:6, :6], M[:6, 6:] @ qdd + b[:6])
        return np.concatenate([vb[:3], vb[3:], ab[:3] + np.cross(vb[3:], vb[:3]), ab[3:]])

    def record(self, joint_names, motion, t) -> Record:
        """The exact record of ``motion(t) -> (q, q̇, q̈)`` (in ``joint_names``' order) at the instants ``t``."""
        order = [list(joint_names).index(n) for n in self.names]
        rows, joints = [], []
        for s in t:
            q, qd, qdd = (np.asarray(v, float) for v in motion(s))
            rows.append(self.sample(q[order], qd[order], qdd[order]))
            joints.append((q, qd, qdd))
        rows = np.array(rows)
        q, qd, qdd = (np.array([j[k] for j in joints]) for k in range(3))
        return Record(np.asarray(t, float), {"q": q, "qd": qd, "qdd": qdd, "v_B": rows[:, 0:3], "w_B": rows[:, 3:6],
                                             "a_B": rows[:, 6:9], "alpha_B": rows[:, 9:12]})
