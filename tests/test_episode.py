"""The closed loop of Algorithm 1: termination rules, batching, determinism, end to end.

Runs on MuJoCo's C engine (the CPU engine), so that whole episodes fit the CPU test budget;
tests/test_engines.py holds both engines to the same transition contract.
"""

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pushsort_jax as P
from pushsort_jax.pytree import stack
from pushsort_jax import engines, episode as E, mcts as M
from pushsort_jax import scene as S

_, C_PUSH = engines.resolve_engine("mujoco")

SMALL = E.PlannerConfig(planner=M.MCTSConfig(max_iterations=24, num_leaves=4, rollout_depth=2), max_steps=6,
                        use_trap_test=True)  # Algorithm 1 as written, so that every rule can fire
# The module's two loop programs (each compiles once; see `_runner`):
# IsTrapped with nu so high that no search can satisfy it: it fires wherever it is evaluated.
ALWAYS_TRAPPED = dataclasses.replace(SMALL, trap_threshold=1e6)
# No trap test, and at most 2 actions in a row without contact; SMALL's 24 iterations trap at once,
# so the tests that need whole episodes (step cap, no contact, determinism, batching, segments)
# run without it.
NO_TRAP = dataclasses.replace(SMALL, use_trap_test=False, max_no_contact=2)


def _problem(spec):
    return E.Problem(world=P.make_world(spec), num_classes=spec.num_classes, eps=spec.eps, plan_push=C_PUSH)


@pytest.fixture(scope="module")
def spec():
    return S.sample_scene(S.SceneDistribution(num_objects=6, num_classes=2), seed=3)


@pytest.fixture(scope="module")
def problem(spec):
    return _problem(spec)


@functools.lru_cache(maxsize=None)
def _runner(problem, config):
    # One compilation per (layout, config) for the whole module.
    return jax.jit(functools.partial(E.run_episode, problem, config))


def _run(problem, config, spec, seed=0):
    return _runner(problem, config)(P.scene_arrays(spec), P.initial_state(spec), jax.random.key(seed))


