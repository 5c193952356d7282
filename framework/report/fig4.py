"""Figures and tables of the ``fig4`` study: the robot drawn every second, and the animation."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
from PIL import Image
from matplotlib.ticker import MultipleLocator
from scipy.spatial import ConvexHull, QhullError

from ..output import Table
from . import viewer
from ..studies.fig4 import PLANES, Fig4Result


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


def _snapshot_panel(ax, r: Fig4Result, name: str, plane: str, lo, hi, cmap) -> None:
    i, j = PLANES[plane]
    run = r.runs[name]
    for k, (corners, chain) in enumerate(r.snapshots[name]):
        color = cmap(k / max(len(r.snapshot_times) - 1, 1))
        base = outline(corners, i, j)
        ax.plot(base[:, 0], base[:, 1], color=color, lw=0.9)
        ax.plot(chain[:, i], chain[:, j], "-o", color=color, lw=1.8, ms=2.5)
    hand, desired = run.trajectory.hand[0], r.desired[name]
    ax.plot(desired[:, i], desired[:, j], "k--", lw=1.2, label="desired hand path")
    ax.plot(hand[:, i], hand[:, j], color="crimson", lw=1.4, label="hand path")
    ax.set_aspect("equal")
    ax.set(xlim=(lo[i], hi[i]), ylim=(lo[j], hi[j]), xlabel=f"{plane[0]} in Σ_I [m]", ylabel=f"{plane[1]} in Σ_I [m]")
    peak = r.controllers[name]["max_position_error_m"]
    ax.set_title(f"{name}: {plane} projection (peak hand error {1e3 * peak:.3g} mm)", fontsize=10)
    ax.grid(alpha=0.3)


def snapshot_figure(r: Fig4Result):
    """Rows: controllers; columns: projections. The robot every ``every`` seconds, hand and desired paths."""
    times, planes = r.snapshot_times, r.planes
    cmap = plt.get_cmap("viridis")
    everything = np.vstack([np.vstack(pair) for poses in r.snapshots.values() for pair in poses])
    lo, hi = _limits(everything)
    fig, axes = plt.subplots(len(r.runs), len(planes), figsize=(5.2 * len(planes) + 1.0, 4.2 * len(r.runs)),
                             squeeze=False, layout="constrained")
    for row, name in zip(axes, r.runs):
        for ax, plane in zip(row, planes):
            _snapshot_panel(ax, r, name, plane, lo, hi, cmap)
        row[0].legend(fontsize=8, loc="best")
    colors = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(times[0], times[-1]))
    fig.colorbar(colors, ax=axes, label=f"time of the drawn pose [s] (every {r.every:g} s): base outline, "
                 "links between joint origins", shrink=0.7)
    fig.suptitle(r.title)
    return fig


def _animation_panel(ax, r: Fig4Result, name: str, plane: str):
    i, j = PLANES[plane]
    poses = r.frames[name]
    lo, hi = _limits(np.vstack([np.vstack(pose) for pose in poses]))
    desired = r.desired[name]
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
    return ax, moving, poses, r.runs[name].trajectory.hand[0], r.frame_index[name]


def animation(r: Fig4Result, path) -> int:
    """Write a GIF of the controllers' motions side by side in one projection; returns the frame count.

    The static parts (axes, grid, desired path) are rendered once; each frame
    redraws only the robot, the hand's trail and the clock on that background
    (blitting), and Pillow writes the frames as a GIF playing in real time.
    """
    plane = r.planes[0]
    i, j = PLANES[plane]
    fig, axes = plt.subplots(1, len(r.runs), figsize=(4.2 * len(r.runs), 3.8), dpi=r.dpi, squeeze=False)
    panels = [_animation_panel(ax, r, name, plane) for ax, name in zip(axes[0], r.runs)]
    fig.tight_layout()
    fig.canvas.draw()
    background = fig.canvas.copy_from_bbox(fig.bbox)
    images = []
    for f, t in enumerate(r.frame_times):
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
    images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000 / r.fps), loop=0)
    return len(r.frame_times)


def write(r: Fig4Result, out) -> None:
    out.figure(lambda: snapshot_figure(r), "fig4")
    table = Table(["controller", "t_s", "hand_x_m", "hand_y_m", "hand_z_m", "desired_x_m", "desired_y_m",
                   "desired_z_m", "position_error_m", "base_rotation_deg"], r.pose_rows, title="The drawn poses")
    out.table(table, "poses")
    if r.animation:
        animation(r, out.path(r.animation["file"]))
    viewer.write(r.viewer, out)
