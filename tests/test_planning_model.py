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
from pushsort_jax.engines import common, mujoco_c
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
    "timestep=0.01,push_steps=12,settle_steps=2,edge_margin=0.01",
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
    ("edge_margin=-0.01", "edge_margin: must be a non-negative distance in m, got -0.01"),
    ("edge_margin=inf", "edge_margin: must be a non-negative distance in m, got inf"),
])
def test_bad_physics_overrides_name_the_field(text, message):
    with pytest.raises(ValueError, match=message):
        world_lib.PhysicsConfig.parse(text)


# --------------------------------------------------------------------------------------------
# PhysicsConfig.edge_margin: the planning model's safety distance from the workspace's edge


def _cube_at_edge(spec, world, clearance_before, clearance_after):
    """(before, after) states in which object 0 (an axis-aligned cube) moves along x from
    ``clearance_before`` to ``clearance_after`` metres from the right edge; the others stay."""
    w = world.layout.workspace[0]
    half = float(np.max(np.abs(np.asarray(world.outlines[0])[:, 0])))
    state = P.initial_state(spec)

    def at(clear):
        poses = np.asarray(state.object_poses).copy()
        poses[0] = [w / 2 - half - clear, 0.0, 0.0]
        return world_lib.WorldState(object_poses=jax.numpy.asarray(poses), pusher_pose=state.pusher_pose)

    return at(clearance_before), at(clearance_after)


@pytest.mark.parametrize("before, after, valid_with_margin", [
    (0.03, 0.005, False),  # carried from 3 cm to 5 mm of the edge: inside the 1 cm margin
    (0.03, 0.012, True),  # ends outside the margin
    (0.005, 0.005, True),  # resting near the edge, not moved: allowed
    (0.005, 0.0045, True),  # nudged 0.5 mm nearer (under EDGE_APPROACH): allowed
    (0.005, 0.003, False),  # carried 2 mm nearer inside the margin
    (0.004, 0.008, True),  # carried away from the edge, still inside the margin
])
def test_edge_margin_judges_objects_carried_near_the_edge(before, after, valid_with_margin):
    spec = aimed_scene(1, num_objects=6)
    exact = P.make_world(spec)
    margin = world_lib.cached_world(exact.layout, dataclasses.replace(exact.physics, edge_margin=0.01))
    start, end = _cube_at_edge(spec, exact, before, after)
    assert float(world_lib.edge_clearance(exact, end)[0]) == pytest.approx(after, abs=1e-6)
    assert bool(world_lib.objects_in_bounds(exact, end, before=start))  # no margin: inside is enough
    assert bool(world_lib.objects_in_bounds(margin, end, before=start)) == valid_with_margin
    # Every engine judges through `finish_push`: the margin world's push result says the same.
    poses = jax.numpy.concatenate([end.pusher_pose[None], end.object_poses])
    f = lambda w: common.finish_push(w, start, jax.numpy.bool_(False), poses, jax.numpy.bool_(True),
                                     jax.numpy.float32(0.0), jax.numpy.float32(0.0))[1].valid
    assert bool(f(exact)) and bool(f(margin)) == valid_with_margin


def test_edge_margin_never_lets_an_object_leave_the_workspace():
    spec = aimed_scene(1, num_objects=6)
    exact = P.make_world(spec)
    margin = world_lib.cached_world(exact.layout, dataclasses.replace(exact.physics, edge_margin=0.01))
    start, end = _cube_at_edge(spec, exact, -0.002, -0.002)  # already 2 mm outside, not moved
    assert not bool(world_lib.objects_in_bounds(exact, end, before=start))
    assert not bool(world_lib.objects_in_bounds(margin, end, before=start))
    assert float(world_lib.edge_clearance(exact, end)[0]) == pytest.approx(-0.002, abs=1e-6)


def test_edge_margin_leaves_the_config_hash_of_earlier_physics():
    assert "edge_margin" not in to_jsonable(world_lib.PhysicsConfig())
    assert to_jsonable(world_lib.PhysicsConfig(edge_margin=0.01))["edge_margin"] == 0.01


# --------------------------------------------------------------------------------------------
# PlannerConfig.check_action: the accurate model vets the cheap search's choice


