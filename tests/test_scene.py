"""Scene specs and random scene generation (Sec. II, VI-A)."""

import dataclasses
import math

import numpy as np
import pytest

from pushsort_jax import scene as S


def _cube(x, y, c, yaw=0.0):
    return S.ObjectSpec("cube", c, (x, y, yaw))


def _spec(**kw):
    base = dict(
        objects=(_cube(0.0, 0.0, 0), _cube(0.1, 0.0, 1)),
        pusher=S.PusherSpec((-0.15, 0.0, 0.0)),
        num_classes=2,
    )
    base.update(kw)
    return S.SceneSpec(**base)


def test_same_seed_same_scene_and_different_seeds_differ():
    dist = S.SceneDistribution(num_objects=12, num_classes=3, u_share=0.25, num_obstacles=2)
    a, b, c = S.sample_scene(dist, 7), S.sample_scene(dist, 7), S.sample_scene(dist, 8)
    assert a == b
    assert a != c


@pytest.mark.parametrize(
    "kw",
    [
        dict(num_objects=20, num_classes=2),
        dict(num_objects=20, num_classes=4, u_share=0.5),
        dict(num_objects=30, num_classes=3, num_obstacles=3),
        dict(num_objects=12, num_classes=2, workspace=(0.39, 0.25)),
    ],
)
def test_generated_scenes_are_valid_unsorted_and_match_the_distribution(kw):
    from shapely.geometry import Polygon, box
    from shapely.ops import unary_union

    from test_objective import sorted_oracle

    dist = S.SceneDistribution(**kw)
    spec = S.sample_scene(dist, seed=1)
    assert spec.num_objects == dist.num_objects
    counts = np.bincount(spec.classes, minlength=dist.num_classes)
    assert counts.max() - counts.min() <= 1, "classes must have equal size"
    assert sum(o.shape == "u" for o in spec.objects) == round(dist.u_share * dist.num_objects)
    assert len(spec.obstacles) == dist.num_obstacles
    for o in spec.obstacles:
        assert 4 * o.half_extents[0] * o.half_extents[1] <= 2 * S.CUBE_SIZE**2 + 1e-12
    # Valid (Sec. II), checked with shapely rather than the sampler's own tests: every object, obstacle and
    # the pusher inside the workspace, none overlapping another.
    w, h = spec.workspace
    workspace = box(-w / 2, -h / 2, w / 2, h / 2)
    objects = [unary_union([Polygon(r) for r in S.object_rects(o.shape, o.pose)]) for o in spec.objects]
    obstacles = [Polygon(S.rect_corners(o.center, o.half_extents, o.yaw)) for o in spec.obstacles]
    pusher = Polygon(S.rect_corners(spec.pusher.pose[:2], spec.pusher.half_extents, spec.pusher.pose[2]))
    shapes = objects + obstacles + [pusher]
    assert all(workspace.buffer(1e-9).contains(p) for p in shapes)
    assert all(shapes[i].intersection(shapes[j]).area < 1e-12 for i in range(len(shapes)) for j in range(i))
    # Unsorted: Eq. (2) with shapely's exact hull distances.
    fp = np.stack([S.object_outline_world(o.shape, o.pose) for o in spec.objects])
    ofp = np.stack([S.rect_corners(o.center, o.half_extents, o.yaw) for o in spec.obstacles]) if spec.obstacles \
        else np.zeros((0, 4, 2))
    assert not sorted_oracle(fp, spec.classes, ofp, spec.num_classes, spec.eps)[0]


