"""A cheap model to plan in, the exact model to act in: `PlannerConfig.planning_physics`.

Oracles: every executed transition of an episode replayed through the execution model's
`push` on the same state and action, bit for bit; the C engine's per-world push counters
(which world simulated what); and the search itself, run by hand in the planning model's world.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax import episode as E
from pushsort_jax import mcts
from pushsort_jax import world as world_lib
from pushsort_jax.engines import mujoco_c
from pushsort_jax.experiment import Experiment, Method, Task, to_jsonable
from pushsort_jax.scene import SceneDistribution

from conftest import aimed_scene

PLANNING = world_lib.PhysicsConfig(push_steps=12, settle_steps=2)
STEPS = 4
SEARCH = mcts.MCTSConfig(max_iterations=12, num_leaves=4, rollout_depth=1)


@pytest.fixture(scope="module")
def setting():
    spec = aimed_scene(1, num_objects=6)
    engine = mujoco_c.make_push(nthread=1)  # its own simulators: their counters are this module's
    world = P.make_world(spec)
    problem = E.Problem(world=world, num_classes=spec.num_classes, eps=spec.eps, plan_push=engine)
    return spec, engine, world, problem


def _run(problem, config, spec, key=0):
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)
    run = jax.jit(functools.partial(E.run_episode, problem, config))
    return jax.device_get(run(arrays, state, jax.random.key(key)))


@pytest.fixture(scope="module")
def episode(setting):
    spec, engine, world, problem = setting
    config = E.PlannerConfig(planner=SEARCH, max_steps=STEPS, planning_physics=PLANNING)
    plan_world = E.planning_world(world, config)
    before = {w: engine.simulator(w).num_simulated for w in (world, plan_world)}
    carry = _run(problem, config, spec)
    after = {w: engine.simulator(w).num_simulated for w in (world, plan_world)}
    return config, plan_world, carry, {w: after[w] - before[w] for w in after}


def test_the_planning_world_is_the_layout_in_the_planning_physics_built_once(setting):
    _, _, world, _ = setting
    config = E.PlannerConfig(planning_physics=PLANNING)
    plan_world = E.planning_world(world, config)
    assert plan_world is not world and plan_world.physics == PLANNING and plan_world.layout == world.layout
    assert E.planning_world(world, config) is plan_world, "one World per model and process"
    assert E.planning_world(world, E.PlannerConfig()) is world
    assert E.planning_world(world, E.PlannerConfig(planning_physics=world.physics)) is world


def test_every_executed_transition_is_the_execution_models_push_bit_for_bit(setting, episode):
    spec, engine, world, _ = setting
    _, _, carry, _ = episode
    steps = int(carry.step)
    assert steps >= 2, "the episode should have executed actions"
    arrays = P.scene_arrays(spec)
    push = jax.jit(functools.partial(engine, world))
    for t in range(steps):
        state = world_lib.WorldState(object_poses=carry.object_poses[t], pusher_pose=carry.pusher_poses[t])
        nxt, info = jax.device_get(push(arrays, state, np.int32(carry.actions[t])))
        np.testing.assert_array_equal(nxt.object_poses, carry.object_poses[t + 1], err_msg=f"objects after action {t}")
        np.testing.assert_array_equal(nxt.pusher_pose, carry.pusher_poses[t + 1], err_msg=f"pusher after action {t}")
        assert bool(info.contact) == bool(carry.contacts[t])


def test_the_search_simulates_in_the_planning_model_and_only_execution_in_the_exact_one(setting, episode):
    spec, engine, world, _ = setting
    _, plan_world, carry, simulated = episode
    steps = int(carry.step)
    # The execution model simulated the executed actions and nothing else (a blocked push is
    # never chosen: the search's action mask is the execution world's).
    assert simulated[world] == steps
    # Every search push went to the planning world: 12 leaves, each one expansion + 1 rollout step.
    searches = E.FailureReason(int(carry.failure)).searches(steps)
    assert 0 < simulated[plan_world] <= searches * SEARCH.max_iterations * (1 + SEARCH.rollout_depth)
    assert simulated[plan_world] >= searches * SEARCH.max_iterations // 2


def test_the_first_search_is_mcts_in_the_planning_world(setting, episode):
    spec, engine, world, _ = setting
    config, plan_world, carry, _ = episode
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)
    model = E.search_model(plan_world, arrays, engine, num_classes=spec.num_classes, lam=config.lam, mask_world=world)
    _, search_key = jax.random.split(jax.random.key(0))
    out = jax.device_get(jax.jit(functools.partial(mcts.search, model, SEARCH))(search_key, state))
    assert int(out.action) == int(carry.actions[0])
    assert float(out.best_reward) == float(carry.best_rewards[0])
    assert int(out.num_iterations) == int(carry.iterations[0])


def test_a_reused_subtree_is_dropped_when_execution_differs_from_the_prediction(setting, episode):
    spec, _, _, problem = setting
    config, _, carry, _ = episode
    # With the planning model, executed states never equal predicted ones, so tree reuse keeps
    # nothing: every search starts afresh, and the episode is the one without reuse.
    reuse = dataclasses.replace(config, planner=dataclasses.replace(SEARCH, reuse_tree=True))
    again = _run(problem, reuse, spec)
    assert int(again.step) == int(carry.step)
    np.testing.assert_array_equal(again.actions, carry.actions)
    np.testing.assert_array_equal(again.object_poses, carry.object_poses)
    np.testing.assert_array_equal(again.iterations, carry.iterations)
    # Why: the subtree kept after the last action is rooted in the planning model's prediction,
    # which differs from the executed state; with the exact model the two are the same state.
    kept, has_tree = again.memory
    assert bool(has_tree)
    assert not np.array_equal(kept.states.object_poses[0], again.state.object_poses)
    exact = _run(problem, dataclasses.replace(reuse, planning_physics=None), spec)
    kept, has_tree = exact.memory
    assert bool(has_tree)
    np.testing.assert_array_equal(kept.states.object_poses[0], exact.state.object_poses)


def test_planning_physics_is_checked_and_hashed_only_when_set():
    with pytest.raises(ValueError, match="planning_physics"):
        E.PlannerConfig(planning_physics={"push_steps": 12})
    plain, cheap = E.PlannerConfig(), E.PlannerConfig(planning_physics=PLANNING)
    assert "planning_physics" not in to_jsonable(plain), "configs made before the field keep their hash"
    assert to_jsonable(cheap)["planning_physics"]["push_steps"] == 12

    def exp(planner):
        return Experiment("x", "", (Task("t", SceneDistribution(num_objects=4)),), (Method("m", planner),))

    assert exp(plain).digest("mujoco") != exp(cheap).digest("mujoco")


@pytest.mark.parametrize("text", [
    "push_steps=12,settle_steps=2",
    "timestep=0.01,push_steps=9,settle_steps=1,solver_iterations=8,ls_iterations=8",
    "ground_friction_hard=True,ground_friction_timeconst=4.0,ground_friction_directions=4",
    "contact_solimp=0.9:0.95:0.001,cone=elliptic,max_geom_pairs=64",
])
def test_physics_overrides_read_back_as_the_same_config(text):
    """`PhysicsConfig.parse` reads every field type that `overrides` writes (bool, int, float,
    float or None, tuple, str), so a model printed by `pushsort solve` can be given back to it."""
    config = world_lib.PhysicsConfig.parse(text)
    assert world_lib.PhysicsConfig.parse(config.overrides()) == config
    assert config.overrides() != "exact"


@pytest.mark.parametrize("text, message", [
    ("ground_friction_hard=yes", "ground_friction_hard='yes' is not a valid bool"),
    ("ground_friction_hard=True,ground_friction_timeconst=x", "is not a valid float or None"),
    ("max_geom_pairs=many", "max_geom_pairs='many' is not a valid int or None"),
    ("ground_friction_timeconst=4", "ground_friction_timeconst: only applies with ground_friction_hard"),
])
def test_bad_physics_overrides_name_the_field(text, message):
    with pytest.raises(ValueError, match=message):
        world_lib.PhysicsConfig.parse(text)