def test_an_already_sorted_scene_succeeds_without_acting(problem, spec):
    objects = tuple(
        dataclasses.replace(o, pose=(-0.15 + 0.04 * (i // 2), 0.15 if o.class_id else -0.15, 0.0))
        for i, o in enumerate(spec.objects)
    )
    sorted_spec = dataclasses.replace(spec, objects=objects, pusher=S.PusherSpec((0.0, 0.0, 0.0)))
    # With the trap test on and certain to fire: Sorted(x) is tested first.
    out = _run(problem, ALWAYS_TRAPPED, sorted_spec)
    assert bool(out.success) and int(out.step) == 0 and int(out.failure) == E.FailureReason.NONE


@pytest.mark.parametrize(
    "config, reason, steps",
    [
        # nu so high that no search can satisfy it: IsTrapped before the first action.
        (ALWAYS_TRAPPED, E.FailureReason.NO_IMPROVEMENT, 0),
        # No trap test and a 6-step cap: this scene's pusher touches a cube often enough to reach it.
        (NO_TRAP, E.FailureReason.STEP_CAP, 6),
    ],
    ids=["always_trapped", "no_trap"],
)
def test_termination_rules(problem, spec, config, reason, steps):
    out = _run(problem, config, spec)
    assert bool(out.done) and not bool(out.success)
    assert E.FailureReason(int(out.failure)) == reason and int(out.step) == steps


def test_no_contact_trap(problem, spec):
    # The pusher starts in a far corner; with the trap test off and a 2-action allowance,
    # the episode ends because it never touches an object.
    assert NO_TRAP.max_no_contact == 2 and not NO_TRAP.trap_test
    spec = dataclasses.replace(spec, pusher=S.PusherSpec((0.2, 0.2, 0.0)))  # the same layout: the same program
    out = _run(problem, NO_TRAP, spec)
    assert int(out.failure) == E.FailureReason.NO_CONTACT
    assert int(out.step) == 3
    assert not bool(jnp.any(out.contacts))


def test_batched_trials_equal_single_runs_and_compile_once(problem):
    dist = S.SceneDistribution(num_objects=6, num_classes=2)
    specs = [S.sample_scene(dist, seed=s) for s in (3, 4, 5)]
    arrays = stack([P.scene_arrays(s) for s in specs])
    states = stack([P.initial_state(s) for s in specs])
    keys = jax.random.split(jax.random.key(0), 3)
    traces = []

    def counted(a, s, k):
        traces.append(1)
        return E.run_episode(problem, NO_TRAP, a, s, k)

    batched = jax.jit(jax.vmap(counted))
    simulated = C_PUSH.num_simulated
    out = batched(arrays, states, keys)
    simulated = C_PUSH.num_simulated - simulated
    # A second batch of new trials of the same shape: no retrace.
    batched(arrays, states, jax.random.split(jax.random.key(1), 3))
    assert len(traces) == 1
    assert int(np.max(out.step)) > 0  # whole episodes are compared, not just their first state
    assert len(set(np.asarray(out.step).tolist())) > 1  # trials that end while others go on
    single = _runner(problem, NO_TRAP)
    alone = 0
    for i, s in enumerate(specs):
        before = C_PUSH.num_simulated
        one = single(P.scene_arrays(s), P.initial_state(s), keys[i])
        alone += C_PUSH.num_simulated - before
        assert int(one.step) == int(out.step[i])
        np.testing.assert_array_equal(np.asarray(one.actions), np.asarray(out.actions[i]))
        np.testing.assert_allclose(np.asarray(one.object_poses), np.asarray(out.object_poses[i]), atol=1e-6)
    # A lane whose trial has ended simulates nothing more: the batch simulated what its trials
    # simulate alone (the C engine counts every push it steps).
    assert simulated == alone > 0


def test_same_seed_same_episode(problem, spec):
    a = _run(problem, NO_TRAP, spec, seed=7)
    b = _run(problem, NO_TRAP, spec, seed=7)
    np.testing.assert_array_equal(np.asarray(a.actions), np.asarray(b.actions))
    np.testing.assert_array_equal(np.asarray(a.object_poses), np.asarray(b.object_poses))


def test_an_episode_cut_into_segments_is_the_whole_episode(problem, spec):
    """`continue_episode` in segments of 2 actions until done == `run_episode` (all fields)."""
    config = NO_TRAP
    whole = _run(problem, config, spec, seed=7)
    arrays = P.scene_arrays(spec)
    carry = E.init_episode(problem, config, arrays, P.initial_state(spec), jax.random.key(7))
    advance = jax.jit(functools.partial(E.continue_episode, problem, config, max_actions=2))
    segments = 0
    while not bool(carry.done):
        before = int(carry.step)
        carry = advance(arrays, arrays, carry)
        assert int(carry.step) - before <= 2
        segments += 1
    assert segments >= 2  # the test cuts the episode at least once
    for name in ("step", "success", "failure", "actions", "contacts", "iterations"):
        np.testing.assert_array_equal(np.asarray(getattr(carry, name)), np.asarray(getattr(whole, name)), err_msg=name)
    for name in ("object_poses", "rewards", "best_rewards", "improvements", "q_values"):
        np.testing.assert_allclose(np.asarray(getattr(carry, name)), np.asarray(getattr(whole, name)), atol=1e-6,
                                   err_msg=name)


def test_an_engine_pair_executes_each_chosen_push_with_its_second_engine(spec):
    """``"mujoco+box2d"`` (`engines.resolve_pair`): the search plans with MuJoCo C, and every
    executed push is Box2D's answer to the chosen action, exactly; C's answer is another state."""
    from pushsort_jax.engines import box2d

    label, plan_push, execute_push = engines.resolve_pair("mujoco+box2d")
    assert (label, plan_push, execute_push) == ("mujoco+box2d", C_PUSH, box2d.push)
    assert engines.resolve_pair("mujoco+mujoco") == ("mujoco", C_PUSH, None)  # one engine: nothing to pair
    problem = E.Problem(world=P.make_world(spec), num_classes=spec.num_classes, eps=spec.eps, plan_push=plan_push,
                        execute_push=execute_push)
    out = _run(problem, NO_TRAP, spec, seed=0)  # seed 0: 6 actions, the last 4 in contact
    arrays, steps = P.scene_arrays(spec), int(out.step)
    gaps = []
    for t in range(steps):
        if not bool(out.contacts[t]):
            continue
        before = P.WorldState(object_poses=out.object_poses[t], pusher_pose=out.pusher_poses[t])
        action = out.actions[t]
        executed, _ = box2d.push(problem.world, arrays, before, action)
        np.testing.assert_allclose(np.asarray(out.object_poses[t + 1]), np.asarray(executed.object_poses), atol=1e-6)
        planned, _ = C_PUSH(problem.world, arrays, before, action)
        gaps.append(float(np.abs(np.asarray(planned.object_poses) - np.asarray(executed.object_poses)).max()))
    assert gaps, "no executed push touched an object: the test checks nothing"
    assert max(gaps) > 1e-4  # the engines differ, so the executed states are Box2D's and not C's


def test_a_small_scene_gets_sorted_end_to_end():
    """6 cubes, 2 classes, the real physics and planner: sorted within the step cap."""
    spec = S.sample_scene(S.SceneDistribution(num_objects=6, num_classes=2), seed=0)
    config = E.PlannerConfig(planner=M.MCTSConfig(max_iterations=100, num_leaves=8, rollout_depth=3), max_steps=60)
    out = _run(_problem(spec), config, spec)
    steps = int(out.step)
    assert bool(out.success), (E.FailureReason(int(out.failure)).label, steps)
    # g(x) ends higher than it started (Sec. V-A: it increases as the state gets more sorted).
    assert float(out.rewards[steps]) > float(out.rewards[0])