def test_u_shape_can_enclose_a_cube():
    parts = S.box_parts("u")
    base, arm1, arm2 = parts
    inner_width = (arm1[1] - arm1[3]) - (arm2[1] + arm2[3])
    inner_depth = (arm1[0] + arm1[2]) - (base[0] + base[2])
    assert inner_width > S.CUBE_SIZE and inner_depth > S.CUBE_SIZE
    # The pose's position is the area centroid (x_m in Eq. 3).
    areas = np.array([4 * p[2] * p[3] for p in parts])
    centroid = (areas[:, None] * np.array([p[:2] for p in parts])).sum(0) / areas.sum()
    np.testing.assert_allclose(centroid, 0.0, atol=1e-12)


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(objects=(_cube(0.0, 0.0, 0), _cube(0.01, 0.0, 1))), "objects[1].pose"),
        (dict(objects=(_cube(0.0, 0.0, 0), _cube(0.249, 0.0, 1))), "objects[1].pose"),
        (dict(num_classes=1, objects=(_cube(0.0, 0.0, 0), _cube(0.1, 0.0, 0))), "num_classes"),
        (dict(num_classes=3), "num_classes"),
        (dict(objects=(_cube(0.0, 0.0, 0), _cube(0.1, 0.0, 2))), "objects[1].class_id"),
        (dict(workspace=(0.0, 0.5)), "workspace"),
        (dict(eps=-0.05), "eps"),
        (dict(obstacles=(S.ObstacleSpec((0.0, 0.1), (0.0, 0.01)),)), "obstacles[0].half_extents"),
        (dict(obstacles=(S.ObstacleSpec((0.0, 0.1), (0.05, 0.05)),)), "obstacles[0].half_extents"),
        (dict(obstacles=(S.ObstacleSpec((0.0, 0.0), (0.01, 0.01)),)), "obstacles[0]"),
        (dict(pusher=S.PusherSpec((0.0, 0.02, 0.0))), "pusher.pose"),
        (dict(pusher=S.PusherSpec((-0.15, 0.0, 0.0), (-0.01, 0.02))), "pusher.half_extents"),
        (dict(objects=(S.ObjectSpec("sphere", 0, (0.0, 0.0, 0.0)), _cube(0.1, 0.0, 1))), "objects[0].shape"),
    ],
)
def test_bad_specs_name_the_field(kw, field):
    with pytest.raises(ValueError) as err:
        _spec(**kw)
    assert str(err.value).startswith(field), str(err.value)


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(num_classes=1), "num_classes"),
        (dict(num_objects=3, num_classes=4), "num_classes"),
        (dict(u_share=1.5), "u_share"),
        (dict(num_obstacles=-1), "num_obstacles"),
        (dict(packing=0.95), "packing"),
        (dict(workspace=(-1.0, 0.5)), "workspace"),
    ],
)
def test_bad_distributions_name_the_field(kw, field):
    with pytest.raises(ValueError) as err:
        S.SceneDistribution(**kw)
    assert str(err.value).startswith(field)


def test_a_density_that_cannot_be_placed_fails_clearly():
    # 40 U-shapes at packing 0.6 do not fit a 0.25 m workspace.
    dist = S.SceneDistribution(num_objects=40, num_classes=2, u_share=1.0, packing=0.6, workspace=(0.25, 0.25))
    with pytest.raises(ValueError, match="^packing"):
        S.sample_scene(dist, seed=0)


def test_scenes_drawn_in_processes_are_the_ones_drawn_here():
    """`sample_scenes` in 2 spawned processes gives `sample_scene`'s scenes, in the seeds' order; a seed
    that cannot be drawn is named; a bad worker count is named."""
    dist = S.SceneDistribution(num_objects=8, num_classes=3, num_obstacles=1)
    seeds = [5, 3, 9]
    here = [S.sample_scene(dist, seed=s) for s in seeds]
    assert S.sample_scenes(dist, seeds, workers=2) == here
    assert S.sample_scenes(dist, seeds, workers=0) == here
    crowded = S.SceneDistribution(num_objects=40, num_classes=2, u_share=1.0, packing=0.6, workspace=(0.25, 0.25))
    with pytest.raises(ValueError, match="^seed 4: packing"):
        S.sample_scenes(crowded, [4, 6], workers=0)
    with pytest.raises(ValueError, match="^workers"):
        S.sample_scenes(dist, seeds, workers=-2)
