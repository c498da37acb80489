"""Tests of the objective (Eqs. 2-7) and its geometry against exact, independent oracles:
a plain-Python transcription of Eqs. (3)-(7) and shapely's convex-hull distances.

Every jitted function is built once at module level with fixed shapes, so the module
compiles each of them once.
"""

from __future__ import annotations

import math
import types

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from shapely.geometry import MultiPoint, Polygon

from pushsort_jax.episode import WallReward
from pushsort_jax.geometry import box_footprint, convex_hull_distance
from pushsort_jax.objective import MIN_CENTER_DISTANCE, heuristic_reward, is_sorted, reward_terms, wall_terms

EPS = 0.05  # the paper's epsilon, metres
CUBE_HALF = 0.0125  # 2.5 cm cubes

# heuristic_reward is cheap to compile; it retraces per (num_classes, N, M) combination.
_reward = jax.jit(heuristic_reward, static_argnames="num_classes")


def _batched_reward(centroids, classes, obstacle_centroids, lam):
    return jax.vmap(
        lambda c, k, o, l: heuristic_reward(c, k, o, num_classes=3, lam=l)
    )(centroids, classes, obstacle_centroids, lam)


_batched_reward = jax.jit(chex.assert_max_traces(_batched_reward, n=1))

# is_sorted scenes: 3 classes of 4 cubes, 2 obstacles, evaluated in batches of 56.
SCENE_CLASSES = np.repeat(np.arange(3), 4)
SCENE_BATCH = 56


def _batched_is_sorted(footprints, classes, obstacle_footprints):
    return jax.vmap(lambda f, k, o: is_sorted(f, k, o, num_classes=3, eps=EPS))(
        footprints, classes, obstacle_footprints
    )


_batched_is_sorted = jax.jit(chex.assert_max_traces(_batched_is_sorted, n=1))


def _u_scene_is_sorted(footprints, classes):
    no_obstacles = jnp.zeros((0, 4, 2), footprints.dtype)
    return jax.vmap(lambda f, k: is_sorted(f, k, no_obstacles, num_classes=2, eps=EPS))(
        footprints, classes
    )


_u_scene_is_sorted = jax.jit(chex.assert_max_traces(_u_scene_is_sorted, n=1))
def _batched_hull_distance(points_a, mask_a, points_b, mask_b):
    return jax.vmap(convex_hull_distance)(points_a, mask_a, points_b, mask_b)


_batched_hull_distance = jax.jit(chex.assert_max_traces(_batched_hull_distance, n=1))


# ----------------------------------------------------------------------------------------
# Oracles.


def reward_oracle(centroids, classes, obstacle_centroids, num_classes, lam):
    """Eqs. (3)-(7) transcribed literally in float64 Python."""
    centroids = np.asarray(centroids, np.float64)
    means = [centroids[classes == i].mean(axis=0) for i in range(num_classes)]

    def p(i, x):
        return math.exp(-lam * float(np.sum((np.asarray(x) - means[i]) ** 2)))

    total = 0.0
    for i in range(num_classes):
        members = centroids[classes == i]
        total += sum(math.log(p(i, x)) for x in members) / len(members)  # Eq. (3)
        for j in range(i):
            total += math.log(1.0 - p(i, means[j]))  # Eq. (4)
        for obstacle in obstacle_centroids:
            total += math.log(1.0 - p(i, obstacle))  # Eq. (5)
    d_cent = min(  # Eq. (6)
        float(np.linalg.norm(means[i] - means[j]))
        for i in range(num_classes)
        for j in range(num_classes)
        if i != j
    )
    return total / d_cent  # Eq. (7)


def class_hulls(footprints, classes, num_classes):
    return [
        MultiPoint(np.asarray(footprints)[classes == i].reshape(-1, 2)).convex_hull
        for i in range(num_classes)
    ]


def sorted_oracle(footprints, classes, obstacle_footprints, num_classes, eps=EPS):
    """Eq. (2) with shapely's exact distances; also returns the smallest distance."""
    hulls = class_hulls(footprints, classes, num_classes)
    obstacles = [Polygon(o) for o in np.asarray(obstacle_footprints)]
    distances = [hulls[i].distance(hulls[j]) for i in range(num_classes) for j in range(i)]
    distances += [h.distance(o) for h in hulls for o in obstacles]
    return min(distances) > eps, min(distances)


