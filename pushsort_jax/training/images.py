"""The autoencoder's images: random cube scenes sampled in JAX, rendered on the device."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from pushsort_jax import render as render_lib
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.geometry import box_footprint, polygons_overlap
from pushsort_jax.training.presets import AutoencoderTrainConfig, ImageDistribution
from pushsort_jax.world import SceneArrays, WorldState


def _boxes_overlap(centre_a, yaw_a, half_a, centre_b, yaw_b, half_b, gap) -> jax.Array:
    """`geometry.polygons_overlap` of two rotated rectangles given as centres ``[2]``, yaws
    ``[]`` and half extents ``[2]``."""
    return polygons_overlap(box_footprint(centre_a, yaw_a, half_a), box_footprint(centre_b, yaw_b, half_b), gap)


def _first(ok: jax.Array) -> tuple[jax.Array, jax.Array]:
    return jnp.argmax(ok), jnp.any(ok)


def check_packing_fits(dist: ImageDistribution) -> None:
    """Raise ValueError unless the cubes' central square fits the workspace for every scene of
    ``dist``: the most cubes (``objects[1]``) at the lowest packing (``packing[0]``) need a
    square of side sqrt(n a / packing) inside the workspace less a cube's reach each side.
    (Clamping that square instead would silently raise the packing above what was asked.)"""
    cube, margin = scene_lib.CUBE_SIZE, scene_lib.shape_radius("cube")
    need = math.sqrt(dist.objects[1] * cube**2 / dist.packing[0])
    room = min(dist.workspace) - 2 * margin
    if need > room:
        raise ValueError(
            f"packing: {dist.objects[1]} cubes (objects {dist.objects}) at packing {dist.packing[0]:g} "
            f"(packing {dist.packing}) need a {need:.3f} m square, but workspace {dist.workspace} leaves "
            f"{room:.3f} m; raise packing[0], lower objects[1] or widen the workspace")


def sample_image_scene(dist: ImageDistribution, key: jax.Array) -> tuple[SceneArrays, WorldState]:
    """One random cube scene, padded to ``dist.objects[1]`` objects and ``dist.obstacles[1]``
    obstacles (class -1 / half extents 0 mark empty slots, which `render` skips).

    The counts of cubes, classes and obstacles and the packing density are drawn per scene;
    cubes are placed one by one at the first of ``candidates`` uniform proposals in the
    central square that keeps 1 mm from every placed cube, obstacles (area 0.5-2 cube areas,
    aspect ratio 1-4, Sec. VI-A) 3 cm from cubes and each other, and the pusher (heading a
    multiple of 45 degrees) 1 cm from everything and, where a proposal allows, within 6 cm of
    a cube. A cube with no fitting proposal is left out. For ONE scene; vmap it.

    Not `scene.sample_scene`, on purpose: that is the host (numpy) rejection sampler whose
    seeds fix the evaluation's scenes, one `SceneDistribution` with fixed counts; this one
    draws other scenes (counts, classes and packing vary per image; cubes only; padded to
    fixed slots for one compiled renderer) and runs jitted on the device for every batch, so
    no image is stored. Both use the one overlap test, `geometry.polygons_overlap`.

    Raises ValueError where the packing cannot fit the workspace (`check_packing_fits`).
    """
    check_packing_fits(dist)
    n_slots, m_slots = dist.objects[1], dist.obstacles[1]
    w, h = dist.workspace
    cube = scene_lib.CUBE_SIZE
    r = dist.candidates
    # All random numbers in a few draws up front: threefry inlined in every scan body
    # would make the program several times slower to compile.
    k_counts, k_cubes, k_classes, k_obstacles, k_pusher = jax.random.split(key, 5)
    counts = jax.random.uniform(k_counts, (4,))
    n = dist.objects[0] + jnp.floor(counts[0] * (dist.objects[1] - dist.objects[0] + 1)).astype(jnp.int32)
    num_classes = dist.classes[0] + jnp.floor(counts[1] * (dist.classes[1] - dist.classes[0] + 1)).astype(jnp.int32)
    m = dist.obstacles[0] + jnp.floor(counts[2] * (dist.obstacles[1] - dist.obstacles[0] + 1)).astype(jnp.int32)
    packing = dist.packing[0] + counts[3] * (dist.packing[1] - dist.packing[0])
    side = jnp.sqrt(n * cube**2 / packing)  # fits the workspace: `check_packing_fits`
    half_cube = jnp.full(2, cube / 2)
    cube_draws = jax.random.uniform(k_cubes, (n_slots, r, 3))
    obstacle_draws = jax.random.uniform(k_obstacles, (m_slots, r, 6))
    pusher_draws = jax.random.uniform(k_pusher, (r, 3))

    def inside(centre, yaw, half, shrink):
        c, s = jnp.abs(jnp.cos(yaw)), jnp.abs(jnp.sin(yaw))
        reach = jnp.array([c * half[0] + s * half[1], s * half[0] + c * half[1]])
        return jnp.all(jnp.abs(centre) + reach <= (jnp.array([w, h]) - shrink) / 2)

    def clash(box, boxes, present, gap):
        hits = jax.vmap(lambda c, y, hf: _boxes_overlap(*box, c, y, hf, gap))(*boxes)
        return jnp.any(hits & present)

    cube_halves = jnp.broadcast_to(half_cube, (n_slots, 2))

    def place_cube(carry, inputs):
        centres, yaws, placed = carry
        i, u = inputs
        xy = (u[:, :2] - 0.5) * side
        yaw = (u[:, 2] * 2 - 1) * math.pi
        ok = jax.vmap(lambda c, y: inside(c, y, half_cube, 0.002)
                      & ~clash((c, y, half_cube), (centres, yaws, cube_halves), placed, 0.001))(xy, yaw)
        j, found = _first(ok)
        found = found & (i < n)
        carry = (centres.at[i].set(xy[j]), yaws.at[i].set(yaw[j]), placed.at[i].set(found))
        return carry, None

    (centres, yaws, placed), _ = jax.lax.scan(
        place_cube, (jnp.zeros((n_slots, 2)), jnp.zeros(n_slots), jnp.zeros(n_slots, bool)),
        (jnp.arange(n_slots), cube_draws))
    cubes = (centres, yaws, cube_halves)
    poses = jnp.concatenate([centres, yaws[:, None]], 1)
    classes = jax.random.permutation(k_classes, jnp.arange(n_slots) % num_classes)
    classes = jnp.where(placed, classes, -1).astype(jnp.int32)

    def place_obstacle(carry, inputs):
        o_centres, o_yaws, o_halves, present = carry
        index, u = inputs
        area = (0.5 + 1.5 * u[:, 0]) * cube**2
        aspect = 1.0 + 3.0 * u[:, 1]
        hx = jnp.sqrt(area * aspect) / 2
        half = jnp.stack([hx, area / (4 * hx)], 1)
        centre = (u[:, 2:4] - 0.5) * jnp.array([w - 0.06, h - 0.06])
        yaw = (u[:, 4] * 2 - 1) * math.pi
        ok = jax.vmap(lambda c, y, hf: inside(c, y, hf, 0.01) & ~clash((c, y, hf), cubes, placed, 0.03)
                      & ~clash((c, y, hf), (o_centres, o_yaws, o_halves), present, 0.03))(centre, yaw, half)
        j, found = _first(ok)
        found = found & (index < m)
        carry = (o_centres.at[index].set(centre[j]), o_yaws.at[index].set(yaw[j]),
                 o_halves.at[index].set(jnp.where(found, half[j], 0.0)), present.at[index].set(found))
        return carry, None

    (o_centres, o_yaws, o_halves, o_present), _ = jax.lax.scan(
        place_obstacle, (jnp.zeros((m_slots, 2)), jnp.zeros(m_slots), jnp.zeros((m_slots, 2)), jnp.zeros(m_slots, bool)),
        (jnp.arange(m_slots), obstacle_draws))
    obstacles = (o_centres, o_yaws, o_halves)

    xy = (pusher_draws[:, :2] - 0.5) * jnp.array([w - 0.08, h - 0.08])
    yaw = jnp.floor(pusher_draws[:, 2] * 8) * (math.pi / 4)
    pusher_half = jnp.asarray(scene_lib.PUSHER_HALF_EXTENTS)
    free = jax.vmap(lambda c, y: ~clash((c, y, pusher_half), cubes, placed, 0.01)
                    & ~clash((c, y, pusher_half), obstacles, o_present, 0.01))(xy, yaw)
    near = jax.vmap(lambda c, y: clash((c, y, pusher_half), cubes, placed, 0.06))(xy, yaw)
    j = jnp.argmax(2 * (free & near) + free)
    arrays = SceneArrays(classes=classes, obstacle_poses=jnp.concatenate([o_centres, o_yaws[:, None]], 1),
                         obstacle_half_extents=o_halves, friction_scale=jnp.ones(n_slots))
    state = WorldState(object_poses=poses, pusher_pose=jnp.concatenate([xy[j], yaw[j, None]]))
    return arrays, state


def image_layout(dist: ImageDistribution) -> world_lib.Layout:
    """The padded cube layout that draws every scene of ``dist``."""
    return render_lib.padded_layout(dist.objects[1], dist.obstacles[1], dist.workspace)


def sample_images(config: AutoencoderTrainConfig, data_key: jax.Array, indices: jax.Array) -> jax.Array:
    """Images ``[B, S, S, 3]`` number ``indices [B]`` of the autoencoder's data set (pure)."""
    layout = image_layout(config.images)

    def one(index):
        arrays, state = sample_image_scene(config.images, jax.random.fold_in(data_key, index))
        return render_lib.render_layout(layout, arrays, state, config.model.image_size)

    return jax.vmap(one)(indices)
