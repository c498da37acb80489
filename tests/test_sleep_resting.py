"""Resting objects asleep in the C engine (`world.PhysicsConfig.sleep_resting`).

Oracle: the same push simulated with sleeping off (`mujoco_c.simulate_c` on the plain trial
model), on dense scenes with the pusher aimed at the clump, all 10 actions from each scene's
start and from the state its aimed push leaves (objects then rest against each other). A tree
at rest that nothing touches feels no force, so sleeping it from the first substep
(`mujoco_c.start_asleep`) must not change the push beyond the solver's round-off; the objects
that slept must end exactly where they started; exactly the trees resting alone must sleep
(checked against the plain model's accelerations and islands); objects pressed into each other
at the start must stay awake; and since a push's sleep state is written afresh before it, a
push must not depend on what the thread stepped before it: the batched simulator gives the
oracle's bits in any order, on any number of threads. Each jitted function compiles once.
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import episode as E
from pushsort_jax import mcts
from pushsort_jax import scene as S
from pushsort_jax import world as W
from pushsort_jax.engines import common, mujoco_c
from pushsort_jax.pytree import stack

from conftest import BACK, aimed_scene, grid_scene

ROUND_OFF = 1e-9  # m or rad: how far sleeping may move a result (measured: about 1e-12)


@pytest.fixture(scope="module")
def batch():
    dist = S.SceneDistribution(num_objects=12, num_classes=2, u_share=0.25)
    specs = S.sample_aimed_scenes(dist, 4)
    world = P.make_world(specs[0])
    sleep_world = W.cached_world(world.layout, dataclasses.replace(world.physics, sleep_resting=True))
    base = mujoco_c.engine_model(world)
    pushes = []  # (scene index, object poses, pusher pose, end)
    for i, spec in enumerate(specs):
        model = mujoco_c.trial_model(world, P.scene_arrays(spec), base)
        state = P.initial_state(spec)
        objects, pusher = np.asarray(state.object_poses, np.float64), np.asarray(state.pusher_pose, np.float64)
        # From the start, and from where the aimed push (action 0) leaves the clump.
        aimed = mujoco_c.simulate_c(world, model, mujoco.MjData(model), objects, pusher,
                                    np.asarray(W.target_pose(world, state.pusher_pose, 0), np.float64))[0]
        for objects, pusher in ((objects, pusher), (aimed[1:], aimed[0])):
            for action in range(P.NUM_ACTIONS):
                end = np.asarray(W.target_pose(world, jnp.asarray(pusher, jnp.float32), action), np.float64)
                pushes.append((i, objects, pusher, end))
    return world, sleep_world, specs, pushes


def _oracle(world, specs, pushes):
    """Every push by `simulate_c` on ``world``'s trial models; also the awake trees at the end."""
    base = mujoco_c.engine_model(world)
    models = [mujoco_c.trial_model(world, P.scene_arrays(s), base) for s in specs]
    datas = [mujoco.MjData(m) for m in models]
    out = []
    for i, objects, start, end in pushes:
        poses, touched, penetration, speed = mujoco_c.simulate_c(world, models[i], datas[i], objects, start, end)
        out.append((poses, touched, penetration, speed, datas[i].tree_awake.copy()))
    return out


@pytest.fixture(scope="module")
def oracles(batch):
    world, sleep_world, specs, pushes = batch
    return _oracle(world, specs, pushes), _oracle(sleep_world, specs, pushes)


def test_the_sleep_world_sleeps_and_the_plain_one_does_not(batch):
    world, sleep_world, _, _ = batch
    assert mujoco_c.sleeps(mujoco_c.engine_model(sleep_world))
    assert not mujoco_c.sleeps(mujoco_c.engine_model(world))
    assert mujoco_c.engine_model(sleep_world).opt.sleep_tolerance == 0.0


def test_sleeping_resting_objects_gives_the_simulated_push(batch, oracles):
    plain, sleeping = oracles
    touched = 0
    for (p_poses, p_touched, p_pen, p_speed, p_awake), (s_poses, s_touched, s_pen, s_speed, s_awake) in zip(plain, sleeping):
        assert p_awake.all(), "sleeping is off, yet a tree slept"
        np.testing.assert_allclose(s_poses, p_poses, rtol=0, atol=ROUND_OFF)
        assert s_touched == p_touched
        assert abs(s_pen - p_pen) < ROUND_OFF and abs(s_speed - p_speed) < 1e-6
        touched += p_touched
    assert touched >= 5  # aimed pushes touch: the comparison covers pushes that move objects


def test_objects_that_slept_end_exactly_where_they_started(batch, oracles):
    _, _, _, pushes = batch
    _, sleeping = oracles
    slept = 0
    for (_, objects, _, _), (poses, _, _, _, awake) in zip(pushes, sleeping):
        # Tree 0 is the pusher's, then one tree per object.
        asleep = ~awake[1:].astype(bool)
        np.testing.assert_array_equal(poses[1:][asleep], objects[asleep])
        slept += asleep.sum()
    assert slept >= len(pushes) * 5  # most objects of a push rest, so they do sleep