# ----------------------------------------------------------------------------------------
# Scene builders (numpy, independent of box_footprint).


def rectangle(center, yaw, half_extents):
    local = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * np.asarray(half_extents)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.asarray(center) + local @ np.array([[c, -s], [s, c]]).T


def cube(center, yaw):
    return rectangle(center, yaw, (CUBE_HALF, CUBE_HALF))


def random_scene(rng):
    """3 clusters of 4 rotated cubes with a random spread, and 2 random obstacles."""
    centers = rng.uniform(0.0, 0.5, (3, 2))
    spread = rng.uniform(0.002, 0.03)
    positions = centers[SCENE_CLASSES] + rng.normal(0.0, spread, (12, 2))
    footprints = np.stack([cube(p, rng.uniform(0, 2 * np.pi)) for p in positions])
    obstacles = np.stack(
        [
            rectangle(
                rng.uniform(0.0, 0.5, 2),
                rng.uniform(0, 2 * np.pi),
                rng.uniform(0.005, 0.025, 2),
            )
            for _ in range(2)
        ]
    )
    return footprints, obstacles


def _cluster(rng, slot, count=4):
    return [cube(np.asarray(slot) + rng.uniform(-0.04, 0.04, 2), rng.uniform(0, 2 * np.pi))
            for _ in range(count)]


def _toward_x(rng, x_range, count=3):
    """Cubes whose corners all lie in the x range, well away from the x = 0..gap slab."""
    return [
        cube((rng.uniform(*x_range), rng.uniform(-0.06, 0.06)), rng.uniform(0, 2 * np.pi))
        for _ in range(count)
    ]


def threshold_scene(rng, target, left_feature, right_feature, gap):
    """A scene whose smallest hull distance is exactly `gap`, realised by the features.

    In a local frame, class 0's hull ends at x = 0 and the right-hand body (class 1, or
    obstacle 0) starts at x = gap; the closest points are (0, 0) and (gap, 0), on a
    'vertex' (a cube turned by 45 degrees, tip on the x axis) or an 'edge' (an axis-aligned
    face crossing the x axis). Everything else lies behind those slabs or far away. A
    random rigid motion then removes any axis alignment.
    """
    diagonal = CUBE_HALF * math.sqrt(2)
    if left_feature == "vertex":
        tip = cube((-diagonal, 0.0), math.pi / 4)
    else:
        tip = cube((-CUBE_HALF, rng.uniform(-0.8, 0.8) * CUBE_HALF), 0.0)
    class0 = [tip] + _toward_x(rng, (-0.14, -0.06))
    if right_feature == "vertex":
        near = rectangle((gap + diagonal, 0.0), math.pi / 4, (CUBE_HALF, CUBE_HALF))
    else:
        half = (0.01, 0.02)
        near = rectangle((gap + half[0], rng.uniform(-0.8, 0.8) * half[1]), 0.0, half)
    class2 = _cluster(rng, (0.05, 0.4))
    far_obstacle = rectangle((0.45, 0.0), rng.uniform(0, np.pi), (0.02, 0.01))
    if target == "class":
        class1 = [near] + _toward_x(rng, (gap + 0.06, gap + 0.14))
        obstacles = [rectangle((0.05, -0.4), rng.uniform(0, np.pi), (0.02, 0.01)), far_obstacle]
    else:
        class1 = _cluster(rng, (0.05, -0.4))
        obstacles = [near, far_obstacle]
    footprints = np.stack(class0 + class1 + class2)
    obstacles = np.stack(obstacles)

    angle = rng.uniform(0, 2 * np.pi)
    c, s = math.cos(angle), math.sin(angle)
    rotation = np.array([[c, -s], [s, c]])
    offset = rng.uniform(0.1, 0.4, 2)
    return footprints @ rotation.T + offset, obstacles @ rotation.T + offset


# ----------------------------------------------------------------------------------------
# heuristic_reward.


