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
