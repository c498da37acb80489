"""The renderer I(x) (Sec. V-D) against exact polygon clipping with shapely."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely

import pushsort_jax as P
from pushsort_jax import render as R
from pushsort_jax import scene as S

SIZE = 64
WORKSPACE = (0.5, 0.5)


def _pixel_boxes(size=SIZE, workspace=WORKSPACE):
    xs, ys, pixel = R.pixel_grid(workspace, size)
    x, y = np.meshgrid(xs, ys)
    return shapely.box(x - pixel / 2, y - pixel / 2, x + pixel / 2, y + pixel / 2), pixel


def _exact_coverage(polygons, boxes, pixel):
    """Fraction of every pixel covered by the union of ``polygons`` (shapely, exact)."""
    shape = shapely.union_all([shapely.Polygon(p) for p in polygons])
    return shapely.area(shapely.intersection(boxes, shape)) / pixel**2


@pytest.fixture(scope="module")
def coverage_fn():
    xs, ys, pixel = R.pixel_grid(WORKSPACE, SIZE)
    return jax.jit(lambda v: R.convex_coverage(v, jnp.asarray(xs), jnp.asarray(ys), pixel))


def _halfplane_oracle(normal, t):
    """Area of the unit pixel square (centre 0) where n . q <= t."""
    n = np.asarray(normal) / np.linalg.norm(normal)
    tangent = np.array([-n[1], n[0]])
    far = 10.0
    on_line = t * n
    half_plane = shapely.Polygon([on_line + far * tangent, on_line - far * tangent,
                                  on_line - far * tangent - far * n, on_line + far * tangent - far * n])
    return shapely.intersection(shapely.box(-0.5, -0.5, 0.5, 0.5), half_plane).area


def test_halfplane_coverage_is_exact():
    rng = np.random.default_rng(0)
    angles = np.concatenate([rng.uniform(-math.pi, math.pi, 40), [0.0, math.pi / 2, math.pi / 4, -3 * math.pi / 4]])
    for angle in angles:
        normal = np.array([math.cos(angle), math.sin(angle)])
        ts = np.linspace(-0.9, 0.9, 19)
        ours = np.asarray(R.halfplane_coverage(jnp.asarray(ts, jnp.float32), jnp.asarray(normal, jnp.float32)))
        exact = np.array([_halfplane_oracle(normal, t) for t in ts])
        np.testing.assert_allclose(ours, exact, atol=2e-5, err_msg=f"angle {angle}")


def test_axis_aligned_box_coverage_is_exact(coverage_fn):
    boxes, pixel = _pixel_boxes()
    rng = np.random.default_rng(1)
    for _ in range(5):
        half = rng.uniform(pixel / 2, 0.05, 2)  # sides of at least one pixel
        centre = rng.uniform(-0.15, 0.15, 2)
        corners = S.rect_corners(centre, half, 0.0)
        ours = np.asarray(coverage_fn(jnp.asarray(corners, jnp.float32)))
        np.testing.assert_allclose(ours, _exact_coverage([corners], boxes, pixel), atol=1e-4)


def test_rotated_box_coverage_is_close_to_exact(coverage_fn):
    """Errors are confined to corner pixels: bounded per pixel, and the area is nearly exact."""
    boxes, pixel = _pixel_boxes()
    rng = np.random.default_rng(2)
    for _ in range(20):
        half = rng.uniform([pixel / 2, pixel / 2], [0.04, 0.02])
        corners = S.rect_corners(rng.uniform(-0.2, 0.2, 2), half, rng.uniform(-math.pi, math.pi))
        ours = np.asarray(coverage_fn(jnp.asarray(corners, jnp.float32)))
        exact = _exact_coverage([corners], boxes, pixel)
        assert np.abs(ours - exact).max() < 0.05
        assert abs(ours.sum() - exact.sum()) < 0.02 * exact.sum()
        assert ours.min() >= 0 and ours.max() <= 1


def test_degenerate_polygon_covers_nothing(coverage_fn):
    corners = jnp.zeros((4, 2)) + 0.1
    assert float(jnp.max(coverage_fn(corners))) == 0.0


def grid_scene(shapes, classes, obstacles=(), workspace=WORKSPACE, seed=0):
    """Objects on a 7 cm grid with random headings (no sampling: `sample_scene` is slow)."""
    rng = np.random.default_rng(seed)
    side = math.ceil(math.sqrt(len(shapes)))
    objects = []
    for i, (shape, class_id) in enumerate(zip(shapes, classes)):
        x, y = (i % side - (side - 1) / 2) * 0.07, (i // side - (side - 1) / 2) * 0.07
        objects.append(S.ObjectSpec(shape, class_id, (x + rng.uniform(-0.005, 0.005), y, float(rng.uniform(-3, 3)))))
    return S.SceneSpec(objects=tuple(objects), pusher=S.PusherSpec((0.02, -0.12, 0.7)), num_classes=max(classes) + 1,
                       obstacles=tuple(obstacles), workspace=workspace)


@pytest.fixture(scope="module")
def mixed_scene():
    """Cubes and U-shapes of three classes, two obstacles, the pusher."""
    obstacles = (S.ObstacleSpec((0.18, 0.17), (0.03, 0.01), 0.4), S.ObstacleSpec((-0.2, 0.1), (0.012, 0.02), -1.0))
    return grid_scene(("u", "cube", "u", "cube", "cube", "cube", "cube", "u"), (0, 1, 2, 0, 1, 2, 0, 1), obstacles)


@pytest.fixture(scope="module")
def render_fn(mixed_scene):
    layout = P.world.Layout.of(mixed_scene)
    return jax.jit(jax.vmap(lambda a, s: R.render_layout(layout, a, s, SIZE)))


def _oracle_image(spec, object_poses, pusher_pose):
    """I(x) composited front over back in the renderer's order with exact shapely coverages."""
    boxes, pixel = _pixel_boxes(workspace=spec.workspace)
    image = np.ones((SIZE, SIZE, 3)) * np.asarray(R.FLOOR_COLOR)

    def over(image, polygons, color):
        alpha = _exact_coverage(polygons, boxes, pixel)[..., None]
        return image * (1 - alpha) + np.asarray(color) * alpha

    for o in spec.obstacles:
        image = over(image, [S.rect_corners(o.center, o.half_extents, o.yaw)], R.OBSTACLE_COLOR)
    for obj, pose in zip(spec.objects, object_poses):
        image = over(image, S.object_rects(obj.shape, pose), R.CLASS_RGB[obj.class_id])
    image = over(image, [S.rect_corners(pusher_pose[:2], spec.pusher.half_extents, pusher_pose[2])], R.PUSHER_COLOR)
    return image


