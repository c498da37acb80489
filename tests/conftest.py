"""Shared test fixtures: small scenes, so that every jitted function compiles quickly."""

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