def _random_reward_state(rng, num_classes, num_obstacles, num_objects=12):
    classes = np.concatenate(
        [np.arange(num_classes), rng.integers(0, num_classes, num_objects - num_classes)]
    )
    rng.shuffle(classes)
    centroids = rng.uniform(0.0, 0.5, (num_objects, 2)).astype(np.float32)
    obstacles = rng.uniform(0.0, 0.5, (num_obstacles, 2)).astype(np.float32)
    return centroids, classes.astype(np.int32), obstacles


@pytest.mark.parametrize("num_classes", [2, 3, 4])
@pytest.mark.parametrize("num_obstacles", [0, 1, 3])
def test_reward_matches_transcription(num_classes, num_obstacles):
    rng = np.random.default_rng(100 * num_classes + num_obstacles)
    for lam in (5.0, 20.0, 80.0):
        centroids, classes, obstacles = _random_reward_state(rng, num_classes, num_obstacles)
        got = float(_reward(centroids, classes, obstacles, num_classes=num_classes, lam=lam))
        want = reward_oracle(centroids, classes, obstacles, num_classes, lam)
        np.testing.assert_allclose(got, want, rtol=2e-5)
        assert got < 0.0


def test_reward_hand_computed():
    # lam = 0.1. Class 0: (-1, 0), (1, 0), mean (0, 0); class 1: (3, 1), (3, -1), mean (3, 0).
    # Eq. (3): each object is 1 from its mean, so E_0^self = E_1^self = -0.1.
    # Eq. (4): E_10^other = ln(1 - e^{-0.1 * 9}) = ln(1 - 0.4065697) = -0.5218354.
    # Eq. (5): obstacle at (0, 4) is 4 from mu_0 and 5 from mu_1:
    #   ln(1 - e^{-1.6}) = -0.2255170,  ln(1 - e^{-2.5}) = -0.0856505.
    # Eq. (6): d_cent = 3.
    # Eq. (7): g = (-0.2 - 0.5218354 - 0.2255170 - 0.0856505) / 3 = -0.3443343.
    centroids = np.array([[-1.0, 0.0], [1.0, 0.0], [3.0, 1.0], [3.0, -1.0]], np.float32)
    classes = np.array([0, 0, 1, 1], np.int32)
    obstacles = np.array([[0.0, 4.0]], np.float32)
    got = float(_reward(centroids, classes, obstacles, num_classes=2, lam=0.1))
    np.testing.assert_allclose(got, -0.3443343132973194, rtol=1e-6)
    # The same hand-computed terms, one by one (the research-variant API).
    terms = reward_terms(centroids, classes, obstacles, num_classes=2, lam=0.1)
    np.testing.assert_allclose(terms.e_self, [-0.1, -0.1], rtol=1e-6)
    np.testing.assert_allclose(terms.e_other, [[0.0, 0.0], [-0.5218354, 0.0]], rtol=1e-6)
    np.testing.assert_allclose(terms.e_obst, [-0.2255170, -0.0856505], rtol=1e-5)
    np.testing.assert_allclose(terms.d_cent, 3.0, rtol=1e-6)
    np.testing.assert_allclose(terms.combine(), got, rtol=1e-6)


def test_reward_increases_when_a_class_gets_compact():
    rng = np.random.default_rng(1)
    for _ in range(10):
        centroids, classes, obstacles = _random_reward_state(rng, 3, 2)
        members = classes == 1
        mean = centroids[members].mean(axis=0)
        compact = centroids.copy()
        compact[members] = mean + 0.5 * (centroids[members] - mean)  # mean unchanged
        before = float(_reward(centroids, classes, obstacles, num_classes=3, lam=20.0))
        after = float(_reward(compact, classes, obstacles, num_classes=3, lam=20.0))
        assert after > before


def test_reward_increases_when_classes_move_apart():
    rng = np.random.default_rng(2)
    no_obstacles = np.zeros((0, 2), np.float32)
    for _ in range(10):
        centroids, classes, _ = _random_reward_state(rng, 3, 0)
        means = np.stack([centroids[classes == i].mean(axis=0) for i in range(3)])
        # Rigidly translate each class so every pairwise mean distance grows by 1.5x.
        apart = centroids + 0.5 * (means - means.mean(axis=0))[classes]
        before = float(_reward(centroids, classes, no_obstacles, num_classes=3, lam=20.0))
        after = float(_reward(apart, classes, no_obstacles, num_classes=3, lam=20.0))
        assert after > before


