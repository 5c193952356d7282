"""What a control study's 3-D viewer shows (``[output] viewer = true``): the robot's bodies, the hand path and the
base, per controller, at a fixed frame rate. The report writes it as one self-contained ``viewer.html``
(:mod:`framework.report.viewer`).

Each body is drawn as the uniform box with its mass and principal moments (the URDF's visual geometry is not read
yet), in its principal axes at its mass centre; the base the same. Points are in Σ_I (m).
"""

from __future__ import annotations

from itertools import product

import numpy as np

from ..config import Key

OUTPUT = {
    "viewer": Key("bool", False, doc="also write viewer.html: the runs in 3-D (self-contained, no network), "
                  "play/pause and a time slider"),
    "viewer_fps": Key("int", 25, doc="viewer frames per second of simulated time", minimum=1),
}


def body_box(inertial) -> np.ndarray:
    """Corners (8, 3), in the body's frame, of the uniform box with its mass and principal moments, in its
    principal axes at its mass centre (a massless body: a point)."""
    if not inertial.mass > 0:
        return np.repeat(np.asarray(inertial.com, float)[None], 8, axis=0)
    moments, axes = np.linalg.eigh(np.asarray(inertial.inertia, float))
    sides = np.sqrt(np.maximum(6.0 * (moments.sum() - 2.0 * moments) / inertial.mass, 0.0))  # I_xx = m (b²+c²)/12
    return inertial.com + (0.5 * sides * np.array(list(product((-1, 1), repeat=3)))) @ axes.T


def frames(plant, runs: dict, path, fps: int) -> dict:
    """Per controller, at ``fps`` frames per simulated second: every body's box corners (F, nb, 8, 3), the joint
    chain (F, n + 2, 3: base origin, joint origins, hand), and the hand and desired paths at every output sample."""
    boxes = [body_box(plant.inertial(name)) for name in plant.body_names]
    out = {}
    for name, run in runs.items():
        t = run.t
        times = np.arange(0.0, t[-1] + 1e-9, 1.0 / fps)
        index = np.array([int(np.argmin(np.abs(t - s))) for s in times])
        bodies, chains = [], []
        for k in index:
            x = run.trajectory.x[k]
            R, p = plant.link_poses(x)
            bodies.append([p[b] + boxes[b] @ R[b].T for b in range(len(boxes))])
            chains.append(np.vstack([p, plant.hand_pose(x)[0]]))
        out[name] = {"t": times, "bodies": np.array(bodies), "chain": np.array(chains),
                     "hand": run.trajectory.hand[0], "desired": np.array([path(s).p for s in t]),
                     "error": run.position_error[index]}
    return out


def viewer_of(config: dict, s, runs: dict) -> dict | None:
    """The viewer's frames of a control study's runs (``s``: its setup), or None unless ``[output] viewer``."""
    cfg = config.get("output", {})
    if not cfg.get("viewer"):
        return None
    return {"title": config["title"], "runs": frames(s.plant, runs, s.path, cfg["viewer_fps"]),
            "labels": {sp["name"]: sp["model"] for sp in s.specs}, "fps": cfg["viewer_fps"]}
