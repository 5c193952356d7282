"""Study ``fig4``: the robot moving under resolved acceleration control, drawn every second in Σ_I (paper Fig. 4).

For each controller (by default the nominal one, before identification, and
the identified one), the study computes the robot's points at a fixed interval
and at the animation's frame times: the corners of the base's box, the joint
origins and the hand, with the hand's path and the desired path. The report
draws them in projections of Σ_I and as an animated GIF.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import product

import numpy as np
from scipy.spatial.transform import Rotation

from ..config import Key
from ..errors import ConfigError
from . import tracking, viewer
from .result import series
from .tracking import TrackingResult, run_controllers, setup, summarise
from .viewer import viewer_of

DESCRIPTION = "the robot under RAC drawn every 1 s in Σ_I, nominal and identified models, and an animation (Fig. 4)"

PLANES = {"xz": (0, 2), "xy": (0, 1), "yz": (1, 2)}

SCHEMA = {
    **tracking.SCHEMA,
    "output": viewer.OUTPUT,
    "controllers": tracking.controllers_key(["nominal", "identified"]),
    "drawing": {
        "every": Key("float", 1.0, unit="s", doc="interval between the drawn poses", minimum=1e-3),
        "projections": Key("strs", ["xz", "xy"],
                           doc="planes of Σ_I to draw (xz, xy, yz); the animation uses the first"),
        "animation": Key("bool", True, doc="also write fig4.gif"),
        "fps": Key("int", 20, doc="animation frames per second of simulated time", minimum=1),
        "dpi": Key("int", 60, doc="animation resolution", minimum=20),
    },
}


def base_box(robot) -> np.ndarray:
    """Corners (8, 3), in the base frame, of the uniform box with the base's mass and inertia (its diagonal)."""
    inertial = robot.inertial(robot.body_names[0])
    d = np.diag(inertial.inertia)
    sides = np.sqrt(np.maximum(6.0 * (d.sum() - 2.0 * d) / inertial.mass, 0.0))  # I_xx = m (b^2 + c^2) / 12
    return inertial.com + 0.5 * sides * np.array(list(product((-1, 1), repeat=3)))


def robot_points(robot, x, box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The base box's corners (8, 3) and the chain base origin, joint origins, hand (n + 2, 3), in Σ_I."""
    R, p = robot.link_poses(x)
    return p[0] + box @ R[0].T, np.vstack([p, robot.hand_pose(x)[0]])


def poses_at(run, plant, box: np.ndarray, times: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The robot's points (:func:`robot_points`) at the output samples nearest to ``times``."""
    return [robot_points(plant, run.trajectory.x[int(np.argmin(np.abs(run.t - t)))], box) for t in times]


@dataclass
class Fig4Result(TrackingResult):
    """The control studies' result (:class:`~framework.studies.tracking.TrackingResult`) plus what is drawn.

    ``animation``: the GIF's file, projection, frame rate and frame count (none
    when not asked for). Series: the planes, the drawing interval, the poses
    at the drawn instants and at the animation frames (per controller), the
    desired hand path at every output sample, and the drawn-poses table rows.
    """

    animation: dict | None = None
    planes: list = series()
    every: float = series(1.0)
    snapshot_times: np.ndarray = series()
    snapshots: dict = series()
    desired: dict = series()
    frame_times: np.ndarray = series()
    frame_index: dict = series()
    frames: dict = series()
    fps: int = series(20)
    dpi: int = series(60)
    pose_rows: list = series()


def pose_rows(runs, s, every: float) -> list[list]:
    """Per controller and drawn instant: time, hand and desired positions, position error, base rotation."""
    rows = []
    for name, run in runs.items():
        hand = run.trajectory.hand[0]
        for t in np.arange(0.0, run.t[-1] + 1e-9, every):
            k = int(np.argmin(np.abs(run.t - t)))
            base_turn = np.degrees(Rotation.from_quat(run.trajectory.quat_B[k]).magnitude())
            rows.append([name, float(run.t[k]), *hand[k], *s.path(run.t[k]).p, run.position_error[k], base_turn])
    return rows


def run(config: dict) -> Fig4Result:
    where = config["_source"]
    drawing = config["drawing"]
    planes = drawing["projections"]
    bad = [p for p in planes if p not in PLANES]
    if not planes or bad:
        raise ConfigError(f"{where} [drawing] key 'projections': expected some of {', '.join(PLANES)}, got {planes}")
    s = setup(config)
    runs = run_controllers(config, s)
    box = base_box(s.plant)
    t_end = runs[next(iter(runs))].t[-1]
    times = np.arange(0.0, t_end + 1e-9, drawing["every"])
    frame_times = np.arange(0.0, t_end + 1e-9, 1.0 / drawing["fps"]) if drawing["animation"] else np.zeros(0)
    result = Fig4Result(
        **summarise(config, s, runs),
        title=config["title"] or "The robot under resolved acceleration control, every 1 s in Σ_I (cf. paper Fig. 4)",
        animation=None if not drawing["animation"] else {
            "file": "fig4.gif", "projection": planes[0], "fps": drawing["fps"], "frames": len(frame_times)},
        planes=planes, every=drawing["every"], snapshot_times=times,
        snapshots={name: poses_at(run, s.plant, box, times) for name, run in runs.items()},
        desired={name: np.array([s.path(t).p for t in run.t]) for name, run in runs.items()},
        frame_times=frame_times,
        frame_index={name: np.array([np.argmin(np.abs(run.t - t)) for t in frame_times], dtype=int)
                     for name, run in runs.items()},
        frames={name: poses_at(run, s.plant, box, frame_times) for name, run in runs.items()},
        fps=drawing["fps"], dpi=drawing["dpi"], pose_rows=pose_rows(runs, s, drawing["every"]),
        viewer=viewer_of(config, s, runs))
    return result


metrics = tracking.metrics  # headline numbers for sweeps and `ffsr compare`
