"""Study ``fig4``: the robot moving under resolved acceleration control, drawn every second in Σ_I (paper Fig. 4).

For each controller (by default the nominal one, before identification, and
the identified one), the robot is drawn at a fixed interval in projections of
Σ_I: the base as the outline of a box, the links as lines between joint
origins, the hand's path and the desired path. An animated GIF shows the same
motions side by side.
"""

from __future__ import annotations

from itertools import product

import matplotlib.pyplot as plt
import numpy as np
from PIL import Image
from matplotlib.ticker import MultipleLocator
from scipy.spatial import ConvexHull, QhullError
from scipy.spatial.transform import Rotation

from ..config import Key
from ..errors import ConfigError
from ..output import Table
from . import tracking
from .tracking import run_controllers, setup, summarise

DESCRIPTION = "the robot under RAC drawn every 1 s in Σ_I, nominal and identified models, and an animation (Fig. 4)"

PLANES = {"xz": (0, 2), "xy": (0, 1), "yz": (1, 2)}

SCHEMA = {
    **tracking.SCHEMA,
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


def outline(corners: np.ndarray, i: int, j: int) -> np.ndarray:
    """The closed outline of the box's projection on the plane of axes ``i``, ``j``."""
    flat = corners[:, [i, j]]
    try:
        hull = ConvexHull(flat).vertices
    except QhullError:  # a flat box (a base without inertia about some axis) seen edge-on: a segment
        hull = np.array([np.argmin(flat[:, 0] + flat[:, 1]), np.argmax(flat[:, 0] + flat[:, 1])])
    return flat[np.append(hull, hull[0])]


def _limits(points: np.ndarray, margin: float = 0.5) -> tuple[np.ndarray, np.ndarray]:
    return points.min(axis=0) - margin, points.max(axis=0) + margin


def snapshot_figure(runs, s, planes, every: float, title: str):
    """Rows: controllers; columns: projections. The robot every ``every`` seconds, hand and desired paths."""
    box = base_box(s.plant)
    times = np.arange(0.0, runs[next(iter(runs))].t[-1] + 1e-9, every)
    cmap = plt.get_cmap("viridis")
    drawn = {name: [robot_points(s.plant, run.trajectory.x[np.argmin(np.abs(run.t - t))], box) for t in times]
             for name, run in runs.items()}
    everything = np.vstack([np.vstack(pair) for poses in drawn.values() for pair in poses])
    lo, hi = _limits(everything)
    fig, axes = plt.subplots(len(runs), len(planes), figsize=(5.2 * len(planes) + 1.0, 4.2 * len(runs)), squeeze=False,
                             layout="constrained")
    for row, (name, run) in zip(axes, runs.items()):
        hand = run.trajectory.hand[0]
        desired = np.array([s.path(t).p for t in run.t])
        for ax, plane in zip(row, planes):
            i, j = PLANES[plane]
            for k, (corners, chain) in enumerate(drawn[name]):
                color = cmap(k / max(len(times) - 1, 1))
                base = outline(corners, i, j)
                ax.plot(base[:, 0], base[:, 1], color=color, lw=0.9)
                ax.plot(chain[:, i], chain[:, j], "-o", color=color, lw=1.8, ms=2.5)
            ax.plot(desired[:, i], desired[:, j], "k--", lw=1.2, label="desired hand path")
            ax.plot(hand[:, i], hand[:, j], color="crimson", lw=1.4, label="hand path")
            ax.set_aspect("equal")
            ax.set(xlim=(lo[i], hi[i]), ylim=(lo[j], hi[j]), xlabel=f"{plane[0]} in Σ_I [m]",
                   ylabel=f"{plane[1]} in Σ_I [m]")
            m = run.metrics
            ax.set_title(f"{name}: {plane} projection (peak hand error {1e3 * m['max_position_error_m']:.3g} mm)",
                         fontsize=10)
            ax.grid(alpha=0.3)
        row[0].legend(fontsize=8, loc="best")
    colors = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(times[0], times[-1]))
    fig.colorbar(colors, ax=axes, label=f"time of the drawn pose [s] (every {every:g} s): base outline, "
                 "links between joint origins", shrink=0.7)
    fig.suptitle(title)
    return fig