def _push_start(world, model, objects, start, end):
    """An MjData at a push's start (poses, zero velocities, the first mocap target)."""
    data = mujoco.MjData(model)
    data.qpos[:3], data.qpos[3:] = start, objects.reshape(-1)
    first = common.host_mocap_controls(common.substep_fractions(world.physics), start[None], end[None])[0, 0]
    data.mocap_pos[0], data.mocap_quat[0] = first[:3], first[3:]
    return data


def test_exactly_the_trees_resting_alone_sleep_from_the_first_substep(batch):
    """`start_asleep` against the plain model: a tree sleeps iff it does not accelerate at the
    first substep, shares no constraint island with another tree, and is not the pusher's; MuJoCo's
    derived sleep arrays agree."""
    world, sleep_world, specs, pushes = batch
    plain_base, sleep_base = mujoco_c.engine_model(world), mujoco_c.engine_model(sleep_world)
    plain = [mujoco_c.trial_model(world, P.scene_arrays(s), plain_base) for s in specs]
    asleep_models = [mujoco_c.trial_model(sleep_world, P.scene_arrays(s), sleep_base) for s in specs]
    pusher = mujoco_c.pusher_tree(world, plain_base)
    shared_islands = slept_total = 0
    for i, objects, start, end in pushes:
        ref = _push_start(world, plain[i], objects, start, end)
        mujoco.mj_forward(plain[i], ref)
        ntree = plain[i].ntree
        expected = np.ones(ntree, bool)
        expected[plain[i].dof_treeid[ref.qacc != 0]] = False
        expected[pusher] = False
        for k in range(ref.nisland):
            if ref.island_ntree[k] > 1:
                at = ref.island_itreeadr[k]
                expected[ref.map_itree2tree[at:at + ref.island_ntree[k]]] = False
                shared_islands += 1

        data = _push_start(sleep_world, asleep_models[i], objects, start, end)
        slept = mujoco_c.start_asleep(asleep_models[i], data, pusher)
        np.testing.assert_array_equal(data.tree_asleep, np.where(expected, np.arange(ntree), -(1 + mujoco.mjMINAWAKE)))
        np.testing.assert_array_equal(data.tree_awake, ~expected)
        assert slept == expected.sum() and data.ntree_awake == ntree - slept
        slept_total += slept
    assert shared_islands >= 3  # objects resting against each other are covered
    assert slept_total >= len(pushes) * 5


def _pressed_push(spec, world, sleep_world, objects):
    """A push straight back (away from the clump) from ``objects``, in the plain world and the
    sleep world (`simulate_c`), and which trees `start_asleep` left awake at its start."""
    state = P.initial_state(spec)
    start = np.asarray(state.pusher_pose, np.float64)
    end = np.asarray(W.target_pose(world, state.pusher_pose, BACK), np.float64)
    results = []
    for w in (world, sleep_world):
        model = mujoco_c.trial_model(w, P.scene_arrays(spec))
        results.append(mujoco_c.simulate_c(w, model, mujoco.MjData(model), objects, start, end)[0])
    data = _push_start(sleep_world, model, objects, start, end)
    mujoco_c.start_asleep(model, data, mujoco_c.pusher_tree(sleep_world, model))
    return results[0], results[1], data.tree_awake.copy()


def test_objects_pressed_into_each_other_stay_awake_and_move_as_simulated(batch):
    """Two objects that overlap at a push's start push apart in the plain simulation: their
    island must not sleep, and the push must come out as simulated."""
    world, sleep_world, specs, _ = batch
    objects = np.asarray(P.initial_state(specs[0]).object_poses, np.float64).copy()
    objects[1] = objects[0] + (S.CUBE_SIZE - 0.002) * np.array([np.cos(objects[0, 2]), np.sin(objects[0, 2]), 0.0])
    objects[1, 2] = objects[0, 2]  # side by side, 2 mm into each other
    plain, asleep, awake = _pressed_push(specs[0], world, sleep_world, objects)
    assert awake[1] and awake[2]  # trees of objects 0 and 1
    assert np.abs(plain[1:3] - objects[:2]).max() > 1e-4  # they did push apart
    np.testing.assert_allclose(asleep, plain, rtol=0, atol=ROUND_OFF)


def test_an_object_pressed_into_an_obstacle_stays_awake_and_moves_as_simulated():
    """An object 2 mm into an obstacle at a push's start is pushed out in the plain simulation.
    An obstacle is static, so the object's island is the object alone: only its acceleration
    keeps it awake."""
    spec = grid_scene()
    world = P.make_world(spec)
    sleep_world = W.cached_world(world.layout, dataclasses.replace(world.physics, sleep_resting=True))
    obstacle = spec.obstacles[0]
    yaw = obstacle.yaw
    objects = np.asarray(P.initial_state(spec).object_poses, np.float64).copy()
    reach = obstacle.half_extents[0] + S.CUBE_SIZE / 2 - 0.002
    objects[0] = (obstacle.center[0] + reach * np.cos(yaw), obstacle.center[1] + reach * np.sin(yaw), yaw)
    plain, asleep, awake = _pressed_push(spec, world, sleep_world, objects)
    assert awake[1]  # object 0's tree
    assert not awake[2:].all()  # the others, resting apart, sleep
    assert np.abs(plain[1] - objects[0]).max() > 1e-4  # it was pushed out
    np.testing.assert_allclose(asleep, plain, rtol=0, atol=ROUND_OFF)


