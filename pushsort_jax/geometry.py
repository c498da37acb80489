"""Planar geometry for the sorted test: box footprints and exact convex-hull distances.

Every function here handles one instance and is pure and jit-able; callers vmap it.
Shapes are checked in Python (they are static), so a wrong shape raises a ValueError
that names the argument, at trace time, without costing anything inside jit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# GJK on the Minkowski difference of two planar polytopes terminates after at most as
# many iterations as that difference has hull vertices; in practice it needs well under
# ten. The cap only guards against rounding-induced stalls.
_GJK_MAX_ITERATIONS = 64
# Relative gap between the upper bound |v| and the lower bound v.w/|v| at which |v| is
# accepted as the distance: far below any distance the sorted test (eps = 5 cm) resolves.
_GJK_RELATIVE_TOLERANCE = 1e-6


def _check_shape(name: str, x, expected: tuple) -> None:
    """Raises ValueError unless x's shape matches expected (None matches any size)."""
    shape = np.shape(x)
    if len(shape) != len(expected) or any(
        e is not None and s != e for s, e in zip(shape, expected)
    ):
        pattern = "[" + ", ".join("*" if e is None else str(e) for e in expected) + "]"
        raise ValueError(f"{name} must have shape {pattern}, got {tuple(shape)}")


def box_footprint(center_xy: jax.Array, yaw: jax.Array, half_extents: jax.Array) -> jax.Array:
    """Corners of a rotated rectangle, counter-clockwise.

    Args:
      center_xy: [2] centre of the rectangle.
      yaw: [] rotation about +z in radians (counter-clockwise seen from above).
      half_extents: [2] half side lengths along the rectangle's own x and y axes.

    Returns:
      [4, 2] corners in counter-clockwise order, starting at the local (-x, -y) corner.
    """
    _check_shape("center_xy", center_xy, (2,))
    _check_shape("yaw", yaw, ())
    _check_shape("half_extents", half_extents, (2,))
    center_xy = jnp.asarray(center_xy)
    half_extents = jnp.asarray(half_extents, dtype=center_xy.dtype)
    signs = jnp.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], center_xy.dtype)
    local = signs * half_extents
    cos, sin = jnp.cos(yaw), jnp.sin(yaw)
    rotation = jnp.array([[cos, -sin], [sin, cos]], dtype=center_xy.dtype)
    return center_xy + local @ rotation.T


def polygons_overlap(a, b, gap: float = 0.0, xp=jnp):
    """Separating-axis test of two convex polygons ``a [K, 2]`` and ``b [L, 2]``: True unless
    some edge normal of either separates them by more than ``gap`` metres.

    The one overlap test of the package, for host code and jitted code alike: ``xp`` is
    ``jax.numpy`` (default; jit- and vmap-able, `world.path_blocked`, `training.images`) or
    ``numpy`` (scene generation and validation on the host, `scene.rects_overlap`, which must
    not trace: it runs thousands of times per scene, and its arithmetic fixes which scene a
    seed gives). Both run the same operations in the same order.
    """
    separated = []
    for poly in (a, b):
        edges = xp.roll(poly, -1, axis=0) - poly
        normals = xp.stack([edges[:, 1], -edges[:, 0]], 1)
        normals = normals / xp.linalg.norm(normals, axis=1, keepdims=True)
        pa, pb = a @ normals.T, b @ normals.T
        separated.append(xp.any((pa.min(0) - pb.max(0) > gap) | (pb.min(0) - pa.max(0) > gap)))
        if xp is np and separated[-1]:
            return False  # on the host the first separating axis decides (the samplers' hot loop)
    return ~(separated[0] | separated[1])


def _edge_normals(poly: jax.Array) -> jax.Array:
    """``[K, 2]`` unit outward normals of a counter-clockwise convex polygon's edges."""
    edges = jnp.roll(poly, -1, axis=0) - poly
    normals = jnp.stack([edges[:, 1], -edges[:, 0]], 1)
    return normals / jnp.linalg.norm(normals, axis=1, keepdims=True)


def swept_overlap(a: jax.Array, shift: jax.Array, b: jax.Array, gap: float = 0.0) -> jax.Array:
    """`polygons_overlap` for convex polygon ``a [K, 2]`` swept along the straight translation
    ``shift [2]`` (every point it passes: the Minkowski sum of ``a`` and the segment from 0 to
    ``shift``) against convex polygon ``b [L, 2]``.

    The swept shape's edge normals are ``a``'s and the normal of ``shift``, so the separating
    axes are those, ``b``'s, and that normal; on each, ``a``'s projection widens by the
    shift's. Exact for ``gap = 0`` and, like `polygons_overlap`, conservative for a positive
    gap (True unless some axis separates them by more than ``gap``). ``shift = 0`` gives
    `polygons_overlap(a, b, gap)`.
    """
    _check_shape("a", a, (None, 2))
    _check_shape("shift", shift, (2,))
    _check_shape("b", b, (None, 2))
    normals_a = _edge_normals(a)
    length = jnp.linalg.norm(shift)
    moving = length > 0
    across = jnp.where(moving, jnp.stack([shift[1], -shift[0]]) / jnp.where(moving, length, 1.0), normals_a[0])
    axes = jnp.concatenate([normals_a, _edge_normals(b), across[None]])
    pa, pb, ps = a @ axes.T, b @ axes.T, axes @ shift
    lo, hi = pa.min(0) + jnp.minimum(ps, 0.0), pa.max(0) + jnp.maximum(ps, 0.0)
    return ~jnp.any((lo - pb.max(0) > gap) | (pb.min(0) - hi > gap))


