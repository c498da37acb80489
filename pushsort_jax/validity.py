"""The push path and validity (Sec. V-A): where an action takes the pusher (`target_pose`,
`pusher_path`), which actions are valid before simulating them (`action_mask`: the path clear of
obstacles and inside the workspace; `push_touches_nothing`), what the engines report of a
simulated push (`PushInfo`) and the test on its outcome (`objects_in_bounds`), with the planar
footprints these tests use.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from pushsort_jax.actions import NUM_ACTIONS
from pushsort_jax.geometry import box_footprint, polygons_overlap, swept_overlap
from pushsort_jax.mjcf import SceneArrays, World, WorldState
from pushsort_jax.pytree import pytree_dataclass


@pytree_dataclass
class PushInfo:
    """What the planner needs to know about one push.

    Attributes:
      contact: ``[]`` bool, the pusher touched an object during the push.
      valid: ``[]`` bool, the action was allowed and the resulting state is valid.
      path_blocked: ``[]`` bool, the pusher's own path left the workspace or hit an obstacle;
        such a push is not simulated and the state is returned unchanged.
      diverged: ``[]`` bool, the physics produced NaN or runaway speeds.
      penetration: ``[]`` float, deepest remaining penetration after the push (m).
      overflow: ``[]`` bool, the engine's contact or constraint buffers overflowed, so
        contacts were dropped: the push failed and is invalid (Warp engine; False elsewhere).
      solver_limit: ``[]`` bool, the constraint solver or its line search stopped at its
        iteration limit on some substep (Warp engine; False elsewhere). Counted, not invalid.
    """

    contact: jax.Array
    valid: jax.Array
    path_blocked: jax.Array
    diverged: jax.Array
    penetration: jax.Array
    overflow: jax.Array
    solver_limit: jax.Array


# ----------------------------------------------------------------------------------------
# Planar geometry in JAX


def _rot(yaw: jax.Array) -> jax.Array:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


def transform(points: jax.Array, pose: jax.Array) -> jax.Array:
    """Map ``[..., 2]`` points from a frame at ``pose`` to the world."""
    return points @ _rot(pose[2]).T + pose[:2]


def rect_vertices(pose: jax.Array, half_extents: jax.Array) -> jax.Array:
    """``[4, 2]`` corners of a rectangle at ``pose`` (counter-clockwise)."""
    return box_footprint(pose[:2], pose[2], half_extents)


def object_footprints(world: World, state: WorldState) -> jax.Array:
    """``[N, 4, 2]`` world-frame footprint-hull vertices of every object (for Eq. 2)."""
    return jax.vmap(transform)(jnp.asarray(world.outlines), state.object_poses)


def obstacle_footprints(arrays: SceneArrays) -> jax.Array:
    """``[M, 4, 2]`` corners of every obstacle."""
    return jax.vmap(rect_vertices)(arrays.obstacle_poses, arrays.obstacle_half_extents)


def _inside(points: jax.Array, workspace: tuple[float, float]) -> jax.Array:
    w, h = workspace
    return jnp.all((jnp.abs(points[..., 0]) <= w / 2) & (jnp.abs(points[..., 1]) <= h / 2))


def target_pose(world: World, pusher_pose: jax.Array, action: jax.Array) -> jax.Array:
    """The pusher pose after ``action`` (robot-centric, Sec. V-A)."""
    delta = jnp.asarray(world.actions)[action]
    xy = pusher_pose[:2] + _rot(pusher_pose[2]) @ delta[:2]
    yaw = pusher_pose[2] + delta[2]
    # Keep yaw in (-pi, pi] so that poses stay comparable.
    yaw = jnp.arctan2(jnp.sin(yaw), jnp.cos(yaw))
    return jnp.concatenate([xy, yaw[None]])


def pusher_path(start: jax.Array, end: jax.Array, fractions: jax.Array) -> jax.Array:
    """``[S, 3]`` poses at ``fractions [S]`` of the straight pusher motion from ``start`` to
    ``end``, unwrapping yaw along the short way."""
    dyaw = jnp.arctan2(jnp.sin(end[2] - start[2]), jnp.cos(end[2] - start[2]))
    delta = jnp.concatenate([end[:2] - start[:2], dyaw[None]])
    return start + fractions[:, None] * delta


def path_blocked(world: World, arrays: SceneArrays, pusher_pose: jax.Array, action: jax.Array) -> jax.Array:
    """True if the pusher's own motion would leave its region (the workspace, widened by
    ``layout.pusher_margin``) or enter an obstacle.

    The path is checked at every substep position (at most 3.1 mm apart for 16 or more
    substeps, well below the smallest obstacle side), which is what the simulation would do.
    """
    end = target_pose(world, pusher_pose, action)
    fractions = jnp.linspace(0.0, 1.0, world.physics.push_steps + 1)
    poses = pusher_path(pusher_pose, end, fractions)
    half = jnp.asarray(world.layout.pusher_half_extents)
    rects = jax.vmap(rect_vertices, in_axes=(0, None))(poses, half)  # [S, 4, 2]
    outside = ~_inside(rects, world.layout.pusher_region)
    if world.num_obstacles == 0:
        return outside
    obstacles = obstacle_footprints(arrays)
    hits = jax.vmap(lambda r: jax.vmap(lambda o: polygons_overlap(r, o))(obstacles))(rects)
    return outside | jnp.any(hits)


CONTACT_FREE_SLACK = 1e-3
"""Clearance (m) a push must keep from every object to be answered without simulation: it
covers the pusher's tracking error (about 0.1 mm) with a wide margin."""


