"""The Box2D engine (`engines.box2d`): the paper's transition model behind our engine contract.

Oracles: the geometry of a push (a cube 1 cm ahead of the pusher's face is carried 4 cm by a
5 cm push, where ground friction of 100 m/s^2 stops it as the pusher stops), the contract
every engine shares (`common.finish_push`: blocked pushes unsimulated and invalid, an object
out of the workspace invalid, a contact-free push leaves the objects where they were),
determinism (a batch gives, push for push, what each push gives alone), and the
separating-axis depth against hand-computed overlaps. One jitted program for the module.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pushsort_jax import engines
from pushsort_jax import scene as scene_lib
from pushsort_jax import world as world_lib
from pushsort_jax.engines import box2d

HALF = 0.25
CUBE = 0.0125
DEPTH = scene_lib.PUSHER_HALF_EXTENTS[0]
EDGE_X = HALF - CUBE - 0.004  # a cube 4 mm from the right edge

SPEC = scene_lib.SceneSpec(
    objects=(scene_lib.ObjectSpec("cube", 0, (0.0, 0.0, 0.0)),
             scene_lib.ObjectSpec("cube", 1, (EDGE_X, 0.15, 0.0)),
             scene_lib.ObjectSpec("cube", 0, (-0.15, 0.15, 0.3))),
    pusher=scene_lib.PusherSpec((-0.15, -0.15, 0.0)), num_classes=2)

# (pusher pose, action) of each push in the batch.
CASES = {
    "carry": ((-CUBE - DEPTH - 0.01, 0.0, 0.0), 0),  # 1 cm behind cube 0, 5 cm ahead
    "free": ((-0.15, -0.15, 0.0), 0),  # nothing within reach
    "turn": ((-0.15, -0.15, 0.0), 8),  # +45 degrees in place
    "blocked": ((HALF - DEPTH - 0.01, -0.15, 0.0), 0),  # the pusher itself would leave
    "out": ((HALF - DEPTH - 0.05, 0.15, 0.0), 0),  # pushes cube 1 over the right edge
}


@pytest.fixture(scope="module")
def batch():
    if box2d.availability() is not None:
        pytest.skip(box2d.availability())
    world = world_lib.cached_world(world_lib.Layout.of(SPEC), world_lib.PhysicsConfig())
    arrays = world_lib.scene_arrays(SPEC)
    base = world_lib.initial_state(SPEC)
    poses = jnp.asarray([pose for pose, _ in CASES.values()], jnp.float32)
    actions = jnp.asarray([a for _, a in CASES.values()], jnp.int32)
    states = world_lib.WorldState(object_poses=jnp.broadcast_to(base.object_poses, (len(CASES),) + base.object_poses.shape),
                                  pusher_pose=poses)
    push = jax.jit(jax.vmap(lambda s, a: box2d.push(world, arrays, s, a)))
    new, info = push(states, actions)
    index = {name: i for i, name in enumerate(CASES)}
    return world, arrays, states, actions, new, info, index


def test_a_push_carries_a_cube_as_far_as_the_pusher_goes_past_it(batch):
    world, _, states, _, new, info, index = batch
    i = index["carry"]
    assert bool(info.valid[i]) and bool(info.contact[i])
    start = np.asarray(states.object_poses[i, 0])
    end = np.asarray(new.object_poses[i, 0])
    np.testing.assert_allclose(end[0] - start[0], 0.04, atol=1e-3)  # 5 cm minus the 1 cm gap
    assert abs(end[1] - start[1]) < 1e-3 and abs(end[2] - start[2]) < 0.02
    np.testing.assert_allclose(np.asarray(new.pusher_pose[i]), np.asarray(states.pusher_pose[i]) + [0.05, 0, 0], atol=1e-4)
    # The other cubes stay put.
    np.testing.assert_allclose(np.asarray(new.object_poses[i, 1:]), np.asarray(states.object_poses[i, 1:]), atol=1e-6)


def test_a_contact_free_push_or_turn_moves_only_the_pusher(batch):
    _, _, states, _, new, info, index = batch
    for name, target in (("free", (-0.10, -0.15, 0.0)), ("turn", (-0.15, -0.15, math.pi / 4))):
        i = index[name]
        assert bool(info.valid[i]) and not bool(info.contact[i]), name
        # Box2D computes in float32 centimetres: the metres come back within rounding.
        np.testing.assert_allclose(np.asarray(new.object_poses[i]), np.asarray(states.object_poses[i]), atol=1e-7)
        np.testing.assert_allclose(np.asarray(new.pusher_pose[i]), target, atol=1e-4)


def test_blocked_and_out_of_bounds_pushes_are_invalid(batch):
    _, _, states, _, new, info, index = batch
    i = index["blocked"]
    assert bool(info.path_blocked[i]) and not bool(info.valid[i])
    np.testing.assert_array_equal(np.asarray(new.pusher_pose[i]), np.asarray(states.pusher_pose[i]))
    i = index["out"]
    assert not bool(info.path_blocked[i]) and bool(info.contact[i]) and not bool(info.valid[i])
    assert float(new.object_poses[i, 1, 0]) + CUBE > HALF  # the cube is over the edge


def test_a_batch_gives_each_push_exactly_as_alone(batch):
    world, arrays, states, actions, new, info, index = batch
    one = jax.jit(lambda s, a: box2d.push(world, arrays, s, a))
    for i in (index["carry"], index["out"]):
        state = jax.tree.map(lambda x: x[i], states)
        alone, alone_info = one(state, actions[i])
        np.testing.assert_array_equal(np.asarray(alone.object_poses), np.asarray(new.object_poses[i]))
        assert bool(alone_info.valid) == bool(info.valid[i])


def test_box2d_resolves_as_an_engine():
    if box2d.availability() is not None:
        pytest.skip(box2d.availability())
    name, push = engines.resolve_engine("box2d")
    assert name == "box2d" and push is box2d.push
    assert "box2d" in engines.names()


def test_without_box2d_the_engine_says_what_to_install(monkeypatch):
    monkeypatch.setattr(box2d, "_b2", None)
    reason = box2d.availability()
    assert "box2d" in reason and "pip install" in reason
    with pytest.raises(ValueError, match="pip install"):
        engines.resolve_engine("box2d")


def test_separating_axis_depth_against_hand_computed_overlaps():
    square = lambda x, y, h=1.0: [(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)]
    assert box2d._sat_depth(square(0, 0), square(1.7, 0.5)) == pytest.approx(0.3)
    assert box2d._sat_depth(square(0, 0), square(2.5, 0)) == 0.0
    assert box2d._sat_depth(square(0, 0), square(2.0, 0)) == 0.0  # touching, not overlapping
    # A square turned 45 degrees with its corner 0.1 into the other's right face (x = 1): the
    # depth is along x, 0.1; along the diamond's own normals the overlap is 0.78.
    r = math.sqrt(2.0)
    diamond = [(0.9, 0.0), (0.9 + r, r), (0.9 + 2 * r, 0.0), (0.9 + r, -r)]
    assert box2d._sat_depth(square(0, 0), diamond) == pytest.approx(0.1)
    assert box2d._sat_depth(diamond, square(0, 0)) == pytest.approx(0.1)