def _fake_push(valid_actions):
    """A transition whose only effect is its validity: ``valid_actions`` (a set) are valid."""
    mask = np.zeros(world_lib.NUM_ACTIONS, bool)
    mask[list(valid_actions)] = True

    def push(world, arrays, state, action):
        f = jax.numpy.bool_(False)
        info = world_lib.PushInfo(contact=f, valid=jax.numpy.asarray(mask)[action], path_blocked=f, diverged=f,
                                  penetration=jax.numpy.float32(0.0), overflow=f, solver_limit=f)
        return state, info
    return push


@pytest.mark.parametrize("valid, action, expected", [
    ({0, 2, 5}, 2, 2),  # the choice is valid in the accurate model: kept
    ({0, 2, 5}, 3, 5),  # invalid: the valid action of the highest q (q[5] = 0.8 > q[0] = 0.1 > q[2] = 0)
    ({0, 2}, 3, 0),  # q[0] = 0.1 beats q[2] = 0
    ({2, 4}, 3, 2),  # q[2] = q[4] = 0: the lower index
    (set(), 3, 3),  # nothing valid: the choice stands (and fails when executed, as without the check)
])
def test_checked_action_against_hand_picks(setting, valid, action, expected):
    spec, _, world, _ = setting
    q = np.zeros(world_lib.NUM_ACTIONS, np.float32)
    q[[0, 3, 5]] = [0.1, 0.9, 0.8]
    got = E.checked_action(_fake_push(valid), world, P.scene_arrays(spec), P.initial_state(spec),
                           jax.numpy.int32(action), jax.numpy.asarray(q))
    assert int(got) == expected


def test_check_action_executes_only_pushes_valid_in_the_accurate_model(setting):
    """With the check on, the closed loop (the C engine, a real cheap planning model) executes
    only pushes that the execution model finds valid, and the check costs at most 10 pushes a
    search in the execution world (the replacement rule itself: the hand picks above)."""
    spec, engine, world, problem = setting
    config = E.PlannerConfig(planner=SEARCH, max_steps=STEPS, planning_physics=PLANNING, check_action=True)
    before = engine.simulator(world).num_simulated
    carry = _run(problem, config, spec)
    steps = int(carry.step)
    assert steps >= 1 and not E.FailureReason(int(carry.failure)).invalid_state
    searches = E.FailureReason(int(carry.failure)).searches(steps)
    simulated = engine.simulator(world).num_simulated - before
    assert simulated <= steps + searches * world_lib.NUM_ACTIONS  # blocked actions are not simulated
    arrays = P.scene_arrays(spec)
    push = jax.jit(functools.partial(engine, world))
    for t in range(steps):
        state = world_lib.WorldState(object_poses=carry.object_poses[t], pusher_pose=carry.pusher_poses[t])
        _, info = jax.device_get(push(arrays, state, np.int32(carry.actions[t])))
        assert bool(info.valid), f"action {t} was executed though invalid in the accurate model"


def test_check_action_is_checked_and_hashed_only_when_set():
    assert "check_action" not in to_jsonable(E.PlannerConfig())
    assert to_jsonable(E.PlannerConfig(check_action=True))["check_action"] is True
    with pytest.raises(ValueError, match="check_action: must be True or False, got 1"):
        E.PlannerConfig(check_action=1)


# ----------------------------------------------------------------------------------------
# Rollouts in a model of their own: `PlannerConfig.rollout_physics`

ROLLOUTS = world_lib.PhysicsConfig(push_steps=8, settle_steps=2)


def test_the_rollout_world_is_the_planning_world_unless_rollout_physics_is_set(setting):
    _, _, world, _ = setting
    assert E.rollout_world(world, E.PlannerConfig()) is world
    planning = E.PlannerConfig(planning_physics=PLANNING)
    assert E.rollout_world(world, planning) is E.planning_world(world, planning)
    both = E.PlannerConfig(planning_physics=PLANNING, rollout_physics=ROLLOUTS)
    roll_world = E.rollout_world(world, both)
    assert roll_world.physics == ROLLOUTS and roll_world.layout == world.layout
    assert E.rollout_world(world, both) is roll_world, "one World per model and process"
    assert E.planning_world(world, both).physics == PLANNING
    assert E.rollout_world(world, E.PlannerConfig(planning_physics=PLANNING, rollout_physics=world.physics)) is world
    spec, engine, _, _ = setting
    model = E.search_model(world, P.scene_arrays(spec), engine, num_classes=2, lam=1.0, rollout_world=world)
    assert model.rollout_step is None, "rollouts in the expansions' own world need no second step"


