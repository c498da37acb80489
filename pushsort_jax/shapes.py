"""The objects' shapes (Sec. VI-A, Fig. 5): cubes and U-shapes as unions of boxes, with their
outlines, radii and areas, and the pusher's size. Plain numbers, no JAX or MuJoCo.
"""

from __future__ import annotations

from typing import Literal

import numpy as np


Shape = Literal["cube", "u"]
SHAPES: tuple[str, ...] = ("cube", "u")

CUBE_SIZE = 0.025
"""Edge of the paper's cubes: 2.5 cm x 2.5 cm (Sec. VI-A)."""

# The U-shape is three boxes around an opening that holds a cube with 4.5 mm to spare on each
# side, so that it "can surround a cube" (Sec. VI-A) and cubes can get trapped inside it.
U_OUTER = (0.05, 0.04)
"""Outer width (across the opening) and depth of the U-shape."""
U_WALL = 0.008
"""Wall thickness of the U-shape."""

# The pusher is a 2 cm x 5 cm paddle: wide enough to push several cubes at once (multi-object
# pushing is what makes the task tractable, Sec. II) and narrow enough to slip between clusters.
PUSHER_HALF_EXTENTS = (0.01, 0.025)


def box_parts(shape: str) -> tuple[tuple[float, float, float, float], ...]:
    """The boxes making up an object shape, in the object's frame.

    Returns a tuple of ``(center_x, center_y, half_x, half_y)``. The object frame's origin is
    the area centroid, so that the pose's position *is* the centroid ``x_m`` of Eq. (3).
    The U opens towards ``+x``.
    """
    if shape == "cube":
        h = CUBE_SIZE / 2
        return ((0.0, 0.0, h, h),)
    if shape == "u":
        width, depth = U_OUTER
        t = U_WALL
        # Base along the back (-x side), two arms along +x.
        parts = [
            (-depth / 2 + t / 2, 0.0, t / 2, width / 2),
            (t / 2, width / 2 - t / 2, (depth - t) / 2, t / 2),
            (t / 2, -width / 2 + t / 2, (depth - t) / 2, t / 2),
        ]
        areas = np.array([4 * p[2] * p[3] for p in parts])
        centers = np.array([p[:2] for p in parts])
        cx, cy = (areas[:, None] * centers).sum(0) / areas.sum()
        return tuple((px - cx, py - cy, hx, hy) for px, py, hx, hy in parts)
    raise ValueError(f"shape: unknown object shape {shape!r}; expected one of {SHAPES}")


def shape_outline(shape: str) -> np.ndarray:
    """Vertices ``[V, 2]`` whose convex hull is the shape's footprint hull (object frame).

    Sorted(x) (Eq. 2) only depends on convex hulls, so a U-shape is represented by the four
    corners of its outer rectangle.
    """
    parts = box_parts(shape)
    corners = []
    for cx, cy, hx, hy in parts:
        corners += [(cx - hx, cy - hy), (cx + hx, cy - hy), (cx + hx, cy + hy), (cx - hx, cy + hy)]
    corners = np.array(corners)
    lo, hi = corners.min(0), corners.max(0)
    return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def shape_radius(shape: str) -> float:
    """Radius of the smallest origin-centred disc containing the shape."""
    return float(np.linalg.norm(shape_outline(shape), axis=1).max())


def shape_area(shape: str) -> float:
    return float(sum(4 * hx * hy for _, _, hx, hy in box_parts(shape)))
