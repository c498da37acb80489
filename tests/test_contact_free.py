"""Contact-free pushes: `world.push_touches_nothing` against simulation, and the C engine
that answers such pushes without simulating them (`mujoco_c.MujocoEngine.skip_contact_free`),
as every host engine does in a world whose ``physics.skip_contact_free`` is on (a planning model).

Oracle: the same engine with every unblocked push simulated. On dense scenes of cubes and
U-shapes with the pusher aimed at the clump, all 10 actions from each scene (aimed pushes
touch, backing off does not): every push the geometric test calls contact-free touches
nothing in simulation and leaves the objects within a fraction of a millimetre; with skipping
on, every other push is bit-identical, and the skipped ones are not simulated. Each jitted
function compiles once.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dataclasses

import pushsort_jax as P
from pushsort_jax import engines
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import mujoco_c
from pushsort_jax.pytree import stack

from conftest import NUM_OBJECTS

STILL_TOL = 1e-3  # m: how far resting objects may creep in a simulated contact-free push


@pytest.fixture(scope="module")
def batch():
    dist = S.SceneDistribution(num_objects=NUM_OBJECTS, num_classes=2, u_share=0.25)
    specs = S.sample_aimed_scenes(dist, 6)
    world = P.make_world(specs[0])
    actions = np.tile(np.arange(P.NUM_ACTIONS), len(specs))
    pick = lambda xs: stack([xs[i // P.NUM_ACTIONS] for i in range(len(actions))])
    arrays = pick([P.scene_arrays(s) for s in specs])
    states = pick([P.initial_state(s) for s in specs])
    return world, arrays, states, jnp.asarray(actions, jnp.int32)


@pytest.fixture(scope="module")
def results(batch):
    world, arrays, states, actions = batch

    def geometry(a, s, action):
        end = W.target_pose(world, s.pusher_pose, action)
        return W.path_blocked(world, a, s.pusher_pose, action), W.push_touches_nothing(world, s, end), end

    blocked, free, end = jax.jit(jax.vmap(geometry))(arrays, states, actions)
    out = {}
    for skip in (False, True):
        engine = mujoco_c.make_push(skip_contact_free=skip)
        state, info = jax.jit(jax.vmap(lambda a, s, x: engine(world, a, s, x)))(arrays, states, actions)
        out[skip] = (jax.device_get(state), jax.device_get(info), engine.simulator(world).num_simulated)
    return np.asarray(blocked), np.asarray(free), np.asarray(end), out


def test_the_batch_has_both_kinds_of_push(results):
    blocked, free, _, out = results
    touched = out[False][1].contact
    assert free.sum() >= 10 and (~free & ~blocked).sum() >= 10
    assert touched.sum() >= 5  # aimed pushes do touch: the comparison below is not vacuous


def test_a_contact_free_push_touches_nothing_in_simulation(results, batch):
    _, free, end, out = results
    states = jax.device_get(batch[2])
    sim, info, _ = out[False]
    assert not np.any(info.contact[free]), "the geometric test called a touching push contact-free"
    moved = np.abs(sim.object_poses[free] - states.object_poses[free])
    moved[..., 2] = np.abs(np.arctan2(np.sin(moved[..., 2]), np.cos(moved[..., 2])))
    assert moved[..., :2].max() < STILL_TOL and moved[..., 2].max() < 0.02
    assert np.abs(sim.pusher_pose[free, :2] - end[free, :2]).max() < STILL_TOL
    assert np.all(info.valid[free])


def test_skipping_answers_contact_free_pushes_like_simulation_and_simulates_the_rest(results, batch):
    states = batch[2]
    blocked, free, end, out = results
    (sim, sim_info, simulated_all), (fast, fast_info, simulated_fast) = out[False], out[True]
    assert simulated_all - simulated_fast == free.sum()
    assert simulated_all == (~blocked).sum()
    rest = ~free
    np.testing.assert_array_equal(fast.object_poses[rest], sim.object_poses[rest])
    np.testing.assert_array_equal(fast.pusher_pose[rest], sim.pusher_pose[rest])
    for field in ("contact", "valid", "path_blocked", "diverged"):
        np.testing.assert_array_equal(getattr(fast_info, field), getattr(sim_info, field), err_msg=field)
    # Skipped: the objects where they were, the pusher exactly at its target.
    np.testing.assert_array_equal(fast.pusher_pose[free], end[free])
    np.testing.assert_allclose(fast.object_poses[free], jax.device_get(states.object_poses)[free], atol=1e-6)  # yaw re-wrap
    np.testing.assert_allclose(fast.object_poses[free], sim.object_poses[free], atol=STILL_TOL)


HOST_ENGINES = [name for name in ("mujoco", "box2d") if engines.availability(name) is None]


@pytest.mark.parametrize("name", HOST_ENGINES)
def test_a_skip_contact_free_world_skips_those_pushes_in_every_host_engine(results, batch, name):
    """``PhysicsConfig.skip_contact_free``: the plain engine on the planning model's world gives
    the unskipped pushes bit for bit as on the default world, answers the contact-free ones as
    the C engine's own switch does, and does not simulate them."""
    world, arrays, states, actions = batch
    blocked, free, end, out = results
    skip_world = W.cached_world(world.layout, dataclasses.replace(world.physics, skip_contact_free=True))
    engine = engines.ENGINES[name]
    run = jax.jit(jax.vmap(lambda w, a, s, x: engine(w, a, s, x), in_axes=(None, 0, 0, 0)), static_argnums=0)
    (plain, plain_info), (fast, fast_info) = (jax.device_get(run(w, arrays, states, actions)) for w in (world, skip_world))
    rest = ~free
    np.testing.assert_array_equal(fast.object_poses[rest], plain.object_poses[rest])
    np.testing.assert_array_equal(fast.pusher_pose[rest], plain.pusher_pose[rest])
    for field in ("contact", "valid", "path_blocked", "diverged", "penetration"):
        np.testing.assert_array_equal(getattr(fast_info, field)[rest], getattr(plain_info, field)[rest], err_msg=field)
    switch, switch_info, _ = out[True]  # the C engine's own switch on the default world
    np.testing.assert_array_equal(fast.pusher_pose[free], switch.pusher_pose[free])
    np.testing.assert_array_equal(fast.object_poses[free], switch.object_poses[free])
    assert np.all(fast_info.valid[free]) and not np.any(fast_info.contact[free])
    if name == "mujoco":
        assert engine.simulator(skip_world).num_simulated == (~blocked & ~free).sum()


def test_skip_contact_free_is_a_bool_and_parses():
    assert P.PhysicsConfig.parse("skip_contact_free=true").skip_contact_free is True
    with pytest.raises(ValueError, match="skip_contact_free"):
        P.PhysicsConfig(skip_contact_free=1)
    with pytest.raises(ValueError, match="skip_contact_free"):
        P.PhysicsConfig.parse("skip_contact_free=maybe")