@pytest.fixture(scope="module")
def mixed_search(setting):
    """One search of the initial state: expansions in the execution world, rollouts in ROLLOUTS'."""
    spec, engine, world, _ = setting
    roll_world = E.rollout_world(world, E.PlannerConfig(rollout_physics=ROLLOUTS))
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)
    model = E.search_model(world, arrays, engine, num_classes=spec.num_classes, lam=E.DEFAULT_LAMBDA,
                           rollout_world=roll_world)
    before = {w: engine.simulator(w).num_simulated for w in (world, roll_world)}
    out = jax.device_get(jax.jit(functools.partial(mcts.search, model, SEARCH))(jax.random.key(3), state))
    simulated = {w: engine.simulator(w).num_simulated - before[w] for w in before}
    return world, roll_world, out, simulated


def test_tree_nodes_are_the_expansion_models_pushes_bit_for_bit(setting, mixed_search):
    spec, engine, _, _ = setting
    world, _, out, _ = mixed_search
    tree, arrays = out.tree, P.scene_arrays(spec)
    push = jax.jit(functools.partial(engine, world))
    nodes = int(tree.num_nodes)
    assert nodes > 4, "the search should have expanded several nodes"
    for n in range(1, nodes):
        parent = int(tree.parent[n])
        state = jax.tree.map(lambda x: x[parent], tree.states)
        nxt, info = jax.device_get(push(arrays, state, np.int32(tree.action[n])))
        assert bool(info.valid)
        np.testing.assert_array_equal(nxt.object_poses, tree.states.object_poses[n], err_msg=f"node {n}")
        np.testing.assert_array_equal(nxt.pusher_pose, tree.states.pusher_pose[n], err_msg=f"node {n}")


def test_rollout_steps_go_to_the_rollout_model_and_expansions_to_the_search_model(mixed_search):
    world, roll_world, out, simulated = mixed_search
    # d_max = 1: at most one rollout step per expansion; both worlds simulated some pushes.
    expansions = int(out.num_iterations)
    assert 0 < simulated[world] <= expansions
    assert 0 < simulated[roll_world] <= expansions * SEARCH.rollout_depth


def test_an_episode_with_rollout_physics_searches_as_by_hand(setting):
    spec, engine, world, problem = setting
    config = E.PlannerConfig(planner=SEARCH, max_steps=2, planning_physics=PLANNING, rollout_physics=ROLLOUTS)
    carry = _run(problem, config, spec)
    arrays, state = P.scene_arrays(spec), P.initial_state(spec)
    model = E.search_model(E.planning_world(world, config), arrays, engine, num_classes=spec.num_classes,
                           lam=config.lam, mask_world=world, rollout_world=E.rollout_world(world, config))
    _, search_key = jax.random.split(jax.random.key(0))
    out = jax.device_get(jax.jit(functools.partial(mcts.search, model, SEARCH))(search_key, state))
    assert int(out.action) == int(carry.actions[0])
    assert float(out.best_reward) == float(carry.best_rewards[0])


def test_rollout_physics_is_checked_and_hashed_only_when_set():
    with pytest.raises(ValueError, match="rollout_physics: must be a world.PhysicsConfig or None, got dict"):
        E.PlannerConfig(rollout_physics={"push_steps": 8})
    assert "rollout_physics" not in to_jsonable(E.PlannerConfig()), "configs made before the field keep their hash"
    assert to_jsonable(E.PlannerConfig(rollout_physics=ROLLOUTS))["rollout_physics"]["push_steps"] == 8
    with pytest.raises(ValueError, match="rollout_step must be callable or None"):
        mcts.SearchModel(num_actions=2, step=lambda s, a: s, reward=lambda s: s, action_mask=lambda s: s,
                         rollout_step=3)