def test_a_push_depends_on_its_own_inputs_only(batch, oracles):
    """The batched simulator on 2 threads, in three orders and after another batch, returns the
    oracle's bits: no sleep state carries over from the push a thread stepped before."""
    _, sleep_world, specs, pushes = batch
    _, sleeping = oracles
    sim = mujoco_c.Simulator(sleep_world, nthread=2)
    models = [sim.model_for(*(np.asarray(a, np.float32) for a in (arrays.obstacle_poses, arrays.obstacle_half_extents,
                                                                   arrays.friction_scale)))
              for arrays in (P.scene_arrays(s) for s in specs)]
    index = np.array([p[0] for p in pushes])
    objects, start, end = (np.stack([p[k] for p in pushes]) for k in (1, 2, 3))
    expected = np.stack([o[0] for o in sleeping])
    for order in (np.arange(len(pushes)), np.arange(len(pushes))[::-1], np.random.default_rng(0).permutation(len(pushes))):
        poses, touched, _, _ = sim.simulate([models[i] for i in index[order]], objects[order], start[order], end[order])
        np.testing.assert_array_equal(poses, expected[order])
        np.testing.assert_array_equal(touched, np.array([o[1] for o in sleeping])[order])
    sim.close()


def test_the_c_engine_on_a_sleep_world_gives_the_plain_worlds_push(batch):
    world, sleep_world, specs, _ = batch
    actions = jnp.asarray(np.tile(np.arange(P.NUM_ACTIONS), len(specs)), jnp.int32)
    pick = lambda xs: stack([xs[i // P.NUM_ACTIONS] for i in range(len(actions))])
    arrays = pick([P.scene_arrays(s) for s in specs])
    states = pick([P.initial_state(s) for s in specs])
    run = jax.jit(jax.vmap(lambda w, a, s, x: mujoco_c.push(w, a, s, x), in_axes=(None, 0, 0, 0)), static_argnums=0)
    (plain, plain_info), (asleep, asleep_info) = (jax.device_get(run(w, arrays, states, actions)) for w in (world, sleep_world))
    np.testing.assert_allclose(asleep.object_poses, plain.object_poses, rtol=0, atol=1e-6)  # float32 results
    np.testing.assert_allclose(asleep.pusher_pose, plain.pusher_pose, rtol=0, atol=1e-6)
    for field in ("contact", "valid", "path_blocked", "diverged"):
        np.testing.assert_array_equal(getattr(asleep_info, field), getattr(plain_info, field), err_msg=field)


def test_sleep_resting_is_a_bool_and_parses():
    assert P.PhysicsConfig.parse("sleep_resting=true").sleep_resting is True
    assert P.PhysicsConfig().sleep_resting is False
    with pytest.raises(ValueError, match="sleep_resting"):
        P.PhysicsConfig(sleep_resting=1)
    with pytest.raises(ValueError, match="sleep_resting"):
        P.PhysicsConfig.parse("sleep_resting=maybe")


def test_an_episode_planned_with_resting_objects_asleep_is_the_exact_models_episode():
    """The closed loop (`episode.run_episode`, a small search) planning in the sleep model takes the
    exact model's actions, and its states and rewards are the exact model's bit for bit."""
    spec = aimed_scene(1, num_objects=6)
    world = P.make_world(spec)
    problem = E.Problem(world=world, num_classes=spec.num_classes, eps=spec.eps, plan_push=mujoco_c.push)
    search = mcts.MCTSConfig(max_iterations=12, num_leaves=4, rollout_depth=1)
    sleep = dataclasses.replace(world.physics, sleep_resting=True)
    carries = []
    for planning in (None, sleep):
        config = E.PlannerConfig(planner=search, max_steps=4, planning_physics=planning)
        run = jax.jit(lambda a, s, k, config=config: E.run_episode(problem, config, a, s, k))
        carries.append(jax.device_get(run(P.scene_arrays(spec), P.initial_state(spec), jax.random.key(0))))
        plan_world = E.planning_world(world, config)
        assert mujoco_c.sleeps(mujoco_c.push.simulator(plan_world).base_model) == (planning is not None)
    raw = lambda x: jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x
    exact, asleep = (jax.tree.map(raw, c) for c in carries)
    assert int(exact.step) == 4  # four actions executed: the comparison covers the closed loop
    for a, b in zip(jax.tree.leaves(exact), jax.tree.leaves(asleep)):
        np.testing.assert_array_equal(a, b)
