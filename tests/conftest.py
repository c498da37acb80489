"""Shared test fixtures: small scenes, so that every jitted function compiles quickly."""

import dataclasses
import math

import numpy as np
import pytest

from pushsort_jax import scene as scene_lib


def aimed_scene(seed: int, num_objects: int = 8, num_obstacles: int = 0, num_classes: int = 2) -> scene_lib.SceneSpec:
    """A random dense scene with the pusher placed 1 cm left of an object, facing +x.

    Action 0 (5 cm straight ahead) then pushes that object into the clump: a push that is
    guaranteed to make contact.
    """
    dist = scene_lib.SceneDistribution(num_objects=num_objects, num_classes=num_classes, num_obstacles=num_obstacles)
    for s in range(seed * 100, seed * 100 + 100):
        spec = scene_lib.sample_scene(dist, seed=s)
        poses = spec.object_poses
        target = int(np.argmin(poses[:, 0]))
        x = poses[target, 0] - scene_lib.shape_radius(spec.objects[target].shape) - spec.pusher.half_extents[0] - 0.01
        pusher = scene_lib.PusherSpec((float(x), float(poses[target, 1]), 0.0))
        try:
            return dataclasses.replace(spec, pusher=pusher)
        except ValueError:
            continue
    raise RuntimeError("no aimed scene found")


@pytest.fixture(scope="session")
def aimed_scenes():
    return [aimed_scene(seed) for seed in range(4)]
