"""The image I(x) of a state that the learned rollout policy sees (Sec. V-D, Fig. 3).

``render(world, arrays, state)`` draws ONE state as ``f32[S, S, 3]`` in [0, 1] (the paper:
S = 256): the workspace floor, the obstacles, every object's footprint filled in its class
colour (`show.CLASS_COLORS`), and the pusher on top. It is pure and jit-able; the search
vmaps it over the K rollouts of a wave, and trials are vmapped on top of that.

Picture convention: the square image spans the larger side of the workspace, centred on the
origin, so pixels are square with side ``p = max(w, h) / S``; row 0 is the top (+y), column 0
the left (-x). Pixel ``(i, j)`` has its centre at ``x = -S p / 2 + (j + 1/2) p``,
``y = +S p / 2 - (i + 1/2) p``. Pixels outside the workspace (non-square workspaces only)
are `OUTSIDE_COLOR`.

Anti-aliasing: every shape is a union of convex polygons (a cube is one box, a U-shape three,
see `scene.box_parts`), and each polygon's coverage of a pixel is the product, over its
edges, of the *exact* fraction of the pixel square on the inner side of that edge's line (the
CDF of a trapezoid, `halfplane_coverage`). That product is exact for an axis-aligned box
whose sides are at least a pixel long; elsewhere it errs only at pixels that contain a
corner (tests/test_render.py bounds the error against exact polygon clipping with shapely).
Layers are composited front over back, ``colour <- colour (1 - a) + layer a``, with one
alpha per object (the sum of its disjoint parts' coverages, so a U-shape has no seams).

Padding: an object whose class is negative is not drawn, nor is an obstacle whose half
extents are zero. That lets one compiled renderer draw scenes with fewer objects or
obstacles than the layout has slots (the autoencoder's training images, `training.images`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax import scene as scene_lib
from pushsort_jax import show
from pushsort_jax import world as world_lib
from pushsort_jax.geometry import box_footprint
from pushsort_jax.world import Layout, SceneArrays, World, WorldState

IMAGE_SIZE = 256
"""Side of I(x) in the paper (Sec. V-D)."""

FLOOR_COLOR = (1.0, 1.0, 1.0)
OUTSIDE_COLOR = (0.8, 0.8, 0.8)
OBSTACLE_COLOR = (0.45, 0.45, 0.45)
PUSHER_COLOR = (0.0, 0.0, 0.0)


def _hex_to_rgb(color: str) -> tuple[float, float, float]:
    color = color.lstrip("#")
    return tuple(int(color[k:k + 2], 16) / 255.0 for k in (0, 2, 4))


CLASS_RGB = np.array([_hex_to_rgb(c) for c in show.CLASS_COLORS], np.float32)
"""``[8, 3]`` the class colours of `show.CLASS_COLORS` as RGB in [0, 1]; class c gets row c % 8."""


def pixel_grid(workspace: tuple[float, float], size: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Pixel-centre coordinates ``xs [S]`` (columns) and ``ys [S]`` (rows), and the pixel side."""
    if size < 1:
        raise ValueError(f"size: must be at least 1, got {size}")
    pixel = max(workspace) / size
    centres = (np.arange(size) + 0.5) * pixel - size * pixel / 2
    return centres.astype(np.float32), centres[::-1].astype(np.float32).copy(), float(pixel)


def halfplane_coverage(t: jax.Array, normal: jax.Array) -> jax.Array:
    """Exact fraction of a unit pixel square whose points q satisfy ``n . (q - c) <= t``.

    ``c`` is the pixel centre and ``n`` a unit vector; ``t`` is in pixel units. For q uniform
    on the square, ``n . (q - c)`` is the sum of two uniforms of widths ``|n_x|`` and ``|n_y|``,
    so the fraction is their (trapezoidal) convolution's CDF, piecewise quadratic in ``t``.

    Args:
      t: ``[...]`` offsets in pixels.
      normal: ``[2]`` unit normal.
    """
    a = jnp.max(jnp.abs(normal))
    b = jnp.maximum(jnp.min(jnp.abs(normal)), 1e-6)  # b -> 0 is the axis-aligned limit
    outer, inner = (a + b) / 2, (a - b) / 2
    rising = (t + outer) ** 2 / (2 * a * b)
    flat = b / (2 * a) + (t + inner) / a
    falling = 1 - (outer - t) ** 2 / (2 * a * b)
    return jnp.where(t <= -outer, 0.0, jnp.where(t < -inner, rising, jnp.where(t <= inner, flat, jnp.where(t < outer, falling, 1.0))))