def push_touches_nothing(world: World, state: WorldState, end: jax.Array) -> jax.Array:
    """True if the pusher's straight motion from ``state.pusher_pose`` to ``end`` keeps more
    than `CONTACT_FREE_SLACK` from every object's footprint hull.

    Such a push has a known outcome without simulation: the pusher ends at ``end`` and every
    object stays where it is (objects at rest, no contact: Gamma leaves them). The region the
    pusher sweeps: for a translation, its rectangle swept along the shift (exact,
    `geometry.swept_overlap`); with a turn, the regular octagon around its centre that holds
    the disc of its corner radius, swept along the shift. Conservative: False does not mean
    that the push touches something. Obstacles are `path_blocked`'s matter.
    """
    start = state.pusher_pose
    shift = end[:2] - start[:2]
    turn = jnp.arctan2(jnp.sin(end[2] - start[2]), jnp.cos(end[2] - start[2]))
    half = world.layout.pusher_half_extents
    rect = rect_vertices(start, jnp.asarray(half, start.dtype))
    corners = np.arange(8) * (np.pi / 4) + np.pi / 8
    reach = math.hypot(*half) / math.cos(math.pi / 8)  # the octagon's apothem is the corner radius
    disc = start[:2] + jnp.asarray(reach * np.stack([np.cos(corners), np.sin(corners)], 1), start.dtype)
    objects = object_footprints(world, state)  # [N, 4, 2]
    hits = lambda shape: jax.vmap(lambda o: swept_overlap(shape, shift, o, CONTACT_FREE_SLACK))(objects)
    return ~jnp.any(jnp.where(jnp.abs(turn) > 0, hits(disc), hits(rect)))


def action_mask(world: World, arrays: SceneArrays, state: WorldState) -> jax.Array:
    """``[10]`` bool: actions whose pusher path is clear (a-priori validity)."""
    return ~jax.vmap(lambda a: path_blocked(world, arrays, state.pusher_pose, a))(jnp.arange(NUM_ACTIONS))


EDGE_APPROACH = 0.001
"""How much nearer to the edge (m) an object must end than it started for
`PhysicsConfig.edge_margin` to judge it: objects only nudged by a push stay allowed."""


def edge_clearance(world: World, state: WorldState) -> jax.Array:
    """``[N]`` each object's distance (m) from the workspace's nearest edge, over its footprint's
    vertices; negative where the footprint leaves the workspace."""
    w, h = world.layout.workspace
    points = object_footprints(world, state)
    return jnp.min(jnp.minimum(w / 2 - jnp.abs(points[..., 0]), h / 2 - jnp.abs(points[..., 1])), axis=-1)


def objects_in_bounds(world: World, state: WorldState, before: WorldState | None = None) -> jax.Array:
    """True if every object's footprint lies inside the workspace, and, with the world's
    ``physics.edge_margin`` and the state ``before`` the push, no object ended within that
    margin of an edge more than `EDGE_APPROACH` nearer to it than it started."""
    inside = _inside(object_footprints(world, state), world.layout.workspace)
    margin = world.physics.edge_margin
    if before is None or not margin:  # static: the default judges as it always did
        return inside
    clearance, start = edge_clearance(world, state), edge_clearance(world, before)
    return inside & ~jnp.any((clearance < margin) & (clearance < start - EDGE_APPROACH))