def animation(runs, s, plane: str, fps: int, dpi: int, path) -> int:
    """Write a GIF of the controllers' motions side by side in one projection; returns the frame count.

    The static parts (axes, grid, desired path) are rendered once; each frame
    redraws only the robot, the hand's trail and the clock on that background
    (blitting), and Pillow writes the frames as a GIF playing in real time.
    """
    box = base_box(s.plant)
    i, j = PLANES[plane]
    t_end = runs[next(iter(runs))].t[-1]
    frames = np.arange(0.0, t_end + 1e-9, 1.0 / fps)
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.8), dpi=dpi, squeeze=False)
    panels = []
    for ax, (name, run) in zip(axes[0], runs.items()):
        index = np.array([np.argmin(np.abs(run.t - t)) for t in frames])
        poses = [robot_points(s.plant, run.trajectory.x[k], box) for k in index]
        lo, hi = _limits(np.vstack([np.vstack(pose) for pose in poses]))
        desired = np.array([s.path(t).p for t in run.t])
        ax.plot(desired[:, i], desired[:, j], "k--", lw=1.0)
        ax.set_aspect("equal")
        ax.set(xlim=(lo[i], hi[i]), ylim=(lo[j], hi[j]), title=f"{name} ({plane} in Σ_I, grid 1 m)")
        for axis in (ax.xaxis, ax.yaxis):
            axis.set_major_locator(MultipleLocator(1.0))
        ax.tick_params(labelbottom=False, labelleft=False, length=0)
        ax.grid(alpha=0.3)
        moving = [ax.plot([], [], color="0.3", lw=1.0, animated=True)[0],
                  ax.plot([], [], "-o", color="tab:blue", lw=2.0, ms=3, animated=True)[0],
                  ax.plot([], [], color="crimson", lw=1.2, animated=True)[0],
                  ax.text(0.02, 0.95, "", transform=ax.transAxes, fontsize=9, va="top", animated=True)]
        panels.append((ax, moving, poses, run.trajectory.hand[0], index))
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for f, t in enumerate(frames):
        fig.canvas.restore_region(background)
        for ax, (base, chain, trail, clock), poses, hand, index in panels:
            corners, joints = poses[f]
            base.set_data(*outline(corners, i, j).T)
            chain.set_data(joints[:, i], joints[:, j])
            trail.set_data(hand[: index[f] + 1, i], hand[: index[f] + 1, j])
            clock.set_text(f"t = {t:.2f} s")
            for artist in (base, chain, trail, clock):
                ax.draw_artist(artist)
        images.append(Image.fromarray(np.asarray(fig.canvas.buffer_rgba())[..., :3]).quantize(64))
    plt.close(fig)
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0)
    return len(frames)


def run(config: dict, out) -> dict:
    where = config["_source"]
    drawing = config["drawing"]
    planes = drawing["projections"]
    bad = [p for p in planes if p not in PLANES]
    if not planes or bad:
        raise ConfigError(f"{where} [drawing] key 'projections': expected some of {', '.join(PLANES)}, got {planes}")
    s = setup(config)
    runs = run_controllers(config, s)
    summary = summarise(config, s, runs)

    title = config["title"] or "The robot under resolved acceleration control, every 1 s in Σ_I (cf. paper Fig. 4)"
    out.figure(snapshot_figure(runs, s, planes, drawing["every"], title), "fig4")
    table = Table(["controller", "t_s", "hand_x_m", "hand_y_m", "hand_z_m", "desired_x_m", "desired_y_m",
                   "desired_z_m", "position_error_m", "base_rotation_deg"], title="The drawn poses")
    for name, run in runs.items():
        hand = run.trajectory.hand[0]
        for t in np.arange(0.0, run.t[-1] + 1e-9, drawing["every"]):
            k = int(np.argmin(np.abs(run.t - t)))
            base_turn = np.degrees(Rotation.from_quat(run.trajectory.quat_B[k]).magnitude())
            table.add(name, float(run.t[k]), *hand[k], *s.path(run.t[k]).p, run.position_error[k], base_turn)
    out.table(table, "poses")
    if drawing["animation"]:
        summary["animation"] = {"file": "fig4.gif", "projection": planes[0], "fps": drawing["fps"],
                                "frames": animation(runs, s, planes[0], drawing["fps"], drawing["dpi"],
                                                    out.path("fig4.gif"))}
    return summary


metrics = tracking.metrics  # headline numbers for sweeps and `ffsr compare`