def _cross(a: jax.Array, b: jax.Array) -> jax.Array:
    return a[0] * b[1] - a[1] * b[0]


def _closest_to_origin_on_segment(a: jax.Array, b: jax.Array) -> jax.Array:
    """Point of segment [a, b] ([2] each) closest to the origin; a == b is allowed."""
    ab = b - a
    length_sq = ab @ ab
    nondegenerate = length_sq > 0
    t = -(a @ ab) / jnp.where(nondegenerate, length_sq, 1.0)
    t = jnp.where(nondegenerate, jnp.clip(t, 0.0, 1.0), 0.0)
    return a + t * ab


def _support(points: jax.Array, mask: jax.Array, direction: jax.Array) -> jax.Array:
    """Masked point of points [K, 2] furthest along direction [2]."""
    scores = jnp.where(mask, points @ direction, -jnp.inf)
    return points[jnp.argmax(scores)]


def convex_hull_distance(
    points_a: jax.Array,
    mask_a: jax.Array,
    points_b: jax.Array,
    mask_b: jax.Array,
) -> jax.Array:
    """Exact Euclidean distance between the convex hulls of two planar point sets, Eq. (1).

    d_c(CH(A), CH(B)) = min_{a in CH(A), b in CH(B)} |a - b|, computed as the distance
    from the origin to CH(A - B) with GJK (Gilbert-Johnson-Keerthi). For polytopes GJK
    is exact: every iterate v is a point of CH(A - B), so |v| is an upper bound, and the
    support point w in direction -v gives the lower bound v.w/|v| (a separating slab);
    it stops when the two agree to a relative 1e-6, or when no point of A - B brings
    the simplex closer (which, up to rounding, only happens at the optimum). Only
    masked-in points count; hulls may be degenerate (single points, segments).

    Args:
      points_a: [Ka, 2] points whose hull is A.
      mask_a: [Ka] bool, which rows of points_a belong to the set.
      points_b: [Kb, 2] points whose hull is B.
      mask_b: [Kb] bool, which rows of points_b belong to the set.

    Returns:
      [] distance: 0 when the hulls touch or overlap, +inf when either set is empty.
    """
    _check_shape("points_a", points_a, (None, 2))
    _check_shape("mask_a", mask_a, (np.shape(points_a)[0],))
    _check_shape("points_b", points_b, (None, 2))
    _check_shape("mask_b", mask_b, (np.shape(points_b)[0],))
    dtype = jnp.result_type(points_a, points_b, jnp.float32)
    points_a = jnp.asarray(points_a, dtype)
    points_b = jnp.asarray(points_b, dtype)
    mask_a = jnp.asarray(mask_a, bool)
    mask_b = jnp.asarray(mask_b, bool)

    def support_of_difference(direction):
        return _support(points_a, mask_a, direction) - _support(points_b, mask_b, -direction)

    start = support_of_difference(jnp.array([1.0, 0.0], dtype))

    # The simplex is kept as an edge (a, b) of A - B, possibly a == b; v is its point
    # closest to the origin. A triangle is only formed transiently: if it contains the
    # origin the hulls overlap, otherwise its closest point lies on one of its edges.
    def keep_going(state):
        _, _, _, _, done, iteration = state
        return ~done & (iteration < _GJK_MAX_ITERATIONS)

    def step(state):
        a, b, v, v_sq, _, iteration = state
        w = support_of_difference(-v)
        converged = (v_sq - v @ w <= _GJK_RELATIVE_TOLERANCE * v_sq) | (v_sq == 0)
        edge_starts = jnp.stack([a, a, b])
        edge_ends = jnp.stack([b, w, w])
        candidates = jnp.stack(
            [v, _closest_to_origin_on_segment(a, w), _closest_to_origin_on_segment(b, w)]
        )
        candidate_sq = jnp.sum(candidates**2, axis=-1)
        # Ties go to the old edge (index 0), so a w that brings nothing stops the loop.
        best = jnp.argmin(candidate_sq)
        s1, s2, s3 = _cross(b - a, -a), _cross(w - b, -b), _cross(a - w, -w)
        origin_inside = ((s1 > 0) & (s2 > 0) & (s3 > 0)) | ((s1 < 0) & (s2 < 0) & (s3 < 0))
        improved = ~converged & (origin_inside | (best != 0))
        new_v = jnp.where(origin_inside, jnp.zeros_like(v), candidates[best])
        new_v_sq = jnp.where(origin_inside, 0.0, candidate_sq[best]).astype(dtype)
        a = jnp.where(improved, edge_starts[best], a)
        b = jnp.where(improved, edge_ends[best], b)
        v = jnp.where(improved, new_v, v)
        v_sq = jnp.where(improved, new_v_sq, v_sq)
        done = ~improved | (v_sq == 0)
        return a, b, v, v_sq, done, iteration + 1

    initial = (start, start, start, start @ start, jnp.array(False), jnp.array(0))
    _, _, _, v_sq, _, _ = jax.lax.while_loop(keep_going, step, initial)
    both_nonempty = jnp.any(mask_a) & jnp.any(mask_b)
    return jnp.where(both_nonempty, jnp.sqrt(v_sq), jnp.inf)
