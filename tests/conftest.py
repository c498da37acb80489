"""Shared test fixtures: small scenes, so that every jitted function compiles quickly."""

import pytest

import pushsort_jax as P
from pushsort_jax import scene as scene_lib


def aimed_scene(seed: int, num_objects: int = 8, num_obstacles: int = 0, num_classes: int = 2) -> scene_lib.SceneSpec:
    """A random dense scene whose action 0 is sure to push an object (`scene.aim_pusher`)."""
    dist = scene_lib.SceneDistribution(num_objects=num_objects, num_classes=num_classes, num_obstacles=num_obstacles)
    for s in range(seed * 100, seed * 100 + 100):
        try:
            return scene_lib.aim_pusher(scene_lib.sample_scene(dist, seed=s))
        except ValueError:
            continue
    raise RuntimeError("no aimed scene found")


NUM_OBJECTS = 8


@pytest.fixture(scope="module")
def scenes():
    """Four aimed 8-cube scenes with one obstacle: the layout of the transition tests."""
    return [aimed_scene(seed, num_objects=NUM_OBJECTS, num_obstacles=1) for seed in range(4)]


@pytest.fixture(scope="module")
def world(scenes):
    return P.make_world(scenes[0])