def test_reward_increases_when_obstacles_move_away():
    rng = np.random.default_rng(3)
    for _ in range(10):
        centroids, classes, obstacles = _random_reward_state(rng, 3, 2)
        # Farther from every class mean, since all means lie in [0, 0.5]^2.
        far = obstacles + np.float32(2.0)
        before = float(_reward(centroids, classes, obstacles, num_classes=3, lam=20.0))
        after = float(_reward(centroids, classes, far, num_classes=3, lam=20.0))
        assert after > before


def test_reward_finite_on_degenerate_states():
    no_obstacles = np.zeros((0, 2), np.float32)
    # Both class means at (0.1, 0): d_cent = 0 in the paper.
    coinciding = np.array([[0.0, 0.0], [0.2, 0.0], [0.1, 0.1], [0.1, -0.1]], np.float32)
    classes = np.array([0, 0, 1, 1], np.int32)
    g = _reward(coinciding, classes, no_obstacles, num_classes=2, lam=20.0)
    assert np.isfinite(g) and g < 0
    # ... and an obstacle centroid on a class mean.
    on_mean = np.array([[0.1, 0.0]], np.float32)
    g = _reward(coinciding, classes, on_mean, num_classes=2, lam=20.0)
    assert np.isfinite(g) and g < 0
    # All objects of a class on one point (E^self = 0), and far-apart classes with a large
    # lam, where p underflows to 0 and 1 - p rounds to 1.
    stacked = np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 0.0], [5.0, 0.1]], np.float32)
    for lam in (1e-3, 20.0, 1e4):
        assert np.isfinite(_reward(stacked, classes, no_obstacles, num_classes=2, lam=lam))
    # A class with no objects is left out: same value as with two classes.
    three = _reward(coinciding[[0, 1, 2, 3]], np.array([0, 0, 2, 2], np.int32), no_obstacles,
                    num_classes=3, lam=20.0)
    np.testing.assert_allclose(three, _reward(coinciding, classes, no_obstacles,
                                              num_classes=2, lam=20.0), rtol=1e-6)


def test_reward_floor_is_tiny():
    # The floor only bites below a micron: 1 mm apart still matches the paper exactly.
    centroids = np.array([[0.0, 0.0], [0.02, 0.0], [0.001, 0.0], [0.021, 0.0]], np.float32)
    classes = np.array([0, 0, 1, 1], np.int32)
    obstacles = np.zeros((0, 2), np.float32)
    got = float(_reward(centroids, classes, obstacles, num_classes=2, lam=20.0))
    want = reward_oracle(centroids, classes, obstacles, 2, 20.0)
    np.testing.assert_allclose(got, want, rtol=1e-4)
    assert MIN_CENTER_DISTANCE < 1e-3


def test_reward_vmap_matches_loop():
    rng = np.random.default_rng(4)
    states = [_random_reward_state(rng, 3, 2) for _ in range(8)]
    centroids, classes, obstacles = (np.stack(x) for x in zip(*states))
    lams = np.linspace(5.0, 50.0, 8).astype(np.float32)
    batched = np.asarray(_batched_reward(centroids, classes, obstacles, lams))
    looped = [float(_reward(c, k, o, num_classes=3, lam=l))
              for c, k, o, l in zip(centroids, classes, obstacles, lams)]
    np.testing.assert_allclose(batched, looped, rtol=1e-6)


