"""Top-down pictures of scenes and episodes with matplotlib (no GL needed)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from matplotlib import animation, patches
from matplotlib.figure import Figure

from pushsort_jax import files
from pushsort_jax import scene as scene_lib

CLASS_COLORS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")
"""Class colours, also used by the renderer of the learned policy."""


def figure(width: float, height: float) -> Figure:
    """A figure that is not registered with pyplot: drawing files never touches the
    user's backend (inline plots in a notebook keep working) and needs no display."""
    return Figure(figsize=(width, height))


def _rect_patch(center, half, yaw, **kw) -> patches.Polygon:
    corners = scene_lib.rect_corners(center, half, yaw)
    return patches.Polygon(corners, closed=True, **kw)


def draw_state(ax, spec: scene_lib.SceneSpec, object_poses=None, pusher_pose=None, title: str | None = None):
    """Draw one state of ``spec`` on a matplotlib axis.

    Args:
      object_poses: ``[N, 3]``; defaults to the scene's initial poses.
      pusher_pose: ``[3]``; defaults to the scene's initial pusher pose.
    """
    object_poses = spec.object_poses if object_poses is None else np.asarray(object_poses)
    pusher_pose = spec.pusher.pose if pusher_pose is None else np.asarray(pusher_pose)
    w, h = spec.workspace
    # The workspace boundary is the axes frame itself (limits set to the workspace).
    for side in ax.spines.values():
        side.set_linewidth(1.5)
    for obstacle in spec.obstacles:
        ax.add_patch(_rect_patch(obstacle.center, obstacle.half_extents, obstacle.yaw, fc="0.45", ec="0.2"))
    for obj, pose in zip(spec.objects, object_poses):
        color = CLASS_COLORS[obj.class_id % len(CLASS_COLORS)]
        for rect in scene_lib.object_rects(obj.shape, pose):
            ax.add_patch(patches.Polygon(rect, closed=True, fc=color, ec="k", lw=0.4))
    ax.add_patch(_rect_patch(pusher_pose[:2], spec.pusher.half_extents, pusher_pose[2], fc="k", ec="k"))
    # A tick on the pusher's heading so robot-centric actions can be read off the picture.
    x, y, yaw = (float(v) for v in pusher_pose)
    ax.plot([x, x + 0.02 * math.cos(yaw)], [y, y + 0.02 * math.sin(yaw)], c="w", lw=1.2)
    ax.set_xlim(-w / 2, w / 2)
    ax.set_ylim(-h / 2, h / 2)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=9)
    return ax


def save_png(path, spec, object_poses=None, pusher_pose=None, title=None, size: float = 5.0) -> None:
    """Write one state as a PNG."""
    fig = figure(size, size * spec.workspace[1] / spec.workspace[0])
    ax = fig.add_subplot()
    draw_state(ax, spec, object_poses, pusher_pose, title)
    fig.tight_layout()
    files.save_figure(path, fig, dpi=100)


def save_gif(path, spec, object_poses: Sequence, pusher_poses: Sequence, titles: Sequence[str] | None = None,
             fps: int = 4, size: float = 4.0) -> None:
    """Write a sequence of states ``[T, N, 3]`` / ``[T, 3]`` as an animated GIF."""
    object_poses = np.asarray(object_poses)
    pusher_poses = np.asarray(pusher_poses)
    if len(object_poses) != len(pusher_poses):
        raise ValueError(
            f"pusher_poses: {len(pusher_poses)} frames, but object_poses has {len(object_poses)}"
        )
    fig = figure(size, size * spec.workspace[1] / spec.workspace[0])
    ax = fig.add_subplot()

    def frame(t):
        ax.clear()
        draw_state(ax, spec, object_poses[t], pusher_poses[t], titles[t] if titles else f"step {t}")

    anim = animation.FuncAnimation(fig, frame, frames=len(object_poses))
    with files.atomic_path(path) as tmp:
        anim.save(tmp, writer=animation.PillowWriter(fps=fps))
