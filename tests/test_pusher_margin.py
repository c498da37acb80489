"""The pusher's margin beyond the workspace (`scene.PusherSpec.margin`,
`scene.SceneDistribution.pusher_margin`, `world.Layout.pusher_region`).

Oracle: the rule itself. With margin 0 the pusher, like every object, must stay inside the
workspace (Sec. II); with a margin m it may move up to m past the edges, while a result with an
object out of the workspace stays invalid. So a cube lying closer to an edge than the pusher is
thick can be pushed inwards only with a margin. Simulated with the MuJoCo C engine.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushsort_jax import engines, experiment
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib

HALF = 0.25  # the default workspace's half width
CUBE = 0.0125  # a cube's half side
PUSHER_DEPTH = scene_lib.PUSHER_HALF_EXTENTS[0]  # the pusher's half size along its heading
EDGE_CUBE_X = HALF - CUBE - 0.004  # a cube 4 mm from the right edge: no room for the pusher behind it


def _spec(margin: float) -> scene_lib.SceneSpec:
    objects = (scene_lib.ObjectSpec("cube", 0, (EDGE_CUBE_X, 0.0, 0.0)),
               scene_lib.ObjectSpec("cube", 1, (-0.15, -0.15, 0.0)),
               scene_lib.ObjectSpec("cube", 0, (-0.15, 0.15, 0.0)))
    return scene_lib.SceneSpec(objects=objects, pusher=scene_lib.PusherSpec((0.1, 0.15, 0.0), margin=margin),
                               num_classes=2)


@pytest.fixture(scope="module")
def pushes():
    """``{margin: batched push of (state, action)}`` on the C engine, one jitted program each."""
    _, push = engines.resolve_engine("mujoco")
    out = {}
    for margin in (0.0, 0.05):
        spec = _spec(margin)
        world = world_lib.cached_world(world_lib.Layout.of(spec), world_lib.PhysicsConfig())
        arrays = world_lib.scene_arrays(spec)
        out[margin] = (world, arrays, jax.jit(jax.vmap(lambda s, a, w=world, r=arrays: push(w, r, s, a))))
    return out


def _states(spec, pusher_poses):
    base = world_lib.initial_state(spec)
    poses = jnp.asarray(pusher_poses, jnp.float32)
    return world_lib.WorldState(object_poses=jnp.broadcast_to(base.object_poses, (len(poses),) + base.object_poses.shape),
                                pusher_pose=poses)


# Three pushes, all action 0 (5 cm along the pusher's heading):
# 0: the pusher, inside, drives 5 cm towards the right edge and past it (nothing in its way);
# 1: the pusher, behind the edge cube (outside the workspace, heading -x), pushes it inwards;
# 2: the pusher, inside and heading +x, pushes the edge cube out of the workspace.
BEHIND_X = EDGE_CUBE_X + CUBE + PUSHER_DEPTH + 0.003
# (Its front face ends on the edge, so the pusher's own path stays inside even without a margin.)
POSES = [(HALF - PUSHER_DEPTH - 0.02, -0.15, 0.0), (BEHIND_X, 0.0, math.pi), (HALF - PUSHER_DEPTH - 0.05, 0.0, 0.0)]


def test_without_a_margin_the_pusher_stays_inside_the_workspace(pushes):
    world, arrays, push = pushes[0.0]
    assert world.layout.pusher_region == (0.5, 0.5)
    new, info = push(_states(_spec(0.0), POSES), jnp.zeros(3, jnp.int32))
    assert bool(info.path_blocked[0]) and not bool(info.valid[0])
    # The pose behind the edge cube is itself outside: every motion from it is blocked.
    assert bool(info.path_blocked[1])
    # Pushing the cube out is simulated and judged invalid (the cube left the workspace).
    assert not bool(info.path_blocked[2]) and not bool(info.valid[2])


def test_with_a_margin_the_pusher_gets_behind_an_edge_cube_and_objects_still_stay_inside(pushes):
    world, arrays, push = pushes[0.05]
    assert world.layout.pusher_region == pytest.approx((0.6, 0.6))
    new, info = push(_states(_spec(0.05), POSES), jnp.zeros(3, jnp.int32))
    # 0: the pusher goes past the edge and ends there.
    assert bool(info.valid[0]) and not bool(info.contact[0])
    assert float(new.pusher_pose[0, 0]) == pytest.approx(POSES[0][0] + 0.05, abs=1e-3)
    # 1: the cube that no pusher inside the workspace can get behind moves 4.7 cm inwards.
    assert bool(info.valid[1]) and bool(info.contact[1])
    moved = EDGE_CUBE_X - float(new.object_poses[1, 0, 0])
    assert 0.04 < moved < 0.05, moved
    # 2: an object pushed out of the workspace still makes the result invalid.
    assert not bool(info.path_blocked[2]) and not bool(info.valid[2])
    assert float(new.object_poses[2, 0, 0]) + CUBE > HALF


def test_the_margin_reaches_the_scenes_and_the_hash_only_when_set():
    plain = scene_lib.SceneDistribution(num_objects=20)
    wide = scene_lib.SceneDistribution(num_objects=20, pusher_margin=0.05)
    for seed in range(3):
        a, b = scene_lib.sample_scene(plain, seed), scene_lib.sample_scene(wide, seed)
        # The same scene, and the pusher starts in the same place: only its region differs.
        assert a.objects == b.objects and a.pusher.pose == b.pusher.pose
        assert (a.pusher.margin, b.pusher.margin) == (0.0, 0.05)
        assert world_lib.Layout.of(a).pusher_margin == 0.0 and world_lib.Layout.of(b).pusher_margin == 0.05
    assert "pusher_margin" not in experiment.to_jsonable(plain)
    assert experiment.to_jsonable(wide)["pusher_margin"] == 0.05


@pytest.mark.parametrize("bad", [-0.01, math.nan, math.inf, True, "5 cm"])
def test_a_bad_margin_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="pusher_margin"):
        scene_lib.SceneDistribution(num_objects=20, pusher_margin=bad)
    spec = _spec(0.0)
    with pytest.raises(ValueError, match="pusher.margin"):
        dataclasses.replace(spec, pusher=dataclasses.replace(spec.pusher, margin=bad))