def _states(spec, count):
    """The scene's initial state and ``count - 1`` randomly displaced copies."""
    rng = np.random.default_rng(3)
    poses = [spec.object_poses]
    pushers = [np.asarray(spec.pusher.pose, np.float32)]
    for _ in range(count - 1):
        poses.append(spec.object_poses + rng.normal(0, [0.01, 0.01, 0.3], spec.object_poses.shape).astype(np.float32))
        pushers.append(pushers[0] + rng.normal(0, [0.02, 0.02, 0.5], 3).astype(np.float32))
    return np.stack(poses), np.stack(pushers)


def test_render_matches_exact_compositing(mixed_scene, render_fn):
    spec = mixed_scene
    poses, pushers = _states(spec, 3)
    arrays = jax.tree.map(lambda x: jnp.stack([x] * 3), P.scene_arrays(spec))
    images = np.asarray(render_fn(arrays, P.WorldState(object_poses=jnp.asarray(poses), pusher_pose=jnp.asarray(pushers))))
    assert images.shape == (3, SIZE, SIZE, 3) and images.dtype == np.float32
    for k in range(3):
        oracle = _oracle_image(spec, poses[k], pushers[k])
        error = np.abs(images[k] - oracle)
        assert error.max() < 0.1, f"state {k}: max error {error.max()}"
        assert error.mean() < 2e-3, f"state {k}: mean error {error.mean()}"
    # Orientation, computed by hand: row 0 is +y, column 0 is -x; a cube's centre pixel has its colour.
    pixel = max(spec.workspace) / SIZE
    for obj, pose in zip(spec.objects, poses[0]):
        if obj.shape != "cube":
            continue
        row = int((spec.workspace[1] / 2 - pose[1]) // pixel)
        col = int((pose[0] + spec.workspace[0] / 2) // pixel)
        np.testing.assert_allclose(images[0, row, col], R.CLASS_RGB[obj.class_id], atol=1e-5)


def test_vmapped_render_equals_single_renders(mixed_scene, render_fn):
    spec = mixed_scene
    poses, pushers = _states(spec, 3)
    arrays = jax.tree.map(lambda x: jnp.stack([x] * 3), P.scene_arrays(spec))
    batched = np.asarray(render_fn(arrays, P.WorldState(object_poses=jnp.asarray(poses), pusher_pose=jnp.asarray(pushers))))
    layout = P.world.Layout.of(spec)
    single = jax.jit(lambda a, s: R.render_layout(layout, a, s, SIZE))
    for k in range(3):
        one = single(P.scene_arrays(spec), P.WorldState(object_poses=jnp.asarray(poses[k]), pusher_pose=jnp.asarray(pushers[k])))
        np.testing.assert_allclose(batched[k], np.asarray(one), atol=1e-6)


# One program per layout and size (op-by-op dispatch would compile each operation on its own).
render_jit = jax.jit(R.render_layout, static_argnums=(0, 3))


def test_padding_slots_are_not_drawn():
    """A padded cube layout (class -1, zero obstacle extents) draws the same as the exact layout."""
    spec = grid_scene(("cube",) * 5, (0, 1, 0, 1, 1), (S.ObstacleSpec((0.18, 0.17), (0.03, 0.01), 0.4),), seed=2)
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)
    exact = render_jit(P.world.Layout.of(spec), arrays, state, SIZE)
    padded_arrays = P.SceneArrays(
        classes=jnp.concatenate([arrays.classes, -jnp.ones(3, jnp.int32)]),
        obstacle_poses=jnp.concatenate([arrays.obstacle_poses, jnp.array([[0.1, 0.1, 0.3]])]),
        obstacle_half_extents=jnp.concatenate([arrays.obstacle_half_extents, jnp.zeros((1, 2))]),
        friction_scale=jnp.ones(8))
    padded_state = P.WorldState(object_poses=jnp.concatenate([state.object_poses, jnp.zeros((3, 3))]),
                                pusher_pose=state.pusher_pose)
    padded = render_jit(R.padded_layout(8, 2, spec.workspace), padded_arrays, padded_state, SIZE)
    np.testing.assert_allclose(np.asarray(padded), np.asarray(exact), atol=1e-6)


def test_non_square_workspace_marks_outside():
    spec = grid_scene(("cube",) * 4, (0, 1, 0, 1), workspace=(0.5, 0.3))
    image = np.asarray(render_jit(P.world.Layout.of(spec), P.scene_arrays(spec), P.initial_state(spec), 50))
    # Rows outside |y| <= 0.15 (of 0.5 m drawn over 50 px: 10 rows at the top and bottom).
    np.testing.assert_allclose(image[:9], np.broadcast_to(R.OUTSIDE_COLOR, image[:9].shape), atol=1e-6)
    np.testing.assert_allclose(image[-9:], np.broadcast_to(R.OUTSIDE_COLOR, image[-9:].shape), atol=1e-6)