def convex_coverage(vertices: jax.Array, xs: jax.Array, ys: jax.Array, pixel: float) -> jax.Array:
    """``f32[S_y, S_x]`` coverage of every pixel by a convex polygon ``[V, 2]`` (counter-clockwise).

    The product of `halfplane_coverage` over the polygon's edges (see the module docstring).
    A degenerate polygon (zero area) covers nothing.
    """
    edges = jnp.roll(vertices, -1, axis=0) - vertices  # [V, 2]
    length = jnp.linalg.norm(edges, axis=1)
    degenerate = jnp.any(length <= 0)
    safe = jnp.where(length > 0, length, 1.0)
    normals = jnp.stack([edges[:, 1], -edges[:, 0]], axis=1) / safe[:, None]  # outward for CCW
    normals = jnp.where((length > 0)[:, None], normals, jnp.array([1.0, 0.0]))
    offsets = jnp.sum(normals * vertices, axis=1)  # n . v on each edge's line

    def edge(normal, offset):
        # Distance of each pixel centre outside the edge's line, in pixels.
        outside = (normal[0] * xs[None, :] + normal[1] * ys[:, None] - offset) / pixel
        return halfplane_coverage(-outside, normal)

    coverage = jnp.prod(jax.vmap(edge)(normals, offsets), axis=0)
    return jnp.where(degenerate, 0.0, coverage)


def _object_parts(layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """Static ``[N, P, 2]`` part centres and half extents (object frame), P = most parts of
    any shape; missing parts have zero half extents (they cover nothing)."""
    parts = [scene_lib.box_parts(s) for s in layout.shapes]
    most = max((len(p) for p in parts), default=1)
    centres = np.zeros((len(parts), most, 2), np.float32)
    halves = np.zeros((len(parts), most, 2), np.float32)
    for i, object_parts in enumerate(parts):
        for k, (cx, cy, hx, hy) in enumerate(object_parts):
            centres[i, k] = (cx, cy)
            halves[i, k] = (hx, hy)
    return centres, halves


def _over(image: jax.Array, color: jax.Array, alpha: jax.Array) -> jax.Array:
    return image * (1 - alpha[..., None]) + color * alpha[..., None]


def render_layout(layout: Layout, arrays: SceneArrays, state: WorldState, size: int = IMAGE_SIZE) -> jax.Array:
    """I(x) as ``f32[size, size, 3]`` in [0, 1] for ONE state of a layout (see module docstring).

    Args:
      layout: the static layout (object shapes, obstacle count, workspace, pusher size).
      arrays: the trial's classes ``[N]`` and obstacles ``[M, 3]``, ``[M, 2]``.
      state: object poses ``[N, 3]`` and the pusher pose ``[3]``.
      size: image side S (static).
    """
    xs_np, ys_np, pixel = pixel_grid(layout.workspace, size)
    xs, ys = jnp.asarray(xs_np), jnp.asarray(ys_np)
    coverage = lambda vertices: convex_coverage(vertices, xs, ys, pixel)
    w, h = layout.workspace
    floor = coverage(box_footprint(jnp.zeros(2), jnp.zeros(()), jnp.array([w / 2, h / 2])))
    image = jnp.broadcast_to(jnp.asarray(OUTSIDE_COLOR, jnp.float32), (size, size, 3))
    image = _over(image, jnp.asarray(FLOOR_COLOR, jnp.float32), floor)

    def draw_obstacle(image, obstacle):
        pose, half = obstacle
        alpha = coverage(box_footprint(pose[:2], pose[2], half)) * jnp.all(half > 0)
        return _over(image, jnp.asarray(OBSTACLE_COLOR, jnp.float32), alpha), None

    if layout.num_obstacles:
        image, _ = jax.lax.scan(draw_obstacle, image, (arrays.obstacle_poses, arrays.obstacle_half_extents))

    centres, halves = _object_parts(layout)
    palette = jnp.asarray(CLASS_RGB)

    def draw_object(image, obj):
        pose, class_id, part_centres, part_halves = obj
        world_centres = world_lib.transform(part_centres, pose)
        part_alpha = jax.vmap(lambda centre, half: coverage(box_footprint(centre, pose[2], half)) * jnp.all(half > 0))(
            world_centres, part_halves)
        # Parts of one object are disjoint, so their coverages add up.
        alpha = jnp.minimum(jnp.sum(part_alpha, axis=0), 1.0) * (class_id >= 0)
        color = palette[jnp.maximum(class_id, 0) % palette.shape[0]]
        return _over(image, color, alpha), None

    if layout.shapes:
        image, _ = jax.lax.scan(
            draw_object, image, (state.object_poses, arrays.classes, jnp.asarray(centres), jnp.asarray(halves)))
    pusher = coverage(box_footprint(state.pusher_pose[:2], state.pusher_pose[2], jnp.asarray(layout.pusher_half_extents)))
    image = _over(image, jnp.asarray(PUSHER_COLOR, jnp.float32), pusher)
    return jnp.clip(image, 0.0, 1.0)


def render(world: World, arrays: SceneArrays, state: WorldState, size: int = IMAGE_SIZE) -> jax.Array:
    """I(x) of Sec. V-D for ONE state of ``world``'s layout: ``f32[size, size, 3]`` in [0, 1]."""
    return render_layout(world.layout, arrays, state, size)


def padded_layout(num_slots: int, num_obstacle_slots: int, workspace=(0.5, 0.5),
                  pusher_half_extents=scene_lib.PUSHER_HALF_EXTENTS) -> Layout:
    """A cube layout with ``num_slots`` object and ``num_obstacle_slots`` obstacle slots, for
    drawing scenes of up to that many cubes and obstacles with one compiled renderer (pad
    classes with -1 and obstacle half extents with 0)."""
    return Layout(("cube",) * num_slots, num_obstacle_slots, tuple(workspace), tuple(pusher_half_extents))