def test_reward_rejects_bad_static_arguments():
    centroids = np.zeros((4, 2), np.float32)
    classes = np.array([0, 0, 1, 1], np.int32)
    obstacles = np.zeros((0, 2), np.float32)
    with pytest.raises(ValueError, match="centroids"):
        heuristic_reward(np.zeros((4, 3)), classes, obstacles, num_classes=2, lam=1.0)
    with pytest.raises(ValueError, match="classes"):
        heuristic_reward(centroids, classes[:3], obstacles, num_classes=2, lam=1.0)
    with pytest.raises(ValueError, match="classes"):
        heuristic_reward(centroids, classes.astype(np.float32), obstacles, num_classes=2, lam=1.0)
    with pytest.raises(ValueError, match="obstacle_centroids"):
        heuristic_reward(centroids, classes, np.zeros((2,)), num_classes=2, lam=1.0)
    with pytest.raises(ValueError, match="num_classes"):
        heuristic_reward(centroids, classes, obstacles, num_classes=1, lam=1.0)
    with pytest.raises(ValueError, match="lam"):
        heuristic_reward(centroids, classes, obstacles, num_classes=2, lam=0.0)


# ----------------------------------------------------------------------------------------
# The walls as obstacles (episode.WallReward, our variant of Eq. 5).

WORKSPACE = (0.5, 0.4)


def wall_oracle(centroids, classes, num_classes, lam_wall, workspace=WORKSPACE):
    """sum_i sum_walls ln(1 - p_i(x_w)), x_w the wall's point nearest to mu_i, in float64."""
    centroids = np.asarray(centroids, np.float64)
    half_w, half_h = workspace[0] / 2, workspace[1] / 2
    total = 0.0
    for i in range(num_classes):
        mx, my = centroids[classes == i].mean(axis=0)
        for wall_point in ((-half_w, my), (half_w, my), (mx, -half_h), (mx, half_h)):
            total += math.log(1.0 - math.exp(-lam_wall * ((wall_point[0] - mx) ** 2 + (wall_point[1] - my) ** 2)))
    return total


def _wall_reward(centroids, classes, obstacles, *, num_classes, lam, lam_wall):
    # Eager (the walls' lambda is part of the static config, so a jit would compile per value).
    # WallReward reads only the workspace, the classes, the obstacles and the object centroids.
    world = types.SimpleNamespace(layout=types.SimpleNamespace(workspace=WORKSPACE))
    arrays = types.SimpleNamespace(classes=classes, obstacle_poses=jnp.pad(obstacles, ((0, 0), (0, 1))))
    state = types.SimpleNamespace(object_poses=jnp.pad(centroids, ((0, 0), (0, 1))))
    return WallReward(lam_wall)(world, arrays, state, num_classes=num_classes, lam=lam)


@pytest.mark.parametrize("num_classes", [2, 4])
def test_wall_reward_matches_transcription(num_classes):
    rng = np.random.default_rng(7 + num_classes)
    for lam, lam_wall in ((20.0, 100.0), (100.0, 400.0), (100.0, 1600.0)):
        centroids, classes, obstacles = _random_reward_state(rng, num_classes, 2)
        centroids = centroids * np.float32(0.8) - np.float32([0.2, 0.2])  # inside the 0.5 x 0.4 workspace
        obstacles = obstacles - np.float32(0.25)
        got = float(_wall_reward(centroids, classes, obstacles, num_classes=num_classes, lam=lam,
                                     lam_wall=lam_wall))
        d_cent = min(float(np.linalg.norm(centroids[classes == i].mean(0) - centroids[classes == j].mean(0)))
                     for i in range(num_classes) for j in range(i))
        want = (reward_oracle(centroids, classes, obstacles, num_classes, lam) * d_cent
                + wall_oracle(centroids, classes, num_classes, lam_wall)) / d_cent
        np.testing.assert_allclose(got, want, rtol=2e-5)


