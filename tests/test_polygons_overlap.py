"""`geometry.polygons_overlap`, the one overlap test, on the host (numpy) and in JAX (oracle: shapely)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import shapely

from pushsort_jax import geometry, scene


def _pairs(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    for _ in range(count):
        a, b = (scene.rect_corners(rng.uniform(-0.05, 0.05, 2), rng.uniform(0.005, 0.04, 2), rng.uniform(-np.pi, np.pi))
                for _ in range(2))
        yield a, b, float(rng.choice([0.0, 0.001, 0.01, 0.03]))


def test_numpy_and_jax_agree_with_shapely():
    pairs = [(a, b, gap) for a, b, gap in _pairs(400)
             if abs(shapely.Polygon(a).distance(shapely.Polygon(b)) - gap) > 1e-7]  # not on the boundary
    want = [shapely.Polygon(a).distance(shapely.Polygon(b)) <= gap for a, b, gap in pairs]
    assert 0.2 < np.mean(want) < 0.8  # both answers are tested
    assert [bool(geometry.polygons_overlap(a, b, gap, xp=np)) for a, b, gap in pairs] == want
    for gap in {g for _, _, g in pairs}:
        idx = [i for i, (_, _, g) in enumerate(pairs) if g == gap]
        a = jnp.asarray(np.stack([pairs[i][0] for i in idx]), jnp.float32)
        b = jnp.asarray(np.stack([pairs[i][1] for i in idx]), jnp.float32)
        got = jax.jit(jax.vmap(lambda p, q: geometry.polygons_overlap(p, q, gap)))(a, b)
        assert np.asarray(got).tolist() == [want[i] for i in idx], gap


@pytest.mark.parametrize("gap", [0.0, 0.01])
def test_touching_squares(gap):
    square = scene.rect_corners((0.0, 0.0), (0.01, 0.01), 0.0)
    apart = scene.rect_corners((0.02 + gap + 0.001, 0.0), (0.01, 0.01), 0.0)  # gap + 1 mm apart
    assert bool(geometry.polygons_overlap(square, square, gap, xp=np))
    assert not bool(geometry.polygons_overlap(square, apart, gap, xp=np))
    assert bool(geometry.polygons_overlap(square, apart, gap + 0.002, xp=np))


def _swept_cases(count: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    for a, b, gap in _pairs(count, seed):
        shift = rng.uniform(-0.06, 0.06, 2) * rng.choice([0.0, 1.0], p=[0.1, 0.9])
        hull = shapely.MultiPoint(np.concatenate([a, a + shift])).convex_hull  # every point a passes
        apart = hull.distance(shapely.Polygon(b))
        # Overlapping with room to spare counts as distance -1: kept at gap 0, unlike a mere touch.
        yield a, shift, b, gap, -1.0 if hull.intersection(shapely.Polygon(b)).area > 1e-8 else apart


def test_swept_overlap_against_the_convex_hull_of_the_path():
    """Oracle: the region a polygon sweeps on a straight translation is the convex hull of its
    start and end (shapely). At gap 0 the test is that region's intersection, exactly; at a
    positive gap it may only err towards overlap."""
    cases = [c for c in _swept_cases(400) if abs(c[4] - c[3]) > 1e-7]
    run = jax.jit(jax.vmap(geometry.swept_overlap, in_axes=(0, 0, 0, None)), static_argnums=3)
    for gap in sorted({c[3] for c in cases}):
        sel = [c for c in cases if c[3] == gap]
        got = np.asarray(run(*(jnp.asarray(np.stack([c[i] for c in sel]), jnp.float32) for i in range(3)), gap))
        near = np.array([c[4] <= gap for c in sel])
        assert near.sum() >= 5 and (~near).sum() >= 5, gap  # both answers are tested
        assert np.all(got[near]), f"gap {gap}: a swept polygon within the gap was called clear"
        if gap == 0.0:
            np.testing.assert_array_equal(got, near)


def test_swept_overlap_without_a_shift_is_polygons_overlap():
    for a, b, gap in _pairs(100, seed=2):
        still = geometry.swept_overlap(jnp.asarray(a), jnp.zeros(2), jnp.asarray(b), gap)
        assert bool(still) == bool(geometry.polygons_overlap(a, b, gap, xp=np))