def test_wall_terms_hand_computed():
    # Class 0 mean (0, -0.15), class 1 mean (0.2, 0.1) in the 0.5 x 0.4 workspace, lam 400.
    # Class 0 is 0.25, 0.25, 0.05, 0.35 from the walls at x = -0.25, 0.25, y = -0.2, 0.2:
    #   ln(1 - e^-25) * 2 + ln(1 - e^-1) + ln(1 - e^-49) = -0.4586751 (the y = -0.2 wall dominates).
    # Class 1 is 0.45, 0.05, 0.3, 0.1 away: ln(1 - e^-1) + ln(1 - e^-4) + tiny = -0.4771606.
    centroids = np.array([[-0.05, -0.15], [0.05, -0.15], [0.2, 0.1]], np.float32)
    classes = np.array([0, 0, 1], np.int32)
    got = wall_terms(centroids, classes, WORKSPACE, num_classes=2, lam=400.0)
    want = [math.log(1 - math.exp(-25)) * 2 + math.log(1 - math.exp(-1)) + math.log(1 - math.exp(-49)),
            math.log(1 - math.exp(-81)) + math.log(1 - math.exp(-1)) + math.log(1 - math.exp(-36))
            + math.log(1 - math.exp(-4))]
    np.testing.assert_allclose(got, want, rtol=1e-5)
    np.testing.assert_allclose(want, [-0.4586751, -0.4771606], rtol=1e-6)
    # A class without objects adds nothing.
    np.testing.assert_allclose(wall_terms(centroids, classes, WORKSPACE, num_classes=3, lam=400.0)[2], 0.0)


def test_wall_terms_rise_as_a_class_leaves_the_wall():
    classes = np.array([0, 0, 1, 1], np.int32)
    values = []
    for y in (-0.19, -0.17, -0.15, -0.1, 0.0):  # class 0 from 1 cm off the bottom wall to the middle
        centroids = np.array([[-0.02, y], [0.02, y], [0.1, 0.1], [0.12, 0.1]], np.float32)
        values.append(float(wall_terms(centroids, classes, WORKSPACE, num_classes=2, lam=400.0)[0]))
    assert all(a < b for a, b in zip(values, values[1:])), values


def test_wall_reward_rejects_bad_arguments():
    classes = np.array([0, 1], np.int32)
    with pytest.raises(ValueError, match="lam_wall"):
        WallReward(0.0)
    with pytest.raises(ValueError, match="workspace"):
        wall_terms(np.zeros((2, 2)), classes, (0.5, 0.0), num_classes=2, lam=400.0)
    with pytest.raises(ValueError, match="lam"):
        wall_terms(np.zeros((2, 2)), classes, WORKSPACE, num_classes=2, lam=-1.0)
    with pytest.raises(ValueError, match="centroids"):
        wall_terms(np.zeros((2, 3)), classes, WORKSPACE, num_classes=2, lam=400.0)


# ----------------------------------------------------------------------------------------
# is_sorted.


def _sorted_batch(footprints, obstacles):
    return np.asarray(
        _batched_is_sorted(
            np.asarray(footprints, np.float32),
            np.broadcast_to(SCENE_CLASSES, (len(footprints), 12)).astype(np.int32),
            np.asarray(obstacles, np.float32),
        )
    )


def test_is_sorted_matches_shapely_on_random_scenes():
    rng = np.random.default_rng(5)
    outcomes = []
    for _ in range(5):
        scenes = [random_scene(rng) for _ in range(SCENE_BATCH)]
        footprints, obstacles = (np.stack(x) for x in zip(*scenes))
        got = _sorted_batch(footprints, obstacles)
        for g, f, o in zip(got, footprints, obstacles):
            want, margin = sorted_oracle(f, SCENE_CLASSES, o, 3)
            if abs(margin - EPS) > 1e-5:  # nothing of measure zero decided by rounding
                assert bool(g) == want, margin
        outcomes += list(got)
    assert 0.25 < np.mean(outcomes) < 0.75


def test_classes_without_objects_change_neither_g_nor_sorted():
    """A batch of tasks with 2-4 classes plans every lane with 4 (`pushsort eval --mix-tasks`): the
    empty classes' terms are left out of Eqs. (3)-(6) and their hulls are at +inf in Eq. (2)."""
    rng = np.random.default_rng(8)
    for num_classes in (2, 3):
        for lam in (5.0, 80.0):
            centroids, classes, obstacles = _random_reward_state(rng, num_classes, 2)
            own = float(_reward(centroids, classes, obstacles, num_classes=num_classes, lam=lam))
            np.testing.assert_allclose(float(_reward(centroids, classes, obstacles, num_classes=4, lam=lam)), own,
                                       rtol=1e-6)
    padded = jax.jit(jax.vmap(lambda f, k, o: is_sorted(f, k, o, num_classes=5, eps=EPS)))
    scenes = [random_scene(rng) for _ in range(SCENE_BATCH)]
    footprints, obstacles = (np.asarray(np.stack(x), np.float32) for x in zip(*scenes))
    classes = np.broadcast_to(SCENE_CLASSES, (SCENE_BATCH, 12)).astype(np.int32)
    got = np.asarray(padded(footprints, classes, obstacles))
    np.testing.assert_array_equal(got, _sorted_batch(footprints, obstacles))
    assert 0 < got.sum() < SCENE_BATCH  # both outcomes occur


def test_is_sorted_at_the_threshold():
    rng = np.random.default_rng(6)
    kinds = [
        ("class", "vertex", "vertex"),
        ("class", "vertex", "edge"),
        ("class", "edge", "vertex"),
        ("class", "edge", "edge"),
        ("obstacle", "vertex", "vertex"),
        ("obstacle", "vertex", "edge"),
        ("obstacle", "edge", "vertex"),
    ]
    cases = [
        (kind, gap)
        for kind in kinds
        for gap in (EPS - 0.001, EPS + 0.001)
        for _ in range(4)
    ]
    assert len(cases) == SCENE_BATCH
    scenes = [threshold_scene(rng, *kind, gap) for kind, gap in cases]
    # Every construction realises exactly the intended smallest distance.
    for (kind, gap), (f, o) in zip(cases, scenes):
        _, margin = sorted_oracle(f, SCENE_CLASSES, o, 3)
        np.testing.assert_allclose(margin, gap, atol=1e-9, err_msg=str(kind))
    footprints, obstacles = (np.stack(x) for x in zip(*scenes))
    got = _sorted_batch(footprints, obstacles)
    want = np.array([gap > EPS for _, gap in cases])
    np.testing.assert_array_equal(got, want)
    assert want.any() and not want.all()


def _u_shape(center, yaw):
    """Vertices of a U-shaped object's three rectangular parts, [12, 2]."""
    parts = [((0.0, -0.02), (0.03, 0.0075)), ((-0.0225, 0.0075), (0.0075, 0.02)),
             ((0.0225, 0.0075), (0.0075, 0.02))]
    c, s = math.cos(yaw), math.sin(yaw)
    rotation = np.array([[c, -s], [s, c]])
    local = np.concatenate([rectangle(p, 0.0, h) for p, h in parts])
    return np.asarray(center) + local @ rotation.T


def test_is_sorted_u_shapes_padded_cubes_and_no_obstacles():
    rng = np.random.default_rng(7)
    classes = np.repeat(np.arange(2), 4).astype(np.int32)
    batch_footprints, outcomes = [], []
    for _ in range(40):
        centers = rng.uniform(0.0, 0.5, (2, 2))
        positions = centers[classes] + rng.normal(0.0, rng.uniform(0.005, 0.08), (8, 2))
        objects = []
        for k, p in enumerate(positions):
            yaw = rng.uniform(0, 2 * np.pi)
            if k % 2:
                objects.append(_u_shape(p, yaw))
            else:  # a cube, its 4 corners padded to 12 by repeating the last one
                corners = cube(p, yaw)
                objects.append(np.concatenate([corners, np.repeat(corners[-1:], 8, axis=0)]))
        batch_footprints.append(np.stack(objects))
    batch_footprints = np.stack(batch_footprints).astype(np.float32)
    got = np.asarray(_u_scene_is_sorted(batch_footprints, np.broadcast_to(classes, (40, 8))))
    for g, f in zip(got, batch_footprints):
        want, margin = sorted_oracle(f, classes, np.zeros((0, 4, 2)), 2)
        if abs(margin - EPS) > 1e-5:
            assert bool(g) == want, margin
        outcomes.append(want)
    assert any(outcomes) and not all(outcomes)


def test_is_sorted_rejects_bad_static_arguments():
    footprints = np.zeros((4, 4, 2), np.float32)
    classes = np.array([0, 0, 1, 1], np.int32)
    obstacles = np.zeros((0, 4, 2), np.float32)
    with pytest.raises(ValueError, match="footprints"):
        is_sorted(np.zeros((4, 2)), classes, obstacles, num_classes=2, eps=EPS)
    with pytest.raises(ValueError, match="classes"):
        is_sorted(footprints, classes[:2], obstacles, num_classes=2, eps=EPS)
    with pytest.raises(ValueError, match="obstacle_footprints"):
        is_sorted(footprints, classes, np.zeros((0, 2)), num_classes=2, eps=EPS)
    with pytest.raises(ValueError, match="num_classes"):
        is_sorted(footprints, classes, obstacles, num_classes=1, eps=EPS)


# ----------------------------------------------------------------------------------------
# geometry.


def _point_set_cases(rng, size=16):
    """Random clouds (often overlapping) and degenerate sets, padded to `size` with masks."""
    cases = []
    for _ in range(200):
        a = rng.uniform(0.0, 0.3, (size, 2))
        b = rng.uniform(0.0, 0.3, (size, 2)) + rng.uniform(-0.5, 0.5, 2)
        cases.append((a, rng.integers(1, size + 1), b, rng.integers(1, size + 1)))
    line = np.linspace(0.0, 1.0, size)[:, None] * np.array([0.3, 0.1])
    square = rectangle((0.2, 0.2), 0.3, (0.1, 0.1))
    pad = lambda p: np.concatenate([p, np.repeat(p[-1:], size - len(p), axis=0)])
    cases += [
        (pad(np.array([[0.1, 0.2]])), 1, pad(np.array([[0.4, -0.2]])), 1),  # point-point
        (line, size, line + np.array([0.05, 0.2]), size),  # parallel segments
        (line, size, line[::-1] + np.array([0.35, 0.0]), size),  # collinear, disjoint
        (line, size, line + np.array([0.1, 1.0 / 30]), size),  # collinear, overlapping
        (pad(square), 4, pad(np.array([[0.2, 0.2]])), 1),  # point inside square
        (pad(square), 4, pad(square * 0.5 + 0.1), 4),  # nested squares
        (pad(square), 4, pad(square[[2]]), 1),  # touching at a corner
        (pad(square), 4, pad(square + (square[1] - square[0])), 4),  # sharing an edge
        (np.repeat(square[:1], size, axis=0), size, pad(square[[2, 3]] + 0.3), 2),  # duplicates
    ]
    return cases


def test_convex_hull_distance_matches_shapely():
    rng = np.random.default_rng(8)
    cases = _point_set_cases(rng)
    points_a, counts_a, points_b, counts_b = (np.stack(x) for x in zip(*cases))
    index = np.arange(points_a.shape[1])
    mask_a, mask_b = index < counts_a[:, None], index < counts_b[:, None]
    got = np.asarray(_batched_hull_distance(
        points_a.astype(np.float32), mask_a, points_b.astype(np.float32), mask_b))
    want = np.array([
        MultiPoint(a[ma]).convex_hull.distance(MultiPoint(b[mb]).convex_hull)
        for a, ma, b, mb in zip(points_a, mask_a, points_b, mask_b)
    ])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert (want == 0).sum() > 20 and (want > 0).sum() > 100


def test_convex_hull_distance_of_an_empty_set_is_infinite():
    points = np.zeros((3, 2), np.float32)
    assert convex_hull_distance(points, np.zeros(3, bool), points, np.ones(3, bool)) == np.inf


def test_box_footprint():
    center, yaw, half = np.array([0.3, -0.1]), 0.7, np.array([0.02, 0.01])
    corners = np.asarray(box_footprint(jnp.asarray(center), jnp.asarray(yaw), jnp.asarray(half)))
    polygon = Polygon(corners)
    np.testing.assert_allclose(polygon.area, 4 * half[0] * half[1], rtol=1e-5)
    assert polygon.exterior.is_ccw
    np.testing.assert_allclose(corners.mean(axis=0), center, atol=1e-7)
    np.testing.assert_allclose(corners, rectangle(center, yaw, half), atol=1e-7)
    with pytest.raises(ValueError, match="half_extents"):
        box_footprint(jnp.asarray(center), jnp.asarray(yaw), jnp.zeros(3))
